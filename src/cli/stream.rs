//! `driftlab stream FILE --url ws://.../v1/stream -o OUT`: stream a trace file through a
//! server's live corrector and write the compensated samples.
//!
//! The file is read with the trace readers (any format `analyze` reads; samples in nm), sent
//! as binary frames of `--frame-samples` samples at the chosen pace (`--rate real`: the
//! trace's own sampling rate; `max`: as fast as the server answers; or a number of samples per
//! second), and every reply is collected in order and written to OUT (format from its
//! extension). At the end it prints the throughput, the round-trip time per frame (p50, p90,
//! p99, max; the `auto` warm-up frames, whose replies wait for the identification, are counted
//! separately), the model, and the server's summary (variance and Allan deviation before and
//! after).
//!
//! Frames in flight are bounded (`--window`, raised to cover the warm-up frames with `auto`,
//! whose replies only come after `ready`), so the client's memory is bounded too apart from the
//! trace and its output. [`stream_samples`] is the same client as a library function (the
//! benchmark uses it).

use std::path::PathBuf;
use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

use clap::Args;
use futures_util::{SinkExt, StreamExt};
use tokio::sync::{Semaphore, mpsc};
use tokio::time::Instant;
use tokio_tungstenite::connect_async_with_config;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;

use crate::stream::protocol::{
    ClientMessage, DEFAULT_WARMUP_SAMPLES, KalmanSettings, ModelSpec, ReadyMessage, SampleFormat,
    ServerMessage, StartMessage, StreamStats, SummaryMessage,
};
use crate::trace::{ColumnSelector, ReadOptions, Unit, WriteOptions, read_path, write_path};

/// How fast to send.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// At the trace's sampling rate (real time).
    Real,
    /// As fast as the server answers (bounded by the window of frames in flight).
    Max,
    /// At this many samples per second.
    SamplesPerSecond(f64),
}

impl FromStr for Pace {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "real" => Ok(Pace::Real),
            "max" => Ok(Pace::Max),
            other => match other.parse::<f64>() {
                Ok(v) if v.is_finite() && v > 0.0 => Ok(Pace::SamplesPerSecond(v)),
                _ => Err(format!(
                    "--rate must be real, max or a positive number of samples per second, got {other:?}"
                )),
            },
        }
    }
}

fn parse_format(s: &str) -> Result<SampleFormat, String> {
    match s.trim() {
        "f32le" | "f32" => Ok(SampleFormat::F32le),
        "f64le" | "f64" => Ok(SampleFormat::F64le),
        other => Err(format!("--format must be f32le or f64le, got {other:?}")),
    }
}

fn parse_model(s: &str) -> Result<ModelSpec, String> {
    let s = s.trim();
    if s == "auto" {
        return Ok(ModelSpec::Auto);
    }
    if let Some(id) = s.strip_prefix("from_job:") {
        return Ok(ModelSpec::FromJob(id.trim().to_string()));
    }
    serde_json::from_str(s).map_err(|e| {
        format!(
            "--model must be auto, from_job:<id> or a JSON model \
             {{\"phi\": [..], \"theta\": [..], \"sigma2\": ..}}: {e}"
        )
    })
}

fn parse_kalman(s: &str) -> Result<KalmanSettings, String> {
    serde_json::from_str(s).map_err(|e| format!("--kalman: {e}"))
}

