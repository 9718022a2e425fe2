//! `clearance bench scaling`: how the cost of a query and of training grows.
//!
//! - *obstacles*: per-configuration cost of the geometric signed distance among 1 to 1000 small
//!   boxes (a scene as it comes from a point cloud) against the GP(FK) mean and mean + std and
//!   the workspace field's mean and mean + lower bound at N = 500, whose cost does not depend
//!   on the scene;
//! - *samples*: for N = 250 ... 8000, the fit with fixed hyperparameters (with and without the
//!   calibration), an append of 100 samples against a full refactorisation, and batched query
//!   cost on one and two threads;
//! - *field*: for the workspace field, the fit (smoothing given, and cross-validated), an
//!   append of 100 samples, and the query cost of mean and mean + lower bound against N;
//! - *speed*: the project's speed targets, each figure next to its target (see
//!   [`super::speed`]).
//!
//! Every table is measured in one run so that its ratios compare like with like; absolute times
//! on shared machines drift.

use super::measure::{best_time, machine_line, micros_per, sig, write_output, Progress, Table};
use super::workload::{
    one_thread, paper_samples, reference_hyperparameters, two_threads, BATCH, DOF,
};
use super::BenchError;
use clearance_core::geometry::{Obstacle, Scene};
use clearance_core::gp::{GpModel, Hyperparameters};
use clearance_core::kernel::KernelKind;
use clearance_core::sampling::uniform_configurations;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Which part of the experiment to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Section {
    /// Every section.
    All,
    /// Query cost against the number of obstacles.
    Obstacles,
    /// Training and query cost against the training-set size.
    Samples,
    /// The workspace field's training and query cost against the training-set size.
    Field,
    /// The speed targets.
    Speed,
}

/// Flags of `clearance bench scaling`.
#[derive(Debug, Clone, clap::Args)]
pub struct ScalingArgs {
    /// Directory for `scaling.md` and `scaling.json` (created); stdout only when absent.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Which section to run.
    #[arg(long, value_enum, default_value_t = Section::All)]
    pub section: Section,
    /// Training-set sizes of the samples section (comma separated).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "250,500,1000,2000,4000,8000"
    )]
    pub sizes: Vec<usize>,
    /// Training-set sizes of the field section (comma separated).
    #[arg(long, value_delimiter = ',', default_value = "250,500,1000,2000,5000")]
    pub field_sizes: Vec<usize>,
    /// Obstacle counts of the obstacles section (comma separated).
    #[arg(long, value_delimiter = ',', default_value = "1,10,100,1000")]
    pub obstacles: Vec<usize>,
    /// Seconds of repetitions per timed figure (each figure is the fastest of its repetitions).
    #[arg(long, default_value_t = 0.5)]
    pub budget: f64,
    /// Base URL of a running service for the HTTP figure of the speed section (e.g.
    /// `http://127.0.0.1:8080`); without it the speed section starts one in-process.
    #[arg(long)]
    pub server: Option<String>,
}

/// Runs the experiment.
pub fn run(args: ScalingArgs) -> Result<(), BenchError> {
    let budget = Duration::from_secs_f64(args.budget.max(0.01));
    let started = Instant::now();
    let hyper = reference_hyperparameters()?;
    let mut tables = Vec::new();
    let mut header = format!(
        "## clearance bench scaling\n\n{}\nGP(FK), {DOF}-DOF paper arm, f64, batch {BATCH}; \
         fixed hyperparameters (fitted once on 500 samples): gamma {}, amplitude {}, noise {}, \
         mean {}.\n",
        machine_line(),
        sig(hyper.gamma, 4),
        sig(hyper.amplitude, 4),
        sig(hyper.noise_std, 4),
        sig(hyper.mean, 4)
    );
    header += "Each figure is the fastest of its repetitions within the time budget (other processes only add time).\n";
    println!("{header}");
    let all = args.section == Section::All;
    if all || args.section == Section::Obstacles {
        let t = obstacles_table(&args.obstacles, hyper, budget)?;
        println!("{}", t.to_markdown());
        tables.push(t);
    }
    if all || args.section == Section::Samples {
        let t = samples_table(&args.sizes, hyper, budget)?;
        println!("{}", t.to_markdown());
        tables.push(t);
    }
    if all || args.section == Section::Field {
        let t = super::field_scaling::field_table(&args.field_sizes, budget)?;
        println!("{}", t.to_markdown());
        tables.push(t);
    }
    if all || args.section == Section::Speed {
        for t in super::speed::speed_table(hyper, budget, args.server.as_deref())? {
            println!("{}", t.to_markdown());
            tables.push(t);
        }
    }
    let footer = format!("Total run time {:.0} s.\n", started.elapsed().as_secs_f64());
    println!("{footer}");
    if let Some(dir) = &args.out {
        let mut md = header + "\n";
        for t in &tables {
            md += &t.to_markdown();
            md += "\n";
        }
        md += &footer;
        write_output(dir, "scaling.md", &md)?;
        let json: Vec<serde_json::Value> = tables
            .iter()
            .map(|t| {
                serde_json::json!({
                    "title": t.title, "headers": t.headers, "rows": t.rows, "notes": t.notes
                })
            })
            .collect();
        write_output(dir, "scaling.json", &serde_json::to_string_pretty(&json)?)?;
    }
    Ok(())
}

