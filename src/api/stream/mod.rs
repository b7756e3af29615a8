//! `GET /v1/stream`: live drift compensation over a WebSocket.
//!
//! The protocol is in `docs/stream.md` (and the message types in [`crate::stream::protocol`]):
//! a `start` text message, then binary frames of samples in, one binary frame of compensated
//! samples out per frame in (same length, same order), `stats` text messages about every
//! 0.5 s, `stop` for a final `summary`. Bad input gets an `error` message naming the problem
//! and a close code (the table is [`ErrorCode::close_code`]).
//!
//! The parts, one per file: this module mounts the route, admits connections and runs their
//! closing handshake; `session` is one stream's protocol; [`hub::StreamHub`] what the
//! streams of a server share; [`metrics`] their Prometheus series (aggregates, no per-stream
//! labels); [`models`] the `from_job` model lookup over the typed report.
//!
//! Memory: the only frames held are the `auto` warm-up frames, at most
//! `N warmup_samples + max_frame_samples` samples for N channels, with `warmup_samples`
//! capped by [`StreamConfig::max_warmup_samples`]. WebSocket messages are capped at
//! [`StreamConfig::max_message_bytes`]; a frame above the per-stream sample limit (but under
//! that cap) gets a `frame_too_large` error. Per stream, memory is the two running-Allan rings
//! per channel (8.5 MB at the default `allan_max_m = 2^17`), two frame-sized scratch buffers
//! (four with several channels) and the warm-up buffer while warming up.
//!
//! Limits: [`StreamConfig::max_streams`] streams at once (the next is closed with 1013 "try
//! again later" after a `server_full` error); [`StreamConfig::idle_timeout`] without a
//! message from the client closes the stream (`idle_timeout`, 1008);
//! [`StreamConfig::write_timeout`] for a reply to be taken by the client, after which the
//! connection is dropped. Authentication is the REST API's (the route sits in the protected
//! router, behind the bearer-token layer). When the server shuts down every stream gets a
//! `shutting_down` error and close 1001 "going away".

pub mod hub;
pub mod metrics;
pub mod models;
mod session;

use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::State;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use axum::routing::get;
use tokio::sync::OwnedSemaphorePermit;

use crate::stream::protocol::MAX_ALLAN_M;
use crate::stream::protocol::{ErrorCode, ErrorMessage, ServerMessage};

pub use hub::StreamHub;
pub use models::{
    JobDriftFuture, JobModelFuture, JobModels, StoreJobModels, drift_fit_from_report,
    model_from_report,
};
use session::{End, Session};

/// Limits and timings of the live streams of one server.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamConfig {
    /// Streams open at once, at most (default 64).
    pub max_streams: usize,
    /// Close a stream after this long without a message from the client (default 30 s).
    pub idle_timeout: Duration,
    /// Drop a connection whose client has not taken a reply for this long (default 30 s).
    pub write_timeout: Duration,
    /// Samples per binary frame, at most (default 65,536).
    pub max_frame_samples: usize,
    /// Largest `warmup_samples` a client may ask for (default 1,000,000: 8 MB held).
    pub max_warmup_samples: usize,
    /// Smallest `warmup_samples` (default 1,000).
    pub min_warmup_samples: usize,
    /// Largest `allan_max_m` a client may ask for (default and at most 2^18).
    pub max_allan_m: usize,
    /// Interval of the `stats` messages (default 500 ms).
    pub stats_interval: Duration,
    /// How long a `from_job` lookup may take (default 10 s).
    pub lookup_timeout: Duration,
    /// Memory all open streams together may hold, in bytes (default 1 GiB): each stream
    /// reserves what its settings will allocate (the two running Allan rings, the warm-up,
    /// its frame buffers) at `start`; a start that does not fit is refused with
    /// `server_full` (close 1013, try again later).
    pub memory_budget_bytes: usize,
}

impl Default for StreamConfig {
    fn default() -> Self {
        StreamConfig {
            max_streams: 64,
            idle_timeout: Duration::from_secs(30),
            write_timeout: Duration::from_secs(30),
            max_frame_samples: 65_536,
            max_warmup_samples: 1_000_000,
            min_warmup_samples: 1_000,
            max_allan_m: MAX_ALLAN_M,
            stats_interval: Duration::from_millis(500),
            lookup_timeout: Duration::from_secs(10),
            memory_budget_bytes: 1 << 30,
        }
    }
}

impl StreamConfig {
    /// The WebSocket message cap: four times the largest valid frame (f64), so that a frame a
    /// little over the sample limit still gets a `frame_too_large` message; larger messages
    /// are cut by the WebSocket layer itself (close 1009).
    pub fn max_message_bytes(&self) -> usize {
        self.max_frame_samples.saturating_mul(32).max(1024)
    }
}

/// The `/v1/stream` route, with its own state (mountable into a router of any state).
pub fn router<S: Clone + Send + Sync + 'static>(hub: Arc<StreamHub>) -> Router<S> {
    Router::new()
        .route("/v1/stream", get(upgrade))
        .with_state(hub)
}

