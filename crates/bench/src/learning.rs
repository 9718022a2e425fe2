//! `clearance bench learning`: does learning from the sensor shorten its queue?
//!
//! A repeated near-obstacle workload is replayed through the real service (this executable's
//! `clearance serve` on 127.0.0.1) with hybrid queries: `tasks` short straight paths of
//! `waypoints` configurations each, starting within 0.05-0.6 of the paper scene's obstacle,
//! queried `rounds` times over, each round every path shifted by its own uniform offset of at
//! most `jitter` rad per joint (repeated plans through one region, never the same
//! configurations twice). Every model kind runs twice from the same coarse start (the
//! same `initial` uniform readings): with `learn_from_oracle` and without. After each round the
//! run waits until every reading the round took has been learned, then records
//! - the round's sensor share (configurations answered by the sensor),
//! - the model's MSE against the exact distance on the workload's configurations with
//!   `0 < d < 0.5`,
//! - configurations in collision that the model answered (a hybrid answer from the model whose
//!   true distance is negative: what must never happen),
//!
//! beside the share that exact distances would need (configurations with `d < threshold`).
//! Writes `learning.md`, `learning.json` and `learning_share.png`.

use super::http::start_server;
use super::measure::{machine_line, sig, write_output, Progress, Table};
use super::plot::{lines, Line};
use super::BenchError;
use clearance_core::geometry::Scene;
use clearance_core::sampling::uniform_configurations;
use clearance_core::scenario::paper_scene;
use serde_json::{json, Value};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Flags of `clearance bench learning`.
#[derive(Debug, Clone, clap::Args)]
pub struct LearningArgs {
    /// Times the workload is replayed.
    #[arg(long, default_value_t = 10)]
    pub rounds: usize,
    /// Paths in the workload.
    #[arg(long, default_value_t = 10)]
    pub tasks: usize,
    /// Configurations per path.
    #[arg(long, default_value_t = 40)]
    pub waypoints: usize,
    /// Uniform readings of the coarse starting model.
    #[arg(long, default_value_t = 50)]
    pub initial: usize,
    /// The hybrid's threshold.
    #[arg(long, default_value_t = 0.2)]
    pub threshold: f64,
    /// Readings averaged per sensor answer.
    #[arg(long, default_value_t = 5)]
    pub oracle_samples: usize,
    /// Each round shifts every path by a uniform offset of at most this many radians per joint.
    #[arg(long, default_value_t = 0.1)]
    pub jitter: f64,
    /// Directory for the outputs (created).
    #[arg(long, default_value = "bench-results/learning")]
    pub out: PathBuf,
}

/// One round of one run.
#[derive(Debug, Clone, serde::Serialize)]
struct Round {
    round: usize,
    answered: usize,
    sensor_share: f64,
    near_mse: f64,
    unsafe_answers: usize,
    samples: u64,
    model_version: u64,
}

/// The workload: `tasks` paths of `waypoints` configurations from near the obstacle.
fn workload(scene: &Scene, args: &LearningArgs) -> Vec<Vec<Vec<f64>>> {
    let arm = scene.arm().expect("a planar scene");
    let starts: Vec<Vec<f64>> = uniform_configurations(arm, 200_000, 424_242)
        .into_iter()
        .filter(|q| (0.05..0.6).contains(&scene.signed_distance(q)))
        .take(args.tasks)
        .collect();
    let directions = uniform_configurations(arm, args.tasks, 434_343);
    starts
        .iter()
        .zip(&directions)
        .map(|(start, dir)| {
            let norm = dir.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-9);
            (0..args.waypoints)
                .map(|w| {
                    let t = 0.6 * w as f64 / (args.waypoints.max(2) - 1) as f64;
                    start
                        .iter()
                        .zip(dir)
                        .map(|(s, d)| s + t * d / norm)
                        .collect()
                })
                .collect()
        })
        .collect()
}

/// Round `round` of the workload: every path shifted by its own offset in `[-jitter, jitter]`
/// per joint (seeded by the round).
fn shifted(work: &[Vec<Vec<f64>>], jitter: f64, round: usize) -> Vec<Vec<Vec<f64>>> {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9_000 + round as u64);
    work.iter()
        .map(|path| {
            let dof = path.first().map_or(0, Vec::len);
            let offset: Vec<f64> = (0..dof)
                .map(|_| jitter * (2.0 * rng.random::<f64>() - 1.0))
                .collect();
            path.iter()
                .map(|q| q.iter().zip(&offset).map(|(v, o)| v + o).collect())
                .collect()
        })
        .collect()
}

