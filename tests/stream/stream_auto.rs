//! `"model": "auto"`: the warm-up identifies the same model as the batch engine on the same
//! samples, the held warm-up frames are answered after `ready` in order (nothing dropped),
//! and the whole stream's output equals the batch filter with that model.
//!
//! The batch side is `analysis::pipeline::run` on the warm-up samples of `simulate`'s paper
//! preset: with default options, and with the start message's `kalman` settings mapped onto
//! the pipeline's compensation options (form, q_scale, measurement noise, output). The stream
//! must select the same model with the same parameters, R and removed mean, answer the
//! warm-up samples with the pipeline's compensated trace, and continue the filter on the
//! pipeline's state space.

use crate::stream_support;

use std::time::Duration;

use driftlab::analysis::kalman::{KalmanOptions, filter};
use driftlab::analysis::pipeline::{
    self, CompensatedOutput, CompensationOptions, Control, Options, Output, Report,
};
use driftlab::analysis::simulate::{paper_preset_with, simulate_bead};
use driftlab::analysis::state_space::{Form, MeasurementNoise};
use driftlab::api::stream::StreamConfig;
use driftlab::trace::{Source, Trace, Unit};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use stream_support::{Client, serve, started};

const WARMUP: usize = 20_000;

fn auto_start(warmup: usize) -> String {
    format!(
        r#"{{"type":"start","rate_hz":100000,"sample_format":"f64le","model":"auto",
             "warmup_samples":{warmup},"allan_max_m":4096}}"#
    )
}

fn pipeline_on(samples: &[f64], options: &Options) -> Output {
    let trace = Trace {
        samples: samples.to_vec(),
        rate_hz: 100_000.0,
        unit: Unit::Nm,
        scale_nm_per_v: None,
        source: Source::default(),
    };
    pipeline::run(&trace, options, &Control::none()).expect("pipeline")
}

/// `ready` names the pipeline's selected model with its parameters, R, mean, form, q_scale.
fn assert_same_model(ready: &serde_json::Value, report: &Report) {
    let model = &report
        .compensation
        .as_ref()
        .expect("Kalman compensation")
        .model;
    assert_eq!(ready["model_name"], report.identification.selected);
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs().max(1e-300);
    let list =
        |k: &str| -> Vec<f64> { serde_json::from_value(ready["model"][k].clone()).expect(k) };
    let (phi, theta) = (list("phi"), list("theta"));
    assert_eq!(phi.len(), model.phi.len());
    assert_eq!(theta.len(), model.theta.len());
    assert!(phi.iter().zip(&model.phi).all(|(a, b)| close(*a, *b)));
    assert!(theta.iter().zip(&model.theta).all(|(a, b)| close(*a, *b)));
    let num = |k: &str| ready[k].as_f64().expect(k);
    assert!(close(
        ready["model"]["sigma2"].as_f64().expect("sigma2"),
        model.sigma2
    ));
    assert!(close(
        num("measurement_variance_nm2"),
        report
            .compensation
            .as_ref()
            .expect("Kalman compensation")
            .measurement_variance_nm2
    ));
    assert!(close(
        num("offset_nm"),
        report.preprocessing.mean_removed_nm
    ));
    assert!(close(
        num("q_scale"),
        report
            .compensation
            .as_ref()
            .expect("Kalman compensation")
            .q_scale
    ));
    assert_eq!(
        ready["form"],
        serde_json::to_value(
            report
                .compensation
                .as_ref()
                .expect("Kalman compensation")
                .form
        )
        .expect("form")
    );
}

fn config() -> StreamConfig {
    StreamConfig {
        stats_interval: Duration::from_millis(200),
        ..StreamConfig::default()
    }
}

