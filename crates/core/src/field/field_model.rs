//! [`FieldModel`]: fit, warm-started append, batched queries and gradients.

use super::bspline::Grid;
use super::cells::{self, CellTable};
use super::conformal::{Conformal, Plan};
use super::cv::{assign_folds, CvPlan};
use super::eval::{self, Evaluator};
use super::fit::{anneal, minimise, recentre, Design, FitStats, Objective};
use super::points::BoundaryPoints;
use super::query;
use super::settings::{FieldParams, FieldSettings, SmoothingSource, MIN_CV_SAMPLES};
use super::snapshot::CalibrationEntry;
use super::support::{Beyond, Support};
use crate::cancel::Cancel;
use crate::error::{CoreError, Result};
use crate::model::EstimateGradients;
use crate::robot::Arm;
use rayon::prelude::*;
use std::sync::Arc;

/// Configurations per chunk of a batched query.
const QUERY_CHUNK: usize = 64;
/// Training stencils (samples times boundary points) a fit may hold: 72 bytes each.
const MAX_STENCILS: usize = 1 << 24;
/// Largest label magnitude accepted (squares stay far from overflow).
const MAX_LABEL: f64 = 1e12;

/// Batched answers at one confidence, one entry per configuration.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FieldPrediction {
    /// The model's estimate of the distance.
    pub mean: Vec<f64>,
    /// The spread of the model's errors: the root mean square of the calibration residuals
    /// (out-of-fold errors against the labels) of the configuration's band. A descriptive
    /// number; the bound is `lower_bound`, not `mean - z * std`.
    pub std: Vec<f64>,
    /// The conformal lower bound `mean - Q_P`, less [`FieldModel::contact_margin`] for the
    /// smallest predictions, with the mean capped by the field's continuation where the links
    /// leave the training data ([`FieldModel::predict`]); never above the mean.
    pub lower_bound: Vec<f64>,
}

/// What the optimiser did to build a model (not part of a snapshot: a model rebuilt from one
/// reports zeros).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FitReport {
    /// The fold fits of the cross-validation and calibration, all folds together.
    pub cross_validation: FitStats,
    /// The final fit (or the warm-started refit of an append).
    pub final_fit: FitStats,
}

/// A fitted workspace field model (see the [module docs](super)). Immutable, `Send + Sync`;
/// share it in an `Arc`, and let [`FieldModel::append`] build the next version.
#[derive(Debug, Clone)]
pub struct FieldModel {
    pub(crate) arm: Arc<Arm>,
    pub(crate) settings: FieldSettings,
    pub(crate) params: FieldParams,
    pub(crate) grid: Grid,
    pub(crate) points: BoundaryPoints,
    pub(crate) coefficients: Vec<f64>,
    pub(crate) configurations: Vec<Vec<f64>>,
    pub(crate) distances: Vec<f64>,
    /// Calibration residuals, by sample index (increasing).
    pub(crate) calibration: Vec<CalibrationEntry>,
    pub(crate) report: Box<FitReport>,
    /// Derived from the coefficients and the calibration, for queries (shared by clones).
    pub(crate) tables: Arc<QueryTables>,
}

/// What queries need beyond the coefficients, derived from them and from the calibration.
#[derive(Debug)]
pub(crate) struct QueryTables {
    /// Per-cell lower bounds of the field (`cells::cell_minima`), for skipping far links.
    cell_minima: Vec<f64>,
    /// The coefficients in per-cell power form.
    cells: CellTable,
    /// The calibration residuals, sorted per band.
    conformal: Conformal,
    /// Where the training configurations' links have been.
    pub(crate) support: Support,
}

impl QueryTables {
    fn new(
        grid: &Grid,
        coefficients: &[f64],
        conformal: Conformal,
        arm: &Arm,
        configurations: &[Vec<f64>],
    ) -> Arc<Self> {
        Arc::new(Self {
            cell_minima: cells::cell_minima(grid, coefficients),
            cells: CellTable::new(grid, coefficients),
            conformal,
            support: Support::new(grid, coefficients, arm, configurations, super::MIN_SUPPORT),
        })
    }
}

