//! The exact Gaussian process over configurations: fit, batched prediction of the mean and of
//! the calibrated standard deviation, analytic gradients, incremental appends and the
//! hyperparameter search by the log marginal likelihood.
//!
//! A [`GpModel`] is an immutable value. [`GpModel::append`] returns a new model that shares the
//! old Cholesky rows with its predecessor, so a service can keep answering from the old version
//! while the new one is built, then swap it in.

mod factor;
mod hyper;
mod screen;

pub use factor::CholeskyFactor;
pub use hyper::{fit_hyperparameters, log_marginal_likelihood, FitOptions};
pub use screen::Clearance;

use crate::calibration::Calibration;
use crate::cancel::Cancel;
use crate::error::{CoreError, Result};
use crate::kernel::{pull_back, FeatureMatrix, Kernel, KernelKind};
use crate::linalg::dot;
use crate::robot::Arm;
use crate::sampling::{check_readings, SampleWeights};
use rayon::prelude::*;
use std::sync::Arc;

/// Queries per chunk of a batched prediction: large chunks make the triangular solve's matrix
/// products efficient, but a batch is split into at least two chunks per thread.
const MAX_CHUNK: usize = 256;
const MIN_CHUNK: usize = 16;

/// The chunk size for a batch of `n` queries.
fn chunk_size(n: usize) -> usize {
    let per_thread = n.div_ceil(2 * rayon::current_num_threads().max(1));
    per_thread.clamp(MIN_CHUNK, MAX_CHUNK)
}
/// Rows per block when samples are appended to a non-empty model.
const APPEND_BLOCK: usize = 256;
/// At most this many (most recent) samples are used to compute the calibration.
const CALIBRATION_SAMPLES: usize = 1500;

/// The four numbers that define a GP(kernel): `amplitude * k_gamma(q, q')`, constant prior
/// `mean`, and Gaussian observation noise of standard deviation `noise_std`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct Hyperparameters {
    /// Inverse squared length scale of the kernel.
    pub gamma: f64,
    /// Signal variance factor.
    pub amplitude: f64,
    /// Standard deviation of the observation noise.
    pub noise_std: f64,
    /// Constant prior mean of the distance.
    pub mean: f64,
}

impl Hyperparameters {
    /// Checks that gamma, amplitude, noise and mean lie in their ranges
    /// ([`ranges::GAMMA_RANGE`](crate::ranges::GAMMA_RANGE) and the others).
    pub fn validate(&self) -> Result<()> {
        use crate::ranges::NOISE_STD_RANGE;
        use crate::ranges::{check_range, AMPLITUDE_RANGE, GAMMA_RANGE, MAX_PRIOR_MEAN};
        let checks = [
            ("gamma", self.gamma, GAMMA_RANGE),
            ("amplitude", self.amplitude, AMPLITUDE_RANGE),
            ("noise_std", self.noise_std, NOISE_STD_RANGE),
            ("mean", self.mean, (-MAX_PRIOR_MEAN, MAX_PRIOR_MEAN)),
        ];
        for (what, value, range) in checks {
            check_range(what, value, range)
                .map_err(|e| CoreError::InvalidHyperparameters(e.to_string()))?;
        }
        Ok(())
    }

    /// Hyperparameters for a model without data: unit amplitude, a length scale of about one
    /// link (or one radian), zero mean and the given noise.
    pub fn default_for(kind: KernelKind, arm: &Arm, noise_std: f64) -> Self {
        let link = arm.reach() / arm.dof() as f64;
        let gamma = match kind {
            KernelKind::Fk | KernelKind::FkStacked => 1.0 / (link * link),
            KernelKind::Gaussian => 0.5,
        };
        Self {
            gamma,
            amplitude: 1.0,
            noise_std: if noise_std > 0.0 { noise_std } else { 0.1 },
            mean: 0.0,
        }
    }
}

/// Batched predictions, one entry per configuration.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Prediction {
    /// Posterior mean of the distance.
    pub mean: Vec<f64>,
    /// Calibrated predictive standard deviation of the true distance.
    pub std: Vec<f64>,
    /// The latent posterior standard deviation (the paper's sigma), uncalibrated.
    pub latent_std: Vec<f64>,
}

