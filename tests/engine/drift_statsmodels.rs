//! The structural drift model against statsmodels' `UnobservedComponents(level='llevel',
//! autoregressive=1, irregular=True)` on the seeded trace of `tests/data/drift/` (see
//! `tests/data/README.md` and `scripts/reference/drift_uc.py`): the log-likelihood at given
//! parameters under both initialisations, the maximum-likelihood fit, the smoothed level, and
//! the filtered level of the online drift (`tests/data/drift/uc_filtered_level.json`, from
//! `scripts/reference/drift_filtered.py`). Tolerances are issue 17's.

use driftlab::analysis::drift::filter::logliks;
use driftlab::analysis::drift::{
    DriftKind, FitOptions, Initialisation, Params, Spec, StructuralStateSpace, filtered_drift, fit,
    loglik, smooth,
};
use driftlab::analysis::interrupt::Interrupt;
use serde_json::Value;

/// `tests/data/drift/uc_series.npy`: a version 1 header, then little-endian f64.
fn series() -> Vec<f64> {
    let bytes = std::fs::read("tests/data/drift/uc_series.npy").expect("uc_series.npy");
    assert_eq!(&bytes[..6], b"\x93NUMPY");
    let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(&bytes[10..10 + header_len]).expect("header");
    assert!(
        header.contains("'<f8'") && header.contains("False"),
        "{header}"
    );
    bytes[10 + header_len..]
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect()
}

fn reference() -> Value {
    let text = std::fs::read_to_string("tests/data/drift/uc_llevel_ar1.json").expect("json");
    serde_json::from_str(&text).expect("valid JSON")
}

fn level_ar1() -> Spec {
    Spec {
        drift: DriftKind::Level,
        ar_order: 1,
    }
}

/// Parameters from a JSON object keyed by statsmodels' names.
fn params(obj: &Value, spec: &Spec) -> Params {
    let v: Vec<f64> = spec
        .names()
        .iter()
        .map(|n| obj[n].as_f64().unwrap_or_else(|| panic!("missing {n}")))
        .collect();
    Params::from_vec(spec, &v)
}

fn assert_rel(got: f64, want: f64, tol: f64, what: &str) {
    let rel = ((got - want) / want).abs();
    assert!(
        rel <= tol,
        "{what}: got {got:.15e}, want {want:.15e}, relative {rel:e} > {tol:e}"
    );
}

fn ll(spec: &Spec, p: &Params, y: &[f64], init: Initialisation) -> f64 {
    let ss = StructuralStateSpace::new(spec, p).expect("state space");
    loglik(&ss, y, init).expect("loglik").loglik
}

#[test]
fn loglik_at_the_truth_matches_both_initialisations() {
    let (y, r, spec) = (series(), reference(), level_ar1());
    let truth = params(&r["truth"], &spec);
    let approx = r["loglike_at_truth"]["approximate_diffuse"]
        .as_f64()
        .unwrap();
    let exact = r["loglike_at_truth"]["exact_diffuse"].as_f64().unwrap();
    let got = ll(&spec, &truth, &y, Initialisation::ApproximateDiffuse);
    assert_rel(got, approx, 1e-9, "approximate diffuse");
    let got = ll(&spec, &truth, &y, Initialisation::ExactDiffuse);
    assert_rel(got, exact, 1e-9, "exact diffuse");
}

#[test]
fn loglik_at_statsmodels_fit_matches_its_llf() {
    let (y, r, spec) = (series(), reference(), level_ar1());
    let p = params(&r["fit"]["params"], &spec);
    let want = r["fit"]["loglike"].as_f64().unwrap();
    assert_rel(
        ll(&spec, &p, &y, Initialisation::ApproximateDiffuse),
        want,
        1e-9,
        "llf",
    );
}

/// Held to statsmodels' full recursion: its default switch to a frozen covariance fires too
/// early for the slope's tiny variance (see the script's docstring), which moves its default
/// value by about 2.5e-8 relative.
#[test]
fn local_linear_trend_loglik_matches() {
    let (y, r) = (series(), reference());
    let spec = Spec {
        drift: DriftKind::Trend,
        ar_order: 1,
    };
    let t = &r["lltrend_loglike"];
    let p = params(&t["params"], &spec);
    let want = t["loglike_full_recursion"].as_f64().unwrap();
    assert_rel(
        ll(&spec, &p, &y, Initialisation::ApproximateDiffuse),
        want,
        1e-9,
        "lltrend",
    );
    let want = t["exact_diffuse_full_recursion"].as_f64().unwrap();
    assert_rel(
        ll(&spec, &p, &y, Initialisation::ExactDiffuse),
        want,
        1e-9,
        "lltrend exact",
    );
}

