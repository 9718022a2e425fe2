//! Covariance kernels between configurations: the paper's forward-kinematics kernel `fk`, the
//! stacked variant `fk_stacked`, and the `gaussian` kernel on joint angles.
//!
//! A kernel works on *features*: for the FK kernels the stacked control points
//! `[x_0, y_0, ..., x_{M-1}, y_{M-1}]` of a configuration, for the Gaussian kernel the joint
//! angles themselves. Training features are kept column-wise ([`FeatureMatrix`]) so that the
//! kernel row of one query against all samples is a vectorisable loop.
//!
//! With `s_m = |FK_m(q) - FK_m(q')|^2` and `S = sum_m s_m`:
//! - `fk`:         `a * sum_m (1 + gamma/2 s_m)^-2`
//! - `fk_stacked`: `a * (1 + gamma/2 S)^-2`
//! - `gaussian`:   `a * exp(-gamma |q - q'|^2)`

use crate::linalg::{dispatch, dot_in, Isa};
use crate::robot::spatial::MAX_CONTROL_POINTS;
use crate::robot::{Robot, MAX_LINKS};

/// The most features of one configuration: 3D control points, or the planar arm's.
const MAX_FEATURES: usize = if 3 * MAX_CONTROL_POINTS > 2 * MAX_LINKS {
    3 * MAX_CONTROL_POINTS
} else {
    2 * MAX_LINKS
};

/// Which kernel a model uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum KernelKind {
    /// The paper's kernel: a sum over control points of rational-quadratic terms.
    #[default]
    Fk,
    /// One rational-quadratic kernel over the whole stacked control-point vector.
    FkStacked,
    /// A Gaussian (squared-exponential) kernel on the joint angles.
    Gaussian,
}

impl KernelKind {
    /// The name used in the API and the store.
    pub fn as_str(self) -> &'static str {
        match self {
            KernelKind::Fk => "fk",
            KernelKind::FkStacked => "fk_stacked",
            KernelKind::Gaussian => "gaussian",
        }
    }

    /// Length of the feature vector of one configuration of `robot`.
    pub fn feature_dim(self, robot: &Robot) -> usize {
        match self {
            KernelKind::Fk | KernelKind::FkStacked => {
                robot.point_dim() * robot.control_point_count()
            }
            KernelKind::Gaussian => robot.dof(),
        }
    }

    /// Writes the features of `q` into `out` (length [`Self::feature_dim`]).
    pub fn features_into(self, robot: &Robot, q: &[f64], out: &mut [f64]) {
        match self {
            KernelKind::Fk | KernelKind::FkStacked => robot.control_points_into(q, out),
            KernelKind::Gaussian => out.copy_from_slice(q),
        }
    }

    /// The features of `q`.
    pub fn features(self, robot: &Robot, q: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.feature_dim(robot)];
        self.features_into(robot, q, &mut out);
        out
    }

    /// Jacobian of the features with respect to `q`, row-major `feature_dim x dof`.
    pub fn feature_jacobian(self, robot: &Robot, q: &[f64]) -> Vec<f64> {
        match self {
            KernelKind::Fk | KernelKind::FkStacked => robot.control_point_jacobian(q),
            KernelKind::Gaussian => {
                let n = robot.dof();
                let mut eye = vec![0.0; n * n];
                for i in 0..n {
                    eye[i * n + i] = 1.0;
                }
                eye
            }
        }
    }
}

/// Features of many configurations, stored column-wise: `column(d)[i]` is feature `d` of
/// sample `i`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FeatureMatrix {
    dim: usize,
    /// Coordinates per control point (2 planar, 3 in space).
    point_dim: usize,
    len: usize,
    columns: Vec<Vec<f64>>,
    /// The largest norm of a control point over all samples.
    radius: f64,
}