/// One configuration's prediction with gradients with respect to the joint angles.
#[derive(Debug, Clone, PartialEq)]
pub struct PointPrediction {
    /// Posterior mean.
    pub mean: f64,
    /// Calibrated predictive standard deviation.
    pub std: f64,
    /// Gradient of the mean.
    pub mean_gradient: Vec<f64>,
    /// Gradient of the standard deviation.
    pub std_gradient: Vec<f64>,
}

impl PointPrediction {
    /// `mean - z * std`.
    pub fn lower_bound(&self, z: f64) -> f64 {
        self.mean - z * self.std
    }

    /// Gradient of `mean - z * std`.
    pub fn lower_bound_gradient(&self, z: f64) -> Vec<f64> {
        self.mean_gradient
            .iter()
            .zip(&self.std_gradient)
            .map(|(m, s)| m - z * s)
            .collect()
    }
}

/// An exact GP regression model of the distance to collision.
#[derive(Debug, Clone)]
pub struct GpModel {
    arm: Arc<Arm>,
    kernel: Kernel,
    hyper: Hyperparameters,
    configurations: Vec<Vec<f64>>,
    distances: Vec<f64>,
    features: FeatureMatrix,
    factor: CholeskyFactor,
    /// `L^-1 (y - mean)`: unchanged for old rows when samples are appended.
    whitened: Vec<f64>,
    /// `A^-1 (y - mean)`.
    alpha: Vec<f64>,
    /// Readings averaged into each label: sample `i` has noise variance
    /// `noise_std^2 / readings[i]`.
    readings: Vec<u32>,
    calibration: Calibration,
}

impl GpModel {
    /// The prior: no samples, the given hyperparameters, no calibration.
    pub fn prior(arm: Arc<Arm>, kind: KernelKind, hyper: Hyperparameters) -> Result<Self> {
        hyper.validate()?;
        let features = FeatureMatrix::new(kind, &arm, &[]);
        Ok(Self {
            kernel: Kernel {
                kind,
                gamma: hyper.gamma,
                amplitude: hyper.amplitude,
            },
            arm,
            hyper,
            configurations: vec![],
            distances: vec![],
            features,
            factor: CholeskyFactor::empty(),
            whitened: vec![],
            alpha: vec![],
            readings: vec![],
            calibration: Calibration::identity(),
        })
    }

    /// Fits the posterior with the given hyperparameters and calibrates its standard deviation
    /// by leave-one-out residuals (see [`crate::calibration`]).
    pub fn fit(
        arm: Arc<Arm>,
        kind: KernelKind,
        hyper: Hyperparameters,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
    ) -> Result<Self> {
        Self::fit_cancellable(arm, kind, hyper, configurations, distances, &Cancel::new())
    }

    /// [`Self::fit`], stopping with [`CoreError::Cancelled`] soon after `cancel` is raised
    /// (it is checked within the factorisation, between stripes of its solves).
    pub fn fit_cancellable(
        arm: Arc<Arm>,
        kind: KernelKind,
        hyper: Hyperparameters,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        cancel: &Cancel,
    ) -> Result<Self> {
        let weights = SampleWeights::uniform(distances.len());
        Self::fit_weighted(
            arm,
            kind,
            hyper,
            configurations,
            distances,
            &weights,
            cancel,
        )
    }

    /// Fits the posterior with the given hyperparameters; sample `i`'s label is the mean of
    /// `weights.readings[i]` readings, and only samples with `weights.calibrate[i]` (drawn
    /// uniformly, so exchangeable with uniform queries) give calibration residuals. Stops with
    /// [`CoreError::Cancelled`] soon after `cancel` is raised.
    pub fn fit_weighted(
        arm: Arc<Arm>,
        kind: KernelKind,
        hyper: Hyperparameters,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        weights: &SampleWeights,
        cancel: &Cancel,
    ) -> Result<Self> {
        weights.check(distances.len())?;
        let model = Self::prior(arm, kind, hyper)?.append_weighted(
            configurations,
            distances,
            &weights.readings,
            None,
            Some(cancel),
        )?;
        cancel.check()?;
        let calibration = model.leave_one_out_calibration(&weights.calibrate, Some(cancel))?;
        Ok(model.with_calibration(calibration))
    }

