//! The paper's protocol for the workspace field model, plus scenes it was not tuned on.
//!
//! ```text
//! cargo run --release --example field_protocol            # 5 paper seeds + unseen scenes
//! cargo run --release --example field_protocol -- --quick # 2 paper seeds, no unseen scenes
//! cargo run --release --example field_protocol -- --scaling  # fit times at N = 5000, append
//! ```
//!
//! Per scene: N = 500 uniform configurations labelled with noise eta = 0.05, 2000 noise-free
//! uniform test configurations. Reports MSE (all, d < 0, 0 < d < 0.5), one-sided coverage of
//! the lower bound overall and for 0 < d < 0.3 at P = 0.90, 0.95, 0.99, in-collision test
//! configurations whose bound is >= 0, the mean slack d - lb at 0.95, the fit time (all
//! threads) and the query time of mean + lower bound per configuration (one thread, batch
//! 1000). The banded (Mondrian) bound is evaluated from the same fit by rebuilding the model
//! from its snapshot with band edges [0.5, 1.5].

use clearance_core::field::{FieldModel, FieldSettings};
use clearance_core::geometry::{Obstacle, Scene};
use clearance_core::oracle::{Oracle, SimulatedOracle};
use clearance_core::robot::{Arm, Link};
use clearance_core::sampling::uniform_configurations;
use clearance_core::scenario::{paper_scene, random_convex_polygon};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use std::time::{Duration, Instant};

const PS: [f64; 3] = [0.90, 0.95, 0.99];

struct Data {
    arm: Arc<Arm>,
    train_q: Vec<Vec<f64>>,
    train_y: Vec<f64>,
    test_q: Vec<Vec<f64>>,
    truth: Vec<f64>,
}

fn data(scene: Scene, seed: u64, n: usize, test: usize) -> Data {
    let scene = Arc::new(scene);
    let arm = scene.arm().expect("a planar scene").clone();
    let train_q = uniform_configurations(&arm, n, seed * 1000 + 1);
    let test_q = uniform_configurations(&arm, test, seed * 1000 + 2);
    let oracle = SimulatedOracle::new(scene.clone(), 0.05, seed * 1000 + 3, Duration::ZERO)
        .expect("valid noise");
    let train_y = oracle.read(&train_q, 1).expect("labels");
    let truth = oracle.exact(&test_q).expect("truth");
    Data {
        arm,
        train_q,
        train_y,
        test_q,
        truth,
    }
}

#[derive(Default, Clone)]
struct Row {
    mse: [f64; 3],
    cov: [[f64; 2]; 3],
    unsafe_count: [usize; 3],
    slack95: f64,
    fit_s: f64,
    query_us: f64,
    in_collision: usize,
    near: usize,
}

fn mse_where(pred: &[f64], truth: &[f64], keep: impl Fn(f64) -> bool) -> f64 {
    let (mut s, mut k) = (0.0, 0usize);
    for (p, t) in pred.iter().zip(truth) {
        if keep(*t) {
            s += (p - t) * (p - t);
            k += 1;
        }
    }
    if k == 0 {
        f64::NAN
    } else {
        s / k as f64
    }
}

fn score(model: &FieldModel, d: &Data, row: &mut Row) {
    let mean = model.predict_mean(&d.test_q);
    row.mse = [
        mse_where(&mean, &d.truth, |_| true),
        mse_where(&mean, &d.truth, |t| t < 0.0),
        mse_where(&mean, &d.truth, |t| t > 0.0 && t < 0.5),
    ];
    row.in_collision = d.truth.iter().filter(|&&t| t < 0.0).count();
    row.near = d.truth.iter().filter(|&&t| t > 0.0 && t < 0.3).count();
    for (k, &p) in PS.iter().enumerate() {
        let Ok(pred) = model.predict(&d.test_q, p) else {
            row.cov[k] = [f64::NAN; 2];
            continue;
        };
        let (mut all, mut near) = (0usize, 0usize);
        let mut unsafe_count = 0;
        let mut slack = 0.0;
        for (lb, &t) in pred.lower_bound.iter().zip(&d.truth) {
            all += (t >= *lb) as usize;
            if t > 0.0 && t < 0.3 {
                near += (t >= *lb) as usize;
            }
            if t < 0.0 && *lb >= 0.0 {
                unsafe_count += 1;
                if std::env::var_os("FIELD_UNSAFE").is_some() {
                    let i = pred
                        .lower_bound
                        .iter()
                        .position(|x| std::ptr::eq(x, lb))
                        .unwrap_or(0);
                    println!(
                        "    unsafe at P {p}: d {t:.4} mean {:.4} lb {:.4} q {:.4}",
                        pred.mean[i],
                        lb,
                        pred.mean[i] - lb
                    );
                }
            }
            slack += t - lb;
        }
        row.cov[k] = [
            all as f64 / d.truth.len() as f64,
            near as f64 / row.near.max(1) as f64,
        ];
        row.unsafe_count[k] = unsafe_count;
        if k == 1 {
            row.slack95 = slack / d.truth.len() as f64;
        }
    }
}

