//! A hint to the cache: loops that chase one pointer per environment (a belief's entries, a
//! play's key) ask for the next ones' memory while they work on the current one.

/// Asks for the cache line at `at`; changes nothing the program reads.
#[inline]
pub fn prefetch<T>(at: *const T) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        // SAFETY: SSE is part of every x86_64 target, and a prefetch neither reads into the
        // program nor faults, whatever the address.
        unsafe { _mm_prefetch::<_MM_HINT_T0>(at.cast::<i8>()) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = at;
}
