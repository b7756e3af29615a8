//! Gives the memory a finished job freed back to the operating system.
//!
//! glibc's malloc keeps freed memory in its arenas for reuse: buffers of up to 32 MB (the
//! ceiling of its adaptive mmap threshold) come from the arenas, and a server that ran a
//! burst of jobs stayed at 240-286 MB resident afterwards, idle, against 13 MB at start
//! (`cargo bench --bench service`, 200 concurrent 1e5-sample jobs). `malloc_trim(0)` returns
//! the free pages of every arena (glibc >= 2.8, `man 3 malloc_trim`). It is called once per
//! job, after the job's buffers are dropped; it costs a walk over the arenas' free lists,
//! small beside any job. Elsewhere (musl, other systems) this does nothing.

/// Returns the allocator's free memory to the kernel where the C library can (glibc).
pub(crate) fn release_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        unsafe extern "C" {
            fn malloc_trim(pad: usize) -> i32;
        }
        // SAFETY: malloc_trim takes no pointer and only hands free heap pages back to the
        // kernel; glibc locks each arena while it trims, so it is safe from any thread.
        unsafe {
            malloc_trim(0);
        }
    }
}