/// Checks a batch of samples against `arm`.
pub(crate) fn check_samples(arm: &Arm, qs: &[Vec<f64>], ys: &[f64], mask: &[bool]) -> Result<()> {
    let bad = |m: String| Err(CoreError::InvalidTrainingData(m));
    if qs.len() != ys.len() {
        return bad(format!(
            "{} configurations but {} distances",
            qs.len(),
            ys.len()
        ));
    }
    if mask.len() != ys.len() {
        return bad(format!(
            "{} samples but a calibration mask of {}",
            ys.len(),
            mask.len()
        ));
    }
    for (i, q) in qs.iter().enumerate() {
        arm.check_configuration(q)
            .map_err(|e| CoreError::InvalidTrainingData(format!("configuration {i}: {e}")))?;
    }
    if let Some(i) = ys
        .iter()
        .position(|d| !(d.is_finite() && d.abs() <= MAX_LABEL))
    {
        return bad(format!(
            "distance {i} must be a finite number of magnitude at most {MAX_LABEL:e}, got {}",
            ys[i]
        ));
    }
    Ok(())
}

impl FieldModel {
    /// Fits a model to `configurations` and their measured `distances`; every sample enters
    /// the calibration. See [`Self::fit_with_calibration_mask`].
    pub fn fit(
        arm: Arc<Arm>,
        settings: &FieldSettings,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
    ) -> Result<Self> {
        let mask = vec![true; distances.len()];
        Self::fit_with_calibration_mask(arm, settings, configurations, distances, &mask)
    }

    /// [`Self::fit`], stopping with [`CoreError::Cancelled`] soon after `cancel` is raised: it
    /// is checked before every objective evaluation of the L-BFGS runs (the folds' and the
    /// final one) and between the smoothing candidates.
    pub fn fit_cancellable(
        arm: Arc<Arm>,
        settings: &FieldSettings,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        cancel: &Cancel,
    ) -> Result<Self> {
        let mask = vec![true; distances.len()];
        Self::fit_masked(arm, settings, configurations, distances, &mask, cancel)
    }

    /// Fits a model; only samples with `calibrate[i]` give calibration residuals (all samples
    /// train the field). Pass `true` for the configurations drawn uniformly within the joint
    /// limits, `false` for actively chosen ones.
    ///
    /// Steps: cross-validation of the smoothing (unless given) with the K fold models, whose
    /// out-of-fold predictions give the residuals; then the final fit on all samples. With no
    /// samples the model is the constant field 0. Errors on invalid settings (see
    /// [`FieldSettings`]), on mismatched lengths, wrong or non-finite configurations,
    /// non-finite labels, and on training sets too large to hold (samples times boundary
    /// points above 16.7 million).
    pub fn fit_with_calibration_mask(
        arm: Arc<Arm>,
        settings: &FieldSettings,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        calibrate: &[bool],
    ) -> Result<Self> {
        Self::fit_masked(
            arm,
            settings,
            configurations,
            distances,
            calibrate,
            &Cancel::new(),
        )
    }

