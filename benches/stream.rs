//! Live-stream benchmarks (plain `harness = false` main; `cargo bench --bench stream`).
//!
//! 1. The streaming core in-process: `Codec` + `Corrector` (Kalman across frames, running
//!    variance and Allan deviation before and after at 18 octaves) on 1e7 samples in
//!    4096-sample f32 frames.
//! 2. One stream through the server over loopback: 1e7 samples in 4096-sample f32 frames,
//!    as fast as possible (64 frames in flight), samples/s end to end.
//! 3. 32 concurrent streams at 100 kHz each (1000-sample f32 frames, one every 10 ms per
//!    stream, each stream's frames due on a fixed schedule) for 60 s: round trip per frame
//!    (p50, p90, p99, p99.9, max) and the server's resident memory every 5 s.
//!
//! Flags (after `--`): `--seconds S` (duration of 3, default 60; or `DRIFTLAB_BENCH_SECONDS`),
//! `--streams N` (default 32), `--frame-samples N` (default 1000), `--only core|one|many`.
//! Every phase prints wall time and the CPU time (user + system, from `/proc/<pid>/stat`) of
//! the server and of the client process, so that progress can be judged on a loaded machine.
//!
//! The server runs in a child process (this executable with `DRIFTLAB_BENCH_SERVER=1`) so
//! that its memory and CPU time can be read from `/proc/<pid>` apart from the clients'.
//! Both sides disable Nagle's algorithm, as `driftlab serve` and `driftlab stream` do.
//!
//! The last line printed is the host's speed at the start and at the end and the steal
//! time in between (`common::HostWatch`), to tell a slow host from slow code.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use axum::serve::ListenerExt;
use common::{HostWatch, load_average, pid_cpu_s, process_cpu_s};
use driftlab::analysis::ArmaModel;
use driftlab::api::stream::set_nodelay;
use driftlab::api::stream::{StreamConfig, StreamHub, router};
use driftlab::cli::stream::{Pace, percentile, stream_samples};
use driftlab::stream::corrector::{Codec, Corrector, CorrectorSettings, state_space};
use driftlab::stream::protocol::{KalmanSettings, ModelSpec, SampleFormat, StartMessage};
use driftlab::trace::Unit;
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::connect_async_with_config;
use tokio_tungstenite::tungstenite::Message;

fn paper_model() -> ArmaModel {
    ArmaModel {
        phi: vec![0.7358, 0.01263],
        theta: vec![0.1592],
        sigma2: 66.514_614_584_784,
    }
}

/// A cheap AR(1)-like signal (xorshift, uniform innovations) for load generation.
struct Signal {
    state: u64,
    x: f64,
}

impl Signal {
    fn new(seed: u64) -> Self {
        Signal {
            state: seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1,
            x: 0.0,
        }
    }

    fn next(&mut self) -> f64 {
        self.state ^= self.state << 13;
        self.state ^= self.state >> 7;
        self.state ^= self.state << 17;
        let u = (self.state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
        self.x = 0.8 * self.x + 40.0 * u;
        self.x + 2.0
    }
}

fn start_message(format: SampleFormat) -> StartMessage {
    StartMessage {
        rate_hz: 100_000.0,
        unit: Unit::Nm,
        scale_nm_per_v: None,
        sample_format: format,
        model: ModelSpec::Explicit(paper_model()),
        warmup_samples: None,
        kalman: KalmanSettings::default(),
        offset_nm: None,
        restore_offset: false,
        allan_max_m: None,
        channels: None,
    }
}

fn bench_core() {
    const N: usize = 10_000_000;
    let mut sig = Signal::new(1);
    let x: Vec<f64> = (0..N).map(|_| sig.next()).collect();
    let frames: Vec<Vec<u8>> = x
        .chunks(4096)
        .map(|f| f.iter().flat_map(|&v| (v as f32).to_le_bytes()).collect())
        .collect();
    let settings = KalmanSettings::default();
    let m = paper_model();
    let ss = state_space(&m, &settings, m.sigma2).expect("state space");
    let codec = Codec::new(SampleFormat::F32le, Unit::Nm, None, 65_536).expect("codec");
    let (mut best, mut best_cpu) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..3 {
        let cs = CorrectorSettings {
            rate_hz: 100_000.0,
            ..CorrectorSettings::default()
        };
        let mut c = Corrector::new(&ss, &settings.kalman_options(), cs).expect("corrector");
        let (mut nm, mut out, mut bytes) = (Vec::new(), Vec::new(), Vec::new());
        let (t0, c0) = (Instant::now(), process_cpu_s().unwrap_or(f64::NAN));
        for f in &frames {
            codec.decode(f, &mut nm).expect("decode");
            c.process_into(&nm, &mut out).expect("process");
            codec.encode(&out, &mut bytes);
        }
        best = best.min(t0.elapsed().as_secs_f64());
        best_cpu = best_cpu.min(process_cpu_s().unwrap_or(f64::NAN) - c0);
        std::hint::black_box(c.allan());
    }
    println!(
        "core: decode + filter + running stats + encode, 1e7 f32 samples in 4096-sample frames: \
         wall {best:.3} s ({:.1} M samples/s), CPU {best_cpu:.2} s ({:.1} ns/sample, {:.1} M \
         samples per CPU second); load {}",
        N as f64 / best / 1e6,
        best_cpu / N as f64 * 1e9,
        N as f64 / best_cpu / 1e6,
        load_average()
    );
}

/// Child mode: serve the stream route on a loopback port, print it, run until stdin closes.
fn serve_child() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async {
        let hub = StreamHub::new(StreamConfig::default(), None);
        let app: axum::Router = router(hub);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        println!("{}", listener.local_addr().expect("addr"));
        tokio::spawn(async move {
            let _ = axum::serve(listener.tap_io(set_nodelay), app).await;
        });
        // Parent closing our stdin ends the server.
        let _ = tokio::task::spawn_blocking(|| {
            let mut s = String::new();
            let _ = std::io::stdin().read_line(&mut s);
        })
        .await;
    });
}

