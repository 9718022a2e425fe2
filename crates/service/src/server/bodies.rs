//! Request bodies read whole under one process-wide memory budget.
//!
//! Every `/v1` body is read in full before its request takes a concurrency turn (see
//! [`super::middleware::read_body`]), so the bodies waiting for a turn are what a flood of
//! requests holds in memory. `--body-limit` bounds one body; [`BodyBudget`] bounds them all
//! together (`--max-body-memory-mb`): a body's bytes are reserved from the budget before they
//! are kept (its declared `Content-Length` at once, a gzip body's decoded bytes as they come
//! out of the decoder, before they are copied), and given back when its request has been
//! answered. A body that finds the budget spent is refused at once with 503 `overloaded`
//! and `Retry-After`, its connection closed (nothing more of it is read or decoded); a body
//! larger than the budget could ever hold is 413 `body_too_large`.
//!
//! So that a flood of large bodies cannot starve small requests, a body may grow past
//! [`SMALL_BODY`] only while an eighth of the budget stays free: queries and uploads of
//! ordinary size still find room while large bodies are refused.
//!
//! Gzip bodies (`Content-Encoding: gzip`) are decoded here, as a stream of members
//! (RFC 1952: a gzip file may hold several members, decoded one after the other); bytes
//! after the last member that are not another member are refused (400 `invalid_encoding`),
//! as is a truncated member. The compressed bytes are bounded by `--body-limit` as well
//! ([`super::middleware::content_encoding`]).

use axum::body::{Body, Bytes};
use http_body_util::BodyExt;
use std::io::Write;
use std::sync::Arc;
use tokio::sync::Semaphore;

/// Compressed bytes handed to the gzip decoder at once (at most about 1 MiB decoded).
const GZIP_PIECE: usize = 1024;

/// Decoded bytes between two yields to the other tasks of the thread.
const DECODE_STEP: usize = 1 << 20;

/// A body may grow past this many bytes only while an eighth of the budget stays free.
pub const SMALL_BODY: usize = 1 << 20;

/// The decoded bytes every body being read or waiting for its answer may hold together.
#[derive(Debug)]
pub struct BodyBudget {
    free: Arc<Semaphore>,
    total: usize,
}

impl BodyBudget {
    /// A budget of `total` bytes (at least [`SMALL_BODY`]).
    pub fn new(total: usize) -> Arc<Self> {
        let total = total.clamp(SMALL_BODY, Semaphore::MAX_PERMITS);
        Arc::new(Self {
            free: Arc::new(Semaphore::new(total)),
            total,
        })
    }

    /// The budget in bytes.
    pub fn total(&self) -> usize {
        self.total
    }

    /// The bytes not reserved now.
    pub fn available(&self) -> usize {
        self.free.available_permits()
    }

    /// The most one body may ever hold: the budget less the part kept for small bodies.
    fn largest(&self) -> usize {
        self.total - self.total / 8
    }

    /// An empty reservation.
    pub fn reservation(self: &Arc<Self>) -> Reservation {
        Reservation {
            budget: self.clone(),
            held: 0,
        }
    }
}

/// Bytes reserved for one body; given back when dropped.
#[derive(Debug)]
pub struct Reservation {
    budget: Arc<BodyBudget>,
    held: usize,
}

impl Reservation {
    /// Bytes held.
    pub fn held(&self) -> usize {
        self.held
    }

    /// Holds at least `bytes` in all: [`BodyError::Spent`] when the budget has no room now,
    /// [`BodyError::OverBudget`] when no budget could hold it.
    pub fn hold(&mut self, bytes: usize) -> Result<(), BodyError> {
        if bytes <= self.held {
            return Ok(());
        }
        if bytes > self.budget.largest() {
            return Err(BodyError::OverBudget(self.budget.largest()));
        }
        let more = bytes - self.held;
        let keep_free = if bytes > SMALL_BODY {
            self.budget.total / 8
        } else {
            0
        };
        // a soft rule (another body may take the same room at the same moment): it keeps
        // small bodies served under a flood of large ones, the semaphore keeps the total
        if self.budget.available() < more.saturating_add(keep_free) {
            return Err(BodyError::Spent);
        }
        let permits =
            u32::try_from(more).map_err(|_| BodyError::OverBudget(self.budget.largest()))?;
        match self.budget.free.try_acquire_many(permits) {
            Ok(permit) => {
                permit.forget();
                self.held = bytes;
                metrics::gauge!("clearance_request_body_bytes").increment(more as f64);
                Ok(())
            }
            Err(_) => Err(BodyError::Spent),
        }
    }
}

impl Drop for Reservation {
    fn drop(&mut self) {
        if self.held > 0 {
            self.budget.free.add_permits(self.held);
            metrics::gauge!("clearance_request_body_bytes").decrement(self.held as f64);
        }
    }
}

/// Why a body was not read.
#[derive(Debug, thiserror::Error)]
pub enum BodyError {
    /// Over `--body-limit` (decoded or compressed).
    #[error("over the body limit")]
    TooLarge,
    /// The budget has no room for it now.
    #[error("the memory for request bodies is in use")]
    Spent,
    /// Larger than the budget can ever hold (bytes).
    #[error("larger than the {0} bytes the server keeps for one body")]
    OverBudget(usize),
    /// A gzip body that does not decode.
    #[error("{0}")]
    Encoding(String),
    /// The transport failed (the client went away, a malformed chunk).
    #[error("{0}")]
    Transport(String),
}