#[tokio::test]
async fn auto_identifies_the_batch_model_and_answers_every_warmup_frame() {
    let x = simulate_bead(&paper_preset_with(60_000, 2014)).expect("simulated");
    let (addr, hub) = serve(config(), None).await;
    let mut c = Client::connect(addr).await;
    c.text(&auto_start(WARMUP)).await;

    // Frames of random sizes; no reply until the warm-up is complete.
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut frames: Vec<std::ops::Range<usize>> = Vec::new();
    let mut i = 0;
    while i < x.len() {
        let len = rng.random_range(1..=6000usize).min(x.len() - i);
        frames.push(i..i + len);
        i += len;
    }
    let mut out = Vec::with_capacity(x.len());
    let mut sent = 0;
    let mut ready = None;
    let mut max_held = 0.0f64;
    for f in &frames {
        c.f64s(&x[f.clone()]).await;
        sent += f.len();
        if ready.is_none() && sent < WARMUP {
            // Held: the server must not answer yet.
            let mut text = String::new();
            tokio::time::sleep(Duration::from_millis(5)).await;
            hub.render_metrics(&mut text);
            for l in text
                .lines()
                .filter(|l| l.starts_with("driftlab_stream_samples_held "))
            {
                max_held = max_held.max(
                    l.rsplit(' ')
                        .next()
                        .and_then(|v| v.parse().ok())
                        .unwrap_or(0.0),
                );
            }
            continue;
        }
        if ready.is_none() {
            let r = c.json("ready").await;
            let held = r["warmup_frames"].as_u64().expect("frames") as usize;
            // The replies to the held frames, in order, each of its frame's length.
            for g in &frames[..held] {
                let reply = c.reply_f64().await;
                assert_eq!(reply.len(), g.len());
                out.extend_from_slice(&reply);
            }
            assert_eq!(frames[..held].iter().map(|g| g.len()).sum::<usize>(), sent);
            ready = Some(r);
            continue;
        }
        let reply = c.reply_f64().await;
        assert_eq!(reply.len(), f.len());
        out.extend_from_slice(&reply);
    }
    let ready = ready.expect("ready");
    assert!(
        max_held as usize <= WARMUP,
        "held {max_held} samples before completion"
    );
    assert_eq!(ready["model_source"], "auto");
    assert_eq!(ready["warmup_samples"], WARMUP);

    // The batch pipeline, default options, on the same warm-up samples.
    let batch = pipeline_on(&x[..WARMUP], &Options::default());
    let report = &batch.report;
    let model = &report
        .compensation
        .as_ref()
        .expect("Kalman compensation")
        .model;
    eprintln!(
        "pipeline selected {} {:?}; stream {}",
        report.identification.selected, model, ready["model"]
    );
    assert_same_model(&ready, report);
    assert_eq!(ready["warmup_stationary"], report.preprocessing.stationary);

    // Every sample came back; the warm-up ones are the pipeline's compensated trace, and the
    // rest continue the filter on the pipeline's state space.
    assert_eq!(out.len(), x.len());
    let mean = report.preprocessing.mean_removed_nm;
    let rms = (batch.compensated.iter().map(|v| v * v).sum::<f64>() / WARMUP as f64).sqrt();
    let worst_warmup = out[..WARMUP]
        .iter()
        .zip(&batch.compensated)
        .map(|(a, b)| (a - b).abs() / rms)
        .fold(0.0, f64::max);
    assert!(
        worst_warmup <= 1e-12,
        "warm-up vs pipeline {worst_warmup:e}"
    );
    let shifted: Vec<f64> = x.iter().map(|v| v - mean).collect();
    let whole = filter(
        &report
            .compensation
            .as_ref()
            .expect("Kalman compensation")
            .state_space,
        &shifted,
        &KalmanOptions::default(),
        None,
    )
    .expect("filter");
    let worst = out
        .iter()
        .zip(&whole.filtered)
        .map(|(a, b)| (a - b).abs() / rms)
        .fold(0.0, f64::max);
    assert!(worst <= 1e-12, "stream vs batch filter {worst:e}");

    c.text(r#"{"type":"stop"}"#).await;
    let summary = c.json("summary").await;
    assert_eq!(summary["stats"]["samples_out"], x.len());
    assert_eq!(summary["stats"]["samples_held"], 0);
}

#[tokio::test]
async fn stop_during_the_warmup_identifies_on_what_arrived() {
    let x = simulate_bead(&paper_preset_with(5_000, 7)).expect("simulated");
    let (addr, _hub) = serve(config(), None).await;
    let mut c = Client::connect(addr).await;
    c.text(&auto_start(WARMUP)).await;
    for piece in x.chunks(2_000) {
        c.f64s(piece).await;
    }
    c.text(r#"{"type":"stop"}"#).await;
    let ready = c.json("ready").await;
    assert_eq!(ready["warmup_samples"], 5_000);
    assert_eq!(ready["warmup_frames"], 3);
    let lens: Vec<usize> = [
        c.reply_f64().await,
        c.reply_f64().await,
        c.reply_f64().await,
    ]
    .iter()
    .map(|r| r.len())
    .collect();
    assert_eq!(lens, vec![2_000, 2_000, 1_000]);
    let summary = c.json("summary").await;
    assert_eq!(summary["stats"]["samples_out"], 5_000);
    assert_eq!(summary["model"]["phi"], ready["model"]["phi"]);
}

#[tokio::test]
async fn a_warmup_that_cannot_be_modelled_is_an_error() {
    let (addr, _hub) = serve(config(), None).await;
    let mut bystander = started(addr).await;
    let mut c = Client::connect(addr).await;
    c.text(&auto_start(1_000)).await;
    c.f64s(&[3.0; 1_000]).await;
    let (err, close) = c.error_and_close().await;
    assert_eq!(err["code"], "identification_failed", "{err}");
    assert_eq!(close, 1007);
    let msg = err["message"].as_str().expect("message");
    assert!(msg.contains("1000 warm-up samples"), "{msg}");
    // The other stream is still served.
    bystander.f64s(&[1.0, 2.0, 3.0]).await;
    assert_eq!(bystander.reply_f64().await.len(), 3);
}

#[tokio::test]
async fn kalman_settings_map_onto_the_pipeline_compensation_options() {
    // Harvey form, R estimated on the warm-up, residual output: the same settings given to
    // the pipeline as compensation options give the same model and the same output.
    let x = simulate_bead(&paper_preset_with(30_000, 99)).expect("simulated");
    let (addr, _hub) = serve(config(), None).await;
    let mut c = Client::connect(addr).await;
    c.text(&format!(
        r#"{{"type":"start","rate_hz":100000,"sample_format":"f64le","model":"auto",
             "warmup_samples":{WARMUP},"allan_max_m":1024,
             "kalman":{{"form":"harvey","measurement_noise":"estimated","output":"residual"}}}}"#
    ))
    .await;
    for piece in x.chunks(5_000) {
        c.f64s(piece).await;
    }
    let ready = c.json("ready").await;
    assert_eq!(ready["output"], "residual");
    let mut out = Vec::new();
    while out.len() < x.len() {
        out.extend(c.reply_f64().await);
    }
    let options = Options {
        compensation: CompensationOptions {
            form: Form::Harvey,
            measurement_noise: MeasurementNoise::Estimated,
            output: CompensatedOutput::Residual,
            ..CompensationOptions::default()
        },
        ..Options::default()
    };
    let batch = pipeline_on(&x[..WARMUP], &options);
    assert_same_model(&ready, &batch.report);
    let rms = (batch.compensated.iter().map(|v| v * v).sum::<f64>() / WARMUP as f64).sqrt();
    let worst = out[..WARMUP]
        .iter()
        .zip(&batch.compensated)
        .map(|(a, b)| (a - b).abs() / rms)
        .fold(0.0, f64::max);
    assert!(worst <= 1e-12, "warm-up residual vs pipeline {worst:e}");
    c.text(r#"{"type":"stop"}"#).await;
    let summary = c.json("summary").await;
    assert_eq!(summary["stats"]["samples_out"], x.len());
}
