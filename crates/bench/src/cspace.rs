//! `clearance bench cspace`: the C-space pictures of a 2-DOF arm (unit links, width 0.2) with
//! one square obstacle, as in the paper's Figs. 1b and 3.
//!
//! - `cspace_true_distance.png`: the geometric signed distance over the joint-angle grid, with
//!   its zero contour (the C-space obstacle's boundary);
//! - `cspace_confidence_gaussian.png`, `cspace_confidence_fk.png`: the model's confidence that
//!   the configuration is free, `P(d >= 0) = Phi(mu / std)`, under GP(Gaussian) and GP(FK)
//!   trained on noisy readings (eta 0.05, hyperparameters fitted by the marginal likelihood),
//!   with the true zero contour and the training configurations drawn on top.
//!
//! A table on stdout (and `cspace.md` in the output directory) counts, per model, the grid
//! configurations declared free at 95% confidence that are in fact in collision.

use super::measure::{machine_line, sig, write_output, Progress, Table};
use super::plot::{heatmap, Grid, Heatmap, DIVERGING, VIRIDIS};
use super::BenchError;
use clearance_core::geometry::{Obstacle, Scene};
use clearance_core::gp::{FitOptions, GpModel};
use clearance_core::kernel::KernelKind;
use clearance_core::oracle::{Oracle, SimulatedOracle};
use clearance_core::robot::Arm;
use clearance_core::sampling::uniform_configurations;
use statrs::distribution::{ContinuousCDF, Normal};
use std::f64::consts::PI;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// Flags of `clearance bench cspace`.
#[derive(Debug, Clone, clap::Args)]
pub struct CspaceArgs {
    /// Directory for the PNGs and `cspace.md` (created).
    #[arg(long, default_value = "bench-results/cspace")]
    pub out: PathBuf,
    /// Noisy training samples per model.
    #[arg(long, default_value_t = 200)]
    pub samples: usize,
    /// Grid cells per joint axis.
    #[arg(long, default_value_t = 200)]
    pub resolution: usize,
    /// Seed of the training configurations and of the sensor noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// Sensor noise of the training readings.
const NOISE: f64 = 0.05;

/// The scene of the figures: two unit links of width 0.2 and a square of side 0.6 centred at
/// (1.0, 0.8).
pub fn cspace_scene() -> Result<Scene, BenchError> {
    let arm = Arm::uniform(2, 1.0, 0.2)?;
    Ok(Scene::new(
        arm,
        vec![Obstacle::rectangle(0, [1.0, 0.8], [0.3, 0.3])?],
    ))
}

/// Runs the experiment.
pub fn run(args: CspaceArgs) -> Result<(), BenchError> {
    if args.resolution < 2 || args.samples < 10 {
        return Err("--resolution must be >= 2 and --samples >= 10".into());
    }
    let scene = Arc::new(cspace_scene()?);
    let arm = scene.arm().expect("a planar scene").clone();
    let n = args.resolution;
    let range = (-PI, PI);
    let centres = Grid::centres(range, range, n, n);
    let grid_qs: Vec<Vec<f64>> = centres.iter().map(|&(a, b)| vec![a, b]).collect();
    let truth: Vec<f64> = grid_qs.iter().map(|q| scene.signed_distance(q)).collect();
    let true_grid = Grid {
        x: range,
        y: range,
        nx: n,
        ny: n,
        values: truth.clone(),
    };
    let bound = truth.iter().fold(0.0f64, |m, d| m.max(d.abs()));
    std::fs::create_dir_all(&args.out)?;
    heatmap(
        &args.out.join("cspace_true_distance.png"),
        (760, 640),
        &Heatmap {
            title: "True signed distance d(q), 2-DOF arm and a square",
            axes: ("q1 (rad)", "q2 (rad)"),
            grid: &true_grid,
            range: (-bound, bound),
            colors: DIVERGING,
            legend: "d",
            contour: Some(&true_grid),
            points: &[],
        },
    )?;
    let qs = uniform_configurations(&arm, args.samples, args.seed);
    let oracle = SimulatedOracle::new(scene.clone(), NOISE, args.seed ^ 0xC5, Duration::ZERO)?;
    let ys = oracle.read(&qs, 1)?;
    let points: Vec<(f64, f64)> = qs.iter().map(|q| (q[0], q[1])).collect();
    let unit = Normal::new(0.0, 1.0)?;
    let mut table = Table::new(
        "C-space of a 2-DOF arm: P(d >= 0) = Phi(mu / std) on the grid",
        &[
            "model",
            "gamma",
            "noise std (fitted)",
            "grid MSE",
            "in collision but P(free) >= 0.95",
            "free but P(free) < 0.05",
        ],
    );
    let in_collision = truth.iter().filter(|d| **d < 0.0).count();
    let mut progress = Progress::new("cspace", 2);
    for (kind, name, file) in [
        (
            KernelKind::Gaussian,
            "GP(Gaussian)",
            "cspace_confidence_gaussian.png",
        ),
        (KernelKind::Fk, "GP(FK)", "cspace_confidence_fk.png"),
    ] {
        let model = GpModel::fit_auto(
            arm.clone(),
            kind,
            qs.clone(),
            ys.clone(),
            &FitOptions::default(),
        )?;
        let p = model.predict(&grid_qs);
        let confidence: Vec<f64> = p
            .mean
            .iter()
            .zip(&p.std)
            .map(|(m, s)| unit.cdf(m / s.max(1e-12)))
            .collect();
        let mse = p
            .mean
            .iter()
            .zip(&truth)
            .map(|(m, d)| (m - d).powi(2))
            .sum::<f64>()
            / truth.len() as f64;
        let false_free = confidence
            .iter()
            .zip(&truth)
            .filter(|(c, d)| **c >= 0.95 && **d < 0.0)
            .count();
        let false_collision = confidence
            .iter()
            .zip(&truth)
            .filter(|(c, d)| **c < 0.05 && **d >= 0.0)
            .count();
        let h = model.hyperparameters();
        table.row(vec![
            name.into(),
            sig(h.gamma, 3),
            sig(h.noise_std, 3),
            sig(mse, 3),
            format!("{false_free} of {in_collision}"),
            format!("{false_collision} of {}", truth.len() - in_collision),
        ]);
        let title = format!(
            "{name}: P(d >= 0), {} noisy samples (eta {NOISE})",
            args.samples
        );
        heatmap(
            &args.out.join(file),
            (760, 640),
            &Heatmap {
                title: &title,
                axes: ("q1 (rad)", "q2 (rad)"),
                grid: &Grid {
                    x: range,
                    y: range,
                    nx: n,
                    ny: n,
                    values: confidence,
                },
                range: (0.0, 1.0),
                colors: VIRIDIS,
                legend: "P(d>=0)",
                contour: Some(&true_grid),
                points: &points,
            },
        )?;
        progress.advance(1, name);
    }
    progress.finish();
    table.notes.push(format!(
        "Grid {n} x {n} over [-pi, pi]^2; square of side 0.6 centred at (1.0, 0.8); {} training \
         configurations, uniform, seed {}; std is the model's calibrated predictive std. \
         Black line: the true d = 0 contour; dots: training configurations.",
        args.samples, args.seed
    ));
    let md = format!(
        "## clearance bench cspace\n\n{}\n\n{}",
        machine_line(),
        table.to_markdown()
    );
    println!("{md}");
    write_output(&args.out, "cspace.md", &md)?;
    println!("figures written to {}", args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_figures_and_the_table_are_written() {
        let dir = tempfile::tempdir().unwrap();
        run(CspaceArgs {
            out: dir.path().to_path_buf(),
            samples: 40,
            resolution: 24,
            seed: 2,
        })
        .unwrap();
        for f in [
            "cspace_true_distance.png",
            "cspace_confidence_gaussian.png",
            "cspace_confidence_fk.png",
        ] {
            assert!(
                std::fs::metadata(dir.path().join(f)).unwrap().len() > 1000,
                "{f}"
            );
        }
        let md = std::fs::read_to_string(dir.path().join("cspace.md")).unwrap();
        assert!(md.contains("| GP(FK) |") && md.contains("| GP(Gaussian) |"));
    }

    #[test]
    fn the_square_is_reachable_and_some_configurations_collide() {
        let scene = cspace_scene().unwrap();
        assert!(scene.signed_distance(&[0.67, 0.0]) < 0.0);
        assert!(scene.signed_distance(&[-2.5, 0.0]) > 0.5);
    }
}
