//! The physical ranges every numerical input must lie in: one place for each bound.
//!
//! Finite is not enough. A joint limit of `1e308` overflows the sampler's `high - low`, an
//! amplitude of `1e308` turns every kernel entry into infinity, a label of `1e200` makes a
//! model claim `1e199` of clearance. So lengths, coordinates, angles, hyperparameters and
//! labels are bounded here, relative to a robot of at most [`MAX_LINK_SIZE`] per link, and every
//! constructor and check in the crate refers to these constants; the service documents them.
//!
//! Units are those of the scene (the paper uses metres); angles are radians.

use crate::error::{CoreError, Result};

/// Largest link length or width.
pub const MAX_LINK_SIZE: f64 = 1e3;
/// Largest absolute coordinate of an obstacle vertex.
pub const MAX_COORDINATE: f64 = 1e5;
/// Largest absolute joint limit: a revolute joint turns at most two full turns either way.
pub const MAX_JOINT_LIMIT: f64 = 4.0 * std::f64::consts::PI;
/// Largest absolute joint angle of a queried or uploaded configuration (outside the limits is
/// allowed, the answers are then extrapolations; beyond this it is a mistake).
pub const MAX_JOINT_ANGLE: f64 = 1e3;
/// Most obstacles in one scene.
pub const MAX_OBSTACLES: usize = 1_000;
/// Most vertices of one obstacle.
pub const MAX_VERTICES: usize = 256;
/// Range of the GP's `gamma` (inverse squared length scale).
pub const GAMMA_RANGE: (f64, f64) = (1e-8, 1e8);
/// Range of the GP's `amplitude` (signal variance factor).
pub const AMPLITUDE_RANGE: (f64, f64) = (1e-12, 1e12);
/// Range of a noise standard deviation (model or sensor), in scene units.
pub const NOISE_STD_RANGE: (f64, f64) = (1e-9, 1e4);
/// Largest absolute prior mean of the distance.
pub const MAX_PRIOR_MEAN: f64 = 1e6;

/// The largest absolute signed distance a label may claim: twice the arm's reach plus the
/// farthest obstacle vertex from the base plus the widest link (the factor two leaves room for
/// sensor noise and offsets), or, without obstacles (a remote sensor whose scene is unknown),
/// with [`MAX_COORDINATE`] for the farthest vertex. A reading beyond it cannot be a distance
/// between this arm and any obstacle of the scene.
pub fn max_label(reach: f64, widest_link: f64, farthest_vertex: Option<f64>) -> f64 {
    2.0 * (reach + widest_link + farthest_vertex.unwrap_or(MAX_COORDINATE))
}

/// Checks that `value` (named `what`) lies in `[low, high]`.
pub fn check_range(what: &str, value: f64, (low, high): (f64, f64)) -> Result<()> {
    if value.is_finite() && value >= low && value <= high {
        Ok(())
    } else {
        Err(CoreError::InvalidArgument(format!(
            "{what} must lie in [{low:e}, {high:e}], got {value}"
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_refuse_the_extremes() {
        assert!(check_range("x", 1.0, AMPLITUDE_RANGE).is_ok());
        for bad in [0.0, 1e308, f64::INFINITY, f64::NAN, -1.0] {
            let e = check_range("amplitude", bad, AMPLITUDE_RANGE).unwrap_err();
            assert!(e.to_string().contains("amplitude must lie in"), "{e}");
        }
    }

    #[test]
    fn label_bound_grows_with_the_scene() {
        assert_eq!(max_label(7.0, 0.2, Some(5.0)), 24.4);
        assert_eq!(max_label(7.0, 0.2, None), 2.0 * (7.2 + MAX_COORDINATE));
    }
}