/// CPU time of the calling thread in seconds (Linux: `/proc/thread-self/schedstat`, whose
/// first field is the nanoseconds the thread ran); `None` elsewhere. On a shared machine this
/// excludes the time the thread waited for a core, which wall-clock timers include.
fn thread_cpu_s() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = text.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}

/// CPU time of the whole process (all threads) in seconds, from `/proc/self/stat` (user +
/// system, in clock ticks of 1/100 s); `None` elsewhere.
fn process_cpu_s() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/self/stat").ok()?;
    // fields after the command name (which is in parentheses and may hold spaces)
    let rest = &text[text.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// A timed piece of work: wall-clock seconds and CPU seconds (thread or process).
#[derive(Debug, Clone, Copy, Default)]
struct Timing {
    wall: f64,
    cpu: f64,
}

/// Times `f` by the wall clock and by `cpu` (a CPU-time reader).
fn timed<R>(cpu: fn() -> Option<f64>, f: impl FnOnce() -> R) -> (R, Timing) {
    let (c0, t) = (cpu(), Instant::now());
    let r = f();
    let wall = t.elapsed().as_secs_f64();
    let cpu = match (c0, cpu()) {
        (Some(a), Some(b)) => b - a,
        _ => wall,
    };
    (r, Timing { wall, cpu })
}

/// Microseconds per configuration of mean + lower bound, one thread, batches of 1000: the
/// fastest of `reps` repetitions by the wall clock and by the thread's CPU time.
fn query_timing(model: &FieldModel, qs: &[Vec<f64>], reps: usize) -> Timing {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    let batch = &qs[..1000.min(qs.len())];
    let per = 1e6 / batch.len() as f64;
    pool.install(|| {
        let mut best = Timing {
            wall: f64::INFINITY,
            cpu: f64::INFINITY,
        };
        for _ in 0..reps {
            let (_, t) = timed(thread_cpu_s, || {
                std::hint::black_box(model.predict(batch, 0.95).ok())
            });
            best.wall = best.wall.min(t.wall * per);
            best.cpu = best.cpu.min(t.cpu * per);
        }
        best
    })
}

/// [`query_timing`]'s CPU figure.
fn query_us(model: &FieldModel, qs: &[Vec<f64>]) -> f64 {
    query_timing(model, qs, 5).cpu
}

fn banded(model: &FieldModel, d: &Data) -> FieldModel {
    let mut snap = model.snapshot();
    snap.params.bands = vec![0.5, 1.5];
    FieldModel::from_snapshot(d.arm.clone(), snap, d.train_q.clone(), d.train_y.clone())
        .expect("same samples")
}

fn print_header() {
    println!(
        "{:<22} {:>7} {:>7} {:>7} | {:>11} {:>11} {:>11} | {:>8} | {:>6} | {:>6} {:>6} | {:>4} {:>4} | lam",
        "scene", "mse", "d<0", "0<d<.5", "cov/nr .90", "cov/nr .95", "cov/nr .99",
        "unsafe", "slack", "fit s", "us/q", "col", "near"
    );
}

fn print_row(name: &str, r: &Row, lam: f64) {
    println!(
        "{:<22} {:>7.4} {:>7.4} {:>7.4} | {:.3}/{:.3} {:.3}/{:.3} {:.3}/{:.3} | {:>2} {:>2} {:>2} | {:>6.3} | {:>6.2} {:>6.2} | {:>4} {:>4} | {lam:.0e}",
        name, r.mse[0], r.mse[1], r.mse[2], r.cov[0][0], r.cov[0][1], r.cov[1][0], r.cov[1][1],
        r.cov[2][0], r.cov[2][1], r.unsafe_count[0], r.unsafe_count[1], r.unsafe_count[2],
        r.slack95, r.fit_s, r.query_us, r.in_collision, r.near
    );
}

fn run(name: &str, scene: Scene, seed: u64, settings: &FieldSettings, rows: &mut Vec<(Row, Row)>) {
    let d = data(scene, seed, 500, 2000);
    let (model, fit) = timed(process_cpu_s, || {
        FieldModel::fit(
            d.arm.clone(),
            settings,
            d.train_q.clone(),
            d.train_y.clone(),
        )
        .expect("fit")
    });
    let mut row = Row {
        fit_s: fit.cpu,
        ..Row::default()
    };
    score(&model, &d, &mut row);
    row.query_us = query_us(&model, &d.test_q);
    let mut band_row = row.clone();
    score(&banded(&model, &d), &d, &mut band_row);
    let lam = model.params().smoothing;
    print_row(name, &row, lam);
    print_row(&format!("{name} banded"), &band_row, lam);
    let r = model.fit_report();
    println!(
        "    iterations/evaluations: folds {}/{}, final {}/{}",
        r.cross_validation.iterations,
        r.cross_validation.evaluations,
        r.final_fit.iterations,
        r.final_fit.evaluations
    );
    rows.push((row, band_row));
}

fn summary(label: &str, rows: &[(Row, Row)]) {
    for (k, pick) in [("single", 0), ("banded", 1)] {
        let get = |r: &(Row, Row)| if pick == 0 { r.0.clone() } else { r.1.clone() };
        let n = rows.len() as f64;
        let mean = |f: &dyn Fn(&Row) -> f64| rows.iter().map(|r| f(&get(r))).sum::<f64>() / n;
        let min = |f: &dyn Fn(&Row) -> f64| {
            rows.iter()
                .map(|r| f(&get(r)))
                .fold(f64::INFINITY, f64::min)
        };
        let unsafe_total: Vec<usize> = (0..3)
            .map(|j| rows.iter().map(|r| get(r).unsafe_count[j]).sum())
            .collect();
        println!(
            "{label} {k}: mse {:.4} (max {:.4}) d<0 {:.4} near {:.4}; cov .90 {:.3}/{:.3} \
             .95 {:.3}/{:.3} .99 {:.3}/{:.3} (min near {:.3}/{:.3}/{:.3}); unsafe {:?}; slack \
             {:.3}; fit {:.2} s; query {:.2} us",
            mean(&|r| r.mse[0]),
            -min(&|r| -r.mse[0]),
            mean(&|r| r.mse[1]),
            mean(&|r| r.mse[2]),
            mean(&|r| r.cov[0][0]),
            mean(&|r| r.cov[0][1]),
            mean(&|r| r.cov[1][0]),
            mean(&|r| r.cov[1][1]),
            mean(&|r| r.cov[2][0]),
            mean(&|r| r.cov[2][1]),
            min(&|r| r.cov[0][1]),
            min(&|r| r.cov[1][1]),
            min(&|r| r.cov[2][1]),
            unsafe_total,
            mean(&|r| r.slack95),
            mean(&|r| r.fit_s),
            mean(&|r| r.query_us),
        );
    }
}

/// An arm with the given links among `count` random convex obstacles at 30-85% of its reach.
fn cluttered(links: Vec<Link>, limits: Vec<(f64, f64)>, count: usize, seed: u64) -> Scene {
    let arm = Arm::new(links, Some(limits)).expect("valid arm");
    let reach = arm.reach();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let obstacles = (0..count)
        .map(|i| {
            let r = rng.random_range(0.3..0.85) * reach;
            let t = rng.random_range(0.0..std::f64::consts::TAU);
            let size = rng.random_range(0.05..0.15) * reach;
            let poly = random_convex_polygon(&mut rng, [r * t.cos(), r * t.sin()], size);
            Obstacle::new(i, poly).expect("convex")
        })
        .collect();
    Scene::new(arm, obstacles)
}

fn unseen_scenes() -> Vec<(String, Scene)> {
    let link = |length: f64, width: f64| Link { length, width };
    let three = cluttered(
        vec![link(1.2, 0.25), link(0.8, 0.15), link(0.5, 0.1)],
        vec![(-2.5, 2.5), (-2.0, 2.0), (-1.5, 1.5)],
        3,
        11,
    );
    let twelve_links: Vec<Link> = (0..12)
        .map(|i| {
            link(
                0.4 + 0.05 * ((i * 7) % 12) as f64,
                0.1 + 0.01 * (i % 5) as f64,
            )
        })
        .collect();
    let twelve = cluttered(twelve_links, vec![(-2.0, 2.0); 12], 4, 12);
    let seven: Vec<Link> = [1.4, 0.6, 1.1, 0.9, 0.5, 1.2, 0.7]
        .iter()
        .zip([0.3, 0.15, 0.2, 0.25, 0.1, 0.2, 0.12])
        .map(|(&l, w)| link(l, w))
        .collect();
    let seven = cluttered(seven, vec![(-2.8, 2.8); 7], 5, 13);
    vec![
        ("3 uneven, 3 obstacles".into(), three),
        ("12 uneven, 4 obstacles".into(), twelve),
        ("7 uneven, 5 obstacles".into(), seven),
        (
            "paper 12-link seed 7".into(),
            paper_scene(7, 12).expect("scene"),
        ),
    ]
}

/// Fits the model of `d`, timed.
fn fit_timed(d: &Data, settings: &FieldSettings) -> (FieldModel, Timing) {
    timed(process_cpu_s, || {
        FieldModel::fit(
            d.arm.clone(),
            settings,
            d.train_q.clone(),
            d.train_y.clone(),
        )
        .expect("fit")
    })
}

/// Fit, upload and query times against N (paper seed 0), and query time against the number
/// of obstacles (the paper's arm among random convex obstacles).
fn scaling(settings: &FieldSettings, sizes: &[usize]) {
    println!("times: wall s / CPU s of the process (fits, uploads); us per configuration by the wall clock / by the thread's CPU time (queries, one thread, batch 1000, best of 20)");
    let scene = paper_scene(0, 7).expect("scene");
    for &n in sizes {
        let d = data(scene.clone(), 0, n, 1000);
        let (model, fit) = fit_timed(&d, settings);
        let mut row = Row::default();
        score(&model, &d, &mut row);
        let q = query_timing(&model, &d.test_q, 20);
        let r = model.fit_report();
        println!(
            "N = {n}: fit {:.2} / {:.2} s (lam {:.0e}; folds {}/{}, final {}/{} iterations/evaluations), mse {:.5}, query {:.2} / {:.2} us",
            fit.wall,
            fit.cpu,
            model.params().smoothing,
            r.cross_validation.iterations,
            r.cross_validation.evaluations,
            r.final_fit.iterations,
            r.final_fit.evaluations,
            row.mse[0],
            q.wall,
            q.cpu
        );
        if n == 500 {
            let more = data(scene.clone(), 9, 100, 10);
            let (bigger, up) = timed(process_cpu_s, || {
                model
                    .append(more.train_q.clone(), more.train_y.clone(), None)
                    .expect("append")
            });
            let mut r2 = Row::default();
            score(&bigger, &d, &mut r2);
            println!(
                "  upload 100 to 500 (append, warm-started): {:.3} / {:.3} s ({} iterations), mse {:.5} -> {:.5}",
                up.wall,
                up.cpu,
                bigger.fit_report().final_fit.iterations,
                row.mse[0],
                r2.mse[0]
            );
        }
    }
    let arm = scene.arm().expect("a planar scene").clone();
    for count in [1usize, 10, 100] {
        let s = cluttered(
            arm.links().to_vec(),
            arm.joint_limits().to_vec(),
            count,
            40 + count as u64,
        );
        let d = data(s, 40 + count as u64, 500, 1000);
        let (model, fit) = fit_timed(&d, settings);
        let q = query_timing(&model, &d.test_q, 20);
        println!(
            "obstacles {count}: fit {:.2} / {:.2} s, query {:.2} / {:.2} us",
            fit.wall, fit.cpu, q.wall, q.cpu
        );
    }
}

/// Query timing alone (for profiling): the model of paper seed 0 is cached in a snapshot file.
fn speed(settings: &FieldSettings) {
    let d = data(paper_scene(0, 7).expect("scene"), 0, 500, 2000);
    let path = std::env::temp_dir().join("field_speed_snapshot.json");
    let model = match std::fs::read_to_string(&path) {
        Ok(text) => {
            let snap = serde_json::from_str(&text).expect("snapshot");
            FieldModel::from_snapshot(d.arm.clone(), snap, d.train_q.clone(), d.train_y.clone())
                .expect("snapshot matches")
        }
        Err(_) => {
            let m = fit_timed(&d, settings).0;
            std::fs::write(&path, serde_json::to_string(&m.snapshot()).expect("json"))
                .expect("write");
            m
        }
    };
    let q = query_timing(&model, &d.test_q, 200);
    println!(
        "mean + lower bound: {:.3} / {:.3} us per configuration (wall / CPU)",
        q.wall, q.cpu
    );
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    let mut best = f64::INFINITY;
    for _ in 0..20 {
        let (g, t) =
            pool.install(|| timed(thread_cpu_s, || model.mean_gradients(&d.test_q[..1000])));
        std::hint::black_box(g);
        best = best.min(t.cpu * 1e3);
    }
    println!("mean gradient: {best:.3} us per configuration (CPU)");
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let has = |flag: &str| args.iter().any(|a| a == flag);
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .map(|v| v.parse::<f64>().expect("a number"))
    };
    let mut settings = FieldSettings::default();
    if let Some(v) = value("--iters") {
        settings.max_iterations = v as usize;
    }
    if let Some(v) = value("--cv-iters") {
        settings.cv_iterations = v as usize;
    }
    if let Some(v) = value("--tol") {
        settings.cost_tolerance = v;
    }
    if let Some(v) = value("--lam") {
        settings.smoothing = Some(v);
    }
    println!("threads: {}", rayon::current_num_threads());
    if has("--fit") {
        let d = data(paper_scene(0, 7).expect("scene"), 0, 500, 2000);
        let (m, t) = fit_timed(&d, &settings);
        let mut row = Row::default();
        score(&m, &d, &mut row);
        let r = m.fit_report();
        println!(
            "fit {:.2} / {:.2} s (wall / CPU), lam {:.0e}, mse {:.5}; folds {}/{}, final {}/{} iterations/evaluations",
            t.wall,
            t.cpu,
            m.params().smoothing,
            row.mse[0],
            r.cross_validation.iterations,
            r.cross_validation.evaluations,
            r.final_fit.iterations,
            r.final_fit.evaluations
        );
        return;
    }
    if has("--speed") {
        speed(&settings);
        return;
    }
    if has("--scaling") {
        let sizes: Vec<usize> = match args.iter().position(|a| a == "--sizes") {
            Some(i) => args[i + 1]
                .split(',')
                .map(|x| x.parse().expect("a size"))
                .collect(),
            None => vec![500, 2000, 5000],
        };
        scaling(&settings, &sizes);
        return;
    }
    let seeds = if has("--quick") {
        2
    } else if has("--unseen") {
        0
    } else {
        5
    };
    print_header();
    let mut rows = Vec::new();
    for seed in 0..seeds {
        let scene = paper_scene(seed, 7).expect("scene");
        run(
            &format!("paper seed {seed}"),
            scene,
            seed,
            &settings,
            &mut rows,
        );
    }
    summary("paper", &rows);
    if has("--quick") {
        return;
    }
    let mut unseen = Vec::new();
    for (k, (name, scene)) in unseen_scenes().into_iter().enumerate() {
        run(&name, scene, 100 + k as u64, &settings, &mut unseen);
    }
    summary("unseen", &unseen);
}
