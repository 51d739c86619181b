//! `x^(-power)` for the visits step size (docs/model.md, "Step sizes"), by caql's own
//! arithmetic rather than the C library's `powf`.
//!
//! At E = 4096 late in a run the CPU update makes over a million additions a step, each with
//! its own step size, and `powf`, one call at a time, took about 60% of the update. This one
//! is a few multiplies and one division in f32, evaluated over a whole list at once so that
//! the compiler turns it into vector instructions (AVX-512 or AVX2 where the CPU has them,
//! chosen at run time). It uses only IEEE additions, multiplications and divisions, never
//! fused ones, so it gives the same bits on every x86-64 CPU and with any vector width; the C
//! library's result differs between libraries. Within 2e-6 of the exact value (relative) for
//! x up to 10^9.

/// `x^(-power)` for `x >= 1` and `power` in (0.5, 1].
///
/// log2 x from the exponent and `2 atanh(s) / ln 2` with `s = (m - 1) / (m + 1)`, the
/// mantissa m in [0.75, 1.5); then 2^y as 2^i times a Taylor polynomial of e^(f ln 2), |f| <=
/// 1/2. Both series stop where their next term is below f32's precision.
#[inline(always)]
pub fn neg_pow(x: f32, power: f32) -> f32 {
    let bits = x.to_bits();
    let e0 = ((bits >> 23) & 0xFF) as i32 - 127;
    let m0 = f32::from_bits((bits & 0x007F_FFFF) | 0x3F80_0000);
    let high = m0 >= 1.5;
    let m = if high { m0 * 0.5 } else { m0 };
    let e = if high { e0 + 1 } else { e0 };
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let series = 1.0 + s2 * (1.0 / 3.0 + s2 * (1.0 / 5.0 + s2 * (1.0 / 7.0 + s2 * (1.0 / 9.0))));
    let log2 = e as f32 + s * series * (2.0 / std::f32::consts::LN_2);
    // y in [-128, 0]; i its nearest integer, kept where 2^i is a normal f32.
    let y = -power * log2;
    const ROUND: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer
    let i = ((y + ROUND) - ROUND).max(-126.0);
    let f = (y - i) * std::f32::consts::LN_2;
    let exp = 1.0
        + f * (1.0
            + f * (1.0 / 2.0
                + f * (1.0 / 6.0
                    + f * (1.0 / 24.0 + f * (1.0 / 120.0 + f * (1.0 / 720.0 + f / 5040.0))))));
    // i is whole and in [-126, 0], so adding ROUND leaves it exactly in the low bits: read
    // there, not by `as i32`, whose saturating rules the compiler kept lane by lane.
    let whole = (i + ROUND).to_bits() as i32 - ROUND.to_bits() as i32;
    exp * f32::from_bits(((whole + 127) as u32) << 23)
}

/// `alpha0 (1 + n / scale)^(-power)` for each count n of `counts`, in place.
pub fn visits_alphas(counts: &mut [f32], alpha0: f32, scale: f32, power: f32) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F, checked just above.
        unsafe { visits_alphas_avx512(counts, alpha0, scale, power) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        unsafe { visits_alphas_avx2(counts, alpha0, scale, power) };
        return;
    }
    visits_alphas_plain(counts, alpha0, scale, power);
}

/// Lanes of the widest vector form.
const LANES: usize = 16;

/// In whole vectors of `LANES`, the last one padded: the update asks for about one belief's
/// worth of step sizes at a time (some 30), and the compiled loop left up to 15 of them to
/// scalar code, most of the work. Each lane is computed on its own, so the padding changes
/// no other lane's bits.
#[inline(always)]
fn visits_alphas_plain(counts: &mut [f32], alpha0: f32, scale: f32, power: f32) {
    let one = |n: f32| alpha0 * neg_pow(1.0 + n / scale, power);
    let mut chunks = counts.chunks_exact_mut(LANES);
    for chunk in chunks.by_ref() {
        let lanes: &mut [f32; LANES] = chunk.try_into().expect("a whole chunk");
        for n in lanes.iter_mut() {
            *n = one(*n);
        }
    }
    let rest = chunks.into_remainder();
    if !rest.is_empty() {
        let mut lanes = [0.0f32; LANES];
        lanes[..rest.len()].copy_from_slice(rest);
        for n in lanes.iter_mut() {
            *n = one(*n);
        }
        rest.copy_from_slice(&lanes[..rest.len()]);
    }
}

/// The same loop compiled for AVX2 (and not FMA, which would change the bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn visits_alphas_avx2(counts: &mut [f32], alpha0: f32, scale: f32, power: f32) {
    visits_alphas_plain(counts, alpha0, scale, power);
}

/// The same loop over 16 lanes where the CPU has AVX-512 (again without FMA).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn visits_alphas_avx512(counts: &mut [f32], alpha0: f32, scale: f32, power: f32) {
    visits_alphas_plain(counts, alpha0, scale, power);
}

#[cfg(test)]
mod tests {
    /// Lengths about a whole vector and about none, where padding could go wrong.
    const LENS: [usize; 8] = [0, 1, 15, 16, 17, 31, 33, 1000];

    /// Every vector form this CPU can run gives the scalar loop's bits, at any length.
    #[test]
    fn each_vector_form_gives_the_scalar_bits() {
        let bits = |v: &[f32]| v.iter().map(|a| a.to_bits()).collect::<Vec<_>>();
        let counts: Vec<f32> = (0..1000).map(|i| (i as f32).powf(1.7) * 0.013).collect();
        let mut scalar = counts.clone();
        for n in &mut scalar {
            *n = 0.5 * super::neg_pow(1.0 + *n / 10.0, 0.6);
        }
        for len in LENS {
            let mut v = counts[..len].to_vec();
            super::visits_alphas_plain(&mut v, 0.5, 10.0, 0.6);
            assert_eq!(bits(&v), bits(&scalar[..len]), "padded, {len}");
        }
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                for len in LENS {
                    let mut v = counts[..len].to_vec();
                    // SAFETY: the CPU has AVX2, checked just above.
                    unsafe { super::visits_alphas_avx2(&mut v, 0.5, 10.0, 0.6) };
                    assert_eq!(bits(&v), bits(&scalar[..len]), "AVX2, {len}");
                }
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                for len in LENS {
                    let mut v = counts[..len].to_vec();
                    // SAFETY: the CPU has AVX-512F, checked just above.
                    unsafe { super::visits_alphas_avx512(&mut v, 0.5, 10.0, 0.6) };
                    assert_eq!(bits(&v), bits(&scalar[..len]), "AVX-512, {len}");
                }
            }
        }
    }
}
