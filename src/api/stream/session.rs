//! One live stream's protocol ([`Session`]): `start` (an explicit model, a finished job's, or
//! `auto` with a warm-up identification), then one compensated frame out per frame in, `stats`
//! at the configured interval, `stop` for the summary; any error ends the stream with an
//! `error` message (see `docs/stream.md`).
//!
//! Contract: a strict read-one-frame, write-one-frame loop, so a client that does not read is
//! back-pressured by TCP; the only frames held are the `auto` warm-up frames. The identification
//! runs off the async runtime and stops when the stream ends.
//!
//! With `"channels": N` every frame must hold whole sample groups; each channel has its own
//! corrector (one model for all when it is given or from a job, or each channel's own from
//! the `auto` warm-up). `"kalman": {"method": "drift"}` runs the structural drift model's
//! online filter, its model from a drift-method job or fitted on the warm-up.
//!
//! Costs: per frame, a decode, the filter and the running Allan update over its samples (per
//! channel), an encode; memory is the correctors, two frame-sized scratch buffers (four with
//! several channels) and the warm-up buffer while warming up.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use axum::extract::ws::{Message, WebSocket};
use tokio::sync::{OwnedSemaphorePermit, watch};
use tokio::time::Instant;

use super::hub::StreamHub;
use super::metrics::Tally;
use crate::analysis::ArmaModel;
use crate::analysis::drift::{Fit, StructuralStateSpace};
use crate::analysis::pipeline::{CompensatedOutput, CompensationMethod};
use crate::analysis::state_space::MeasurementNoise;
use crate::stream::StreamError;
use crate::stream::channels::{ChannelSet, channel, check_groups};
use crate::stream::corrector::{Codec, Corrector, CorrectorSettings, state_space};
use crate::stream::protocol::{
    CandidateSummary, ChannelModel, ChannelStats, ClientMessage, DEFAULT_WARMUP_SAMPLES,
    DriftModelInfo, ErrorCode, ErrorMessage, MAX_ALLAN_M, ModelSource, ModelSpec, ReadyMessage,
    ServerMessage, StartLimits, StartMessage, StreamStats, SummaryMessage,
};
use crate::stream::running_allan::{DEFAULT_MAX_M, RunningAllan};
use crate::stream::warmup::{DriftIdentified, Identified, Warmup, identify, identify_drift};

/// How a stream ended.
pub(super) enum End {
    /// The client sent `stop`; the summary went out.
    Stopped,
    /// The client closed or the connection broke.
    Gone,
    /// An error to report to the client before closing.
    Error(ErrorMessage),
    /// The client stopped taking replies; the connection is dropped without a message.
    Stalled,
}

pub(super) fn error(code: ErrorCode, message: impl Into<String>) -> End {
    End::Error(ErrorMessage::new(code, message))
}

/// The filters of a stream once its models are known: one per channel.
pub(super) struct Running {
    channels: ChannelSet,
    /// Each channel's model, in channel order.
    models: Vec<ChannelModel>,
    /// Whether `start` named `channels` (then `ready`, `stats` and `summary` list them).
    multi: bool,
}

impl Running {
    fn new(
        correctors: Vec<Corrector>,
        models: Vec<ChannelModel>,
        multi: bool,
    ) -> Result<Running, StreamError> {
        Ok(Running {
            channels: ChannelSet::new(correctors)?,
            models,
            multi,
        })
    }

    /// The `ready` message: channel 0's model at the top, every channel's with `channels`.
    fn ready(
        &self,
        start: &StartMessage,
        source: ModelSource,
        job_id: Option<String>,
        warmup_samples: usize,
        warmup_frames: usize,
    ) -> ReadyMessage {
        let m = &self.models[0];
        ReadyMessage {
            model: m.model.clone(),
            model_name: m.model_name.clone(),
            model_source: source,
            job_id,
            form: start.kalman.form,
            q_scale: start.kalman.q_scale,
            measurement_variance_nm2: m.measurement_variance_nm2,
            offset_nm: m.offset_nm,
            restore_offset: start.restore_offset,
            output: start.kalman.output,
            warmup_stationary: m.warmup_stationary,
            warmup_samples,
            warmup_frames,
            candidates: m.candidates.clone(),
            method: start.kalman.method,
            drift: m.drift.clone(),
            channels: self.multi.then(|| self.models.clone()),
        }
    }

