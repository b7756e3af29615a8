//! `"kalman": {"method": "drift"}`: the structural drift model's filtered drift, online.
//!
//! - The online filtered drift equals the batch filter's (`analysis::drift::filtered_drift`,
//!   itself checked against statsmodels in `tests/engine/drift_statsmodels.rs`) bit for bit,
//!   whatever the frame boundaries, and so does the output `y - d(t|t)`.
//! - The `auto` warm-up fits the model on a simulated trace with a known drift; the filtered
//!   drift tracks the truth with the error variance the filter predicts.
//! - Bad input: an explicit ARMA model, a warm-up too short for the fit (at `start`, and cut
//!   short by `stop`), options of the Kalman method.
//!
//! The from_job round trip through the real job store is in `stream_service.rs`.

use crate::stream_support;

use driftlab::analysis::drift::{DriftKind, Params, Spec, StructuralStateSpace, filtered_drift};
use driftlab::analysis::interrupt::Interrupt;
use driftlab::api::stream::StreamConfig;
use driftlab::stream::corrector::{Corrector, CorrectorSettings};
use driftlab::stream::protocol::DriftModelInfo;
use stream_support::{Client, drifting_bead, random_frames, serve};

const RATE_HZ: f64 = 100_000.0;

/// The bead of issue 17's reference: fc = 500 Hz at 100 kHz.
fn phi() -> f64 {
    (-2.0 * std::f64::consts::PI * 500.0 / RATE_HZ).exp()
}

fn drift_corrector(ss: &StructuralStateSpace, offset_nm: f64) -> Corrector {
    let settings = CorrectorSettings {
        rate_hz: RATE_HZ,
        offset_nm,
        allan_max_m: 1024,
        ..CorrectorSettings::default()
    };
    Corrector::drift(ss, settings).expect("drift corrector")
}

/// Streams `y` through `c` in random frames; checks after every frame that the reported
/// drift is the batch filter's at the frame's last sample (plus the offset), bit for bit.
fn stream_and_check(
    c: &mut Corrector,
    y: &[f64],
    batch_drift: &[f64],
    batch_var: &[f64],
    offset: f64,
    seed: u64,
) -> Vec<f64> {
    let mut out = Vec::with_capacity(y.len());
    let mut frame = Vec::new();
    for r in random_frames(y.len(), 1, 5000, seed) {
        let last = r.end - 1;
        c.process_into(&y[r], &mut frame).expect("processes");
        out.extend_from_slice(&frame);
        let (d, sd) = c.drift_nm().expect("a drift after a frame");
        assert_eq!(
            d.to_bits(),
            (batch_drift[last] + offset).to_bits(),
            "sample {last}"
        );
        assert_eq!(
            sd.to_bits(),
            batch_var[last].sqrt().to_bits(),
            "sample {last}"
        );
    }
    out
}

#[test]
fn online_filtered_drift_equals_the_batch_filter_bit_for_bit() {
    let (y, _) = drifting_bead(300_000, 5, 40.0, phi(), 14.0, 1e-3, 1.0);
    let cases = [
        (
            Spec {
                drift: DriftKind::Level,
                ar_order: 1,
            },
            Params {
                sigma2_irregular: 1.0,
                sigma2_level: 1e-3,
                sigma2_trend: None,
                sigma2_ar: 196.0 * (1.0 - phi() * phi()),
                ar: vec![phi()],
            },
        ),
        (
            Spec {
                drift: DriftKind::Trend,
                ar_order: 2,
            },
            Params {
                sigma2_irregular: 0.8,
                sigma2_level: 2e-3,
                sigma2_trend: Some(1e-9),
                sigma2_ar: 11.0,
                ar: vec![1.2, -0.25],
            },
        ),
    ];
    for (k, (spec, params)) in cases.iter().enumerate() {
        let ss = StructuralStateSpace::new(spec, params).expect("state space");
        for offset in [0.0, 37.25] {
            let shifted: Vec<f64> = y.iter().map(|v| v - offset).collect();
            let batch = filtered_drift(&ss, &shifted, Interrupt::NEVER).expect("batch");
            let at = batch.converged_at.expect("the gain converges");
            assert!(at > 1 && at < y.len() / 2, "{spec:?}: converged at {at}");
            let mut c = drift_corrector(&ss, offset);
            let seed = 11 + k as u64;
            let out = stream_and_check(&mut c, &y, &batch.drift, &batch.variance, offset, seed);
            assert_eq!(c.converged_at(), batch.converged_at);
            for (i, ((o, s), d)) in out.iter().zip(&shifted).zip(&batch.drift).enumerate() {
                assert_eq!(o.to_bits(), (s - d).to_bits(), "{spec:?}: output {i}");
            }
        }
    }
}

