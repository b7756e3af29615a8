//! Gives the memory a finished job or a closed stream freed back to the operating system.
//!
//! glibc's malloc keeps freed memory in its arenas for reuse: buffers of up to 32 MB (the
//! ceiling of its adaptive mmap threshold) come from the arenas, so a server that ran a burst
//! of jobs would stay large while idle. `malloc_trim(0)` returns the free pages of every arena
//! (glibc >= 2.8, `man 3 malloc_trim`), declared by the `libc` crate. It is called once per
//! job, after the job's buffers are dropped; it walks the arenas' free lists, small beside any
//! job. Elsewhere (musl, other systems) this does nothing.

/// Returns the allocator's free memory to the kernel where the C library can (glibc).
pub(crate) fn release_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim takes no pointer and only hands free heap pages back to the
    // kernel; glibc locks each arena while it trims, so it is safe from any thread.
    unsafe {
        libc::malloc_trim(0);
    }
}
