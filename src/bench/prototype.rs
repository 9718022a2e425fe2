//! Prototypes of faster GP(FK) prediction, built only from the public API, to measure what a
//! change in `src/kernel.rs` / `src/gp/factor.rs` would gain before anyone makes it:
//!
//! - [`fk_row_one_division`]: the FK kernel row with one division per training sample instead of
//!   one per control point. With `P_m = (1 + gamma/2 s_m)^2 >= 1`,
//!   `sum_m 1/P_m = num / den` where `den = prod_m P_m` and `num` is built up by
//!   `num <- num * P_m + den`, `den <- den * P_m`: every term is positive, so there is no
//!   cancellation, and the products stay far below the f64 range for any realistic gamma.
//! - [`BlockedInverseFactor`]: the triangular solve of the variance with the inverse of every
//!   diagonal block precomputed, so that all of its multiply-adds run in `dgemm` (the current
//!   code solves the 96 x 96 diagonal squares with a scalar loop, row by row).
//!
//! These are measurement aids for `bench scaling --section speed`, not part of the model.

use clearance_core::gp::CholeskyFactor;
use clearance_core::kernel::FeatureMatrix;

/// `c (m x n) = beta c + alpha a (m x k) b (k x n)`, row-major with the given row strides and unit
/// column strides (`b` may be read transposed through `b_strides`).
#[allow(clippy::too_many_arguments)]
pub fn dgemm(
    m: usize,
    k: usize,
    n: usize,
    alpha: f64,
    a: &[f64],
    lda: usize,
    b: &[f64],
    b_strides: (usize, usize),
    beta: f64,
    c: &mut [f64],
    ldc: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(a.len() >= (m - 1) * lda + k, "a too short");
    if k > 0 {
        assert!(
            b.len() > (k - 1) * b_strides.0 + (n - 1) * b_strides.1,
            "b too short"
        );
    }
    assert!(c.len() >= (m - 1) * ldc + n, "c too short");
    // SAFETY: the assertions above show that every element addressed through the dimensions
    // and strides lies inside the slices; `c` is a distinct `&mut`, so it aliases neither input.
    unsafe {
        matrixmultiply::dgemm(
            m,
            k,
            n,
            alpha,
            a.as_ptr(),
            lda as isize,
            1,
            b.as_ptr(),
            b_strides.0 as isize,
            b_strides.1 as isize,
            beta,
            c.as_mut_ptr(),
            ldc as isize,
            1,
        );
    }
}

/// `out[i] = amplitude * sum_m (1 + c s_m)^-2` (the FK kernel row) with one division per
/// sample; `num` and `den` are scratch of at least `train.len()` entries.
pub fn fk_row_one_division(
    train: &FeatureMatrix,
    f: &[f64],
    gamma: f64,
    amplitude: f64,
    out: &mut [f64],
    num: &mut [f64],
    den: &mut [f64],
) {
    let n = train.len();
    let (out, num, den) = (&mut out[..n], &mut num[..n], &mut den[..n]);
    let c = gamma / 2.0;
    num.fill(0.0);
    den.fill(1.0);
    for m in 0..f.len() / 2 {
        let (xs, ys) = (&train.column(2 * m)[..n], &train.column(2 * m + 1)[..n]);
        let (qx, qy) = (f[2 * m], f[2 * m + 1]);
        for i in 0..n {
            let (dx, dy) = (xs[i] - qx, ys[i] - qy);
            let d = 1.0 + c * (dx * dx + dy * dy);
            let p = d * d;
            num[i] = num[i] * p + den[i];
            den[i] *= p;
        }
    }
    for i in 0..n {
        out[i] = amplitude * num[i] / den[i];
    }
}

/// Samples per register block of [`fk_row_fused`].
const LANES: usize = 16;

/// As [`fk_row_one_division`], but all control points of a block of [`LANES`] samples are
/// combined in registers before the one division, so that `num`/`den` never go to memory
/// (one pass over the feature columns per query), with explicit `mul_add`s (one instruction
/// each on a CPU with FMA; the crate builds with `target-cpu=native`).
pub fn fk_row_fused(train: &FeatureMatrix, f: &[f64], gamma: f64, amplitude: f64, out: &mut [f64]) {
    let n = train.len();
    let out = &mut out[..n];
    let c = gamma / 2.0;
    let points = f.len() / 2;
    let columns: Vec<(&[f64], &[f64], f64, f64)> = (0..points)
        .map(|m| {
            (
                &train.column(2 * m)[..n],
                &train.column(2 * m + 1)[..n],
                f[2 * m],
                f[2 * m + 1],
            )
        })
        .collect();
    let full = n - n % LANES;
    for i0 in (0..full).step_by(LANES) {
        let mut num = [0.0f64; LANES];
        let mut den = [1.0f64; LANES];
        for &(xs, ys, qx, qy) in &columns {
            let (xs, ys) = (&xs[i0..i0 + LANES], &ys[i0..i0 + LANES]);
            for l in 0..LANES {
                // explicit fused multiply-adds: rustc never contracts `a * b + c` by itself
                let (dx, dy) = (xs[l] - qx, ys[l] - qy);
                let d = c.mul_add(dx.mul_add(dx, dy * dy), 1.0);
                let p = d * d;
                num[l] = num[l].mul_add(p, den[l]);
                den[l] *= p;
            }
        }
        for l in 0..LANES {
            out[i0 + l] = amplitude * num[l] / den[l];
        }
    }
    for (i, o) in out.iter_mut().enumerate().skip(full) {
        let (mut num, mut den) = (0.0, 1.0);
        for &(xs, ys, qx, qy) in &columns {
            let (dx, dy) = (xs[i] - qx, ys[i] - qy);
            let d = 1.0 + c * (dx * dx + dy * dy);
            let p = d * d;
            num = num * p + den;
            den *= p;
        }
        *o = amplitude * num / den;
    }
}