    /// Fits the hyperparameters by the log marginal likelihood, then the posterior.
    pub fn fit_auto(
        arm: Arc<Arm>,
        kind: KernelKind,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        options: &FitOptions,
    ) -> Result<Self> {
        let weights = SampleWeights::uniform(distances.len());
        Self::fit_auto_weighted(arm, kind, configurations, distances, &weights, options)
    }

    /// [`Self::fit_auto`] with per-sample weights as in [`Self::fit_weighted`]. The
    /// hyperparameter search treats every label as one reading (its noise level is the
    /// single-reading noise); the posterior then uses the weights.
    pub fn fit_auto_weighted(
        arm: Arc<Arm>,
        kind: KernelKind,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        weights: &SampleWeights,
        options: &FitOptions,
    ) -> Result<Self> {
        weights.check(distances.len())?;
        let hyper = fit_hyperparameters(&arm, kind, &configurations, &distances, options)?;
        // the search checks `options.cancel` between evaluations; the two heavy steps after it
        // (the factor of every sample, then the leave-one-out calibration) are checked between
        options.cancel.check()?;
        let model = Self::prior(arm, kind, hyper)?.append_weighted(
            configurations,
            distances,
            &weights.readings,
            None,
            Some(&options.cancel),
        )?;
        options.cancel.check()?;
        let calibration =
            model.leave_one_out_calibration(&weights.calibrate, Some(&options.cancel))?;
        Ok(model.with_calibration(calibration))
    }

    /// The same posterior with another calibration (used when a stored model is rebuilt).
    pub fn with_calibration(mut self, calibration: Calibration) -> Self {
        self.calibration = calibration;
        self
    }

    /// A new model with `configurations` and `distances` appended, the hyperparameters and
    /// calibration unchanged. The Cholesky factor grows in `O(N^2 k)`; when `max_samples` is
    /// exceeded the oldest samples are dropped and the factor is rebuilt from the rest.
    pub fn append(
        &self,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        max_samples: Option<usize>,
    ) -> Result<Self> {
        self.append_cancellable(configurations, distances, max_samples, None)
    }

    /// [`Self::append`], stopping with [`CoreError::Cancelled`] soon after `cancel` is raised
    /// (checked between blocks of new rows and within their triangular solves).
    pub fn append_cancellable(
        &self,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        max_samples: Option<usize>,
        cancel: Option<&Cancel>,
    ) -> Result<Self> {
        let readings = vec![1; distances.len()];
        self.append_weighted(configurations, distances, &readings, max_samples, cancel)
    }

