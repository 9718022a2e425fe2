//! What the sensor measured, folded back into the planning model for the repairs.
//!
//! A certificate that fails names the places where the sensor found the clearance violated
//! (its [`Violation`]s, with the sensor's estimate `e_j` at configuration `q_j`). The Lipschitz
//! bound `|d(q) - d(q_j)| <= L(q, q_j)` turns each of them into an upper envelope of the true
//! distance, `d(q) <= e_j + L(q, q_j)`, that holds near `q_j` whatever the planning model says.
//! [`SensorEnvelope`] answers `min(model(q), min_j e_j + L(q, q_j))`, so a repair cannot lead the
//! path back into a place the sensor refuted, even where the planning model is optimistic
//! there (a model's error is largest exactly where the optimiser pushes the path: against its
//! constraint).

use super::certify::{BoundSource, Lipschitz, Violation};
use super::distance::DistanceModel;
use super::PlanningError;

/// A planning model with the sensor's refutations folded in (see the module docs).
pub struct SensorEnvelope<'a> {
    inner: &'a dyn DistanceModel,
    lipschitz: &'a Lipschitz,
    /// `(q_j, e_j)`: configurations the sensor measured too close, and its estimates there
    measured: Vec<(Vec<f64>, f64)>,
}

impl<'a> SensorEnvelope<'a> {
    /// `inner`, with no measurement yet.
    pub fn new(inner: &'a dyn DistanceModel, lipschitz: &'a Lipschitz) -> Self {
        Self {
            inner,
            lipschitz,
            measured: vec![],
        }
    }

    /// Adds every violation the sensor measured (its estimate is finite).
    pub fn add(&mut self, violations: &[Violation]) {
        for v in violations {
            if let (BoundSource::Sensor, Some(e)) = (v.source, v.estimate) {
                if e.is_finite() && v.configuration.len() == self.lipschitz.weights().len() {
                    self.measured.push((v.configuration.clone(), e));
                }
            }
        }
    }

    /// The measurements folded in so far.
    pub fn len(&self) -> usize {
        self.measured.len()
    }

    /// Whether there is none.
    pub fn is_empty(&self) -> bool {
        self.measured.is_empty()
    }

    /// The lowest `e_j + L(q, q_j)` and the measurement it comes from.
    fn envelope(&self, q: &[f64]) -> Option<(f64, usize)> {
        self.measured
            .iter()
            .enumerate()
            .map(|(j, (qj, e))| (e + self.lipschitz.distance(q, qj), j))
            .min_by(|a, b| a.0.total_cmp(&b.0))
    }
}