fn spec(scene: &Scene, kind: &str, learn: bool, initial: usize) -> Value {
    let links: Vec<Value> = scene
        .arm()
        .expect("a planar scene")
        .links()
        .iter()
        .map(|l| json!({"length": l.length, "width": l.width}))
        .collect();
    let mut model = match kind {
        "gp" => json!({"kind": "gp", "kernel": "fk"}),
        _ => json!({"kind": "field"}),
    };
    model["learn_from_oracle"] = json!(learn);
    model["learn_interval_ms"] = json!(50);
    json!({
        "robot": {"links": links},
        "obstacles": [{"polygon": scene.as_planar().expect("a planar scene").obstacles()[0].vertices()}],
        "oracle": {"kind": "simulated", "noise_std": 0.05, "seed": 11},
        "model": model,
        "training": {"samples": initial, "seed": 5}
    })
}

struct Client {
    agent: ureq::Agent,
    url: String,
}

impl Client {
    fn call(&self, method: &str, path: &str, body: Option<&Value>) -> Result<Value, BenchError> {
        let url = format!("{}{path}", self.url);
        let mut reply = match (method, body) {
            ("PUT", Some(b)) => self
                .agent
                .put(&url)
                .header("content-type", "application/json")
                .send(serde_json::to_vec(b)?)?,
            ("POST", Some(b)) => self
                .agent
                .post(&url)
                .header("content-type", "application/json")
                .send(serde_json::to_vec(b)?)?,
            _ => self.agent.get(&url).call()?,
        };
        Ok(serde_json::from_str(&reply.body_mut().read_to_string()?)?)
    }
}