/// A lower Cholesky factor in row blocks with the inverse of each diagonal block stored, so
/// that `X L^-T` is a sequence of matrix products only.
#[derive(Debug, Clone)]
pub struct BlockedInverseFactor {
    n: usize,
    /// `(start, rows, panel L[s..s+b, 0..s] row-major, inverse of L[s..s+b, s..s+b] row-major)`
    blocks: Vec<(usize, usize, Vec<f64>, Vec<f64>)>,
}

impl BlockedInverseFactor {
    /// Splits `factor` into blocks of `block` rows and inverts each diagonal block.
    pub fn new(factor: &CholeskyFactor, block: usize) -> Self {
        let n = factor.len();
        let l = factor.to_dense();
        let mut blocks = Vec::new();
        let mut s = 0;
        while s < n {
            let b = block.min(n - s);
            let mut panel = vec![0.0; b * s];
            let mut diag = vec![0.0; b * b];
            for r in 0..b {
                panel[r * s..(r + 1) * s].copy_from_slice(&l[(s + r) * n..(s + r) * n + s]);
                diag[r * b..(r + 1) * b].copy_from_slice(&l[(s + r) * n + s..(s + r) * n + s + b]);
            }
            blocks.push((s, b, panel, lower_inverse(&diag, b)));
            s += b;
        }
        Self { n, blocks }
    }

    /// In place, every row `x` of the row-major `rows x n` matrix becomes `x L^-T`; `scratch`
    /// holds at least `rows * block` entries.
    pub fn solve_rows(&self, x: &mut [f64], rows: usize, scratch: &mut Vec<f64>) {
        let n = self.n;
        for (s, b, panel, inv) in &self.blocks {
            let (s, b) = (*s, *b);
            scratch.clear();
            scratch.resize(rows * b, 0.0);
            // t = x[:, s..s+b] - x[:, 0..s] panel^T
            for r in 0..rows {
                scratch[r * b..(r + 1) * b].copy_from_slice(&x[r * n + s..r * n + s + b]);
            }
            if s > 0 {
                dgemm(rows, s, b, -1.0, x, n, panel, (1, s), 1.0, scratch, b);
            }
            // x[:, s..s+b] = t inv^T
            let mut y = vec![0.0; rows * b];
            dgemm(rows, b, b, 1.0, scratch, b, inv, (1, b), 0.0, &mut y, b);
            for r in 0..rows {
                x[r * n + s..r * n + s + b].copy_from_slice(&y[r * b..(r + 1) * b]);
            }
        }
    }
}

/// The inverse of a lower triangular `b x b` matrix (row-major), by forward substitution.
fn lower_inverse(l: &[f64], b: usize) -> Vec<f64> {
    let mut inv = vec![0.0; b * b];
    for col in 0..b {
        for i in col..b {
            let mut v = if i == col { 1.0 } else { 0.0 };
            for j in col..i {
                v -= l[i * b + j] * inv[j * b + col];
            }
            inv[i * b + col] = v / l[i * b + i];
        }
    }
    inv
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use clearance_core::kernel::{Kernel, KernelKind};
    use clearance_core::sampling::uniform_configurations;
    use clearance_core::scenario::paper_arm;

    #[test]
    fn one_division_row_agrees_with_the_kernel() {
        let arm = paper_arm(7);
        let train = uniform_configurations(&arm, 37, 1);
        let fm = FeatureMatrix::new(KernelKind::Fk, &arm, &train);
        let k = Kernel {
            kind: KernelKind::Fk,
            gamma: 0.9,
            amplitude: 1.7,
        };
        let f = KernelKind::Fk.features(&arm, &uniform_configurations(&arm, 1, 2)[0]);
        let (mut a, mut b) = (vec![0.0; 37], vec![0.0; 37]);
        let (mut num, mut den) = (vec![0.0; 37], vec![0.0; 37]);
        k.row(&fm, &f, &mut a);
        fk_row_one_division(&fm, &f, 0.9, 1.7, &mut b, &mut num, &mut den);
        for (x, y) in a.iter().zip(&b) {
            assert_relative_eq!(x, y, max_relative = 1e-13);
        }
        fk_row_fused(&fm, &f, 0.9, 1.7, &mut b);
        for (x, y) in a.iter().zip(&b) {
            assert_relative_eq!(x, y, max_relative = 1e-13);
        }
    }

    #[test]
    fn blocked_inverse_solve_agrees_with_the_factor() {
        let n = 130;
        let a: Vec<f64> = (0..n * n)
            .map(|i| {
                let (r, c) = (i / n, i % n);
                let d = (r as f64 - c as f64) / 9.0;
                (-d * d).exp() + if r == c { 0.5 } else { 0.0 }
            })
            .collect();
        let factor = CholeskyFactor::factorize(&a, n).unwrap();
        let blocked = BlockedInverseFactor::new(&factor, 48);
        let rows = 3;
        let x: Vec<f64> = (0..rows * n).map(|i| (i as f64 * 0.37).sin()).collect();
        let (mut p, mut q) = (x.clone(), x);
        factor.solve_rows(&mut p, rows);
        blocked.solve_rows(&mut q, rows, &mut Vec::new());
        for (u, v) in p.iter().zip(&q) {
            assert_relative_eq!(u, v, epsilon = 1e-10, max_relative = 1e-9);
        }
    }
}
