//! What the caller may choose ([`FieldSettings`], all with defaults) and what a fit resolved
//! them to ([`FieldParams`]).

use super::bspline::Grid;
use super::points::BoundaryPoints;
use crate::error::{CoreError, Result};
use crate::robot::Arm;

/// The paper's arm (reach 7, half-width 0.1) and the resolution measured on it.
const PAPER_RADIUS: f64 = 7.1;
const PAPER_RESOLUTION: f64 = 0.25;
/// At most this many boundary points per configuration.
pub(crate) const MAX_POINTS: usize = 8192;
/// Cross-validation of the smoothing needs at least this many samples; with fewer the
/// smoothest candidate is used.
pub(crate) const MIN_CV_SAMPLES: usize = 20;

/// How a model should be fitted. Every field has a default ([`FieldSettings::default`]);
/// lengths are in the arm's units, and the defaults of `taus` and `bands` are given for the
/// paper's arm (reach 7, resolution 0.25) and scale with the resolution.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default, deny_unknown_fields))]
pub struct FieldSettings {
    /// Grid spacing `h` of the field (> 0). `None`: `R / 28.4` for `R <= 7.1` and
    /// `max(0.25, R / 60)` beyond, `R` the reach plus the largest half-width (0.25 for the
    /// paper's arm; about 128 coefficients per axis for long arms). At most
    /// [`super::MAX_GRID_SIZE`] coefficients per axis.
    pub resolution: Option<f64>,
    /// Weight `lam` of the thin-plate penalty (> 0). `None`: chosen by cross-validation from
    /// `smoothing_candidates` (with fewer than 20 samples: the largest candidate).
    pub smoothing: Option<f64>,
    /// Candidates for `lam` (each > 0; 1 to 32 of them). Default
    /// `[1e-5, 5e-5, 1e-4, 5e-4, 1e-3]`.
    pub smoothing_candidates: Vec<f64>,
    /// Softmin temperatures of the annealing, in fitting order (each > 0; 1 to 16). The last
    /// is the model's. `None`: `[1, 0.3, 0.1, 0.03, 0.01]` times `h / 0.25`.
    pub taus: Option<Vec<f64>>,
    /// Points on each long edge of a link rectangle, corners included (2 to 1000). `None`:
    /// `ceil(2 L / h) + 1` for a link of length `L`, at least 3 (9 on the paper's arm).
    pub edge_points: Option<usize>,
    /// Folds of the cross-validation and of the calibration (2 to 20; fewer when there are
    /// fewer samples). Default 5.
    pub folds: usize,
    /// Seed of the fold assignment. Default 0.
    pub seed: u64,
    /// L-BFGS iterations of the final fit (1 to 100000): per annealing stage without folds,
    /// of its one stage at the last temperature when it starts from the fold models. Default 60:
    /// measured on the paper's protocol, longer stages lower the training objective but not
    /// the test error (early stopping regularises).
    pub max_iterations: usize,
    /// L-BFGS iterations per stage of the fold fits (1 to 100000). Default 40.
    pub cv_iterations: usize,
    /// L-BFGS iterations of the warm-started refit of [`super::FieldModel::append`]
    /// (1 to 100000). Default 60.
    pub append_iterations: usize,
    /// A stage stops when an iteration lowers the objective by less than this fraction of
    /// the objective's value at the stage's start (>= 0). Default 1e-4.
    pub cost_tolerance: f64,
    /// Edges of the bands of predicted distance for the banded (Mondrian) conformal bound
    /// (finite, strictly increasing; at most 16). `Some(vec![])`: one quantile for all
    /// configurations. `None`: `[0.5, 1.5]` times `h / 0.25` (on the paper's protocol the
    /// banded bound left no in-collision configuration above 0 where one quantile left one).
    pub bands: Option<Vec<f64>>,
    /// Residuals a band must hold before it stands alone (>= 1); at confidence `P` at least
    /// `1 / (1 - P)` in any case. Default 40.
    pub min_per_band: usize,
}

