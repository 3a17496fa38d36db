//! The binary's allocator. The critic allocates and frees thousands of
//! tensor buffers a step, on two threads: with glibc's allocator training
//! ran 1.3 to 1.4 times faster on two threads than one, with mimalloc 1.6
//! to 2.0 times, and 1.25 times faster on one (docs/speed.md). Allocation
//! does not touch the arithmetic, so the bytes a run writes do not change.

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// `mi_option_purge_delay` in `mi_option_e` (mimalloc.h of the v3 sources
/// that libmimalloc-sys =0.1.49 builds, and of v2): the crate's bindings
/// name the options around it but not this one.
const PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Freed pages stay with the process instead of going back to the OS a
/// second later (v3's default): a training step frees buffers that the
/// next step asks for again, and handing them back made the kernel zero
/// fresh pages for them (4 % of a training run's samples in the kernel's
/// page set-up; about 9 % more samples a second without it,
/// docs/speed.md). The process's peak memory is what it was; it just
/// keeps it until it exits.
pub fn keep_freed_pages() {
    // SAFETY: sets one of mimalloc's integer options; any value is valid.
    unsafe { libmimalloc_sys::mi_option_set(PURGE_DELAY, -1) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_option_set_is_the_purge_delay() {
        // The named neighbour pins the index; the v3 sources' default for
        // the purge delay (1,000 ms, `options.c`) checks that nothing else
        // was meant.
        assert_eq!(PURGE_DELAY + 1, libmimalloc_sys::mi_option_use_numa_nodes);
        // SAFETY: reads and sets integer options.
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
            assert_eq!(unsafe { libmimalloc_sys::mi_option_get(PURGE_DELAY) }, 1000);
        }
        keep_freed_pages();
        assert_eq!(unsafe { libmimalloc_sys::mi_option_get(PURGE_DELAY) }, -1);
    }
}
