//! The paper-preset report is frozen: `driftlab analyze` on `driftlab simulate --preset paper
//! --seed 1` (1e7 samples at 100 kHz) must give the committed report
//! `tests/data/report_paper_seed1.json` within 1e-12 relative on every numeric field but the
//! timings, and identical text, booleans and array lengths.
//!
//! The committed report is the output of the release that every statistic in it was checked
//! against its reference (statsmodels, Stable32, the analytic results in the other suites).
//! Refactoring the numerical core (matrix library, kernels, file layout) must not move it;
//! a change that is meant to move a number replaces this file in the same commit and says why.
//!
//! Relative comparison: `|a - b| <= 1e-12 * max(|a|, |b|)`. A field whose reference value is
//! itself rounding noise (a mean of a demeaned series, an exactly-zero coefficient) would fail
//! that for no physical reason, so values below `1e-12` times the largest magnitude in the
//! same array, or below 1e-300 outright, are compared absolutely at that floor instead.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

const RELATIVE: f64 = 1e-12;

fn driftlab(args: &[&str]) -> Vec<u8> {
    let out = Command::new(env!("CARGO_BIN_EXE_driftlab"))
        .args(args)
        .output()
        .expect("run driftlab");
    assert!(
        out.status.success(),
        "driftlab {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

fn reference_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/report_paper_seed1.json")
}

/// The largest magnitude among the numbers directly in an array (the scale of its entries).
fn array_scale(items: &[Value]) -> f64 {
    items
        .iter()
        .filter_map(Value::as_f64)
        .fold(0.0, |m: f64, v| m.max(v.abs()))
}

fn compare(path: &str, got: &Value, want: &Value, scale: f64, failures: &mut Vec<String>) {
    match (got, want) {
        (Value::Object(g), Value::Object(w)) => {
            let mut gk: Vec<_> = g.keys().collect();
            let mut wk: Vec<_> = w.keys().collect();
            gk.sort();
            wk.sort();
            if gk != wk {
                failures.push(format!("{path}: keys {gk:?} != {wk:?}"));
                return;
            }
            for (k, wv) in w {
                compare(&format!("{path}.{k}"), &g[k], wv, 0.0, failures);
            }
        }
        (Value::Array(g), Value::Array(w)) => {
            if g.len() != w.len() {
                failures.push(format!("{path}: length {} != {}", g.len(), w.len()));
                return;
            }
            let scale = array_scale(w);
            for (i, (gv, wv)) in g.iter().zip(w).enumerate() {
                compare(&format!("{path}[{i}]"), gv, wv, scale, failures);
            }
        }
        (Value::Number(_), Value::Number(_)) => {
            let (a, b) = (got.as_f64().unwrap(), want.as_f64().unwrap());
            let magnitude = a.abs().max(b.abs());
            let floor = (RELATIVE * scale).max(1e-300);
            let bound = (RELATIVE * magnitude).max(floor);
            if (a - b).abs() > bound {
                failures.push(format!(
                    "{path}: {a:e} != {b:e} (relative {:.2e})",
                    (a - b).abs() / magnitude
                ));
            }
        }
        _ => {
            if got != want {
                failures.push(format!("{path}: {got} != {want}"));
            }
        }
    }
}

#[test]
fn paper_preset_report_is_unchanged() {
    let dir = std::env::temp_dir().join(format!("driftlab-frozen-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let trace = dir.join("paper1.f64");
    let trace_text = trace.to_str().expect("utf-8 path");
    driftlab(&[
        "simulate", "--preset", "paper", "--seed", "1", "-o", trace_text,
    ]);
    let stdout = driftlab(&["analyze", trace_text, "--rate-hz", "100000"]);
    std::fs::remove_dir_all(&dir).ok();

    let mut got: Value = serde_json::from_slice(&stdout).expect("report is JSON");
    let text = std::fs::read_to_string(reference_path()).expect("committed report");
    let mut want: Value = serde_json::from_str(&text).expect("committed report is JSON");
    for report in [&mut got, &mut want] {
        let object = report.as_object_mut().expect("report object");
        object.remove("timings");
        object.remove("software_version");
        object["trace"]
            .as_object_mut()
            .expect("trace object")
            .remove("source");
    }

    let mut failures = Vec::new();
    compare("report", &got, &want, 0.0, &mut failures);
    assert!(
        failures.is_empty(),
        "{} fields differ from the committed report:\n{}",
        failures.len(),
        failures
            .iter()
            .take(40)
            .cloned()
            .collect::<Vec<_>>()
            .join("\n")
    );
}
