//! `GET /v1/stream`: live drift compensation over a WebSocket.
//!
//! The protocol is in `docs/stream.md` (and the message types in [`crate::stream::protocol`]):
//! a `start` text message, then binary frames of samples in, one binary frame of compensated
//! samples out per frame in (same length, same order), `stats` text messages about every
//! 0.5 s, `stop` for a final `summary`. Bad input gets an `error` message naming the problem
//! and a close code (the table is [`ErrorCode::close_code`]).
//!
//! One task per connection runs a strict read-one-frame, write-one-frame loop: while a reply
//! is being written (a client that does not read), nothing more is read, so TCP pushes back on
//! the client and no buffer grows. The only frames held are the `auto` warm-up frames, at most
//! `warmup_samples + max_frame_samples` samples, with `warmup_samples` capped by
//! [`StreamConfig::max_warmup_samples`]. WebSocket messages are capped at
//! [`StreamConfig::max_message_bytes`]; a frame above the per-stream sample limit (but under
//! that cap) gets a `frame_too_large` error. Per stream, memory is the two running-Allan rings
//! (8.5 MB at the default `allan_max_m = 2^17`), two frame-sized scratch buffers and the
//! warm-up buffer while warming up.
//!
//! Limits: [`StreamConfig::max_streams`] streams at once (the next is closed with 1013 "try
//! again later" after a `server_full` error); [`StreamConfig::idle_timeout`] without a
//! message from the client closes the stream (`idle_timeout`, 1008);
//! [`StreamConfig::write_timeout`] for a reply to be taken by the client, after which the
//! connection is dropped. Authentication is the REST API's (the router's bearer-token
//! middleware sees the upgrade request). When the server shuts down every stream gets a
//! `shutting_down` error and close 1001 "going away".
//!
//! `{"model": {"from_job": "<id>"}}` takes the model a finished job selected
//! ([`StoreJobModels`], [`model_from_report`]).
//!
//! Metrics ([`StreamHub::render_metrics`], Prometheus text): streams open, started, rejected,
//! errors by code, and per open stream its samples and frames in and out, samples held,
//! processing time and age.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::Router;
use axum::extract::State;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use axum::routing::get;
use tokio::sync::{OwnedSemaphorePermit, Semaphore, watch};
use tokio::time::Instant;

use uuid::Uuid;

use crate::analysis::ArmaModel;
use crate::analysis::pipeline::CompensatedOutput;
use crate::analysis::state_space::MeasurementNoise;
use crate::store::{JobStatus, Store};
use crate::stream::StreamError;
use crate::stream::corrector::{Codec, Corrector, CorrectorSettings, state_space};
use crate::stream::protocol::{
    ClientMessage, DEFAULT_WARMUP_SAMPLES, ErrorCode, ErrorMessage, ModelSource, ModelSpec,
    ReadyMessage, ServerMessage, StartMessage, StreamStats, SummaryMessage,
};
use crate::stream::running_allan::{DEFAULT_MAX_M, MAX_M_LIMIT};
use crate::stream::warmup::{Identified, Warmup, identify};

use super::Shutdown;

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
    /// Largest `allan_max_m` a client may ask for (default 2^20).
    pub max_allan_m: usize,
    /// Interval of the `stats` messages (default 500 ms).
    pub stats_interval: Duration,
    /// How long a `from_job` lookup may take (default 10 s).
    pub lookup_timeout: Duration,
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
            max_allan_m: MAX_M_LIMIT,
            stats_interval: Duration::from_millis(500),
            lookup_timeout: Duration::from_secs(10),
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

/// The future of a [`JobModels`] lookup.
pub type JobModelFuture<'a> = Pin<Box<dyn Future<Output = Result<ArmaModel, String>> + Send + 'a>>;

/// Where `{"model": {"from_job": id}}` finds a finished job's selected model.
pub trait JobModels: Send + Sync {
    /// The model selected by the finished job `job_id`, or, as `Err`, why there is none (the
    /// text is shown to the client).
    fn selected_model<'a>(&'a self, job_id: &'a str) -> JobModelFuture<'a>;
}

/// [`JobModels`] over the service's store: a finished (`done`) job's report, its selected
/// model.
pub struct StoreJobModels {
    store: Arc<dyn Store>,
}

impl StoreJobModels {
    /// Looks models up in `store`.
    pub fn new(store: Arc<dyn Store>) -> StoreJobModels {
        StoreJobModels { store }
    }
}