    /// [`Self::append_cancellable`] where label `i` is the mean of `readings[i]` readings
    /// (noise variance `noise_std^2 / readings[i]`).
    pub fn append_weighted(
        &self,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        readings: &[u32],
        max_samples: Option<usize>,
        cancel: Option<&Cancel>,
    ) -> Result<Self> {
        self.check_samples(&configurations, &distances)?;
        check_readings(readings, distances.len())?;
        let total = self.len() + configurations.len();
        if let Some(max) = max_samples.filter(|&m| total > m) {
            let mut qs = self.configurations.clone();
            let mut ys = self.distances.clone();
            let mut rs = self.readings.clone();
            qs.extend(configurations);
            ys.extend(distances);
            rs.extend_from_slice(readings);
            let drop = total - max;
            let base = Self::prior(self.arm.clone(), self.kernel.kind, self.hyper)?;
            let (qs, ys) = (qs.split_off(drop), ys.split_off(drop));
            let fresh = base.append_weighted(qs, ys, &rs[drop..], None, cancel)?;
            return Ok(fresh.with_calibration(self.calibration.clone()));
        }
        let (n, k) = (self.len(), configurations.len());
        let new_features = FeatureMatrix::new(self.kernel.kind, &self.arm, &configurations);
        let mut cross = vec![0.0; k * n];
        let mut diag = vec![0.0; k * k];
        let noise = self.hyper.noise_std * self.hyper.noise_std;
        let kernel = self.kernel;
        // rows are skipped once `cancel` is raised; the check after the passes then stops
        let cancelled = || cancel.is_some_and(Cancel::is_cancelled);
        diag.par_chunks_mut(k.max(1))
            .enumerate()
            .for_each(|(r, drow)| {
                if cancelled() {
                    return;
                }
                kernel.row(&new_features, &new_features.row(r), drow);
                drow[r] += noise / f64::from(readings[r]);
            });
        if n > 0 {
            cross.par_chunks_mut(n).enumerate().for_each(|(r, crow)| {
                if cancelled() {
                    return;
                }
                kernel.row(&self.features, &new_features.row(r), crow);
            });
        }
        if let Some(cancel) = cancel {
            cancel.check()?;
        }
        let factor = if k == 0 {
            self.factor.clone()
        } else if n == 0 {
            CholeskyFactor::factorize_cancellable(&diag, k, cancel)?
        } else {
            // new rows in blocks of at most APPEND_BLOCK: an upload of that size is one pass
            // over the old factor, and larger uploads stay cache friendly
            let mut f = self.factor.clone();
            let mut start = 0;
            while start < k {
                let b = APPEND_BLOCK.min(k - start);
                let width = f.len();
                let mut c = Vec::with_capacity(b * width);
                for r in start..start + b {
                    c.extend_from_slice(&cross[r * n..(r + 1) * n]);
                    c.extend_from_slice(&diag[r * k..r * k + start]);
                }
                let d: Vec<f64> = (start..start + b)
                    .flat_map(|r| diag[r * k + start..r * k + start + b].to_vec())
                    .collect();
                f = f.append_cancellable(&c, &d, b, cancel)?;
                start += b;
            }
            f
        };
        let mut features = self.features.clone();
        features.extend(self.kernel.kind, &self.arm, &configurations);
        let mut qs = self.configurations.clone();
        qs.extend(configurations);
        let mut ys = self.distances.clone();
        ys.extend(&distances);
        // whitened targets: old entries unchanged, new ones by forward substitution
        let mut whitened = self.whitened.clone();
        whitened.extend(distances.iter().map(|y| y - self.hyper.mean));
        solve_tail(&factor, &mut whitened, n);
        let mut alpha = whitened.clone();
        factor.backward(&mut alpha);
        let mut all_readings = self.readings.clone();
        all_readings.extend_from_slice(readings);
        Ok(Self {
            arm: self.arm.clone(),
            kernel: self.kernel,
            hyper: self.hyper,
            configurations: qs,
            distances: ys,
            features,
            factor,
            whitened,
            alpha,
            readings: all_readings,
            calibration: self.calibration.clone(),
        })
    }

    fn check_samples(&self, configurations: &[Vec<f64>], distances: &[f64]) -> Result<()> {
        if configurations.len() != distances.len() {
            return Err(CoreError::InvalidTrainingData(format!(
                "{} configurations but {} distances",
                configurations.len(),
                distances.len()
            )));
        }
        for (i, q) in configurations.iter().enumerate() {
            self.arm
                .check_configuration(q)
                .map_err(|e| CoreError::InvalidTrainingData(format!("configuration {i}: {e}")))?;
        }
        if let Some(i) = distances.iter().position(|d| !d.is_finite()) {
            return Err(CoreError::InvalidTrainingData(format!(
                "distance {i} is not a finite number"
            )));
        }
        Ok(())
    }

