//! Interleaved channels (`"channels": N`): each channel through its own filter state, the
//! reply interleaved the same way, statistics per channel; frames split inside a sample
//! group refused; the channel cap and the memory budget; and a stream without `channels`
//! keeps its wire format (no new keys).
//!
//! Each channel's reply is checked against a one-channel corrector fed that channel alone
//! (itself checked against the batch filter in `stream_core.rs` and `stream_drift.rs`).

use crate::stream_support;

use driftlab::analysis::ArmaModel;
use driftlab::analysis::drift::StructuralStateSpace;
use driftlab::api::stream::StreamConfig;
use driftlab::stream::channels::ChannelSet;
use driftlab::stream::corrector::{Corrector, CorrectorSettings, state_space};
use driftlab::stream::protocol::{DriftModelInfo, KalmanSettings};
use stream_support::{Client, PAPER_MODEL, drifting_bead, random_frames, samples, serve};

const RATE_HZ: f64 = 100_000.0;

fn paper_corrector() -> Corrector {
    let settings = KalmanSettings::default();
    let m = ArmaModel {
        phi: vec![0.7358, 0.01263],
        theta: vec![0.1592],
        sigma2: 66.514614584784,
    };
    let ss = state_space(&m, &settings, m.sigma2).expect("state space");
    let cs = CorrectorSettings {
        rate_hz: RATE_HZ,
        allan_max_m: 1024,
        ..CorrectorSettings::default()
    };
    Corrector::new(&ss, &settings.kalman_options(), cs).expect("corrector")
}

/// Interleaves channels of equal length.
fn interleave(channels: &[Vec<f64>]) -> Vec<f64> {
    let n = channels[0].len();
    (0..n)
        .flat_map(|i| channels.iter().map(move |c| c[i]))
        .collect()
}

/// Channel `c` of interleaved samples.
fn channel(x: &[f64], n: usize, c: usize) -> Vec<f64> {
    x.iter().skip(c).step_by(n).copied().collect()
}

#[test]
fn each_channel_equals_its_own_stream_whatever_the_frames() {
    let chans: Vec<Vec<f64>> = (0..3).map(|c| samples(30_000, 40 + c)).collect();
    let x = interleave(&chans);
    let mut set = ChannelSet::new(vec![paper_corrector(); 3]).expect("set");
    let mut out = Vec::new();
    let mut frame = Vec::new();
    for r in random_frames(x.len(), 3, 3000, 8) {
        set.process_into(&x[r], &mut frame).expect("frame");
        out.extend_from_slice(&frame);
    }
    for (c, samples) in chans.iter().enumerate() {
        let mut alone = Vec::new();
        paper_corrector()
            .process_into(samples, &mut alone)
            .expect("alone");
        assert_eq!(channel(&out, 3, c), alone, "channel {c}");
        // The running variance merges per frame, so it agrees to rounding.
        let (got, want) = (
            set.correctors()[c].variance_out_nm2().expect("variance"),
            paper_corrector_variance(samples).expect("variance"),
        );
        assert!((got - want).abs() <= 1e-12 * want, "{got} vs {want}");
    }
    // A partial group is refused and leaves the state as it was.
    assert!(set.process_into(&x[..4], &mut frame).is_err());
}

fn paper_corrector_variance(x: &[f64]) -> Option<f64> {
    let mut c = paper_corrector();
    let mut out = Vec::new();
    c.process_into(x, &mut out).expect("alone");
    c.variance_out_nm2()
}

fn config() -> StreamConfig {
    StreamConfig {
        max_frame_samples: 8192,
        ..StreamConfig::default()
    }
}

fn explicit_start(channels: usize) -> String {
    format!(
        r#"{{"type":"start","rate_hz":100000,"sample_format":"f64le","model":{PAPER_MODEL},"allan_max_m":1024,"channels":{channels}}}"#
    )
}

