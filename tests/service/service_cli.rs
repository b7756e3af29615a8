//! The service and the command line agree: a job's report equals `driftlab analyze` on the
//! same file and channels (every field but `timings`), and its compensated trace equals the
//! CLI's `--corrected` output, bit for bit. A binary without a working `analyze` subcommand fails
//! the test.

use crate::service_support as support;

use std::path::Path;
use std::process::Command;

use serde_json::Value;
use support::*;

fn without_timings(mut v: Value) -> Value {
    if let Some(o) = v.as_object_mut() {
        o.remove("timings");
        if let Some(Value::Array(sections)) = o.get_mut("channels") {
            for s in sections {
                if let Some(r) = s.get_mut("report").and_then(Value::as_object_mut) {
                    r.remove("timings");
                }
            }
        }
    }
    v
}

/// The CLI's report on `file` alone (no compensated trace written).
fn cli_json(file: &Path, args: &[&str]) -> Value {
    let output = Command::new(binary())
        .arg("analyze")
        .arg(file)
        .args(args)
        .output()
        .expect("run driftlab analyze");
    assert!(
        output.status.success(),
        "driftlab analyze failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("report JSON on stdout")
}

/// Runs the CLI on `file` and returns (report, compensated samples).
fn cli(file: &Path, args: &[&str], out: &Path) -> (Value, Vec<f64>) {
    let output = Command::new(binary())
        .arg("analyze")
        .arg(file)
        .args(args)
        .arg("--corrected")
        .arg(out)
        .output()
        .expect("run driftlab analyze");
    assert!(
        output.status.success(),
        "driftlab analyze failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let report = serde_json::from_slice(&output.stdout).expect("report JSON on stdout");
    let compensated = parse_f64(&std::fs::read(out).expect("corrected file"));
    (report, compensated)
}

/// Uploads `body` with `query`, runs a job to completion, returns (report, compensated).
async fn service(srv: &TestServer, query: &str, ct: &str, body: Vec<u8>) -> (Value, Vec<f64>) {
    let r = srv
        .client
        .post(srv.url(&format!("/v1/traces{query}")))
        .header("content-type", ct)
        .body(body)
        .send()
        .await
        .expect("upload");
    assert_eq!(r.status(), 201);
    let trace: Value = r.json().await.expect("json");
    let job = srv.submit(trace["id"].as_str().expect("id")).await;
    let id = job["id"].as_str().expect("id");
    let done = srv.wait_job(id).await;
    assert_eq!(done["status"], "done", "{done}");
    let report: Value = srv
        .get(&format!("/v1/jobs/{id}/result"))
        .await
        .json()
        .await
        .expect("json");
    let raw = srv
        .get(&format!("/v1/jobs/{id}/corrected?format=f64"))
        .await
        .bytes()
        .await
        .expect("bytes");
    (report, parse_f64(&raw))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_equals_driftlab_analyze_on_the_same_file() {
    let srv = TestServer::start().await;
    let dir = temp_dir("cli");

    // The reference series as CSV, with its time column giving the rate.
    let csv = Path::new("tests/data/ref_series.csv");
    let (cli_report, cli_out) = cli(csv, &["--column", "z_nm"], &dir.join("ref.f64"));
    let (api_report, api_out) = service(
        &srv,
        "?column=z_nm&name=ref_series.csv",
        "text/csv",
        std::fs::read(csv).expect("csv"),
    )
    .await;
    // The trace keeps both position channels, z_nm (its column) and x_nm, and the job
    // analyses both: its report is the CLI's on both, whose top level is the CLI's on z_nm.
    let both = cli_json(csv, &["--column", "z_nm,x_nm"]);
    assert_eq!(without_timings(api_report.clone()), without_timings(both));
    let mut top = without_timings(api_report);
    top.as_object_mut().expect("report").remove("channels");
    assert_eq!(top, without_timings(cli_report));
    assert_eq!(api_out, cli_out, "compensated trace (CSV input)");

    // A raw f64 file with the rate given.
    let samples = ar1(50_000, 21);
    let raw = dir.join("trace.f64");
    std::fs::write(&raw, f64_bytes(&samples)).expect("write");
    let (cli_report, cli_out) = cli(&raw, &["--rate-hz", "1000"], &dir.join("out.f64"));
    let (api_report, api_out) = service(
        &srv,
        "?rate_hz=1000&name=trace.f64",
        "application/octet-stream",
        f64_bytes(&samples),
    )
    .await;
    assert_eq!(without_timings(api_report), without_timings(cli_report));
    assert_eq!(api_out, cli_out, "compensated trace (f64 input)");
    srv.stop().await;
    let _ = std::fs::remove_dir_all(&dir);
}
