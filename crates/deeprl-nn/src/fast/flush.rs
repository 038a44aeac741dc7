//! [`FlushSubnormals`]: flush-to-zero / denormals-are-zero around the hot loops.

/// While alive, flushes subnormal f32 results to zero and reads subnormal inputs as zero on
/// the current thread (x86 MXCSR FTZ and DAZ bits), restoring the previous mode on drop.
///
/// Why: Adam's first moment of a parameter whose gradient stays 0 (a dead ReLU unit) decays by
/// β₁ every step and reaches the subnormal range within a few hundred steps; x86 arithmetic on
/// subnormals is about a hundred times slower, which made Adam most of a DQN gradient step.
/// [`FastMlp`](super::FastMlp)'s forward and backward passes and [`Adam::step`](super::Adam::step)
/// hold one, so every user gets it; flushing changes values only below 1.2e-38 and stays
/// deterministic. A no-op on other architectures.
#[derive(Debug)]
pub struct FlushSubnormals {
    #[cfg(target_arch = "x86_64")]
    saved: u32,
}

/// MXCSR bit 15 (flush to zero) and bit 6 (denormals are zero).
#[cfg(target_arch = "x86_64")]
const FTZ_DAZ: u32 = (1 << 15) | (1 << 6);

impl FlushSubnormals {
    /// Turns flushing on for this thread until the guard is dropped.
    pub fn new() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: SSE is part of x86_64; changing the FTZ/DAZ bits only alters how this
            // thread treats subnormal values, and the previous control word is restored on drop.
            #[allow(deprecated)]
            let saved = unsafe {
                let saved = std::arch::x86_64::_mm_getcsr();
                if saved & FTZ_DAZ != FTZ_DAZ {
                    std::arch::x86_64::_mm_setcsr(saved | FTZ_DAZ);
                }
                saved
            };
            Self { saved }
        }
        #[cfg(not(target_arch = "x86_64"))]
        Self {}
    }

    /// Whether subnormals are flushed on this thread right now.
    pub fn active() -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: reading the control word has no effect.
            #[allow(deprecated)]
            let csr = unsafe { std::arch::x86_64::_mm_getcsr() };
            csr & FTZ_DAZ == FTZ_DAZ
        }
        #[cfg(not(target_arch = "x86_64"))]
        false
    }
}

impl Default for FlushSubnormals {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for FlushSubnormals {
    fn drop(&mut self) {
        #[cfg(target_arch = "x86_64")]
        if self.saved & FTZ_DAZ != FTZ_DAZ {
            // SAFETY: restores the control word read in `new` on the same thread.
            #[allow(deprecated)]
            unsafe {
                std::arch::x86_64::_mm_setcsr(self.saved);
            }
        }
    }
}
