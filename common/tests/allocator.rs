//! `allocator::keep_freed_memory`, in a process of its own and on its main thread (it changes the whole
//! process's allocator, and must come before any other thread allocates): before it, a freed 64 MiB block
//! goes back to the kernel and its pages fault in again on the next step; after it, the next step reuses them,
//! on the main thread and on a thread started later (as the worker's trainer is).

#[cfg(all(target_os = "linux", target_env = "gnu"))]
mod glibc {
    /// Minor page faults of the calling thread so far.
    pub fn minor_faults() -> i64 {
        let mut usage = std::mem::MaybeUninit::<libc::rusage>::zeroed();
        // SAFETY: getrusage writes one rusage into the pointer it is given, which points at one.
        let rc = unsafe { libc::getrusage(libc::RUSAGE_THREAD, usage.as_mut_ptr()) };
        assert_eq!(rc, 0, "getrusage");
        // SAFETY: getrusage returned 0, so it filled the struct (zeroed before anyway).
        let usage = unsafe { usage.assume_init() };
        usage.ru_minflt
    }

    /// Page faults of allocating, writing and freeing `mib` MiB, as a step does with one of its buffers.
    pub fn faults_of_one_step(mib: usize) -> i64 {
        let before = minor_faults();
        let mut block: Vec<u8> = Vec::with_capacity(mib << 20);
        block.resize(mib << 20, 1);
        std::hint::black_box(&block);
        drop(block);
        minor_faults() - before
    }
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn main() {
    use glibc::faults_of_one_step;
    use mdd_common::allocator::{keep_freed_memory, AllocatorTuning};
    // 64 MiB is 16384 pages of 4 KiB; glibc's dynamic mmap threshold stops at 32 MiB.
    let pages = 16384;
    faults_of_one_step(64);
    let untuned = faults_of_one_step(64);
    assert!(
        untuned > pages / 2,
        "glibc's default should map a fresh block each time: {untuned} faults"
    );
    assert_eq!(keep_freed_memory(), AllocatorTuning::Applied);
    let first = faults_of_one_step(64);
    let again = faults_of_one_step(64);
    assert!(
        first > pages / 2,
        "the first tuned step faulted only {first} pages"
    );
    assert!(
        again < pages / 40,
        "the second tuned step faulted {again} pages again"
    );
    // A thread started afterwards, with a block larger than a thread arena's 64 MiB heap.
    let (first, again) = std::thread::spawn(|| (faults_of_one_step(160), faults_of_one_step(160)))
        .join()
        .expect("the thread");
    assert!(
        first > pages,
        "the thread's first step faulted only {first} pages"
    );
    assert!(
        again < pages / 40,
        "the thread's second step faulted {again} pages again"
    );
    println!("allocator: untuned {untuned} faults per step; tuned, the second step {again} (main thread and later ones)");
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn main() {
    println!("allocator: glibc only; nothing to check here");
}
