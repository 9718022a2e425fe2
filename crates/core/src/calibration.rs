//! Making the lower bound `mu - z * std` trustworthy.
//!
//! The GP's latent posterior variance describes uncertainty about the smooth function the
//! kernel can represent; the true distance is a minimum over links with kinks the kernel cannot
//! follow, so the latent sigma alone is far too small (the paper's bound covered the truth for
//! about 74% of test configurations at a nominal 95%). We therefore calibrate on the training
//! data only, with closed-form leave-one-out (LOO) residuals:
//!
//! 1. For every training sample `i`, the LOO prediction `m_i` and its predictive variance
//!    `v_i` (latent variance plus fitted noise) follow from `A^-1 = (K + s^2 I)^-1` without any
//!    refit: `y_i - m_i = alpha_i / [A^-1]_ii` and `v_i = 1 / [A^-1]_ii`.
//! 2. The standardised residuals `z_i = (y_i - m_i) / sqrt(v_i)` would have unit variance if
//!    the model's spread were right. Their mean square, smoothed over the predicted distance
//!    `m_i` with a Gaussian kernel (and shrunk towards the global mean square where data are
//!    sparse), gives a scale `c(m)^2`. Errors are larger near the obstacle, where the distance
//!    has its kinks, so a distance-dependent scale matters there.
//!    Only the *downside* of the residuals counts (`2 z^2` where the truth lies below the
//!    prediction, 0 above): the bound is one-sided, and near the obstacle the GP errs high
//!    (a smooth kernel rounds off the minimum over links).
//! 3. Conditioning on the prediction is not conditioning on the truth: configurations that
//!    are truly close to the obstacle but predicted farther away are the tail of their
//!    prediction bin. So the samples whose *label* lies in the near band `0 < y < 0.5` are
//!    checked once more: the downside RMS of their residuals in units of the scale from step 2
//!    gives an inflation `kappa >= 1`, applied to predictions below the 90th percentile `m*`
//!    of those samples' LOO means and tapered to 1 over the next 0.3.
//! 4. The predictive standard deviation of the true distance is then
//!    `std(q) = c(mu(q)) * sqrt(latent_var(q) + noise_std^2)`.
//!
//! Measured on the paper's protocol (5 environments, N = 500, 2000 noise-free test
//! configurations, `clearance bench accuracy`), this gives one-sided coverage within a few
//! points of nominal overall and no more than 5 points under nominal in `0 < d < 0.3`.
//!
//! The residuals are measured against noisy labels, so `c` slightly over-covers when the
//! fitted noise is mostly sensor noise; with the FK kernels it is mostly misspecification.

/// Number of knots of the smoothed scale curve.
const KNOTS: usize = 48;
/// How the scale curve is estimated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// Bandwidth as a multiple of Silverman's rule.
    pub bandwidth: f64,
    /// Pseudo-count with which the local estimate is shrunk towards the global one.
    pub prior_weight: f64,
    /// Use the downside semi-variance (residuals where the truth lies below the prediction).
    pub downside: bool,
    /// Labels in `0 < y < near_band` select the samples that set the near-obstacle inflation.
    pub near_band: f64,
    /// Width of the taper of the inflation.
    pub near_taper: f64,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            bandwidth: 0.8,
            prior_weight: 8.0,
            downside: true,
            near_band: 0.5,
            near_taper: 0.3,
        }
    }
}
/// The scale is kept within this range.
const SCALE_RANGE: (f64, f64) = (0.25, 20.0);

/// A distance-dependent factor on the predictive standard deviation, piecewise linear over
/// knots in the predicted distance and constant beyond them, times the near-obstacle
/// inflation.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default))]
pub struct Calibration {
    /// Predicted distances at which the scale is tabulated (increasing, evenly spaced).
    pub knots: Vec<f64>,
    /// The scale at each knot.
    pub scales: Vec<f64>,
    /// The near-obstacle inflation `kappa >= 1`.
    pub near_inflation: f64,
    /// Predictions up to this get the full inflation.
    pub near_until: f64,
    /// Width over which the inflation tapers to 1 above `near_until`.
    pub near_taper: f64,
}

impl Default for Calibration {
    fn default() -> Self {
        Self {
            knots: vec![],
            scales: vec![],
            near_inflation: 1.0,
            near_until: 0.0,
            near_taper: 1.0,
        }
    }
}

impl Calibration {
    /// No correction: a scale of 1 everywhere.
    pub fn identity() -> Self {
        Self::default()
    }

    /// Whether this is the identity.
    pub fn is_identity(&self) -> bool {
        self.knots.is_empty() && self.near_inflation == 1.0
    }

