//! Where the training data has been: per workspace cell, how many training configurations
//! had a link pass through it.
//!
//! The field learns the obstacles only from labels, and a label says something about the
//! field only where that configuration's links were: where no training configuration ever
//! reached, the fitted field is the thin-plate penalty's extrapolation (it grows linearly
//! away from the data), and an obstacle there is invisible to it. The conformal bound cannot
//! see that either: its residuals come from configurations drawn like the training ones, so
//! a region they rarely reach (an obstacle at the edge of the reach, a slot the arm must be
//! straight to enter) is rare among the residuals too. A planner, though, goes exactly
//! there. So the support of a configuration, the count of its least-visited cell, decides
//! whether the field may claim a clearance for it at all ([`super::MIN_SUPPORT`]).
//!
//! Cells are the field's grid cells (spacing `h`); a link visits the cells of points along
//! its axis at most `h / 2` apart, ends included.

use super::bspline::Grid;
use super::query::PoseLanes;
use crate::robot::{Arm, Link};

/// Visit counts per grid cell, and the field's continuation beyond the visited cells.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Support {
    origin: f64,
    inverse_spacing: f64,
    spacing: f64,
    size: usize,
    counts: Vec<u32>,
    /// Per cell `[value, x, y]`: `value` is `+inf` where at least [`super::MIN_SUPPORT`]
    /// configurations were, else the field's value at the centre `(x, y)` of the supported
    /// cell the continuation comes from (see [`Support::continuation`]), `-inf` when no cell
    /// was supported. One load per look-up, for the batched pass too.
    continuation: Vec<[f64; 3]>,
    /// Every cell within this distance of the base is supported (0 when the base's is not).
    supported_radius: f64,
}

impl Support {
    /// The counts of `configurations` (each one angle per joint of `arm`) on `grid`'s cells
    /// and the continuation of the field of `coefficients` beyond the supported cells.
    pub fn new(
        grid: &Grid,
        coefficients: &[f64],
        arm: &Arm,
        configurations: &[Vec<f64>],
        min_support: u32,
    ) -> Self {
        let (n, h) = (grid.size, grid.spacing);
        let mut support = Self {
            origin: grid.origin,
            inverse_spacing: 1.0 / h,
            spacing: h,
            size: n,
            counts: vec![0; n * n],
            continuation: vec![[f64::INFINITY, 0.0, 0.0]; n * n],
            supported_radius: 0.0,
        };
        let mut cells = Vec::new();
        for q in configurations {
            support.cells_of(arm, q, &mut cells);
            cells.sort_unstable();
            cells.dedup();
            for &c in &cells {
                if let Some(count) = support.counts.get_mut(c) {
                    *count = count.saturating_add(1);
                }
            }
        }
        // every unsupported cell gets a supported source cell by a chamfer propagation (8
        // neighbours, steps h and h sqrt 2, never shorter than the Euclidean distance): the
        // source maximising, as far as the propagation finds, the field's value at its
        // centre less the distance to it; any source gives a valid continuation, the exact
        // distance to it is taken at query time
        let centre = |c: usize| {
            [
                grid.origin + ((c / n) as f64 + 0.5) * h,
                grid.origin + ((c % n) as f64 + 0.5) * h,
            ]
        };
        let mut value = vec![f64::NEG_INFINITY; n * n];
        let mut source = vec![usize::MAX; n * n];
        for c in 0..n * n {
            if support.counts[c] >= min_support {
                value[c] = grid.value(coefficients, centre(c));
                source[c] = c;
            }
        }
        let diagonal = h * std::f64::consts::SQRT_2;
        let mut relax = |c: usize, u: isize, v: isize, step: f64| {
            if u >= 0 && v >= 0 && (u as usize) < n && (v as usize) < n {
                let from = u as usize * n + v as usize;
                if value[from] - step > value[c] {
                    value[c] = value[from] - step;
                    source[c] = source[from];
                }
            }
        };
        for u in 0..n as isize {
            for v in 0..n as isize {
                let c = u as usize * n + v as usize;
                relax(c, u - 1, v - 1, diagonal);
                relax(c, u - 1, v, h);
                relax(c, u - 1, v + 1, diagonal);
                relax(c, u, v - 1, h);
            }
        }
        for u in (0..n as isize).rev() {
            for v in (0..n as isize).rev() {
                let c = u as usize * n + v as usize;
                relax(c, u + 1, v + 1, diagonal);
                relax(c, u + 1, v, h);
                relax(c, u + 1, v - 1, diagonal);
                relax(c, u, v + 1, h);
            }
        }
        // the nearest unsupported cell to the base bounds the radius within which every
        // cell is supported
        let mut radius = f64::INFINITY;
        for (c, &from) in source.iter().enumerate() {
            if support.counts[c] < min_support {
                support.continuation[c] = if from == usize::MAX {
                    [f64::NEG_INFINITY, 0.0, 0.0]
                } else {
                    let [x, y] = centre(from);
                    [grid.value(coefficients, [x, y]), x, y]
                };
                let (u, v) = ((c / n) as f64, (c % n) as f64);
                let lo = [grid.origin + u * h, grid.origin + v * h];
                // the distance from the base to the cell [lo, lo + h] along one axis
                let gap = |lo: f64| {
                    if lo <= 0.0 && 0.0 <= lo + h {
                        0.0
                    } else {
                        lo.abs().min((lo + h).abs())
                    }
                };
                radius = radius.min(gap(lo[0]).hypot(gap(lo[1])));
            }
        }
        support.supported_radius = if radius.is_finite() { radius } else { f64::MAX };
        support
    }

