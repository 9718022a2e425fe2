//! `clearance bench accuracy`: the paper's Table I and Fig. 4 over several random
//! environments, with the coverage of the calibrated lower bounds.
//!
//! Runs [`super::protocol::run_environment`] for seeds `0..seeds`, then writes
//! - a markdown table (mean and standard deviation over seeds) beside the paper's numbers,
//! - a coverage table of the lower bounds (GP: `mu - z * std`; field: its cross-conformal
//!   bound) at P = .90/.95/.99 overall and near the obstacle, the in-collision test
//!   configurations the hybrid would have left to the model at each P, and the mean slack
//!   `d - lower_bound` at 0.95,
//! - `accuracy.json` with every environment's results and the aggregates,
//! - `accuracy_errors.png`, histograms of the absolute test errors per method (Fig. 4).

use super::measure::{machine_line, sig, write_output, Progress, Table};
use super::plot::{histograms, Series};
use super::protocol::{run_environment, EnvironmentResult, Method, ProtocolOptions, Strategy};
use super::BenchError;
use std::path::PathBuf;
use std::time::Instant;

/// Flags of `clearance bench accuracy`.
#[derive(Debug, Clone, clap::Args)]
pub struct AccuracyArgs {
    /// Number of random environments (seeds 0..seeds).
    #[arg(long, default_value_t = 5)]
    pub seeds: u64,
    /// Directory for `accuracy.md`, `accuracy.json` and `accuracy_errors.png` (created).
    #[arg(long, default_value = "bench-results/accuracy")]
    pub out: PathBuf,
    /// Training samples per environment.
    #[arg(long, default_value_t = 500)]
    pub train: usize,
    /// Noise-free test configurations per environment.
    #[arg(long, default_value_t = 2000)]
    pub test: usize,
    /// How the GP and field rows choose their training configurations (`active`: the
    /// service's active schedule, same number of readings).
    #[arg(long, value_enum, default_value_t = Strategy::Uniform)]
    pub strategy: Strategy,
}

/// The paper's Table I: (method, MSE, TPMSE, TNMSE, query us).
const PAPER: [(Method, Option<[f64; 3]>, f64); 4] = [
    (Method::GjkEpa, None, 466.9),
    (Method::KernelRegression, Some([0.78, 0.71, 2.76]), 10.4),
    (Method::GpGaussian, Some([0.50, 0.41, 2.92]), 1.8),
    (Method::GpFk, Some([0.06, 0.05, 0.12]), 6.7),
];

/// Mean and sample standard deviation.
fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len().max(1) as f64;
    let m = xs.iter().sum::<f64>() / n;
    let v = if xs.len() > 1 {
        xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (m, v.sqrt())
}

fn cell(xs: &[f64], digits: usize) -> String {
    if xs.is_empty() {
        return "-".into();
    }
    let (m, s) = mean_std(xs);
    format!("{} ± {}", sig(m, digits), sig(s, 2))
}

