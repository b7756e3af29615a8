//! The `/v1/stream` WebSocket route: the protocol, every bad-input case (error message and
//! close code, while another stream keeps being served correctly), the stream limit, the
//! idle timeout, shutdown, back-pressure and the per-stream metrics.
//!
//! The bystander stream's replies are checked against a local `Corrector` with the same
//! model (itself checked against the batch filter in `stream_core.rs`).

use crate::stream_support;

use std::sync::Arc;
use std::time::Duration;

use driftlab::analysis::ArmaModel;
use driftlab::api::stream::{JobModelFuture, JobModels, StreamConfig};
use driftlab::stream::corrector::{Corrector, CorrectorSettings, state_space};
use driftlab::stream::protocol::KalmanSettings;
use futures_util::{SinkExt, StreamExt};
use stream_support::{Client, PAPER_MODEL, explicit_start, samples, serve, started};
use tokio_tungstenite::tungstenite::Message;

fn paper_model() -> ArmaModel {
    ArmaModel {
        phi: vec![0.7358, 0.01263],
        theta: vec![0.1592],
        sigma2: 66.514614584784,
    }
}

fn local_corrector() -> Corrector {
    let settings = KalmanSettings::default();
    let m = paper_model();
    let ss = state_space(&m, &settings, m.sigma2).expect("state space");
    let cs = CorrectorSettings {
        rate_hz: 100_000.0,
        offset_nm: 0.0,
        restore_offset: false,
        allan_max_m: 1024,
        ..CorrectorSettings::default()
    };
    Corrector::new(&ss, &settings.kalman_options(), cs).expect("corrector")
}

/// A healthy stream that must keep working while others fail.
struct Bystander {
    client: Client,
    local: Corrector,
    seed: u64,
}

impl Bystander {
    async fn new(addr: std::net::SocketAddr) -> Bystander {
        Bystander {
            client: started(addr).await,
            local: local_corrector(),
            seed: 1,
        }
    }

    /// One frame through the server equals the local corrector's output.
    async fn check(&mut self) {
        self.seed += 1;
        let x = samples(500, self.seed);
        self.client.f64s(&x).await;
        let got = self.client.reply_f64().await;
        let mut want = Vec::new();
        self.local.process_into(&x, &mut want).expect("local");
        assert_eq!(got, want, "the bystander's reply");
    }
}

fn config() -> StreamConfig {
    StreamConfig {
        max_frame_samples: 1024,
        stats_interval: Duration::from_millis(100),
        ..StreamConfig::default()
    }
}

async fn expect_error(c: &mut Client, code: &str, close: u16, text: &str) {
    let (err, got_close) = c.error_and_close().await;
    assert_eq!(err["code"], code, "{err}");
    assert_eq!(err["close_code"], close, "{err}");
    assert_eq!(got_close, close, "{err}");
    let msg = err["message"].as_str().expect("message");
    assert!(
        msg.contains(text),
        "message {msg:?} should mention {text:?}"
    );
}