impl FeatureMatrix {
    /// The features of `configurations` under `kind`.
    pub fn new(kind: KernelKind, robot: &Robot, configurations: &[Vec<f64>]) -> Self {
        let dim = kind.feature_dim(robot);
        let mut m = Self {
            dim,
            point_dim: robot.point_dim(),
            len: 0,
            columns: vec![Vec::with_capacity(configurations.len()); dim],
            radius: 0.0,
        };
        m.extend(kind, robot, configurations);
        m
    }

    /// Appends the features of more configurations.
    pub fn extend(&mut self, kind: KernelKind, robot: &Robot, configurations: &[Vec<f64>]) {
        let mut f = vec![0.0; self.dim];
        for q in configurations {
            kind.features_into(robot, q, &mut f);
            for (col, x) in self.columns.iter_mut().zip(&f) {
                col.push(*x);
            }
            self.radius = self.radius.max(point_radius(&f, self.point_dim));
        }
        self.len += configurations.len();
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Feature dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Coordinates per control point (2 for the planar arm, 3 in space).
    pub fn point_dim(&self) -> usize {
        self.point_dim
    }

    /// Feature `d` of every sample.
    pub fn column(&self, d: usize) -> &[f64] {
        &self.columns[d]
    }

    /// The features of sample `i`.
    pub fn row(&self, i: usize) -> Vec<f64> {
        self.columns.iter().map(|c| c[i]).collect()
    }
}

/// A kernel with its shape parameter `gamma` and amplitude `a`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kernel {
    /// Which kernel.
    pub kind: KernelKind,
    /// Coordinates per control point: the width of one `fk` term (2 planar, 3 in space).
    pub point_dim: usize,
    /// Inverse squared length scale.
    pub gamma: f64,
    /// Signal variance factor.
    pub amplitude: f64,
}

impl Kernel {
    /// Number of features that form one FK term (a control point), or the whole vector.
    fn group(&self, dim: usize) -> usize {
        match self.kind {
            KernelKind::Fk => self.point_dim,
            KernelKind::FkStacked | KernelKind::Gaussian => dim,
        }
    }

    /// `k(q, q)`, the same for every configuration (all three kernels are stationary in their
    /// features).
    pub fn diagonal(&self, dim: usize) -> f64 {
        match self.kind {
            KernelKind::Fk => self.amplitude * (dim / self.point_dim) as f64,
            KernelKind::FkStacked | KernelKind::Gaussian => self.amplitude,
        }
    }

    /// The kernel between two feature vectors.
    pub fn value(&self, a: &[f64], b: &[f64]) -> f64 {
        let g = self.group(a.len());
        let c = self.gamma / 2.0;
        let sum: f64 = a
            .chunks(g)
            .zip(b.chunks(g))
            .map(|(x, y)| {
                let s: f64 = x.iter().zip(y).map(|(u, v)| (u - v) * (u - v)).sum();
                match self.kind {
                    KernelKind::Gaussian => (-self.gamma * s).exp(),
                    _ => {
                        let r = 1.0 / (1.0 + c * s);
                        r * r
                    }
                }
            })
            .sum();
        self.amplitude * sum
    }

    /// `out[i] = k(f, sample i)` for every sample of `train`.
    pub fn row(&self, train: &FeatureMatrix, f: &[f64], out: &mut [f64]) {
        kernel_row(self, train, f, out)
    }

    /// `sum_i w_i k(f, sample i)`: the posterior mean's kernel sum. For the FK kernel the row is
    /// never stored (each register block is weighted as it is made); `scratch` is reused for
    /// the other kernels.
    pub fn weighted_sum(
        &self,
        train: &FeatureMatrix,
        f: &[f64],
        weights: &[f64],
        scratch: &mut Vec<f64>,
    ) -> f64 {
        kernel_weighted_sum(self, train, f, weights, scratch)
    }

    /// `sum_i w_i * d k(f, sample i) / d f`, written into `out` (length `f.len()`).
    pub fn weighted_feature_gradient(
        &self,
        train: &FeatureMatrix,
        f: &[f64],
        weights: &[f64],
        out: &mut [f64],
    ) {
        kernel_weighted_feature_gradient(self, train, f, weights, out)
    }

