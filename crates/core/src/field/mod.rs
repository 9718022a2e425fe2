//! The workspace field model: the distance to collision as a smooth minimum of a learned
//! workspace field over points on the arm's boundary.
//!
//! ```text
//! d(q) ~= softmin_tau { g(p) : p in S(q) }
//! ```
//!
//! - `S(q)`: points on the boundaries of the link rectangles placed by forward kinematics
//!   (`edge_points` per long edge, corners included, plus the two short-edge midpoints; 20 per
//!   link on the paper's arm), see `points.rs`.
//! - `g: R^2 -> R`: a bicubic B-spline on a regular grid of spacing `h` covering
//!   `[-R - 2h, R + 2h]^2`, `R` the arm's reach plus its largest half-width, extended linearly
//!   beyond it (`bspline.rs`).
//! - `softmin_tau(g) = m - tau log sum exp(-(g - m) / tau)`, `m = min g` (`softmin.rs`).
//!
//! **Fit** (`fit.rs`): minimise `mean_i (d_hat(q_i) - y_i)^2 + lam c' P c` over the
//! coefficients `c` by L-BFGS, `P` the thin-plate penalty (`penalty.rs`, null space: the
//! affine fields), annealing `tau` through [`FieldSettings::taus`] (default 1, 0.3, 0.1, 0.03,
//! 0.01), each stage warm-started, starting from the constant field `mean(y)`. `lam` is chosen
//! by K-fold cross-validation (`cv.rs`) unless given. The model never sees obstacles, only
//! labels, so any number of obstacles costs the same.
//!
//! **Lower bound** (`conformal.rs`): cross-conformal. The K fold models give out-of-fold
//! residuals `r_i = mu_oof(q_i) - y_i`; `lower_bound(q) = mu(q) - Q_P`, `Q_P` the
//! split-conformal quantile of rank `ceil((n + 1) P)`, optionally per band of predicted
//! distance. Only residuals of configurations drawn like the queries (uniformly within the
//! joint limits) are exchangeable with them: with active sampling, pass a calibration mask
//! that keeps the uniform share ([`FieldModel::fit_with_calibration_mask`]).
//!
//! **Query**: FK, `M` points, 16 coefficients each, one softmin: a few thousand
//! multiply-adds per configuration, independent of the number of samples and of the
//! obstacles. Batches run 4 or 8 configurations at a time in SIMD lanes, the continuation
//! beyond the data from the same kinematics (`query.rs`, `lanes.rs`); the gradients take the
//! scalar path (`eval.rs`).
//!
//! **Determinism**: the same samples and settings give bit-identical coefficients whatever
//! the number of threads: folds are assigned by a seeded shuffle, and every parallel reduction
//! runs over chunks fixed by the sample count, combined in chunk order.
//!
//! **Empty models**: with no samples the field is the constant 0 (the prior);
//! [`FieldModel::predict_mean`] answers its softmin, `-tau ln M` (about -0.05), and [`FieldModel::predict`] is an error, because a
//! lower bound at any confidence needs calibration residuals (see
//! [`residuals_needed`]).

mod bspline;
mod cells;
mod conformal;
mod cv;
mod eval;
mod field_model;
mod fit;
mod lanes;
mod penalty;
mod points;
mod query;
mod settings;
mod snapshot;
mod softmin;
mod support;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod unseen;

pub use bspline::{Grid, MAX_GRID_SIZE};
pub use field_model::{FieldModel, FieldPrediction, FitReport};
pub use fit::FitStats;
pub use settings::{FieldParams, FieldSettings, SmoothingSource};
pub use snapshot::{CalibrationEntry, FieldSnapshot, SNAPSHOT_FORMAT};

/// The least support ([`FieldModel::support`]) for which the field claims a clearance: a
/// configuration whose links pass through a workspace cell that fewer training
/// configurations reached gets no lower bound of the field's own (see [`FieldModel::predict`]).
pub const MIN_SUPPORT: u32 = 2;

/// The fewest calibration residuals for which a lower bound at `confidence` exists: the
/// smallest `n` with `ceil((n + 1) * confidence) <= n` (19 at 0.95, 99 at 0.99). Meaningful
/// for `confidence` in `(0, 1)`.
pub fn residuals_needed(confidence: f64) -> usize {
    conformal::residuals_needed(confidence)
}
