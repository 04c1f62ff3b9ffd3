//! The C allocator's settings for training: keep freed memory mapped instead of handing it back
//! to the OS after every step.
//!
//! burn-flex allocates and frees its large buffers (activations, gradients, patch matrices) on
//! every minibatch step. glibc's malloc serves blocks above its mmap threshold with fresh `mmap`s
//! and trims the top of its heaps above its trim threshold, so each step pays page faults and the
//! kernel's zeroing for memory it has just given back. On a 2-core AMD EPYC (Zen 3), a
//! 192-episode `small` run took 2.7-3.1 M minor page faults and 9-11 s of system time with the
//! defaults, and 0.11 M faults, 2 s and 0.84x the wall time with the thresholds below, with the
//! same numbers (docs/performance.md).

/// The largest block served from the heap instead of its own `mmap` (256 MiB: every tensor of
/// the `small` and `paper` steps).
pub const MMAP_THRESHOLD: i32 = 256 << 20;
/// Free memory at the top of a heap kept before trimming (1 GiB).
pub const TRIM_THRESHOLD: i32 = 1 << 30;
/// Extra memory asked for each time a heap grows (64 MiB), so that it grows in few steps.
pub const TOP_PAD: i32 = 64 << 20;

/// Raise glibc's mmap and trim thresholds, once, at the start of a training process. Does
/// nothing off glibc, or where the user set `GLIBC_TUNABLES` or a `MALLOC_*` variable (their
/// settings win). Returns whether it changed them.
pub fn keep_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        if user_set_malloc() {
            return false;
        }
        // SAFETY: `mallopt` only sets malloc's parameters (under its own lock); the values are
        // in its documented ranges.
        #[allow(unsafe_code)]
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
                && libc::mallopt(libc::M_TOP_PAD, TOP_PAD) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    false
}

/// Whether the environment sets glibc's malloc itself (`GLIBC_TUNABLES` or a `MALLOC_*`
/// variable): then [`keep_freed_memory`] leaves it alone.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn user_set_malloc() -> bool {
    std::env::vars_os().any(|(k, _)| {
        let k = k.to_string_lossy();
        k == "GLIBC_TUNABLES" || k.starts_with("MALLOC_")
    })
}

#[cfg(all(test, target_os = "linux", target_env = "gnu"))]
mod tests {
    use super::*;

    #[test]
    fn thresholds_are_raised_unless_the_user_set_malloc_variables() {
        let user_set = user_set_malloc();
        // glibc accepts every value (mallopt returns 1 for each), or it was left alone.
        assert_eq!(keep_freed_memory(), !user_set);
    }
}
