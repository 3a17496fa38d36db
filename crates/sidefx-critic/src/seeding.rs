//! Initialising models reproducibly when several may be initialised at once.
//!
//! Burn's CPU backend draws initial weights from one process-global
//! generator (`Device::seed` stores it in a static), so two models
//! initialised at the same time on different threads — tests in parallel,
//! a server holding several models, pipeline stages side by side —
//! interleave their draws and get different weights for the same seed.
//! Every `init` of this crate and of the baselines holds [`hold`] while it
//! draws, and [`seeded`] seeds and initialises under one hold, so a seeded
//! model's weights never depend on what other threads do.

use burn::tensor::Device;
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
pub fn seeded<T>(device: &Device, seed: u64, init: impl FnOnce() -> T) -> T {
    let _hold = hold();
    device.seed(seed);
    init()
}