/// The aggregate tables of several environments' results.
pub fn tables(results: &[EnvironmentResult], train: usize) -> (Table, Table) {
    let methods: Vec<Method> = results
        .first()
        .map(|r| r.methods.iter().map(|m| m.method).collect())
        .unwrap_or_default();
    let per = |method: Method| {
        results
            .iter()
            .filter_map(move |r| r.methods.iter().find(|m| m.method == method))
    };
    let mut main = Table::new(
        "Accuracy and timing (mean ± std over environments) beside the paper's Table I",
        &[
            "method",
            "MSE",
            "TPMSE",
            "TNMSE",
            "MSE 0 < d < 0.5",
            "query single (us)",
            "query batch (us per configuration)",
            "training (s)",
            "paper MSE / TPMSE / TNMSE",
            "paper query (us)",
        ],
    );
    for &method in &methods {
        let col = |f: &dyn Fn(&super::protocol::MethodResult) -> Option<f64>| -> Vec<f64> {
            per(method).filter_map(f).collect()
        };
        let paper = PAPER.iter().find(|p| p.0 == method);
        main.row(vec![
            method.label().into(),
            cell(&col(&|m| m.mse), 3),
            cell(&col(&|m| m.tpmse), 3),
            cell(&col(&|m| m.tnmse), 3),
            cell(&col(&|m| m.near_mse), 3),
            cell(&col(&|m| Some(m.query_us_single)), 3),
            cell(&col(&|m| Some(m.query_us_batch)), 3),
            cell(&col(&|m| Some(m.train_seconds)), 3),
            paper
                .and_then(|p| p.1)
                .map_or("-".into(), |v| format!("{} / {} / {}", v[0], v[1], v[2])),
            paper.map_or("-".into(), |p| p.2.to_string()),
        ]);
    }
    let datasets: Vec<f64> = results.iter().map(|r| r.dataset_seconds).collect();
    main.notes.push(format!(
        "Dataset creation ({train} noisy oracle readings): {} s per environment (paper: 0.229 s \
         for 500). Paper training: 2.2 s (Gaussian), about 3.2 s (FK); paper times are MATLAB. \
         Query columns are microseconds per configuration: single = one configuration per call on \
         one thread; batch = the whole test set in one call (both cores), divided by its size. \
         Training includes the hyperparameter search (GP), the cross-validation of the \
         smoothing and the calibration's fold fits (field).",
        cell(&datasets, 3)
    ));
    let mut coverage = Table::new(
        "Coverage of the lower bound (GP: mu - z std; field: cross-conformal): share of test configurations with d >= bound, overall / near the obstacle (0 < d < 0.3)",
        &[
            "method",
            "P = 0.90",
            "P = 0.95",
            "P = 0.99",
            "in collision, left to the model by the hybrid (P = 0.90 / 0.95 / 0.99)",
            "mean slack d - bound (P = 0.95)",
        ],
    );
    let in_collision: usize = results.iter().map(|r| r.in_collision).sum();
    for &method in &methods {
        let rows: Vec<_> = per(method).collect();
        if rows.iter().all(|m| m.coverage.is_empty()) {
            continue;
        }
        let mut cells = vec![method.label().to_string()];
        for k in 0..3 {
            let overall: Vec<f64> = rows
                .iter()
                .filter_map(|m| m.coverage.get(k).map(|c| c.overall))
                .collect();
            let near: Vec<f64> = rows
                .iter()
                .filter_map(|m| m.coverage.get(k).map(|c| c.near))
                .filter(|v| v.is_finite())
                .collect();
            cells.push(format!(
                "{} / {}",
                sig(mean_std(&overall).0, 3),
                sig(mean_std(&near).0, 3)
            ));
        }
        let unsafe_at = |k: usize| -> usize {
            rows.iter()
                .filter_map(|m| m.unsafe_by_confidence.get(k))
                .sum()
        };
        cells.push(format!(
            "{} / {} / {} of {in_collision}",
            unsafe_at(0),
            unsafe_at(1),
            unsafe_at(2)
        ));
        let slack: Vec<f64> = rows.iter().filter_map(|m| m.mean_slack).collect();
        cells.push(cell(&slack, 3));
        coverage.row(cells);
    }
    let near: usize = results.iter().map(|r| r.near).sum();
    coverage.notes.push(format!(
        "Means over environments; {near} near-obstacle and {in_collision} in-collision test \
         configurations in all. Nominal: 0.90 / 0.95 / 0.99."
    ));
    (main, coverage)
}