#[test]
fn fit_reaches_statsmodels_maximum_and_parameters() {
    let (y, r, spec) = (series(), reference(), level_ar1());
    let options = FitOptions {
        initialisation: Initialisation::ApproximateDiffuse,
        ..FitOptions::default()
    };
    let got = fit(&y, &options, Interrupt::NEVER).expect("fit");
    let llf = r["fit"]["loglike"].as_f64().unwrap();
    assert!(
        got.loglik >= llf - 1e-6 * llf.abs(),
        "maximum {} below statsmodels' {llf}",
        got.loglik
    );
    let want = params(&r["fit"]["params"], &spec).to_vec();
    let bse = params(&r["fit"]["bse"], &spec).to_vec();
    for (((name, g), w), se) in spec
        .names()
        .iter()
        .zip(got.params.to_vec())
        .zip(want)
        .zip(bse)
    {
        let ok = ((g - w) / w).abs() <= 1e-3 || (g - w).abs() <= se;
        assert!(ok, "{name}: got {g:e}, statsmodels {w:e} (se {se:e})");
    }
    // Both are numerical Hessians, of different difference schemes and parametrisations.
    let se = got.standard_errors.expect("standard errors");
    let bse = params(&r["fit"]["bse"], &spec).to_vec();
    for ((name, g), w) in spec.names().iter().zip(se).zip(bse) {
        assert_rel(g, w, 0.01, &format!("standard error of {name}"));
    }
}

#[test]
fn smoothed_level_matches_at_statsmodels_fit() {
    let (y, r, spec) = (series(), reference(), level_ar1());
    let p = params(&r["fit"]["params"], &spec);
    let ss = StructuralStateSpace::new(&spec, &p).unwrap();
    let s = smooth(&ss, &y, true, Interrupt::NEVER).expect("smooth");
    let sl = &r["smoothed_level"];
    let idx = sl["index"].as_array().unwrap();
    let val = sl["value_nm"].as_array().unwrap();
    let var = sl["variance_nm2"].as_array().unwrap();
    let sv = s.drift_variance.as_ref().unwrap();
    let mut worst = 0.0_f64;
    let mut worst_var = 0.0_f64;
    for ((k, v), w) in idx.iter().zip(val).zip(var) {
        let k = k.as_u64().unwrap() as usize;
        worst = worst.max((s.drift[k] - v.as_f64().unwrap()).abs());
        worst_var = worst_var.max(((sv[k] - w.as_f64().unwrap()) / w.as_f64().unwrap()).abs());
    }
    assert!(worst <= 1e-6, "smoothed level off by {worst:e} nm");
    assert!(
        worst_var <= 1e-6,
        "smoothed variance off by {worst_var:e} relative"
    );
}

/// The filtered level `E[level(t) | y(0..=t)]` and its variance at statsmodels' parameters
/// (the level model at its fit, the trend model at the stated parameters), under the same
/// approximate diffuse prior: within 1e-6 nm, as the smoothed level, and 1e-6 relative.
#[test]
fn filtered_level_matches_statsmodels() {
    let y = series();
    let text = std::fs::read_to_string("tests/data/drift/uc_filtered_level.json").expect("json");
    let r: Value = serde_json::from_str(&text).expect("valid JSON");
    for (key, drift) in [("llevel", DriftKind::Level), ("lltrend", DriftKind::Trend)] {
        let spec = Spec { drift, ar_order: 1 };
        let p = params(&r[key]["params"], &spec);
        let ss = StructuralStateSpace::new(&spec, &p).unwrap();
        let f = filtered_drift(&ss, &y, Interrupt::NEVER).expect("filter");
        let idx = r[key]["index"].as_array().unwrap();
        let val = r[key]["value_nm"].as_array().unwrap();
        let var = r[key]["variance_nm2"].as_array().unwrap();
        assert!(idx.len() > 1000, "{key}: {} points", idx.len());
        let mut worst = 0.0_f64;
        let mut worst_var = 0.0_f64;
        for ((k, v), w) in idx.iter().zip(val).zip(var) {
            let k = k.as_u64().unwrap() as usize;
            let (v, w) = (v.as_f64().unwrap(), w.as_f64().unwrap());
            worst = worst.max((f.drift[k] - v).abs());
            worst_var = worst_var.max(((f.variance[k] - w) / w).abs());
        }
        assert!(worst <= 1e-6, "{key}: filtered level off by {worst:e} nm");
        assert!(
            worst_var <= 1e-6,
            "{key}: filtered variance off by {worst_var:e} relative"
        );
    }
}