/// Arguments of `driftlab stream`.
#[derive(Debug, Clone, Args)]
pub struct StreamArgs {
    /// Trace file to stream (CSV/TSV, raw .f32/.f64, .npy, JSON).
    pub file: PathBuf,
    /// Where to write the compensated samples (nm; format from the extension).
    #[arg(short = 'o', long = "output")]
    pub output: PathBuf,
    /// The server's stream endpoint.
    #[arg(
        long,
        env = "DRIFTLAB_STREAM_URL",
        default_value = "ws://127.0.0.1:8080/v1/stream"
    )]
    pub url: String,
    /// Bearer token, if the server requires one.
    #[arg(long, env = "DRIFTLAB_API_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Sending pace: real (the trace's rate), max, or samples per second.
    #[arg(long, default_value = "real")]
    pub rate: Pace,
    /// Samples per frame.
    #[arg(long, default_value_t = 4096)]
    pub frame_samples: usize,
    /// Sample encoding on the wire: f32le or f64le.
    #[arg(long, default_value = "f32le", value_parser = parse_format)]
    pub format: SampleFormat,
    /// Model: auto, `from_job:<id>`, or a JSON model {"phi":[..],"theta":[..],"sigma2":..}.
    #[arg(long, default_value = "auto", value_parser = parse_model)]
    pub model: ModelSpec,
    /// With --model auto: samples that identify the model (server default 100000).
    #[arg(long)]
    pub warmup_samples: Option<usize>,
    /// Filter settings as JSON, e.g. {"form":"harvey","measurement_noise":{"value":10}}.
    #[arg(long, value_parser = parse_kalman)]
    pub kalman: Option<KalmanSettings>,
    /// Level subtracted before filtering, nm (auto: the warm-up mean; otherwise 0).
    #[arg(long)]
    pub offset_nm: Option<f64>,
    /// Add the offset back to the output.
    #[arg(long)]
    pub restore_offset: bool,
    /// Sampling rate of the file, Hz (required for raw files without one).
    #[arg(long)]
    pub sample_rate_hz: Option<f64>,
    /// Unit of the file's samples (nm, um, V), if the file does not say.
    #[arg(long)]
    pub unit: Option<Unit>,
    /// Calibration for volt traces, nm per V.
    #[arg(long)]
    pub scale_nm_per_v: Option<f64>,
    /// The signal column of a multi-column file (name or 0-based index).
    #[arg(long)]
    pub column: Option<String>,
    /// Frames in flight at most.
    #[arg(long, default_value_t = 64)]
    pub window: usize,
}

/// What one streamed run measured.
#[derive(Debug, Clone)]
pub struct StreamRun {
    /// The compensated samples, in order (nm).
    pub compensated: Vec<f64>,
    /// Round trip of every frame answered after `ready` that was sent after `ready`'s
    /// warm-up frames, s.
    pub round_trips_s: Vec<f64>,
    /// Round trip of the warm-up frames (their replies wait for the identification), s.
    pub warmup_round_trips_s: Vec<f64>,
    /// Frames sent.
    pub frames: usize,
    /// From connecting to the last reply, s.
    pub elapsed_s: f64,
    /// The server's `ready`.
    pub ready: Option<ReadyMessage>,
    /// The last `stats` received.
    pub last_stats: Option<StreamStats>,
    /// The server's `summary`.
    pub summary: Option<SummaryMessage>,
}