fn rss_mb(pid: u32) -> f64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

async fn bench_one_stream(url: &str, server: u32) {
    const N: usize = 10_000_000;
    let mut sig = Signal::new(2);
    let x: Vec<f64> = (0..N).map(|_| sig.next()).collect();
    let start = start_message(SampleFormat::F32le);
    for round in 0..3 {
        let (s0, c0) = (
            pid_cpu_s(server).unwrap_or(f64::NAN),
            process_cpu_s().unwrap_or(f64::NAN),
        );
        let run = stream_samples(url, None, &start, &x, 4096, Pace::Max, 64)
            .await
            .expect("stream");
        let (s1, c1) = (
            pid_cpu_s(server).unwrap_or(f64::NAN),
            process_cpu_s().unwrap_or(f64::NAN),
        );
        let mut rtt = run.round_trips_s.clone();
        rtt.sort_by(f64::total_cmp);
        println!(
            "one stream (round {round}): 1e7 f32 samples in 4096-sample frames through the \
             server: wall {:.3} s, {:.2} M samples/s ({:.0}x real time at 100 kHz); CPU server \
             {:.2} s ({:.1} M samples per server CPU second), client {:.2} s; round trip with \
             64 frames in flight p50 {:.2} ms p99 {:.2} ms; load {}",
            run.elapsed_s,
            N as f64 / run.elapsed_s / 1e6,
            N as f64 / run.elapsed_s / 100_000.0,
            s1 - s0,
            N as f64 / (s1 - s0) / 1e6,
            c1 - c0,
            percentile(&rtt, 0.5) * 1e3,
            percentile(&rtt, 0.99) * 1e3,
            load_average()
        );
    }
}

