//! The C allocator's settings for training's allocation pattern.
//!
//! A training step allocates every activation of the forward pass (hundreds of MB, in buffers
//! of 0.1 to 20 MB) and frees them all in the backward pass. With glibc's defaults the freed
//! top of the heap goes back to the kernel at once (and buffers above the adaptive mmap
//! threshold are mapped and unmapped one by one), so the next step pays a page fault for every
//! 4 KiB it touches, and a read-before-write of a fresh zeroed page (an accumulating kernel's
//! first `+=`) a copy-on-write fault with a TLB shoot-down to the other cores. Measured on the
//! 2-core machine: the encoder's forward pass 178 -> 118 ms, its backward 217 -> 171 ms.

/// Keeps freed memory in the process for the next step: no heap trimming, and buffers up to
/// 32 MiB (glibc's largest mmap threshold) from the heap. A process that trains or evaluates
/// calls this once at its start ([`crate::stage::run`] and `rhp-eval` do); it is a no-op where
/// the C library is not glibc. The cost: the process keeps its peak heap resident.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| {
            // SAFETY: mallopt only changes the allocator's tunables; -1 disables trimming
            // (documented in mallopt(3)), and 32 MiB is within the mmap threshold's range.
            unsafe {
                libc::mallopt(libc::M_TRIM_THRESHOLD, -1);
                libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
            }
        });
    }
}