    /// Every channel's running statistics.
    fn channel_stats(&self) -> Vec<ChannelStats> {
        self.channels
            .correctors()
            .iter()
            .enumerate()
            .map(|(c, k)| {
                let drift = k.drift_nm();
                ChannelStats {
                    channel: c,
                    variance_in_nm2: k.variance_in_nm2(),
                    variance_out_nm2: k.variance_out_nm2(),
                    allan: k.allan(),
                    drift_nm: drift.map(|d| d.0),
                    drift_sd_nm: drift.map(|d| d.1),
                }
            })
            .collect()
    }

    /// The `summary` message with `stats`.
    fn summary(&self, stats: StreamStats) -> SummaryMessage {
        let correctors = self.channels.correctors();
        SummaryMessage {
            stats,
            model: Some(self.models[0].model.clone()),
            converged_at: correctors[0].converged_at(),
            drift: self.models[0].drift.clone(),
            channels: self.multi.then(|| {
                self.models
                    .iter()
                    .zip(correctors)
                    .map(|(m, k)| ChannelModel {
                        converged_at: k.converged_at(),
                        candidates: Vec::new(),
                        ..m.clone()
                    })
                    .collect()
            }),
        }
    }
}

/// What the warm-up found for one channel.
enum Found {
    Kalman(Identified),
    Drift(DriftIdentified),
}

/// A channel's model entry for an ARMA model with measurement variance `r`; `warmup` the
/// `auto` warm-up's stationarity verdict and candidates.
fn kalman_channel(
    model: ArmaModel,
    r: f64,
    offset_nm: f64,
    warmup: Option<(bool, Vec<CandidateSummary>)>,
) -> ChannelModel {
    let (stationary, candidates) = match warmup {
        Some((s, c)) => (Some(s), c),
        None => (None, Vec::new()),
    };
    ChannelModel {
        channel: 0,
        model_name: model.name(),
        model,
        measurement_variance_nm2: r,
        offset_nm,
        drift: None,
        warmup_stationary: stationary,
        candidates,
        converged_at: None,
    }
}