impl JobModels for StoreJobModels {
    fn selected_model<'a>(&'a self, job_id: &'a str) -> JobModelFuture<'a> {
        Box::pin(async move {
            let id = Uuid::parse_str(job_id.trim())
                .map_err(|_| "is not a job id (a UUID)".to_string())?;
            let job = self
                .store
                .get_job(id)
                .await
                .map_err(|e| format!("the store failed: {e}"))?
                .ok_or_else(|| "no such job".to_string())?;
            if job.status != JobStatus::Done {
                return Err(format!("the job is {}, not done", job.status.as_str()));
            }
            let report = self
                .store
                .get_job_result(id)
                .await
                .map_err(|e| format!("the store failed: {e}"))?
                .ok_or_else(|| "the job has no report".to_string())?;
            let v: serde_json::Value = serde_json::from_str(&report)
                .map_err(|e| format!("the job's report is not JSON: {e}"))?;
            model_from_report(&v)
        })
    }
}

/// The selected model of a pipeline report: `identification.selected` names one of
/// `identification.candidates` (`phi`, `theta`, `sigma2_nm2`), the layout of
/// `analysis::selection::Identification`.
pub fn model_from_report(report: &serde_json::Value) -> Result<ArmaModel, String> {
    let id = &report["identification"];
    let selected = id["selected"]
        .as_str()
        .ok_or_else(|| "the job's report names no selected model".to_string())?;
    let candidate = id["candidates"]
        .as_array()
        .and_then(|cs| cs.iter().find(|c| c["name"].as_str() == Some(selected)))
        .ok_or_else(|| format!("the job's report has no parameters for {selected}"))?;
    let coefficients = |key: &str| -> Result<Vec<f64>, String> {
        match &candidate[key] {
            serde_json::Value::Null => Ok(Vec::new()),
            v => serde_json::from_value(v.clone())
                .map_err(|e| format!("{selected}: {key} is not a list of numbers: {e}")),
        }
    };
    let sigma2 = candidate["sigma2_nm2"]
        .as_f64()
        .ok_or_else(|| format!("{selected}: no sigma2_nm2"))?;
    Ok(ArmaModel {
        phi: coefficients("phi")?,
        theta: coefficients("theta")?,
        sigma2,
    })
}

/// Counters of one open stream, shared by its task and `/metrics`.
#[derive(Debug)]
struct StreamCounters {
    /// When the stream opened.
    opened: Instant,
    samples_in: AtomicU64,
    samples_out: AtomicU64,
    frames_in: AtomicU64,
    frames_out: AtomicU64,
    /// Samples received and not yet answered (warm-up).
    samples_held: AtomicU64,
    /// Time spent decoding, filtering and encoding, ns.
    processing_ns: AtomicU64,
}

impl StreamCounters {
    fn new() -> Self {
        StreamCounters {
            opened: Instant::now(),
            samples_in: AtomicU64::new(0),
            samples_out: AtomicU64::new(0),
            frames_in: AtomicU64::new(0),
            frames_out: AtomicU64::new(0),
            samples_held: AtomicU64::new(0),
            processing_ns: AtomicU64::new(0),
        }
    }

    fn get(v: &AtomicU64) -> u64 {
        v.load(Ordering::Relaxed)
    }

    fn add(v: &AtomicU64, n: u64) {
        v.fetch_add(n, Ordering::Relaxed);
    }
}

/// Server-wide stream metrics.
#[derive(Debug, Default)]
struct StreamMetrics {
    /// The open streams by id.
    open: Mutex<BTreeMap<u64, Arc<StreamCounters>>>,
    started: AtomicU64,
    rejected: AtomicU64,
    errors: [AtomicU64; ErrorCode::ALL.len()],
    /// Samples answered by streams that have closed (open ones are added at render time).
    closed_samples_out: AtomicU64,
}

/// The live streams of one server: limits, the concurrency permits, metrics and the
/// shutdown signal. Build one with [`StreamHub::new`], mount [`router`], and call
/// [`StreamHub::shutdown`] when the server stops.
pub struct StreamHub {
    /// Limits and timings.
    config: StreamConfig,
    /// One permit per stream that may be open.
    slots: Arc<Semaphore>,
    /// Finished jobs' models, for `from_job`.
    jobs: Option<Arc<dyn JobModels>>,
    /// Counters for `/metrics`.
    metrics: StreamMetrics,
    /// Flipped once when the server stops.
    shutdown: watch::Sender<bool>,
    /// Stream ids, for logs and metric labels.
    next_id: AtomicU64,
}

