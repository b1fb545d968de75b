//! Flush-to-zero for the update step: an RAII guard that sets the x86-64 MXCSR flags FTZ
//! (results below f32's normal range become 0) and DAZ (such inputs read as 0) on the current
//! thread, and restores the previous flags when dropped.
//!
//! Why: a saturated tanh actor passes gradients of 1e-39 and smaller; Adam squares them into
//! its second moments. Arithmetic on these subnormal numbers takes a slow microcode path, and the
//! measured actor step went from 215 us to 740 us (paper networks, batch 100). Flushing them
//! changes values only below 1.2e-38, far under anything the update can resolve, and keeps runs
//! bit-for-bit reproducible (every run flushes the same way).
//!
//! On other architectures the guard does nothing.

/// While alive, subnormal f32/f64 values are flushed to zero on this thread.
#[must_use = "the flags are restored when the guard is dropped"]
pub(crate) struct FlushDenormals {
    #[cfg(target_arch = "x86_64")]
    previous_mxcsr: u32,
}

/// MXCSR flush-to-zero (bit 15) and denormals-are-zero (bit 6).
#[cfg(target_arch = "x86_64")]
const MXCSR_FTZ_DAZ: u32 = 0x8040;

impl FlushDenormals {
    pub(crate) fn new() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            #[allow(deprecated)]
            // SAFETY: reading and writing MXCSR is always allowed on x86-64 (SSE is baseline);
            // only the FTZ and DAZ bits change, and Drop restores the previous value.
            let previous_mxcsr = unsafe {
                let previous = core::arch::x86_64::_mm_getcsr();
                core::arch::x86_64::_mm_setcsr(previous | MXCSR_FTZ_DAZ);
                previous
            };
            Self { previous_mxcsr }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            Self {}
        }
    }
}

impl Drop for FlushDenormals {
    fn drop(&mut self) {
        #[cfg(target_arch = "x86_64")]
        #[allow(deprecated)]
        // SAFETY: restores the value read in `new`.
        unsafe {
            core::arch::x86_64::_mm_setcsr(self.previous_mxcsr);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subnormals_flush_inside_the_guard_only() {
        let tiny = std::hint::black_box(f32::MIN_POSITIVE);
        let half = std::hint::black_box(0.5f32);
        assert!(tiny * half > 0.0, "subnormal results exist outside the guard");
        {
            let _guard = FlushDenormals::new();
            #[cfg(target_arch = "x86_64")]
            assert_eq!(std::hint::black_box(tiny) * std::hint::black_box(half), 0.0);
        }
        assert!(tiny * half > 0.0, "the guard restores the previous flags");
    }
}