/// The decoded body, reserved as it grows.
struct Collector {
    bytes: Vec<u8>,
    reservation: Reservation,
    limit: usize,
}

impl Collector {
    fn push(&mut self, data: &[u8]) -> Result<(), BodyError> {
        let needed = self.bytes.len() + data.len();
        if needed > self.limit {
            return Err(BodyError::TooLarge);
        }
        if needed > self.bytes.capacity() {
            // the capacity is what is held: reserve it before the buffer grows
            let capacity = needed
                .max(self.bytes.capacity().saturating_mul(2))
                .min(self.limit);
            self.reservation.hold(capacity)?;
            self.bytes.reserve_exact(capacity - self.bytes.len());
        }
        self.bytes.extend_from_slice(data);
        Ok(())
    }
}

impl Write for Collector {
    fn write(&mut self, data: &[u8]) -> std::io::Result<usize> {
        self.push(data).map_err(std::io::Error::other)?;
        Ok(data.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// An error of the gzip decoder: ours (limit, budget) from the sink, else the encoding's.
fn decoder_error(e: std::io::Error) -> BodyError {
    let text = e.to_string();
    match e.into_inner().map(|inner| inner.downcast::<BodyError>()) {
        Some(Ok(ours)) => *ours,
        _ => BodyError::Encoding(text),
    }
}

/// Where a body's bytes go: kept as they are, or through the gzip decoder (which writes
/// what it decodes into the collector at most its 32 KiB buffer at a time).
enum Sink {
    Identity(Collector),
    Gzip(Box<flate2::write::MultiGzDecoder<Collector>>),
}

impl Sink {
    fn push(&mut self, data: &[u8]) -> Result<(), BodyError> {
        match self {
            Sink::Identity(c) => c.push(data),
            Sink::Gzip(d) => d.write_all(data).map_err(decoder_error),
        }
    }

    /// Bytes kept so far.
    fn len(&self) -> usize {
        match self {
            Sink::Identity(c) => c.bytes.len(),
            Sink::Gzip(d) => d.get_ref().bytes.len(),
        }
    }

    fn finish(self) -> Result<Collector, BodyError> {
        match self {
            Sink::Identity(c) => Ok(c),
            Sink::Gzip(d) => d.finish().map_err(decoder_error),
        }
    }
}

/// Reads `body` whole (`gzip`: decoding it), at most `limit` decoded bytes, holding them in
/// `reservation`; `declared` is the `Content-Length`, reserved before anything is read.
pub async fn read(
    mut body: Body,
    gzip: bool,
    limit: usize,
    declared: Option<usize>,
    reservation: Reservation,
) -> Result<(Bytes, Reservation), BodyError> {
    let mut collector = Collector {
        bytes: Vec::new(),
        reservation,
        limit,
    };
    if let (false, Some(length)) = (gzip, declared) {
        if length > limit {
            // read (and drop) what fits the limit first, as for a body found too large
            // while it arrives: the 413 then reaches a client that is still sending
            drain(body, limit).await;
            return Err(BodyError::TooLarge);
        }
        collector.reservation.hold(length)?;
        collector.bytes.reserve_exact(length);
    }
    let mut sink = if gzip {
        Sink::Gzip(Box::new(flate2::write::MultiGzDecoder::new(collector)))
    } else {
        Sink::Identity(collector)
    };
    let mut since_yield = 0;
    while let Some(frame) = body.frame().await {
        let frame = frame.map_err(|e| transport_error(&e))?;
        let Ok(data) = frame.into_data() else {
            continue;
        };
        // a few compressed bytes may decode to megabytes: decode in steps, letting the
        // other requests on this thread run every [`DECODE_STEP`] bytes
        for piece in data.chunks(GZIP_PIECE) {
            let before = sink.len();
            sink.push(piece)?;
            since_yield += sink.len() - before;
            if since_yield >= DECODE_STEP {
                since_yield = 0;
                tokio::task::yield_now().await;
            }
        }
    }
    let collector = sink.finish()?;
    Ok((Bytes::from(collector.bytes), collector.reservation))
}

/// Reads and drops `body` until it ends, fails or has sent more than `limit` bytes, holding
/// none of them: an answer given before the body is needed (401, 413 by its declared length)
/// then reaches a client that is still uploading, and costs no memory of the body budget.
pub async fn drain(mut body: Body, limit: usize) {
    let mut seen = 0usize;
    while seen <= limit {
        match body.frame().await {
            Some(Ok(frame)) => {
                if let Ok(data) = frame.into_data() {
                    seen = seen.saturating_add(data.len());
                }
            }
            _ => break,
        }
    }
}

/// A body's transport error: the compressed bytes' limit is [`BodyError::TooLarge`].
fn transport_error(e: &axum::Error) -> BodyError {
    let mut next: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(error) = next {
        if error.is::<http_body_util::LengthLimitError>() {
            return BodyError::TooLarge;
        }
        next = error.source();
    }
    BodyError::Transport(e.to_string())
}