impl std::fmt::Debug for StreamHub {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StreamHub")
            .field("config", &self.config)
            .field("open", &self.active_streams())
            .finish_non_exhaustive()
    }
}

impl StreamHub {
    /// A hub with these limits; `jobs` resolves `from_job` models (without it, `from_job`
    /// is refused).
    pub fn new(config: StreamConfig, jobs: Option<Arc<dyn JobModels>>) -> Arc<StreamHub> {
        Arc::new(StreamHub {
            slots: Arc::new(Semaphore::new(config.max_streams)),
            config,
            jobs,
            metrics: StreamMetrics::default(),
            shutdown: watch::channel(false).0,
            next_id: AtomicU64::new(1),
        })
    }

    /// The limits in force.
    pub fn config(&self) -> &StreamConfig {
        &self.config
    }

    /// Closes every open stream (error `shutting_down`, close 1001) and refuses new ones.
    pub fn shutdown(&self) {
        self.shutdown.send_replace(true);
    }

    /// Calls [`StreamHub::shutdown`] when the server's `signal` fires (spawns a task; call
    /// from within the runtime).
    pub fn close_on(self: &Arc<Self>, signal: Shutdown) {
        let hub = self.clone();
        tokio::spawn(async move {
            signal.wait().await;
            hub.shutdown();
        });
    }

    /// Number of streams open now.
    pub fn active_streams(&self) -> usize {
        self.metrics.open.lock().map(|m| m.len()).unwrap_or(0)
    }

    /// Appends the stream metrics in the Prometheus text format to `out`.
    pub fn render_metrics(&self, out: &mut String) {
        let m = &self.metrics;
        let open: Vec<(u64, Arc<StreamCounters>)> = m
            .open
            .lock()
            .map(|o| o.iter().map(|(k, v)| (*k, v.clone())).collect())
            .unwrap_or_default();
        let g = StreamCounters::get;
        let mut line = |name: &str, kind: &str, help: &str, rows: &[(String, f64)]| {
            let _ = writeln!(out, "# HELP {name} {help}");
            let _ = writeln!(out, "# TYPE {name} {kind}");
            for (labels, v) in rows {
                let _ = writeln!(out, "{name}{labels} {v}");
            }
        };
        line(
            "driftlab_streams_open",
            "gauge",
            "Live streams open now.",
            &[(String::new(), open.len() as f64)],
        );
        line(
            "driftlab_streams_max",
            "gauge",
            "Live streams allowed at once.",
            &[(String::new(), self.config.max_streams as f64)],
        );
        line(
            "driftlab_streams_started_total",
            "counter",
            "Live streams accepted.",
            &[(String::new(), g(&m.started) as f64)],
        );
        line(
            "driftlab_streams_rejected_total",
            "counter",
            "Live streams refused because the server was full.",
            &[(String::new(), g(&m.rejected) as f64)],
        );
        let errors: Vec<(String, f64)> = ErrorCode::ALL
            .iter()
            .zip(&m.errors)
            .map(|(c, n)| (format!("{{code=\"{}\"}}", c.as_str()), g(n) as f64))
            .collect();
        line(
            "driftlab_stream_errors_total",
            "counter",
            "Live streams closed with an error, by error code.",
            &errors,
        );
        let total_out =
            g(&m.closed_samples_out) + open.iter().map(|(_, c)| g(&c.samples_out)).sum::<u64>();
        line(
            "driftlab_stream_samples_compensated_total",
            "counter",
            "Samples compensated and sent back, all streams.",
            &[(String::new(), total_out as f64)],
        );
        let per = |f: &dyn Fn(&StreamCounters) -> f64| -> Vec<(String, f64)> {
            open.iter()
                .map(|(id, c)| (format!("{{stream=\"{id}\"}}"), f(c)))
                .collect()
        };
        line(
            "driftlab_stream_samples_in_total",
            "counter",
            "Samples received by an open stream.",
            &per(&|c| g(&c.samples_in) as f64),
        );
        line(
            "driftlab_stream_samples_out_total",
            "counter",
            "Compensated samples sent by an open stream.",
            &per(&|c| g(&c.samples_out) as f64),
        );
        line(
            "driftlab_stream_frames_in_total",
            "counter",
            "Binary frames received by an open stream.",
            &per(&|c| g(&c.frames_in) as f64),
        );
        line(
            "driftlab_stream_frames_out_total",
            "counter",
            "Binary frames sent by an open stream.",
            &per(&|c| g(&c.frames_out) as f64),
        );
        line(
            "driftlab_stream_samples_held",
            "gauge",
            "Warm-up samples received and not yet answered.",
            &per(&|c| g(&c.samples_held) as f64),
        );
        line(
            "driftlab_stream_processing_seconds_total",
            "counter",
            "Time spent decoding, filtering and encoding frames.",
            &per(&|c| g(&c.processing_ns) as f64 * 1e-9),
        );
        line(
            "driftlab_stream_age_seconds",
            "gauge",
            "Time since the stream opened.",
            &per(&|c| c.opened.elapsed().as_secs_f64()),
        );
    }

