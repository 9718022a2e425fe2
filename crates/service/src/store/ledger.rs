//! Where each training sample of an environment came from, run-length encoded: what a fit
//! needs to know of it (how many readings its label averages, whether it may calibrate the
//! bound) and what the state reports (`samples_from_queries`).
//!
//! The ledger is kept with the model state of every version (a few runs, however many
//! samples), oldest sample first, so a restart rebuilds the same weighted model.

use clearance_core::sampling::SampleWeights;
use serde::{Deserialize, Serialize};

/// How a training sample was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SampleOrigin {
    /// Drawn uniformly within the joint limits by the service's training.
    Uniform,
    /// Uploaded by a client (`POST .../samples`): treated as exchangeable with uniform queries.
    Uploaded,
    /// Chosen by the active rule (near the boundary): never calibrates.
    Active,
    /// An averaged sensor reading taken by a hybrid or oracle query: never calibrates.
    Query,
}

impl SampleOrigin {
    /// Whether samples of this origin give calibration residuals.
    pub fn calibrates(self) -> bool {
        matches!(self, SampleOrigin::Uniform | SampleOrigin::Uploaded)
    }
}

/// Consecutive samples of one origin and reading count.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Run {
    /// Their origin.
    pub origin: SampleOrigin,
    /// Readings averaged into each label.
    pub readings: u32,
    /// How many samples.
    pub count: usize,
}

/// The origin of every sample, oldest first, as runs.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct SampleLedger {
    runs: Vec<Run>,
}

impl SampleLedger {
    /// `count` samples of `origin`, one reading each.
    pub fn of(origin: SampleOrigin, count: usize) -> Self {
        let mut ledger = Self::default();
        ledger.push(origin, 1, count);
        ledger
    }

    /// The ledger of a training set whose samples calibrate or not (uniform or active).
    pub fn from_weights(weights: &SampleWeights) -> Self {
        let mut ledger = Self::default();
        for (&readings, &calibrate) in weights.readings.iter().zip(&weights.calibrate) {
            let origin = if calibrate {
                SampleOrigin::Uniform
            } else {
                SampleOrigin::Active
            };
            ledger.push(origin, readings, 1);
        }
        ledger
    }

    /// Appends `count` newer samples.
    pub fn push(&mut self, origin: SampleOrigin, readings: u32, count: usize) {
        if count == 0 {
            return;
        }
        match self.runs.last_mut() {
            Some(run) if run.origin == origin && run.readings == readings => run.count += count,
            _ => self.runs.push(Run {
                origin,
                readings,
                count,
            }),
        }
    }

    /// Appends another ledger's samples after these.
    pub fn extend(&mut self, other: &SampleLedger) {
        for run in &other.runs {
            self.push(run.origin, run.readings, run.count);
        }
    }

    /// Drops the oldest samples so that at most `max` remain.
    pub fn keep_newest(&mut self, max: usize) {
        let mut drop = self.len().saturating_sub(max);
        while drop > 0 {
            let first = &mut self.runs[0];
            if first.count <= drop {
                drop -= first.count;
                self.runs.remove(0);
            } else {
                first.count -= drop;
                drop = 0;
            }
        }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.runs.iter().map(|r| r.count).sum()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.runs.is_empty()
    }

    /// Number of samples of `origin`.
    pub fn count(&self, origin: SampleOrigin) -> usize {
        self.runs
            .iter()
            .filter(|r| r.origin == origin)
            .map(|r| r.count)
            .sum()
    }

    /// The runs, oldest first.
    pub fn runs(&self) -> &[Run] {
        &self.runs
    }

    /// Readings and calibration flags per sample, for a fit.
    pub fn weights(&self) -> SampleWeights {
        let mut weights = SampleWeights::default();
        for run in &self.runs {
            weights
                .readings
                .extend(std::iter::repeat_n(run.readings, run.count));
            weights
                .calibrate
                .extend(std::iter::repeat_n(run.origin.calibrates(), run.count));
        }
        weights
    }

    /// The weights of samples `start..start + len`.
    pub fn weights_of(&self, start: usize, len: usize) -> SampleWeights {
        let all = self.weights();
        SampleWeights {
            readings: all.readings[start..start + len].to_vec(),
            calibrate: all.calibrate[start..start + len].to_vec(),
        }
    }

    /// The ledger read back for `samples` stored samples: as stored, or (a store written
    /// before ledgers existed, which holds none) every sample uploaded with one reading.
    /// `None` when a stored ledger does not match the samples.
    pub fn for_stored(self, samples: usize) -> Option<Self> {
        if self.is_empty() {
            return Some(Self::of(SampleOrigin::Uploaded, samples));
        }
        (self.len() == samples).then_some(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_merge_drop_and_expand() {
        let mut l = SampleLedger::of(SampleOrigin::Uniform, 3);
        l.push(SampleOrigin::Uniform, 1, 2);
        l.push(SampleOrigin::Query, 5, 4);
        l.push(SampleOrigin::Query, 3, 1);
        assert_eq!(l.runs().len(), 3);
        assert_eq!((l.len(), l.count(SampleOrigin::Query)), (10, 5));
        l.keep_newest(6);
        assert_eq!(l.runs()[0].count, 1);
        assert_eq!(l.len(), 6);
        let w = l.weights();
        assert_eq!(w.readings, vec![1, 5, 5, 5, 5, 3]);
        assert_eq!(w.calibrate, vec![true, false, false, false, false, false]);
        assert_eq!(l.weights_of(4, 2).readings, vec![5, 3]);
        l.keep_newest(0);
        assert!(l.is_empty());
    }

    #[test]
    fn stored_ledgers_are_checked_against_the_samples() {
        let l = SampleLedger::of(SampleOrigin::Active, 4);
        assert_eq!(l.clone().for_stored(4), Some(l.clone()));
        assert_eq!(l.for_stored(5), None);
        let legacy = SampleLedger::default().for_stored(2).unwrap();
        assert_eq!(legacy.count(SampleOrigin::Uploaded), 2);
    }

    #[test]
    fn training_weights_become_uniform_and_active_runs() {
        let w = SampleWeights {
            readings: vec![1; 4],
            calibrate: vec![true, true, false, true],
        };
        let l = SampleLedger::from_weights(&w);
        assert_eq!(l.runs().len(), 3);
        assert_eq!(l.weights(), w);
    }
}
