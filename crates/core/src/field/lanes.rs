//! SIMD lanes over configurations: the arithmetic of a batched query written once over
//! `[f64; L]` arrays (`L` configurations side by side), for LLVM to vectorise at each
//! instruction-set level of [`crate::linalg`]'s dispatch.
//!
//! Nothing here knows the point dimension or the robot: [`sin_cos`] serves any forward
//! kinematics, [`exp_neg`] and [`SoftminLanes`] any point set, and the field's stencils
//! ([`super::bspline::Grid::values_lanes`]) take the points' coordinates as one `[f64; L]` per
//! axis. How a 3D field plugs in: see [`super::query`].
//!
//! **Lane counts.** [`lane_count`] picks 8 lanes at AVX-512 (one `zmm` register of `f64`) and
//! 4 below (two `xmm` or one `ymm`); the tests run every body at every level and lane count.
//!
//! **Numerics.** Everything is branch-free IEEE arithmetic on each lane, so a lane's answer
//! does not depend on its neighbours nor on `L`; fused multiply-adds are those written as
//! `I::mul_add`, as everywhere in the crate.

use super::softmin::{exp_neg, SKIP};
use crate::linalg::Isa;

/// The lanes a query runs with at level `I`: 8 with 512-bit registers, else 4.
#[inline(always)]
pub(crate) const fn lane_count<I: Isa>() -> usize {
    if I::F64_LANES >= 8 {
        8
    } else {
        4
    }
}

/// `1.5 * 2^52`: adding it rounds a number of magnitude below `2^51` to an integer (to
/// nearest, ties to even) held in the low bits of the sum's mantissa.
const ROUNDER: f64 = 6_755_399_441_055_744.0;

// The constants below are fdlibm's, digit for digit (more digits than an f64 holds, so
// clippy's excessive_precision is allowed on them).

/// Cody-Waite split of `pi / 2` (fdlibm's `pio2_1`, `pio2_2`, `pio2_3`): the first two have 33
/// significant bits, so `n * PIO2_1` and `n * PIO2_2` are exact for `|n| < 2^20`.
#[allow(clippy::excessive_precision)]
const PIO2_1: f64 = 1.570_796_326_734_125_614_17e0;
#[allow(clippy::excessive_precision)]
const PIO2_2: f64 = 6.077_100_506_506_192_249_32e-11;
#[allow(clippy::excessive_precision)]
const PIO2_3: f64 = 2.022_266_248_711_166_455_80e-21;

/// The largest `|x|` for which [`sin_cos`] reduces exactly enough (`|n| < 2^20`); larger
/// arguments (never from a checked configuration: at most 32 links of 1000 rad) are passed to
/// the library's `sin_cos`.
pub(crate) const SIN_COS_RANGE: f64 = 1.0e6;