    fn count_error(&self, code: ErrorCode) {
        if let Some(i) = ErrorCode::ALL.iter().position(|&c| c == code) {
            self.metrics.errors[i].fetch_add(1, Ordering::Relaxed);
        }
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
    let permit = if *hub.shutdown.borrow() {
        None
    } else {
        hub.slots.clone().try_acquire_owned().ok()
    };
    // tungstenite requires max_write_buffer_size > write_buffer_size; one reply plus the
    // buffer bounds what a connection holds for writing.
    ws.max_message_size(cap)
        .max_frame_size(cap)
        .write_buffer_size(WRITE_BUFFER_BYTES)
        .max_write_buffer_size(WRITE_BUFFER_BYTES + cap.saturating_mul(2))
        .on_upgrade(move |socket| connection(hub, socket, permit))
}

/// How a stream ended.
enum End {
    /// The client sent `stop`; the summary went out.
    Stopped,
    /// The client closed or the connection broke.
    Gone,
    /// An error to report to the client before closing.
    Error(ErrorMessage),
    /// The client stopped taking replies; the connection is dropped without a message.
    Stalled,
}

fn error(code: ErrorCode, message: impl Into<String>) -> End {
    End::Error(ErrorMessage::new(code, message))
}

async fn connection(
    hub: Arc<StreamHub>,
    mut socket: WebSocket,
    permit: Option<OwnedSemaphorePermit>,
) {
    let Some(_permit) = permit else {
        hub.metrics.rejected.fetch_add(1, Ordering::Relaxed);
        let shutting_down = *hub.shutdown.borrow();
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
        hub.count_error(code);
        close_with_error(&hub, &mut socket, ErrorMessage::new(code, why)).await;
        return;
    };
    let id = hub.next_id.fetch_add(1, Ordering::Relaxed);
    let counters = Arc::new(StreamCounters::new());
    if let Ok(mut open) = hub.metrics.open.lock() {
        open.insert(id, counters.clone());
    }
    hub.metrics.started.fetch_add(1, Ordering::Relaxed);
    tracing::info!(stream = id, "stream opened");
    let mut session = Session::new(hub.clone(), counters.clone());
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
            hub.count_error(e.code);
            close_with_error(&hub, &mut socket, e).await;
            how
        }
    };
    if let Ok(mut open) = hub.metrics.open.lock() {
        open.remove(&id);
    }
    hub.metrics.closed_samples_out.fetch_add(
        StreamCounters::get(&counters.samples_out),
        Ordering::Relaxed,
    );
    tracing::info!(
        stream = id,
        samples_in = StreamCounters::get(&counters.samples_in),
        samples_out = StreamCounters::get(&counters.samples_out),
        seconds = counters.opened.elapsed().as_secs_f64(),
        "stream closed ({how})"
    );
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

/// The filter of a stream once its model is known.
struct Running {
    corrector: Corrector,
    model: ArmaModel,
}

/// Where a stream is in the protocol.
enum Phase {
    /// Waiting for `start`.
    AwaitStart,
    /// `auto`: holding frames until the warm-up is complete.
    Warmup {
        warmup: Warmup,
        start: Box<StartMessage>,
    },
    /// Filtering.
    Running(Box<Running>),
}

/// One connection's protocol state.
struct Session {
    hub: Arc<StreamHub>,
    counters: Arc<StreamCounters>,
    phase: Phase,
    /// The frame codec (set by `start`).
    codec: Option<Codec>,
    /// When `start` arrived.
    started: Option<Instant>,
    /// Scratch: the decoded frame, nm.
    decoded: Vec<f64>,
    /// Scratch: the compensated frame, nm.
    compensated: Vec<f64>,
}

impl Session {
    fn new(hub: Arc<StreamHub>, counters: Arc<StreamCounters>) -> Self {
        Session {
            hub,
            counters,
            phase: Phase::AwaitStart,
            codec: None,
            started: None,
            decoded: Vec::new(),
            compensated: Vec::new(),
        }
    }