    /// The calibration from closed-form leave-one-out residuals on the most recent samples,
    /// of those with `calibrate[i]` only (identity with fewer than 10 of them).
    fn leave_one_out_calibration(
        &self,
        calibrate: &[bool],
        cancel: Option<&Cancel>,
    ) -> Result<Calibration> {
        if self.len() < 10 {
            return Ok(Calibration::identity());
        }
        let (loo_means, standardized) = self.leave_one_out_cancellable(cancel)?;
        let skip = self.len() - loo_means.len();
        let kept: Vec<usize> = (0..loo_means.len())
            .filter(|&i| calibrate.get(skip + i).copied().unwrap_or(true))
            .collect();
        if kept.len() < 10 {
            return Ok(Calibration::identity());
        }
        let pick = |v: &[f64]| kept.iter().map(|&i| v[i]).collect::<Vec<f64>>();
        Ok(Calibration::from_leave_one_out(
            &pick(&loo_means),
            &pick(&standardized),
            &pick(&self.distances[skip..]),
        ))
    }

    /// Closed-form leave-one-out predictions and standardised residuals
    /// `(y_i - m_i) / sqrt(v_i)` over the most recent (at most 1500) samples.
    pub fn leave_one_out(&self) -> Result<(Vec<f64>, Vec<f64>)> {
        self.leave_one_out_cancellable(None)
    }

    /// [`Self::leave_one_out`], stopping with [`CoreError::Cancelled`] soon after `cancel` is
    /// raised (checked within the refit of the recent samples and before the inverse).
    pub fn leave_one_out_cancellable(
        &self,
        cancel: Option<&Cancel>,
    ) -> Result<(Vec<f64>, Vec<f64>)> {
        let n = self.len();
        let sub = if n > CALIBRATION_SAMPLES {
            let skip = n - CALIBRATION_SAMPLES;
            Self::prior(self.arm.clone(), self.kernel.kind, self.hyper)?.append_weighted(
                self.configurations[skip..].to_vec(),
                self.distances[skip..].to_vec(),
                &self.readings[skip..],
                None,
                cancel,
            )?
        } else {
            self.clone()
        };
        let m = sub.len();
        if let Some(cancel) = cancel {
            cancel.check()?;
        }
        let inv = sub.factor.inverse();
        let mut loo_means = Vec::with_capacity(m);
        let mut standardized = Vec::with_capacity(m);
        for i in 0..m {
            let p = inv[i * m + i];
            let residual = sub.alpha[i] / p;
            loo_means.push(sub.distances[i] - residual);
            standardized.push(residual * p.sqrt());
        }
        Ok((loo_means, standardized))
    }

    /// The arm the model is defined over.
    pub fn arm(&self) -> &Arc<Arm> {
        &self.arm
    }

    /// The kernel kind.
    pub fn kernel_kind(&self) -> KernelKind {
        self.kernel.kind
    }

    /// The hyperparameters in use.
    pub fn hyperparameters(&self) -> Hyperparameters {
        self.hyper
    }

