//! Trap calibration where a user meets it: `POST /v1/analyze` with the `calibration` option
//! on a simulated volt trace (the report's `calibration` section against the simulation's
//! truth), a fit range beyond Nyquist refused at submit (422 naming the option), a spectrum
//! with no corner below Nyquist failing the job (422 with the reason), and
//! `driftlab analyze --calibrate` without a bead diameter (one-line error, non-zero exit);
//! the Allan-variance fit and the verdict in the report; too few Allan points refused (422,
//! CLI exit 1); a volt trace without a scale analysed by the CLI in nm through the
//! calibration's Rd (`scale_source: "calibration"`), and refused without calibration; the
//! same through REST: the volt upload without a scale stored in volts, a job without
//! calibration refused at submit (422 `missing-scale`), one with calibration analysed in nm
//! through Rd.

use crate::service_support as support;

use std::process::Command;

use driftlab::analysis::calibration::physics;
use driftlab::analysis::simulate::{CalibrationTrace, simulate_calibration_trace};
use serde_json::{Value, json};
use support::*;

const RATE: f64 = 100_000.0;
const NM_PER_V: f64 = 800.0;

fn truth() -> CalibrationTrace {
    let eta = physics::water_viscosity_pa_s(20.0);
    CalibrationTrace {
        rate_hz: RATE,
        kappa_pn_per_nm: 0.05,
        gamma_kg_per_s: 3.0 * std::f64::consts::PI * eta * 1e-6,
        temperature_k: 20.0 + physics::ZERO_CELSIUS_K,
        nm_per_v: NM_PER_V,
        diode: None,
    }
}

fn escape(text: &str) -> String {
    text.bytes()
        .map(|b| match b {
            b'a'..=b'z' | b'A'..=b'Z' | b'0'..=b'9' | b'-' | b'_' | b'.' => (b as char).to_string(),
            _ => format!("%{b:02X}"),
        })
        .collect()
}

async fn analyze(srv: &TestServer, volts: &[f64], options: &Value) -> reqwest::Response {
    let query = format!(
        "/v1/analyze?rate_hz={RATE}&unit=V&scale_nm_per_v={NM_PER_V}&options={}",
        escape(&options.to_string())
    );
    srv.client
        .post(srv.url(&query))
        .header("content-type", "application/octet-stream")
        .body(f64_bytes(volts))
        .send()
        .await
        .expect("request")
}

#[tokio::test]
async fn a_job_with_calibration_reports_the_trap() {
    let srv = TestServer::start().await;
    let p = truth();
    let volts = simulate_calibration_trace(&p, 1 << 17, 7);
    let options = json!({"calibration": {
        "bead_diameter_um": 1.0, "diode": "none", "aliasing": true,
        "fit_range_hz": [100.0, 45000.0], "bias_correction": true
    }});
    let resp = analyze(&srv, &volts, &options).await;
    assert_eq!(resp.status(), 200);
    let report: Value = resp.json().await.expect("json");
    let c = &report["calibration"];
    assert_eq!(c["scale_source"], "trace", "{c}");
    assert_eq!(c["signal_unit"], "V");
    // Within 5 standard errors of the simulation's truth (a check of the wiring; coverage
    // is tested in the engine's calibration_recovery).
    let near = |got: &Value, se: &Value, want: f64| {
        let (g, s) = (got.as_f64().unwrap(), se.as_f64().unwrap());
        assert!((g - want).abs() <= 5.0 * s, "{g} +- {s} vs {want}");
    };
    near(&c["fc_hz"], &c["fc_std_error"], p.fc_hz());
    near(
        &c["diffusion"],
        &c["diffusion_std_error"],
        p.diffusion_v2_per_s(),
    );
    let s = &c["sensitivity"];
    near(&s["rd_um_per_v"], &s["rd_std_error"], NM_PER_V / 1e3);
    let k = &c["physics"];
    near(
        &k["kappa_pn_per_nm"],
        &k["kappa_std_error"],
        p.kappa_pn_per_nm,
    );
    let a = &c["allan_fit"];
    near(
        &a["kappa_pn_per_nm"],
        &a["kappa_std_error"],
        p.kappa_pn_per_nm,
    );
    near(
        &a["diffusion_nm2_per_s"],
        &a["diffusion_std_error"],
        p.diffusion_v2_per_s() * NM_PER_V * NM_PER_V,
    );
    let v = &c["consistency"];
    assert_eq!(v["kappa"].as_array().unwrap().len(), 3, "{v}");
    assert_eq!(v["comparisons"].as_array().unwrap().len(), 4, "{v}");
    assert!(v["max_z"].as_f64().unwrap() >= 0.0);
    assert!(v["consistent"].is_boolean());
    assert!(
        v["rule"]
            .as_str()
            .unwrap()
            .contains("3 combined standard errors")
    );
    let n = c["spectrum"]["frequency_hz"].as_array().unwrap().len();
    assert!(n > 100);
    assert_eq!(c["spectrum"]["model"].as_array().unwrap().len(), n);
    assert_eq!(c["spectrum"]["residual"].as_array().unwrap().len(), n);
    srv.stop().await;
}