/// Disables Nagle's algorithm on an accepted connection (for `ListenerExt::tap_io`). A reply
/// frame is far below the loopback MSS, so with Nagle on, a reply written while the previous
/// one is unacknowledged waits for the peer's (possibly delayed) ACK: tens of milliseconds
/// added to a round trip.
pub fn set_nodelay(tcp: &mut tokio::net::TcpStream) {
    if let Err(e) = tcp.set_nodelay(true) {
        tracing::debug!("could not set TCP_NODELAY: {e}");
    }
}

/// Bytes collected before a write to the socket (tungstenite's default).
const WRITE_BUFFER_BYTES: usize = 128 * 1024;

async fn upgrade(State(hub): State<Arc<StreamHub>>, ws: WebSocketUpgrade) -> Response {
    let cap = hub.config.max_message_bytes();
    // Taken before the upgrade so a full server answers at once, and released when the
    // connection's task ends.
    let permit = hub.admit();
    // tungstenite requires max_write_buffer_size > write_buffer_size; one reply plus the
    // buffer bounds what a connection holds for writing.
    ws.max_message_size(cap)
        .max_frame_size(cap)
        .write_buffer_size(WRITE_BUFFER_BYTES)
        .max_write_buffer_size(WRITE_BUFFER_BYTES + cap.saturating_mul(2))
        .on_upgrade(move |socket| connection(hub, socket, permit))
}

async fn connection(
    hub: Arc<StreamHub>,
    mut socket: WebSocket,
    permit: Option<OwnedSemaphorePermit>,
) {
    let Some(_permit) = permit else {
        hub.metrics.rejected.inc();
        let shutting_down = hub.is_shut_down();
        let (code, why) = if shutting_down {
            (
                ErrorCode::ShuttingDown,
                "the server is shutting down".to_string(),
            )
        } else {
            (
                ErrorCode::ServerFull,
                format!(
                    "the server is serving its limit of {} concurrent streams; retry later",
                    hub.config.max_streams
                ),
            )
        };
        tracing::info!(reason = code.as_str(), "stream refused");
        hub.metrics.count_error(code);
        close_with_error(&hub, &mut socket, ErrorMessage::new(code, why)).await;
        return;
    };
    let id = hub.next_id();
    hub.metrics.open.inc();
    hub.metrics.started.inc();
    tracing::info!(stream = id, "stream opened");
    let mut session = Session::new(hub.clone());
    let end = session.run(&mut socket).await;
    let how = match end {
        End::Stopped => {
            close(&hub, &mut socket, 1000, "stopped").await;
            "stopped".to_string()
        }
        End::Gone => "client closed".to_string(),
        End::Stalled => "client stopped reading".to_string(),
        End::Error(e) => {
            let how = format!("{}: {}", e.code.as_str(), e.message);
            hub.metrics.count_error(e.code);
            close_with_error(&hub, &mut socket, e).await;
            how
        }
    };
    hub.metrics.open.dec();
    tracing::info!(
        stream = id,
        samples_in = session.tally.samples_in,
        samples_out = session.tally.samples_out,
        seconds = session.opened.elapsed().as_secs_f64(),
        "stream closed ({how})"
    );
    let started = session.was_started();
    drop(session);
    if started {
        // A stream's rings and warm-up are freed into malloc's arenas, which keep them.
        tokio::task::spawn_blocking(crate::jobs::trim::release_freed_memory);
    }
}

/// Sends the error message, then the close frame, then waits for the client's close.
async fn close_with_error(hub: &StreamHub, socket: &mut WebSocket, e: ErrorMessage) {
    let text = serde_json::to_string(&ServerMessage::Error(e.clone())).unwrap_or_default();
    let limit = hub.config.write_timeout.min(Duration::from_secs(5));
    if tokio::time::timeout(limit, socket.send(Message::Text(text.into())))
        .await
        .is_ok_and(|r| r.is_ok())
    {
        close(hub, socket, e.close_code, &e.message).await;
    }
}

/// The closing handshake: our close frame, then the client's (data still arriving is
/// discarded), within a few seconds.
async fn close(hub: &StreamHub, socket: &mut WebSocket, code: u16, reason: &str) {
    // A close reason is limited to 123 bytes.
    let mut end = reason.len().min(123);
    while !reason.is_char_boundary(end) {
        end -= 1;
    }
    let frame = CloseFrame {
        code,
        reason: reason[..end].to_string().into(),
    };
    let limit = hub.config.write_timeout.min(Duration::from_secs(5));
    if tokio::time::timeout(limit, socket.send(Message::Close(Some(frame))))
        .await
        .is_ok_and(|r| r.is_ok())
    {
        let _ = tokio::time::timeout(limit, async {
            while let Some(Ok(msg)) = socket.recv().await {
                if matches!(msg, Message::Close(_)) {
                    break;
                }
            }
        })
        .await;
    }
}