    /// The calibration of the standard deviation.
    pub fn calibration(&self) -> &Calibration {
        &self.calibration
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

    /// Readings averaged into each training label, oldest first.
    pub fn readings(&self) -> &[u32] {
        &self.readings
    }

    /// The log marginal likelihood of the training data under the hyperparameters.
    pub fn log_marginal_likelihood(&self) -> f64 {
        let n = self.len() as f64;
        -0.5 * self.whitened.iter().map(|w| w * w).sum::<f64>()
            - 0.5 * self.factor.log_determinant()
            - 0.5 * n * (2.0 * std::f64::consts::PI).ln()
    }

    /// Checks every configuration of a batch.
    pub fn check_configurations(&self, configurations: &[Vec<f64>]) -> Result<()> {
        for (i, q) in configurations.iter().enumerate() {
            self.arm
                .check_configuration(q)
                .map_err(|e| CoreError::InvalidConfiguration(format!("configuration {i}: {e}")))?;
        }
        Ok(())
    }

    /// Posterior means of a batch (parallel over chunks).
    pub fn predict_mean(&self, configurations: &[Vec<f64>]) -> Vec<f64> {
        let mut out = vec![0.0; configurations.len()];
        let chunk = chunk_size(configurations.len());
        out.par_chunks_mut(chunk)
            .zip(configurations.par_chunks(chunk))
            .for_each(|(o, qs)| self.mean_chunk(qs, o));
        out
    }

    /// Posterior means of a batch on the calling thread only.
    pub fn predict_mean_serial(&self, configurations: &[Vec<f64>]) -> Vec<f64> {
        let mut out = vec![0.0; configurations.len()];
        let chunk = MAX_CHUNK;
        for (o, qs) in out.chunks_mut(chunk).zip(configurations.chunks(chunk)) {
            self.mean_chunk(qs, o);
        }
        out
    }

    fn mean_chunk(&self, qs: &[Vec<f64>], out: &mut [f64]) {
        let mut f = vec![0.0; self.features.dim()];
        let mut scratch = Vec::new();
        for (o, q) in out.iter_mut().zip(qs) {
            self.kernel.kind.features_into(&self.arm, q, &mut f);
            *o = self.hyper.mean
                + self
                    .kernel
                    .weighted_sum(&self.features, &f, &self.alpha, &mut scratch);
        }
    }

    /// Means and calibrated standard deviations of a batch (parallel over chunks).
    pub fn predict(&self, configurations: &[Vec<f64>]) -> Prediction {
        let b = configurations.len();
        let mut mean = vec![0.0; b];
        let mut std = vec![0.0; b];
        let mut latent = vec![0.0; b];
        let chunk = chunk_size(b);
        mean.par_chunks_mut(chunk)
            .zip(std.par_chunks_mut(chunk))
            .zip(latent.par_chunks_mut(chunk))
            .zip(configurations.par_chunks(chunk))
            .for_each(|(((m, s), l), qs)| self.predict_chunk(qs, m, s, l));
        Prediction {
            mean,
            std,
            latent_std: latent,
        }
    }

    /// As [`Self::predict`], on the calling thread only.
    pub fn predict_serial(&self, configurations: &[Vec<f64>]) -> Prediction {
        let b = configurations.len();
        let (mut mean, mut std, mut latent) = (vec![0.0; b], vec![0.0; b], vec![0.0; b]);
        for (((m, s), l), qs) in mean
            .chunks_mut(MAX_CHUNK)
            .zip(std.chunks_mut(MAX_CHUNK))
            .zip(latent.chunks_mut(MAX_CHUNK))
            .zip(configurations.chunks(MAX_CHUNK))
        {
            self.predict_chunk(qs, m, s, l);
        }
        Prediction {
            mean,
            std,
            latent_std: latent,
        }
    }

    fn predict_chunk(
        &self,
        qs: &[Vec<f64>],
        mean: &mut [f64],
        std: &mut [f64],
        latent: &mut [f64],
    ) {
        let n = self.len();
        let dim = self.features.dim();
        let mut rows = vec![0.0; qs.len() * n];
        let mut f = vec![0.0; dim];
        for (r, q) in qs.iter().enumerate() {
            self.kernel.kind.features_into(&self.arm, q, &mut f);
            let row = &mut rows[r * n..(r + 1) * n];
            self.kernel.row(&self.features, &f, row);
            mean[r] = self.hyper.mean + dot(row, &self.alpha);
        }
        self.factor.solve_rows(&mut rows, qs.len());
        let prior = self.kernel.diagonal(dim);
        let noise = self.hyper.noise_std * self.hyper.noise_std;
        for r in 0..qs.len() {
            let v = &rows[r * n..(r + 1) * n];
            let var = (prior - dot(v, v)).max(0.0);
            latent[r] = var.sqrt();
            std[r] = self.calibration.scale(mean[r]).0 * (var + noise).sqrt();
        }
    }

    /// Mean, calibrated standard deviation and their gradients at one configuration.
    pub fn predict_point(&self, q: &[f64]) -> PointPrediction {
        self.predict_points_chunk(std::slice::from_ref(&q))
            .pop()
            .expect("one prediction per configuration")
    }

    /// [`Self::predict_point`] for a batch (parallel over chunks): the two triangular solves
    /// of every configuration (`L v = k`, then `L^T u = v`) are done together, as matrix
    /// products, which is what makes the gradients of a planner's batch cheap.
    /// Configurations are not checked (see [`Self::check_configurations`]).
    pub fn predict_points(&self, configurations: &[Vec<f64>]) -> Vec<PointPrediction> {
        configurations
            .par_chunks(chunk_size(configurations.len()))
            .flat_map_iter(|qs| self.predict_points_chunk(qs))
            .collect()
    }

    /// The lower bound `mean - z std` and its gradient for a batch ([`Self::predict_points`]).
    pub fn lower_bounds_with_gradients(
        &self,
        configurations: &[Vec<f64>],
        z: f64,
    ) -> Vec<(f64, Vec<f64>)> {
        self.predict_points(configurations)
            .into_iter()
            .map(|p| (p.lower_bound(z), p.lower_bound_gradient(z)))
            .collect()
    }

    fn predict_points_chunk<Q: AsRef<[f64]>>(&self, qs: &[Q]) -> Vec<PointPrediction> {
        let n = self.len();
        let kind = self.kernel.kind;
        let dim = self.features.dim();
        let dof = self.arm.dof();
        let features: Vec<Vec<f64>> = qs
            .iter()
            .map(|q| kind.features(&self.arm, q.as_ref()))
            .collect();
        let mut rows = vec![0.0; qs.len() * n];
        let mut means = Vec::with_capacity(qs.len());
        for (r, f) in features.iter().enumerate() {
            let row = &mut rows[r * n..(r + 1) * n];
            self.kernel.row(&self.features, f, row);
            means.push(self.hyper.mean + dot(row, &self.alpha));
        }
        // v = L^-1 k: the variance; then u = L^-T v = A^-1 k: its gradient
        self.factor.solve_rows(&mut rows, qs.len());
        let prior = self.kernel.diagonal(dim);
        let latent: Vec<f64> = (0..qs.len())
            .map(|r| {
                let v = &rows[r * n..(r + 1) * n];
                (prior - dot(v, v)).max(0.0)
            })
            .collect();
        self.factor.solve_rows_transposed(&mut rows, qs.len());
        let noise = self.hyper.noise_std * self.hyper.noise_std;
        let mut fg = vec![0.0; dim];
        qs.iter()
            .zip(&features)
            .enumerate()
            .map(|(r, (q, f))| {
                let jac = kind.feature_jacobian(&self.arm, q.as_ref());
                self.kernel
                    .weighted_feature_gradient(&self.features, f, &self.alpha, &mut fg);
                let mean_gradient = pull_back(&fg, &jac, dof);
                // variance k** - k*^T A^-1 k*, gradient -2 sum_i u_i dk_i/dq
                let u = &rows[r * n..(r + 1) * n];
                self.kernel
                    .weighted_feature_gradient(&self.features, f, u, &mut fg);
                let base = (latent[r] + noise).sqrt();
                let (c, dc) = self.calibration.scale(means[r]);
                let std_gradient = mean_gradient
                    .iter()
                    .zip(pull_back(&fg, &jac, dof))
                    .map(|(gm, gu)| dc * gm * base + c * (-2.0 * gu) / (2.0 * base))
                    .collect();
                PointPrediction {
                    mean: means[r],
                    std: c * base,
                    mean_gradient,
                    std_gradient,
                }
            })
            .collect()
    }

    /// Gradients of the mean for a batch (parallel).
    pub fn mean_gradients(&self, configurations: &[Vec<f64>]) -> Vec<Vec<f64>> {
        configurations
            .par_iter()
            .map(|q| {
                let f = self.kernel.kind.features(&self.arm, q);
                let mut fg = vec![0.0; f.len()];
                self.kernel
                    .weighted_feature_gradient(&self.features, &f, &self.alpha, &mut fg);
                pull_back(
                    &fg,
                    &self.kernel.kind.feature_jacobian(&self.arm, q),
                    self.arm.dof(),
                )
            })
            .collect()
    }
}

/// Forward substitution for entries `from..` of `x = L^-1 b`; entries `..from` already hold
/// the solution, which appending rows below them does not change.
fn solve_tail(factor: &CholeskyFactor, x: &mut [f64], from: usize) {
    factor.forward_from(x, from);
}

#[cfg(test)]
mod tests;
