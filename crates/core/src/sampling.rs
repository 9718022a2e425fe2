//! Configurations drawn uniformly within an arm's joint limits, reproducibly from a seed: the
//! training draws of the service and the test sets of the experiments; and what a fit needs to
//! know of how each training sample was obtained ([`SampleWeights`]).

use crate::error::{CoreError, Result};
use crate::robot::JointLimits;
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Draws `n` uniform configurations within the robot's joint limits from `seed`.
pub fn uniform_configurations<R: JointLimits + ?Sized>(
    robot: &R,
    n: usize,
    seed: u64,
) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| uniform_configuration(robot, &mut rng))
        .collect()
}

/// One configuration drawn uniformly within the joint limits (one draw per joint, in order).
pub fn uniform_configuration<R: JointLimits + ?Sized, G: Rng + ?Sized>(
    robot: &R,
    rng: &mut G,
) -> Vec<f64> {
    robot
        .joint_limits()
        .iter()
        .map(|&(lo, hi)| rng.random_range(lo..hi))
        .collect()
}

/// How each training sample was obtained, as a fit needs it: how many sensor readings its
/// label averages, and whether it may give a calibration residual (only configurations drawn
/// uniformly within the joint limits are exchangeable with uniform queries).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct SampleWeights {
    /// Readings averaged into each label (at least 1).
    pub readings: Vec<u32>,
    /// Whether each sample enters the calibration.
    pub calibrate: Vec<bool>,
}

impl SampleWeights {
    /// `n` single readings, all calibrating.
    pub fn uniform(n: usize) -> Self {
        Self {
            readings: vec![1; n],
            calibrate: vec![true; n],
        }
    }

    /// Checks that there is one count (at least 1) and one flag per sample of `n`.
    pub(crate) fn check(&self, n: usize) -> Result<()> {
        check_readings(&self.readings, n)?;
        if self.calibrate.len() != n {
            return Err(CoreError::InvalidTrainingData(format!(
                "{n} samples but {} calibration flags",
                self.calibrate.len()
            )));
        }
        Ok(())
    }
}

/// Checks that there is one reading count, at least 1, per sample.
pub(crate) fn check_readings(readings: &[u32], n: usize) -> Result<()> {
    if readings.len() != n {
        return Err(CoreError::InvalidTrainingData(format!(
            "{n} samples but {} reading counts",
            readings.len()
        )));
    }
    if readings.contains(&0) {
        return Err(CoreError::InvalidTrainingData(
            "a label must average at least one reading".into(),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Arm;
    use crate::robot::Link;

    #[test]
    fn draws_are_reproducible_and_within_the_limits() {
        let links = vec![
            Link {
                length: 1.0,
                width: 0.2
            };
            3
        ];
        let limits = vec![(-0.5, 0.5), (0.0, 1.0), (-3.0, -2.0)];
        let arm = Arm::new(links, Some(limits)).unwrap();
        let a = uniform_configurations(&arm, 200, 4);
        assert_eq!(a, uniform_configurations(&arm, 200, 4));
        assert_ne!(a, uniform_configurations(&arm, 200, 5));
        assert!(a.iter().all(|q| arm.within_limits(q)));
    }
}