    /// Calls `visit(link index, link, point)` for the points along each link's axis at most
    /// `h / 2` apart, ends included, skipping the links whose two ends lie within `skip_within`
    /// of the base (0: none skipped).
    fn axis_points(
        &self,
        arm: &Arm,
        q: &[f64],
        skip_within: f64,
        mut visit: impl FnMut(usize, &Link, [f64; 2]),
    ) {
        let step = 0.5 * self.spacing;
        let inside = skip_within * skip_within;
        let (mut x, mut y, mut theta) = (0.0f64, 0.0f64, 0.0f64);
        for (i, (link, angle)) in arm.links().iter().zip(q).enumerate() {
            theta += angle;
            let (sin, cos) = theta.sin_cos();
            let (nx, ny) = (x + link.length * cos, y + link.length * sin);
            if !(x * x + y * y < inside && nx * nx + ny * ny < inside) {
                let pieces = (link.length / step).ceil().max(1.0) as usize;
                for k in 0..=pieces {
                    let s = link.length * k as f64 / pieces as f64;
                    visit(i, link, [x + s * cos, y + s * sin]);
                }
            }
            (x, y) = (nx, ny);
        }
    }

    /// The cells `q`'s links pass through, with repeats; a point off the grid gives
    /// `usize::MAX`.
    fn cells_of(&self, arm: &Arm, q: &[f64], out: &mut Vec<usize>) {
        out.clear();
        self.axis_points(arm, q, 0.0, |_, _, p| out.push(self.cell(p)));
    }

    /// The index of the cell holding `p`, `usize::MAX` off the grid.
    #[inline]
    fn cell(&self, p: [f64; 2]) -> usize {
        let u = ((p[0] - self.origin) * self.inverse_spacing).floor();
        let v = ((p[1] - self.origin) * self.inverse_spacing).floor();
        let n = self.size as f64;
        if u >= 0.0 && v >= 0.0 && u < n && v < n {
            u as usize * self.size + v as usize
        } else {
            usize::MAX
        }
    }

    /// The support of `q`: the visit count of the least-visited cell its links pass through.
    pub fn of(&self, arm: &Arm, q: &[f64], scratch: &mut Vec<usize>) -> u32 {
        self.cells_of(arm, q, scratch);
        scratch
            .iter()
            .map(|&c| self.counts.get(c).copied().unwrap_or(0))
            .min()
            .unwrap_or(0)
    }