/// Streams `samples` (nm, sent in `start.sample_format`) to `url` in frames of
/// `frame_samples`, at `pace` (`Pace::Real` uses `start.rate_hz`), with at most `window`
/// frames in flight (raised to cover the warm-up with `auto`), then sends `stop`.
pub async fn stream_samples(
    url: &str,
    token: Option<&str>,
    start: &StartMessage,
    samples: &[f64],
    frame_samples: usize,
    pace: Pace,
    window: usize,
) -> Result<StreamRun, String> {
    if frame_samples == 0 {
        return Err("--frame-samples must be >= 1".into());
    }
    if samples.is_empty() {
        return Err("no samples to stream".into());
    }
    let mut request = url
        .into_client_request()
        .map_err(|e| format!("invalid URL {url}: {e}"))?;
    if let Some(t) = token {
        let v = HeaderValue::from_str(&format!("Bearer {t}"))
            .map_err(|_| "the token contains characters not allowed in a header".to_string())?;
        request.headers_mut().insert("authorization", v);
    }
    let t0 = Instant::now();
    // Nagle off: a frame written while the previous one is unacknowledged must not wait.
    let (ws, _) = connect_async_with_config(request, None, true)
        .await
        .map_err(|e| format!("connecting to {url}: {e}"))?;
    let (mut sink, mut source) = ws.split();
    let start_text = serde_json::to_string(&ClientMessage::Start(start.clone()))
        .map_err(|e| format!("encoding the start message: {e}"))?;
    sink.send(Message::text(start_text))
        .await
        .map_err(|e| format!("sending start: {e}"))?;

    let frames = samples.len().div_ceil(frame_samples);
    let warmup_frames = match start.model {
        ModelSpec::Auto => start
            .warmup_samples
            .unwrap_or(DEFAULT_WARMUP_SAMPLES)
            .div_ceil(frame_samples),
        _ => 0,
    };
    let window = window.max(1).max(warmup_frames + 2);
    let permits = Arc::new(Semaphore::new(window));
    let (times_tx, mut times_rx) = mpsc::channel::<(Instant, usize)>(window + 1);
    let rate = match pace {
        Pace::Real => Some(start.rate_hz),
        Pace::Max => None,
        Pace::SamplesPerSecond(r) => Some(r),
    };
    let format = start.sample_format;
    let sender_permits = permits.clone();
    // The sender owns its copy of the samples so it can run as its own task.
    let to_send = samples.to_vec();
    let sender = tokio::spawn(async move {
        let begin = Instant::now();
        for (k, frame) in to_send.chunks(frame_samples).enumerate() {
            if let Some(r) = rate {
                let due = begin + Duration::from_secs_f64((k * frame_samples) as f64 / r);
                tokio::time::sleep_until(due).await;
            }
            match sender_permits.acquire().await {
                Ok(p) => p.forget(),
                Err(_) => return Err("the receiver stopped".to_string()),
            }
            let mut bytes = Vec::with_capacity(frame.len() * format.sample_bytes());
            match format {
                SampleFormat::F32le => {
                    for &v in frame {
                        bytes.extend_from_slice(&(v as f32).to_le_bytes());
                    }
                }
                SampleFormat::F64le => {
                    for &v in frame {
                        bytes.extend_from_slice(&v.to_le_bytes());
                    }
                }
            }
            if times_tx.send((Instant::now(), frame.len())).await.is_err() {
                return Err("the receiver stopped".to_string());
            }
            sink.send(Message::binary(bytes))
                .await
                .map_err(|e| format!("sending frame {k}: {e}"))?;
        }
        sink.send(Message::text(r#"{"type":"stop"}"#))
            .await
            .map_err(|e| format!("sending stop: {e}"))?;
        Ok(sink)
    });

    let mut run = StreamRun {
        compensated: Vec::with_capacity(samples.len()),
        round_trips_s: Vec::with_capacity(frames),
        warmup_round_trips_s: Vec::new(),
        frames,
        elapsed_s: 0.0,
        ready: None,
        last_stats: None,
        summary: None,
    };
    let mut answered = 0usize;
    let mut server_error = None;
    while let Some(msg) = source.next().await {
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                server_error.get_or_insert(format!("connection: {e}"));
                break;
            }
        };
        match msg {
            Message::Binary(b) => {
                let now = Instant::now();
                let Some((sent_at, len)) = times_rx.recv().await else {
                    return Err("the server sent more frames than it was sent".into());
                };
                let size = format.sample_bytes();
                if b.len() != len * size {
                    return Err(format!(
                        "reply {answered} has {} bytes, expected {}",
                        b.len(),
                        len * size
                    ));
                }
                match format {
                    SampleFormat::F32le => run.compensated.extend(
                        b.chunks_exact(4)
                            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64),
                    ),
                    SampleFormat::F64le => run.compensated.extend(b.chunks_exact(8).map(|c| {
                        f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])
                    })),
                }
                let rtt = (now - sent_at).as_secs_f64();
                let held = run.ready.as_ref().map_or(0, |r| r.warmup_frames);
                if answered < held {
                    run.warmup_round_trips_s.push(rtt);
                } else {
                    run.round_trips_s.push(rtt);
                }
                answered += 1;
                permits.add_permits(1);
            }
            Message::Text(t) => match serde_json::from_str::<ServerMessage>(t.as_str()) {
                Ok(ServerMessage::Ready(r)) => run.ready = Some(r),
                Ok(ServerMessage::Stats(s)) => run.last_stats = Some(s),
                Ok(ServerMessage::Summary(s)) => run.summary = Some(s),
                Ok(ServerMessage::Error(e)) => {
                    server_error = Some(format!(
                        "the server refused the stream ({}, close {}): {}",
                        e.code.as_str(),
                        e.close_code,
                        e.message
                    ));
                }
                Err(e) => return Err(format!("unreadable server message {t:?}: {e}")),
            },
            Message::Close(_) => break,
            _ => {}
        }
    }
    run.elapsed_s = t0.elapsed().as_secs_f64();
    permits.close();
    let sent = sender.await.map_err(|e| format!("sender task: {e}"))?;
    if let Some(e) = server_error {
        return Err(e);
    }
    if let Ok(mut sink) = sent {
        let _ = sink.close().await;
    }
    if answered != frames {
        return Err(format!("sent {frames} frames, got {answered} replies"));
    }
    Ok(run)
}

/// Percentile `q` in [0, 1] of sorted values (nearest rank).
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Runs `driftlab stream` and returns the process exit code.
pub fn run(args: StreamArgs) -> i32 {
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => return fail(format!("starting the runtime: {e}")),
    };
    match runtime.block_on(stream_file(&args)) {
        Ok(()) => 0,
        Err(e) => fail(e),
    }
}