    /// `d k(a, b) / d gamma` for two feature vectors (used by the marginal likelihood).
    pub fn gamma_derivative(&self, a: &[f64], b: &[f64]) -> f64 {
        let g = self.group(a.len());
        let c = self.gamma / 2.0;
        let sum: f64 = a
            .chunks(g)
            .zip(b.chunks(g))
            .map(|(x, y)| {
                let s: f64 = x.iter().zip(y).map(|(u, v)| (u - v) * (u - v)).sum();
                match self.kind {
                    KernelKind::Gaussian => -s * (-self.gamma * s).exp(),
                    _ => {
                        let r = 1.0 / (1.0 + c * s);
                        -s * r * r * r
                    }
                }
            })
            .sum();
        self.amplitude * sum
    }
}

/// The body of [`Kernel::row`].
#[inline(always)]
fn row_in<I: Isa>(kernel: &Kernel, train: &FeatureMatrix, f: &[f64], out: &mut [f64]) {
    let n = train.len();
    let out = &mut out[..n];
    let c = kernel.gamma / 2.0;
    match kernel.kind {
        KernelKind::Fk => {
            let mut slots: [&[f64]; MAX_FEATURES] = [&[]; MAX_FEATURES];
            for (d, slot) in slots.iter_mut().enumerate().take(f.len()) {
                *slot = &train.column(d)[..n];
            }
            let columns = &slots[..f.len()];
            // Each term is 1 / t_m with t_m = (1 + c s_m)^2 <= t_max; a group of G terms is
            // summed over one common denominator of G factors, which must stay finite.
            let group = fk_group(train, f, c);
            let mut start = 0;
            while start < n {
                let len = LANES.min(n - start);
                let mut acc = [0.0; LANES];
                fk_block_of::<I>(train.point_dim, columns, f, c, start, len, group, &mut acc);
                for (o, a) in out[start..start + len].iter_mut().zip(&acc) {
                    *o = kernel.amplitude * a;
                }
                start += len;
            }
        }
        KernelKind::FkStacked | KernelKind::Gaussian => {
            squared_distances::<I>(train, f, out);
            let a = kernel.amplitude;
            if kernel.kind == KernelKind::Gaussian {
                out.iter_mut()
                    .for_each(|s| *s = a * (-kernel.gamma * *s).exp());
            } else {
                out.iter_mut().for_each(|s| {
                    let r = 1.0 / (1.0 + c * *s);
                    *s = a * r * r
                });
            }
        }
    }
}

/// The body of [`Kernel::weighted_sum`].
#[inline(always)]
fn weighted_sum_in<I: Isa>(
    kernel: &Kernel,
    train: &FeatureMatrix,
    f: &[f64],
    weights: &[f64],
    scratch: &mut Vec<f64>,
) -> f64 {
    let n = train.len();
    if kernel.kind != KernelKind::Fk {
        scratch.resize(n, 0.0);
        row_in::<I>(kernel, train, f, scratch);
        return dot_in::<I>(scratch, &weights[..n]);
    }
    let c = kernel.gamma / 2.0;
    let mut slots: [&[f64]; MAX_FEATURES] = [&[]; MAX_FEATURES];
    for (d, slot) in slots.iter_mut().enumerate().take(f.len()) {
        *slot = &train.column(d)[..n];
    }
    let columns = &slots[..f.len()];
    let group = fk_group(train, f, c);
    let mut total = [0.0; LANES];
    let mut start = 0;
    while start < n {
        let len = LANES.min(n - start);
        let mut acc = [0.0; LANES];
        fk_block_of::<I>(train.point_dim, columns, f, c, start, len, group, &mut acc);
        for (t, (a, w)) in total
            .iter_mut()
            .zip(acc.iter().zip(&weights[start..start + len]))
        {
            *t = I::mul_add(*a, *w, *t);
        }
        start += len;
    }
    kernel.amplitude * total.iter().sum::<f64>()
}