/// One paced stream: 100 kHz in `frame_samples`-sample frames for `seconds`; returns, per
/// frame, when it was sent (s since `epoch`) and its round trip (s). Frame k is due at
/// `k frame_samples / 100 kHz` after the start.
async fn paced_stream(
    url: String,
    seed: u64,
    seconds: f64,
    frame_samples: usize,
    epoch: Instant,
) -> Vec<(f64, f64)> {
    let (ws, _) = connect_async_with_config(url.as_str(), None, true)
        .await
        .expect("connect");
    let (mut sink, mut source) = ws.split();
    let start = serde_json::to_string(&driftlab::stream::protocol::ClientMessage::Start(
        start_message(SampleFormat::F32le),
    ))
    .expect("json");
    sink.send(Message::text(start)).await.expect("start");
    let period = Duration::from_secs_f64(frame_samples as f64 / 100_000.0);
    let frames = (seconds / period.as_secs_f64()) as usize;
    let (tx, mut rx) = tokio::sync::mpsc::channel::<Instant>(1024);
    let sender = tokio::spawn(async move {
        let mut sig = Signal::new(seed);
        let begin = tokio::time::Instant::now();
        for k in 0..frames {
            // Generated before the frame is due, so the round trip does not include it.
            let bytes: Vec<u8> = (0..frame_samples)
                .flat_map(|_| (sig.next() as f32).to_le_bytes())
                .collect();
            tokio::time::sleep_until(begin + period * k as u32).await;
            tx.send(Instant::now()).await.expect("queue");
            sink.send(Message::binary(bytes)).await.expect("frame");
        }
        sink.send(Message::text(r#"{"type":"stop"}"#))
            .await
            .expect("stop");
        sink
    });
    let mut rtt = Vec::with_capacity(frames);
    while let Some(Ok(msg)) = source.next().await {
        match msg {
            Message::Binary(b) => {
                let sent = rx.recv().await.expect("a send time per reply");
                assert_eq!(b.len(), frame_samples * 4);
                rtt.push(((sent - epoch).as_secs_f64(), sent.elapsed().as_secs_f64()));
            }
            Message::Close(_) => break,
            _ => {}
        }
    }
    let _ = sender.await;
    assert_eq!(rtt.len(), frames, "every frame answered");
    rtt
}

async fn bench_concurrent(url: &str, pid: u32, streams: usize, seconds: f64, frame_samples: usize) {
    let rss_before = rss_mb(pid);
    let (s0, c0, load0) = (
        pid_cpu_s(pid).unwrap_or(f64::NAN),
        process_cpu_s().unwrap_or(f64::NAN),
        load_average(),
    );
    let sampler = tokio::spawn(async move {
        let mut series = Vec::new();
        let t0 = Instant::now();
        loop {
            tokio::time::sleep(Duration::from_secs(5)).await;
            series.push((t0.elapsed().as_secs_f64(), rss_mb(pid)));
            if t0.elapsed().as_secs_f64() > seconds + 2.0 {
                return series;
            }
        }
    });
    let epoch = Instant::now();
    let tasks: Vec<_> = (0..streams)
        .map(|i| {
            tokio::spawn(paced_stream(
                url.to_string(),
                100 + i as u64,
                seconds,
                frame_samples,
                epoch,
            ))
        })
        .collect();
    let mut timed = Vec::new();
    for t in tasks {
        timed.extend(t.await.expect("stream task"));
    }
    // p99 per 10 s window of send time, to tell a start-up transient from a steady state.
    let windows: Vec<String> = (0..(seconds / 10.0).ceil() as usize)
        .filter_map(|w| {
            let (a, b) = (w as f64 * 10.0, (w + 1) as f64 * 10.0);
            let mut v: Vec<f64> = timed
                .iter()
                .filter(|(t, _)| *t >= a && *t < b)
                .map(|&(_, r)| r)
                .collect();
            v.sort_by(f64::total_cmp);
            (!v.is_empty()).then(|| format!("{a:.0}-{b:.0} s {:.2}", percentile(&v, 0.99) * 1e3))
        })
        .collect();
    let mut all: Vec<f64> = timed.iter().map(|&(_, r)| r).collect();
    let (s1, c1) = (
        pid_cpu_s(pid).unwrap_or(f64::NAN),
        process_cpu_s().unwrap_or(f64::NAN),
    );
    let series = sampler.await.expect("sampler");
    all.sort_by(f64::total_cmp);
    println!(
        "{streams} streams x 100 kHz for {seconds} s ({} frames of {frame_samples} f32 samples, \
         one per stream every {:.2} ms): round trip p50 {:.3} ms, p90 {:.3} ms, p99 {:.3} ms, \
         p99.9 {:.3} ms, max {:.3} ms; CPU server {:.1} s ({:.0}% of one core), client {:.1} s; \
         load at start {load0}, at end {}",
        all.len(),
        frame_samples as f64 / 100.0,
        percentile(&all, 0.5) * 1e3,
        percentile(&all, 0.9) * 1e3,
        percentile(&all, 0.99) * 1e3,
        percentile(&all, 0.999) * 1e3,
        percentile(&all, 1.0) * 1e3,
        s1 - s0,
        (s1 - s0) / seconds * 100.0,
        c1 - c0,
        load_average()
    );
    println!("p99 round trip (ms) by send time: {}", windows.join(", "));
    let trace: Vec<String> = series
        .iter()
        .map(|(t, mb)| format!("{t:.0}s {mb:.1}"))
        .collect();
    println!(
        "server RSS (MB): before {rss_before:.1}; during: {}; after {:.1}",
        trace.join(", "),
        rss_mb(pid)
    );
}

/// `--name value` from the command line, else `None`.
fn flag(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn main() {
    if std::env::var_os("DRIFTLAB_BENCH_SERVER").is_some() {
        serve_child();
        return;
    }
    let host = HostWatch::start();
    let only = flag("--only");
    let run = |phase: &str| only.as_deref().is_none_or(|o| o == phase);
    let seconds: f64 = flag("--seconds")
        .or_else(|| std::env::var("DRIFTLAB_BENCH_SECONDS").ok())
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0);
    let streams: usize = flag("--streams").and_then(|s| s.parse().ok()).unwrap_or(32);
    let frame_samples: usize = flag("--frame-samples")
        .and_then(|s| s.parse().ok())
        .unwrap_or(1000);
    if run("core") {
        bench_core();
    }
    if !(run("one") || run("many")) {
        println!("{}", host.finish());
        return;
    }
    let exe = std::env::current_exe().expect("exe");
    let mut child = Command::new(exe)
        .env("DRIFTLAB_BENCH_SERVER", "1")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("server child");
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("stdout"))
        .read_line(&mut line)
        .expect("server address");
    let url = format!("ws://{}/v1/stream", line.trim());
    let pid = child.id();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async {
        if run("one") {
            bench_one_stream(&url, pid).await;
        }
        if run("many") {
            bench_concurrent(&url, pid, streams, seconds, frame_samples).await;
        }
    });
    drop(child.stdin.take());
    let _ = child.wait();
    println!("{}", host.finish());
}