    /// The least the distance to collision can be where `q`'s links leave the supported
    /// cells, if the field there is what the supported cells' field values allow for a
    /// distance field (1-Lipschitz): over the axis points in unsupported cells, the least of
    /// the source's value (see [`Support::new`]) less the point's distance from the source and
    /// the link's half-width (its rectangle reaches that far from the axis). `None` when every
    /// cell `q` passes through is supported; never below minus the reach (also off the grid).
    pub fn continuation(&self, arm: &Arm, q: &[f64]) -> Option<Beyond> {
        let floor = -arm.reach();
        let mut least: Option<Beyond> = None;
        // a link whose two ends lie inside the disc of supported cells lies inside it (a
        // segment), so its axis points need no look-up
        self.axis_points(arm, q, self.supported_radius, |i, link, p| {
            let here = match self.continuation.get(self.cell(p)) {
                None => Beyond::floor(floor),
                Some(&[value, ..]) if value == f64::INFINITY => return,
                Some(&[value, fx, fy]) => {
                    let (dx, dy) = (p[0] - fx, p[1] - fy);
                    let r = dx.hypot(dy);
                    let value = value - r - 0.5 * link.width;
                    if value <= floor {
                        Beyond::floor(floor)
                    } else {
                        let away = if r > 0.0 { [dx / r, dy / r] } else { [0.0; 2] };
                        Beyond {
                            value,
                            at: Some((i, p, away)),
                        }
                    }
                }
            };
            if least.as_ref().is_none_or(|l| here.value < l.value) {
                least = Some(here);
            }
        });
        least
    }

    /// The value of [`Self::continuation`] (`+inf` where it is `None`) for `L` configurations
    /// side by side, from their links' poses in lanes (the batched pass's kinematics): the same
    /// axis points and look-ups, lane by lane, the distance to the source as
    /// `sqrt(dx^2 + dy^2)` rather than `hypot`. A link is skipped only when its two ends lie
    /// inside the disc of supported cells in every lane (a lane whose link lies inside adds
    /// only supported cells, so nothing).
    #[inline(always)]
    pub(crate) fn continuation_lanes<const L: usize>(
        &self,
        arm: &Arm,
        poses: &[PoseLanes<L>],
    ) -> [f64; L] {
        let floor = -arm.reach();
        let step = 0.5 * self.spacing;
        let inside = self.supported_radius * self.supported_radius;
        let n = self.size as f64;
        let mut least = [f64::INFINITY; L];
        for (link, pose) in arm.links().iter().zip(poses) {
            let mut leaves = false;
            for l in 0..L {
                let near = pose.x[l] * pose.x[l] + pose.y[l] * pose.y[l];
                let far = pose.end_x[l] * pose.end_x[l] + pose.end_y[l] * pose.end_y[l];
                leaves |= !(near < inside && far < inside);
            }
            if !leaves {
                continue;
            }
            let half = 0.5 * link.width;
            let pieces = (link.length / step).ceil().max(1.0) as usize;
            for k in 0..=pieces {
                let s = link.length * k as f64 / pieces as f64;
                // in lanes: the points and their cells (off the grid: cell 0, and the floor)
                let (mut px, mut py) = ([0.0; L], [0.0; L]);
                let mut on = [false; L];
                let mut cell = [0usize; L];
                for l in 0..L {
                    px[l] = pose.x[l] + s * pose.cos[l];
                    py[l] = pose.y[l] + s * pose.sin[l];
                    let u = ((px[l] - self.origin) * self.inverse_spacing).floor();
                    let v = ((py[l] - self.origin) * self.inverse_spacing).floor();
                    on[l] = u >= 0.0 && v >= 0.0 && u < n && v < n;
                    cell[l] = index(if on[l] { u * n + v } else { 0.0 });
                }
                let mut entry = [[0.0; 3]; L];
                for l in 0..L {
                    entry[l] = self.continuation[cell[l]];
                }
                for l in 0..L {
                    let [value, fx, fy] = entry[l];
                    let (dx, dy) = (px[l] - fx, py[l] - fy);
                    let value = value - (dx * dx + dy * dy).sqrt() - half;
                    let here = if on[l] && value > floor { value } else { floor };
                    least[l] = if here < least[l] { here } else { least[l] };
                }
            }
        }
        least
    }
}

/// The integer `x` (exact, in `[0, 2^52)`) as an index, read from the mantissa of `2^52 + x`:
/// branch-free, unlike a saturating float-to-integer conversion.
#[inline(always)]
pub(crate) fn index(x: f64) -> usize {
    const TWO_52: f64 = 4_503_599_627_370_496.0;
    ((TWO_52 + x).to_bits() & ((1 << 52) - 1)) as usize
}