/// A channel's model entry for a structural drift model.
fn drift_channel(info: DriftModelInfo, offset_nm: f64) -> ChannelModel {
    ChannelModel {
        channel: 0,
        model: info.bead_model(),
        model_name: info.name(),
        measurement_variance_nm2: info.params.sigma2_irregular,
        offset_nm,
        drift: Some(info),
        warmup_stationary: None,
        candidates: Vec::new(),
        converged_at: None,
    }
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
pub(super) struct Session {
    hub: Arc<StreamHub>,
    /// This stream's counts (its `stats` messages).
    pub tally: Tally,
    /// When the connection opened.
    pub opened: Instant,
    phase: Phase,
    /// The frame codec (set by `start`).
    codec: Option<Codec>,
    /// Interleaved channels per frame (set by `start`; 1 before).
    channels: usize,
    /// When `start` arrived.
    started: Option<Instant>,
    /// Scratch: the decoded frame, nm.
    decoded: Vec<f64>,
    /// Scratch: the compensated frame, nm.
    compensated: Vec<f64>,
    /// This stream's share of the server's stream memory budget (set by `start`).
    memory: Option<OwnedSemaphorePermit>,
}

impl Session {
    pub fn new(hub: Arc<StreamHub>) -> Self {
        Session {
            hub,
            tally: Tally::default(),
            opened: Instant::now(),
            phase: Phase::AwaitStart,
            codec: None,
            channels: 1,
            started: None,
            decoded: Vec::new(),
            compensated: Vec::new(),
            memory: None,
        }
    }

    /// Whether a `start` message was accepted (the stream allocated its buffers).
    pub fn was_started(&self) -> bool {
        self.memory.is_some()
    }

    pub async fn run(&mut self, socket: &mut WebSocket) -> End {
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
                    // Pings and pongs are not messages of the protocol: they do not keep a
                    // stream alive that sends nothing else.
                    let control = matches!(msg, Some(Ok(Message::Ping(_) | Message::Pong(_))));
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
                    if !control {
                        deadline = Instant::now() + idle;
                    }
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
        // Every field against the protocol's documented caps and this server's limits.
        let limits = StartLimits {
            max_allan_m: cfg.max_allan_m.min(MAX_ALLAN_M),
            min_warmup_samples: cfg.min_warmup_samples,
            max_warmup_samples: cfg.max_warmup_samples,
        };
        start.validate(&limits).map_err(|e| bad(&e))?;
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
        let channels = start.channel_count();
        let warmup_bytes = match start.model {
            ModelSpec::Auto => Warmup::held_bytes(
                // A request beyond the cap is refused below, naming the cap.
                start
                    .warmup_samples
                    .unwrap_or(DEFAULT_WARMUP_SAMPLES)
                    .min(cfg.max_warmup_samples)
                    .saturating_mul(channels),
                cfg.max_frame_samples,
            ),
            _ => 0,
        };
        // Per channel the raw and compensated curves' rings; the warm-up; the two frame
        // buffers, and with several channels two more for the split channels.
        let frame_buffers = if channels > 1 { 4 } else { 2 };
        let bytes = (2 * RunningAllan::ring_bytes(allan_max_m))
            .saturating_mul(channels)
            .saturating_add(warmup_bytes)
            .saturating_add(frame_buffers * cfg.max_frame_samples * std::mem::size_of::<f64>());
        self.memory = Some(self.hub.reserve_memory(bytes).ok_or_else(|| {
            error(
                ErrorCode::ServerFull,
                format!(
                    "the streams' memory budget ({} MiB) cannot hold another {:.1} MiB for                      these settings (allan_max_m {allan_max_m}); try again later or ask for                      less",
                    cfg.memory_budget_bytes >> 20,
                    bytes as f64 / f64::from(1 << 20)
                ),
            )
        })?);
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
        self.channels = channels;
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
                let warmup = Warmup::for_channels(n, channels, cfg.max_frame_samples)
                    .map_err(|e| bad(&e))?;
                self.phase = Phase::Warmup {
                    warmup,
                    start: Box::new(start),
                };
                return Ok(());
            }
            ModelSpec::Explicit(m) => (Some(m.clone()), ModelSource::Explicit, None),
            ModelSpec::FromJob(id) if start.kalman.method == CompensationMethod::Drift => {
                (None, ModelSource::FromJob, Some(id.clone()))
            }
            ModelSpec::FromJob(id) => {
                let model = self.job_model(id).await?;
                (Some(model), ModelSource::FromJob, Some(id.clone()))
            }
        };
        if start.warmup_samples.is_some() {
            return Err(bad(&"warmup_samples applies only to \"model\": \"auto\""));
        }
        let offset_nm = start.offset_nm.unwrap_or(0.0);
        let settings = CorrectorSettings {
            rate_hz: start.rate_hz,
            offset_nm,
            restore_offset: start.restore_offset,
            output: start.kalman.output,
            allan_max_m,
        };
        let (corrector, model) = match model {
            Some(model) => {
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
                let corrector = Corrector::new(&ss, &start.kalman.kalman_options(), settings)
                    .map_err(|e| bad(&e))?;
                (corrector, kalman_channel(model, r, offset_nm, None))
            }
            None => {
                let id = job_id.as_deref().unwrap_or_default();
                let fit = self.job_drift_model(id).await?;
                let info = DriftModelInfo::from_fit(&fit, start.rate_hz);
                let ss = StructuralStateSpace::new(&info.spec(), &info.params).map_err(|e| {
                    error(
                        ErrorCode::UnknownJob,
                        format!("job {id}: its drift model cannot run: {e}"),
                    )
                })?;
                let corrector = Corrector::drift(&ss, settings).map_err(|e| bad(&e))?;
                (corrector, drift_channel(info, offset_nm))
            }
        };
        let models = (0..channels)
            .map(|c| ChannelModel {
                channel: c,
                ..model.clone()
            })
            .collect();
        let running = Running::new(vec![corrector; channels], models, start.channels.is_some())
            .map_err(|e| bad(&e))?;
        let ready = running.ready(&start, source, job_id, 0, 0);
        self.phase = Phase::Running(Box::new(running));
        self.send_json(socket, &ServerMessage::Ready(ready)).await
    }

    async fn job_drift_model(&self, id: &str) -> Result<Fit, End> {
        let Some(jobs) = self.hub.jobs.clone() else {
            return Err(error(
                ErrorCode::UnknownJob,
                "this server has no job store; from_job is not available",
            ));
        };
        match tokio::time::timeout(self.hub.config.lookup_timeout, jobs.drift_model(id)).await {
            Ok(Ok(fit)) => Ok(fit),
            Ok(Err(why)) => Err(error(ErrorCode::UnknownJob, format!("job {id}: {why}"))),
            Err(_) => Err(error(
                ErrorCode::Internal,
                format!("looking up job {id} timed out"),
            )),
        }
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
        check_groups(self.decoded.len(), self.channels).map_err(frame_error)?;
        let n = self.decoded.len() as u64;
        self.tally.frame_in(&self.hub.metrics, n);
        match &mut self.phase {
            Phase::AwaitStart => Err(End::Gone),
            Phase::Warmup { warmup, .. } => {
                let complete = warmup.hold(&self.decoded);
                self.tally.hold(&self.hub.metrics, n);
                self.add_processing(t0);
                if complete {
                    self.finish_warmup(socket).await?;
                }
                Ok(())
            }
            Phase::Running(run) => {
                run.channels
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
        Tally::processing(&self.hub.metrics, t0.elapsed());
    }

    /// Identifies the model of every channel on the warm-up samples (off the async runtime),
    /// sends `ready`, then the replies to every held frame in order.
    async fn finish_warmup(&mut self, socket: &mut WebSocket) -> Result<(), End> {
        let Phase::Warmup { warmup, start } = std::mem::replace(&mut self.phase, Phase::AwaitStart)
        else {
            return Ok(());
        };
        let rate = start.rate_hz;
        let settings = start.kalman;
        let channels = self.channels;
        // Dropped (the stream ended) before the identification finished: the pipeline stops.
        let cancel = CancelOnDrop(Arc::new(AtomicBool::new(false)));
        let flag = cancel.0.clone();
        let job = tokio::task::spawn_blocking(move || {
            let one = |x: &[f64]| match settings.method {
                CompensationMethod::Kalman => {
                    identify(x, rate, &settings, &flag).map(Found::Kalman)
                }
                CompensationMethod::Drift => identify_drift(x, &settings, &flag).map(Found::Drift),
            };
            let samples = warmup.identification_samples();
            let found: Result<Vec<Found>, (usize, StreamError)> = if channels == 1 {
                one(samples).map(|f| vec![f]).map_err(|e| (0, e))
            } else {
                (0..channels)
                    .map(|c| {
                        let x: Vec<f64> = channel(samples, channels, c).collect();
                        one(&x).map_err(|e| (c, e))
                    })
                    .collect()
            };
            (warmup, found)
        });
        let mut shutdown = self.hub.shutdown.subscribe();
        let (warmup, found) = tokio::select! {
            joined = job => joined.map_err(|e| error(ErrorCode::Internal, format!("identification task failed: {e}")))?,
            _ = stopped(&mut shutdown) => {
                return Err(error(ErrorCode::ShuttingDown, "the server is shutting down"));
            }
        };
        let per_channel = warmup.identification_samples().len() / channels;
        let what = match settings.method {
            CompensationMethod::Kalman => "identify a model",
            CompensationMethod::Drift => "fit the drift model",
        };
        let found = found.map_err(|(c, e)| {
            let on = if start.channels.is_some() {
                format!("for channel {c} on its {per_channel}")
            } else {
                format!("on the {per_channel}")
            };
            error(
                ErrorCode::IdentificationFailed,
                format!("could not {what} {on} warm-up samples: {e}"),
            )
        })?;
        let mut correctors = Vec::with_capacity(channels);
        let mut models = Vec::with_capacity(channels);
        for (c, found) in found.into_iter().enumerate() {
            let mut settings = CorrectorSettings {
                rate_hz: start.rate_hz,
                offset_nm: 0.0,
                restore_offset: start.restore_offset,
                output: start.kalman.output,
                allan_max_m: start.allan_max_m.unwrap_or(DEFAULT_MAX_M),
            };
            let failed = |e: StreamError| error(ErrorCode::IdentificationFailed, e.to_string());
            let model = match found {
                Found::Kalman(Identified {
                    model,
                    state_space: ss,
                    measurement_variance_nm2: r,
                    mean_nm,
                    stationary,
                    candidates,
                }) => {
                    settings.offset_nm = start.offset_nm.unwrap_or(mean_nm);
                    correctors.push(
                        Corrector::new(&ss, &start.kalman.kalman_options(), settings)
                            .map_err(failed)?,
                    );
                    kalman_channel(model, r, settings.offset_nm, Some((stationary, candidates)))
                }
                Found::Drift(DriftIdentified {
                    fit,
                    state_space,
                    mean_nm,
                }) => {
                    settings.offset_nm = start.offset_nm.unwrap_or(mean_nm);
                    correctors.push(Corrector::drift(&state_space, settings).map_err(failed)?);
                    drift_channel(DriftModelInfo::from_fit(&fit, rate), settings.offset_nm)
                }
            };
            models.push(ChannelModel {
                channel: c,
                ..model
            });
        }
        let running = Running::new(correctors, models, start.channels.is_some())
            .map_err(|e| error(ErrorCode::Internal, e.to_string()))?;
        let ready = running.ready(
            &start,
            ModelSource::Auto,
            None,
            per_channel,
            warmup.held_frames(),
        );
        self.phase = Phase::Running(Box::new(running));
        self.send_json(socket, &ServerMessage::Ready(ready)).await?;
        let Some(codec) = self.codec else {
            return Ok(());
        };
        for frame in warmup.frames() {
            let Phase::Running(run) = &mut self.phase else {
                break;
            };
            let t0 = Instant::now();
            run.channels
                .process_into(frame, &mut self.compensated)
                .map_err(|e| error(ErrorCode::Internal, e.to_string()))?;
            let mut bytes = Vec::new();
            codec.encode(&self.compensated, &mut bytes);
            self.add_processing(t0);
            let n = frame.len() as u64;
            self.tally.release(&self.hub.metrics, n);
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
        let summary = match &self.phase {
            Phase::Running(run) => run.summary(self.stats()),
            _ => SummaryMessage {
                stats: self.stats(),
                model: None,
                converged_at: None,
                drift: None,
                channels: None,
            },
        };
        self.send_json(socket, &ServerMessage::Summary(summary))
            .await?;
        Err(End::Stopped)
    }

    fn stats(&self) -> StreamStats {
        let c = &self.tally;
        let mut stats = StreamStats {
            samples_in: c.samples_in,
            samples_out: c.samples_out,
            frames_in: c.frames_in,
            frames_out: c.frames_out,
            samples_held: c.samples_held,
            elapsed_s: self.started.map_or(0.0, |t| t.elapsed().as_secs_f64()),
            variance_in_nm2: None,
            variance_out_nm2: None,
            allan: Vec::new(),
            drift_nm: None,
            drift_sd_nm: None,
            channels: None,
        };
        if let Phase::Running(run) = &self.phase {
            let all = run.channel_stats();
            let first = &all[0];
            stats.variance_in_nm2 = first.variance_in_nm2;
            stats.variance_out_nm2 = first.variance_out_nm2;
            stats.allan = first.allan.clone();
            stats.drift_nm = first.drift_nm;
            stats.drift_sd_nm = first.drift_sd_nm;
            if run.multi {
                stats.channels = Some(all);
            }
        }
        stats
    }

    async fn send_json(&self, socket: &mut WebSocket, msg: &ServerMessage) -> Result<(), End> {
        let text = serde_json::to_string(msg)
            .map_err(|e| error(ErrorCode::Internal, format!("encoding a message: {e}")))?;
        self.send(socket, Message::Text(text.into())).await
    }

    async fn send_frame(
        &mut self,
        socket: &mut WebSocket,
        bytes: Vec<u8>,
        n: u64,
    ) -> Result<(), End> {
        self.send(socket, Message::Binary(bytes.into())).await?;
        self.tally.frame_out(&self.hub.metrics, n);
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
pub(super) async fn stopped(rx: &mut watch::Receiver<bool>) {
    // The guard `wait_for` returns is not Send; drop it here.
    let _ = rx.wait_for(|stop| *stop).await.map(|_| ());
}

fn frame_error(e: StreamError) -> End {
    let code = match e {
        StreamError::BadFrameLength { .. } | StreamError::RaggedGroups { .. } => {
            ErrorCode::BadFrameLength
        }
        StreamError::FrameTooLarge { .. } => ErrorCode::FrameTooLarge,
        StreamError::NonFinite { .. } => ErrorCode::NonFiniteSample,
        _ => ErrorCode::Internal,
    };
    error(code, e.to_string())
}

impl Drop for Session {
    fn drop(&mut self) {
        // Warm-up samples a stream still held when it ended leave the server-wide gauge.
        let held = self.tally.samples_held;
        self.tally.release(&self.hub.metrics, held);
    }
}