#[tokio::test]
async fn a_fit_range_beyond_nyquist_is_a_422() {
    let srv = TestServer::start().await;
    let volts = simulate_calibration_trace(&truth(), 1 << 14, 1);
    let options =
        json!({"calibration": {"bead_diameter_um": 1.0, "fit_range_hz": [100.0, 60000.0]}});
    let resp = analyze(&srv, &volts, &options).await;
    assert_problem(resp, 422, &["calibration.fit_range_hz", "fs/2 = 50000"]).await;
    let options = json!({"calibration": {"bead_diameter_um": 1.0, "points_per_block": 5000}});
    let resp = analyze(&srv, &volts, &options).await;
    assert_problem(resp, 422, &["calibration.points_per_block", "blocks"]).await;
    srv.stop().await;
}

#[tokio::test]
async fn a_corner_frequency_near_nyquist_fails_the_job_with_a_422() {
    let srv = TestServer::start().await;
    // A stiff trap: fc = 35 kHz at 100 kHz sampling, above a quarter of the rate.
    let p = CalibrationTrace {
        kappa_pn_per_nm: 35_000.0 * std::f64::consts::TAU * truth().gamma_kg_per_s * 1e3,
        ..truth()
    };
    let volts = simulate_calibration_trace(&p, 1 << 16, 3);
    let options =
        json!({"calibration": {"bead_diameter_um": 1.0, "diode": "none", "aliasing": true}});
    let resp = analyze(&srv, &volts, &options).await;
    assert_problem(resp, 422, &["calibration failed", "Nyquist"]).await;
    srv.stop().await;
}

#[test]
fn calibrate_without_a_bead_diameter_is_a_cli_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_driftlab"))
        .args(["analyze", "missing.f64", "--rate-hz", "1000", "--calibrate"])
        .output()
        .expect("run driftlab");
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--bead-diameter-um"), "{stderr}");
}

#[tokio::test]
async fn too_few_allan_points_is_a_422() {
    let srv = TestServer::start().await;
    let volts = simulate_calibration_trace(&truth(), 1 << 14, 1);
    // 2^14 samples at 100 kHz: octave taus to 0.04 s, so from 0.02 s on there are two.
    let options = json!({"calibration": {"bead_diameter_um": 1.0, "allan_min_tau_s": 0.02}});
    let resp = analyze(&srv, &volts, &options).await;
    assert_problem(resp, 422, &["calibration.allan_min_tau_s", "at least 3"]).await;
    srv.stop().await;
}

fn cli_volts(name: &str) -> std::path::PathBuf {
    let dir = temp_dir(name);
    let path = dir.join("volts.f64");
    std::fs::write(
        &path,
        f64_bytes(&simulate_calibration_trace(&truth(), 1 << 17, 11)),
    )
    .expect("write");
    path
}

fn cli(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_driftlab"))
        .args(args)
        .output()
        .expect("run driftlab")
}

