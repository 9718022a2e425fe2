//! Distance oracles: the sensors that give noisy readings of the distance to collision.
//!
//! The [`Oracle`] trait is what the hybrid and the trainers use; [`SimulatedOracle`] is the
//! built-in sensor (geometric signed distance plus seeded Gaussian noise). A remote sensor
//! over HTTP lives with the service, which is what talks HTTP.

use crate::error::OracleError;
use crate::geometry::Scene;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// A source of distance readings.
pub trait Oracle: Send + Sync {
    /// For every configuration, the mean of `repeats` independent noisy readings
    /// (`repeats >= 1`). One call is one round trip to the sensor, whatever the batch size.
    fn read(&self, configurations: &[Vec<f64>], repeats: usize) -> Result<Vec<f64>, OracleError>;

    /// The standard deviation of one reading, when the sensor knows it.
    fn noise_std(&self) -> Option<f64>;

    /// The noise-free distances, where the oracle can compute them.
    fn exact(&self, configurations: &[Vec<f64>]) -> Result<Vec<f64>, OracleError> {
        let _ = configurations;
        Err(OracleError::Unsupported(
            "this oracle cannot give noise-free distances".into(),
        ))
    }
}

/// The geometric signed distance plus `N(0, noise_std^2)` noise from a seeded ChaCha RNG, with
/// an optional latency per call that mimics a real sensor's cost.
///
/// The sequence of readings is a pure function of the seed and the order of calls.
#[derive(Debug)]
pub struct SimulatedOracle {
    scene: Arc<Scene>,
    noise: Normal<f64>,
    noise_std: f64,
    latency: Duration,
    rng: Mutex<ChaCha8Rng>,
}

impl SimulatedOracle {
    /// A simulated sensor over `scene`. `noise_std` must be finite and `>= 0`.
    pub fn new(
        scene: Arc<Scene>,
        noise_std: f64,
        seed: u64,
        latency: Duration,
    ) -> Result<Self, OracleError> {
        let noise = Normal::new(0.0, noise_std).map_err(|e| {
            OracleError::Unsupported(format!("noise_std must be finite and >= 0: {e}"))
        })?;
        Ok(Self {
            scene,
            noise,
            noise_std,
            latency,
            rng: Mutex::new(ChaCha8Rng::seed_from_u64(seed)),
        })
    }

    /// The scene whose geometry the sensor measures.
    pub fn scene(&self) -> &Arc<Scene> {
        &self.scene
    }
}

impl Oracle for SimulatedOracle {
    fn read(&self, configurations: &[Vec<f64>], repeats: usize) -> Result<Vec<f64>, OracleError> {
        let repeats = repeats.max(1);
        if !self.latency.is_zero() {
            std::thread::sleep(self.latency);
        }
        let truth = self.exact(configurations)?;
        let mut rng = self.rng.lock().unwrap_or_else(|p| p.into_inner());
        Ok(truth
            .into_iter()
            .map(|d| {
                let noise: f64 = (0..repeats).map(|_| self.noise.sample(&mut *rng)).sum();
                d + noise / repeats as f64
            })
            .collect())
    }

    fn noise_std(&self) -> Option<f64> {
        Some(self.noise_std)
    }

    fn exact(&self, configurations: &[Vec<f64>]) -> Result<Vec<f64>, OracleError> {
        if self.scene.has_no_obstacles() {
            return Err(OracleError::Unsupported(
                "a simulated sensor needs at least one obstacle".into(),
            ));
        }
        Ok(self.scene.signed_distances(configurations))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Obstacle;
    use crate::robot::Arm;

    fn scene() -> Arc<Scene> {
        let arm = Arm::uniform(2, 1.0, 0.2).unwrap();
        let obs = Obstacle::rectangle(0, [3.5, 0.0], [0.5, 0.5]).unwrap();
        Arc::new(Scene::new(arm, vec![obs]))
    }

    #[test]
    fn readings_are_reproducible_and_centred() {
        let q = vec![vec![0.0, 0.0]; 4000];
        let a = SimulatedOracle::new(scene(), 0.05, 3, Duration::ZERO).unwrap();
        let b = SimulatedOracle::new(scene(), 0.05, 3, Duration::ZERO).unwrap();
        let (ra, rb) = (a.read(&q, 1).unwrap(), b.read(&q, 1).unwrap());
        assert_eq!(ra, rb);
        let mean = ra.iter().sum::<f64>() / ra.len() as f64;
        let var = ra.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / ra.len() as f64;
        assert!((mean - 1.0).abs() < 0.005, "mean {mean}");
        assert!((var.sqrt() - 0.05).abs() < 0.003, "std {}", var.sqrt());
    }

    #[test]
    fn averaging_shrinks_the_noise() {
        let q = vec![vec![0.0, 0.0]; 4000];
        let o = SimulatedOracle::new(scene(), 0.05, 9, Duration::ZERO).unwrap();
        let r = o.read(&q, 4).unwrap();
        let var = r.iter().map(|x| (x - 1.0).powi(2)).sum::<f64>() / r.len() as f64;
        assert!((var.sqrt() - 0.025).abs() < 0.002, "std {}", var.sqrt());
        assert_eq!(o.exact(&q[..1]).unwrap(), vec![1.0]);
    }
}
