//! Allocator tuning for the binaries (the service, the CLI, the kernel bench).
//!
//! Every network layer allocates activation tensors of tens of megabytes and
//! drops them a moment later. By default mimalloc hands freed memory back to
//! the OS after a delay, and the next allocation of it is fresh memory that
//! the kernel must fault in and zero again. Keeping freed memory mapped (as
//! PyTorch's caching allocator does) avoids that; the process then holds its
//! peak working set, which a service is sized for anyway.

/// mimalloc's `mi_option_purge_delay`: position 15 of `mi_option_t` in the
/// mimalloc 3.x that `libmimalloc-sys` 0.1.49 builds, which does not name it.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Never return freed memory to the OS, unless the operator chose a policy
/// with mimalloc's own `MIMALLOC_PURGE_DELAY` environment variable.
/// Returns the purge delay in effect (milliseconds, -1 = never).
pub fn keep_freed_memory() -> i64 {
    // SAFETY: mimalloc's option calls only read and write its option table.
    unsafe {
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
            libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1);
        }
        libmimalloc_sys::mi_option_get(MI_OPTION_PURGE_DELAY) as i64
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn option_15_is_the_purge_delay() {
        // The index is hard-coded, so pin it to the option by its default:
        // mimalloc 3.x's purge delay is 1000 ms, unlike its neighbours 14
        // (eager_commit_delay = 1) and 16 (use_numa_nodes = 0).
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_some() {
            eprintln!("SKIP option_15_is_the_purge_delay: MIMALLOC_PURGE_DELAY is set");
            return;
        }
        let get = |o| unsafe { libmimalloc_sys::mi_option_get(o) };
        assert_eq!(get(super::MI_OPTION_PURGE_DELAY), 1000);
        assert_eq!(get(super::MI_OPTION_PURGE_DELAY - 1), 1);
        assert_eq!(get(super::MI_OPTION_PURGE_DELAY + 1), 0);
    }
}