    async fn run(&mut self, socket: &mut WebSocket) -> End {
        let hub = self.hub.clone();
        let mut shutdown = hub.shutdown.subscribe();
        let idle = hub.config.idle_timeout;
        let mut deadline = Instant::now() + idle;
        let mut tick = tokio::time::interval(hub.config.stats_interval);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                biased;
                _ = stopped(&mut shutdown) => {
                    return error(ErrorCode::ShuttingDown, "the server is shutting down");
                }
                _ = tokio::time::sleep_until(deadline) => {
                    return error(
                        ErrorCode::IdleTimeout,
                        format!("no message for {} s", idle.as_secs_f64()),
                    );
                }
                _ = tick.tick(), if self.started.is_some() => {
                    let stats = ServerMessage::Stats(self.stats());
                    if let Err(end) = self.send_json(socket, &stats).await {
                        return end;
                    }
                }
                msg = socket.recv() => {
                    let step = match msg {
                        None | Some(Ok(Message::Close(_))) => Err(End::Gone),
                        Some(Err(e)) => Err(self.classify_read_error(e)),
                        Some(Ok(Message::Binary(frame))) => self.on_frame(socket, &frame).await,
                        Some(Ok(Message::Text(text))) => self.on_text(socket, text.as_str()).await,
                        Some(Ok(Message::Ping(_) | Message::Pong(_))) => Ok(()),
                    };
                    if let Err(end) = step {
                        return end;
                    }
                    // Counted from the end of the handling, so a long identification or a
                    // slow write is not taken for client silence.
                    deadline = Instant::now() + idle;
                }
            }
        }
    }

    fn classify_read_error(&self, e: axum::Error) -> End {
        let text = e.to_string();
        // tungstenite reports an over-long message as a capacity error.
        if text.contains("too long") || text.contains("Space limit") || text.contains("apacity") {
            error(
                ErrorCode::FrameTooLarge,
                format!(
                    "message exceeds the WebSocket limit of {} bytes (frames may hold at most \
                     {} samples)",
                    self.hub.config.max_message_bytes(),
                    self.hub.config.max_frame_samples
                ),
            )
        } else {
            End::Gone
        }
    }

    async fn on_text(&mut self, socket: &mut WebSocket, text: &str) -> Result<(), End> {
        let parsed = serde_json::from_str::<ClientMessage>(text);
        match (&self.phase, parsed) {
            (Phase::AwaitStart, Ok(ClientMessage::Start(start))) => self.start(socket, start).await,
            (Phase::AwaitStart, Ok(ClientMessage::Stop)) => Err(error(
                ErrorCode::BadStart,
                "expected a start message first, got stop",
            )),
            (Phase::AwaitStart, Err(e)) => Err(error(
                ErrorCode::BadStart,
                format!("invalid start message: {e}"),
            )),
            (_, Ok(ClientMessage::Stop)) => self.stop(socket).await,
            (_, Ok(ClientMessage::Start(_))) => Err(error(
                ErrorCode::WrongFrameType,
                "the stream has already started; a second start message is not allowed",
            )),
            (_, Err(_)) => Err(error(
                ErrorCode::WrongFrameType,
                "after start, send samples in binary frames (or {\"type\":\"stop\"} as text)",
            )),
        }
    }

    async fn start(&mut self, socket: &mut WebSocket, start: StartMessage) -> Result<(), End> {
        let cfg = &self.hub.config;
        let bad = |e: &dyn std::fmt::Display| {
            error(ErrorCode::BadStart, format!("invalid start message: {e}"))
        };
        if !(start.rate_hz.is_finite() && start.rate_hz > 0.0) {
            return Err(bad(&format!(
                "rate_hz must be finite and > 0, got {}",
                start.rate_hz
            )));
        }
        let codec = Codec::new(
            start.sample_format,
            start.unit,
            start.scale_nm_per_v,
            cfg.max_frame_samples,
        )
        .map_err(|e| bad(&e))?;
        let allan_max_m = start.allan_max_m.unwrap_or(DEFAULT_MAX_M);
        if !allan_max_m.is_power_of_two() || allan_max_m > cfg.max_allan_m {
            return Err(bad(&format!(
                "allan_max_m must be a power of two <= {}, got {allan_max_m}",
                cfg.max_allan_m
            )));
        }
        if let Some(o) = start.offset_nm
            && !o.is_finite()
        {
            return Err(bad(&format!("offset_nm must be finite, got {o}")));
        }
        if start.restore_offset && start.kalman.output == CompensatedOutput::Residual {
            return Err(bad(
                &"restore_offset applies to the estimate output only; a residual carries no offset",
            ));
        }
        let q = start.kalman.q_scale;
        if !(q.is_finite() && q > 0.0) {
            return Err(bad(&format!(
                "kalman.q_scale must be finite and > 0, got {q}"
            )));
        }
        self.codec = Some(codec);
        self.started = Some(Instant::now());
        let (model, source, job_id) = match &start.model {
            ModelSpec::Auto => {
                let n = start.warmup_samples.unwrap_or(DEFAULT_WARMUP_SAMPLES);
                if n < cfg.min_warmup_samples || n > cfg.max_warmup_samples {
                    return Err(bad(&format!(
                        "warmup_samples must be between {} and {}, got {n}",
                        cfg.min_warmup_samples, cfg.max_warmup_samples
                    )));
                }
                // Check the settings now rather than after the warm-up.
                if let MeasurementNoise::Value(r) = start.kalman.measurement_noise
                    && !(r.is_finite() && r >= 0.0)
                {
                    return Err(bad(&format!(
                        "measurement_noise value must be >= 0, got {r}"
                    )));
                }
                let warmup = Warmup::new(n, cfg.max_frame_samples).map_err(|e| bad(&e))?;
                self.phase = Phase::Warmup {
                    warmup,
                    start: Box::new(start),
                };
                return Ok(());
            }
            ModelSpec::Explicit(m) => (m.clone(), ModelSource::Explicit, None),
            ModelSpec::FromJob(id) => {
                let model = self.job_model(id).await?;
                (model, ModelSource::FromJob, Some(id.clone()))
            }
        };
        if start.warmup_samples.is_some() {
            return Err(bad(&"warmup_samples applies only to \"model\": \"auto\""));
        }
        let r = match start.kalman.measurement_noise {
            MeasurementNoise::Estimated => {
                return Err(bad(
                    &"measurement_noise \"estimated\" needs the warm-up samples: \
                     use \"model\": \"auto\" or give {\"value\": <nm^2>}",
                ));
            }
            other => other.resolve(&[], &model).map_err(|e| bad(&e))?,
        };
        let ss = state_space(&model, &start.kalman, r).map_err(|e| bad(&e))?;
        let settings = CorrectorSettings {
            rate_hz: start.rate_hz,
            offset_nm: start.offset_nm.unwrap_or(0.0),
            restore_offset: start.restore_offset,
            output: start.kalman.output,
            allan_max_m,
        };
        let corrector =
            Corrector::new(&ss, &start.kalman.kalman_options(), settings).map_err(|e| bad(&e))?;
        let ready = ReadyMessage {
            model_name: model.name(),
            model: model.clone(),
            model_source: source,
            job_id,
            form: start.kalman.form,
            q_scale: start.kalman.q_scale,
            measurement_variance_nm2: r,
            offset_nm: settings.offset_nm,
            restore_offset: settings.restore_offset,
            output: settings.output,
            warmup_stationary: None,
            warmup_samples: 0,
            warmup_frames: 0,
            candidates: Vec::new(),
        };
        self.phase = Phase::Running(Box::new(Running { corrector, model }));
        self.send_json(socket, &ServerMessage::Ready(ready)).await
    }

    async fn job_model(&self, id: &str) -> Result<ArmaModel, End> {
        let Some(jobs) = self.hub.jobs.clone() else {
            return Err(error(
                ErrorCode::UnknownJob,
                "this server has no job store; from_job is not available",
            ));
        };
        match tokio::time::timeout(self.hub.config.lookup_timeout, jobs.selected_model(id)).await {
            Ok(Ok(model)) => Ok(model),
            Ok(Err(why)) => Err(error(ErrorCode::UnknownJob, format!("job {id}: {why}"))),
            Err(_) => Err(error(
                ErrorCode::Internal,
                format!("looking up job {id} timed out"),
            )),
        }
    }

    async fn on_frame(&mut self, socket: &mut WebSocket, frame: &[u8]) -> Result<(), End> {
        let Some(codec) = self.codec else {
            return Err(error(
                ErrorCode::NotStarted,
                "a binary frame arrived before the start message; send \
                 {\"type\":\"start\", ...} as text first",
            ));
        };
        let t0 = Instant::now();
        codec
            .decode(frame, &mut self.decoded)
            .map_err(frame_error)?;
        let n = self.decoded.len() as u64;
        StreamCounters::add(&self.counters.samples_in, n);
        StreamCounters::add(&self.counters.frames_in, 1);
        match &mut self.phase {
            Phase::AwaitStart => Err(End::Gone),
            Phase::Warmup { warmup, .. } => {
                let complete = warmup.hold(&self.decoded);
                StreamCounters::add(&self.counters.samples_held, n);
                self.add_processing(t0);
                if complete {
                    self.finish_warmup(socket).await?;
                }
                Ok(())
            }
            Phase::Running(run) => {
                run.corrector
                    .process_into(&self.decoded, &mut self.compensated)
                    .map_err(|e| error(ErrorCode::Internal, e.to_string()))?;
                let mut bytes = Vec::new();
                codec.encode(&self.compensated, &mut bytes);
                self.add_processing(t0);
                self.send_frame(socket, bytes, n).await
            }
        }
    }

    fn add_processing(&self, t0: Instant) {
        StreamCounters::add(&self.counters.processing_ns, t0.elapsed().as_nanos() as u64);
    }

    /// Identifies the model on the warm-up samples (off the async runtime), sends `ready`,
    /// then the replies to every held frame in order.
    async fn finish_warmup(&mut self, socket: &mut WebSocket) -> Result<(), End> {
        let Phase::Warmup { warmup, start } = std::mem::replace(&mut self.phase, Phase::AwaitStart)
        else {
            return Ok(());
        };
        let rate = start.rate_hz;
        let settings = start.kalman;
        // Dropped (the stream ended) before the identification finished: the pipeline stops.
        let cancel = CancelOnDrop(Arc::new(AtomicBool::new(false)));
        let flag = cancel.0.clone();
        let job = tokio::task::spawn_blocking(move || {
            let found = identify(warmup.identification_samples(), rate, &settings, &flag);
            (warmup, found)
        });
        let mut shutdown = self.hub.shutdown.subscribe();
        let (warmup, found) = tokio::select! {
            joined = job => joined.map_err(|e| error(ErrorCode::Internal, format!("identification task failed: {e}")))?,
            _ = stopped(&mut shutdown) => {
                return Err(error(ErrorCode::ShuttingDown, "the server is shutting down"));
            }
        };
        let Identified {
            model,
            state_space: ss,
            measurement_variance_nm2: r,
            mean_nm,
            stationary,
            candidates,
        } = found.map_err(|e| {
            error(
                ErrorCode::IdentificationFailed,
                format!(
                    "could not identify a model on the {} warm-up samples: {e}",
                    warmup.identification_samples().len()
                ),
            )
        })?;
        let settings = CorrectorSettings {
            rate_hz: start.rate_hz,
            offset_nm: start.offset_nm.unwrap_or(mean_nm),
            restore_offset: start.restore_offset,
            output: start.kalman.output,
            allan_max_m: start.allan_max_m.unwrap_or(DEFAULT_MAX_M),
        };
        let corrector = Corrector::new(&ss, &start.kalman.kalman_options(), settings)
            .map_err(|e| error(ErrorCode::IdentificationFailed, e.to_string()))?;
        let ready = ReadyMessage {
            model_name: model.name(),
            model: model.clone(),
            model_source: ModelSource::Auto,
            job_id: None,
            form: start.kalman.form,
            q_scale: start.kalman.q_scale,
            measurement_variance_nm2: r,
            offset_nm: settings.offset_nm,
            restore_offset: settings.restore_offset,
            output: settings.output,
            warmup_stationary: Some(stationary),
            warmup_samples: warmup.identification_samples().len(),
            warmup_frames: warmup.held_frames(),
            candidates,
        };
        self.phase = Phase::Running(Box::new(Running { corrector, model }));
        self.send_json(socket, &ServerMessage::Ready(ready)).await?;
        let Some(codec) = self.codec else {
            return Ok(());
        };
        for frame in warmup.frames() {
            let Phase::Running(run) = &mut self.phase else {
                break;
            };
            let t0 = Instant::now();
            run.corrector
                .process_into(frame, &mut self.compensated)
                .map_err(|e| error(ErrorCode::Internal, e.to_string()))?;
            let mut bytes = Vec::new();
            codec.encode(&self.compensated, &mut bytes);
            self.add_processing(t0);
            let n = frame.len() as u64;
            self.counters.samples_held.fetch_sub(n, Ordering::Relaxed);
            self.send_frame(socket, bytes, n).await?;
        }
        Ok(())
    }

    async fn stop(&mut self, socket: &mut WebSocket) -> Result<(), End> {
        if let Phase::Warmup { warmup, .. } = &self.phase
            && warmup.held_samples() > 0
        {
            // Stopped early: identify on what arrived, so no frame goes unanswered.
            self.finish_warmup(socket).await?;
        }
        let (model, converged_at) = match &self.phase {
            Phase::Running(run) => (Some(run.model.clone()), run.corrector.converged_at()),
            _ => (None, None),
        };
        let summary = SummaryMessage {
            stats: self.stats(),
            model,
            converged_at,
        };
        self.send_json(socket, &ServerMessage::Summary(summary))
            .await?;
        Err(End::Stopped)
    }

    fn stats(&self) -> StreamStats {
        let c = &self.counters;
        let g = StreamCounters::get;
        let (variance_in_nm2, variance_out_nm2, allan) = match &self.phase {
            Phase::Running(run) => (
                run.corrector.variance_in_nm2(),
                run.corrector.variance_out_nm2(),
                run.corrector.allan(),
            ),
            _ => (None, None, Vec::new()),
        };
        StreamStats {
            samples_in: g(&c.samples_in),
            samples_out: g(&c.samples_out),
            frames_in: g(&c.frames_in),
            frames_out: g(&c.frames_out),
            samples_held: g(&c.samples_held),
            elapsed_s: self.started.map_or(0.0, |t| t.elapsed().as_secs_f64()),
            variance_in_nm2,
            variance_out_nm2,
            allan,
        }
    }

    async fn send_json(&self, socket: &mut WebSocket, msg: &ServerMessage) -> Result<(), End> {
        let text = serde_json::to_string(msg)
            .map_err(|e| error(ErrorCode::Internal, format!("encoding a message: {e}")))?;
        self.send(socket, Message::Text(text.into())).await
    }

    async fn send_frame(&self, socket: &mut WebSocket, bytes: Vec<u8>, n: u64) -> Result<(), End> {
        self.send(socket, Message::Binary(bytes.into())).await?;
        StreamCounters::add(&self.counters.samples_out, n);
        StreamCounters::add(&self.counters.frames_out, 1);
        Ok(())
    }

    /// Sends one message; waits (back-pressure) at most the write timeout.
    async fn send(&self, socket: &mut WebSocket, msg: Message) -> Result<(), End> {
        match tokio::time::timeout(self.hub.config.write_timeout, socket.send(msg)).await {
            Ok(Ok(())) => Ok(()),
            Ok(Err(_)) => Err(End::Gone),
            Err(_) => Err(End::Stalled),
        }
    }
}

