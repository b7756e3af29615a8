//! The Allan-variance fit against tweezepy 1.2.7's maximum-likelihood fit (Lansdorp & Saleh
//! 2012, eq. 17) on the committed real QPD trace in nm (`tests/data/calibration/
//! tweezepy_allan.json`, written by `scripts/reference/calibration_tweezepy.py`):
//! - tweezepy's octave Allan variances are the report's curve of the same trace (1e-9);
//! - fed tweezepy's points and EDFs, the fit returns its stiffness and drag within 2e-5
//!   (tweezepy's Nelder-Mead optimum; its log-likelihood, recomputed here, is tweezepy's and
//!   not above the fit's), and its standard errors within 1 % once tweezepy's
//!   factor 2 on the covariance (`MLEfit`: `cov = 2 H^-1`) is taken out: driftlab's errors
//!   are `sqrt(diag(H^-1))`, the usual inverse observed information.

use std::io::Read;

use driftlab::analysis::allan::{AllanOptions, DataKind, overlapping_adev};
use driftlab::analysis::calibration::allan_fit::normalised_allan_variance;
use driftlab::analysis::calibration::{AllanDetector, AllanSample, fit_allan};
use serde_json::Value;
use statrs::function::gamma::ln_gamma;

fn reference() -> Value {
    let text = std::fs::read_to_string("tests/data/calibration/tweezepy_allan.json").expect("json");
    serde_json::from_str(&text).expect("valid JSON")
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn reference_nm(nm_per_v: f64) -> Vec<f64> {
    let file = std::fs::File::open("tests/data/calibration/reference_spectrum.npz").expect("npz");
    let mut archive = zip::ZipArchive::new(file).expect("zip archive");
    let mut entry = archive.by_name("arr_0.npy").expect("arr_0.npy");
    let mut bytes = Vec::new();
    entry.read_to_end(&mut bytes).expect("inflate");
    let npy = npyz::NpyFile::new(&bytes[..]).expect("npy header");
    npy.into_vec::<f64>()
        .expect("f64 data")
        .iter()
        .map(|v| v * nm_per_v)
        .collect()
}

fn assert_rel(name: &str, got: f64, want: f64, tol: f64) {
    let rel = ((got - want) / want).abs();
    assert!(
        rel <= tol,
        "{name}: got {got}, tweezepy {want}, relative error {rel:.2e} > {tol}"
    );
}

#[test]
fn the_octave_allan_variance_is_tweezepys() {
    let r = reference();
    let rate = r["rate_hz"].as_f64().unwrap();
    let nm = reference_nm(r["nm_per_v"].as_f64().unwrap());
    let curve =
        overlapping_adev(&nm, rate, DataKind::Frequency, &AllanOptions::default()).expect("curve");
    let taus = floats(&r["taus_s"]);
    let avar = floats(&r["allan_variance_nm2"]);
    assert_eq!(curve.points.len(), taus.len());
    for (p, (t, v)) in curve.points.iter().zip(taus.iter().zip(&avar)) {
        assert_rel("tau", p.tau_s, *t, 1e-12);
        assert_rel("Allan variance", p.deviation * p.deviation, *v, 1e-9);
    }
}

#[test]
fn the_fit_of_tweezepys_points_is_tweezepys() {
    let r = reference();
    let rate = r["rate_hz"].as_f64().unwrap();
    let kt_j = r["kt_pn_nm"].as_f64().unwrap() * 1e-21;
    let points: Vec<AllanSample> = floats(&r["taus_s"])
        .iter()
        .zip(floats(&r["allan_variance_nm2"]))
        .zip(floats(&r["edf"]))
        .map(|((t, v), edf)| AllanSample {
            m: (t * rate).round() as usize,
            variance_nm2: v,
            edf,
        })
        .collect();
    let fit = fit_allan(&points, rate, AllanDetector::Integrating, kt_j, None, None).expect("fit");
    let f = &r["fit"];
    assert!(f["converged"].as_bool().unwrap());
    let k = f["k_pn_per_nm"].as_f64().unwrap();
    let g = f["g_pn_s_per_nm"].as_f64().unwrap();
    let kt_pn_nm = r["kt_pn_nm"].as_f64().unwrap();
    // The gamma log-likelihood of the points, tweezepy's `Gamma_Distribution.logpdf` summed:
    // at tweezepy's parameters it is tweezepy's; at the fit's it is at least as high.
    let loglik = |kappa: f64, gamma: f64| -> f64 {
        let tc = gamma / kappa;
        points
            .iter()
            .map(|p| {
                let mu = kt_pn_nm / kappa
                    * normalised_allan_variance(
                        AllanDetector::Integrating,
                        1,
                        p.m as f64 / rate / tc,
                    );
                let k = p.edf / 2.0;
                (k - 1.0) * p.variance_nm2.ln()
                    - k * p.variance_nm2 / mu
                    - k * (mu / k).ln()
                    - ln_gamma(k)
            })
            .sum()
    };
    let theirs = loglik(k, g);
    // Terms of about 1e5 (ln Gamma of shapes up to 2e4) cancel to a few hundred, so the two
    // ln Gamma implementations agree to 1e-8 of the sum, not 1e-9.
    assert_rel(
        "tweezepy's log-likelihood",
        theirs,
        f["loglikelihood"].as_f64().unwrap(),
        1e-8,
    );
    let ours = loglik(fit.kappa_pn_per_nm, kt_pn_nm / fit.diffusion_nm2_per_s);
    assert!(
        ours >= theirs - 1e-9 * theirs.abs(),
        "log-likelihood {ours} below tweezepy's {theirs}"
    );
    // tweezepy's simplex stops within about 1e-5 of the optimum.
    assert_rel("kappa", fit.kappa_pn_per_nm, k, 2e-5);
    assert_rel("D", fit.diffusion_nm2_per_s, kt_pn_nm / g, 2e-5);
    let half = std::f64::consts::FRAC_1_SQRT_2;
    assert_rel(
        "kappa's standard error",
        fit.kappa_std_error,
        f["k_error"].as_f64().unwrap() * half,
        0.01,
    );
    // D = kT / g: the same relative error as g.
    assert_rel(
        "D's relative standard error",
        fit.diffusion_std_error / fit.diffusion_nm2_per_s,
        f["g_error"].as_f64().unwrap() * half / g,
        0.01,
    );
}
