//! Initialising models reproducibly when several may be initialised at once.
//!
//! Burn's CPU backend draws initial weights from one process-global
//! generator (`Device::seed` stores it in a static), so two models
//! initialised at the same time on different threads — tests in parallel,
//! a server holding several models, pipeline stages side by side —
//! interleave their draws and get different weights for the same seed.
//! Burn also initialises parameters lazily, at their first use, which may
//! be long after seeding and on any thread. So every `init` of this crate
//! and of the baselines holds [`hold`] and draws all its weights at once
//! ([`eager`]), and [`seeded`] seeds and initialises under one hold: a
//! seeded model's weights never depend on what other threads do.

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Bool, Device, Int, Tensor};
use std::cell::Cell;
use std::sync::{Mutex, MutexGuard};

static LOCK: Mutex<()> = Mutex::new(());

thread_local! {
    /// Holds of this thread: an `init` calls the `init`s of its parts.
    static DEPTH: Cell<usize> = const { Cell::new(0) };
}

/// Exclusive use of the backend's generator until dropped; re-entrant on
/// one thread.
pub struct InitGuard {
    _lock: Option<MutexGuard<'static, ()>>,
}

impl Drop for InitGuard {
    fn drop(&mut self) {
        DEPTH.with(|d| d.set(d.get() - 1));
    }
}

/// Takes the generator (waiting for another thread's initialisation).
pub fn hold() -> InitGuard {
    let depth = DEPTH.with(|d| {
        let v = d.get();
        d.set(v + 1);
        v
    });
    InitGuard {
        // A panic in another thread's init leaves nothing half-done that
        // matters here: the generator is reseeded by the next `seeded`.
        _lock: (depth == 0).then(|| LOCK.lock().unwrap_or_else(|e| e.into_inner())),
    }
}

/// Seeds the backend's generator with `seed` and runs `init` while no other
/// thread can draw from it.
pub fn seeded<M: Module>(device: &Device, seed: u64, init: impl FnOnce() -> M) -> M {
    let _hold = hold();
    device.seed(seed);
    eager(init())
}

/// Draws every lazily initialised parameter of `module` now, in traversal
/// order (call it while holding [`hold`]).
pub fn eager<M: Module>(module: M) -> M {
    struct Touch;
    impl ModuleVisitor for Touch {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            let _ = p.val();
        }
        fn visit_int<const D: usize>(&mut self, p: &Param<Tensor<D, Int>>) {
            let _ = p.val();
        }
        fn visit_bool<const D: usize>(&mut self, p: &Param<Tensor<D, Bool>>) {
            let _ = p.val();
        }
    }
    module.visit(&mut Touch);
    module
}