/// Runs the experiment.
pub fn run(args: AccuracyArgs) -> Result<(), BenchError> {
    if args.seeds == 0 || args.train < 10 || args.test < 10 {
        return Err("--seeds must be >= 1, --train and --test >= 10".into());
    }
    let options = ProtocolOptions {
        train: args.train,
        test: args.test,
        strategy: args.strategy,
        ..ProtocolOptions::default()
    };
    let started = Instant::now();
    let mut results = Vec::new();
    let mut progress = Progress::new("accuracy", args.seeds);
    for seed in 0..args.seeds {
        let r = run_environment(seed, &options)?;
        progress.advance(1, &format!("environment {seed}"));
        results.push(r);
    }
    progress.finish();
    let (main, coverage) = tables(&results, options.train);
    let md = format!(
        "## clearance bench accuracy\n\n{}\n{} environments (seeds 0..{}), {}-DOF arm, {} training \
         samples (eta {}; GP and field rows: {} training), {} noise-free test configurations \
         each.\n\n{}\n{}\nTotal run time {:.0} s.\n",
        machine_line(),
        args.seeds,
        args.seeds,
        options.dof,
        options.train,
        options.noise_std,
        match options.strategy {
            Strategy::Uniform => "uniform",
            Strategy::Active => "active",
        },
        options.test,
        main.to_markdown(),
        coverage.to_markdown(),
        started.elapsed().as_secs_f64()
    );
    println!("{md}");
    write_output(&args.out, "accuracy.md", &md)?;
    let json = serde_json::json!({
        "seeds": args.seeds,
        "train": options.train,
        "test": options.test,
        "noise_std": options.noise_std,
        "strategy": options.strategy,
        "tables": [
            {"title": main.title, "headers": main.headers, "rows": main.rows},
            {"title": coverage.title, "headers": coverage.headers, "rows": coverage.rows},
        ],
        "environments": results,
    });
    write_output(&args.out, "accuracy.json", &serde_json::to_string(&json)?)?;
    let pooled: Vec<(Method, Vec<f64>)> = options
        .methods
        .iter()
        .map(|&method| {
            let errors: Vec<f64> = results
                .iter()
                .flat_map(|r| r.methods.iter().filter(move |m| m.method == method))
                .flat_map(|m| m.absolute_errors.iter().copied())
                .collect();
            (method, errors)
        })
        .filter(|(_, e)| !e.is_empty())
        .collect();
    let series: Vec<Series> = pooled
        .iter()
        .map(|(m, e)| Series {
            name: m.label(),
            values: e,
        })
        .collect();
    histograms(
        &args.out.join("accuracy_errors.png"),
        (900, 560),
        "Absolute error |prediction - d| on the test sets (all environments)",
        "absolute error (errors of 1.95 and more in the last bin)",
        &series,
        2.0,
        40,
    )?;
    println!("written to {}", args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_sample_std() {
        let (m, s) = mean_std(&[1.0, 2.0, 3.0]);
        assert!((m - 2.0).abs() < 1e-12 && (s - 1.0).abs() < 1e-12);
        assert_eq!(mean_std(&[4.0]), (4.0, 0.0));
    }

    #[test]
    fn tables_aggregate_a_small_protocol_run() {
        let options = ProtocolOptions {
            dof: 3,
            train: 40,
            test: 60,
            methods: vec![Method::GjkEpa, Method::GpFk],
            single_queries: 5,
            ..ProtocolOptions::default()
        };
        let results: Vec<_> = (0..2)
            .map(|s| run_environment(s, &options).unwrap())
            .collect();
        let (main, coverage) = tables(&results, 40);
        assert!(
            main.notes[0].contains("(40 noisy oracle readings)"),
            "{:?}",
            main.notes
        );
        assert_eq!(main.rows.len(), 2);
        assert_eq!(main.rows[0][0], "GJK/EPA");
        assert_eq!(main.rows[0][1], "-");
        assert!(main.rows[1][1].contains('±'));
        assert_eq!(coverage.rows.len(), 1);
        assert!(coverage.rows[0][4].ends_with(&format!(
            "of {}",
            results.iter().map(|r| r.in_collision).sum::<usize>()
        )));
        assert_eq!(coverage.rows[0][4].matches(" / ").count(), 2);
        assert!(coverage.rows[0][5].contains('±'));
    }
}
