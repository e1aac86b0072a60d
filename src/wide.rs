//! Loops compiled for AVX2 where the CPU has it, chosen when they run: the crate is built
//! for baseline x86-64 (four `f32` lanes), so that the binary runs on any x86-64 CPU.
//!
//! [`with_avx2`] runs a closure compiled with AVX2 enabled; what the closure calls must
//! be inlined into it (`#[inline(always)]`) to be compiled that way too. The same
//! operations in the same order give the same values either way: Rust neither fuses a
//! multiply and an add nor reassociates floating point, and enabling AVX2 does not enable
//! FMA.

/// Runs `f` compiled for AVX2 where the CPU has it, and as it is elsewhere. Pass the
/// closure with `#[inline(always)]`.
#[inline(always)]
pub fn with_avx2<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        return unsafe { avx2(f) };
    }
    f()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn avx2<R>(f: impl FnOnce() -> R) -> R {
    f()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gives_the_closures_value() {
        let v: Vec<f32> = (0..1000).map(|i| i as f32 * 0.5).collect();
        let s = with_avx2(
            #[inline(always)]
            || v.iter().map(|x| x * 2.0).sum::<f32>(),
        );
        assert_eq!(s, v.iter().map(|x| x * 2.0).sum::<f32>());
    }
}