    /// [`Self::fit_with_calibration_mask`], stopping with [`CoreError::Cancelled`] soon after
    /// `cancel` is raised.
    pub fn fit_masked(
        arm: Arc<Arm>,
        settings: &FieldSettings,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        calibrate: &[bool],
        cancel: &Cancel,
    ) -> Result<Self> {
        let resolved = settings.resolve(&arm)?;
        check_samples(&arm, &configurations, &distances, calibrate)?;
        let (grid, points) = (resolved.grid, resolved.points);
        let mut params = resolved.params;
        let n = distances.len();
        check_size(n, points.len())?;
        if n == 0 {
            let conformal = Conformal::new(&[], &[], &params.bands, params.min_per_band);
            let coefficients = vec![0.0; grid.len()];
            return Ok(Self {
                tables: QueryTables::new(&grid, &coefficients, conformal, &arm, &configurations),
                coefficients,
                arm,
                settings: settings.clone(),
                params,
                grid,
                points,
                configurations,
                distances,
                calibration: vec![],
                report: Box::default(),
            });
        }
        let design = Design::new(&arm, &points, &grid, &configurations);
        let tolerance = settings.cost_tolerance;
        let folds = settings.folds.min(n);
        let cross_validate = settings.smoothing.is_none() && n >= MIN_CV_SAMPLES;
        let mut calibration = Vec::new();
        let mut cv_stats = FitStats::default();
        let mut fold_mean = None;
        if folds >= 2 {
            let candidates = if cross_validate {
                &resolved.candidates[..]
            } else {
                std::slice::from_ref(&params.smoothing)
            };
            let fold_of = assign_folds(n, folds, settings.seed);
            let outcome = CvPlan {
                design: &design,
                grid: &grid,
                labels: &distances,
                fold_of: &fold_of,
                folds,
                candidates,
                taus: &params.taus,
                max_iterations: settings.cv_iterations,
                cost_tolerance: tolerance,
                cancel,
            }
            .run()?;
            params.smoothing = outcome.chosen;
            cv_stats = outcome.stats;
            fold_mean = Some(outcome.fold_mean);
            if cross_validate {
                params.smoothing_source = SmoothingSource::CrossValidated;
                params.cv_scores = outcome.scores;
            }
            for (i, &mu) in outcome.out_of_fold.iter().enumerate() {
                if calibrate[i] {
                    calibration.push(CalibrationEntry {
                        sample: i,
                        prediction: mu,
                        residual: mu - distances[i],
                    });
                }
            }
        }
        let samples: Vec<usize> = (0..n).collect();
        let mean = distances.iter().sum::<f64>() / n as f64;
        let mut objective = Objective {
            design: &design,
            grid: &grid,
            labels: &distances,
            samples: &samples,
            lam: params.smoothing,
            tau: params.tau(),
            cancel,
        };
        // from the fold models' mean at the final temperature when there are folds (they were
        // annealed already), else annealed from the constant field
        let (coefficients, final_fit) = match fold_mean {
            Some(mut start) => {
                recentre(&objective, &mut start);
                minimise(&objective, start, settings.max_iterations, tolerance)
            }
            None => anneal(
                &mut objective,
                vec![mean; grid.len()],
                &params.taus,
                settings.max_iterations,
                tolerance,
            ),
        };
        cancel.check()?;
        let model = Self::assemble(
            arm,
            settings.clone(),
            params,
            grid,
            points,
            coefficients,
            configurations,
            distances,
            calibration,
        )?;
        Ok(model.with_report(FitReport {
            cross_validation: cv_stats,
            final_fit,
        }))
    }

    fn with_report(mut self, report: FitReport) -> Self {
        *self.report = report;
        self
    }