/// `(sin x, cos x)` for every lane, branch-free: `x = n pi/2 + r` with `|r| <= pi/4`, fdlibm's
/// kernel polynomials for `sin r` and `cos r`, and the quadrant `n mod 4` read from the
/// rounded `n`'s bits. Within 4 units in the last place of the library's results for
/// `|x| <= SIN_COS_RANGE` (tested); NaN gives NaN.
#[allow(clippy::excessive_precision)]
#[inline(always)]
pub(crate) fn sin_cos<I: Isa, const L: usize>(x: [f64; L]) -> ([f64; L], [f64; L]) {
    const S: [f64; 6] = [
        -1.666_666_666_666_663_243_48e-1,
        8.333_333_333_322_489_461_24e-3,
        -1.984_126_982_985_794_931_34e-4,
        2.755_731_370_707_006_767_89e-6,
        -2.505_076_025_340_686_341_95e-8,
        1.589_690_995_211_550_102_21e-10,
    ];
    const C: [f64; 6] = [
        4.166_666_666_666_660_190_37e-2,
        -1.388_888_888_887_410_957_49e-3,
        2.480_158_728_947_672_941_78e-5,
        -2.755_731_435_139_066_330_35e-7,
        2.087_572_321_298_174_827_90e-9,
        -1.135_964_755_778_819_482_65e-11,
    ];
    let mut sin = [0.0; L];
    let mut cos = [0.0; L];
    let mut wide = false;
    for l in 0..L {
        let shifted = x[l] * std::f64::consts::FRAC_2_PI + ROUNDER;
        let quadrant = shifted.to_bits();
        let n = shifted - ROUNDER;
        let r = I::mul_add(
            -n,
            PIO2_3,
            I::mul_add(-n, PIO2_2, I::mul_add(-n, PIO2_1, x[l])),
        );
        let z = r * r;
        let sp = I::mul_add(
            z,
            I::mul_add(z, I::mul_add(z, I::mul_add(z, S[5], S[4]), S[3]), S[2]),
            S[1],
        );
        let s = I::mul_add(z * r, I::mul_add(z, sp, S[0]), r);
        // fdlibm's __kernel_cos: 1 - z/2 carried with its rounding error
        let w = z * z;
        let cr = I::mul_add(z, I::mul_add(z, C[2], C[1]), C[0]) * z
            + w * w * I::mul_add(z, I::mul_add(z, C[5], C[4]), C[3]);
        let hz = 0.5 * z;
        let one = 1.0 - hz;
        let c = one + (((1.0 - one) - hz) + z * cr);
        // quadrant q = n mod 4: (s, c), (c, -s), (-s, -c), (-c, s)
        let swap = quadrant & 1 == 1;
        let (a, b) = if swap { (c, s) } else { (s, c) };
        sin[l] = f64::from_bits(a.to_bits() ^ ((quadrant >> 1) & 1) << 63);
        cos[l] = f64::from_bits(b.to_bits() ^ (((quadrant + 1) >> 1) & 1) << 63);
        let reduced = x[l].abs() <= SIN_COS_RANGE;
        wide |= !reduced;
    }
    if wide {
        // out of the reduction's range (or NaN): the library, lane by lane
        for l in 0..L {
            let reduced = x[l].abs() <= SIN_COS_RANGE;
            if !reduced {
                (sin[l], cos[l]) = x[l].sin_cos();
            }
        }
    }
    (sin, cos)
}

/// The smooth minimum `m - tau ln sum exp(-(g - m) / tau)` of `L` value lists side by side:
/// values are pushed one `[f64; L]` at a time (one value of each lane's list), then
/// [`Self::finish`] gives each lane's softmin, as [`super::softmin::softmin`] of its list
/// (the same terms, summed in push order).
pub(crate) struct SoftminLanes<const L: usize> {
    values: Vec<[f64; L]>,
}

impl<const L: usize> SoftminLanes<L> {
    /// Room for `capacity` values per lane.
    pub fn with_capacity(capacity: usize) -> Self {
        Self {
            values: Vec::with_capacity(capacity),
        }
    }

    /// Forgets the values of the last group.
    #[inline(always)]
    pub fn clear(&mut self) {
        self.values.clear();
    }

    /// Adds one value to each lane's list.
    #[inline(always)]
    pub fn push(&mut self, v: [f64; L]) {
        self.values.push(v);
    }