/// The drift model's module needs no Kalman-method settings: they are refused.
#[test]
fn the_drift_corrector_refuses_kalman_output_settings() {
    let spec = Spec {
        drift: DriftKind::Level,
        ar_order: 1,
    };
    let params = Params {
        sigma2_irregular: 1.0,
        sigma2_level: 1e-3,
        sigma2_trend: None,
        sigma2_ar: 10.0,
        ar: vec![0.9],
    };
    let ss = StructuralStateSpace::new(&spec, &params).expect("state space");
    let settings = CorrectorSettings {
        restore_offset: true,
        ..CorrectorSettings::default()
    };
    assert!(Corrector::drift(&ss, settings).is_err());
}

fn config() -> StreamConfig {
    StreamConfig {
        max_frame_samples: 20_000,
        ..StreamConfig::default()
    }
}

/// The `auto` warm-up on a simulated trace: a random-walk drift of 1e-2 nm^2 per sample
/// (1000 nm^2/s) under issue 17's bead (AR(1), fc 500 Hz, 14 nm) and 1 nm detector noise, a
/// 200,000-sample warm-up, 600,000 samples in all.
///
/// The filtered drift's error against the truth has, in the steady state, the variance the
/// filter states (`drift_sd_nm`) when the model is right. Its errors decorrelate over about
/// `tau = sqrt(S0 / q)` samples (S0 the bead's long-run variance, about 1.2e4 nm^2, q the
/// drift's increment variance: about 1,100 samples), so the 590,000 samples give about
/// 270 independent blocks of 2 tau and the mean squared standardised error has a sampling
/// standard deviation of about sqrt(2 / 270) = 9 %; the fitted parameters add the fit's own
/// error (the drift variance from 2e5 samples, a few per cent). The test accepts 0.7..1.4,
/// more than three of those standard deviations either way.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn auto_warmup_tracks_a_known_drift_within_the_filters_variance() {
    let n = 600_000;
    let warmup = 200_000;
    let (y, truth) = drifting_bead(n, 2026, 120.0, phi(), 14.0, 1e-2, 1.0);
    let (addr, _hub) = serve(config(), None).await;
    let mut c = Client::connect(addr).await;
    c.text(&format!(
        r#"{{"type":"start","rate_hz":{RATE_HZ},"sample_format":"f64le","model":"auto",
            "warmup_samples":{warmup},"kalman":{{"method":"drift"}},"allan_max_m":1024}}"#
    ))
    .await;
    let frames = random_frames(n, 1, 20_000, 3);
    for r in frames.iter().take_while(|r| r.start < warmup) {
        c.f64s(&y[r.clone()]).await;
    }
    let ready = c.json("ready").await;
    assert_eq!(ready["method"], "drift");
    assert_eq!(ready["model_source"], "auto");
    assert_eq!(ready["warmup_samples"], warmup);
    let info: DriftModelInfo = serde_json::from_value(ready["drift"].clone()).expect("drift model");
    assert_eq!(info.drift_model, DriftKind::Level);
    assert_eq!(ready["model_name"], "level + AR(1)");
    assert!(info.drift_free_p_value < 1e-6, "{info:?}");
    let q = info.params.sigma2_level;
    assert!((q / 1e-2 - 1.0).abs() < 0.3, "fitted drift variance {q}");
    let offset = ready["offset_nm"].as_f64().expect("offset");

    // The replies are the announced model's online filter, exactly.
    let ss = StructuralStateSpace::new(&info.spec(), &info.params).expect("state space");
    let mut local = drift_corrector(&ss, offset);
    let mut out = Vec::with_capacity(n);
    let mut want = Vec::new();
    let mut sent = frames.iter().take_while(|r| r.start < warmup).count();
    for (k, r) in frames.iter().enumerate() {
        if k >= sent {
            c.f64s(&y[r.clone()]).await;
            sent += 1;
        }
        let got = c.reply_f64().await;
        local.process_into(&y[r.clone()], &mut want).expect("local");
        assert_eq!(got, want, "frame {k}");
        out.extend_from_slice(&got);
    }
    c.text(r#"{"type":"stop"}"#).await;
    let summary = c.json("summary").await;
    let sd = summary["stats"]["drift_sd_nm"].as_f64().expect("drift sd");
    let last = summary["stats"]["drift_nm"].as_f64().expect("drift");
    // The reply is (y - offset) - level and drift_nm is offset + level: equal to rounding.
    let back = y[n - 1] - out[n - 1];
    assert!(
        (last - back).abs() <= 1e-12 * back.abs().max(1.0),
        "{last} vs {back}"
    );
    assert!(summary["converged_at"].as_u64().is_some(), "{summary}");

    // The filtered drift is the sample minus the reply.
    let skip = 10_000;
    let mse = (skip..n)
        .map(|i| {
            let e = (y[i] - out[i]) - truth[i];
            e * e
        })
        .sum::<f64>()
        / (n - skip) as f64;
    let ratio = mse / (sd * sd);
    assert!(
        (0.7..=1.4).contains(&ratio),
        "mean squared error {mse:.4} nm^2 vs the filter's {:.4} nm^2: ratio {ratio:.3}",
        sd * sd
    );
    // Without the drift removed the error would be the drift's own spread.
    let spread = (skip..n).map(|i| (truth[i] - 120.0).powi(2)).sum::<f64>() / (n - skip) as f64;
    assert!(spread > 100.0 * mse, "drift spread {spread} vs error {mse}");
}

