//! Query-time evaluation of `d_hat(q) = softmin_tau { g(p) : p in S(q) }` and its gradient in
//! `q`, one configuration at a time into caller-owned scratch (no allocation per
//! configuration).
//!
//! Links far from the minimum are skipped without evaluating their points: inside the grid
//! the field over a cell is at least the smallest of the 16 coefficients acting on it, so the
//! minimum of those over a link's bounding box bounds the link's values from below. Links are
//! visited in the order of their bounds, and once a bound exceeds the current minimum by
//! `(SKIP + 1) tau` the remaining links' terms would be dropped by the softmin anyway
//! (`exp(-40)`): the answer is the same, computed over fewer points.
//!
//! Field values come from the per-cell power form ([`CellTable`]); the softmin then computes
//! `exp` only for the values within `SKIP tau` of the minimum (the others are exactly 0 in
//! [`softmin`] too, so the sum is the same). The batch loops are compiled per instruction-set
//! level ([`crate::linalg`]'s dispatch), so the Horner steps fuse where the CPU has FMA.

use super::bspline::Grid;
use super::cells::CellTable;
use super::points::{pull_back, BoundaryPoints};
#[cfg(test)]
use super::softmin::exp_neg;
use super::softmin::{softmin_weights, SKIP};
use crate::linalg::Isa;
use crate::robot::{Arm, MAX_LINKS};

#[cfg(doc)]
use super::softmin::softmin;

/// Everything a query needs, borrowed from the model.
pub(crate) struct Evaluator<'a> {
    pub arm: &'a Arm,
    pub points: &'a BoundaryPoints,
    pub grid: &'a Grid,
    pub coefficients: &'a [f64],
    /// Per-cell lower bounds of the field (`cells::cell_minima`).
    pub cell_minima: &'a [f64],
    /// The coefficients in per-cell power form.
    pub cells: &'a CellTable,
    pub tau: f64,
}

/// Per-thread buffers, sized for one configuration's points.
pub(crate) struct Scratch {
    g: Vec<f64>,
    w: Vec<f64>,
    p: Vec<[f64; 2]>,
    link: Vec<u8>,
}

/// Proximal joint and axis direction of one link.
#[derive(Clone, Copy, Default)]
struct Pose {
    joint: [f64; 2],
    cos: f64,
    sin: f64,
}

impl Evaluator<'_> {
    /// Buffers for this model's point count.
    pub fn scratch(&self) -> Scratch {
        let m = self.points.len();
        Scratch {
            g: vec![0.0; m],
            w: vec![0.0; m],
            p: vec![[0.0; 2]; m],
            link: vec![0; m],
        }
    }

    /// The links' poses and the order in which to visit them (smallest bound first); returns
    /// the number of links.
    #[inline]
    fn plan(
        &self,
        q: &[f64],
        poses: &mut [Pose; MAX_LINKS],
        order: &mut [(f64, u8); MAX_LINKS],
    ) -> usize {
        let (mut x, mut y, mut theta) = (0.0, 0.0, 0.0);
        let mut n = 0;
        for (i, (link, angle)) in self.arm.links().iter().zip(q).enumerate() {
            theta += angle;
            let (sin, cos) = theta.sin_cos();
            poses[i] = Pose {
                joint: [x, y],
                cos,
                sin,
            };
            let (nx, ny) = (x + link.length * cos, y + link.length * sin);
            let half = 0.5 * link.width;
            let lo = [x.min(nx) - half, y.min(ny) - half];
            let hi = [x.max(nx) + half, y.max(ny) + half];
            let bound = self.grid.lower_bound_over(self.cell_minima, lo, hi);
            // insertion sort: at most 32 links
            let mut j = i;
            while j > 0 && order[j - 1].0 > bound {
                order[j] = order[j - 1];
                j -= 1;
            }
            order[j] = (bound, i as u8);
            (x, y) = (nx, ny);
            n = i + 1;
        }
        n
    }

    /// Evaluates the field at link `i`'s points, calling `f(value, point)` for each.
    #[inline(always)]
    fn link_values<I: Isa>(&self, i: usize, pose: Pose, mut f: impl FnMut(f64, [f64; 2])) {
        let (grid, c) = (self.grid, self.coefficients);
        let inv_h = grid.inverse_spacing();
        let Pose { joint, cos, sin } = pose;
        for &[s, o] in self.points.link(i) {
            let p = [joint[0] + s * cos - o * sin, joint[1] + s * sin + o * cos];
            let (u, v) = ((p[0] - grid.origin) * inv_h, (p[1] - grid.origin) * inv_h);
            let value = match self.cells.value_in::<I>(u, v) {
                Some(x) => x,
                None => grid.apply(c, &grid.stencil_scaled(p, inv_h)),
            };
            f(value, p);
        }
    }

    /// The mean at `q` (one angle per joint).
    #[cfg(test)]
    #[inline(always)]
    fn mean_in<I: Isa>(&self, q: &[f64], s: &mut Scratch) -> f64 {
        let mut poses = [Pose::default(); MAX_LINKS];
        let mut order = [(0.0, 0u8); MAX_LINKS];
        let n = self.plan(q, &mut poses, &mut order);
        let margin = (SKIP + 1.0) * self.tau;
        let (mut k, mut m) = (0, f64::INFINITY);
        let g = &mut s.g;
        for &(bound, i) in &order[..n] {
            if bound >= m + margin {
                break;
            }
            self.link_values::<I>(i as usize, poses[i as usize], |v, _| {
                g[k] = v;
                k += 1;
                m = m.min(v);
            });
        }
        if k == 0 {
            return 0.0;
        }
        softmin_near(&mut g[..k], m, self.tau)
    }

    /// The mean at `q` and its gradient with respect to the joint angles into `out`
    /// (length `dof`): the softmin weights times the field gradient at each point, pulled back
    /// through the point Jacobians.
    #[inline(always)]
    fn mean_gradient_in<I: Isa>(&self, q: &[f64], s: &mut Scratch, out: &mut [f64]) -> f64 {
        let mut poses = [Pose::default(); MAX_LINKS];
        let mut order = [(0.0, 0u8); MAX_LINKS];
        let n = self.plan(q, &mut poses, &mut order);
        let margin = (SKIP + 1.0) * self.tau;
        let (mut k, mut m) = (0, f64::INFINITY);
        {
            let (g, p, link) = (&mut s.g, &mut s.p, &mut s.link);
            for &(bound, i) in &order[..n] {
                if bound >= m + margin {
                    break;
                }
                self.link_values::<I>(i as usize, poses[i as usize], |v, x| {
                    g[k] = v;
                    p[k] = x;
                    link[k] = i;
                    k += 1;
                    m = m.min(v);
                });
            }
        }
        out.iter_mut().for_each(|x| *x = 0.0);
        if k == 0 {
            return 0.0;
        }
        let mean = softmin_weights(&s.g[..k], self.tau, &mut s.w[..k]);
        let mut per_link = [([0.0f64; 2], 0.0f64); MAX_LINKS];
        let (grid, c) = (self.grid, self.coefficients);
        for j in 0..k {
            let w = s.w[j];
            if w == 0.0 {
                continue;
            }
            let x = s.p[j];
            let (_, dg) = grid.value_gradient(c, x);
            let f = [w * dg[0], w * dg[1]];
            let entry = &mut per_link[s.link[j] as usize];
            entry.0[0] += f[0];
            entry.0[1] += f[1];
            entry.1 += x[0] * f[1] - x[1] * f[0];
        }
        let dof = self.arm.dof().min(out.len()).min(n);
        pull_back(self.arm, q, &per_link[..dof], &mut out[..dof]);
        mean
    }
}