impl Default for FieldSettings {
    fn default() -> Self {
        Self {
            resolution: None,
            smoothing: None,
            smoothing_candidates: vec![1e-5, 5e-5, 1e-4, 5e-4, 1e-3],
            taus: None,
            edge_points: None,
            folds: 5,
            seed: 0,
            max_iterations: 60,
            cv_iterations: 40,
            append_iterations: 60,
            cost_tolerance: 1e-4,
            bands: None,
            min_per_band: 40,
        }
    }
}

/// Where the smoothing in use came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum SmoothingSource {
    /// Given in the settings.
    Given,
    /// Chosen by cross-validation.
    CrossValidated,
    /// Too few samples to cross-validate: the largest candidate.
    Default,
}

/// The settings a model was fitted with, resolved for its arm.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct FieldParams {
    /// Grid spacing `h`.
    pub resolution: f64,
    /// The penalty weight `lam` in use.
    pub smoothing: f64,
    /// Where `smoothing` came from.
    pub smoothing_source: SmoothingSource,
    /// Out-of-fold mean squared error of every candidate tried, `(lam, mse)`; empty unless
    /// cross-validated.
    pub cv_scores: Vec<(f64, f64)>,
    /// The annealing temperatures; the last is the model's.
    pub taus: Vec<f64>,
    /// Points per long edge, per link.
    pub edge_points: Vec<usize>,
    /// Band edges of the conformal bound (empty: one band).
    pub bands: Vec<f64>,
    /// Residuals a band must hold before it stands alone.
    pub min_per_band: usize,
}

impl FieldParams {
    /// The softmin temperature of the model.
    pub fn tau(&self) -> f64 {
        *self.taus.last().unwrap_or(&PAPER_RESOLUTION)
    }

    /// Boundary points per link (`2 * edge_points + 2`).
    pub fn points_per_link(&self) -> Vec<usize> {
        self.edge_points.iter().map(|k| 2 * k + 2).collect()
    }
}

/// The workspace radius `R`: reach plus the largest half-width.
pub(crate) fn workspace_radius(arm: &Arm) -> f64 {
    arm.reach()
        + arm
            .links()
            .iter()
            .map(|l| 0.5 * l.width)
            .fold(0.0, f64::max)
}

/// The coarsest resolution is the workspace radius over this many cells (the default is
/// about 28 on the paper's arm).
pub const MIN_CELLS_PER_RADIUS: f64 = 4.0;

/// The default resolution for `arm` (see [`FieldSettings::resolution`]).
pub(crate) fn default_resolution(arm: &Arm) -> f64 {
    let r = workspace_radius(arm);
    if r <= PAPER_RADIUS {
        r * PAPER_RESOLUTION / PAPER_RADIUS
    } else {
        (r / 60.0).max(PAPER_RESOLUTION)
    }
}

fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

fn invalid(msg: String) -> CoreError {
    CoreError::InvalidArgument(format!("field settings: {msg}"))
}

/// The resolved settings, the grid and the boundary points of an arm.
pub(crate) struct Resolved {
    pub params: FieldParams,
    pub grid: Grid,
    pub points: BoundaryPoints,
    /// Candidates to cross-validate, smallest first (one entry when `smoothing` is given).
    pub candidates: Vec<f64>,
}

impl FieldSettings {
    /// Checks every setting for `arm` (the same checks as a fit) and returns them resolved;
    /// `smoothing` in the result is provisional until a fit chooses it. Cheap: no samples,
    /// no fit.
    pub fn validate(&self, arm: &Arm) -> Result<FieldParams> {
        self.resolve(arm).map(|r| r.params)
    }

    /// Checks every setting and resolves the defaults for `arm`; `smoothing` in the result is
    /// provisional until a fit chooses it.
    /// Boundary points per configuration these settings give on `arm`: what a fit's memory
    /// grows with (with the number of samples). Errors as a fit would on invalid settings.
    pub fn points_per_configuration(&self, arm: &Arm) -> Result<usize> {
        Ok(self.resolve(arm)?.points.len())
    }

