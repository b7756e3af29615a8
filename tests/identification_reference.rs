//! Identification numerics against statsmodels 0.15 results on the reference series
//! (`tests/data/ref_results.json`, computed on column `z_nm`, and `noise_free_x` on `x_nm`,
//! of `tests/data/ref_series.csv`). Every comparison is 1e-8 relative.

use driftlab::analysis::ar::{burg, yule_walker};
use driftlab::analysis::arma::{HannanRissanenOptions, hannan_rissanen};
use driftlab::analysis::correlation::{acf, autocovariance, pacf};
use serde_json::Value;

const REL: f64 = 1e-8;

fn data_path(name: &str) -> String {
    format!("{}/tests/data/{name}", env!("CARGO_MANIFEST_DIR"))
}

/// Column `name` of the reference CSV (header `k,t_s,z_nm,x_nm`).
fn column(name: &str) -> Vec<f64> {
    let text = std::fs::read_to_string(data_path("ref_series.csv")).expect("ref_series.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let idx = header.iter().position(|h| *h == name).expect("column");
    lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split(',').nth(idx).expect("field").parse().expect("number"))
        .collect()
}

fn reference() -> Value {
    let text = std::fs::read_to_string(data_path("ref_results.json")).expect("ref_results.json");
    serde_json::from_str(&text).expect("valid JSON")
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn demeaned(x: &[f64]) -> Vec<f64> {
    let mean = x.iter().sum::<f64>() / x.len() as f64;
    x.iter().map(|v| v - mean).collect()
}

fn close(got: f64, want: f64, what: &str) {
    let err = (got - want).abs() / want.abs().max(1e-300);
    assert!(err <= REL, "{what}: got {got:e}, want {want:e}, rel err {err:e}");
}

fn close_all(got: &[f64], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        close(*g, *w, &format!("{what}[{i}]"));
    }
}

#[test]
fn acf_matches_statsmodels() {
    let z = column("z_nm");
    let r = reference();
    let want = floats(&r["acf"]);
    let got = acf(&z, 20).unwrap();
    close_all(&got[1..], &want[1..], "acf");
    assert_eq!(got[0], 1.0);
    // biased autocovariance c_0 equals the population variance
    let c = autocovariance(&z, 2, true);
    close(c[0], r["descriptive"]["var_pop"].as_f64().unwrap(), "c0");
}

#[test]
fn pacf_ywm_matches_statsmodels() {
    let z = column("z_nm");
    let r = reference();
    let want = floats(&r["pacf_ywm"]);
    let got = pacf(&acf(&z, 20).unwrap());
    assert_eq!(got[0], 1.0);
    close_all(&got[1..], &want[1..], "pacf_ywm");
}

#[test]
fn noise_free_acf_matches_statsmodels() {
    let x = column("x_nm");
    let r = reference();
    let want = floats(&r["noise_free_x"]["acf"]);
    let got = acf(&x, 20).unwrap();
    close_all(&got[1..], &want[1..], "noise_free acf");
}

#[test]
fn yule_walker_mle_matches_statsmodels() {
    let z = column("z_nm");
    let r = reference();
    let acov = autocovariance(&z, 3, true);
    for p in 1..=3 {
        let key = format!("AR({p})_mle");
        let fit = yule_walker(&acov, p).unwrap();
        close_all(&fit.phi, &floats(&r["yule_walker"][&key]["ar"]), &key);
        close(fit.sigma2, r["yule_walker"][&key]["sigma2"].as_f64().unwrap(), &key);
    }
}

#[test]
fn burg_matches_statsmodels() {
    let z = column("z_nm");
    let r = reference();
    for p in 1..=3 {
        let key = format!("AR({p})");
        let fit = burg(&z, p, true).unwrap();
        close_all(&fit.phi, &floats(&r["burg"][&key]["ar"]), &key);
        close(fit.sigma2, r["burg"][&key]["sigma2"].as_f64().unwrap(), &key);
    }
    // Burg's PACF is its reflection sequence: the last AR coefficient of each order.
    let pb = floats(&r["pacf_burg"]);
    for p in 1..=6 {
        let fit = burg(&z, p, true).unwrap();
        close(fit.phi[p - 1], pb[p], &format!("pacf_burg[{p}]"));
    }
}

fn check_hr(series: &[f64], entry: &Value, p: usize, q: usize, unbiased: bool, what: &str) {
    let opts = HannanRissanenOptions {
        unbiased,
        ..Default::default()
    };
    let fit = hannan_rissanen(series, p, q, &opts).unwrap();
    close_all(&fit.model.phi, &floats(&entry["ar"]), &format!("{what} ar"));
    close_all(&fit.model.theta, &floats(&entry["ma"]), &format!("{what} ma"));
    close(fit.model.sigma2, entry["sigma2"].as_f64().unwrap(), &format!("{what} sigma2"));
    assert_eq!(
        fit.initial_ar_order as u64,
        entry["initial_ar_order"].as_u64().unwrap(),
        "{what} L"
    );
    if let Some(applied) = entry.get("step3_applied") {
        assert_eq!(fit.bias_corrected, applied.as_bool().unwrap(), "{what} step 3");
    }
}

#[test]
fn hannan_rissanen_matches_statsmodels() {
    let zd = demeaned(&column("z_nm"));
    let r = reference();
    let hr = &r["hannan_rissanen"];
    for (p, q) in [(1, 1), (2, 1)] {
        let key = format!("ARMA({p},{q})");
        check_hr(&zd, &hr[&key], p, q, true, &key);
        let key_b = format!("{key}_unbiased=False");
        check_hr(&zd, &hr[&key_b], p, q, false, &key_b);
    }
}

#[test]
fn noise_free_hannan_rissanen_matches_statsmodels() {
    let xd = demeaned(&column("x_nm"));
    let r = reference();
    let hr = &r["noise_free_x"]["hannan_rissanen"];
    for (p, q) in [(1, 1), (2, 1)] {
        let key = format!("ARMA({p},{q})");
        check_hr(&xd, &hr[&key], p, q, true, &key);
    }
}