/// A scene of the paper's arm among `count` small random boxes in its workspace.
pub fn boxes_scene(count: usize, seed: u64) -> Result<Scene, BenchError> {
    let arm = clearance_core::scenario::paper_arm(DOF);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let reach = arm.reach();
    let obstacles = (0..count)
        .map(|i| {
            let r = rng.random_range(0.25..0.95) * reach;
            let t = rng.random_range(0.0..std::f64::consts::TAU);
            let half = [rng.random_range(0.05..0.15), rng.random_range(0.05..0.15)];
            Obstacle::rectangle(i, [r * t.cos(), r * t.sin()], half)
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Scene::new(arm, obstacles))
}

fn obstacles_table(
    counts: &[usize],
    hyper: Hyperparameters,
    budget: Duration,
) -> Result<Table, BenchError> {
    let mut t = Table::new(
        "Query cost against the number of obstacles (one core, us per configuration)",
        &[
            "obstacles",
            "geometry (parry, exact)",
            "GP(FK) mean",
            "GP(FK) mean+std",
            "geometry / GP mean",
            "geometry / GP mean+std",
            "field mean",
            "field mean+bound",
            "geometry / field mean+bound",
        ],
    );
    let one = one_thread()?;
    let mut progress = Progress::new("scaling: obstacles", counts.len() as u64);
    for &count in counts {
        let scene = Arc::new(boxes_scene(count, 11 + count as u64)?);
        let arm = scene.arm().expect("a planar scene").clone();
        let qs = uniform_configurations(&arm, 500, 3);
        let ys: Vec<f64> = qs.iter().map(|q| scene.signed_distance(q)).collect();
        let field = super::field_scaling::fit_given(&arm, qs.clone(), ys.clone())?;
        let model = GpModel::fit(arm.clone(), KernelKind::Fk, hyper, qs, ys)?;
        let test = uniform_configurations(&arm, BATCH, 4);
        // fewer configurations for the geometry of large scenes: one pass is already long
        let geo_n = (BATCH * 10 / count.max(10)).clamp(50, BATCH);
        let geo = best_time(budget, 50, || {
            let s: f64 = test[..geo_n].iter().map(|q| scene.signed_distance(q)).sum();
            std::hint::black_box(s);
        });
        let mean = best_time(budget, 50, || {
            std::hint::black_box(model.predict_mean_serial(&test));
        });
        let full = best_time(budget, 50, || {
            std::hint::black_box(model.predict_serial(&test));
        });
        let (field_mean, field_full) =
            super::field_scaling::query_times(&one, &field, &test, budget)?;
        let (g, m, f) = (
            micros_per(geo, geo_n),
            micros_per(mean, BATCH),
            micros_per(full, BATCH),
        );
        let (fm, ff) = (micros_per(field_mean, BATCH), micros_per(field_full, BATCH));
        t.row(vec![
            count.to_string(),
            sig(g, 3),
            sig(m, 3),
            sig(f, 3),
            sig(g / m, 3),
            sig(g / f, 3),
            sig(fm, 3),
            sig(ff, 3),
            sig(g / ff, 3),
        ]);
        progress.advance(1, &format!("{count} obstacles"));
    }
    progress.finish();
    t.notes.push(format!(
        "Boxes of half extents 0.05-0.15 at 0.25-0.95 of the reach; GP trained on 500 exact labels \
         of the same scene; batch {BATCH}, `predict_mean_serial` / `predict_serial`; geometry is \
         `Scene::signed_distance` (7 links x every obstacle, `parry2d-f64` contact). Field: \
         trained on the same 500 labels with the smoothing given (1e-4), default resolution, \
         `predict_mean` / `predict` at P = 0.95 in a one-thread rayon pool."
    ));
    Ok(t)
}

fn samples_table(
    sizes: &[usize],
    hyper: Hyperparameters,
    budget: Duration,
) -> Result<Table, BenchError> {
    let mut t = Table::new(
        "Training and query cost against the training-set size N",
        &[
            "N",
            "fit (s)",
            "factorise (s)",
            "append 100 (s)",
            "refactorise N+100 (s)",
            "refactorise / append",
            "mean 1T (us)",
            "mean+std 1T (us)",
            "mean 2T (us)",
            "mean+std 2T (us)",
            "mean+std / mean (1T)",
            "2T speed-up (mean+std)",
        ],
    );
    let pool = two_threads()?;
    let kind = KernelKind::Fk;
    // the training figures grow like N^3: weigh each size by it for the ETA
    let weight = |n: usize| ((n as f64 / 250.0).powi(3).ceil() as u64).max(1);
    let mut progress = Progress::new("scaling: samples", sizes.iter().map(|&n| weight(n)).sum());
    for &n in sizes {
        let (scene, mut qs, mut ys) = paper_samples(n + 100, 5)?;
        let arm = scene.arm().expect("a planar scene").clone();
        let (extra_q, extra_y) = (qs.split_off(n), ys.split_off(n));
        let all_q: Vec<Vec<f64>> = qs.iter().chain(&extra_q).cloned().collect();
        let all_y: Vec<f64> = ys.iter().chain(&extra_y).copied().collect();
        // large N: one repetition of each training figure
        let train_budget = if n >= 2000 { Duration::ZERO } else { budget };
        let fit = best_time(train_budget, 5, || {
            let m = GpModel::fit(arm.clone(), kind, hyper, qs.clone(), ys.clone());
            std::hint::black_box(m.map(|m| m.len()).unwrap_or(0));
        });
        let prior = GpModel::prior(arm.clone(), kind, hyper)?;
        let mut base = None;
        let factorise = best_time(train_budget, 5, || {
            base = Some(prior.append(qs.clone(), ys.clone(), None));
        });
        let base = base.ok_or("no factorisation ran")??;
        let append = best_time(train_budget, 5, || {
            let m = base.append(extra_q.clone(), extra_y.clone(), None);
            std::hint::black_box(m.map(|m| m.len()).unwrap_or(0));
        });
        let refit = best_time(train_budget, 5, || {
            let m = prior.append(all_q.clone(), all_y.clone(), None);
            std::hint::black_box(m.map(|m| m.len()).unwrap_or(0));
        });
        let test = uniform_configurations(&arm, BATCH, 6);
        let query_budget = if n >= 4000 { Duration::ZERO } else { budget };
        let mean1 = best_time(query_budget, 20, || {
            std::hint::black_box(base.predict_mean_serial(&test));
        });
        let full1 = best_time(query_budget, 20, || {
            std::hint::black_box(base.predict_serial(&test));
        });
        let mean2 = best_time(query_budget, 20, || {
            std::hint::black_box(pool.install(|| base.predict_mean(&test)));
        });
        let full2 = best_time(query_budget, 20, || {
            std::hint::black_box(pool.install(|| base.predict(&test)));
        });
        let s = |d: Duration| d.as_secs_f64();
        t.row(vec![
            n.to_string(),
            sig(s(fit), 3),
            sig(s(factorise), 3),
            sig(s(append), 3),
            sig(s(refit), 3),
            sig(s(refit) / s(append), 3),
            sig(micros_per(mean1, BATCH), 3),
            sig(micros_per(full1, BATCH), 3),
            sig(micros_per(mean2, BATCH), 3),
            sig(micros_per(full2, BATCH), 3),
            sig(s(full1) / s(mean1), 3),
            sig(s(full1) / s(full2), 3),
        ]);
        progress.advance(weight(n), &format!("N = {n}"));
    }
    progress.finish();
    t.notes.push(
        "fit = `GpModel::fit` (kernel matrix, Cholesky and the leave-one-out calibration on at \
         most 1500 samples, which needs an inverse); factorise = `GpModel::prior(..).append(all)` \
         (kernel matrix and Cholesky only); append 100 = `append` of 100 samples to the model of N; \
         refactorise N+100 = `prior.append` of all N+100. Query columns: us per configuration, \
         batch 1000, `predict_mean_serial`/`predict_serial` (1T) and `predict_mean`/`predict` in a \
         two-thread rayon pool (2T). From N = 2000 the training figures are one run each, from \
         N = 4000 the query figures too."
            .into(),
    );
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HYPER: Hyperparameters = Hyperparameters {
        gamma: 0.06,
        amplitude: 0.09,
        noise_std: 0.23,
        mean: 1.8,
    };

    #[test]
    fn box_scenes_have_the_asked_number_of_obstacles_in_reach() {
        let scene = boxes_scene(25, 3).unwrap();
        assert_eq!(
            scene.as_planar().expect("a planar scene").obstacles().len(),
            25
        );
        let reach = scene.arm().expect("a planar scene").reach();
        for o in scene.as_planar().expect("a planar scene").obstacles() {
            for v in o.vertices() {
                assert!(v[0].hypot(v[1]) < reach + 0.3);
            }
        }
    }

    #[test]
    fn small_tables_have_one_row_per_size_and_finite_figures() {
        let budget = Duration::from_millis(1);
        let t = obstacles_table(&[1, 3], HYPER, budget).unwrap();
        assert_eq!(t.rows.len(), 2);
        assert_eq!(t.rows[0].len(), t.headers.len());
        let t = samples_table(&[40, 80], HYPER, budget).unwrap();
        assert_eq!(t.rows.len(), 2);
        assert_eq!(t.rows[1][0], "80");
        for row in &t.rows {
            assert_eq!(row.len(), t.headers.len());
            for cell in &row[1..] {
                let x: f64 = cell.parse().unwrap();
                assert!(x.is_finite() && x > 0.0, "{cell}");
            }
        }
    }
}
