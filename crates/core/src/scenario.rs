//! Generated scenes for the paper's protocol and for the experiments: the 7-DOF arm with unit
//! links and one random convex polygon in its reachable workspace.

use crate::error::Result;
use crate::geometry::{Obstacle, Scene};
use crate::robot::Arm;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The paper's arm: `dof` unit links of width 0.2, joints in `[-pi, pi]`.
pub fn paper_arm(dof: usize) -> Arm {
    Arm::uniform(dof, 1.0, 0.2).expect("the paper's arm is valid")
}

/// A random convex polygon: the convex hull of 3 to 8 points drawn in a disc of radius
/// `radius` around `centre`. Retries until the hull is not degenerate.
pub fn random_convex_polygon(rng: &mut ChaCha8Rng, centre: [f64; 2], radius: f64) -> Vec<[f64; 2]> {
    loop {
        let k = rng.random_range(3..=8);
        let points: Vec<[f64; 2]> = (0..k)
            .map(|_| {
                let r = radius * rng.random_range(0.3f64..1.0).sqrt();
                let t = rng.random_range(0.0..std::f64::consts::TAU);
                [centre[0] + r * t.cos(), centre[1] + r * t.sin()]
            })
            .collect();
        let hull = convex_hull(points);
        if hull.len() >= 3 && Obstacle::new(0, hull.clone()).is_ok() {
            return hull;
        }
    }
}

/// Counter-clockwise convex hull (Andrew's monotone chain), collinear points dropped.
pub fn convex_hull(mut points: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    points.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    points.dedup();
    if points.len() < 3 {
        return points;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * points.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
            Box::new(points.iter())
        } else {
            Box::new(points.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// The paper's environment number `seed`: the `dof`-link unit arm and one random convex
/// polygon placed so that the mean distance over uniform configurations is between 1.5 and 2.
///
/// Candidates are drawn (centre at radius 2 to 5, size 0.5 to 1.5) and kept when the mean
/// signed distance over 200 uniform configurations falls in the band; deterministic in `seed`.
pub fn paper_scene(seed: u64, dof: usize) -> Result<Scene> {
    let arm = paper_arm(dof);
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xC1EA);
    let reach = arm.reach();
    let mut best: Option<(f64, Scene)> = None;
    for _ in 0..200 {
        let r = rng.random_range(2.0..5.0) * reach / 7.0;
        let t = rng.random_range(0.0..std::f64::consts::TAU);
        let size = rng.random_range(0.5..1.5) * reach / 7.0;
        let polygon = random_convex_polygon(&mut rng, [r * t.cos(), r * t.sin()], size);
        let scene = Scene::new(arm.clone(), vec![Obstacle::new(0, polygon)?]);
        let mean = (0..200)
            .map(|_| scene.signed_distance(&arm.sample_uniform(&mut rng)))
            .sum::<f64>()
            / 200.0;
        let miss = (mean - 1.75).abs();
        if (1.5..=2.0).contains(&mean) {
            return Ok(scene);
        }
        if best.as_ref().is_none_or(|(m, _)| miss < *m) {
            best = Some((miss, scene));
        }
    }
    Ok(best.expect("at least one candidate").1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_scenes_have_the_papers_mean_distance() {
        for seed in 0..3 {
            let scene = paper_scene(seed, 7).unwrap();
            let qs = crate::sampling::uniform_configurations(scene.arm().unwrap(), 500, 99);
            let mean = qs.iter().map(|q| scene.signed_distance(q)).sum::<f64>() / 500.0;
            assert!((1.3..=2.2).contains(&mean), "seed {seed}: mean {mean}");
            assert_eq!(scene.as_planar().unwrap().obstacles().len(), 1);
        }
        let a = paper_scene(4, 7).unwrap();
        let b = paper_scene(4, 7).unwrap();
        let (a, b) = (a.as_planar().unwrap(), b.as_planar().unwrap());
        assert_eq!(a.obstacles()[0].vertices(), b.obstacles()[0].vertices());
    }

    #[test]
    fn hull_of_a_square_with_an_inner_point() {
        let hull = convex_hull(vec![
            [0.0, 0.0],
            [1.0, 0.0],
            [0.5, 0.5],
            [1.0, 1.0],
            [0.0, 1.0],
        ]);
        assert_eq!(hull.len(), 4);
    }
}