#[test]
fn the_cli_calibrates_a_volt_trace_without_a_scale() {
    let path = cli_volts("cli-volts");
    let file = path.to_str().unwrap();
    let rate = RATE.to_string();
    let out = cli(&[
        "analyze",
        file,
        "--rate-hz",
        &rate,
        "--unit",
        "v",
        "--calibrate",
        "--bead-diameter-um",
        "1",
        "--temperature-c",
        "20",
        "--diode",
        "none",
        "--aliasing",
        "--fit-range-hz",
        "100,45000",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let report: Value = serde_json::from_slice(&out.stdout).expect("report");
    let c = &report["calibration"];
    assert_eq!(c["scale_source"], "calibration", "{c}");
    let rd = c["sensitivity"]["rd_um_per_v"].as_f64().unwrap() * 1e3;
    let se = c["sensitivity"]["rd_std_error"].as_f64().unwrap() * 1e3;
    assert!((rd - NM_PER_V).abs() <= 5.0 * se, "{rd} +- {se}");
    // The analysis ran in nm through Rd.
    assert_eq!(report["trace"]["recorded_unit"], "V");
    assert!((report["trace"]["scale_nm_per_v"].as_f64().unwrap() - rd).abs() <= 1e-9 * rd);
    assert!(c["allan_fit"]["kappa_pn_per_nm"].as_f64().unwrap() > 0.0);

    // Without calibration options the same file still needs a scale.
    let out = cli(&["analyze", file, "--rate-hz", &rate, "--unit", "v"]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("scale_nm_per_v"), "{stderr}");
}

#[test]
fn too_few_allan_points_is_a_cli_error() {
    let path = cli_volts("cli-allan");
    let options = path.with_file_name("options.json");
    std::fs::write(
        &options,
        json!({"calibration": {"bead_diameter_um": 1.0, "allan_min_tau_s": 1.0}}).to_string(),
    )
    .expect("write");
    let rate = RATE.to_string();
    let out = cli(&[
        "analyze",
        path.to_str().unwrap(),
        "--rate-hz",
        &rate,
        "--unit",
        "v",
        "--scale-nm-per-v",
        "800",
        "--options",
        options.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("calibration.allan_min_tau_s"), "{stderr}");
}

#[tokio::test]
async fn a_volt_upload_without_a_scale_is_calibrated_by_its_job() {
    let srv = TestServer::start().await;
    let volts = simulate_calibration_trace(&truth(), 1 << 17, 11);
    let resp = srv
        .client
        .post(srv.url(&format!("/v1/traces?rate_hz={RATE}&unit=V")))
        .header("content-type", "application/octet-stream")
        .body(f64_bytes(&volts))
        .send()
        .await
        .expect("upload");
    assert_eq!(resp.status(), 201, "{:?}", resp.text().await);
    let trace: Value = resp.json().await.expect("json");
    assert_eq!(trace["unit"], "V", "{trace}");
    assert!(trace["scale_nm_per_v"].is_null(), "{trace}");
    let id = trace["id"].as_str().unwrap();

    // Stored as recorded: the download is the volts, and says so.
    let raw = srv
        .get(&format!("/v1/traces/{id}/samples?format=f64"))
        .await
        .bytes()
        .await
        .expect("samples");
    assert_eq!(parse_f64(&raw), volts);
    let csv = srv
        .get(&format!("/v1/traces/{id}/samples?format=csv"))
        .await
        .text()
        .await
        .expect("csv");
    assert!(csv.contains("# unit: V"), "{}", &csv[..200.min(csv.len())]);
    assert!(!csv.contains("scale_nm_per_v"));

    // A job that would analyse volts as nm is refused before it is queued.
    let resp = srv
        .client
        .post(srv.url("/v1/jobs"))
        .json(&json!({ "trace_id": id }))
        .send()
        .await
        .expect("submit");
    let problem = assert_problem(resp, 422, &["volts", "calibration", "scale_nm_per_v"]).await;
    assert_eq!(
        problem["type"], "urn:driftlab:problem:missing-scale",
        "{problem}"
    );

    let options = json!({"calibration": {
        "bead_diameter_um": 1.0, "temperature_c": 20.0, "diode": "none", "aliasing": true,
        "fit_range_hz": [100.0, 45000.0], "bias_correction": true
    }});
    let resp = srv
        .client
        .post(srv.url("/v1/jobs"))
        .json(&json!({ "trace_id": id, "options": options }))
        .send()
        .await
        .expect("submit");
    assert_eq!(resp.status(), 202, "{:?}", resp.text().await);
    let job: Value = resp.json().await.expect("json");
    let job_id = job["id"].as_str().unwrap();
    let done = srv.wait_job(job_id).await;
    assert_eq!(done["status"], "done", "{done}");
    let report: Value = srv
        .get(&format!("/v1/jobs/{job_id}/result"))
        .await
        .json()
        .await
        .expect("report");
    let c = &report["calibration"];
    assert_eq!(c["scale_source"], "calibration", "{c}");
    let rd = c["sensitivity"]["rd_um_per_v"].as_f64().unwrap() * 1e3;
    let se = c["sensitivity"]["rd_std_error"].as_f64().unwrap() * 1e3;
    assert!((rd - NM_PER_V).abs() <= 5.0 * se, "{rd} +- {se}");
    assert_eq!(report["trace"]["recorded_unit"], "V");
    assert!((report["trace"]["scale_nm_per_v"].as_f64().unwrap() - rd).abs() <= 1e-9 * rd);
    srv.stop().await;
}
