//! The uniform bicubic B-spline grid that carries the workspace field `g`.
//!
//! Coefficient `(i, j)` (stored row-major at `i * size + j`) belongs to the cubic B-spline
//! centred at `(origin + i h, origin + j h)`. A point with grid coordinate `u = (x - origin) / h`
//! lies in cell `floor(u)` and is influenced by the four coefficients `floor(u) - 1 ..=
//! floor(u) + 2` along each axis, so a point touches `4 x 4 = 16` coefficients.
//!
//! The spline is fully supported on `u` in `[1, size - 2]`. Outside that interval the basis is
//! extended linearly (value and slope of the last supported position), so the field continues
//! as an affine function, as a distance field does, and no index can leave the coefficient
//! table whatever the point.

use super::support::index;
use crate::error::{CoreError, Result};
use crate::linalg::Isa;

/// The largest number of coefficients per axis a grid may have (`400 x 400` in all).
pub const MAX_GRID_SIZE: usize = 400;

/// A square grid of `size x size` B-spline coefficients with spacing `spacing`, the first one
/// centred at `(origin, origin)`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct Grid {
    /// Coordinate (both axes) of coefficient 0's centre.
    pub origin: f64,
    /// Distance between neighbouring coefficient centres (`h`).
    pub spacing: f64,
    /// Coefficients per axis.
    pub size: usize,
}

/// The 16 coefficients that influence one point and their tensor-product weights
/// `wx[a] * wy[b]` for coefficient `base + a * size + b`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Stencil {
    /// Index of the coefficient `(ix - 1, iy - 1)`.
    pub base: u32,
    /// Weights along x.
    pub wx: [f64; 4],
    /// Weights along y.
    pub wy: [f64; 4],
}

/// One axis: the first of the four coefficient indices, the weights and their derivatives with
/// respect to the grid coordinate `u`.
#[derive(Debug, Clone, Copy)]
struct Axis {
    first: usize,
    w: [f64; 4],
    dw: [f64; 4],
}

const SIXTH: f64 = 1.0 / 6.0;

/// Cubic B-spline basis on `t` in `[0, 1]` (multiplications only: no division on the query
/// path).
#[inline(always)]
fn basis(t: f64) -> [f64; 4] {
    let s = 1.0 - t;
    let t2 = t * t;
    let t3 = t2 * t;
    [
        s * s * s * SIXTH,
        0.5 * t3 - t2 + 4.0 * SIXTH,
        -0.5 * t3 + 0.5 * (t2 + t) + SIXTH,
        t3 * SIXTH,
    ]
}

/// [`basis`] as one 4-wide polynomial in `t` (its power form), for loops that keep the four
/// weights in one vector: the same values up to rounding.
#[inline(always)]
fn basis_horner<I: Isa>(t: f64) -> [f64; 4] {
    const P: [[f64; 4]; 4] = [
        [SIXTH, 4.0 * SIXTH, SIXTH, 0.0],
        [-0.5, 0.0, 0.5, 0.0],
        [0.5, -1.0, 0.5, 0.0],
        [-SIXTH, 0.5, -0.5, SIXTH],
    ];
    let mut w = P[3];
    for p in P[..3].iter().rev() {
        for k in 0..4 {
            w[k] = I::mul_add(w[k], t, p[k]);
        }
    }
    w
}

/// Derivatives of [`basis`] with respect to `t`.
#[inline(always)]
fn basis_derivative(t: f64) -> [f64; 4] {
    let s = 1.0 - t;
    let t2 = t * t;
    [
        -0.5 * s * s,
        1.5 * t2 - 2.0 * t,
        -1.5 * t2 + t + 0.5,
        0.5 * t2,
    ]
}

