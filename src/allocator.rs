//! Process-wide allocator settings for image-sized buffers (not from the paper: a
//! property of glibc's malloc that costs `process` a fifth of its CPU time by default).
//!
//! By default glibc serves every buffer above 128 KiB — each image plane a pair
//! allocates — from its own mapping that `free` unmaps, so the next one faults in
//! zeroed pages again: 4 300 page faults a 640×480 pair. With buffers up to 32 MiB
//! served from the heap and its free top kept up to 1 GiB, `process` takes 56 k instead
//! of 385 k page faults over 90 pairs, and its peak RSS does not grow.

/// Makes glibc's malloc keep the memory of freed buffers (see the module comment). The
/// CLI calls it first in `main`; the benchmarks call it too, so that they measure what
/// the binary runs. Elsewhere than glibc it does nothing.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: glibc's mallopt takes the allocator's lock and only changes two
    // parameters. A refusal (return value 0) leaves glibc's defaults, which are only
    // slower, so it is not an error.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}
