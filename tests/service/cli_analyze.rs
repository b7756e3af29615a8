//! The `driftlab` binary end to end: `simulate` writes a paper-preset trace in every format,
//! `analyze` reads each one and must give the same report for the same samples; bad input
//! gives a one-line error and a non-zero exit.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn driftlab(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_driftlab"))
        .args(args)
        .output()
        .expect("run driftlab")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("driftlab-cli-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

fn simulate(dir: &Path, file: &str, extra: &[&str]) -> PathBuf {
    let path = dir.join(file);
    let mut args = vec![
        "simulate",
        "--preset",
        "paper",
        "--samples",
        "60000",
        "--seed",
        "5",
        "-o",
    ];
    let path_text = path.to_str().expect("utf-8 path").to_owned();
    args.push(&path_text);
    args.extend_from_slice(extra);
    let out = driftlab(&args);
    assert!(
        out.status.success(),
        "simulate {file}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    path
}

fn analyze(path: &Path, extra: &[&str]) -> Value {
    let mut args = vec!["analyze", path.to_str().expect("utf-8 path")];
    args.extend_from_slice(extra);
    let out = driftlab(&args);
    assert!(
        out.status.success(),
        "analyze {}: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("report is JSON")
}

/// The report without the parts that legitimately differ between runs and files.
fn comparable(mut report: Value) -> Value {
    let object = report.as_object_mut().expect("report object");
    object.remove("timings");
    object["trace"]
        .as_object_mut()
        .expect("trace object")
        .remove("source");
    report
}

#[test]
fn every_format_gives_the_same_report_for_the_same_samples() {
    let dir = temp_dir("formats");
    let f64_report = comparable(analyze(
        &simulate(&dir, "paper.f64", &[]),
        &["--rate-hz", "100000"],
    ));
    let csv_report = comparable(analyze(
        &simulate(&dir, "paper.csv", &["--time-column"]),
        &[],
    ));
    let npy_report = comparable(analyze(
        &simulate(&dir, "paper.npy", &[]),
        &["--rate-hz", "100000"],
    ));
    let json_report = comparable(analyze(&simulate(&dir, "paper.json", &[]), &[]));
    assert_eq!(f64_report, csv_report, "csv differs from raw f64");
    assert_eq!(f64_report, npy_report, "npy differs from raw f64");
    assert_eq!(f64_report, json_report, "json differs from raw f64");

    // f32 stores different (rounded) samples, so it is compared for shape, not equality.
    let f32_report = analyze(&simulate(&dir, "paper.f32", &[]), &["--rate-hz", "100000"]);
    assert_eq!(f32_report["trace"]["samples"], 60000);
    let before = f64_report["compensation"]["variance_before_nm2"]
        .as_f64()
        .expect("variance");
    let before_f32 = f32_report["compensation"]["variance_before_nm2"]
        .as_f64()
        .expect("variance");
    assert!((before - before_f32).abs() / before < 1e-5);

    // Volts with a calibration give the same nm report.
    let volts = simulate(
        &dir,
        "paper_v.f64",
        &["--unit", "V", "--scale-nm-per-v", "250"],
    );
    let volt_report = comparable(analyze(
        &volts,
        &[
            "--rate-hz",
            "100000",
            "--unit",
            "V",
            "--scale-nm-per-v",
            "250",
        ],
    ));
    let variance_v = volt_report["preprocessing"]["moments"]["variance_population_nm2"]
        .as_f64()
        .expect("variance");
    let variance_nm = f64_report["preprocessing"]["moments"]["variance_population_nm2"]
        .as_f64()
        .expect("variance");
    assert!((variance_v - variance_nm).abs() / variance_nm < 1e-12);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn report_has_every_section_and_states_its_conventions() {
    let dir = temp_dir("sections");
    let report = analyze(&simulate(&dir, "paper.f64", &[]), &["--rate-hz", "100000"]);
    for key in [
        "software_version",
        "conventions",
        "options",
        "trace",
        "preprocessing",
        "identification",
        "compensation",
        "allan",
        "timings",
    ] {
        assert!(report.get(key).is_some(), "report lacks {key}");
    }
    assert!(
        report["conventions"]["ma_sign"]
            .as_str()
            .expect("ma_sign")
            .contains("+ sum_j theta_j a(k-j)")
    );
    let candidates = report["identification"]["candidates"]
        .as_array()
        .expect("candidates");
    let names: Vec<&str> = candidates
        .iter()
        .map(|c| c["name"].as_str().expect("name"))
        .collect();
    assert_eq!(names, ["AR(1)", "AR(2)", "AR(3)", "ARMA(1,1)", "ARMA(2,1)"]);
    assert_eq!(report["compensation"]["form"], "paper");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn corrected_trace_is_written_in_the_requested_format() {
    let dir = temp_dir("corrected");
    let input = simulate(&dir, "paper.f64", &[]);
    let out = dir.join("corrected.npy");
    let report = analyze(
        &input,
        &[
            "--rate-hz",
            "100000",
            "--corrected",
            out.to_str().expect("path"),
        ],
    );
    let corrected = driftlab::trace::read_path(
        &out,
        &driftlab::trace::ReadOptions {
            rate_hz: Some(100_000.0),
            ..Default::default()
        },
    )
    .expect("read corrected");
    assert_eq!(corrected.samples.len(), 60000);
    assert_variance_is_the_reported_one(&corrected.samples, &report);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--corrected c.csv` of column `z_nm` of the reference file is headed `t_s,z_nm` (not the
/// file's other column `x_nm`), and reads back, with nothing given, as that channel at the
/// input's rate with the compensated samples.
#[test]
fn corrected_csv_names_the_analysed_channel_and_has_a_time_column() {
    let dir = temp_dir("corrected-csv");
    let out = dir.join("c.csv");
    let reference = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/ref_series.csv");
    let report = analyze(
        &reference,
        &[
            "--column",
            "z_nm",
            "--corrected",
            out.to_str().expect("path"),
        ],
    );
    let text = std::fs::read_to_string(&out).expect("c.csv");
    let header = text.lines().find(|l| !l.starts_with('#')).expect("header");
    assert_eq!(header, "t_s,z_nm", "{}", &text[..200.min(text.len())]);
    let back = driftlab::trace::read_path(&out, &driftlab::trace::ReadOptions::default())
        .expect("driftlab reads its own corrected CSV");
    assert_eq!(back.source.column.as_deref(), Some("z_nm"));
    assert_eq!(
        back.rate_hz,
        report["trace"]["rate_hz"].as_f64().expect("rate")
    );
    assert_eq!(back.samples.len(), 20_000);
    // The time column alone gives the same rate (the `# rate_hz` comment removed).
    let without_rate: String = text
        .lines()
        .filter(|l| !l.starts_with("# rate_hz"))
        .map(|l| format!("{l}\n"))
        .collect();
    let again = driftlab::trace::read(
        without_rate.as_bytes(),
        driftlab::trace::Format::Csv,
        &driftlab::trace::ReadOptions::default(),
    )
    .expect("read without the rate comment");
    assert!(
        (again.rate_hz / back.rate_hz - 1.0).abs() < 1e-9,
        "{}",
        again.rate_hz
    );
    assert_variance_is_the_reported_one(&back.samples, &report);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The variance of `samples` (a corrected trace read back) equals the report's
/// `compensation.variance_after_nm2` within 1e-9 relative.
fn assert_variance_is_the_reported_one(samples: &[f64], report: &Value) {
    let n = samples.len() as f64;
    let mean = samples.iter().sum::<f64>() / n;
    let variance = samples.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
    let reported = report["compensation"]["variance_after_nm2"]
        .as_f64()
        .expect("variance");
    assert!(
        (variance - reported).abs() / reported < 1e-9,
        "{variance} vs {reported}"
    );
}

fn assert_one_line_error(out: &Output, needle: &str) {
    assert!(!out.status.success(), "expected failure");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.trim_end().lines().count(), 1, "one line: {stderr}");
    assert!(stderr.starts_with("driftlab: "), "{stderr}");
    assert!(
        stderr.contains(needle),
        "{stderr:?} should mention {needle:?}"
    );
    assert!(out.stdout.is_empty(), "no report on failure");
}

#[test]
fn bad_input_is_a_one_line_error_with_non_zero_exit() {
    let dir = temp_dir("errors");
    let bad = dir.join("bad.csv");
    let mut text = String::from("x_nm\n");
    for i in 0..100 {
        text.push_str(&format!("{}\n", i as f64 * 0.5));
    }
    text.push_str("1.2.3\n");
    std::fs::write(&bad, text).expect("write");
    assert_one_line_error(
        &driftlab(&["analyze", bad.to_str().expect("path"), "--rate-hz", "1000"]),
        "line 102",
    );

    let missing = dir.join("missing.f64");
    assert_one_line_error(
        &driftlab(&[
            "analyze",
            missing.to_str().expect("path"),
            "--rate-hz",
            "1000",
        ]),
        "missing.f64",
    );

    let odd = dir.join("odd.f64");
    std::fs::write(&odd, vec![0u8; 8 * 100 + 3]).expect("write");
    assert_one_line_error(
        &driftlab(&["analyze", odd.to_str().expect("path"), "--rate-hz", "1000"]),
        "803",
    );

    let good = simulate(&dir, "ok.f64", &[]);
    assert_one_line_error(
        &driftlab(&[
            "analyze",
            good.to_str().expect("path"),
            "--rate-hz",
            "1e5",
            "--candidates",
            "ARMA99",
        ]),
        "ARMA99",
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn options_beyond_their_limits_are_refused_before_any_work() {
    let dir = temp_dir("limits");
    let good = simulate(&dir, "ok.f64", &[]);
    let path = good.to_str().expect("path");
    let run = |extra: &[&str]| {
        let mut args = vec!["analyze", path, "--rate-hz", "1e5"];
        args.extend_from_slice(extra);
        driftlab(&args)
    };
    let out = run(&["--max-lag", "1000000000"]);
    assert_one_line_error(&out, "identification.acf_max_lag");
    assert_one_line_error(&out, "--max-lag");
    assert_one_line_error(&out, "0..=10000");
    assert_one_line_error(&run(&["--q-scale=-1"]), "compensation.q_scale");
    assert_one_line_error(&run(&["--segments", "0"]), "preprocessing.segments");
    assert_one_line_error(&run(&["--confidence", "5"]), "allan.confidence");
    assert_one_line_error(&run(&["--taus", "1,100000"]), "allan.taus");
    assert_one_line_error(&run(&["--deviations", "adev,xdev"]), "xdev");
    let out = run(&["--deviations", "adev,mdev", "--taus", "1,25000"]);
    assert_one_line_error(&out, "allan.taus");
    assert_one_line_error(&out, "mdev");

    let options = dir.join("options.json");
    let phi = vec!["0.001"; 200].join(",");
    std::fs::write(
        &options,
        format!(r#"{{"compensation": {{"model": {{"phi": [{phi}], "theta": [], "sigma2": 1}}}}}}"#),
    )
    .expect("write options");
    let out = run(&["--options", options.to_str().expect("path")]);
    assert_one_line_error(&out, "compensation.model");
    assert_one_line_error(&out, "AR order 200");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_default_job_runs_on_the_shortest_trace_the_readers_accept() {
    let dir = temp_dir("shortest");
    let min = driftlab::trace::DEFAULT_MIN_SAMPLES;
    let samples = |n: usize| -> String {
        (0..n)
            .map(|i| format!("{}\n", ((i * 7919) % 23) as f64 * 0.37 - 4.0))
            .collect()
    };
    let shortest = dir.join("shortest.csv");
    std::fs::write(&shortest, samples(min)).expect("write");
    let report = analyze(&shortest, &["--rate-hz", "100"]);
    assert_eq!(report["trace"]["samples"], min);
    let shorter = dir.join("shorter.csv");
    std::fs::write(&shorter, samples(min - 1)).expect("write");
    assert_one_line_error(
        &driftlab(&[
            "analyze",
            shorter.to_str().expect("path"),
            "--rate-hz",
            "100",
        ]),
        "too few samples",
    );
    let _ = std::fs::remove_dir_all(&dir);
}