/// Replays the workload against environment `name`; one [`Round`] per round.
fn replay(
    client: &Client,
    name: &str,
    scene: &Scene,
    work: &[Vec<Vec<f64>>],
    args: &LearningArgs,
    progress: &mut Progress,
) -> Result<Vec<Round>, BenchError> {
    let path = format!("/v1/environments/{name}");
    let probe: Vec<Vec<f64>> = work
        .iter()
        .flatten()
        .filter(|q| (0.0..0.5).contains(&scene.signed_distance(q)))
        .cloned()
        .collect();
    let probe_truth: Vec<f64> = probe.iter().map(|q| scene.signed_distance(q)).collect();
    let (mut rounds, mut answered, mut offered) = (vec![], 0usize, 0u64);
    let learning =
        client.call("GET", &path, None)?["spec"]["model"]["learn_from_oracle"] == json!(true);
    for round in 0..args.rounds {
        let (mut sensor, mut total, mut unsafe_answers) = (0usize, 0usize, 0usize);
        for task in &shifted(work, args.jitter, round) {
            let body = json!({"configurations": task, "mode": "hybrid",
                              "threshold": args.threshold, "oracle_samples": args.oracle_samples});
            let answer = client.call("POST", &format!("{path}/query"), Some(&body))?;
            let sources = answer["source"]
                .as_array()
                .ok_or("no source in the answer")?;
            for (q, s) in task.iter().zip(sources) {
                if s == "oracle" {
                    sensor += 1;
                } else if scene.signed_distance(q) < 0.0 {
                    unsafe_answers += 1;
                }
            }
            total += task.len();
        }
        answered += total;
        offered += sensor as u64;
        let deadline = Instant::now() + Duration::from_secs(120);
        let state = loop {
            let state = client.call("GET", &path, None)?;
            let learned = state["samples_from_queries"].as_u64().unwrap_or(0);
            let full = state["samples"].as_u64() >= state["max_samples"].as_u64();
            if !learning || learned >= offered || full || Instant::now() > deadline {
                break state;
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let near = client.call(
            "POST",
            &format!("{path}/query"),
            Some(&json!({"configurations": probe})),
        )?;
        let mean: Vec<f64> = near["distance"]
            .as_array()
            .ok_or("no distance in the answer")?
            .iter()
            .filter_map(Value::as_f64)
            .collect();
        let near_mse = mean
            .iter()
            .zip(&probe_truth)
            .map(|(m, t)| (m - t) * (m - t))
            .sum::<f64>()
            / probe.len().max(1) as f64;
        rounds.push(Round {
            round,
            answered,
            sensor_share: sensor as f64 / total.max(1) as f64,
            near_mse,
            unsafe_answers,
            samples: state["samples"].as_u64().unwrap_or(0),
            model_version: state["model_version"].as_u64().unwrap_or(0),
        });
        progress.advance(1, &format!("{name} round {round}"));
    }
    Ok(rounds)
}

fn half_shares(rounds: &[Round]) -> (f64, f64) {
    let mid = rounds.len() / 2;
    let mean = |r: &[Round]| r.iter().map(|x| x.sensor_share).sum::<f64>() / r.len().max(1) as f64;
    (mean(&rounds[..mid]), mean(&rounds[mid..]))
}

/// Runs the experiment.
pub fn run(args: LearningArgs) -> Result<(), BenchError> {
    if args.rounds < 2 || args.tasks == 0 || args.waypoints < 2 || args.initial < 3 {
        return Err("--rounds >= 2, --tasks >= 1, --waypoints >= 2 and --initial >= 3".into());
    }
    let started = Instant::now();
    let scene = paper_scene(0, 7)?;
    let work = workload(&scene, &args);
    if work.len() < args.tasks {
        return Err("not enough near-obstacle starts in the scene".into());
    }
    let configurations = work.iter().map(Vec::len).sum::<usize>();
    let exact_share = (0..args.rounds)
        .flat_map(|r| shifted(&work, args.jitter, r))
        .flatten()
        .filter(|q| scene.signed_distance(q) < args.threshold)
        .count() as f64
        / (configurations * args.rounds) as f64;
    let (_server, url) = start_server()?;
    let client = Client {
        agent: ureq::Agent::config_builder()
            .timeout_global(Some(Duration::from_secs(300)))
            .build()
            .into(),
        url,
    };
    let runs = [
        ("gp", true),
        ("gp", false),
        ("field", true),
        ("field", false),
    ];
    let mut progress = Progress::new("learning", (runs.len() * args.rounds) as u64);
    let mut results: Vec<(String, Vec<Round>)> = vec![];
    for (kind, learn) in runs {
        let name = format!("{kind}-{}", if learn { "learning" } else { "fixed" });
        client.call(
            "PUT",
            &format!("/v1/environments/{name}"),
            Some(&spec(&scene, kind, learn, args.initial)),
        )?;
        let rounds = replay(&client, &name, &scene, &work, &args, &mut progress)?;
        results.push((name, rounds));
    }
    progress.finish();
    let mut table = Table::new(
        "Sensor share per round of the workload (and the model's MSE for 0 < d < 0.5)",
        &[
            "run",
            "share, first half",
            "share, second half",
            "second / first",
            "share, last round",
            "near MSE, round 1 -> last",
            "in collision answered by the model",
            "samples at the end",
        ],
    );
    for (name, rounds) in &results {
        let (first, second) = half_shares(rounds);
        let last = rounds.last().expect("rounds >= 2");
        table.row(vec![
            name.clone(),
            sig(first, 3),
            sig(second, 3),
            sig(second / first.max(1e-12), 3),
            sig(last.sensor_share, 3),
            format!(
                "{} -> {}",
                sig(rounds[0].near_mse, 3),
                sig(last.near_mse, 3)
            ),
            rounds
                .iter()
                .map(|r| r.unsafe_answers)
                .sum::<usize>()
                .to_string(),
            last.samples.to_string(),
        ]);
    }
    table.notes.push(format!(
        "{} paths of {} configurations from 0.05-0.6 of the obstacle (paper scene 0, 7 links), \
         replayed {} times, each time shifted by up to {} rad per joint, with hybrid queries \
         (threshold {}, confidence 0.95, {} readings per sensor answer); every run starts from \
         {} uniform readings. Exact distances would send {} of the workload to the sensor \
         (d < threshold). Near MSE: on the unshifted paths' configurations with 0 < d < 0.5, \
         after each round's readings were learned.",
        args.tasks,
        args.waypoints,
        args.rounds,
        args.jitter,
        args.threshold,
        args.oracle_samples,
        args.initial,
        sig(exact_share, 3)
    ));
    let md = format!(
        "## clearance bench learning\n\n{}\n{}\nTotal run time {:.0} s.\n",
        machine_line(),
        table.to_markdown(),
        started.elapsed().as_secs_f64()
    );
    println!("{md}");
    write_output(&args.out, "learning.md", &md)?;
    let json = json!({
        "exact_share": exact_share,
        "runs": results.iter().map(|(n, r)| json!({"name": n, "rounds": r})).collect::<Vec<_>>(),
    });
    write_output(&args.out, "learning.json", &serde_json::to_string(&json)?)?;
    let points: Vec<(String, Vec<(f64, f64)>)> = results
        .iter()
        .map(|(n, r)| {
            let p = r
                .iter()
                .map(|x| (x.answered as f64, x.sensor_share))
                .collect();
            (n.clone(), p)
        })
        .collect();
    let exact: Vec<(f64, f64)> = vec![
        (0.0, exact_share),
        ((configurations * args.rounds) as f64, exact_share),
    ];
    let mut series: Vec<Line> = points
        .iter()
        .map(|(n, p)| Line { name: n, points: p })
        .collect();
    series.push(Line {
        name: "exact distances",
        points: &exact,
    });
    lines(
        &args.out.join("learning_share.png"),
        (900, 560),
        "Sensor share per round of a repeated near-obstacle workload",
        ("configurations answered", "share answered by the sensor"),
        &series,
    )?;
    println!("written to {}", args.out.display());
    Ok(())
}
