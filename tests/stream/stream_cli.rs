//! `driftlab stream FILE --url ... -o OUT` against a live server on a loopback port: the
//! written output equals the batch filter on the file's samples, for a given model (f64
//! frames, as fast as possible) and for `auto` (f32 frames, paced).

use crate::stream_support;

use clap::Parser;
use driftlab::analysis::ArmaModel;
use driftlab::analysis::kalman::{KalmanOptions, filter};
use driftlab::analysis::simulate::{paper_preset_with, simulate_bead};
use driftlab::analysis::state_space::StateSpace;
use driftlab::api::stream::StreamConfig;
use driftlab::cli::stream::{StreamArgs, run};
use driftlab::trace::{Format, ReadOptions, WriteOptions, read_path, write_path};

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: StreamArgs,
}

/// Serves the stream route from its own runtime thread; returns the URL.
fn server() -> String {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Runtime::new().expect("runtime");
        rt.block_on(async move {
            let (addr, _hub) = stream_support::serve(StreamConfig::default(), None).await;
            tx.send(addr).expect("send addr");
            std::future::pending::<()>().await;
        });
    });
    format!("ws://{}/v1/stream", rx.recv().expect("addr"))
}

fn temp(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("driftlab-stream-cli-{}-{name}", std::process::id()))
}

#[test]
fn stream_command_writes_the_batch_compensation() {
    let url = server();
    let x = simulate_bead(&paper_preset_with(50_000, 3)).expect("simulated");
    let input = temp("in.f64");
    let output = temp("out.f64");
    write_path(
        &input,
        &x,
        100_000.0,
        Some(Format::F64),
        &WriteOptions::default(),
    )
    .expect("write");
    let model = r#"{"phi":[0.7358,0.01263],"theta":[0.1592],"sigma2":66.514614584784}"#;
    let cli = Cli::parse_from([
        "driftlab-stream",
        input.to_str().expect("path"),
        "--url",
        &url,
        "--sample-rate-hz",
        "100000",
        "--rate",
        "max",
        "--format",
        "f64le",
        "--frame-samples",
        "3000",
        "--model",
        model,
        "-o",
        output.to_str().expect("path"),
    ]);
    assert_eq!(run(cli.args), 0);
    let opts = ReadOptions {
        rate_hz: Some(100_000.0),
        ..ReadOptions::default()
    };
    let got = read_path(&output, &opts).expect("output").samples;
    let m = ArmaModel {
        phi: vec![0.7358, 0.01263],
        theta: vec![0.1592],
        sigma2: 66.514614584784,
    };
    let ss = StateSpace::paper(&m, 10.0, m.sigma2).expect("ss");
    let want = filter(&ss, &x, &KalmanOptions::default(), None)
        .expect("filter")
        .filtered;
    assert_eq!(got.len(), want.len());
    let rms = (want.iter().map(|v| v * v).sum::<f64>() / want.len() as f64).sqrt();
    let worst = got
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs() / b.abs().max(rms))
        .fold(0.0, f64::max);
    assert!(worst <= 1e-12, "{worst:e}");
    let _ = std::fs::remove_file(&input);
    let _ = std::fs::remove_file(&output);
}

#[test]
fn stream_command_auto_with_f32_frames_answers_every_sample() {
    let url = server();
    let x = simulate_bead(&paper_preset_with(30_000, 4)).expect("simulated");
    let input = temp("auto.f64");
    let output = temp("auto-out.f32");
    write_path(
        &input,
        &x,
        100_000.0,
        Some(Format::F64),
        &WriteOptions::default(),
    )
    .expect("write");
    let cli = Cli::parse_from([
        "driftlab-stream",
        input.to_str().expect("path"),
        "--url",
        &url,
        "--sample-rate-hz",
        "100000",
        "--rate",
        "1000000",
        "--warmup-samples",
        "10000",
        "--frame-samples",
        "1024",
        "-o",
        output.to_str().expect("path"),
    ]);
    assert_eq!(run(cli.args), 0);
    let opts = ReadOptions {
        rate_hz: Some(100_000.0),
        ..ReadOptions::default()
    };
    let got = read_path(&output, &opts).expect("output").samples;
    assert_eq!(got.len(), x.len());
    assert!(got.iter().all(|v| v.is_finite()));
    let _ = std::fs::remove_file(&input);
    let _ = std::fs::remove_file(&output);
}

#[test]
fn stream_command_reports_a_refused_stream() {
    let url = server();
    let input = temp("bad.f64");
    let output = temp("bad-out.f64");
    write_path(
        &input,
        &[1.0; 100],
        100.0,
        Some(Format::F64),
        &WriteOptions::default(),
    )
    .expect("write");
    let cli = Cli::parse_from([
        "driftlab-stream",
        input.to_str().expect("path"),
        "--url",
        &url,
        "--sample-rate-hz",
        "100",
        "--model",
        "from_job:unknown",
        "-o",
        output.to_str().expect("path"),
    ]);
    assert_eq!(run(cli.args), 1);
    assert!(!output.exists());
    let _ = std::fs::remove_file(&input);
}