/// One line on stderr, exit code 1 (the convention of every subcommand).
fn fail(message: impl std::fmt::Display) -> i32 {
    eprintln!("driftlab: {message}");
    1
}

async fn stream_file(args: &StreamArgs) -> Result<(), String> {
    let opts = ReadOptions {
        rate_hz: args.sample_rate_hz,
        unit: args.unit,
        scale_nm_per_v: args.scale_nm_per_v,
        column: args
            .column
            .as_deref()
            .map(|c| ColumnSelector::from_str(c).unwrap_or(ColumnSelector::Name(c.into()))),
        ..ReadOptions::default()
    };
    let trace = read_path(&args.file, &opts).map_err(|e| e.to_string())?;
    let start = StartMessage {
        rate_hz: trace.rate_hz,
        unit: Unit::Nm,
        scale_nm_per_v: None,
        sample_format: args.format,
        model: args.model.clone(),
        warmup_samples: args.warmup_samples,
        kalman: args.kalman.unwrap_or_default(),
        offset_nm: args.offset_nm,
        restore_offset: args.restore_offset,
        allan_max_m: None,
        channels: None,
    };
    let run = stream_samples(
        &args.url,
        args.token.as_deref(),
        &start,
        &trace.samples,
        args.frame_samples,
        args.rate,
        args.window,
    )
    .await?;
    write_path(
        &args.output,
        &run.compensated,
        trace.rate_hz,
        None,
        &WriteOptions::default(),
    )
    .map_err(|e| e.to_string())?;
    print_report(&run, &start, trace.samples.len(), args);
    Ok(())
}

fn print_report(run: &StreamRun, start: &StartMessage, n: usize, args: &StreamArgs) {
    let rate = n as f64 / run.elapsed_s;
    println!(
        "streamed {n} samples in {} frames ({}, {} per frame) in {:.3} s: {:.2} M samples/s \
         ({:.1}x real time)",
        run.frames,
        start.sample_format.as_str(),
        args.frame_samples,
        run.elapsed_s,
        rate / 1e6,
        rate / start.rate_hz
    );
    let mut rtt = run.round_trips_s.clone();
    rtt.sort_by(f64::total_cmp);
    if !rtt.is_empty() {
        let ms = |q: f64| percentile(&rtt, q) * 1e3;
        println!(
            "round trip per frame: p50 {:.3} ms, p90 {:.3} ms, p99 {:.3} ms, max {:.3} ms \
             ({} frames)",
            ms(0.5),
            ms(0.9),
            ms(0.99),
            ms(1.0),
            rtt.len()
        );
    }
    if let Some(r) = &run.ready {
        let warm = if r.warmup_frames > 0 {
            let worst = run.warmup_round_trips_s.iter().copied().fold(0.0, f64::max);
            format!(
                ", identified on {} warm-up samples in {} frames (their replies waited up to \
                 {:.1} ms)",
                r.warmup_samples,
                r.warmup_frames,
                worst * 1e3
            )
        } else {
            String::new()
        };
        println!(
            "model {} {:?} theta {:?} sigma2 {:.4} nm^2 ({:?}{warm}); {:?} form, R = {:.4} nm^2, \
             offset {:.4} nm",
            r.model_name,
            r.model.phi,
            r.model.theta,
            r.model.sigma2,
            r.model_source,
            r.form,
            r.measurement_variance_nm2,
            r.offset_nm
        );
        if let Some(d) = &r.drift {
            println!(
                "drift model {}: diffusion {:.4e} nm^2/s, irregular variance {:.4} nm^2, \
                 likelihood-ratio p = {:.3e}; the output is the samples minus the filtered drift",
                d.name(),
                d.diffusion_nm2_per_s,
                d.params.sigma2_irregular,
                d.drift_free_p_value
            );
        }
    }
    if let Some(s) = &run.summary {
        if let (Some(a), Some(b)) = (s.stats.variance_in_nm2, s.stats.variance_out_nm2) {
            println!("variance {a:.4} -> {b:.4} nm^2");
        }
        if let Some(p) = s.stats.allan.last() {
            println!(
                "Allan deviation at tau = {:.4} s: {:.4} -> {:.4} nm",
                p.tau_s, p.deviation_in_nm, p.deviation_out_nm
            );
        }
        if let (Some(d), Some(sd)) = (s.stats.drift_nm, s.stats.drift_sd_nm) {
            println!("filtered drift at the last sample: {d:.4} nm (sd {sd:.4} nm)");
        }
    }
    println!(
        "wrote {} ({} samples)",
        args.output.display(),
        run.compensated.len()
    );
}