#[tokio::test]
async fn two_channels_round_trip_interleaved_with_stats_per_channel() {
    let (addr, _hub) = serve(config(), None).await;
    let mut c = Client::connect(addr).await;
    c.text(&explicit_start(2)).await;
    let ready = c.json("ready").await;
    let listed = ready["channels"].as_array().expect("channels in ready");
    assert_eq!(listed.len(), 2);
    assert_eq!(listed[1]["channel"], 1);
    assert_eq!(listed[1]["model_name"], "ARMA(2,1)");
    let chans: Vec<Vec<f64>> = vec![samples(20_000, 1), samples(20_000, 2)];
    let x = interleave(&chans);
    let mut locals = [paper_corrector(), paper_corrector()];
    let mut want_frame = Vec::new();
    for r in random_frames(x.len(), 2, 2000, 4) {
        c.f64s(&x[r.clone()]).await;
        let got = c.reply_f64().await;
        assert_eq!(got.len(), r.len());
        for (k, local) in locals.iter_mut().enumerate() {
            local
                .process_into(&channel(&x[r.clone()], 2, k), &mut want_frame)
                .expect("local");
            assert_eq!(channel(&got, 2, k), want_frame, "channel {k}");
        }
    }
    c.text(r#"{"type":"stop"}"#).await;
    let summary = c.json("summary").await;
    let stats = &summary["stats"];
    assert_eq!(stats["samples_in"], 40_000);
    let per = stats["channels"].as_array().expect("channels in stats");
    assert_eq!(per.len(), 2);
    for (k, local) in locals.iter().enumerate() {
        assert_eq!(
            per[k]["variance_out_nm2"].as_f64(),
            local.variance_out_nm2(),
            "channel {k}"
        );
        assert_eq!(
            per[k]["allan"].as_array().map(Vec::len),
            Some(local.allan().len())
        );
    }
    // The top-level figures are channel 0's.
    assert_eq!(stats["variance_in_nm2"], per[0]["variance_in_nm2"]);
    assert_eq!(stats["allan"], per[0]["allan"]);
    assert_eq!(summary["channels"].as_array().map(Vec::len), Some(2));
}

#[tokio::test]
async fn a_frame_split_inside_a_sample_group_is_refused() {
    let (addr, _hub) = serve(config(), None).await;
    // At once, and after a valid frame.
    for valid_first in [false, true] {
        let mut c = Client::connect(addr).await;
        c.text(&explicit_start(3)).await;
        c.json("ready").await;
        if valid_first {
            c.f64s(&samples(300, 3)).await;
            assert_eq!(c.reply_f64().await.len(), 300);
        }
        c.f64s(&samples(301, 3)).await;
        let (err, close) = c.error_and_close().await;
        assert_eq!(err["code"], "bad_frame_length", "{err}");
        assert_eq!(close, 1007);
        let msg = err["message"].as_str().expect("message");
        assert!(
            msg.contains("301 samples") && msg.contains("3-channel sample groups"),
            "{msg}"
        );
    }
}

#[tokio::test]
async fn the_channel_cap_and_the_memory_budget_hold() {
    // One channel's rings (2 x 196,608 bytes at allan_max_m 1024) and frame buffers fit in
    // 1 MB; eight channels' do not.
    let tight = StreamConfig {
        memory_budget_bytes: 1_000_000,
        ..config()
    };
    let (addr, _hub) = serve(tight, None).await;
    for n in [0, 9] {
        let mut c = Client::connect(addr).await;
        c.text(&explicit_start(n)).await;
        let (err, close) = c.error_and_close().await;
        assert_eq!(err["code"], "bad_start", "{err}");
        assert_eq!(close, 1008);
        assert!(
            err["message"].as_str().unwrap_or("").contains("channels"),
            "{err}"
        );
    }
    let mut c = Client::connect(addr).await;
    c.text(&explicit_start(8)).await;
    let (err, close) = c.error_and_close().await;
    assert_eq!(err["code"], "server_full", "{err}");
    assert_eq!(close, 1013);
    let mut c = Client::connect(addr).await;
    c.text(&explicit_start(1)).await;
    c.json("ready").await;
}

#[tokio::test]
async fn without_channels_the_messages_keep_their_keys() {
    let (addr, _hub) = serve(config(), None).await;
    let mut c = Client::connect(addr).await;
    c.text(&stream_support::explicit_start()).await;
    let ready = c.json("ready").await;
    // serde_json's map is ordered by key; compare as sorted lists.
    let sorted = |v: &serde_json::Value| {
        let mut k: Vec<String> = v.as_object().expect("object").keys().cloned().collect();
        k.sort();
        k
    };
    let want = |k: &[&str]| {
        let mut k: Vec<String> = k.iter().map(|s| s.to_string()).collect();
        k.sort();
        k
    };
    assert_eq!(
        sorted(&ready),
        want(&[
            "type",
            "model",
            "model_name",
            "model_source",
            "form",
            "q_scale",
            "measurement_variance_nm2",
            "offset_nm",
            "restore_offset",
            "output",
            "warmup_samples",
            "warmup_frames",
            "candidates"
        ])
    );
    c.f64s(&samples(1000, 5)).await;
    c.reply_f64().await;
    c.text(r#"{"type":"stop"}"#).await;
    let summary = c.json("summary").await;
    assert_eq!(
        sorted(&summary),
        want(&["type", "stats", "model", "converged_at"])
    );
    assert_eq!(
        sorted(&summary["stats"]),
        want(&[
            "samples_in",
            "samples_out",
            "frames_in",
            "frames_out",
            "samples_held",
            "elapsed_s",
            "variance_in_nm2",
            "variance_out_nm2",
            "allan"
        ])
    );
}

/// Per-channel `auto` warm-up with the drift model: each channel is fitted on its own
/// samples (two beads with different drifts), and each channel's reply is the online filter
/// of the model announced for it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn auto_drift_warms_up_each_channel_on_its_own_samples() {
    let phi = (-2.0 * std::f64::consts::PI * 500.0 / RATE_HZ).exp();
    let n = 60_000;
    let (a, _) = drifting_bead(n, 7, 10.0, phi, 14.0, 1e-2, 1.0);
    let (b, _) = drifting_bead(n, 8, -300.0, phi, 8.0, 1e-3, 0.5);
    let x = interleave(&[a, b]);
    let (addr, _hub) = serve(config(), None).await;
    let mut c = Client::connect(addr).await;
    c.text(
        r#"{"type":"start","rate_hz":100000,"sample_format":"f64le","model":"auto","warmup_samples":30000,
            "kalman":{"method":"drift"},"allan_max_m":1024,"channels":2}"#,
    )
    .await;
    let frames = random_frames(x.len(), 2, 4000, 9);
    let held = frames.iter().take_while(|r| r.start < 60_000).count();
    for r in &frames[..held] {
        c.f64s(&x[r.clone()]).await;
    }
    let ready = c.json("ready").await;
    assert_eq!(ready["warmup_samples"], 30_000);
    assert_eq!(ready["warmup_frames"], held);
    let listed = ready["channels"].as_array().expect("channels");
    let mut locals = Vec::new();
    for (k, entry) in listed.iter().enumerate() {
        let info: DriftModelInfo =
            serde_json::from_value(entry["drift"].clone()).expect("drift model");
        let ss = StructuralStateSpace::new(&info.spec(), &info.params).expect("state space");
        let settings = CorrectorSettings {
            rate_hz: RATE_HZ,
            offset_nm: entry["offset_nm"].as_f64().expect("offset"),
            allan_max_m: 1024,
            ..CorrectorSettings::default()
        };
        locals.push(Corrector::drift(&ss, settings).expect("corrector"));
        assert_eq!(entry["channel"], k);
    }
    assert_eq!(ready["drift"], listed[0]["drift"]);
    let (o0, o1) = (
        listed[0]["offset_nm"].as_f64().unwrap_or(0.0),
        listed[1]["offset_nm"].as_f64().unwrap_or(0.0),
    );
    assert!(
        o0 > -100.0 && o1 < -200.0,
        "offsets {o0} {o1}: each channel's own mean"
    );
    let mut want = Vec::new();
    let mut sent = held;
    for (f, r) in frames.iter().enumerate() {
        if f >= sent {
            c.f64s(&x[r.clone()]).await;
            sent += 1;
        }
        let got = c.reply_f64().await;
        for (k, local) in locals.iter_mut().enumerate() {
            local
                .process_into(&channel(&x[r.clone()], 2, k), &mut want)
                .expect("local");
            assert_eq!(channel(&got, 2, k), want, "frame {f}, channel {k}");
        }
    }
    c.text(r#"{"type":"stop"}"#).await;
    let summary = c.json("summary").await;
    let per = summary["stats"]["channels"].as_array().expect("channels");
    for (k, local) in locals.iter().enumerate() {
        let (d, sd) = local.drift_nm().expect("drift");
        assert_eq!(per[k]["drift_nm"].as_f64(), Some(d), "channel {k}");
        assert_eq!(per[k]["drift_sd_nm"].as_f64(), Some(sd), "channel {k}");
    }
}
