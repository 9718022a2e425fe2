//! Hearing of committed changes: one connection of its own (outside the pool) that `LISTEN`s
//! on the change channel and forwards every notification as [`StoreEvent::Changed`] (its
//! payload is `VERSION CREATED_AT_MS NAME`, or `- - NAME` for a removal: see [`parse`]).
//!
//! The connection is checked every [`PING_INTERVAL`]; when it fails (the database stopped,
//! the network) the store is marked unavailable and [`StoreEvent::Lost`] is sent once; it is
//! then opened again every [`RECONNECT_INTERVAL`] until it succeeds, which marks the store
//! available and sends [`StoreEvent::Connected`] (notifications sent meanwhile are lost, so
//! the follower compares every environment with the store). The task ends when the receiver
//! is dropped.

use super::{CHANNEL, CONNECT_TIMEOUT};
use crate::store::{StoreEvent, StoredVersion};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::mpsc::UnboundedSender;
use tokio_postgres::AsyncMessage;
use tokio_postgres_rustls::MakeRustlsConnect;

/// How often the listening connection is checked with a query.
const PING_INTERVAL: Duration = Duration::from_secs(1);
/// How long a check may take before the connection counts as lost.
const PING_TIMEOUT: Duration = Duration::from_secs(3);
/// How long to wait between attempts to reconnect.
const RECONNECT_INTERVAL: Duration = Duration::from_millis(500);

/// The event of a notification's payload. A payload this build does not read (another
/// version's) names the environment only, which makes the follower load it.
pub(super) fn parse(payload: &str) -> StoreEvent {
    let mut parts = payload.splitn(3, ' ');
    match (parts.next(), parts.next(), parts.next()) {
        (Some(version), Some(created), Some(name)) => StoreEvent::Changed {
            name: name.to_string(),
            stored: version.parse().ok().zip(created.parse().ok()).map(
                |(model_version, created_at_ms)| StoredVersion {
                    name: name.to_string(),
                    model_version,
                    created_at_ms,
                },
            ),
        },
        _ => StoreEvent::Changed {
            name: payload.to_string(),
            stored: None,
        },
    }
}

/// Why a listening session ended.
enum End {
    /// Nobody listens any more.
    ReceiverGone,
    /// The connection failed (after `connected`: it had been established).
    Failed { reason: String, connected: bool },
}

/// Listens until the receiver of `events` is dropped, reconnecting after failures.
pub(super) async fn listen(
    config: tokio_postgres::Config,
    tls: MakeRustlsConnect,
    available: Arc<AtomicBool>,
    events: UnboundedSender<StoreEvent>,
) {
    // whether the last session had connected (a failure then is news); at first, the store
    // has just been opened, so a failure is news too
    let mut up = true;
    loop {
        match session(&config, &tls, &available, &events).await {
            End::ReceiverGone => return,
            End::Failed { reason, connected } => {
                available.store(false, Ordering::Release);
                if up || connected {
                    tracing::warn!(%reason, "lost the database: writes fail until it is back");
                    if events.send(StoreEvent::Lost(reason)).is_err() {
                        return;
                    }
                }
                up = false;
            }
        }
        if events.is_closed() {
            return;
        }
        tokio::time::sleep(RECONNECT_INTERVAL).await;
    }
}

async fn session(
    config: &tokio_postgres::Config,
    tls: &MakeRustlsConnect,
    available: &AtomicBool,
    events: &UnboundedSender<StoreEvent>,
) -> End {
    let failed = |reason: String, connected| End::Failed { reason, connected };
    let (client, mut connection) =
        match tokio::time::timeout(CONNECT_TIMEOUT, config.connect(tls.clone())).await {
            Ok(Ok(pair)) => pair,
            Ok(Err(e)) => return failed(e.to_string(), false),
            Err(_) => return failed("connecting timed out".into(), false),
        };
    let (notices, mut heard) = tokio::sync::mpsc::unbounded_channel::<String>();
    let driver = tokio::spawn(async move {
        loop {
            match std::future::poll_fn(|cx| connection.poll_message(cx)).await {
                Some(Ok(AsyncMessage::Notification(n))) => {
                    if notices.send(n.payload().to_string()).is_err() {
                        return "the listener stopped".to_string();
                    }
                }
                // notices of the server (and message kinds added later) carry no change
                Some(Ok(_)) => {}
                Some(Err(e)) => return e.to_string(),
                None => return "the database closed the connection".to_string(),
            }
        }
    });
    if let Err(e) = client.batch_execute(&format!("LISTEN {CHANNEL}")).await {
        driver.abort();
        return failed(e.to_string(), false);
    }
    available.store(true, Ordering::Release);
    tracing::info!("listening for changes in the store");
    if events.send(StoreEvent::Connected).is_err() {
        driver.abort();
        return End::ReceiverGone;
    }
    let mut ping = tokio::time::interval(PING_INTERVAL);
    ping.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let end = loop {
        tokio::select! {
            name = heard.recv() => match name {
                Some(payload) => {
                    if events.send(parse(&payload)).is_err() {
                        break End::ReceiverGone;
                    }
                }
                None => break failed("the listening connection ended".into(), true),
            },
            _ = ping.tick() => {
                match tokio::time::timeout(PING_TIMEOUT, client.simple_query("SELECT 1")).await {
                    Ok(Ok(_)) => {}
                    Ok(Err(e)) => break failed(e.to_string(), true),
                    Err(_) => break failed("the database stopped answering".into(), true),
                }
            }
        }
    };
    driver.abort();
    match (end, driver.await) {
        (End::Failed { connected, .. }, Ok(reason)) => End::Failed { reason, connected },
        (end, _) => end,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payloads_parse_into_what_is_stored() {
        let stored = |name: &str, model_version, created_at_ms| StoredVersion {
            name: name.into(),
            model_version,
            created_at_ms,
        };
        assert_eq!(
            parse("7 1700000000000 arm.1"),
            StoreEvent::Changed {
                name: "arm.1".into(),
                stored: Some(stored("arm.1", 7, 1_700_000_000_000)),
            }
        );
        for (payload, name) in [("- - arm", "arm"), ("x 1 arm", "arm"), ("arm", "arm")] {
            assert_eq!(
                parse(payload),
                StoreEvent::Changed {
                    name: name.into(),
                    stored: None
                },
                "{payload}"
            );
        }
    }
}