/// The continuation's value at a configuration, and where it is taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Beyond {
    /// The continued lower bound of the distance.
    pub value: f64,
    /// The link and the axis point that give it, and the unit vector from the source to the
    /// point (the value falls along it); `None` at the floor.
    pub at: Option<(usize, [f64; 2], [f64; 2])>,
}

impl Beyond {
    fn floor(floor: f64) -> Self {
        Self {
            value: floor,
            at: None,
        }
    }

    /// The gradient of [`Self::value`] in the joint angles of `q`: the point moves by
    /// `perp(p - joint_j)` per radian of each joint `j` up to its link's, and the value falls
    /// by the component of that along the unit vector from the source.
    pub fn gradient(&self, arm: &Arm, q: &[f64]) -> Vec<f64> {
        let mut g = vec![0.0; q.len()];
        let Some((link, p, u)) = self.at else {
            return g;
        };
        let joints = arm.joint_positions(q);
        for (j, joint) in joints.iter().enumerate().take(link + 1) {
            let dp = [-(p[1] - joint[1]), p[0] - joint[0]];
            g[j] = -(u[0] * dp[0] + u[1] * dp[1]);
        }
        g
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Link;

    fn arm() -> Arm {
        Arm::new(
            vec![
                Link {
                    length: 1.0,
                    width: 0.1
                };
                2
            ],
            None,
        )
        .unwrap()
    }

    fn grid() -> Grid {
        // cells of 0.25 over [-3, 3]^2
        Grid {
            origin: -3.0,
            spacing: 0.25,
            size: 24,
        }
    }

    #[test]
    fn a_configuration_supports_the_cells_it_passes_once_each() {
        let arm = arm();
        let support = Support::new(
            &grid(),
            &vec![0.0; 24 * 24],
            &arm,
            &[vec![0.0, 0.0], vec![0.0, 0.0]],
            1,
        );
        let mut scratch = vec![];
        // the same straight arm twice: every cell on its axis seen by two configurations
        assert_eq!(support.of(&arm, &[0.0, 0.0], &mut scratch), 2);
        // folded back on itself: the same cells, still two
        assert_eq!(
            support.of(&arm, &[0.0, std::f64::consts::PI], &mut scratch),
            2
        );
        // pointing up: only the base cells were visited
        assert_eq!(
            support.of(&arm, &[std::f64::consts::FRAC_PI_2, 0.0], &mut scratch),
            0
        );
        let total: u32 = support.counts.iter().sum();
        // 2 m of arm over 0.25 cells, the base cell on the corner of four: 9 cells, twice
        assert_eq!(total, 2 * 9);
    }

    #[test]
    fn the_quick_exit_agrees_with_the_cell_by_cell_answer() {
        let arm = arm();
        let grid = grid();
        let trained: Vec<Vec<f64>> = (0..40)
            .map(|i| vec![0.15 * i as f64, 0.9 - 0.05 * i as f64])
            .collect();
        let support = Support::new(&grid, &vec![1.0; 24 * 24], &arm, &trained, 1);
        assert!(support.supported_radius > 0.0 && support.supported_radius < 2.0);
        let mut scratch = vec![];
        for i in 0..200 {
            let q = vec![0.031 * i as f64, -1.3 + 0.017 * i as f64];
            let beyond = support.continuation(&arm, &q);
            // none exactly when every cell the links pass through is supported
            assert_eq!(
                beyond.is_none(),
                support.of(&arm, &q, &mut scratch) >= 1,
                "{q:?}: {beyond:?}"
            );
        }
    }

    #[test]
    fn points_off_the_grid_have_no_support() {
        let arm = arm();
        let small = Grid {
            origin: -1.0,
            spacing: 0.25,
            size: 8,
        };
        let support = Support::new(&small, &vec![0.0; 64], &arm, &[vec![0.0, 0.0]], 1);
        let mut scratch = vec![];
        assert_eq!(support.of(&arm, &[0.0, 0.0], &mut scratch), 0);
    }
}