impl Grid {
    /// The grid whose coefficient centres cover `[-radius - 2h, radius + 2h]` on both axes.
    ///
    /// Refuses a non-finite or non-positive spacing or radius, and grids of more than
    /// [`MAX_GRID_SIZE`] coefficients per axis.
    pub fn covering(radius: f64, spacing: f64) -> Result<Self> {
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(CoreError::InvalidArgument(format!(
                "the field resolution must be finite and > 0, got {spacing}"
            )));
        }
        if !(radius.is_finite() && radius > 0.0) {
            return Err(CoreError::InvalidArgument(format!(
                "the field radius must be finite and > 0, got {radius}"
            )));
        }
        let half = radius + 2.0 * spacing;
        let cells = (2.0 * half / spacing).ceil();
        if cells + 1.0 > MAX_GRID_SIZE as f64 {
            let finest = 2.0 * radius / (MAX_GRID_SIZE as f64 - 5.0);
            return Err(CoreError::InvalidArgument(format!(
                "resolution {spacing} needs {} x {0} field coefficients for a workspace of \
                 radius {radius}; at most {MAX_GRID_SIZE} x {MAX_GRID_SIZE} are allowed \
                 (use a resolution of at least {finest:.4})",
                cells + 1.0
            )));
        }
        Ok(Self {
            origin: -half,
            spacing,
            size: cells as usize + 1,
        })
    }

    /// Checks a grid read back from storage.
    pub fn validate(&self) -> Result<()> {
        let ok = self.origin.is_finite()
            && self.spacing.is_finite()
            && self.spacing > 0.0
            && (4..=MAX_GRID_SIZE).contains(&self.size);
        if ok {
            Ok(())
        } else {
            Err(CoreError::InvalidArgument(format!(
                "invalid field grid: origin {}, spacing {}, size {} (size must be 4 to \
                 {MAX_GRID_SIZE})",
                self.origin, self.spacing, self.size
            )))
        }
    }

    /// Number of coefficients, `size^2`.
    pub fn len(&self) -> usize {
        self.size * self.size
    }

    /// Whether the grid has no coefficients (never for a validated grid).
    pub fn is_empty(&self) -> bool {
        self.size == 0
    }

    /// The coordinate interval (both axes) on which the spline is fully supported; outside it
    /// the field is extended linearly.
    pub fn supported(&self) -> (f64, f64) {
        let h = self.spacing;
        (self.origin + h, self.origin + (self.size as f64 - 2.0) * h)
    }

    /// The cell, the position within it and the distance beyond the supported interval of
    /// grid coordinate `u = (x - origin) / h`.
    #[inline(always)]
    fn locate(&self, u: f64) -> (usize, f64, f64) {
        let top = (self.size - 2) as f64;
        // NaN (never produced by validated configurations) lands on the first cell
        let uc = if u >= 1.0 { u.min(top) } else { 1.0 };
        let cell = (uc as usize).min(self.size - 3);
        let beyond = u - uc;
        let beyond = if beyond.is_finite() { beyond } else { 0.0 };
        (cell, uc - cell as f64, beyond)
    }

    /// Weights only (the query path).
    #[inline(always)]
    fn weights(&self, u: f64) -> (usize, [f64; 4]) {
        let (cell, t, beyond) = self.locate(u);
        let mut w = basis(t);
        if beyond != 0.0 {
            let dw = basis_derivative(t);
            for k in 0..4 {
                w[k] += beyond * dw[k];
            }
        }
        (cell - 1, w)
    }

    #[inline(always)]
    fn axis(&self, x: f64) -> Axis {
        let (cell, t, beyond) = self.locate((x - self.origin) * self.inverse_spacing());
        let mut w = basis(t);
        let dw = basis_derivative(t);
        for k in 0..4 {
            w[k] += beyond * dw[k];
        }
        Axis {
            first: cell - 1,
            w,
            dw,
        }
    }

    /// `1 / h`, for [`Self::stencil_scaled`].
    #[inline(always)]
    pub(crate) fn inverse_spacing(&self) -> f64 {
        1.0 / self.spacing
    }

    /// The 16 coefficients and weights that give the field's value at `p`.
    #[inline(always)]
    pub(crate) fn stencil(&self, p: [f64; 2]) -> Stencil {
        self.stencil_scaled(p, self.inverse_spacing())
    }

    /// [`Self::stencil`] with `1 / h` computed once by the caller.
    #[inline(always)]
    pub(crate) fn stencil_scaled(&self, p: [f64; 2], inv_h: f64) -> Stencil {
        let (fx, wx) = self.weights((p[0] - self.origin) * inv_h);
        let (fy, wy) = self.weights((p[1] - self.origin) * inv_h);
        Stencil {
            base: (fx * self.size + fy) as u32,
            wx,
            wy,
        }
    }

    /// The field's value at a stencil: four 4-wide row updates, then one 4-wide dot product
    /// (fixed-size arrays, so the compiler keeps it in vector registers).
    #[inline(always)]
    pub(crate) fn apply(&self, c: &[f64], s: &Stencil) -> f64 {
        let base = s.base as usize;
        let k = self.size;
        let mut acc = [0.0f64; 4];
        for a in 0..4 {
            let start = base + a * k;
            let row: &[f64; 4] = c[start..start + 4].try_into().expect("a stencil row");
            for b in 0..4 {
                acc[b] += s.wx[a] * row[b];
            }
        }
        (acc[0] * s.wy[0] + acc[1] * s.wy[1]) + (acc[2] * s.wy[2] + acc[3] * s.wy[3])
    }

    /// Adds `scale * weight` to the 16 entries of `out` that a stencil touches (the transpose
    /// of [`Self::apply`]).
    #[inline(always)]
    pub(crate) fn scatter(&self, out: &mut [f64], s: &Stencil, scale: f64) {
        let base = s.base as usize;
        let k = self.size;
        let wy = [
            scale * s.wy[0],
            scale * s.wy[1],
            scale * s.wy[2],
            scale * s.wy[3],
        ];
        for a in 0..4 {
            let start = base + a * k;
            let row: &mut [f64; 4] = (&mut out[start..start + 4])
                .try_into()
                .expect("a stencil row");
            for (r, w) in row.iter_mut().zip(&wy) {
                *r += s.wx[a] * w;
            }
        }
    }

    /// The field's values at `L` points side by side, `x[l], y[l]` the coordinates of lane
    /// `l`'s point: the stencil of [`Self::value`], its four rows of four coefficients read per
    /// lane, contiguously, from `c` (small enough to stay in the first-level cache for the
    /// grids of planar arms: 62 x 62 coefficients are 30 KB).
    ///
    /// The positions in the grid are computed in lanes; each lane then forms its `y` weights
    /// as one 4-wide polynomial and its column sums as four 4-wide multiply-adds. Points
    /// beyond the supported square (never a planar arm's own: the grid covers its reach) take
    /// the scalar stencil with its linear extension.
    #[inline(always)]
    pub(crate) fn values_lanes<I: Isa, const L: usize>(
        &self,
        c: &[f64],
        x: [f64; L],
        y: [f64; L],
    ) -> [f64; L] {
        let inv_h = self.inverse_spacing();
        let top = (self.size - 2) as f64;
        let last = (self.size - 3) as f64;
        let k = self.size;
        let (mut cu, mut cv, mut tu, mut tv) = ([0.0; L], [0.0; L], [0.0; L], [0.0; L]);
        let mut outside = false;
        for l in 0..L {
            let u = (x[l] - self.origin) * inv_h;
            let v = (y[l] - self.origin) * inv_h;
            // NaN fails both comparisons
            outside |= !(u >= 1.0 && v >= 1.0 && u <= top && v <= top);
            let (u, v) = (u.max(1.0).min(top), v.max(1.0).min(top));
            cu[l] = u.floor().min(last);
            cv[l] = v.floor().min(last);
            tu[l] = u - cu[l];
            tv[l] = v - cv[l];
        }
        if outside {
            let mut out = [0.0; L];
            for l in 0..L {
                out[l] = self.value(c, [x[l], y[l]]);
            }
            return out;
        }
        let mut wx = [[0.0; L]; 4];
        for l in 0..L {
            let w = basis(tu[l]);
            for a in 0..4 {
                wx[a][l] = w[a];
            }
        }
        // per lane the four column sums times the y weights, one 4-wide vector each
        let mut terms = [[0.0f64; 4]; L];
        for (l, term) in terms.iter_mut().enumerate() {
            let base = index((cu[l] - 1.0) * k as f64 + (cv[l] - 1.0));
            let window = &c[base..base + 3 * k + 4];
            let wy = basis_horner::<I>(tv[l]);
            let mut acc = [0.0f64; 4];
            for (a, wa) in wx.iter().enumerate() {
                let row: &[f64; 4] = window[a * k..a * k + 4].try_into().expect("a row");
                for b in 0..4 {
                    acc[b] = I::mul_add(wa[l], row[b], acc[b]);
                }
            }
            for b in 0..4 {
                term[b] = acc[b] * wy[b];
            }
        }
        let mut out = [0.0; L];
        for l in 0..L {
            let t = terms[l];
            out[l] = (t[0] + t[1]) + (t[2] + t[3]);
        }
        out
    }

    /// The field's value at `p`.
    #[inline(always)]
    pub fn value(&self, c: &[f64], p: [f64; 2]) -> f64 {
        self.apply(c, &self.stencil(p))
    }

    /// A lower bound of the field over the axis-aligned box `[lo, hi]` from per-cell lower
    /// bounds `minima` (see `cells::cell_minima`); `-inf` when the box leaves the supported interval (where the
    /// linear extension has negative weights).
    #[inline]
    pub(crate) fn lower_bound_over(&self, minima: &[f64], lo: [f64; 2], hi: [f64; 2]) -> f64 {
        let inv = self.inverse_spacing();
        let top = (self.size - 2) as f64;
        let u = |x: f64| (x - self.origin) * inv;
        let (u0, u1, v0, v1) = (u(lo[0]), u(hi[0]), u(lo[1]), u(hi[1]));
        if !(u0 >= 1.0 && v0 >= 1.0 && u1 < top && v1 < top) {
            return f64::NEG_INFINITY;
        }
        let k = self.size;
        let mut m = f64::INFINITY;
        for i in u0 as usize..=u1 as usize {
            for &x in &minima[i * k + v0 as usize..=i * k + v1 as usize] {
                m = m.min(x);
            }
        }
        m
    }

    /// The field's value and gradient `(dg/dx, dg/dy)` at `p`. Beyond the supported interval
    /// the slope is that of its edge, consistent with the linear extension.
    #[inline]
    pub fn value_gradient(&self, c: &[f64], p: [f64; 2]) -> (f64, [f64; 2]) {
        let (ax, ay) = (self.axis(p[0]), self.axis(p[1]));
        let k = self.size;
        let base = ax.first * k + ay.first;
        let (mut v, mut gx, mut gy) = (0.0, 0.0, 0.0);
        for a in 0..4 {
            let row = &c[base + a * k..base + a * k + 4];
            let (mut inner, mut dinner) = (0.0, 0.0);
            for ((x, w), dw) in row.iter().zip(&ay.w).zip(&ay.dw) {
                inner += w * x;
                dinner += dw * x;
            }
            v += ax.w[a] * inner;
            gx += ax.dw[a] * inner;
            gy += ax.w[a] * dinner;
        }
        let h = self.spacing;
        (v, [gx / h, gy / h])
    }

    /// The dense design row of `p` (all `size^2` entries), for tests and small references.
    #[cfg(test)]
    pub(crate) fn design_row(&self, p: [f64; 2]) -> Vec<f64> {
        let mut row = vec![0.0; self.len()];
        self.scatter(&mut row, &self.stencil(p), 1.0);
        row
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn grid() -> Grid {
        Grid::covering(2.0, 0.3).unwrap()
    }

    /// Coefficients sampling the affine function `a + b x + c y` at the centres.
    fn affine(g: &Grid, a: f64, b: f64, c: f64) -> Vec<f64> {
        let mut out = vec![0.0; g.len()];
        for i in 0..g.size {
            for j in 0..g.size {
                let x = g.origin + i as f64 * g.spacing;
                let y = g.origin + j as f64 * g.spacing;
                out[i * g.size + j] = a + b * x + c * y;
            }
        }
        out
    }

    fn points() -> Vec<[f64; 2]> {
        let mut v = vec![[0.0, 0.0], [1.234, -0.77], [-2.0, 2.0], [2.4, -2.4]];
        // beyond the supported square: linear extension
        v.extend([[9.0, 0.3], [-7.5, -8.0], [0.1, 30.0]]);
        v
    }

    #[test]
    fn covers_the_workspace_and_refuses_huge_grids() {
        let g = grid();
        let (lo, hi) = g.supported();
        assert!(lo <= -2.0 - 0.3 && hi >= 2.0 + 0.3, "{lo} {hi}");
        assert!(g.origin <= -2.6 && g.origin + (g.size - 1) as f64 * 0.3 >= 2.6);
        // the paper's arm: reach 7 plus half-width 0.1 at h = 0.25
        assert_eq!(Grid::covering(7.1, 0.25).unwrap().size, 62);
        let e = Grid::covering(7.1, 0.001).unwrap_err().to_string();
        assert!(e.contains("400 x 400"), "{e}");
        assert!(Grid::covering(7.1, 0.0).is_err());
        assert!(Grid::covering(7.1, f64::NAN).is_err());
        assert!(Grid::covering(f64::INFINITY, 0.25).is_err());
    }

    #[test]
    fn partition_of_unity_and_non_negative_weights_inside() {
        let g = grid();
        for t in [0.0, 0.1, 0.5, 0.99, 1.0] {
            let w = basis(t);
            assert_relative_eq!(w.iter().sum::<f64>(), 1.0, epsilon = 1e-15);
            assert!(w.iter().all(|&x| x >= 0.0));
            assert_relative_eq!(
                basis_derivative(t).iter().sum::<f64>(),
                0.0,
                epsilon = 1e-15
            );
        }
        for p in points() {
            let row = g.design_row(p);
            assert_relative_eq!(row.iter().sum::<f64>(), 1.0, epsilon = 1e-12);
        }
    }

    #[test]
    fn reproduces_affine_functions_everywhere() {
        let g = grid();
        let c = affine(&g, 0.7, -1.3, 2.1);
        for p in points() {
            let (v, grad) = g.value_gradient(&c, p);
            assert_relative_eq!(v, 0.7 - 1.3 * p[0] + 2.1 * p[1], epsilon = 1e-10);
            assert_relative_eq!(g.value(&c, p), v, epsilon = 1e-12);
            assert_relative_eq!(grad[0], -1.3, epsilon = 1e-10);
            assert_relative_eq!(grad[1], 2.1, epsilon = 1e-10);
        }
    }

    #[test]
    fn gradient_matches_central_differences() {
        let g = grid();
        let c: Vec<f64> = (0..g.len())
            .map(|k| ((k * 7919) % 101) as f64 / 50.0 - 1.0)
            .collect();
        let h = 1e-6;
        for p in points() {
            let (_, grad) = g.value_gradient(&c, p);
            for axis in 0..2 {
                let (mut a, mut b) = (p, p);
                a[axis] += h;
                b[axis] -= h;
                let fd = (g.value(&c, a) - g.value(&c, b)) / (2.0 * h);
                assert_relative_eq!(grad[axis], fd, epsilon = 1e-6, max_relative = 1e-6);
            }
        }
    }

    #[test]
    fn value_is_continuous_across_cells_and_the_support_edge() {
        let g = grid();
        let c: Vec<f64> = (0..g.len()).map(|k| (k as f64 * 0.37).sin()).collect();
        let (lo, hi) = g.supported();
        let x0 = g.origin + 5.0 * g.spacing;
        for x in [x0, lo, hi] {
            let a = g.value(&c, [x - 1e-9, 0.4]);
            let b = g.value(&c, [x + 1e-9, 0.4]);
            assert!((a - b).abs() < 1e-7, "{x}: {a} vs {b}");
        }
    }

    #[test]
    fn scatter_is_the_transpose_of_apply() {
        let g = grid();
        let c: Vec<f64> = (0..g.len()).map(|k| (k as f64 * 0.11).cos()).collect();
        for p in points() {
            let row = g.design_row(p);
            let dense: f64 = row.iter().zip(&c).map(|(a, b)| a * b).sum();
            assert_relative_eq!(dense, g.value(&c, p), epsilon = 1e-12);
        }
    }
}