/// The body of [`Kernel::weighted_feature_gradient`]: the sums run over the samples in order,
/// as they always did, so that the gradient does not change with the level.
#[inline(always)]
fn weighted_feature_gradient_in<I: Isa>(
    kernel: &Kernel,
    train: &FeatureMatrix,
    f: &[f64],
    weights: &[f64],
    out: &mut [f64],
) {
    let n = train.len();
    let c = kernel.gamma / 2.0;
    out.fill(0.0);
    match kernel.kind {
        KernelKind::Fk => {
            // d/dq_m (1 + c s_m)^-2 = -4 c (q_m - x_m) (1 + c s_m)^-3
            match train.point_dim {
                2 => fk_point_gradients::<2>(kernel, train, f, weights, out),
                _ => fk_point_gradients::<3>(kernel, train, f, weights, out),
            }
        }
        KernelKind::FkStacked | KernelKind::Gaussian => {
            let mut s = vec![0.0; n];
            squared_distances::<I>(train, f, &mut s);
            // per-sample factor: dk/ds
            let factor: Vec<f64> = s
                .iter()
                .zip(weights)
                .map(|(&s, &w)| match kernel.kind {
                    KernelKind::Gaussian => -kernel.gamma * (-kernel.gamma * s).exp() * w,
                    _ => {
                        let r = 1.0 / (1.0 + c * s);
                        -2.0 * c * r * r * r * w
                    }
                })
                .collect();
            for (d, o) in out.iter_mut().enumerate() {
                let col = train.column(d);
                let q = f[d];
                let g: f64 = factor.iter().zip(col).map(|(w, x)| w * (q - x)).sum();
                *o = 2.0 * kernel.amplitude * g;
            }
        }
    }
}

dispatch! {
    fn kernel_row(kernel: &Kernel, train: &FeatureMatrix, f: &[f64], out: &mut [f64]) = row_in;
}

dispatch! {
    fn kernel_weighted_sum(
        kernel: &Kernel,
        train: &FeatureMatrix,
        f: &[f64],
        weights: &[f64],
        scratch: &mut Vec<f64>,
    ) -> f64 = weighted_sum_in;
}

dispatch! {
    fn kernel_weighted_feature_gradient(
        kernel: &Kernel,
        train: &FeatureMatrix,
        f: &[f64],
        weights: &[f64],
        out: &mut [f64],
    ) = weighted_feature_gradient_in;
}

/// The FK kernel's feature gradient, control point by control point of `P` coordinates.
fn fk_point_gradients<const P: usize>(
    kernel: &Kernel,
    train: &FeatureMatrix,
    f: &[f64],
    weights: &[f64],
    out: &mut [f64],
) {
    let n = train.len();
    let c = kernel.gamma / 2.0;
    for m in 0..f.len() / P {
        let cols: [&[f64]; P] = std::array::from_fn(|k| train.column(P * m + k));
        let q: [f64; P] = std::array::from_fn(|k| f[P * m + k]);
        let mut g = [0.0; P];
        for i in 0..n {
            let d: [f64; P] = std::array::from_fn(|k| q[k] - cols[k][i]);
            let s: f64 = d.iter().map(|x| x * x).sum();
            let r = 1.0 / (1.0 + c * s);
            let w = weights[i] * r * r * r;
            for k in 0..P {
                g[k] += w * d[k];
            }
        }
        for k in 0..P {
            out[P * m + k] = -4.0 * c * kernel.amplitude * g[k];
        }
    }
}

/// The largest norm of a control point of `f` (consecutive groups of `point_dim`).
fn point_radius(f: &[f64], point_dim: usize) -> f64 {
    f.chunks(point_dim)
        .map(|p| p.iter().map(|x| x * x).sum::<f64>().sqrt())
        .fold(0.0, f64::max)
}