    /// The calibration from leave-one-out predictions `loo_means`, standardised residuals
    /// `standardized` and the samples' `labels` (see the module docs). Fewer than 10 samples
    /// give the identity.
    pub fn from_leave_one_out(loo_means: &[f64], standardized: &[f64], labels: &[f64]) -> Self {
        Self::from_leave_one_out_with(loo_means, standardized, labels, &Settings::default())
    }

    /// As [`Self::from_leave_one_out`] with explicit settings.
    pub fn from_leave_one_out_with(
        loo_means: &[f64],
        standardized: &[f64],
        labels: &[f64],
        settings: &Settings,
    ) -> Self {
        let n = loo_means.len();
        if n < 10 || standardized.len() != n || labels.len() != n {
            return Self::identity();
        }
        let mut calibration = Self::smoothed(loo_means, standardized, settings);
        calibration.add_near_inflation(loo_means, standardized, labels, settings);
        calibration
    }

    /// The inflation of step 3 of the module docs, from the samples labelled near the obstacle.
    fn add_near_inflation(
        &mut self,
        loo_means: &[f64],
        standardized: &[f64],
        labels: &[f64],
        settings: &Settings,
    ) {
        let near: Vec<usize> = (0..labels.len())
            .filter(|&i| labels[i] > 0.0 && labels[i] < settings.near_band)
            .collect();
        if near.len() < 5 {
            return;
        }
        let downside = near
            .iter()
            .map(|&i| {
                let u = standardized[i] / self.base_scale(loo_means[i]).0;
                if u < 0.0 {
                    2.0 * u * u
                } else {
                    0.0
                }
            })
            .sum::<f64>()
            / near.len() as f64;
        let mut means: Vec<f64> = near.iter().map(|&i| loo_means[i]).collect();
        means.sort_by(f64::total_cmp);
        self.near_inflation = downside.sqrt().clamp(1.0, SCALE_RANGE.1);
        self.near_until = means[((means.len() - 1) as f64 * 0.9).round() as usize];
        self.near_taper = settings.near_taper;
    }