    /// Each lane's softmin at temperature `tau` (`0` for a lane with no values). Terms more
    /// than [`SKIP`] temperatures above a lane's minimum are 0 in [`exp_neg`]; a row of values
    /// where every lane's term is skips its `exp` altogether.
    #[inline(always)]
    pub fn finish(&self, tau: f64) -> [f64; L] {
        let mut m = [f64::INFINITY; L];
        for v in &self.values {
            for l in 0..L {
                // NaN never wins (as `f64::min`)
                m[l] = if v[l] < m[l] { v[l] } else { m[l] };
            }
        }
        let inv = 1.0 / tau;
        let mut sum = [0.0; L];
        for v in &self.values {
            let mut x = [0.0; L];
            let mut near = false;
            for l in 0..L {
                x[l] = (v[l] - m[l]) * inv;
                near |= x[l] < SKIP;
            }
            if near {
                for l in 0..L {
                    sum[l] += exp_neg(x[l]);
                }
            }
        }
        let mut out = [0.0; L];
        for l in 0..L {
            out[l] = if m[l] < f64::INFINITY {
                m[l] - tau * sum[l].ln()
            } else {
                0.0
            };
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::{at_level, Avx2, Baseline, Level};

    #[inline(always)]
    fn sin_cos_8<I: Isa>(x: [f64; 8]) -> ([f64; 8], [f64; 8]) {
        sin_cos::<I, 8>(x)
    }
    crate::linalg::dispatch! {
        fn sin_cos_dispatched(x: [f64; 8]) -> ([f64; 8], [f64; 8]) = sin_cos_8;
    }

    fn ulps(a: f64, b: f64) -> f64 {
        let scale = f64::EPSILON * a.abs().max(b.abs()).max(f64::MIN_POSITIVE);
        (a - b).abs() / scale
    }

    #[test]
    fn sin_cos_matches_the_library_at_every_level() {
        let mut xs: Vec<f64> = (0..20_000)
            .map(|k| (k as f64 * 0.618_034).sin() * 40.0)
            .collect();
        xs.extend((0..2000).map(|k| k as f64 * std::f64::consts::FRAC_PI_4 - 700.0));
        xs.extend([0.0, -0.0, 1e-300, 3.2e4, -3.2e4, 9.9e5, 2e6, -1e9, 1e300]);
        for level in Level::supported() {
            let mut worst = 0.0f64;
            for chunk in xs.chunks(8) {
                let mut x = [0.0; 8];
                x[..chunk.len()].copy_from_slice(chunk);
                let (s, c) = at_level(level, || sin_cos_dispatched(x));
                for l in 0..chunk.len() {
                    let (ws, wc) = x[l].sin_cos();
                    // absolute error near the zeros, where the relative one means nothing
                    let abs = (s[l] - ws).abs().max((c[l] - wc).abs());
                    assert!(abs <= 4.0 * f64::EPSILON, "{level:?} {}: {abs:e}", x[l]);
                    worst = worst.max(ulps(s[l], ws).min(abs / f64::EPSILON));
                    worst = worst.max(ulps(c[l], wc).min(abs / f64::EPSILON));
                }
            }
            assert!(worst <= 4.0, "{level:?}: {worst} ulps");
        }
        let (s, c) = sin_cos::<Baseline, 4>([f64::NAN, f64::INFINITY, 0.5, 1.0]);
        assert!(s[0].is_nan() && c[0].is_nan() && s[1].is_nan());
        assert!(ulps(s[2], 0.5f64.sin()) <= 2.0 && ulps(c[3], 1f64.cos()) <= 2.0);
        assert_eq!(lane_count::<Baseline>(), 4);
        assert_eq!(lane_count::<Avx2>(), 4);
    }

    #[test]
    fn lanes_softmin_is_the_scalar_softmin_of_each_list() {
        let lists: Vec<Vec<f64>> = (0..4)
            .map(|l| {
                (0..140)
                    .map(|k| 0.3 + (((k + 7 * l) * 37) % 101) as f64 * 0.013 * (l + 1) as f64)
                    .collect()
            })
            .collect();
        for tau in [1.0, 0.1, 0.01, 0.001] {
            let mut lanes = SoftminLanes::<4>::with_capacity(140);
            for (((a, b), c), d) in lists[0].iter().zip(&lists[1]).zip(&lists[2]).zip(&lists[3]) {
                lanes.push([*a, *b, *c, *d]);
            }
            let got = lanes.finish(tau);
            for l in 0..4 {
                let want = super::super::softmin::softmin(&lists[l], tau);
                assert_eq!(got[l].to_bits(), want.to_bits(), "{tau} lane {l}");
            }
            lanes.clear();
            assert_eq!(lanes.finish(tau), [0.0; 4]);
        }
    }
}