impl DistanceModel for SensorEnvelope<'_> {
    fn distances(&self, configurations: &[Vec<f64>]) -> Result<Vec<f64>, PlanningError> {
        let mut out = self.inner.distances(configurations)?;
        for (d, q) in out.iter_mut().zip(configurations) {
            if let Some((upper, _)) = self.envelope(q) {
                *d = d.min(upper);
            }
        }
        Ok(out)
    }

    fn distances_with_gradients(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, Vec<f64>)>, PlanningError> {
        let mut out = self.inner.distances_with_gradients(configurations)?;
        for ((d, gradient), q) in out.iter_mut().zip(configurations) {
            let Some((upper, j)) = self.envelope(q) else {
                continue;
            };
            if upper < *d {
                *d = upper;
                // a subgradient of sum_i r_i |q_i - q_ji|
                let qj = &self.measured[j].0;
                *gradient = q
                    .iter()
                    .zip(qj)
                    .zip(self.lipschitz.weights())
                    .map(|((a, b), r)| if a >= b { *r } else { -r })
                    .collect();
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Obstacle, Scene};
    use crate::planning::distance::ExactModel;
    use crate::robot::Arm;
    use std::sync::Arc;

    /// A model that says every configuration is far from everything.
    struct Optimist;

    impl DistanceModel for Optimist {
        fn distances(&self, qs: &[Vec<f64>]) -> Result<Vec<f64>, PlanningError> {
            Ok(vec![5.0; qs.len()])
        }

        fn distances_with_gradients(
            &self,
            qs: &[Vec<f64>],
        ) -> Result<Vec<(f64, Vec<f64>)>, PlanningError> {
            Ok(qs.iter().map(|q| (5.0, vec![0.0; q.len()])).collect())
        }
    }

    fn violation(q: Vec<f64>, estimate: f64, source: BoundSource) -> Violation {
        Violation {
            segment: 0,
            fraction: 0.5,
            configuration: q,
            lower_bound: estimate - 0.1,
            source,
            estimate: Some(estimate),
        }
    }

    #[test]
    fn a_refuted_place_caps_an_optimistic_model_and_its_gradient_points_away() {
        let arm = Arm::uniform(3, 1.0, 0.2).unwrap();
        let lipschitz = Lipschitz::of_arm(&arm);
        let mut model = SensorEnvelope::new(&Optimist, &lipschitz);
        assert_eq!(model.distances(&[vec![0.0; 3]]).unwrap(), vec![5.0]);
        let bad = vec![0.3, -0.2, 0.1];
        model.add(&[
            violation(bad.clone(), -0.1, BoundSource::Sensor),
            // a model's own violation is no measurement
            violation(vec![1.0, 1.0, 1.0], -0.5, BoundSource::Model),
        ]);
        assert_eq!(model.len(), 1);
        let at = model
            .distances_with_gradients(std::slice::from_ref(&bad))
            .unwrap();
        assert!((at[0].0 + 0.1).abs() < 1e-12, "{at:?}");
        let near = vec![0.35, -0.2, 0.1];
        let (d, g) = &model
            .distances_with_gradients(std::slice::from_ref(&near))
            .unwrap()[0];
        assert!((d - (-0.1 + lipschitz.distance(&near, &bad))).abs() < 1e-12);
        // a step along the gradient raises the envelope by its first-order amount
        let step = 1e-3;
        let moved: Vec<f64> = near.iter().zip(g).map(|(x, gi)| x + step * gi).collect();
        let after = model.distances(&[moved]).unwrap()[0];
        let norm2: f64 = g.iter().map(|x| x * x).sum();
        assert!((after - d - step * norm2).abs() < 1e-9, "{after} vs {d}");
        // far away the model's own answer stands
        assert_eq!(model.distances(&[vec![3.0, 3.0, 3.0]]).unwrap(), vec![5.0]);
    }

    /// The envelope is an upper bound of the true distance wherever it is built from exact
    /// readings: it never raises the truth, so planning on it never gets less safe.
    #[test]
    fn built_from_exact_readings_it_never_exceeds_the_truth() {
        let arm = Arm::uniform(3, 1.0, 0.2).unwrap();
        let obstacle = Obstacle::rectangle(0, [2.6, 0.0], [0.3, 0.4]).unwrap();
        let scene = Arc::new(Scene::new(arm.clone(), vec![obstacle]));
        let lipschitz = Lipschitz::of_arm(&arm);
        let mut model = SensorEnvelope::new(&Optimist, &lipschitz);
        let measured: Vec<Vec<f64>> = (0..10)
            .map(|i| vec![-0.5 + 0.1 * i as f64, 0.0, 0.0])
            .collect();
        let vs: Vec<Violation> = measured
            .iter()
            .map(|q| violation(q.clone(), scene.signed_distance(q), BoundSource::Sensor))
            .collect();
        model.add(&vs);
        let exact = ExactModel::new(scene.clone());
        let probes: Vec<Vec<f64>> = (0..200)
            .map(|i| {
                vec![
                    -0.6 + 0.006 * i as f64,
                    0.05 * (i % 7) as f64,
                    -0.03 * (i % 5) as f64,
                ]
            })
            .collect();
        let truth = exact.distances(&probes).unwrap();
        let envelope = model.distances(&probes).unwrap();
        for ((t, e), q) in truth.iter().zip(&envelope).zip(&probes) {
            assert!(e + 1e-9 >= *t, "envelope {e} below the truth {t} at {q:?}");
        }
        assert!(envelope.iter().any(|e| *e < 1.0), "the envelope never bit");
    }
}