async fn refused(addr: std::net::SocketAddr, start: &str, code: &str, close: u16, needle: &str) {
    let mut c = Client::connect(addr).await;
    c.text(start).await;
    let (err, got) = c.error_and_close().await;
    assert_eq!(err["code"], code, "{err}");
    assert_eq!(got, close, "{err}");
    let msg = err["message"].as_str().expect("message");
    assert!(msg.contains(needle), "{msg}");
}

#[tokio::test]
async fn bad_drift_starts_name_the_problem() {
    let lenient = StreamConfig {
        min_warmup_samples: 20,
        ..config()
    };
    let (addr, _hub) = serve(lenient, None).await;
    for (start, needle) in [
        (
            r#"{"type":"start","rate_hz":1000,"sample_format":"f64le","model":{"phi":[0.5],"sigma2":1},"kalman":{"method":"drift"}}"#,
            "drift-method job",
        ),
        (
            r#"{"type":"start","rate_hz":1000,"sample_format":"f64le","warmup_samples":50,"kalman":{"method":"drift"}}"#,
            "needs at least 64",
        ),
        (
            r#"{"type":"start","rate_hz":1000,"sample_format":"f64le","kalman":{"method":"drift","drift_ar_order":7}}"#,
            "kalman.drift_ar_order",
        ),
        (
            r#"{"type":"start","rate_hz":1000,"sample_format":"f64le","kalman":{"method":"drift","output":"residual"}}"#,
            "kalman.method",
        ),
        (
            r#"{"type":"start","rate_hz":1000,"sample_format":"f64le","kalman":{"drift_model":"trend"}}"#,
            "\"method\": \"drift\" only",
        ),
        (
            r#"{"type":"start","rate_hz":1000,"sample_format":"f64le","kalman":{"method":"wiener"}}"#,
            "wiener",
        ),
    ] {
        refused(addr, start, "bad_start", 1008, needle).await;
    }
    // No job store: from_job says so.
    refused(
        addr,
        r#"{"type":"start","rate_hz":1000,"sample_format":"f64le","model":{"from_job":"j"},"kalman":{"method":"drift"}}"#,
        "unknown_job",
        1008,
        "no job store",
    )
    .await;
}

#[tokio::test]
async fn a_warmup_cut_short_below_the_fits_minimum_fails_with_the_counts() {
    let (addr, _hub) = serve(config(), None).await;
    let mut c = Client::connect(addr).await;
    c.text(r#"{"type":"start","rate_hz":1000,"sample_format":"f64le","warmup_samples":1000,"kalman":{"method":"drift"}}"#)
        .await;
    let (y, _) = drifting_bead(40, 1, 0.0, 0.9, 5.0, 1e-2, 1.0);
    c.f64s(&y).await;
    c.text(r#"{"type":"stop"}"#).await;
    let (err, close) = c.error_and_close().await;
    assert_eq!(err["code"], "identification_failed", "{err}");
    assert_eq!(close, 1007);
    let msg = err["message"].as_str().expect("message");
    assert!(
        msg.contains("fit the drift model on the 40 warm-up samples") && msg.contains("64"),
        "{msg}"
    );
}
