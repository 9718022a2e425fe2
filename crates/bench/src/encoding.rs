//! `clearance-bench encoding`: the server side of a batch request's bytes, JSON beside msgpack
//! in one run: decoding the query body into a `QueryRequest` and encoding the `QueryAnswer`
//! (with and without gradients), and decoding a samples body, per configuration.
//!
//! The functions timed are the ones the server's extractor and responder call
//! (`serde_json::from_slice` / `to_vec` under axum's `Json`, and
//! [`clearance_api::binary::Binary`]); the HTTP stack, the model and the copies between them
//! are not in these figures. Writes `encoding.md` and `encoding.json` under `--out` when given.

use super::measure::{best_time, machine_line, micros_per, sig, write_output, Table};
use super::BenchError;
use clearance_api::binary::Binary;
use clearance_api::query::{QueryAnswer, QueryRequest, SamplesRequest};
use clearance_core::hybrid::Source;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::path::PathBuf;
use std::time::Duration;

/// Flags of `clearance-bench encoding`.
#[derive(Debug, Clone, clap::Args)]
pub struct EncodingArgs {
    /// Configurations per batch.
    #[arg(long, default_value_t = 10_000)]
    pub batch: usize,
    /// Joints per configuration.
    #[arg(long, default_value_t = 7)]
    pub dof: usize,
    /// Seconds of repetitions per figure (each figure is the fastest repetition).
    #[arg(long, default_value_t = 1.0)]
    pub budget: f64,
    /// Directory for `encoding.md` and `encoding.json` (created); stdout only when absent.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// A batch of uniform configurations and an answer of the shape the service gives: full
/// precision values (17 significant digits in JSON), a tenth from the sensor.
fn batch(n: usize, dof: usize, gradient: bool) -> (QueryRequest, QueryAnswer) {
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    let pi = std::f64::consts::PI;
    let configurations: Vec<Vec<f64>> = (0..n)
        .map(|_| (0..dof).map(|_| rng.random_range(-pi..pi)).collect())
        .collect();
    let column = |rng: &mut ChaCha8Rng, lo: f64, hi: f64| -> Vec<f64> {
        (0..n).map(|_| rng.random_range(lo..hi)).collect()
    };
    let rows = |rng: &mut ChaCha8Rng| -> Vec<Vec<f64>> {
        (0..n)
            .map(|_| (0..dof).map(|_| rng.random_range(-1.0..1.0)).collect())
            .collect()
    };
    let answer = QueryAnswer {
        model_version: 1,
        distance: column(&mut rng, -0.5, 3.0),
        std: column(&mut rng, 0.0, 0.3),
        lower_bound: column(&mut rng, -1.0, 3.0),
        source: (0..n)
            .map(|i| {
                if i % 10 == 0 {
                    Source::Oracle
                } else {
                    Source::Model
                }
            })
            .collect(),
        gradient: gradient.then(|| rows(&mut rng)),
        lower_bound_gradient: gradient.then(|| rows(&mut rng)),
        self_distance: None,
    };
    let request = QueryRequest::new(configurations).gradient(gradient);
    (request, answer)
}

/// One untimed pass over every body in both encodings, so that the first figure is measured
/// with the allocator in the state a running server's is (without it, the first figure of the
/// run was 4x slower than the same figure measured later: fresh large buffers come from
/// `mmap` until the first ones are freed).
fn warm_up(n: usize, dof: usize) -> Result<(), BenchError> {
    let (request, answer) = batch(n, dof, true);
    let json: QueryRequest = serde_json::from_slice(&serde_json::to_vec(&request)?)?;
    let msgpack = QueryRequest::from_msgpack(&request.to_msgpack()?)?;
    black_box((
        json,
        msgpack,
        serde_json::to_vec(&answer)?,
        answer.to_msgpack()?,
    ));
    Ok(())
}

/// Microseconds per configuration of the fastest of `f`'s repetitions.
fn per_config(budget: Duration, n: usize, mut f: impl FnMut()) -> f64 {
    micros_per(best_time(budget, 10_000, &mut f), n)
}

/// Runs the measurement and prints (and writes) its table.
pub fn run(args: EncodingArgs) -> Result<(), BenchError> {
    let (n, dof) = (args.batch, args.dof);
    let budget = Duration::from_secs_f64(args.budget);
    let mut table = Table::new(
        &format!(
            "Server-side decode + encode, us per configuration (batch {n}, {dof} DOF, fastest repetition)"
        ),
        &[
            "body",
            "encoding",
            "decode request",
            "encode answer",
            "decode + encode",
            "request bytes / config",
            "answer bytes / config",
        ],
    );
    let mut json_rows = vec![];
    warm_up(n, dof)?;
    for gradient in [false, true] {
        let (request, answer) = batch(n, dof, gradient);
        let json_request = serde_json::to_vec(&request)?;
        let msgpack_request = request.to_msgpack()?;
        let json_answer = serde_json::to_vec(&answer)?;
        let msgpack_answer = answer.to_msgpack()?;
        // both decode to the request (msgpack bit for bit)
        assert_eq!(QueryRequest::from_msgpack(&msgpack_request)?, request);
        let label = if gradient {
            "query, gradient: true"
        } else {
            "query"
        };
        let mut totals = vec![];
        for (encoding, request_bytes, answer_bytes) in [
            ("JSON", json_request.len(), json_answer.len()),
            ("msgpack", msgpack_request.len(), msgpack_answer.len()),
        ] {
            let (decode, encode) = if encoding == "JSON" {
                (
                    per_config(budget, n, || {
                        let r: QueryRequest =
                            serde_json::from_slice(black_box(&json_request)).expect("JSON");
                        black_box(r);
                    }),
                    per_config(budget, n, || {
                        black_box(serde_json::to_vec(black_box(&answer)).expect("JSON"));
                    }),
                )
            } else {
                (
                    per_config(budget, n, || {
                        let r = QueryRequest::from_msgpack(black_box(&msgpack_request))
                            .expect("msgpack");
                        black_box(r);
                    }),
                    per_config(budget, n, || {
                        black_box(black_box(&answer).to_msgpack().expect("msgpack"));
                    }),
                )
            };
            totals.push(decode + encode);
            table.row(vec![
                label.into(),
                encoding.into(),
                sig(decode, 3),
                sig(encode, 3),
                sig(decode + encode, 3),
                sig(request_bytes as f64 / n as f64, 3),
                sig(answer_bytes as f64 / n as f64, 3),
            ]);
            json_rows.push(serde_json::json!({
                "body": label, "encoding": encoding, "decode_us": decode, "encode_us": encode,
                "request_bytes": request_bytes, "answer_bytes": answer_bytes, "batch": n, "dof": dof,
            }));
        }
        table.notes.push(format!(
            "{label}: msgpack decode + encode = {} x JSON's.",
            sig(totals[1] / totals[0], 2)
        ));
    }
    // uploads: the samples body's decoding
    let (request, answer) = batch(n, dof, false);
    let samples = SamplesRequest {
        configurations: request.configurations,
        distances: answer.distance,
        refit: false,
    };
    let (json_samples, msgpack_samples) = (serde_json::to_vec(&samples)?, samples.to_msgpack()?);
    let json_decode = per_config(budget, n, || {
        let r: SamplesRequest = serde_json::from_slice(black_box(&json_samples)).expect("JSON");
        black_box(r);
    });
    let msgpack_decode = per_config(budget, n, || {
        black_box(SamplesRequest::from_msgpack(black_box(&msgpack_samples)).expect("msgpack"));
    });
    for (encoding, decode, bytes) in [
        ("JSON", json_decode, json_samples.len()),
        ("msgpack", msgpack_decode, msgpack_samples.len()),
    ] {
        table.row(vec![
            "samples".into(),
            encoding.into(),
            sig(decode, 3),
            "-".into(),
            sig(decode, 3),
            sig(bytes as f64 / n as f64, 3),
            "-".into(),
        ]);
    }
    let header = format!("# Batch encodings\n\n{}\n", machine_line());
    println!("{header}\n{}", table.to_markdown());
    if let Some(dir) = &args.out {
        write_output(
            dir,
            "encoding.md",
            &format!("{header}\n{}", table.to_markdown()),
        )?;
        write_output(
            dir,
            "encoding.json",
            &serde_json::to_string_pretty(&json_rows)?,
        )?;
    }
    Ok(())
}
