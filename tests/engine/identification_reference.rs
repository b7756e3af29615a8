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
        .map(|l| {
            l.split(',')
                .nth(idx)
                .expect("field")
                .parse()
                .expect("number")
        })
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
    assert!(
        err <= REL,
        "{what}: got {got:e}, want {want:e}, rel err {err:e}"
    );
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
        close(
            fit.sigma2,
            r["yule_walker"][&key]["sigma2"].as_f64().unwrap(),
            &key,
        );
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
        close(
            fit.sigma2,
            r["burg"][&key]["sigma2"].as_f64().unwrap(),
            &key,
        );
    }
    // Burg's PACF is its reflection sequence: the last AR coefficient of each order.
    let pb = floats(&r["pacf_burg"]);
    for (p, &want) in pb.iter().enumerate().take(7).skip(1) {
        let fit = burg(&z, p, true).unwrap();
        close(fit.phi[p - 1], want, &format!("pacf_burg[{p}]"));
    }
}

fn check_hr(series: &[f64], entry: &Value, p: usize, q: usize, unbiased: bool, what: &str) {
    let opts = HannanRissanenOptions {
        unbiased,
        ..Default::default()
    };
    let fit = hannan_rissanen(series, p, q, &opts).unwrap();
    close_all(&fit.model.phi, &floats(&entry["ar"]), &format!("{what} ar"));
    close_all(
        &fit.model.theta,
        &floats(&entry["ma"]),
        &format!("{what} ma"),
    );
    close(
        fit.model.sigma2,
        entry["sigma2"].as_f64().unwrap(),
        &format!("{what} sigma2"),
    );
    assert_eq!(
        fit.initial_ar_order as u64,
        entry["initial_ar_order"].as_u64().unwrap(),
        "{what} L"
    );
    if let Some(applied) = entry.get("step3_applied") {
        assert_eq!(
            fit.bias_corrected,
            applied.as_bool().unwrap(),
            "{what} step 3"
        );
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

#[test]
fn ljung_box_on_mle_residuals_matches_statsmodels() {
    use driftlab::analysis::ArmaModel;
    use driftlab::analysis::likelihood::gaussian_loglik;
    use driftlab::analysis::selection::ljung_box;
    let zd = demeaned(&column("z_nm"));
    let r = reference();
    let mle = &r["mle"]["ARMA(2,1)"];
    let model = ArmaModel {
        phi: floats(&mle["ar"]),
        theta: floats(&mle["ma"]),
        sigma2: mle["sigma2"].as_f64().unwrap(),
    };
    let mut resid = Vec::new();
    let llf = gaussian_loglik(&zd, &model, &mut resid).unwrap();
    close(llf, mle["llf"].as_f64().unwrap(), "llf at the MLE");
    let lb_ref = &r["ljung_box_arma21_mle_resid"];
    close_all(
        &resid[..5],
        &floats(&lb_ref["resid_first5"]),
        "resid_first5",
    );
    let lags: Vec<usize> = floats(&lb_ref["lags"])
        .iter()
        .map(|&v| v as usize)
        .collect();
    assert_eq!(lags, vec![10, 20]);
    let q_want = floats(&lb_ref["Q"]);
    for (df, key) in [(0usize, "p_model_df0"), (3, "p_model_df3")] {
        let lb = ljung_box(&resid, &lags, df);
        let p_want = floats(&lb_ref[key]);
        for (i, t) in lb.iter().enumerate() {
            assert_eq!(t.lag, lags[i]);
            assert_eq!(t.dof, lags[i] - df);
            close(t.q, q_want[i], &format!("Q({})", t.lag));
            close(
                t.p_value.unwrap(),
                p_want[i],
                &format!("{key} at lag {}", t.lag),
            );
        }
    }
    // No degrees of freedom left: no p-value.
    let lb = ljung_box(&resid, &[3], 3);
    assert_eq!(lb[0].dof, 0);
    assert!(lb[0].p_value.is_none());
}

#[test]
fn identify_on_reference_series_reuses_the_reference_estimators() {
    use driftlab::analysis::selection::{SelectionOptions, identify};
    let zd = demeaned(&column("z_nm"));
    let r = reference();
    let mut calls = Vec::new();
    let id = identify(&zd, 1e5, &SelectionOptions::default(), &mut |d, t| {
        calls.push((d, t));
        Ok(())
    })
    .unwrap();
    // Each scored candidate is reported once; the calls while the thread waits repeat the
    // count reached so far.
    calls.dedup();
    calls.retain(|&(d, _)| d > 0);
    assert_eq!(calls, (1..=5).map(|d| (d, 5)).collect::<Vec<_>>());
    let names: Vec<&str> = id.candidates.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["AR(1)", "AR(2)", "AR(3)", "ARMA(1,1)", "ARMA(2,1)"]);
    close_all(
        &id.correlogram.acf[1..21],
        &floats(&r["acf"])[1..],
        "correlogram acf",
    );
    close_all(
        &id.correlogram.pacf[1..21],
        &floats(&r["pacf_ywm"])[1..],
        "correlogram pacf",
    );
    assert_eq!(id.correlogram.acf.len(), 51);
    for c in &id.candidates {
        assert!(c.error.is_none(), "{}: {:?}", c.name, c.error);
        let (est, key) = if c.q == 0 {
            (&r["yule_walker"][format!("AR({})_mle", c.p)], "ar")
        } else {
            (&r["hannan_rissanen"][&c.name], "ar")
        };
        close_all(&c.phi, &floats(&est[key]), &format!("{} phi", c.name));
        close(
            c.sigma2_nm2,
            est["sigma2"].as_f64().unwrap(),
            &format!("{} sigma2", c.name),
        );
        if c.q > 0 {
            close_all(&c.theta, &floats(&est["ma"]), &format!("{} theta", c.name));
        }
        // The exact likelihood at these estimates cannot exceed its maximum (statsmodels'
        // MLE), and for consistent estimators on 20000 samples lies within a few units.
        let llf_max = r["mle"][&c.name]["llf"].as_f64().unwrap();
        assert!(
            c.loglik <= llf_max + 1e-6,
            "{}: {} > {}",
            c.name,
            c.loglik,
            llf_max
        );
        assert!(
            c.loglik > llf_max - 5.0,
            "{}: {} far below {}",
            c.name,
            c.loglik,
            llf_max
        );
        let k = (c.p + c.q + 1) as f64;
        assert_eq!(c.n_params, c.p + c.q + 1);
        close(c.aic, -2.0 * c.loglik + 2.0 * k, "aic");
        close(c.bic, -2.0 * c.loglik + k * (zd.len() as f64).ln(), "bic");
        assert_eq!(c.ljung_box.len(), 2);
    }
}

#[test]
fn hannan_rissanen_from_stored_residuals_matches_statsmodels() {
    use driftlab::analysis::arma::{hannan_rissanen_from_residuals, long_ar_residuals};
    let zd = demeaned(&column("z_nm"));
    let r = reference();
    let acov = autocovariance(&zd, 98, true);
    let long = yule_walker(&acov, 98).unwrap();
    let mut resid = Vec::new();
    long_ar_residuals(&zd, &long.phi, &mut resid).unwrap();
    assert_eq!(resid.len(), zd.len() - 98);
    // e_t = x_t - sum pi_i x_{t-i}, checked directly at a few times.
    for t in [98usize, 99, 12_345, zd.len() - 1] {
        let e = zd[t] - (1..=98).map(|i| long.phi[i - 1] * zd[t - i]).sum::<f64>();
        assert!((resid[t - 98] - e).abs() < 1e-9 * e.abs().max(1.0), "e_{t}");
    }
    for (key, unbiased) in [("ARMA(2,1)", true), ("ARMA(2,1)_unbiased=False", false)] {
        let want = &r["hannan_rissanen"][key];
        let fit = hannan_rissanen_from_residuals(&zd, 2, 1, 98, &resid, unbiased).unwrap();
        close_all(&fit.model.phi, &floats(&want["ar"]), key);
        close_all(&fit.model.theta, &floats(&want["ma"]), key);
        close(fit.model.sigma2, want["sigma2"].as_f64().unwrap(), key);
    }
}
