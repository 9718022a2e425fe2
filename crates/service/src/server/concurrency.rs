//! ConcurrencyLimit of `/v1` requests: at most `--concurrency-limit` run at once; the rest wait for a
//! turn, newest first, and those that get none are refused with 503 `overloaded` once they
//! have waited `--queue-wait-ms`.
//!
//! Why so. Under overload a first-come queue makes every request wait the longest time, so
//! every answer is late; refusing at once makes clients that retry straight away spin (each
//! refusal costs the server a parse, a body read and an answer, and the client as much again:
//! at 300 closed-loop connections on two cores that was half the CPU, and the goodput fell to
//! half). Here a released turn goes to the newest waiter, and only to one that has waited at
//! most twice the time a request recently held its turn ([`ConcurrencyLimit::recent_hold`]): the
//! requests served are those that just arrived, so their latency stays near the unloaded one.
//! The others are not served late; they are refused at the end of their wait, so that a
//! client retrying at once costs one refusal per `--queue-wait-ms`, not one per round trip. A
//! waiter whose wait ends while the server is idle (every turn free) takes a turn, so that a
//! burst of slow requests after a run of fast ones is not refused by an idle server; and the
//! releasing request's own hold counts when it is longer than the average, so that waiters
//! behind a slow request are served when it ends. The depth needs no bound of its own: HTTP/1.1 has one request per connection at a
//! time, so at most `--max-connections` wait, each holding a body read within the body limit.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use tokio::sync::oneshot;
use tokio::time::Instant;

/// The permits and the requests waiting for one.
#[derive(Debug)]
pub struct ConcurrencyLimit {
    state: Mutex<State>,
    /// Requests at once.
    permits: usize,
}

#[derive(Debug)]
struct State {
    /// Permits not held by anyone.
    free: usize,
    /// Requests waiting, oldest first; each is woken by a message on its channel.
    waiting: Vec<Waiting>,
    /// The id of the next waiter.
    next_id: u64,
    /// Moving average of how long a request holds its turn; `None` before the first.
    hold: Option<Duration>,
}

/// One waiting request.
#[derive(Debug)]
struct Waiting {
    id: u64,
    since: Instant,
    wake: oneshot::Sender<()>,
}

/// The weight of the newest hold time in [`State::hold`].
const HOLD_WEIGHT: f64 = 1.0 / 8.0;

/// The shortest wait after which a waiter is no longer served (whatever the hold times).
const MIN_SERVED_WAIT: Duration = Duration::from_millis(2);

/// The right to run one request; given back when dropped.
#[derive(Debug)]
pub struct Permit {
    limit: Arc<ConcurrencyLimit>,
    since: Instant,
}

impl Drop for Permit {
    fn drop(&mut self) {
        self.limit.release(Some(self.since.elapsed()));
    }
}

/// A request waiting for a permit. Dropped before it got one (its request was cancelled, or
/// its wait ended), it leaves the stack; if a permit was handed to it in the meantime, that
/// permit is given back.
struct Waiter {
    limit: Arc<ConcurrencyLimit>,
    id: u64,
    armed: bool,
}

impl Waiter {
    /// Leaves the stack. `true` when it was still waiting; `false` when a permit was already
    /// handed to it (and is now its caller's).
    fn leave(&mut self) -> bool {
        self.armed = false;
        let mut state = self.limit.lock();
        match state.waiting.iter().position(|w| w.id == self.id) {
            Some(at) => {
                state.waiting.remove(at);
                true
            }
            None => false,
        }
    }
}

impl Drop for Waiter {
    fn drop(&mut self) {
        if self.armed && !self.leave() {
            // a turn was handed over that nobody will use
            self.limit.release(None);
        }
    }
}