/// The drift-free model of the likelihood-ratio test (drift variances 0, filtered by the
/// augmented filter of `drift/fixed_drift.rs`) against statsmodels' constant-level and
/// constant-trend models (`level='dconstant' | 'dtrend'`) with an exact diffuse prior.
#[test]
fn drift_free_loglik_and_fit_match_statsmodels_deterministic_drift() {
    let (y, r) = (series(), reference());
    let truth = &r["truth"];
    let at = |name: &str| truth[name].as_f64().unwrap();
    for (key, drift) in [
        ("dconstant", DriftKind::Level),
        ("dtrend", DriftKind::Trend),
    ] {
        let spec = Spec { drift, ar_order: 1 };
        let p = Params {
            sigma2_irregular: at("sigma2.irregular"),
            sigma2_level: 0.0,
            sigma2_trend: (drift == DriftKind::Trend).then_some(0.0),
            sigma2_ar: at("sigma2.ar"),
            ar: vec![at("ar.L1")],
        };
        let want = r["drift_free"][key]["loglike_at_truth"].as_f64().unwrap();
        let got = ll(&spec, &p, &y, Initialisation::ExactDiffuse);
        assert_rel(got, want, 1e-9, key);
    }
    let fitted = fit(&y, &FitOptions::default(), Interrupt::NEVER).expect("fit");
    let sm = &r["drift_free"]["dconstant"]["fit"];
    let llf = sm["loglike"].as_f64().unwrap();
    let got = &fitted.drift_free;
    assert!(
        got.loglik >= llf - 1e-6 * llf.abs(),
        "drift-free maximum {} below statsmodels' {llf}",
        got.loglik
    );
    for (name, g) in [
        ("sigma2.irregular", got.params.sigma2_irregular),
        ("sigma2.ar", got.params.sigma2_ar),
        ("ar.L1", got.params.ar[0]),
    ] {
        let w = sm["params"][name].as_f64().unwrap();
        assert_rel(g, w, 1e-3, &format!("drift-free {name}"));
    }
    assert_eq!(got.params.sigma2_level, 0.0);
}

/// The side-by-side evaluation the fit uses returns, for every model, exactly the value of a
/// single evaluation: level + AR(1) models whose gains converge at different samples (more of
/// them than one pass holds), a trend model, an AR(2), and drift-free models (side by side,
/// and one with a constant slope, alone).
#[test]
fn side_by_side_logliks_equal_single_evaluations() {
    let y = series();
    let mut models = Vec::new();
    for (k, level) in [1e-6, 1e-4, 1e-3, 1e-2, 0.1, 3e-5, 2e-4, 5e-3, 0.03]
        .into_iter()
        .enumerate()
    {
        let p = Params {
            sigma2_irregular: 0.5 + 0.1 * k as f64,
            sigma2_level: level,
            sigma2_trend: None,
            sigma2_ar: 12.0,
            ar: vec![0.97],
        };
        models.push(StructuralStateSpace::new(&level_ar1(), &p).unwrap());
    }
    let other = |drift, ar: Vec<f64>, level, trend| {
        let spec = Spec {
            drift,
            ar_order: ar.len(),
        };
        let p = Params {
            sigma2_irregular: 1.0,
            sigma2_level: level,
            sigma2_trend: trend,
            sigma2_ar: 12.0,
            ar,
        };
        StructuralStateSpace::new(&spec, &p).unwrap()
    };
    models.push(other(DriftKind::Trend, vec![0.97], 1e-4, Some(1e-10)));
    models.push(other(DriftKind::Level, vec![0.6, 0.3], 1e-4, None));
    for noise in [0.5, 1.0, 2.0] {
        let mut free = other(DriftKind::Level, vec![0.97], 0.0, None);
        free.measurement_variance = noise;
        models.push(free);
    }
    models.push(other(DriftKind::Trend, vec![0.97], 0.0, Some(0.0)));
    for init in [
        Initialisation::ExactDiffuse,
        Initialisation::ApproximateDiffuse,
    ] {
        let batch = logliks(&models, &y, init, Interrupt::NEVER);
        for (k, (ss, got)) in models.iter().zip(batch).enumerate() {
            let want = loglik(ss, &y, init).expect("single").loglik;
            assert_eq!(
                got.expect("batched").to_bits(),
                want.to_bits(),
                "model {k} ({init:?})"
            );
        }
    }
}
