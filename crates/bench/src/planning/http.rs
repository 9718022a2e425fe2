//! `clearance-bench planning --http`: the README's planning example and variants, planned
//! through a local `clearance serve` (what `clearance plan` does: [`clearance::plan_cli::plan`])
//! and in-process on the same model, side by side.
//!
//! The server gets the quickstart environment (`examples/paper_environment.json`, then
//! `examples/paper_samples.json`). The in-process model is built the way the service builds
//! it: the same training draw and sensor seed, `GpModel::fit_auto` with the service's default
//! fit options, the samples appended; the report shows how far the two models' answers are
//! apart. Both plan on the lower bound at `--confidence` and certify with the model's bound
//! and the sensor (`--query-mode model`).
//!
//! In-process is timed twice: as a planner that depends on the core gets it (its RRT asks the
//! model only whether points clear, [`DistanceModel::clears`], which the GP decides from its
//! mean wherever it can) and computing every bound, as the server does for a query (the API
//! has no such question): the second ratio is what HTTP itself adds.

use super::problems::{start_and_goal, PlanningArgs};
use crate::measure::quantile;
use crate::BenchError;
use clearance::plan_cli::{PlanArgs, PlanOn};
use clearance::registry::Runtime;
use clearance_api::client::{Client, HttpDistanceModel};
use clearance_api::query::{QueryMode, QueryRequest, SamplesRequest};
use clearance_core::gp::{FitOptions, GpModel};
use clearance_core::model::Model;
use clearance_core::planning::{
    dense_min_distance, plan, DistanceModel, Formulation, LearnedModel, ModelCertifier,
    PlanOptions, PlanningError,
};
use clearance_core::robot::Arm;
use clearance_core::sampling::uniform_configurations;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use std::time::Instant;

/// A model that answers every question from its full answers: [`DistanceModel::clears`] by
/// the trait's default, from every lower bound, as a planner over HTTP gets it.
struct EveryBound<'a>(&'a dyn DistanceModel);

impl DistanceModel for EveryBound<'_> {
    fn distances(&self, configurations: &[Vec<f64>]) -> Result<Vec<f64>, PlanningError> {
        self.0.distances(configurations)
    }

    fn distances_with_gradients(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, Vec<f64>)>, PlanningError> {
        self.0.distances_with_gradients(configurations)
    }

    fn distances_with_estimates(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, f64)>, PlanningError> {
        self.0.distances_with_estimates(configurations)
    }
}

/// The section's markdown and JSON.
pub struct HttpResult {
    /// Markdown.
    pub markdown: String,
    /// JSON.
    pub json: serde_json::Value,
}

fn example(name: &str) -> Result<serde_json::Value, BenchError> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../examples")
        .join(name);
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(serde_json::from_str(&text)?)
}

