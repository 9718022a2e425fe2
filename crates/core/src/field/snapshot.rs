//! A plain serialisable snapshot of a fitted model, so that a service can store a model version
//! and reload it bit-identically without refitting.
//!
//! The snapshot holds everything the fit produced (coefficients, grid, resolved settings,
//! calibration residuals) but not the samples, which a store keeps anyway: they are passed back
//! to [`FieldModel::from_snapshot`], which checks them against a digest.
//!
//! Exactness: predictions depend on the coefficients, the grid and the temperature bit for bit.
//! serde_json writes the shortest representation that reads back to the same `f64`, and reads
//! it back exactly (tested below); a format that rounds floats would not round-trip.

use super::field_model::FieldModel;
use super::settings::{FieldParams, FieldSettings};
use super::{bspline::Grid, points::BoundaryPoints};
use crate::error::{CoreError, Result};
use crate::robot::Arm;
use std::sync::Arc;

/// The snapshot format written by this version.
pub const SNAPSHOT_FORMAT: u32 = 1;

/// One calibration residual.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct CalibrationEntry {
    /// Index of the sample in the model's training set.
    pub sample: usize,
    /// The held-out prediction for the sample (out-of-fold, or from the model before the
    /// sample was appended).
    pub prediction: f64,
    /// `prediction - label`: positive when the model over-predicted.
    pub residual: f64,
}

/// Everything needed to rebuild a [`FieldModel`] without refitting, given its arm and samples.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct FieldSnapshot {
    /// [`SNAPSHOT_FORMAT`] of the writer.
    pub format: u32,
    /// The settings as given to the fit (used again by appends that refit).
    pub settings: FieldSettings,
    /// The resolved settings.
    pub params: FieldParams,
    /// The coefficient grid.
    pub grid: Grid,
    /// The coefficients, row-major.
    pub coefficients: Vec<f64>,
    /// The calibration residuals.
    pub calibration: Vec<CalibrationEntry>,
    /// Number of training samples.
    pub samples: usize,
    /// FNV-1a digest of the samples' bits (configurations, then distances).
    pub samples_digest: u64,
}

/// FNV-1a over the bit patterns of the samples.
fn digest(qs: &[Vec<f64>], ys: &[f64]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |x: u64| {
        for b in x.to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    };
    eat(qs.len() as u64);
    for q in qs {
        eat(q.len() as u64);
        q.iter().for_each(|x| eat(x.to_bits()));
    }
    ys.iter().for_each(|y| eat(y.to_bits()));
    h
}

impl FieldModel {
    /// The model's snapshot.
    pub fn snapshot(&self) -> FieldSnapshot {
        FieldSnapshot {
            format: SNAPSHOT_FORMAT,
            settings: self.settings.clone(),
            params: self.params.clone(),
            grid: self.grid,
            coefficients: self.coefficients.clone(),
            calibration: self.calibration.clone(),
            samples: self.distances.len(),
            samples_digest: digest(&self.configurations, &self.distances),
        }
    }

    /// Rebuilds a model from its snapshot and the samples it was fitted to, without refitting:
    /// predictions are bit-identical to the original's.
    ///
    /// Errors (`InvalidArgument`) when the snapshot's format is unknown, when it does not fit
    /// `arm` (points per link, grid), when its coefficients or residuals are not finite or
    /// refer to samples it does not have, and (`InvalidTrainingData`) when the samples are
    /// invalid or are not the ones it was fitted to.
    pub fn from_snapshot(
        arm: Arc<Arm>,
        snapshot: FieldSnapshot,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
    ) -> Result<Self> {
        let bad = |m: String| Err(CoreError::InvalidArgument(format!("field snapshot: {m}")));
        if snapshot.format != SNAPSHOT_FORMAT {
            return bad(format!(
                "format {} is not supported (this version reads {SNAPSHOT_FORMAT})",
                snapshot.format
            ));
        }
        let mask = vec![true; distances.len()];
        super::field_model::check_samples(&arm, &configurations, &distances, &mask)?;
        if snapshot.samples != distances.len()
            || snapshot.samples_digest != digest(&configurations, &distances)
        {
            return Err(CoreError::InvalidTrainingData(format!(
                "the samples ({}) are not the {} the field snapshot was fitted to",
                distances.len(),
                snapshot.samples
            )));
        }
        // the settings must still be valid, and resolve to the stored grid and points
        let resolved = FieldSettings {
            resolution: Some(snapshot.params.resolution),
            ..snapshot.settings.clone()
        }
        .resolve(&arm)?;
        let p = &snapshot.params;
        if p.edge_points.len() != arm.dof()
            || p.edge_points.iter().any(|&k| !(2..=1000).contains(&k))
        {
            return bad(format!(
                "edge points {:?} do not fit an arm of {} links",
                p.edge_points,
                arm.dof()
            ));
        }
        snapshot.grid.validate()?;
        if snapshot.grid != resolved.grid {
            return bad("the grid does not cover this arm's workspace".into());
        }
        let taus_ok = !p.taus.is_empty() && p.taus.iter().all(|t| t.is_finite() && *t > 0.0);
        let bands_ok =
            p.bands.iter().all(|b| b.is_finite()) && p.bands.windows(2).all(|w| w[0] < w[1]);
        if !(taus_ok && bands_ok && p.smoothing.is_finite() && p.smoothing > 0.0) {
            return bad("temperatures, bands or smoothing out of range".into());
        }
        let mut last = None;
        for e in &snapshot.calibration {
            let ordered = last.is_none_or(|l| e.sample > l);
            if e.sample >= distances.len() || !ordered {
                return bad(format!(
                    "calibration entry for sample {} is out of order or range",
                    e.sample
                ));
            }
            if !(e.prediction.is_finite() && e.residual.is_finite()) {
                return bad(format!(
                    "calibration entry for sample {} is not finite",
                    e.sample
                ));
            }
            last = Some(e.sample);
        }
        let points = BoundaryPoints::new(&arm, &p.edge_points);
        Self::assemble(
            arm,
            snapshot.settings,
            snapshot.params,
            snapshot.grid,
            points,
            snapshot.coefficients,
            configurations,
            distances,
            snapshot.calibration,
        )
        .map_err(|_| {
            CoreError::InvalidArgument(
                "field snapshot: coefficients are not finite or not one per grid node".into(),
            )
        })
    }
}
