//! The smooth minimum `softmin_tau(g) = m - tau log sum_s exp(-(g_s - m) / tau)`, `m = min g`.
//!
//! Subtracting the minimum keeps every exponent `<= 0` (no overflow) and the sum `>= 1` (no
//! log of 0). Terms with `(g_s - m) / tau > SKIP` are below `exp(-SKIP)`, far below the
//! rounding of a sum that is at least 1, and are left out without calling `exp()`. The weights
//! `w_s = d softmin / d g_s = exp(-(g_s - m) / tau) / sum` are non-negative and sum to 1.
//! `softmin` lies in `[m - tau ln M, m]` for `M` values.

/// Exponents beyond this are dropped (`exp(-40) ~ 4e-18`).
pub(crate) const SKIP: f64 = 40.0;

/// `exp(-x)` for `x` in `[0, SKIP]` (0 beyond), branch-free so that a loop over many values
/// vectorises: `exp(-x) = 2^-n exp(-r)` with `n = round(x / ln 2)`, `r = x - n ln 2` in
/// `[-ln 2 / 2, ln 2 / 2]` (two-part `ln 2`), and a degree-13 Taylor polynomial for `exp(-r)`.
/// Relative error below `1e-15` (tested against `f64::exp`); the same arithmetic on every
/// machine, so fits are reproducible across CPUs and libm versions.
#[inline(always)]
pub(crate) fn exp_neg(x: f64) -> f64 {
    // fdlibm's split of ln 2: the high part has trailing zero bits, so n * LN2_HI is exact
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    const TWO_52: f64 = 4_503_599_627_370_496.0;
    let inside = x < SKIP;
    let x = if inside { x } else { 0.0 };
    let n = (x * LOG2E + 0.5).floor();
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let r = -r;
    // Horner for sum r^k / k!, k = 0..=13
    let mut p = 1.0 / 6_227_020_800.0;
    for d in [
        479_001_600.0,
        39_916_800.0,
        3_628_800.0,
        362_880.0,
        40_320.0,
        5_040.0,
        720.0,
        120.0,
        24.0,
        6.0,
        2.0,
        1.0,
        1.0,
    ] {
        p = p * r + 1.0 / d;
    }
    // 2^-n for n in 0..=58: an exact power of two built from its exponent bits; the biased
    // exponent 1023 - n is read from the mantissa of 2^52 + 1023 - n (no float-to-integer
    // conversion, which would not vectorise below AVX-512)
    let biased = (TWO_52 + (1023.0 - n)).to_bits() & 0x7ff;
    let scale = f64::from_bits(biased << 52);
    if inside {
        p * scale
    } else {
        0.0
    }
}

/// The smooth minimum of `g` (non-empty, finite) at temperature `tau > 0`.
#[inline]
pub(crate) fn softmin(g: &[f64], tau: f64) -> f64 {
    let m = g.iter().copied().fold(f64::INFINITY, f64::min);
    let inv = 1.0 / tau;
    let mut sum = 0.0;
    for &x in g {
        sum += exp_neg((x - m) * inv);
    }
    m - tau * sum.ln()
}

/// The smooth minimum and its weights: `w[s]` receives `d softmin / d g_s` (0 for the dropped
/// terms). `w` must be as long as `g`.
#[inline]
pub(crate) fn softmin_weights(g: &[f64], tau: f64, w: &mut [f64]) -> f64 {
    let m = g.iter().copied().fold(f64::INFINITY, f64::min);
    let inv = 1.0 / tau;
    let mut sum = 0.0;
    for (ws, &x) in w.iter_mut().zip(g) {
        // a branch instead of `exp_neg`'s select: at small temperatures most terms are far
        // from the minimum, and this skips their `exp` (the value is the same)
        let e = (x - m) * inv;
        *ws = if e < SKIP { exp_neg(e) } else { 0.0 };
    }
    for &ws in w.iter() {
        sum += ws;
    }
    let scale = 1.0 / sum;
    for ws in w.iter_mut() {
        *ws *= scale;
    }
    m - tau * sum.ln()
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn exp_neg_matches_the_library_exp() {
        let mut worst = 0.0f64;
        for k in 0..400_000 {
            let x = k as f64 * 1e-4;
            let (a, b) = (exp_neg(x), (-x).exp());
            worst = worst.max(((a - b) / b).abs());
        }
        assert!(worst < 1e-15, "relative error {worst:e}");
        assert_eq!(exp_neg(0.0), 1.0);
        assert_eq!(exp_neg(SKIP), 0.0);
        assert_eq!(exp_neg(f64::INFINITY), 0.0);
        assert_eq!(exp_neg(f64::NAN), 0.0);
    }

    #[test]
    fn the_scale_is_the_power_of_two_of_the_integer_conversion() {
        for n in 0..=58 {
            let n = n as f64;
            let old = f64::from_bits(((1023 - n as i64) as u64) << 52);
            let new =
                f64::from_bits(((4_503_599_627_370_496.0 + (1023.0 - n)).to_bits() & 0x7ff) << 52);
            assert_eq!(old.to_bits(), new.to_bits(), "{n}");
        }
    }

    #[test]
    fn limits_and_bounds() {
        let g = [0.5, 0.2, 3.0, 0.2001];
        // small tau: the minimum; large tau: the mean minus tau ln M
        assert_relative_eq!(softmin(&g, 1e-6), 0.2, epsilon = 1e-5);
        let mean = g.iter().sum::<f64>() / 4.0;
        let big = 1e6;
        assert_relative_eq!(softmin(&g, big), mean - big * 4f64.ln(), epsilon = 1e-4);
        for tau in [0.01, 0.1, 1.0] {
            let s = softmin(&g, tau);
            assert!(s <= 0.2 && s >= 0.2 - tau * 4f64.ln(), "{tau}: {s}");
        }
        // one value: itself
        assert_eq!(softmin(&[1.25], 0.3), 1.25);
        // huge spreads do not overflow
        assert_relative_eq!(softmin(&[-1e300, 1e300], 0.01), -1e300);
    }

    #[test]
    fn weights_sum_to_one_and_are_the_gradient() {
        let g = [0.5, 0.2, 3.0, 0.21, 0.3];
        for tau in [0.01, 0.1, 1.0] {
            let mut w = [0.0; 5];
            let s = softmin_weights(&g, tau, &mut w);
            assert_relative_eq!(s, softmin(&g, tau), epsilon = 1e-15);
            assert_relative_eq!(w.iter().sum::<f64>(), 1.0, epsilon = 1e-14);
            assert!(w.iter().all(|&x| x >= 0.0));
            let h = 1e-7;
            for k in 0..5 {
                let (mut a, mut b) = (g, g);
                a[k] += h;
                b[k] -= h;
                let fd = (softmin(&a, tau) - softmin(&b, tau)) / (2.0 * h);
                assert_relative_eq!(w[k], fd, epsilon = 1e-6);
            }
        }
        // the far value is dropped: exactly zero weight
        let mut w = [0.0; 5];
        softmin_weights(&g, 0.01, &mut w);
        assert_eq!(w[2], 0.0);
    }
}
