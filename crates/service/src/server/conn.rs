//! The accept loop: every connection served by hyper's HTTP/1.1 server under bounds that a
//! slow or idle client cannot stretch.
//!
//! - **Header timeout** (`--header-timeout-ms`): a request head must arrive within this time
//!   of the server starting to wait for it: after the connection opens, and again after each
//!   answer on a kept-alive connection. So a connection that dribbles its head, or that sits
//!   idle between requests, is closed after it (hyper's `header_read_timeout`).
//! - **Write timeout** (`--write-timeout-ms`): a connection on which the server waits this
//!   long to send bytes the client does not read is closed.
//! - **Connection cap** (`--max-connections`, by default a little under the process's
//!   open-file limit): at the cap, the oldest connection with no request in flight is closed to
//!   make room for the new one (as nginx reuses idle keep-alive connections); when every
//!   connection has a request in flight the new one is answered 503 `too_many_connections`
//!   and closed. So idle sockets cannot take every file descriptor and lock `/healthz` out.
//! - Request bodies are bounded by `--body-timeout-ms` in [`super::middleware::read_body`].
//!
//! On shutdown the listener closes, every connection is told to finish its request in flight
//! and close (idle ones close at once), and the loop waits for them at most `drain_timeout`;
//! the connections still open then are dropped.

use axum::body::Body;
use axum::Router;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use std::collections::BTreeMap;
use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{watch, Notify};

/// The bounds of the accept loop.
#[derive(Debug, Clone, Copy)]
pub struct ConnectionLimits {
    /// How long a request head may take to arrive (also the idle time between requests).
    pub header_timeout: Duration,
    /// How long a pending write may wait for the client to read.
    pub write_timeout: Duration,
    /// Most connections open at once.
    pub max_connections: usize,
    /// How long, after the listener closes, connections may take to finish.
    pub drain_timeout: Duration,
}

impl ConnectionLimits {
    /// The limits set by the flags.
    pub fn from_args(args: &super::ServeArgs) -> Self {
        Self {
            header_timeout: Duration::from_millis(args.header_timeout_ms),
            write_timeout: Duration::from_millis(args.write_timeout_ms),
            max_connections: args.max_connections,
            drain_timeout: Duration::from_millis(args.drain_timeout_ms),
        }
    }
}

/// How a [`serve`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Drained {
    /// Every connection finished within the drain timeout.
    Cleanly,
    /// The drain timeout passed with this many connections still open; they were dropped.
    TimedOut(usize),
}

/// One open connection as the cap sees it.
#[derive(Debug)]
struct Entry {
    /// Requests in flight on it.
    busy: Arc<AtomicUsize>,
    /// Told to close (at the cap).
    evict: Arc<Notify>,
    evicted: AtomicBool,
}

/// The open connections, oldest first.
#[derive(Debug, Default)]
struct Tracker {
    open: Mutex<BTreeMap<u64, Entry>>,
}

impl Tracker {
    /// Registers a new connection, making room at the cap by evicting the oldest idle one;
    /// `None` when the cap is reached and every connection is busy.
    fn admit(&self, id: u64, max: usize) -> Option<(Arc<AtomicUsize>, Arc<Notify>)> {
        let mut open = self.open.lock().unwrap_or_else(|p| p.into_inner());
        let live = open
            .values()
            .filter(|e| !e.evicted.load(Ordering::Relaxed))
            .count();
        if live >= max {
            let idle = open.values().find(|e| {
                !e.evicted.load(Ordering::Relaxed) && e.busy.load(Ordering::Acquire) == 0
            })?;
            idle.evicted.store(true, Ordering::Relaxed);
            idle.evict.notify_one();
            metrics::counter!("clearance_connections_evicted_total").increment(1);
        }
        let entry = Entry {
            busy: Arc::default(),
            evict: Arc::default(),
            evicted: AtomicBool::new(false),
        };
        let handles = (entry.busy.clone(), entry.evict.clone());
        open.insert(id, entry);
        Some(handles)
    }

    fn remove(&self, id: u64) {
        let mut open = self.open.lock().unwrap_or_else(|p| p.into_inner());
        open.remove(&id);
    }

    fn len(&self) -> usize {
        self.open.lock().unwrap_or_else(|p| p.into_inner()).len()
    }
}

/// Counts a request in flight on its connection while alive.
struct Busy(Arc<AtomicUsize>);

impl Busy {
    fn new(counter: &Arc<AtomicUsize>) -> Self {
        counter.fetch_add(1, Ordering::AcqRel);
        Self(counter.clone())
    }
}