/// Sets its flag when dropped: tells a warm-up identification that nobody waits for it.
struct CancelOnDrop(Arc<AtomicBool>);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// Resolves once the hub's shutdown flag is set.
async fn stopped(rx: &mut watch::Receiver<bool>) {
    // The guard `wait_for` returns is not Send; drop it here.
    let _ = rx.wait_for(|stop| *stop).await.map(|_| ());
}

fn frame_error(e: StreamError) -> End {
    let code = match e {
        StreamError::BadFrameLength { .. } => ErrorCode::BadFrameLength,
        StreamError::FrameTooLarge { .. } => ErrorCode::FrameTooLarge,
        StreamError::NonFinite { .. } => ErrorCode::NonFiniteSample,
        _ => ErrorCode::Internal,
    };
    error(code, e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_selected_candidate_of_a_report_is_the_model() {
        let report = serde_json::json!({
            "identification": {
                "selected": "ARMA(2,1)",
                "candidates": [
                    {"name": "AR(1)", "phi": [0.8], "theta": [], "sigma2_nm2": 70.0},
                    {"name": "ARMA(2,1)", "phi": [0.7358, 0.01263], "theta": [0.1592],
                     "sigma2_nm2": 66.5}
                ]
            }
        });
        let m = model_from_report(&report).expect("model");
        assert_eq!(m.phi, vec![0.7358, 0.01263]);
        assert_eq!(m.theta, vec![0.1592]);
        assert_eq!(m.sigma2, 66.5);
        let none = serde_json::json!({"trace": {}});
        assert!(
            model_from_report(&none)
                .unwrap_err()
                .contains("no selected model")
        );
        let missing =
            serde_json::json!({"identification": {"selected": "AR(3)", "candidates": []}});
        assert!(model_from_report(&missing).unwrap_err().contains("AR(3)"));
    }
}