impl ConcurrencyLimit {
    /// `permits` requests at once.
    pub fn new(permits: usize) -> Arc<Self> {
        Arc::new(Self {
            state: Mutex::new(State {
                free: permits,
                waiting: Vec::new(),
                next_id: 0,
                hold: None,
            }),
            permits,
        })
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // the state stays consistent whatever panicked while holding it: every change is one
        // push, pop or counter step
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A permit, at once if one is free, else when a released one is handed to this request
    /// (newest waiter first, while its wait is short: see the module's docs), else at the end
    /// of `wait` if one is free then; `None` otherwise.
    pub async fn admit(self: &Arc<Self>, wait: Duration) -> Option<Permit> {
        let permit = || Permit {
            limit: self.clone(),
            since: Instant::now(),
        };
        let (id, mut granted) = {
            let mut state = self.lock();
            if state.free > 0 {
                state.free -= 1;
                return Some(permit());
            }
            if wait.is_zero() {
                return None;
            }
            let (wake, granted) = oneshot::channel();
            let id = state.next_id;
            state.next_id += 1;
            state.waiting.push(Waiting {
                id,
                since: Instant::now(),
                wake,
            });
            (id, granted)
        };
        let mut waiter = Waiter {
            limit: self.clone(),
            id,
            armed: true,
        };
        metrics::gauge!("clearance_requests_waiting").increment(1.0);
        // by reference: the receiver outlives the wait, so that a turn handed over as the
        // wait ends is received, not lost (and `waiter`, declared later, is dropped first)
        let outcome = tokio::time::timeout(wait, &mut granted).await;
        metrics::gauge!("clearance_requests_waiting").decrement(1.0);
        match outcome {
            Ok(Ok(())) => {
                waiter.armed = false;
                Some(permit())
            }
            // never happens: a waiter's sender leaves the stack only to send, or with it
            Ok(Err(_)) => {
                waiter.armed = false;
                None
            }
            // the wait ended: a turn may have been handed over just before, or the server be
            // idle now (every turn free: nobody else wants one)
            Err(_) => {
                if !waiter.leave() {
                    return Some(permit());
                }
                let mut state = self.lock();
                (state.free == self.permits).then(|| {
                    state.free -= 1;
                    permit()
                })
            }
        }
    }

    /// Gives a turn back (`held` for how long, when it was used): to the newest waiter if it
    /// has not waited too long, else to the free ones.
    fn release(&self, held: Option<Duration>) {
        let mut state = self.lock();
        if let Some(held) = held {
            state.hold = Some(match state.hold {
                None => held,
                Some(mean) => mean.mul_f64(1.0 - HOLD_WEIGHT) + held.mul_f64(HOLD_WEIGHT),
            });
        }
        let served_wait = Self::served_wait(state.hold.max(held));
        while let Some(top) = state.waiting.last() {
            // the stack is in arrival order: when the newest has waited too long, all have
            if top.since.elapsed() > served_wait {
                break;
            }
            let top = state.waiting.pop().expect("a top");
            // fails only when that waiter is gone (its future dropped without leaving)
            if top.wake.send(()).is_ok() {
                return;
            }
        }
        state.free += 1;
    }

    /// The longest a waiter may have waited and still be handed a released turn: twice the
    /// recent hold time, or the releasing request's if longer (unbounded before the first
    /// hold is known), at least [`MIN_SERVED_WAIT`].
    fn served_wait(hold: Option<Duration>) -> Duration {
        hold.map_or(Duration::MAX, |h| (2 * h).max(MIN_SERVED_WAIT))
    }

    /// The moving average of how long requests held their turn (`None` before the first).
    pub fn recent_hold(&self) -> Option<Duration> {
        self.lock().hold
    }

    /// Permits free now (for tests and metrics).
    pub fn free(&self) -> usize {
        self.lock().free
    }

    /// Requests waiting now.
    pub fn waiting(&self) -> usize {
        self.lock().waiting.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LONG: Duration = Duration::from_secs(5);

    /// Lets spawned tasks run until `done` holds.
    async fn until(done: impl Fn() -> bool) {
        while !done() {
            tokio::task::yield_now().await;
        }
    }

    #[tokio::test]
    async fn a_free_permit_is_taken_at_once_and_given_back() {
        let limit = ConcurrencyLimit::new(2);
        let a = limit.admit(Duration::ZERO).await.expect("free");
        let b = limit.admit(Duration::ZERO).await.expect("free");
        assert!(limit.admit(Duration::ZERO).await.is_none());
        drop(a);
        assert_eq!(limit.free(), 1);
        drop(b);
        assert_eq!(limit.free(), 2);
    }

    #[tokio::test(start_paused = true)]
    async fn a_wait_that_ends_with_no_free_turn_is_refused_and_leaves_the_stack() {
        let limit = ConcurrencyLimit::new(1);
        let _held = limit.admit(Duration::ZERO).await.expect("free");
        let started = Instant::now();
        assert!(limit.admit(Duration::from_millis(50)).await.is_none());
        assert!(started.elapsed() >= Duration::from_millis(50));
        assert_eq!(limit.waiting(), 0);
    }

    #[tokio::test(start_paused = true)]
    async fn the_newest_waiter_gets_the_next_turn() {
        let limit = ConcurrencyLimit::new(1);
        let held = limit.admit(Duration::ZERO).await.expect("free");
        let mut tasks = vec![];
        for i in 0..3 {
            let waiter = limit.clone();
            tasks.push(tokio::spawn(async move {
                let permit = waiter.admit(LONG).await.expect("a turn in time");
                (i, permit)
            }));
            until(|| limit.waiting() == i + 1).await;
        }
        tokio::time::sleep(Duration::from_millis(30)).await;
        drop(held);
        for expected in [2, 1, 0] {
            let (served, permit) = tasks.pop().expect("task").await.expect("join");
            assert_eq!(served, expected, "the newest waiter goes first");
            // short holds: the others' waits stay under twice the recent hold time
            tokio::time::sleep(Duration::from_millis(1)).await;
            drop(permit);
        }
        assert_eq!(limit.free(), 1);
    }

    /// One turn held for `hold`, so that the recent hold time is `hold`.
    async fn hold_once(limit: &Arc<ConcurrencyLimit>, hold: Duration) {
        let permit = limit.admit(Duration::ZERO).await.expect("free");
        tokio::time::sleep(hold).await;
        drop(permit);
        assert_eq!(limit.recent_hold(), Some(hold));
    }

    /// Limit 1, recent hold 10 ms: an old waiter, then a newer one served first, which holds
    /// its turn 1 ms, so that at its release the old waiter has waited past twice the hold.
    /// Answers the old waiter's outcome after its 500 ms wait, with `keep` holding a turn (or
    /// not) when that wait ends.
    async fn old_waiter(keep: bool) -> Option<Permit> {
        let limit = ConcurrencyLimit::new(1);
        hold_once(&limit, Duration::from_millis(10)).await;
        let busy = limit.admit(Duration::ZERO).await.expect("free");
        let old = {
            let limit = limit.clone();
            tokio::spawn(async move { limit.admit(Duration::from_millis(500)).await })
        };
        until(|| limit.waiting() == 1).await;
        tokio::time::sleep(Duration::from_millis(50)).await;
        let newer = {
            let limit = limit.clone();
            tokio::spawn(async move { limit.admit(LONG).await })
        };
        until(|| limit.waiting() == 2).await;
        tokio::time::sleep(Duration::from_millis(10)).await;
        drop(busy);
        let newer = newer
            .await
            .expect("join")
            .expect("the newest is served first");
        tokio::time::sleep(Duration::from_millis(1)).await;
        drop(newer);
        assert_eq!(limit.free(), 1, "the old waiter was not handed the turn");
        let kept = if keep {
            Some(limit.admit(Duration::ZERO).await.expect("the free turn"))
        } else {
            None
        };
        let outcome = old.await.expect("join");
        drop(kept);
        outcome
    }

    #[tokio::test(start_paused = true)]
    async fn a_waiter_past_twice_the_hold_time_is_not_served_late_but_refused() {
        assert!(old_waiter(true).await.is_none());
    }

    #[tokio::test(start_paused = true)]
    async fn a_waiter_whose_wait_ends_on_an_idle_server_is_served() {
        assert!(old_waiter(false).await.is_some());
    }

    #[tokio::test(start_paused = true)]
    async fn waiters_behind_a_slow_request_are_served_when_it_ends() {
        let limit = ConcurrencyLimit::new(1);
        hold_once(&limit, Duration::from_millis(1)).await;
        let slow = limit.admit(Duration::ZERO).await.expect("free");
        let waiting = {
            let limit = limit.clone();
            tokio::spawn(async move { limit.admit(LONG).await })
        };
        until(|| limit.waiting() == 1).await;
        // far past twice the recent 1 ms hold, but not past the slow request's own hold
        tokio::time::sleep(Duration::from_millis(300)).await;
        let started = Instant::now();
        drop(slow);
        let served = waiting
            .await
            .expect("join")
            .expect("served when the slow one ended");
        assert_eq!(
            started.elapsed(),
            Duration::ZERO,
            "served at once, not at the wait's end"
        );
        drop(served);
        assert_eq!(limit.free(), 1);
    }

    #[tokio::test]
    async fn a_cancelled_waiter_leaves_no_permit_behind() {
        let limit = ConcurrencyLimit::new(1);
        let held = limit.admit(Duration::ZERO).await.expect("free");
        let waiting = {
            let limit = limit.clone();
            tokio::spawn(async move { limit.admit(LONG).await })
        };
        until(|| limit.waiting() == 1).await;
        waiting.abort();
        let _ = waiting.await;
        assert_eq!(limit.waiting(), 0);
        drop(held);
        assert_eq!(limit.free(), 1, "the turn went back to the free ones");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn permits_are_never_lost_or_doubled_under_churn() {
        let limit = ConcurrencyLimit::new(3);
        let mut tasks = vec![];
        for i in 0..1000u64 {
            let limit = limit.clone();
            tasks.push(tokio::spawn(async move {
                // short waits, so that some end just as a turn is handed over
                let wait = Duration::from_micros(50 + (i * 37) % 400);
                if let Some(permit) = limit.admit(wait).await {
                    tokio::time::sleep(Duration::from_micros(i % 7 * 30)).await;
                    drop(permit);
                }
            }));
        }
        for t in tasks {
            t.await.expect("join");
        }
        assert_eq!(limit.free(), 3);
        assert_eq!(limit.waiting(), 0);
    }
}
