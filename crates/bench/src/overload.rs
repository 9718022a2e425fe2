//! `clearance-bench overload`: a closed-loop HTTP/1.1 load generator for the overload scenario
//! of `loadtest/overload.sh`.
//!
//! `C` keep-alive connections each send the same `POST` (a query body read from a file) again
//! as soon as the previous answer is in, for a fixed duration, reconnecting when the server
//! closes. Unlike wrk it keeps the latency of every answer by status, so that it reports the
//! goodput (2xx answers per second), the p50 and p99 of the *successful* answers, and the share
//! of 503s; a 503 is not retried later, the next request is simply sent (a worst case: clients
//! that honour `Retry-After` shed load themselves). `--slow-bodies` adds connections that
//! dribble their bodies, to measure what real clients keep beside them.

use crate::BenchError;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// Flags of `clearance-bench overload`.
#[derive(Debug, Clone, clap::Args)]
pub struct OverloadArgs {
    /// The server, `HOST:PORT`.
    #[arg(long)]
    pub address: String,
    /// The path to POST to.
    #[arg(long)]
    pub path: String,
    /// A file with the JSON body.
    #[arg(long)]
    pub body: std::path::PathBuf,
    /// Open connections (comma separated: one run per value).
    #[arg(long, value_delimiter = ',', default_value = "16,300,2000")]
    pub connections: Vec<usize>,
    /// Seconds per run.
    #[arg(long, default_value_t = 10)]
    pub seconds: u64,
    /// Bearer token, when the server needs one.
    #[arg(long, env = "CLEARANCE_API_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Slow-body connections beside the clients in every run (comma separated: the runs are
    /// repeated for each value): each sends a request head, then its body one byte every two
    /// seconds, and opens a new connection when the server closes it.
    #[arg(long, value_delimiter = ',', default_value = "0")]
    pub slow_bodies: Vec<usize>,
}

/// What one connection saw.
#[derive(Debug, Default)]
struct Tally {
    ok: Vec<Duration>,
    shed: u64,
    other: u64,
    failures: u64,
}

/// The figures of one run.
#[derive(Debug, Clone, Copy)]
pub struct Figures {
    /// Connections.
    pub connections: usize,
    /// 2xx answers per second.
    pub goodput: f64,
    /// Median latency of the 2xx answers, ms.
    pub p50_ms: f64,
    /// 99th percentile latency of the 2xx answers, ms.
    pub p99_ms: f64,
    /// Share of 503 answers among all answers.
    pub shed_share: f64,
    /// Answers other than 2xx and 503.
    pub other: u64,
    /// Connections that failed (refused, reset) and were opened again.
    pub failures: u64,
}

/// Runs the scenario and prints a markdown table.
pub fn run(args: OverloadArgs) -> Result<(), BenchError> {
    let body = std::fs::read(&args.body)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    println!("| connections | slow bodies | goodput (2xx/s) | p50 of 2xx (ms) | p99 of 2xx (ms) | 503 share | other | reconnects |");
    println!("|---|---|---|---|---|---|---|---|");
    for (&slow, &c) in args
        .slow_bodies
        .iter()
        .flat_map(|s| args.connections.iter().map(move |c| (s, c)))
    {
        let figures = runtime.block_on(measure(&args, &body, c, slow))?;
        println!(
            "| {} | {slow} | {:.1} | {:.1} | {:.1} | {:.1}% | {} | {} |",
            figures.connections,
            figures.goodput,
            figures.p50_ms,
            figures.p99_ms,
            100.0 * figures.shed_share,
            figures.other,
            figures.failures
        );
        // let the server finish what is in flight before the next run
        std::thread::sleep(Duration::from_secs(2));
    }
    Ok(())
}

