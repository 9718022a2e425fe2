//! [`spawn`]: the server on its own thread and runtime, for benchmarks and tests.

use super::conn::{self, ConnectionLimits};
use super::{app, checked, AppState, ServeArgs, ServeError};
use std::net::SocketAddr;
use std::time::Duration;

/// A server running on its own thread and runtime (for benchmarks and tests); stopped when
/// dropped.
#[derive(Debug)]
pub struct BackgroundServer {
    address: SocketAddr,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<Result<(), ServeError>>>,
}

impl BackgroundServer {
    /// Where it listens.
    pub fn address(&self) -> SocketAddr {
        self.address
    }

    /// `http://ADDR`.
    pub fn url(&self) -> String {
        format!("http://{}", self.address)
    }

    /// Stops it, waiting for in-flight requests.
    pub fn stop(mut self) -> Result<(), ServeError> {
        self.stop_inner()
    }

    fn stop_inner(&mut self) -> Result<(), ServeError> {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(result)) => result,
            Some(Err(_)) => Err(ServeError::Panicked("the server thread")),
            None => Ok(()),
        }
    }
}

impl Drop for BackgroundServer {
    fn drop(&mut self) {
        let _ = self.stop_inner();
    }
}

/// Starts a server on `args.listen` in a background thread and returns once its models are
/// rebuilt and it is ready.
pub fn spawn(args: ServeArgs) -> Result<BackgroundServer, ServeError> {
    let args = checked(&args)?;
    let listener = std::net::TcpListener::bind(args.listen).map_err(|source| ServeError::Bind {
        address: args.listen,
        source,
    })?;
    listener.set_nonblocking(true)?;
    let address = listener.local_addr()?;
    let state = AppState::open(&args)?;
    state.rebuild()?;
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let thread = std::thread::Builder::new()
        .name("clearance-server".into())
        .spawn(move || {
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()?;
            let result = runtime.block_on(async move {
                let listener = tokio::net::TcpListener::from_std(listener)?;
                let shutdown = async move {
                    let _ = rx.await;
                };
                let limits = ConnectionLimits::from_args(state.args());
                conn::serve(listener, app(state), limits, shutdown).await;
                Ok::<_, std::io::Error>(())
            });
            runtime.shutdown_timeout(Duration::from_secs(2));
            Ok(result?)
        })?;
    Ok(BackgroundServer {
        address,
        shutdown: Some(tx),
        thread: Some(thread),
    })
}