    fn smoothed(loo_means: &[f64], standardized: &[f64], settings: &Settings) -> Self {
        let n = loo_means.len();
        let squares: Vec<f64> = standardized
            .iter()
            .map(|z| {
                if settings.downside {
                    if *z < 0.0 {
                        2.0 * z * z
                    } else {
                        0.0
                    }
                } else {
                    z * z
                }
            })
            .collect();
        let global = squares.iter().sum::<f64>() / n as f64;
        let mut sorted = loo_means.to_vec();
        sorted.sort_by(f64::total_cmp);
        let quantile = |p: f64| sorted[((n - 1) as f64 * p).round() as usize];
        let (lo, hi) = (quantile(0.01), quantile(0.99));
        let spread = {
            let mean = loo_means.iter().sum::<f64>() / n as f64;
            (loo_means.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / n as f64).sqrt()
        };
        // half of Silverman's rule: the scale changes faster than a density estimate assumes
        let bandwidth = (settings.bandwidth * 1.06 * spread * (n as f64).powf(-0.2)).max(1e-6);
        if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
            let s = global.sqrt().clamp(SCALE_RANGE.0, SCALE_RANGE.1);
            return Self {
                knots: vec![lo],
                scales: vec![s],
                ..Self::default()
            };
        }
        let knots: Vec<f64> = (0..KNOTS)
            .map(|k| lo + (hi - lo) * k as f64 / (KNOTS - 1) as f64)
            .collect();
        let scales = knots
            .iter()
            .map(|&t| {
                let (mut sw, mut swz) = (0.0, 0.0);
                for (m, z2) in loo_means.iter().zip(&squares) {
                    let u = (m - t) / bandwidth;
                    let w = (-0.5 * u * u).exp();
                    sw += w;
                    swz += w * z2;
                }
                ((swz + settings.prior_weight * global) / (sw + settings.prior_weight))
                    .sqrt()
                    .clamp(SCALE_RANGE.0, SCALE_RANGE.1)
            })
            .collect();
        Self {
            knots,
            scales,
            ..Self::default()
        }
    }

    /// The scale at predicted distance `m` and its derivative with respect to `m`.
    pub fn scale(&self, m: f64) -> (f64, f64) {
        let (base, dbase) = self.base_scale(m);
        let kappa = self.near_inflation;
        if kappa == 1.0 {
            return (base, dbase);
        }
        let taper = self.near_taper.max(1e-9);
        let t = (m - self.near_until) / taper;
        let (inflation, dinflation) = if t <= 0.0 {
            (kappa, 0.0)
        } else if t >= 1.0 {
            (1.0, 0.0)
        } else {
            (kappa + (1.0 - kappa) * t, (1.0 - kappa) / taper)
        };
        (base * inflation, dbase * inflation + base * dinflation)
    }

    /// The smoothed scale of step 2 alone and its derivative.
    fn base_scale(&self, m: f64) -> (f64, f64) {
        let k = &self.knots;
        match k.len() {
            0 => (1.0, 0.0),
            1 => (self.scales[0], 0.0),
            len => {
                if m.is_nan() || m <= k[0] {
                    return (self.scales[0], 0.0);
                }
                if m >= k[len - 1] {
                    return (self.scales[len - 1], 0.0);
                }
                let step = (k[len - 1] - k[0]) / (len - 1) as f64;
                let i = (((m - k[0]) / step) as usize).min(len - 2);
                let t = (m - k[i]) / (k[i + 1] - k[i]);
                let (a, b) = (self.scales[i], self.scales[i + 1]);
                (a + t * (b - a), (b - a) / (k[i + 1] - k[i]))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_and_interpolation() {
        assert_eq!(Calibration::identity().scale(3.0), (1.0, 0.0));
        let c = Calibration {
            knots: vec![0.0, 1.0, 2.0],
            scales: vec![2.0, 1.0, 1.0],
            ..Calibration::default()
        };
        assert_eq!(c.scale(-1.0), (2.0, 0.0));
        let (s, d) = c.scale(0.5);
        assert!((s - 1.5).abs() < 1e-12 && (d + 1.0).abs() < 1e-12);
        assert_eq!(c.scale(5.0), (1.0, 0.0));
    }

    #[test]
    fn larger_residuals_near_zero_give_a_larger_scale_there() {
        // residuals of spread 2 for m < 1 and 1 beyond
        let n = 2000;
        let means: Vec<f64> = (0..n).map(|i| 4.0 * i as f64 / n as f64).collect();
        let z: Vec<f64> = means
            .iter()
            .enumerate()
            .map(|(i, &m)| {
                let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
                sign * if m < 1.0 { 2.0 } else { 1.0 }
            })
            .collect();
        let symmetric = Settings {
            downside: false,
            ..Settings::default()
        };
        let c = Calibration::from_leave_one_out_with(&means, &z, &means, &symmetric);
        assert!(
            (c.base_scale(0.3).0 - 2.0).abs() < 0.15,
            "{}",
            c.base_scale(0.3).0
        );
        assert!((c.scale(3.0).0 - 1.0).abs() < 0.1, "{}", c.scale(3.0).0);
        assert!(Calibration::from_leave_one_out(&means[..5], &z[..5], &means[..5]).is_identity());
    }

    #[test]
    fn downside_counts_only_residuals_below_the_prediction() {
        let n = 400;
        let means: Vec<f64> = (0..n).map(|i| 2.0 + i as f64 / n as f64).collect();
        let labels = means.clone();
        let up: Vec<f64> = (0..n)
            .map(|i| if i % 2 == 0 { 3.0 } else { -1.0 })
            .collect();
        let c = Calibration::from_leave_one_out(&means, &up, &labels);
        // downside RMS: sqrt(2 * 1 / 2) = 1, although the two-sided RMS is sqrt(5)
        assert!((c.scale(2.5).0 - 1.0).abs() < 0.05, "{}", c.scale(2.5).0);
    }

    #[test]
    fn samples_labelled_near_the_obstacle_inflate_small_predictions() {
        let n = 1000;
        let means: Vec<f64> = (0..n).map(|i| 3.0 * i as f64 / n as f64).collect();
        // residuals of downside RMS 1 everywhere, but labels below 0.5 sit 2 units low
        let z: Vec<f64> = (0..n)
            .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let mut labels = means.clone();
        let mut z2 = z.clone();
        for i in (0..n).step_by(10) {
            labels[i] = 0.2;
            z2[i] = -3.0;
        }
        let c = Calibration::from_leave_one_out(&means, &z2, &labels);
        assert!(c.near_inflation > 1.5, "{}", c.near_inflation);
        let (below, above) = (c.scale(c.near_until - 0.1).0, c.scale(c.near_until + 1.0).0);
        assert!(below > 1.4 * above, "{below} vs {above}");
        // the derivative agrees with a difference quotient inside the taper
        let m = c.near_until + 0.1;
        let h = 1e-6;
        let fd = (c.scale(m + h).0 - c.scale(m - h).0) / (2.0 * h);
        assert!((c.scale(m).1 - fd).abs() < 1e-5, "{} vs {fd}", c.scale(m).1);
    }
}
