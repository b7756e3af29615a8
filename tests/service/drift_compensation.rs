//! `compensation.method: "drift"` where a user meets it: `driftlab analyze --method drift`
//! (report section, `--corrected` writing y - d, one-line errors) and the REST API (a trace
//! too short for the model is a 422 naming the option).

use crate::service_support as support;

use std::path::Path;
use std::process::{Command, Output};

use serde_json::{Value, json};
use support::*;

fn driftlab(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_driftlab"))
        .args(args)
        .output()
        .expect("run driftlab")
}

fn path(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

#[test]
fn analyze_with_the_drift_method_reports_the_drift_and_writes_y_minus_d() {
    let dir = temp_dir("drift-cli");
    let input = dir.join("paper.f64");
    let out = driftlab(&[
        "simulate",
        "--preset",
        "paper",
        "--samples",
        "60000",
        "--seed",
        "5",
        "-o",
        path(&input),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let corrected = dir.join("corrected.f64");
    let out = driftlab(&[
        "analyze",
        path(&input),
        "--rate-hz",
        "100000",
        "--method",
        "drift",
        "--corrected",
        path(&corrected),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: Value = serde_json::from_slice(&out.stdout).expect("JSON report");
    assert!(report.get("compensation").is_none(), "no Kalman section");
    assert_eq!(report["options"]["compensation"]["method"], "drift");
    let drift = &report["drift"];
    for field in [
        "diffusion_nm2_per_s",
        "diffusion_nm_per_sqrt_s",
        "drift_variance_share",
        "variance_after_nm2",
        "bead_variance_model_nm2",
    ] {
        assert!(drift[field].as_f64().is_some(), "{field}: {drift}");
    }
    assert_eq!(drift["fit"]["param_names"][1], "sigma2.level");
    assert!(drift["verdict"].as_str().expect("verdict").contains("p = "));
    // The written trace is the one the report describes.
    let written = parse_f64(&std::fs::read(&corrected).expect("corrected"));
    assert_eq!(written.len(), 60_000);
    let n = written.len() as f64;
    let mean = written.iter().sum::<f64>() / n;
    let var = written.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    let reported = drift["variance_after_nm2"].as_f64().unwrap();
    assert!((var / reported - 1.0).abs() < 1e-9, "{var} vs {reported}");
}

#[test]
fn a_trace_too_short_for_the_drift_model_is_a_one_line_error() {
    let dir = temp_dir("drift-short");
    let input = dir.join("short.f64");
    std::fs::write(&input, f64_bytes(&ar1(40, 3))).expect("write");
    let out = driftlab(&[
        "analyze",
        path(&input),
        "--rate-hz",
        "10",
        "--method",
        "drift",
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("compensation.method") && stderr.contains("--method"),
        "{stderr}"
    );
}

#[tokio::test]
async fn a_trace_too_short_for_the_drift_model_is_a_422() {
    let srv = TestServer::start().await;
    let options = json!({"compensation": {"method": "drift", "drift_model": "trend"}});
    let query = format!(
        "/v1/analyze?rate_hz=10&options={}",
        url_escape(&options.to_string())
    );
    let r = srv
        .client
        .post(srv.url(&query))
        .header("content-type", "application/octet-stream")
        .body(f64_bytes(&ar1(40, 4)))
        .send()
        .await
        .expect("request");
    assert_problem(r, 422, &["compensation.method", "40 samples"]).await;
    srv.stop().await;
}

fn url_escape(text: &str) -> String {
    text.bytes()
        .map(|b| match b {
            b'a'..=b'z' | b'A'..=b'Z' | b'0'..=b'9' | b'-' | b'_' | b'.' => (b as char).to_string(),
            _ => format!("%{b:02X}"),
        })
        .collect()
}