#[tokio::test]
async fn frames_round_trip_with_stats_and_summary() {
    let (addr, _hub) = serve(config(), None).await;
    let mut c = started(addr).await;
    let mut local = local_corrector();
    let mut sent = 0;
    for (i, len) in [1usize, 7, 1024, 300, 2, 999].into_iter().enumerate() {
        let x = samples(len, 100 + i as u64);
        c.f64s(&x).await;
        let got = c.reply_f64().await;
        let mut want = Vec::new();
        local.process_into(&x, &mut want).expect("local");
        assert_eq!(got, want, "frame {i}");
        sent += len;
    }
    let stats = c.json("stats").await;
    assert_eq!(stats["samples_in"], sent);
    assert_eq!(stats["samples_out"], sent);
    assert_eq!(stats["frames_in"], 6);
    let allan = stats["allan"].as_array().expect("allan");
    assert!(!allan.is_empty());
    assert_eq!(allan[0]["m"], 1);
    let dev = allan[0]["deviation_in_nm"].as_f64().expect("deviation");
    let want = local.allan()[0].deviation_in_nm;
    assert!((dev - want).abs() <= 1e-12 * want);
    let var = stats["variance_out_nm2"].as_f64().expect("variance");
    assert!((var - local.variance_out_nm2().expect("v")).abs() <= 1e-9 * var);

    c.text(r#"{"type":"stop"}"#).await;
    let summary = c.json("summary").await;
    assert_eq!(summary["stats"]["samples_out"], sent);
    assert_eq!(summary["model"]["phi"][0], 0.7358);
    match c.next().await {
        Some(Message::Close(Some(f))) => assert_eq!(u16::from(f.code), 1000),
        other => panic!("expected close 1000, got {other:?}"),
    }
}

#[tokio::test]
async fn invalid_start_messages_are_refused_with_a_reason() {
    let (addr, _hub) = serve(config(), None).await;
    let mut by = Bystander::new(addr).await;
    let cases = [
        ("not json", "expected"),
        (r#"{"type":"begin"}"#, "begin"),
        (r#"{"type":"start","rate_hz":100000}"#, "sample_format"),
        (
            r#"{"type":"start","rate_hz":1,"sample_format":"i16le"}"#,
            "i16le",
        ),
        (
            r#"{"type":"start","rate_hz":1,"sample_format":"f32le","colour":1}"#,
            "colour",
        ),
        (
            r#"{"type":"start","rate_hz":-5,"sample_format":"f32le"}"#,
            "rate_hz",
        ),
        (
            r#"{"type":"start","rate_hz":1,"sample_format":"f32le","model":"best"}"#,
            "model must be",
        ),
        (
            r#"{"type":"start","rate_hz":1,"sample_format":"f32le","warmup_samples":10}"#,
            "warmup_samples",
        ),
        (
            r#"{"type":"start","rate_hz":1,"sample_format":"f32le","unit":"v"}"#,
            "scale_nm_per_v",
        ),
        (
            r#"{"type":"start","rate_hz":1,"sample_format":"f32le","allan_max_m":1000}"#,
            "allan_max_m",
        ),
        (
            r#"{"type":"start","rate_hz":1,"sample_format":"f32le","model":{"phi":[1.5],"sigma2":1}}"#,
            "stationary",
        ),
        (
            r#"{"type":"start","rate_hz":1,"sample_format":"f32le","model":{"phi":[0.5],"sigma2":1},
               "kalman":{"measurement_noise":"estimated"}}"#,
            "estimated",
        ),
        (r#"{"type":"stop"}"#, "start message first"),
    ];
    for (start, mention) in cases {
        let mut c = Client::connect(addr).await;
        c.text(start).await;
        expect_error(&mut c, "bad_start", 1008, mention).await;
        by.check().await;
    }
    // No job store on this server.
    let mut c = Client::connect(addr).await;
    c.text(r#"{"type":"start","rate_hz":1,"sample_format":"f32le","model":{"from_job":"x"}}"#)
        .await;
    expect_error(&mut c, "unknown_job", 1008, "no job store").await;
    by.check().await;
}

#[tokio::test]
async fn frames_before_start_are_refused() {
    let (addr, _hub) = serve(config(), None).await;
    let mut by = Bystander::new(addr).await;
    let mut c = Client::connect(addr).await;
    c.f64s(&[1.0, 2.0]).await;
    expect_error(&mut c, "not_started", 1008, "before the start message").await;
    by.check().await;
}

#[tokio::test]
async fn text_after_start_is_the_wrong_frame_type() {
    let (addr, _hub) = serve(config(), None).await;
    let mut by = Bystander::new(addr).await;
    let mut c = started(addr).await;
    c.text("1.0 2.0 3.0").await;
    expect_error(&mut c, "wrong_frame_type", 1003, "binary frames").await;
    by.check().await;
    let mut c = started(addr).await;
    c.text(&explicit_start()).await;
    expect_error(&mut c, "wrong_frame_type", 1003, "already started").await;
    by.check().await;
}

#[tokio::test]
async fn ragged_and_empty_frames_are_refused() {
    let (addr, _hub) = serve(config(), None).await;
    let mut by = Bystander::new(addr).await;
    let mut c = started(addr).await;
    c.binary(vec![0u8; 12]).await;
    expect_error(&mut c, "bad_frame_length", 1007, "12 bytes").await;
    by.check().await;
    let mut c = started(addr).await;
    c.binary(Vec::new()).await;
    expect_error(&mut c, "bad_frame_length", 1007, "0 bytes").await;
    by.check().await;
}

#[tokio::test]
async fn non_finite_samples_are_refused() {
    let (addr, _hub) = serve(config(), None).await;
    let mut by = Bystander::new(addr).await;
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut c = started(addr).await;
        c.f64s(&[1.0, 2.0, 3.0, bad]).await;
        expect_error(&mut c, "non_finite_sample", 1007, "sample 3").await;
        by.check().await;
    }
}

#[tokio::test]
async fn oversize_frames_are_refused() {
    let (addr, hub) = serve(config(), None).await;
    let mut by = Bystander::new(addr).await;
    // One sample over the per-frame limit.
    let mut c = started(addr).await;
    c.f64s(&vec![0.5; 1025]).await;
    expect_error(&mut c, "frame_too_large", 1009, "1025 samples").await;
    by.check().await;
    // Over the WebSocket message cap itself.
    let mut c = started(addr).await;
    let huge = vec![0u8; hub.config().max_message_bytes() + 8];
    let _ = c.ws.send(Message::binary(huge)).await;
    expect_error(&mut c, "frame_too_large", 1009, "WebSocket limit").await;
    by.check().await;
}

#[tokio::test]
async fn the_stream_limit_closes_with_try_again_later() {
    let cfg = StreamConfig {
        max_streams: 2,
        ..config()
    };
    let (addr, hub) = serve(cfg, None).await;
    let mut by = Bystander::new(addr).await;
    let mut second = started(addr).await;
    let mut third = Client::connect(addr).await;
    expect_error(&mut third, "server_full", 1013, "limit of 2").await;
    by.check().await;
    // A slot frees when a stream ends.
    second.text(r#"{"type":"stop"}"#).await;
    second.json("summary").await;
    drop(second);
    for _ in 0..100 {
        if hub.active_streams() == 1 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let _fourth = started(addr).await;
    by.check().await;
}

#[tokio::test]
async fn idle_streams_time_out() {
    let cfg = StreamConfig {
        idle_timeout: Duration::from_millis(600),
        stats_interval: Duration::from_millis(100),
        ..config()
    };
    let (addr, _hub) = serve(cfg, None).await;
    // Before start.
    let mut c = Client::connect(addr).await;
    expect_error(&mut c, "idle_timeout", 1008, "no message").await;
    // After start, while stats keep flowing out.
    let mut c = started(addr).await;
    expect_error(&mut c, "idle_timeout", 1008, "no message").await;
}

#[tokio::test]
async fn pings_do_not_keep_a_silent_stream_alive() {
    let cfg = StreamConfig {
        idle_timeout: Duration::from_millis(600),
        ..config()
    };
    let (addr, _hub) = serve(cfg, None).await;
    let mut c = Client::connect(addr).await;
    let pinger = tokio::spawn(async move {
        let opened = std::time::Instant::now();
        // A ping every 100 ms for up to 5 s; the idle limit must end the stream meanwhile.
        let mut next_ping = opened;
        while opened.elapsed() < Duration::from_secs(5) {
            if std::time::Instant::now() >= next_ping {
                if c.ws.send(Message::Ping(vec![1].into())).await.is_err() {
                    break;
                }
                next_ping += Duration::from_millis(100);
            }
            match tokio::time::timeout(Duration::from_millis(20), c.ws.next()).await {
                Ok(Some(Ok(Message::Text(t)))) => return (Some(t.to_string()), opened.elapsed()),
                Ok(None | Some(Err(_))) => break,
                _ => {}
            }
        }
        (None, opened.elapsed())
    });
    let (error, after) = pinger.await.expect("pinger");
    let error = error.expect("the server ended the stream with an error message");
    assert!(error.contains("idle_timeout"), "{error}");
    assert!(after < Duration::from_secs(3), "ended after {after:?}");
}

#[tokio::test]
async fn the_memory_budget_refuses_starts_it_cannot_hold() {
    // Room for one stream with allan_max_m = 2^18 (two 8 MiB rings and a little), not two.
    let cfg = StreamConfig {
        memory_budget_bytes: 24 << 20,
        ..config()
    };
    let (addr, hub) = serve(cfg, None).await;
    let big = format!(
        r#"{{"type":"start","rate_hz":100000,"sample_format":"f64le","model":{PAPER_MODEL},"allan_max_m":262144}}"#
    );
    let mut first = Client::connect(addr).await;
    first.text(&big).await;
    first.json("ready").await;
    let mut second = Client::connect(addr).await;
    second.text(&big).await;
    expect_error(&mut second, "server_full", 1013, "memory budget (24 MiB)").await;
    // Small streams still fit beside the big one.
    let mut by = Bystander::new(addr).await;
    by.check().await;
    // The budget frees when the big stream ends.
    first.text(r#"{"type":"stop"}"#).await;
    first.json("summary").await;
    drop(first);
    for _ in 0..100 {
        if hub.active_streams() == 1 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let mut third = Client::connect(addr).await;
    third.text(&big).await;
    third.json("ready").await;
}

#[tokio::test]
async fn shutdown_closes_streams_going_away() {
    let (addr, hub) = serve(config(), None).await;
    let mut c = started(addr).await;
    hub.shutdown();
    expect_error(&mut c, "shutting_down", 1001, "shutting down").await;
    let mut late = Client::connect(addr).await;
    expect_error(&mut late, "shutting_down", 1001, "shutting down").await;
}

/// The values of the metric lines that start with `name`.
fn metric(text: &str, name: &str) -> Vec<f64> {
    text.lines()
        .filter(|l| l.starts_with(name) && !l.starts_with('#'))
        .filter_map(|l| l.rsplit(' ').next()?.parse().ok())
        .collect()
}

#[tokio::test]
async fn a_client_that_does_not_read_is_back_pressured() {
    let cfg = StreamConfig {
        max_frame_samples: 65_536,
        write_timeout: Duration::from_secs(3),
        ..config()
    };
    let (addr, hub) = serve(cfg, None).await;
    let mut by = Bystander::new(addr).await;
    let mut slow = started(addr).await;
    let frame: Vec<u8> = samples(65_536, 9)
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    // Send 512 KiB frames without reading a reply until a send stalls.
    let mut sent = 0usize;
    let stalled = loop {
        let send = slow.ws.send(Message::binary(frame.clone()));
        match tokio::time::timeout(Duration::from_secs(2), send).await {
            Ok(Ok(())) => sent += 1,
            Ok(Err(_)) => break false,
            Err(_) => break true,
        }
        assert!(sent < 400, "the server took 200 MiB without back-pressure");
    };
    assert!(stalled, "sending stalled");
    // The server holds at most the frame it is writing: everything else sits in the
    // kernel's socket buffers.
    let mut text = String::new();
    hub.render_metrics(&mut text);
    let frames_in = metric(&text, "driftlab_stream_frames_in_total");
    let frames_out = metric(&text, "driftlab_stream_frames_out_total");
    let slow_in = frames_in.iter().copied().fold(0.0, f64::max);
    let slow_out = frames_out.iter().copied().fold(0.0, f64::max);
    eprintln!("client sent {sent} frames before stalling; server read {slow_in}, wrote {slow_out}");
    assert!(
        slow_in - slow_out <= 1.0,
        "server read {slow_in}, answered {slow_out}"
    );
    assert!((slow_in as usize) < sent);
    by.check().await;
    // After the write timeout the server drops the stalled client.
    for _ in 0..200 {
        if hub.active_streams() == 1 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(hub.active_streams(), 1);
    by.check().await;
}

#[tokio::test]
async fn metrics_add_up_the_open_streams() {
    let (addr, hub) = serve(config(), None).await;
    let mut a = Bystander::new(addr).await;
    let mut b = Bystander::new(addr).await;
    a.check().await;
    b.check().await;
    b.check().await;
    let mut text = String::new();
    hub.render_metrics(&mut text);
    assert!(text.contains("# TYPE driftlab_streams_open gauge"));
    assert_eq!(metric(&text, "driftlab_streams_open"), vec![2.0]);
    // One frame of 500 samples from a, two from b; no series per stream.
    assert_eq!(
        metric(&text, "driftlab_stream_samples_out_total"),
        vec![1500.0]
    );
    assert_eq!(metric(&text, "driftlab_stream_frames_in_total"), vec![3.0]);
    assert!(!text.contains("stream=\""), "{text}");
    // An error is counted by its code.
    let mut c = started(addr).await;
    c.binary(vec![1, 2, 3]).await;
    c.error_and_close().await;
    drop(c);
    tokio::time::sleep(Duration::from_millis(100)).await;
    let mut text = String::new();
    hub.render_metrics(&mut text);
    assert!(text.contains("driftlab_stream_errors_total{code=\"bad_frame_length\"} 1"));
    assert!(text.contains("driftlab_streams_started_total 3"));
}

/// A job store with one finished job.
struct OneJob;

impl JobModels for OneJob {
    fn selected_model<'a>(&'a self, job_id: &'a str) -> JobModelFuture<'a> {
        Box::pin(async move {
            if job_id == "job-1" {
                Ok(ArmaModel {
                    phi: vec![0.7358, 0.01263],
                    theta: vec![0.1592],
                    sigma2: 66.514614584784,
                })
            } else {
                Err("no finished job with this id".to_string())
            }
        })
    }
}

#[tokio::test]
async fn from_job_takes_the_jobs_model() {
    let (addr, _hub) = serve(config(), Some(Arc::new(OneJob))).await;
    let mut by = Bystander::new(addr).await;
    let mut c = Client::connect(addr).await;
    c.text(r#"{"type":"start","rate_hz":100000,"sample_format":"f64le","model":{"from_job":"job-1"},"allan_max_m":1024}"#)
        .await;
    let ready = c.json("ready").await;
    assert_eq!(ready["model_source"], "from_job");
    assert_eq!(ready["job_id"], "job-1");
    // Same model, same replies as the bystander's local corrector.
    let x = samples(800, 77);
    c.f64s(&x).await;
    let got = c.reply_f64().await;
    let mut want = Vec::new();
    local_corrector()
        .process_into(&x, &mut want)
        .expect("local");
    assert_eq!(got, want);
    let mut bad = Client::connect(addr).await;
    bad.text(r#"{"type":"start","rate_hz":1,"sample_format":"f64le","model":{"from_job":"nope"}}"#)
        .await;
    expect_error(&mut bad, "unknown_job", 1008, "nope").await;
    by.check().await;
}