    pub(crate) fn resolve(&self, arm: &Arm) -> Result<Resolved> {
        let h = self.resolution.unwrap_or_else(|| default_resolution(arm));
        if !positive(h) {
            return Err(invalid(format!(
                "resolution must be finite and > 0, got {h}"
            )));
        }
        let radius = workspace_radius(arm);
        // coarser, and the grid holds too few cells to represent any obstacle: its answers
        // degenerate (a constant field; at 1e200, values past binary64's range)
        if h > radius / MIN_CELLS_PER_RADIUS {
            return Err(invalid(format!(
                "resolution must be at most the workspace radius / {MIN_CELLS_PER_RADIUS} \
                 ({:.6}, the arm's reach plus half its widest link, over {MIN_CELLS_PER_RADIUS}) \
                 so that the grid resolves the workspace, got {h}",
                radius / MIN_CELLS_PER_RADIUS
            )));
        }
        let grid = Grid::covering(radius, h)?;
        let scale = h / PAPER_RESOLUTION;
        if let Some(lam) = self.smoothing {
            if !positive(lam) {
                return Err(invalid(format!(
                    "smoothing must be finite and > 0, got {lam}"
                )));
            }
        }
        let c = &self.smoothing_candidates;
        if c.is_empty() || c.len() > 32 || !c.iter().all(|&x| positive(x)) {
            return Err(invalid(format!(
                "smoothing_candidates needs 1 to 32 finite values > 0, got {c:?}"
            )));
        }
        let taus = match &self.taus {
            Some(t) => t.clone(),
            None => [1.0, 0.3, 0.1, 0.03, 0.01]
                .iter()
                .map(|t| t * scale)
                .collect(),
        };
        if taus.is_empty() || taus.len() > 16 || !taus.iter().all(|&t| positive(t)) {
            return Err(invalid(format!(
                "taus needs 1 to 16 finite values > 0, got {taus:?}"
            )));
        }
        let edge_points: Vec<usize> = match self.edge_points {
            Some(k) if (2..=1000).contains(&k) => vec![k; arm.dof()],
            Some(k) => return Err(invalid(format!("edge_points must be 2 to 1000, got {k}"))),
            None => arm
                .links()
                .iter()
                .map(|l| ((2.0 * l.length / h).ceil().min(1000.0) as usize + 1).max(3))
                .collect(),
        };
        let total: usize = edge_points.iter().map(|k| 2 * k + 2).sum();
        if total > MAX_POINTS {
            return Err(invalid(format!(
                "{total} boundary points per configuration; at most {MAX_POINTS} are allowed \
                 (use fewer edge_points or a coarser resolution)"
            )));
        }
        if !(2..=20).contains(&self.folds) {
            return Err(invalid(format!(
                "folds must be 2 to 20, got {}",
                self.folds
            )));
        }
        for (name, v) in [
            ("max_iterations", self.max_iterations),
            ("cv_iterations", self.cv_iterations),
            ("append_iterations", self.append_iterations),
        ] {
            if !(1..=100_000).contains(&v) {
                return Err(invalid(format!("{name} must be 1 to 100000, got {v}")));
            }
        }
        if !(self.cost_tolerance.is_finite() && self.cost_tolerance >= 0.0) {
            return Err(invalid(format!(
                "cost_tolerance must be finite and >= 0, got {}",
                self.cost_tolerance
            )));
        }
        let bands = match &self.bands {
            Some(b) => b.clone(),
            None => vec![0.5 * scale, 1.5 * scale],
        };
        let increasing = bands.windows(2).all(|w| w[0] < w[1]);
        if bands.len() > 16 || !bands.iter().all(|b| b.is_finite()) || !increasing {
            return Err(invalid(format!(
                "bands needs at most 16 finite, strictly increasing edges, got {bands:?}"
            )));
        }
        if self.min_per_band == 0 {
            return Err(invalid("min_per_band must be at least 1".into()));
        }
        let mut candidates = match self.smoothing {
            Some(lam) => vec![lam],
            None => c.clone(),
        };
        candidates.sort_by(f64::total_cmp);
        candidates.dedup();
        // with too few samples to cross-validate, the smoothest candidate is the default
        let default_smoothing = *candidates.last().expect("at least one candidate");
        let points = BoundaryPoints::new(arm, &edge_points);
        Ok(Resolved {
            params: FieldParams {
                resolution: h,
                smoothing: default_smoothing,
                smoothing_source: if self.smoothing.is_some() {
                    SmoothingSource::Given
                } else {
                    SmoothingSource::Default
                },
                cv_scores: vec![],
                taus,
                edge_points,
                bands,
                min_per_band: self.min_per_band,
            },
            grid,
            points,
            candidates,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::paper_arm;

    #[test]
    fn defaults_for_the_papers_arm() {
        let r = FieldSettings::default().resolve(&paper_arm(7)).unwrap();
        assert!((r.params.resolution - 0.25).abs() < 1e-12);
        assert_eq!(r.params.points_per_link(), vec![20; 7]);
        assert_eq!(r.points.len(), 140);
        assert_eq!(r.candidates, vec![1e-5, 5e-5, 1e-4, 5e-4, 1e-3]);
        assert_eq!(r.params.smoothing, 1e-3);
        assert!((r.params.tau() - 0.01).abs() < 1e-15);
        assert_eq!(r.grid.size, 62);
    }

    #[test]
    fn long_and_short_arms_keep_a_sane_grid() {
        let long = FieldSettings::default().resolve(&paper_arm(32)).unwrap();
        assert!(long.grid.size <= 130, "{}", long.grid.size);
        let tiny = crate::robot::Arm::uniform(3, 0.1, 0.02).unwrap();
        let short = FieldSettings::default().resolve(&tiny).unwrap();
        assert!((55..=70).contains(&short.grid.size), "{}", short.grid.size);
        assert!(short.params.tau() < 0.001);
    }

    #[test]
    fn bad_settings_are_errors_that_name_the_setting() {
        let arm = paper_arm(7);
        let bad = |s: FieldSettings, word: &str| {
            let e = s.resolve(&arm).err().expect("an error").to_string();
            assert!(e.contains(word), "{e}");
        };
        let d = FieldSettings::default;
        bad(
            FieldSettings {
                resolution: Some(0.0),
                ..d()
            },
            "resolution",
        );
        bad(
            FieldSettings {
                resolution: Some(0.01),
                ..d()
            },
            "400 x 400",
        );
        bad(
            FieldSettings {
                resolution: Some(f64::NAN),
                ..d()
            },
            "resolution",
        );
        bad(
            FieldSettings {
                smoothing: Some(-1.0),
                ..d()
            },
            "smoothing",
        );
        bad(
            FieldSettings {
                smoothing: Some(f64::INFINITY),
                ..d()
            },
            "smoothing",
        );
        bad(
            FieldSettings {
                smoothing_candidates: vec![],
                ..d()
            },
            "candidates",
        );
        bad(
            FieldSettings {
                taus: Some(vec![1.0, 0.0]),
                ..d()
            },
            "taus",
        );
        bad(
            FieldSettings {
                edge_points: Some(1),
                ..d()
            },
            "edge_points",
        );
        bad(FieldSettings { folds: 1, ..d() }, "folds");
        bad(
            FieldSettings {
                max_iterations: 0,
                ..d()
            },
            "max_iterations",
        );
        bad(
            FieldSettings {
                cost_tolerance: -1.0,
                ..d()
            },
            "cost_tolerance",
        );
        bad(
            FieldSettings {
                bands: Some(vec![1.0, 0.5]),
                ..d()
            },
            "bands",
        );
        bad(
            FieldSettings {
                min_per_band: 0,
                ..d()
            },
            "min_per_band",
        );
        let many = FieldSettings {
            edge_points: Some(1000),
            ..d()
        };
        bad(many, "boundary points");
    }
}
