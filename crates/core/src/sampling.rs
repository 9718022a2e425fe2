//! Configurations drawn uniformly within an arm's joint limits, reproducibly from a seed: the
//! training draws of the service and the test sets of the experiments.

use crate::robot::Arm;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Draws `n` uniform configurations within the arm's limits from `seed`.
pub fn uniform_configurations(arm: &Arm, n: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| arm.sample_uniform(&mut rng)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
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