    /// Builds the model from its parts, checking that the coefficients are finite.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn assemble(
        arm: Arc<Arm>,
        settings: FieldSettings,
        params: FieldParams,
        grid: Grid,
        points: BoundaryPoints,
        coefficients: Vec<f64>,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        calibration: Vec<CalibrationEntry>,
    ) -> Result<Self> {
        if coefficients.len() != grid.len() || !coefficients.iter().all(|c| c.is_finite()) {
            return Err(CoreError::InvalidTrainingData(
                "the field fit did not give finite coefficients".into(),
            ));
        }
        let (mu, r): (Vec<f64>, Vec<f64>) = calibration
            .iter()
            .map(|e| (e.prediction, e.residual))
            .unzip();
        let conformal = Conformal::new(&mu, &r, &params.bands, params.min_per_band);
        Ok(Self {
            tables: QueryTables::new(&grid, &coefficients, conformal, &arm, &configurations),
            arm,
            settings,
            params,
            grid,
            points,
            coefficients,
            configurations,
            distances,
            calibration,
            report: Box::default(),
        })
    }

    /// A new model with the samples appended, keeping the newest `max_samples` (all when
    /// `None`); every new sample enters the calibration. See
    /// [`Self::append_with_calibration_mask`].
    pub fn append(
        &self,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        max_samples: Option<usize>,
    ) -> Result<Self> {
        let mask = vec![true; distances.len()];
        self.append_with_calibration_mask(configurations, distances, &mask, max_samples)
    }

    /// [`Self::append`], stopping with [`CoreError::Cancelled`] soon after `cancel` is raised.
    pub fn append_cancellable(
        &self,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        max_samples: Option<usize>,
        cancel: &Cancel,
    ) -> Result<Self> {
        let mask = vec![true; distances.len()];
        self.append_masked(configurations, distances, &mask, max_samples, cancel)
    }

    /// A new model with the samples appended and a warm-started refit: the smoothing is kept
    /// and L-BFGS runs at the final temperature from the current coefficients for at most
    /// [`FieldSettings::append_iterations`] iterations.
    ///
    /// The calibration keeps the residuals of the samples it keeps, and adds, for each new
    /// sample with `calibrate[i]`, the residual of the *current* model, which has not seen it
    /// (a held-out residual from a model with fewer samples, so on the safe side). When the
    /// oldest samples are dropped their residuals go too. A model that is empty, or that had
    /// too few samples to cross-validate and now has enough, is fitted from scratch with
    /// [`Self::fit_with_calibration_mask`] instead. A periodic full fit re-chooses the
    /// smoothing and recomputes the calibration from fold models.
    pub fn append_with_calibration_mask(
        &self,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        calibrate: &[bool],
        max_samples: Option<usize>,
    ) -> Result<Self> {
        let cancel = Cancel::new();
        self.append_masked(configurations, distances, calibrate, max_samples, &cancel)
    }

    /// [`Self::append_with_calibration_mask`], stopping with [`CoreError::Cancelled`] soon
    /// after `cancel` is raised.
    pub fn append_masked(
        &self,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        calibrate: &[bool],
        max_samples: Option<usize>,
        cancel: &Cancel,
    ) -> Result<Self> {
        check_samples(&self.arm, &configurations, &distances, calibrate)?;
        if max_samples == Some(0) {
            return Err(CoreError::InvalidArgument(
                "max_samples must be at least 1".into(),
            ));
        }
        let old = self.len();
        let total = old + distances.len();
        let drop = max_samples.map_or(0, |m| total.saturating_sub(m));
        let new_mu = self.predict_mean(&configurations);
        let mut flags: Vec<bool> = vec![false; old];
        for e in &self.calibration {
            flags[e.sample] = true;
        }
        flags.extend_from_slice(calibrate);
        let mut qs = self.configurations.clone();
        qs.extend(configurations);
        let mut ys = self.distances.clone();
        ys.extend_from_slice(&distances);
        let (qs, ys, flags) = (
            qs.split_off(drop),
            ys.split_off(drop),
            flags.split_off(drop),
        );
        let refit = self.is_empty()
            || (self.params.smoothing_source == SmoothingSource::Default
                && self.settings.smoothing.is_none()
                && ys.len() >= MIN_CV_SAMPLES);
        if refit {
            return Self::fit_masked(self.arm.clone(), &self.settings, qs, ys, &flags, cancel);
        }
        check_size(ys.len(), self.points.len())?;
        let mut calibration: Vec<CalibrationEntry> = self
            .calibration
            .iter()
            .filter(|e| e.sample >= drop)
            .map(|e| CalibrationEntry {
                sample: e.sample - drop,
                ..*e
            })
            .collect();
        for (j, (&mu, &y)) in new_mu.iter().zip(&distances).enumerate() {
            let sample = old + j;
            if calibrate[j] && sample >= drop {
                calibration.push(CalibrationEntry {
                    sample: sample - drop,
                    prediction: mu,
                    residual: mu - y,
                });
            }
        }
        let design = Design::new(&self.arm, &self.points, &self.grid, &qs);
        let samples: Vec<usize> = (0..ys.len()).collect();
        let objective = Objective {
            design: &design,
            grid: &self.grid,
            labels: &ys,
            samples: &samples,
            lam: self.params.smoothing,
            tau: self.params.tau(),
            cancel,
        };
        let tolerance = self.settings.cost_tolerance;
        let (coefficients, final_fit) = minimise(
            &objective,
            self.coefficients.clone(),
            self.settings.append_iterations,
            tolerance,
        );
        cancel.check()?;
        let model = Self::assemble(
            self.arm.clone(),
            self.settings.clone(),
            self.params.clone(),
            self.grid,
            self.points.clone(),
            coefficients,
            qs,
            ys,
            calibration,
        )?;
        Ok(model.with_report(FitReport {
            cross_validation: FitStats::default(),
            final_fit,
        }))
    }

    pub(crate) fn evaluator(&self) -> Evaluator<'_> {
        Evaluator {
            arm: &self.arm,
            points: &self.points,
            grid: &self.grid,
            coefficients: &self.coefficients,
            cell_minima: &self.tables.cell_minima,
            cells: &self.tables.cells,
            tau: self.params.tau(),
        }
    }

    /// Checks that every configuration has one finite angle per joint.
    pub fn check_configurations(&self, configurations: &[Vec<f64>]) -> Result<()> {
        for (i, q) in configurations.iter().enumerate() {
            self.arm
                .check_configuration(q)
                .map_err(|e| CoreError::InvalidConfiguration(format!("configuration {i}: {e}")))?;
        }
        Ok(())
    }

    /// The mean of a batch (parallel over chunks). Configurations are not checked (see
    /// [`Self::check_configurations`]); a wrong length gives a meaningless number, not a
    /// panic.
    pub fn predict_mean(&self, configurations: &[Vec<f64>]) -> Vec<f64> {
        let eval = self.evaluator();
        let mut out = vec![0.0; configurations.len()];
        out.par_chunks_mut(QUERY_CHUNK)
            .zip(configurations.par_chunks(QUERY_CHUNK))
            .for_each(|(o, qs)| query::means(&eval, qs, o));
        out
    }

    /// The means of a batch and, per configuration, the value of the field's continuation
    /// beyond the training data (`+inf` where its links stay in supported cells), from one
    /// batched pass (parallel over chunks). Configurations are not checked.
    fn means_and_continuations(&self, configurations: &[Vec<f64>]) -> (Vec<f64>, Vec<f64>) {
        let eval = self.evaluator();
        let support = &self.tables.support;
        let mut mean = vec![0.0; configurations.len()];
        let mut least = vec![0.0; configurations.len()];
        mean.par_chunks_mut(QUERY_CHUNK)
            .zip(least.par_chunks_mut(QUERY_CHUNK))
            .zip(configurations.par_chunks(QUERY_CHUNK))
            .for_each(|((m, l), qs)| query::answers(&eval, support, qs, m, l));
        (mean, least)
    }

    /// The conformal plan at `confidence`, with [`Self::contact_margin`] added to the offset of
    /// the band that holds the smallest predictions.
    fn bound_plan(&self, confidence: f64) -> Result<Plan> {
        let mut plan = self.tables.conformal.plan(confidence)?;
        let nearest = plan.band(f64::NEG_INFINITY);
        plan.offset[nearest] += self.contact_margin();
        Ok(plan)
    }

    /// What the lower bound subtracts beyond the conformal quantile where the predicted
    /// distance is smallest (the lowest band of [`FieldParams::bands`], or everywhere with one
    /// band): the coverage radius of the boundary points, half the largest gap between
    /// neighbouring points (0.0625 on the paper's arm).
    ///
    /// Why: the model sees the arm only at its boundary points, so a thin obstacle corner can
    /// enter a link between two of them while every point stays outside. A distance field is
    /// 1-Lipschitz, so the least distance over the whole boundary is at most this much below the
    /// least over the points; the calibration residuals see such configurations too, but too
    /// rarely (a few in thousands, near obstacle corners) for the quantile to cover them, and
    /// calling one of them safe is the one error a planner cannot absorb.
    pub fn contact_margin(&self) -> f64 {
        self.points.coverage_radius()
    }

    /// Mean, spread and conformal lower bound at `confidence` for a batch.
    ///
    /// The bound is `min(mean, continuation) - Q`: where a configuration's links pass through
    /// workspace cells that fewer than [`super::MIN_SUPPORT`] training configurations reached
    /// (see [`Self::support`]), the field there was never constrained by a label, so the mean
    /// is replaced by what the field's values at the reached cells allow a distance field
    /// (1-Lipschitz) to be at those cells (`support.rs`): an obstacle beyond the data can be
    /// no nearer than that. Configurations inside the data are unaffected.
    ///
    /// Errors when a configuration is invalid, when `confidence` is outside `(0, 1)`, and
    /// when the model has too few calibration residuals for it (see
    /// [`super::residuals_needed`]): an empty model has none.
    pub fn predict(&self, configurations: &[Vec<f64>], confidence: f64) -> Result<FieldPrediction> {
        self.check_configurations(configurations)?;
        let plan = self.bound_plan(confidence)?;
        let (mean, least) = self.means_and_continuations(configurations);
        Ok(prediction(&plan, mean, &least))
    }

    /// Analytic gradients of the mean with respect to the joint angles (parallel).
    /// Configurations are not checked (see [`Self::check_configurations`]).
    pub fn mean_gradients(&self, configurations: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let eval = self.evaluator();
        configurations
            .par_chunks(QUERY_CHUNK)
            .flat_map_iter(|qs| {
                let mut out = Vec::with_capacity(qs.len());
                eval::mean_gradients(&eval, qs, &mut out);
                out
            })
            .collect()
    }

    /// Gradients of the lower bound at `confidence`. The bound is the mean minus a constant
    /// per band, so within a band this is the mean's gradient; at a band edge (banded
    /// calibration only) the bound steps and has no gradient. Where the continuation beyond
    /// the data is below the mean ([`Self::predict`]) it is the continuation's gradient: the
    /// point that gives it moving away from its source (0 at the floor). Errors as
    /// [`Self::predict`].
    pub fn lower_bound_gradients(
        &self,
        configurations: &[Vec<f64>],
        confidence: f64,
    ) -> Result<Vec<Vec<f64>>> {
        Ok(self
            .lower_bounds_with_gradients(configurations, confidence)?
            .into_iter()
            .map(|(_, g)| g)
            .collect())
    }

    /// The lower bound at `confidence` ([`Self::predict`]) and its gradient
    /// ([`Self::lower_bound_gradients`]) together, the mean and the continuation computed
    /// once. Errors as [`Self::predict`].
    pub fn lower_bounds_with_gradients(
        &self,
        configurations: &[Vec<f64>],
        confidence: f64,
    ) -> Result<Vec<(f64, Vec<f64>)>> {
        let (prediction, gradients) = self.predict_with_gradients(configurations, confidence)?;
        Ok(prediction
            .lower_bound
            .into_iter()
            .zip(gradients.lower_bound)
            .collect())
    }

    /// [`Self::predict`] together with the gradients of the mean
    /// ([`Self::mean_gradients`]) and of the lower bound ([`Self::lower_bound_gradients`]),
    /// the mean and the continuation computed once. Errors as [`Self::predict`].
    pub fn predict_with_gradients(
        &self,
        configurations: &[Vec<f64>],
        confidence: f64,
    ) -> Result<(FieldPrediction, EstimateGradients)> {
        self.check_configurations(configurations)?;
        let plan = self.bound_plan(confidence)?;
        // the answers from the batched pass (the gradient pass computes the means too, summed
        // in another order): they stay those of a query without gradients, bit for bit
        let (mean, least) = self.means_and_continuations(configurations);
        let continuation = self.continuations(configurations);
        let mean_gradient = self.mean_gradients(configurations);
        let bound_gradient = mean
            .iter()
            .zip(&continuation)
            .zip(&mean_gradient)
            .zip(configurations)
            .map(
                |(((&mu, beyond), g), q)| match beyond.filter(|b| b.value < mu) {
                    Some(b) => b.gradient(&self.arm, q),
                    None => g.clone(),
                },
            )
            .collect();
        Ok((
            prediction(&plan, mean, &least),
            EstimateGradients {
                mean: mean_gradient,
                lower_bound: bound_gradient,
            },
        ))
    }

    /// Per configuration, the field's continuation beyond the training data where its links
    /// leave it (`None` where they do not): see [`Self::predict`].
    fn continuations(&self, configurations: &[Vec<f64>]) -> Vec<Option<Beyond>> {
        let support = &self.tables.support;
        configurations
            .par_chunks(QUERY_CHUNK)
            .flat_map_iter(|qs| {
                qs.iter()
                    .map(|q| support.continuation(&self.arm, q))
                    .collect::<Vec<_>>()
            })
            .collect()
    }

    /// The support of each configuration: how many training configurations had a link in the
    /// least-visited workspace cell its links pass through (see [`super::MIN_SUPPORT`]).
    /// Configurations are not checked (see [`Self::check_configurations`]).
    pub fn support(&self, configurations: &[Vec<f64>]) -> Vec<u32> {
        let support = &self.tables.support;
        configurations
            .par_chunks(QUERY_CHUNK)
            .flat_map_iter(|qs| {
                let mut scratch = Vec::new();
                qs.iter()
                    .map(|q| support.of(&self.arm, q, &mut scratch))
                    .collect::<Vec<_>>()
            })
            .collect()
    }

    /// The field `g` itself at workspace points (for plots and diagnostics).
    pub fn field_values(&self, points: &[[f64; 2]]) -> Vec<f64> {
        points
            .iter()
            .map(|&p| self.grid.value(&self.coefficients, p))
            .collect()
    }

    /// The arm the model is defined over.
    pub fn arm(&self) -> &Arc<Arm> {
        &self.arm
    }

    /// The settings as given to the fit.
    pub fn settings(&self) -> &FieldSettings {
        &self.settings
    }

    /// The resolved settings: resolution, smoothing in use and its source, temperatures,
    /// points per link, bands.
    pub fn params(&self) -> &FieldParams {
        &self.params
    }

    /// The coefficient grid.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// The field's coefficients, row-major `size x size` (see [`Grid`]).
    pub fn coefficients(&self) -> &[f64] {
        &self.coefficients
    }

    /// Boundary points per configuration.
    pub fn points_per_configuration(&self) -> usize {
        self.points.len()
    }

    /// Training-set size.
    pub fn len(&self) -> usize {
        self.distances.len()
    }

    /// Whether the model has no samples.
    pub fn is_empty(&self) -> bool {
        self.distances.is_empty()
    }

    /// The training configurations, oldest first.
    pub fn configurations(&self) -> &[Vec<f64>] {
        &self.configurations
    }

    /// The training distances, oldest first.
    pub fn distances(&self) -> &[f64] {
        &self.distances
    }

    /// What the optimiser did to build this model.
    pub fn fit_report(&self) -> FitReport {
        *self.report
    }

    /// Number of calibration residuals available.
    pub fn calibration_len(&self) -> usize {
        self.calibration.len()
    }

    /// The calibration residuals, by sample index.
    pub fn calibration(&self) -> &[CalibrationEntry] {
        &self.calibration
    }
}

fn check_size(n: usize, points: usize) -> Result<()> {
    if n.saturating_mul(points) > MAX_STENCILS {
        return Err(CoreError::InvalidTrainingData(format!(
            "{n} samples of {points} boundary points each exceed the {MAX_STENCILS} points a \
             fit may hold; use fewer samples (max_samples) or fewer edge_points"
        )));
    }
    Ok(())
}

/// The answers at the confidence of `plan` from the means and the continuations' values
/// beyond the data (`+inf` where there is none): per configuration its band's spread, and
/// `min(mean, continuation) - Q` of its band ([`FieldModel::predict`]).
fn prediction(plan: &Plan, mean: Vec<f64>, continuation: &[f64]) -> FieldPrediction {
    let (std, lower_bound) = mean
        .iter()
        .zip(continuation)
        .map(|(&mu, &beyond)| {
            let band = plan.band(mu);
            let capped = mu.min(beyond);
            (plan.rms[band], capped - plan.offset[band])
        })
        .unzip();
    FieldPrediction {
        mean,
        std,
        lower_bound,
    }
}