/// `softmin_tau(g)` given `m = min g`, bit-identical to [`softmin`]: the values are
/// overwritten by their scaled gaps `(g - m) / tau`, compacted to those below `SKIP` (branch
/// free), and `exp` runs over those alone, in their original order.
#[cfg(test)]
#[inline(always)]
fn softmin_near(g: &mut [f64], m: f64, tau: f64) -> f64 {
    let inv = 1.0 / tau;
    let mut n = 0;
    for k in 0..g.len() {
        let x = (g[k] - m) * inv;
        g[n] = x;
        n += usize::from(x < SKIP);
    }
    let mut sum = 0.0;
    for &x in &g[..n] {
        sum += exp_neg(x);
    }
    m - tau * sum.ln()
}

#[cfg(test)]
#[inline(always)]
fn means_in<I: Isa>(eval: &Evaluator<'_>, qs: &[Vec<f64>], out: &mut [f64]) {
    let mut s = eval.scratch();
    for (o, q) in out.iter_mut().zip(qs) {
        *o = eval.mean_in::<I>(q, &mut s);
    }
}

crate::linalg::dispatch! {
    /// The means of `qs` into `out` (same length), at the process's instruction-set level: the
    /// scalar path, the reference of the batched one (`query.rs`).
    #[cfg(test)]
    pub(crate) fn means(eval: &Evaluator<'_>, qs: &[Vec<f64>], out: &mut [f64]) = means_in;
}

#[inline(always)]
fn gradients_in<I: Isa>(eval: &Evaluator<'_>, qs: &[Vec<f64>], out: &mut Vec<Vec<f64>>) {
    let mut s = eval.scratch();
    let dof = eval.arm.dof();
    for q in qs {
        let mut g = vec![0.0; dof];
        eval.mean_gradient_in::<I>(q, &mut s, &mut g);
        out.push(g);
    }
}

crate::linalg::dispatch! {
    /// The mean gradients of `qs`, pushed onto `out`, at the process's instruction-set level.
    pub(crate) fn mean_gradients(eval: &Evaluator<'_>, qs: &[Vec<f64>], out: &mut Vec<Vec<f64>>) = gradients_in;
}

#[cfg(test)]
mod tests {
    use super::super::softmin::softmin;
    use super::*;

    #[test]
    fn softmin_near_is_bit_identical_to_softmin() {
        let base: Vec<f64> = (0..140)
            .map(|k| 0.3 + ((k * 37) % 101) as f64 * 0.013)
            .collect();
        for tau in [1.0, 0.1, 0.01, 0.001] {
            let m = base.iter().copied().fold(f64::INFINITY, f64::min);
            let mut g = base.clone();
            assert_eq!(
                softmin_near(&mut g, m, tau).to_bits(),
                softmin(&base, tau).to_bits(),
                "{tau}"
            );
        }
    }
}