/// One run with `connections` connections and `slow` slow-body ones.
async fn measure(
    args: &OverloadArgs,
    body: &[u8],
    connections: usize,
    slow: usize,
) -> Result<Figures, BenchError> {
    let mut head = format!(
        "POST {} HTTP/1.1\r\nHost: {}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n",
        args.path,
        args.address,
        body.len()
    );
    if let Some(token) = &args.token {
        head.push_str(&format!("Authorization: Bearer {token}\r\n"));
    }
    head.push_str("\r\n");
    let head = std::sync::Arc::new(head.into_bytes());
    let mut request = head.to_vec();
    request.extend_from_slice(body);
    let request = std::sync::Arc::new(request);
    let body = std::sync::Arc::new(body.to_vec());
    let end = Instant::now() + Duration::from_secs(args.seconds + 2);
    let dribblers: Vec<_> = (0..slow)
        .map(|_| {
            tokio::spawn(dribble(
                args.address.clone(),
                head.clone(),
                body.clone(),
                end,
            ))
        })
        .collect();
    if slow > 0 {
        // let the slow bodies take their connections before the clients start
        tokio::time::sleep(Duration::from_secs(2)).await;
    }
    let started = Instant::now();
    let end = started + Duration::from_secs(args.seconds);
    let tasks: Vec<_> = (0..connections)
        .map(|_| tokio::spawn(connection(args.address.clone(), request.clone(), end)))
        .collect();
    let mut all = Tally::default();
    for task in tasks {
        let t = task.await?;
        all.ok.extend(t.ok);
        all.shed += t.shed;
        all.other += t.other;
        all.failures += t.failures;
    }
    let seconds = started.elapsed().as_secs_f64();
    for dribbler in dribblers {
        dribbler.abort();
    }
    all.ok.sort();
    let pick = |q: f64| {
        all.ok
            .get(((all.ok.len() as f64 * q) as usize).min(all.ok.len().saturating_sub(1)))
            .map_or(0.0, |d| d.as_secs_f64() * 1e3)
    };
    let answers = all.ok.len() as u64 + all.shed + all.other;
    Ok(Figures {
        connections,
        goodput: all.ok.len() as f64 / seconds,
        p50_ms: pick(0.5),
        p99_ms: pick(0.99),
        shed_share: all.shed as f64 / answers.max(1) as f64,
        other: all.other,
        failures: all.failures,
    })
}

/// One connection's loop until `end`.
async fn connection(address: String, request: std::sync::Arc<Vec<u8>>, end: Instant) -> Tally {
    let mut tally = Tally::default();
    let mut buf = Vec::with_capacity(64 * 1024);
    while Instant::now() < end {
        let Ok(mut stream) = TcpStream::connect(&address).await else {
            tally.failures += 1;
            tokio::time::sleep(Duration::from_millis(50)).await;
            continue;
        };
        let _ = stream.set_nodelay(true);
        while Instant::now() < end {
            let sent = Instant::now();
            if stream.write_all(&request).await.is_err() {
                tally.failures += 1;
                break;
            }
            let Some((status, close)) = read_answer(&mut stream, &mut buf).await else {
                tally.failures += 1;
                break;
            };
            let took = sent.elapsed();
            match status {
                200..=299 => tally.ok.push(took),
                503 => tally.shed += 1,
                _ => tally.other += 1,
            }
            if close {
                break;
            }
        }
    }
    tally
}

/// A slow-body connection until `end`: the head, then the body one byte every two seconds;
/// a new connection whenever the server closes this one (408 at its body deadline).
async fn dribble(
    address: String,
    head: std::sync::Arc<Vec<u8>>,
    body: std::sync::Arc<Vec<u8>>,
    end: Instant,
) {
    while Instant::now() < end {
        let Ok(mut stream) = TcpStream::connect(&address).await else {
            tokio::time::sleep(Duration::from_millis(50)).await;
            continue;
        };
        if stream.write_all(&head).await.is_err() {
            continue;
        }
        for byte in body.iter() {
            tokio::time::sleep(Duration::from_secs(2)).await;
            if Instant::now() >= end || stream.write_all(&[*byte]).await.is_err() {
                break;
            }
        }
    }
}

/// Reads one answer: its status and whether the server closes the connection after it.
async fn read_answer(stream: &mut TcpStream, buf: &mut Vec<u8>) -> Option<(u16, bool)> {
    buf.clear();
    let mut chunk = [0u8; 16 * 1024];
    let head_end = loop {
        if let Some(i) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            break i + 4;
        }
        let n = stream.read(&mut chunk).await.ok()?;
        if n == 0 {
            return None;
        }
        buf.extend_from_slice(&chunk[..n]);
    };
    let head = std::str::from_utf8(&buf[..head_end]).ok()?;
    let status: u16 = head.split_whitespace().nth(1)?.parse().ok()?;
    let mut length = 0usize;
    let mut close = false;
    for line in head.lines().skip(1) {
        let Some((k, v)) = line.split_once(':') else {
            continue;
        };
        let (k, v) = (k.trim().to_ascii_lowercase(), v.trim());
        if k == "content-length" {
            length = v.parse().ok()?;
        } else if k == "connection" && v.eq_ignore_ascii_case("close") {
            close = true;
        } else if k == "transfer-encoding" {
            // the service answers queries with a length; a chunked answer is not expected
            return None;
        }
    }
    let mut have = buf.len() - head_end;
    while have < length {
        let n = stream.read(&mut chunk).await.ok()?;
        if n == 0 {
            return None;
        }
        have += n;
    }
    Some((status, close))
}