impl Drop for Busy {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

/// The answer to a connection over the cap, written without waiting, then the socket closed.
const TOO_MANY: &[u8] = b"HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/json\r\n\
retry-after: 1\r\nconnection: close\r\ncontent-length: 91\r\n\r\n\
{\"error\":{\"code\":\"too_many_connections\",\"message\":\"every connection is busy; retry later\"}}";

/// Serves `router` on `listener` until `shutdown` resolves, then drains (see the module docs).
pub async fn serve(
    listener: TcpListener,
    router: Router,
    limits: ConnectionLimits,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Drained {
    let tracker = Arc::new(Tracker::default());
    // `closing` tells the connections to finish; `open` is held by each connection task, and
    // its closing means that every connection is done
    let (closing_tx, closing_rx) = watch::channel(false);
    let (open_tx, open_rx) = watch::channel(());
    let mut shutdown = std::pin::pin!(shutdown);
    let mut next_id: u64 = 0;
    let mut emfile_logged = false;
    loop {
        let (stream, _peer) = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok(pair) => pair,
                Err(e) => {
                    // out of file descriptors (or another transient failure): wait a moment
                    // rather than spin; idle connections close under their timeouts
                    if !emfile_logged {
                        tracing::warn!(error = %e, "accept failed; retrying");
                        emfile_logged = true;
                    }
                    tokio::time::sleep(Duration::from_millis(20)).await;
                    continue;
                }
            },
            () = &mut shutdown => break,
        };
        emfile_logged = false;
        next_id += 1;
        let Some((busy, evict)) = tracker.admit(next_id, limits.max_connections) else {
            metrics::counter!("clearance_connections_refused_total").increment(1);
            let _ = stream.try_write(TOO_MANY);
            continue;
        };
        metrics::gauge!("clearance_connections_open").set(tracker.len() as f64);
        let id = next_id;
        let task = Connection {
            router: router.clone(),
            limits,
            busy,
            evict,
            closing: closing_rx.clone(),
            _open: open_rx.clone(),
        };
        let tracker = tracker.clone();
        tokio::spawn(async move {
            task.run(stream).await;
            tracker.remove(id);
            metrics::gauge!("clearance_connections_open").set(tracker.len() as f64);
        });
    }
    drop(listener);
    drop(open_rx);
    let _ = closing_tx.send(true);
    match tokio::time::timeout(limits.drain_timeout, open_tx.closed()).await {
        Ok(()) => Drained::Cleanly,
        Err(_) => Drained::TimedOut(tracker.len()),
    }
}

/// One connection's task.
struct Connection {
    router: Router,
    limits: ConnectionLimits,
    busy: Arc<AtomicUsize>,
    evict: Arc<Notify>,
    closing: watch::Receiver<bool>,
    _open: watch::Receiver<()>,
}

impl Connection {
    async fn run(mut self, stream: TcpStream) {
        let _ = stream.set_nodelay(true);
        let io = TokioIo::new(WriteDeadline::new(stream, self.limits.write_timeout));
        let (router, busy) = (self.router.clone(), self.busy.clone());
        let service = hyper::service::service_fn(move |request: hyper::Request<Incoming>| {
            let guard = Busy::new(&busy);
            let router = router.clone();
            async move {
                let answer = tower::ServiceExt::oneshot(router, request.map(Body::new)).await;
                drop(guard);
                answer
            }
        });
        let mut builder = hyper::server::conn::http1::Builder::new();
        builder
            .timer(TokioTimer::new())
            .header_read_timeout(self.limits.header_timeout)
            .max_headers(super::head_limits::HYPER_MAX_HEADERS);
        let connection = builder.serve_connection(io, service);
        let mut connection = std::pin::pin!(connection);
        let evict = self.evict.clone();
        let mut evicted = std::pin::pin!(evict.notified());
        let (mut graceful, mut told_to_go) = (false, false);
        loop {
            tokio::select! {
                result = connection.as_mut() => {
                    if let Err(e) = result {
                        tracing::debug!(error = %e, "connection ended with an error");
                    }
                    return;
                }
                // at the cap, an idle connection is dropped; one that has just taken a request
                // finishes it, then closes
                () = &mut evicted, if !told_to_go => {
                    told_to_go = true;
                    if self.busy.load(Ordering::Acquire) == 0 {
                        return;
                    }
                    connection.as_mut().graceful_shutdown();
                }
                changed = self.closing.changed(), if !graceful => {
                    graceful = true;
                    if changed.is_err() || *self.closing.borrow() {
                        if self.busy.load(Ordering::Acquire) == 0 {
                            // idle (or never sent a request): hyper would wait for a head
                            return;
                        }
                        connection.as_mut().graceful_shutdown();
                    }
                }
            }
        }
    }
}

/// A stream whose writes fail with `TimedOut` once one has been pending for `limit`.
struct WriteDeadline<S> {
    inner: S,
    limit: Duration,
    stalled: Option<Pin<Box<tokio::time::Sleep>>>,
}

