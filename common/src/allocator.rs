//! Keeping freed memory for the next training step instead of handing it back to the kernel.
//!
//! Every step allocates and frees the same tensors again (activations, gradients, im2col buffers). glibc's
//! `malloc` serves blocks above its mmap threshold (128 KiB at first, growing to at most 32 MiB) with a fresh
//! `mmap` and gives them back on `free`, so each step pays a page fault and the kernel's zeroing for every
//! 4 KiB page of them again; freed memory at the top of the heap is also trimmed back. [`keep_freed_memory`]
//! turns both off: large blocks come from the one main heap like small ones, on every thread, and freed pages
//! stay mapped for reuse.
//! Measured with `worker bench` (2 threads, 640×192; before: one run, after: the median of three rounds of
//! `bench/side_by_side.sh`): inference 304 → 244 ms at b1 and 1331 → 973 ms at b4, the sup step 1260 → 994 ms
//! and 4231 → 3501 ms, the unsup step 2441 → 1878 ms and 8081 → 7081 ms; peak RSS 1.18 → 1.10 GiB (b1) and
//! 2.93 → 2.75 GiB (b4): one arena holds less than one per thread did.

/// Limits a process that trains sets for glibc's allocator.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
mod glibc {
    /// `M_TRIM_THRESHOLD`: free memory at the top of the heap kept before it is trimmed.
    pub const M_TRIM_THRESHOLD: libc::c_int = -1;
    /// `M_TOP_PAD`: extra heap asked of the kernel with each growth.
    pub const M_TOP_PAD: libc::c_int = -2;
    /// `M_MMAP_MAX`: most blocks served by `mmap` at once (0: none, all from the heap).
    pub const M_MMAP_MAX: libc::c_int = -4;
    /// `M_ARENA_MAX`: most arenas. Threads other than the first get arenas of at most 64 MiB heaps, which
    /// serve a larger block with `mmap` whatever `M_MMAP_MAX` says; with one arena every thread (the
    /// trainer's, rayon's, the loader's) allocates from the main heap.
    pub const M_ARENA_MAX: libc::c_int = -8;
    /// Kept free at the top of the heap before trimming: more than any step frees.
    pub const TRIM_THRESHOLD: libc::c_int = libc::c_int::MAX;
    /// Heap growth per request: 256 MiB, a few steps' worth of the largest activations.
    pub const TOP_PAD: libc::c_int = 256 << 20;
}

/// Whether the allocator settings were applied: `Unsupported` off glibc, where the platform's allocator
/// keeps its own policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AllocatorTuning {
    Applied,
    Refused,
    Unsupported,
}

/// Serve large blocks from the heap and keep freed memory mapped (see the module documentation), unless the
/// user set any `MALLOC_*_` variable of glibc's, whose choice then stands. Call it first thing in `main`,
/// before any thread starts (threads that allocated before keep their own arenas).
pub fn keep_freed_memory() -> AllocatorTuning {
    let user_chose = std::env::vars_os().any(|(k, _)| {
        k.to_str()
            .is_some_and(|k| k.starts_with("MALLOC_") && k.ends_with('_'))
    });
    if user_chose {
        return AllocatorTuning::Refused;
    }
    apply()
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn apply() -> AllocatorTuning {
    use glibc::*;
    let settings = [
        (M_ARENA_MAX, 1),
        (M_MMAP_MAX, 0),
        (M_TRIM_THRESHOLD, TRIM_THRESHOLD),
        (M_TOP_PAD, TOP_PAD),
    ];
    let all = settings.iter().all(|&(param, value)| {
        // SAFETY: mallopt only changes the allocator's parameters; every parameter here is one glibc
        // documents, with a value in its range, and changing them at any time is allowed.
        let ok = unsafe { libc::mallopt(param, value) };
        ok == 1
    });
    if all {
        AllocatorTuning::Applied
    } else {
        AllocatorTuning::Refused
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn apply() -> AllocatorTuning {
    AllocatorTuning::Unsupported
}