/// Runs the comparison.
pub fn run(args: &PlanningArgs) -> Result<HttpResult, BenchError> {
    let (_server, url) = crate::http::start_server()?;
    let client = Client::new(url.clone(), None)?;
    let spec = example("paper_environment.json")?;
    let samples: SamplesRequest = serde_json::from_value(example("paper_samples.json")?)?;
    let state = client.put_environment("paper", &spec)?;
    client.upload("paper", &samples)?;
    // the same model in-process
    let runtime = Runtime::from_value(spec.clone(), &Default::default())?;
    let arm = runtime.planar_arm()?;
    let qs = uniform_configurations(&*arm, runtime.training.samples, runtime.training.seed);
    let ys = runtime.oracle.read(&qs, 1)?;
    let gp = match runtime.hyperparameters {
        Some(h) => GpModel::fit(arm.clone(), runtime.kernel, h, qs, ys)?,
        None => GpModel::fit_auto(arm.clone(), runtime.kernel, qs, ys, &FitOptions::default())?,
    };
    let gp = gp.append(
        samples.configurations.clone(),
        samples.distances.clone(),
        Some(runtime.max_samples),
    )?;
    let model = Arc::new(Model::from(gp));
    let probe = uniform_configurations(&arm, 50, 99);
    let served = client.query("paper", &QueryRequest::new(probe.clone()))?;
    let local = model.predict_mean(&probe);
    let gap = served
        .distance
        .iter()
        .zip(&local)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    // the README example, then variants: start and goal either side of the hexagon
    let mut pairs = vec![(
        vec![-0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        vec![1.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )];
    let mut rng = ChaCha8Rng::seed_from_u64(0x177F);
    for _ in 0..4 {
        pairs.push(start_and_goal(&runtime.scene, &mut rng, args.planner.d_min));
    }
    let options = args.planner.options(Formulation::Clearance);
    let hyper = state
        .hyperparameters
        .ok_or("the quickstart environment should serve a GP")?;
    let mut rows = vec![];
    let mut md = String::new();
    md.push_str("## Over HTTP: `clearance plan` against a local server vs in-process\n\n");
    md.push_str(&format!(
        "The quickstart environment (`examples/paper_environment.json` + \
         `examples/paper_samples.json`) on a local `clearance serve`; the same model built \
         in-process (largest difference of the two models' means over 50 configurations: \
         {gap:.2e}; served hyperparameters gamma {:.4}, noise {:.4}). Both plan on the lower \
         bound (P = {}) and certify with the model's bound and the sensor; same RRT seed. \
         Problem 0 is the README's example. Times are medians of {HTTP_REPEATS} plans each, \
         in-process and HTTP alternately. In-process twice: as the core's planner runs (its \
         RRT asks the GP only whether points clear, decided from the mean wherever it can) \
         and with every bound computed, as the server computes a query's.\n\n",
        hyper.gamma, hyper.noise_std, options.confidence
    ));
    md.push_str(
        "| problem | in-process (s) | in-process, every bound (s) | HTTP (s) | HTTP / in-process \
         | HTTP / in-process, every bound | certified (in-process, HTTP) \
         | true min d (in-process, HTTP) | L (in-process, HTTP) | HTTP requests |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
    );
    let (mut ratios, mut every_ratios) = (vec![], vec![]);
    for (k, (start, goal)) in pairs.iter().enumerate() {
        let certifier = ModelCertifier::new(
            arm.clone(),
            Some(model.clone()),
            Some((runtime.oracle.clone(), args.planner.oracle_samples)),
        )?;
        let planner = LearnedModel::lower_bound(model.clone(), options.planning_confidence)?;
        let plan_args = PlanArgs {
            server: url.clone(),
            env: "paper".into(),
            start: start.clone(),
            goal: goal.clone(),
            token: None,
            query_mode: QueryMode::Model,
            plan_on: PlanOn::LowerBound,
            quiet: true,
            planner: args.planner.clone(),
        };
        // in-process and HTTP alternately, HTTP_REPEATS times each: the medians are compared,
        // the first run of each is reported
        let (mut local, mut remote) = (None, None);
        let (mut t_locals, mut t_everys, mut t_remotes) = (vec![], vec![], vec![]);
        let every_bound = EveryBound(&planner);
        for _ in 0..HTTP_REPEATS {
            let timer = Instant::now();
            let here = plan(&planner, &certifier, &arm, start, goal, &options);
            t_locals.push(timer.elapsed().as_secs_f64());
            let timer = Instant::now();
            let every = plan(&every_bound, &certifier, &arm, start, goal, &options);
            t_everys.push(timer.elapsed().as_secs_f64());
            // the seed asks only the model (the certificate also the sensor, whose noise
            // differs from run to run): it must be the same search
            if let (Ok(a), Ok(b)) = (&here, &every) {
                if a.rrt != b.rrt {
                    return Err("every bound computed gave another RRT search".into());
                }
            }
            let timer = Instant::now();
            let there = clearance::plan_cli::plan(&plan_args);
            t_remotes.push(timer.elapsed().as_secs_f64());
            local.get_or_insert(here);
            remote.get_or_insert(there);
        }
        let (local, remote) = (local.expect("one run"), remote.expect("one run"));
        let (t_local, t_remote) = (quantile(&t_locals, 0.5), quantile(&t_remotes, 0.5));
        let t_every = quantile(&t_everys, 0.5);
        let (ratio, every_ratio) = (t_remote / t_local, t_remote / t_every);
        ratios.push(ratio);
        every_ratios.push(every_ratio);
        let truth = |p: &[Vec<f64>]| dense_min_distance(&runtime.scene, p, 0.01).0;
        let (lc, ld, ll) = match &local {
            Ok(o) => (o.certified.to_string(), truth(&o.path), o.length),
            Err(e) => (format!("error: {e}"), f64::NAN, f64::NAN),
        };
        let (rc, rd, rl, requests) = match &remote {
            Ok(o) => (
                o.certified.to_string(),
                truth(&o.path),
                o.length,
                o.requests,
            ),
            Err(e) => (format!("error: {}", e.message), f64::NAN, f64::NAN, 0),
        };
        eprintln!(
            "http problem {k}: in-process {t_local:.2} s ({lc}), every bound {t_every:.2} s, \
             HTTP {t_remote:.2} s ({rc}), {requests} requests"
        );
        md.push_str(&format!(
            "| {k} | {t_local:.3} | {t_every:.3} | {t_remote:.3} | {ratio:.2} | {every_ratio:.2} \
             | {lc}, {rc} | {ld:.3}, {rd:.3} | {ll:.2}, {rl:.2} | {requests} |\n"
        ));
        rows.push(serde_json::json!({
            "problem": k, "start": start, "goal": goal, "in_process_seconds": t_local,
            "http_seconds": t_remote, "ratio": ratio, "in_process_every_bound_seconds": t_every,
            "ratio_every_bound": every_ratio, "in_process_certified": lc,
            "http_certified": rc, "in_process_true_min": ld, "http_true_min": rd,
            "requests": requests,
        }));
    }
    md.push_str(&format!(
        "\nHTTP / in-process time: median {:.2}, max {:.2}; HTTP / in-process with every bound \
         computed: median {:.2}, max {:.2}.\n",
        quantile(&ratios, 0.5),
        quantile(&ratios, 1.0),
        quantile(&every_ratios, 0.5),
        quantile(&every_ratios, 1.0)
    ));
    let (costs_md, costs) = request_costs(&client, &model, &arm, &options)?;
    md.push_str(&costs_md);
    Ok(HttpResult {
        markdown: md,
        json: serde_json::json!({"model_gap": gap, "problems": rows, "request_costs": costs}),
    })
}

/// Plans of each problem, in-process and over HTTP alternately: the table compares the
/// medians of their times (this machine's speed varies from one second to the next).
const HTTP_REPEATS: usize = 3;

/// Calls per cell of the request-cost table.
const COST_CALLS: usize = 200;

/// What one planner call costs over HTTP against in-process, by batch size: the lower bound
/// alone (what the RRT and the certificate ask) and with its gradient (an optimiser
/// iteration), each the median of [`COST_CALLS`] calls, in-process and HTTP interleaved.
fn request_costs(
    client: &Client,
    model: &Arc<Model>,
    arm: &Arm,
    options: &PlanOptions,
) -> Result<(String, serde_json::Value), BenchError> {
    let mut remote = HttpDistanceModel::new(client.clone(), "paper", QueryMode::Model)?;
    remote.confidence = options.planning_confidence;
    remote.use_lower_bound = true;
    let local = LearnedModel::lower_bound(model.clone(), options.planning_confidence)?;
    let mut md = String::from(
        "\nOne planner call, by batch size (median of 200 calls each, in-process and HTTP \
         interleaved; the lower bound at the planning confidence, alone and with its gradient):\n\n\
         | configurations | bound: in-process (ms) | bound: HTTP (ms) | difference (ms) | \
         with gradient: in-process (ms) | with gradient: HTTP (ms) | difference (ms) |\n\
         |---|---|---|---|---|---|---|\n",
    );
    let mut json = vec![];
    for (k, batch) in [1usize, 8, 40, 160].into_iter().enumerate() {
        let qs = uniform_configurations(arm, batch, 500 + k as u64);
        let mut times = [vec![], vec![], vec![], vec![]];
        for _ in 0..COST_CALLS {
            let models: [&dyn DistanceModel; 2] = [&local, &remote];
            for (m, model) in models.into_iter().enumerate() {
                let timer = Instant::now();
                model.distances(&qs)?;
                times[m].push(timer.elapsed().as_secs_f64() * 1e3);
                let timer = Instant::now();
                model.distances_with_gradients(&qs)?;
                times[2 + m].push(timer.elapsed().as_secs_f64() * 1e3);
            }
        }
        let [a, b, c, d] = times.map(|t| quantile(&t, 0.5));
        md.push_str(&format!(
            "| {batch} | {a:.3} | {b:.3} | {:.3} | {c:.3} | {d:.3} | {:.3} |\n",
            b - a,
            d - c
        ));
        json.push(serde_json::json!({
            "configurations": batch, "bound_in_process_ms": a, "bound_http_ms": b,
            "gradient_in_process_ms": c, "gradient_http_ms": d,
        }));
    }
    Ok((md, serde_json::Value::Array(json)))
}