impl<S> WriteDeadline<S> {
    fn new(inner: S, limit: Duration) -> Self {
        Self {
            inner,
            limit,
            stalled: None,
        }
    }

    /// Called when a write is pending: arms the timer, fails once it fires.
    fn pending<T>(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<T>> {
        let limit = self.limit;
        let timer = self
            .stalled
            .get_or_insert_with(|| Box::pin(tokio::time::sleep(limit)));
        match timer.as_mut().poll(cx) {
            Poll::Ready(()) => Poll::Ready(Err(io::Error::new(
                io::ErrorKind::TimedOut,
                "the client did not read its answer",
            ))),
            Poll::Pending => Poll::Pending,
        }
    }

    fn progressed<T>(
        &mut self,
        result: Poll<io::Result<T>>,
        cx: &mut Context<'_>,
    ) -> Poll<io::Result<T>> {
        match result {
            Poll::Ready(r) => {
                self.stalled = None;
                Poll::Ready(r)
            }
            Poll::Pending => self.pending(cx),
        }
    }
}

impl<S: AsyncRead + Unpin> AsyncRead for WriteDeadline<S> {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_read(cx, buf)
    }
}

impl<S: AsyncWrite + Unpin> AsyncWrite for WriteDeadline<S> {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        let this = self.get_mut();
        let result = Pin::new(&mut this.inner).poll_write(cx, buf);
        this.progressed(result, cx)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        let this = self.get_mut();
        let result = Pin::new(&mut this.inner).poll_write_vectored(cx, bufs);
        this.progressed(result, cx)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        let result = Pin::new(&mut this.inner).poll_flush(cx);
        this.progressed(result, cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        let result = Pin::new(&mut this.inner).poll_shutdown(cx);
        this.progressed(result, cx)
    }
}

/// The default `--max-connections`: the soft open-file limit less 64 descriptors for the
/// store, the logs and the runtime, at least 16 (1024 when the limit cannot be read).
pub fn default_max_connections() -> usize {
    open_file_limit().map_or(1024, |n| n.saturating_sub(64).max(16))
}

/// The soft `RLIMIT_NOFILE` from `/proc/self/limits` (Linux); `None` elsewhere or unlimited.
fn open_file_limit() -> Option<usize> {
    let text = std::fs::read_to_string("/proc/self/limits").ok()?;
    let line = text.lines().find(|l| l.starts_with("Max open files"))?;
    line.split_whitespace().nth(3)?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cap_evicts_the_oldest_idle_connection_or_refuses() {
        let tracker = Tracker::default();
        let (busy1, evict1) = tracker.admit(1, 2).expect("room");
        let (_busy2, _evict2) = tracker.admit(2, 2).expect("room");
        busy1.fetch_add(1, Ordering::AcqRel);
        // 1 is busy, so 2 (idle) makes room
        assert!(tracker.admit(3, 2).is_some());
        let open = tracker.open.lock().unwrap();
        assert!(open[&2].evicted.load(Ordering::Relaxed));
        assert!(!open[&1].evicted.load(Ordering::Relaxed));
        drop(open);
        let _ = evict1;
        // 1 and 3 live; 3 is idle and goes next; with both busy a newcomer is refused
        let (busy3, _) = {
            let open = tracker.open.lock().unwrap();
            (open[&3].busy.clone(), ())
        };
        busy3.fetch_add(1, Ordering::AcqRel);
        assert!(tracker.admit(4, 2).is_none());
        tracker.remove(2);
        assert_eq!(tracker.len(), 2);
    }

    #[test]
    fn the_refusal_is_a_complete_json_answer() {
        let text = std::str::from_utf8(TOO_MANY).unwrap();
        let (head, body) = text.split_once("\r\n\r\n").unwrap();
        let length: usize = head
            .lines()
            .find_map(|l| l.strip_prefix("content-length: "))
            .unwrap()
            .parse()
            .unwrap();
        assert_eq!(length, body.len());
        let json: serde_json::Value = serde_json::from_str(body).unwrap();
        assert_eq!(
            json["error"]["code"],
            clearance_api::error::ErrorCode::TooManyConnections.as_str()
        );
    }

    #[tokio::test]
    async fn a_write_the_client_never_reads_fails_after_the_limit() {
        use tokio::io::AsyncWriteExt;
        let (stream, _unread) = tokio::io::duplex(64);
        let mut stream = WriteDeadline::new(stream, Duration::from_millis(50));
        let write = stream.write_all(&[0u8; 4096]);
        let result = tokio::time::timeout(Duration::from_secs(10), write)
            .await
            .expect("the write timeout bounds the write");
        assert_eq!(result.unwrap_err().kind(), io::ErrorKind::TimedOut);
    }

    #[test]
    fn the_default_cap_leaves_descriptors_for_the_rest() {
        assert!(default_max_connections() >= 16);
    }
}