/// How many FK terms may share one denominator: each term is `1 / t_m` with
/// `t_m = (1 + c s_m)^2 <= t_max`, and a product of that many factors must stay finite.
fn fk_group(train: &FeatureMatrix, f: &[f64], c: f64) -> usize {
    let points = f.len() / train.point_dim;
    let reach = train.radius + point_radius(f, train.point_dim);
    let t_max = (1.0 + c * reach * reach).powi(2).max(2.0);
    ((280.0 / t_max.log10()) as usize).clamp(1, points.max(1))
}

/// Samples per register block of the FK kernel row.
const LANES: usize = 16;

/// [`fk_block`] for control points of `point_dim` coordinates.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn fk_block_of<I: Isa>(
    point_dim: usize,
    columns: &[&[f64]],
    f: &[f64],
    c: f64,
    start: usize,
    len: usize,
    group: usize,
    acc: &mut [f64; LANES],
) {
    match point_dim {
        2 => fk_block::<I, 2>(columns, f, c, start, len, group, acc),
        _ => fk_block::<I, 3>(columns, f, c, start, len, group, acc),
    }
}

/// `acc[l] = sum_m (1 + c |f_m - x_m(start + l)|^2)^-2` for `l < len`, for one register block
/// of samples and control points of `P` coordinates. Divisions dominate this loop, so the
/// terms `1 / t_m` of a group are summed over one common denominator with the recurrence
/// `a/b + 1/t = (a t + b) / (b t)`: one division per `group` terms.
#[inline(always)]
fn fk_block<I: Isa, const P: usize>(
    columns: &[&[f64]],
    f: &[f64],
    c: f64,
    start: usize,
    len: usize,
    group: usize,
    acc: &mut [f64; LANES],
) {
    let points = f.len() / P;
    let term = |m: usize, l: usize| {
        let s: f64 = (0..P)
            .map(|k| {
                let d = columns[P * m + k][start + l] - f[P * m + k];
                d * d
            })
            .sum();
        let t = 1.0 + c * s;
        t * t
    };
    if len < LANES {
        for (l, a) in acc.iter_mut().enumerate().take(len) {
            *a = (0..points).map(|m| 1.0 / term(m, l)).sum();
        }
        return;
    }
    let mut m = 0;
    while m < points {
        let end = (m + group).min(points);
        let mut num = [0.0; LANES];
        let mut den = [1.0; LANES];
        for p in m..end {
            let xs: [&[f64; LANES]; P] = std::array::from_fn(|k| {
                columns[P * p + k][start..start + LANES]
                    .try_into()
                    .expect("block")
            });
            let q: [f64; P] = std::array::from_fn(|k| f[P * p + k]);
            for l in 0..LANES {
                // the last coordinate's square first, the others fused onto it in reverse:
                // for two coordinates `dx^2 + dy^2` as `mul_add(dx, dx, dy * dy)`
                let last = xs[P - 1][l] - q[P - 1];
                let mut s = last * last;
                for k in (0..P - 1).rev() {
                    let d = xs[k][l] - q[k];
                    s = I::mul_add(d, d, s);
                }
                let u = I::mul_add(c, s, 1.0);
                let t = u * u;
                num[l] = I::mul_add(num[l], t, den[l]);
                den[l] *= t;
            }
        }
        for l in 0..LANES {
            acc[l] += num[l] / den[l];
        }
        m = end;
    }
}

/// `out[i] = |f - sample i|^2` over all features.
#[inline(always)]
fn squared_distances<I: Isa>(train: &FeatureMatrix, f: &[f64], out: &mut [f64]) {
    out.fill(0.0);
    for (d, &q) in f.iter().enumerate() {
        for (o, x) in out.iter_mut().zip(train.column(d)) {
            let t = x - q;
            *o = I::mul_add(t, t, *o);
        }
    }
}

