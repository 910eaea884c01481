//! Run-time selected AVX2+FMA code paths. The build targets baseline x86-64; the hot loops
//! (advection, scatter, transposed convolution) are compiled a second time for AVX2 and FMA
//! and run that way where the CPU has them.

/// Whether this CPU has AVX2 and FMA (detected once, then cached by std).
#[inline]
pub(crate) fn avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether this CPU has AVX-512F and AVX-512VL besides AVX2 and FMA (for the few kernels with
/// an AVX-512 path; the rest stay 256-bit).
#[inline]
pub(crate) fn avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        avx2_fma()
            && std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512vl")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Runs `f`, compiled for AVX2 and FMA when `fast` (from [`avx2_fma`]) says the CPU has them:
/// what `f` inlines (the grid loops and samplers) is then vectorised with 256-bit registers.
#[inline(always)]
pub(crate) fn maybe_avx2<R>(fast: bool, f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2,fma")]
        unsafe fn run<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        if fast {
            // SAFETY: `fast` comes from `avx2_fma`, so the CPU supports what `run` is compiled for.
            return unsafe { run(f) };
        }
    }
    let _ = fast;
    f()
}
