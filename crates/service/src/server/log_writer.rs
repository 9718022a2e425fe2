//! The log writer: stderr through a bounded, lossy queue, so that logging never blocks a
//! request.
//!
//! When nobody reads the server's stderr (a pipe whose reader stalled), a direct write blocks
//! once the pipe buffer is full, and with it every thread that logs: the whole server. Here
//! lines go to a queue drained by one background thread; when the queue is full, new lines
//! are dropped and counted (`clearance_log_lines_dropped_total` on `/metrics`) instead.

use std::sync::{Mutex, OnceLock};
use tracing_appender::non_blocking::{ErrorCounter, NonBlocking, NonBlockingBuilder, WorkerGuard};

/// Lines the queue holds before it starts dropping.
pub const QUEUE_LINES: usize = 16_384;

static GUARD: Mutex<Option<WorkerGuard>> = Mutex::new(None);
static DROPPED: OnceLock<ErrorCounter> = OnceLock::new();

/// The writer for the tracing subscriber (the first call starts the background thread).
pub fn stderr() -> NonBlocking {
    let (writer, guard) = NonBlockingBuilder::default()
        .lossy(true)
        .buffered_lines_limit(QUEUE_LINES)
        .thread_name("clearance-log")
        .finish(std::io::stderr());
    let _ = DROPPED.set(writer.error_counter());
    let mut slot = GUARD.lock().unwrap_or_else(|p| p.into_inner());
    if slot.is_none() {
        *slot = Some(guard);
    }
    writer
}

/// How many lines were dropped because the queue was full.
pub fn dropped_lines() -> usize {
    DROPPED.get().map_or(0, ErrorCounter::dropped_lines)
}

/// Writes out what is queued (bounded by the writer's own shutdown timeout); call before the
/// process exits.
pub fn flush() {
    let guard = GUARD.lock().unwrap_or_else(|p| p.into_inner()).take();
    drop(guard);
}