/// Chain rule: the gradient with respect to `q` from the gradient with respect to the features
/// and the feature Jacobian (row-major `feature_dim x dof`).
pub fn pull_back(feature_gradient: &[f64], jacobian: &[f64], dof: usize) -> Vec<f64> {
    let mut g = vec![0.0; dof];
    for (r, fg) in feature_gradient.iter().enumerate() {
        for (j, gj) in g.iter_mut().enumerate() {
            *gj += fg * jacobian[r * dof + j];
        }
    }
    g
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::{at_level, Level};
    use crate::robot::Arm;
    use approx::assert_relative_eq;

    fn arm() -> Robot {
        Robot::from(Arm::uniform(4, 1.0, 0.2).unwrap())
    }

    const KINDS: [KernelKind; 3] = [KernelKind::Fk, KernelKind::FkStacked, KernelKind::Gaussian];

    /// `max |a - b| <= tol * max |b|` (norm-wise relative difference).
    fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
        let scale = b.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol * scale)
    }

    #[test]
    fn every_level_agrees_with_the_baseline() {
        for (dof, n) in [
            (1, 5),
            (2, 16),
            (4, 37),
            (7, 500),
            (7, 257),
            (12, 100),
            (32, 33),
        ] {
            let arm = Robot::from(Arm::uniform(dof, 0.8, 0.2).unwrap());
            let train: Vec<Vec<f64>> = (0..n)
                .map(|i| {
                    (0..dof)
                        .map(|j| ((i * 5 + j * 11) as f64).cos() * 2.5)
                        .collect()
                })
                .collect();
            let q: Vec<f64> = (0..dof).map(|j| (j as f64 * 0.7).sin()).collect();
            let weights: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).cos()).collect();
            for kind in KINDS {
                let fm = FeatureMatrix::new(kind, &arm, &train);
                let f = kind.features(&arm, &q);
                for gamma in [0.05, 0.7, 1e4] {
                    let k = Kernel {
                        point_dim: 2,
                        kind,
                        gamma,
                        amplitude: 1.3,
                    };
                    let run = || {
                        let mut row = vec![0.0; n];
                        k.row(&fm, &f, &mut row);
                        let sum = k.weighted_sum(&fm, &f, &weights, &mut Vec::new());
                        let mut grad = vec![0.0; f.len()];
                        k.weighted_feature_gradient(&fm, &f, &weights, &mut grad);
                        (row, sum, grad)
                    };
                    let (row, sum, grad) = at_level(Level::Baseline, run);
                    let abs_sum: f64 = row.iter().zip(&weights).map(|(r, w)| (r * w).abs()).sum();
                    let mut fused = None;
                    for level in Level::supported() {
                        let (r, s, g) = at_level(level, run);
                        let what = format!("{kind:?}, dof {dof}, n {n}, gamma {gamma}, {level:?}");
                        assert!(close(&r, &row, 1e-12), "row: {what}");
                        assert!((s - sum).abs() <= 1e-12 * abs_sum, "sum: {what}");
                        assert!(close(&g, &grad, 1e-12), "gradient: {what}");
                        // the FMA levels do the same operations: the same bits
                        if level >= Level::Avx2 {
                            let bits =
                                |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                            let now = (bits(&r), s.to_bits(), bits(&g));
                            assert_eq!(fused.get_or_insert_with(|| now.clone()), &now, "{what}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn fk_kernel_matches_the_papers_formula() {
        let arm = arm();
        let (q, p) = ([0.1, 0.2, -0.3, 0.4], [0.5, -0.2, 0.1, 0.0]);
        let (fq, fp) = (arm.control_points(&q), arm.control_points(&p));
        let k = Kernel {
            point_dim: 2,
            kind: KernelKind::Fk,
            gamma: 0.7,
            amplitude: 1.3,
        };
        let mut expected = 0.0;
        for m in 0..4 {
            let s = (fq[2 * m] - fp[2 * m]).powi(2) + (fq[2 * m + 1] - fp[2 * m + 1]).powi(2);
            expected += (1.0 + 0.35 * s).powi(-2);
        }
        assert_relative_eq!(k.value(&fq, &fp), 1.3 * expected, epsilon = 1e-12);
        assert_relative_eq!(k.value(&fq, &fq), k.diagonal(8), epsilon = 1e-12);
    }

    #[test]
    fn fk_row_groups_terms_correctly_for_every_arm_length() {
        for dof in [1, 2, 3, 4, 5, 7, 8, 17, 32] {
            let arm = Robot::from(Arm::uniform(dof, 0.8, 0.2).unwrap());
            let train: Vec<Vec<f64>> = (0..37)
                .map(|i| {
                    (0..dof)
                        .map(|j| ((i * 5 + j * 11) as f64).cos() * 2.5)
                        .collect()
                })
                .collect();
            let k = Kernel {
                point_dim: 2,
                kind: KernelKind::Fk,
                gamma: 0.3,
                amplitude: 1.7,
            };
            let fm = FeatureMatrix::new(KernelKind::Fk, &arm, &train);
            let f = arm.control_points(&vec![0.4; dof]);
            let mut row = vec![0.0; 37];
            for gamma in [0.3, 1e6] {
                let k = Kernel { gamma, ..k };
                k.row(&fm, &f, &mut row);
                for (i, t) in train.iter().enumerate() {
                    let expected = k.value(&f, &arm.control_points(t));
                    assert_relative_eq!(row[i], expected, max_relative = 1e-12);
                    assert!(row[i].is_finite());
                }
            }
        }
    }

    #[test]
    fn row_agrees_with_value_and_gradients_with_differences() {
        let arm = arm();
        let train: Vec<Vec<f64>> = (0..9)
            .map(|i| {
                (0..4)
                    .map(|j| ((i * 7 + j * 3) as f64).sin() * 2.0)
                    .collect()
            })
            .collect();
        let q = [0.3, -0.7, 1.1, 0.2];
        let weights: Vec<f64> = (0..9).map(|i| (i as f64 * 0.37).cos()).collect();
        for kind in KINDS {
            let k = Kernel {
                point_dim: 2,
                kind,
                gamma: 0.45,
                amplitude: 0.8,
            };
            let fm = FeatureMatrix::new(kind, &arm, &train);
            let f = kind.features(&arm, &q);
            let mut row = vec![0.0; 9];
            k.row(&fm, &f, &mut row);
            for (i, t) in train.iter().enumerate() {
                assert_relative_eq!(
                    row[i],
                    k.value(&f, &kind.features(&arm, t)),
                    epsilon = 1e-12
                );
            }
            let mut fg = vec![0.0; f.len()];
            k.weighted_feature_gradient(&fm, &f, &weights, &mut fg);
            let g = pull_back(&fg, &kind.feature_jacobian(&arm, &q), 4);
            let weighted = |q: &[f64]| {
                let mut r = vec![0.0; 9];
                k.row(&fm, &kind.features(&arm, q), &mut r);
                r.iter().zip(&weights).map(|(a, b)| a * b).sum::<f64>()
            };
            let h = 1e-6;
            for j in 0..4 {
                let (mut qp, mut qm) = (q, q);
                qp[j] += h;
                qm[j] -= h;
                let fd = (weighted(&qp) - weighted(&qm)) / (2.0 * h);
                assert_relative_eq!(g[j], fd, epsilon = 1e-6, max_relative = 1e-5);
            }
            let (a, b) = (
                kind.features(&arm, &train[0]),
                kind.features(&arm, &train[1]),
            );
            let kp = Kernel {
                gamma: 0.45 + h,
                ..k
            };
            let km = Kernel {
                gamma: 0.45 - h,
                ..k
            };
            let fd = (kp.value(&a, &b) - km.value(&a, &b)) / (2.0 * h);
            assert_relative_eq!(k.gamma_derivative(&a, &b), fd, epsilon = 1e-7);
        }
    }
}
