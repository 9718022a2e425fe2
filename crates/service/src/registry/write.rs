//! How a write ends: committed and answered, or abandoned and never committed.
//!
//! A write (`PUT`, an upload, `DELETE`) runs on a blocking thread and has a deadline. Its fate
//! is decided once, atomically, by whichever comes first: the work reaching its commit
//! ([`WriteTicket::begin_commit`]) or the caller giving up ([`WriteTicket::abandon`]: the
//! deadline passed, or the request future was dropped because the client went away). An
//! abandoned write raises its [`Cancel`] flag so the fit stops, and never commits; a write
//! that began its commit finishes it and its success is what the caller answers. So a 504
//! means "nothing was stored", never "stored behind your back".

use super::{RegistryError, Result};
use clearance_core::cancel::Cancel;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Arc;
use tokio::time::Instant;

const RUNNING: u8 = 0;
const COMMITTING: u8 = 1;
const ABANDONED: u8 = 2;

/// The shared fate of one write.
#[derive(Debug, Default)]
pub struct WriteTicket {
    state: AtomicU8,
    cancel: Cancel,
}

impl WriteTicket {
    /// The flag the write's computations check.
    pub fn cancel(&self) -> &Cancel {
        &self.cancel
    }

    /// Called by the work right before it commits: `Err(TimedOut)` when the caller has
    /// already given up (then nothing may be stored).
    pub fn begin_commit(&self) -> Result<()> {
        match self
            .state
            .compare_exchange(RUNNING, COMMITTING, Ordering::AcqRel, Ordering::Acquire)
        {
            Ok(_) => Ok(()),
            Err(_) => Err(RegistryError::TimedOut),
        }
    }

    /// Called by the work when its commit was refused with nothing stored (another replica
    /// wrote first) and it builds the write again: it runs (and may be abandoned) as before
    /// its commit began. A caller that reached its deadline during the refused commit keeps
    /// waiting for this outcome (a retry is bounded by the registry).
    pub fn resume(&self) {
        let _not_committing =
            self.state
                .compare_exchange(COMMITTING, RUNNING, Ordering::AcqRel, Ordering::Acquire);
    }

    /// Called when the caller gives up: `true` when the write will not commit (the computation
    /// is told to stop), `false` when its commit has already begun.
    pub fn abandon(&self) -> bool {
        let outcome =
            self.state
                .compare_exchange(RUNNING, ABANDONED, Ordering::AcqRel, Ordering::Acquire);
        match outcome {
            Ok(_) | Err(ABANDONED) => {
                self.cancel.cancel();
                true
            }
            Err(_) => false,
        }
    }
}

/// Raises a cancellation flag when dropped: held by the future awaiting blocking work, so that
/// the work stops when nobody waits for it any more.
pub struct CancelOnDrop(pub Cancel);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.cancel();
    }
}

/// Abandons the write when the future awaiting it is dropped before it finished.
struct AbandonOnDrop(Option<Arc<WriteTicket>>);

impl Drop for AbandonOnDrop {
    fn drop(&mut self) {
        if let Some(ticket) = self.0.take() {
            ticket.abandon();
        }
    }
}

/// Runs `work` on a blocking thread, in the caller's tracing span, under `deadline`. Past the
/// deadline the write is abandoned and `TimedOut` answered, unless its commit has begun: then
/// its own outcome is awaited (a commit is a short transaction) and answered.
pub async fn run<T: Send + 'static>(
    deadline: Instant,
    work: impl FnOnce(&WriteTicket) -> Result<T> + Send + 'static,
) -> Result<T> {
    let ticket = Arc::new(WriteTicket::default());
    let mut guard = AbandonOnDrop(Some(ticket.clone()));
    let for_work = ticket.clone();
    // the blocking thread logs inside the request's span (its request id), like a query's
    let span = tracing::Span::current();
    let mut task = tokio::task::spawn_blocking(move || span.in_scope(|| work(&for_work)));
    let joined = tokio::select! {
        joined = &mut task => joined,
        () = tokio::time::sleep_until(deadline) => {
            if ticket.abandon() {
                guard.0 = None;
                return Err(RegistryError::TimedOut);
            }
            task.await
        }
    };
    guard.0 = None;
    joined.map_err(|e| RegistryError::Internal(format!("worker failed: {e}")))?
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn commit_and_abandon_exclude_each_other() {
        let t = WriteTicket::default();
        assert!(t.begin_commit().is_ok());
        assert!(!t.abandon());
        assert!(!t.cancel().is_cancelled());
        let t = WriteTicket::default();
        assert!(t.abandon());
        assert!(t.cancel().is_cancelled());
        assert!(matches!(t.begin_commit(), Err(RegistryError::TimedOut)));
        assert!(t.abandon());
    }

    #[tokio::test]
    async fn a_late_write_is_abandoned_and_never_commits() {
        let committed = Arc::new(AtomicU8::new(0));
        let seen = committed.clone();
        let deadline = Instant::now() + Duration::from_millis(50);
        let answer = run(deadline, move |ticket| {
            while !ticket.cancel().is_cancelled() {
                std::thread::sleep(Duration::from_millis(5));
            }
            ticket.begin_commit()?;
            seen.store(1, Ordering::SeqCst);
            Ok(())
        })
        .await;
        assert!(matches!(answer, Err(RegistryError::TimedOut)));
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert_eq!(committed.load(Ordering::SeqCst), 0);
    }

    #[tokio::test]
    async fn a_commit_under_way_at_the_deadline_is_answered() {
        let deadline = Instant::now() + Duration::from_millis(20);
        let answer = run(deadline, |ticket| {
            ticket.begin_commit()?;
            std::thread::sleep(Duration::from_millis(100));
            Ok(7)
        })
        .await;
        assert_eq!(answer.unwrap(), 7);
    }

    #[tokio::test]
    async fn dropping_the_caller_abandons_the_write() {
        let ticket_seen = Arc::new(std::sync::Mutex::new(None::<Cancel>));
        let keep = ticket_seen.clone();
        let deadline = Instant::now() + Duration::from_secs(60);
        let future = run(deadline, move |ticket| {
            *keep.lock().unwrap() = Some(ticket.cancel().clone());
            while !ticket.cancel().is_cancelled() {
                std::thread::sleep(Duration::from_millis(5));
            }
            Ok(())
        });
        let _ = tokio::time::timeout(Duration::from_millis(50), future).await;
        let cancel = ticket_seen.lock().unwrap().clone().expect("work started");
        assert!(cancel.is_cancelled());
    }
}
