//! `likelihood::gaussian_loglik` against statsmodels 0.15 `ARIMA(zd, order=(p,0,q),
//! trend='n')` log-likelihoods and residuals at its MLE parameters (tests/data/ref_results.json).

use crate::kalman_support;

use driftlab::analysis::ArmaModel;
use driftlab::analysis::likelihood::gaussian_loglik;
use kalman_support::*;
use serde_json::Value;

fn model_of(fit: &Value) -> ArmaModel {
    ArmaModel {
        phi: f64s(&fit["ar"]),
        theta: f64s(&fit["ma"]),
        sigma2: num(&fit["sigma2"]),
    }
}

const NAMES: [&str; 5] = ["AR(1)", "AR(2)", "AR(3)", "ARMA(1,1)", "ARMA(2,1)"];

#[test]
fn loglik_matches_statsmodels_on_noisy_series() {
    let zd = demeaned(&series().z_nm);
    let refs = results();
    let mut resid = Vec::new();
    for name in NAMES {
        let fit = &refs["mle"][name];
        let llf = gaussian_loglik(&zd, &model_of(fit), &mut resid).expect("loglik");
        assert_rel(&format!("llf {name}"), llf, num(&fit["llf"]), 1e-9, 0.0);
        assert_eq!(resid.len(), zd.len());
        eprintln!("{name}: llf {llf:.10} ref {:.10}", num(&fit["llf"]));
    }
}

#[test]
fn residuals_match_statsmodels_arma21() {
    let zd = demeaned(&series().z_nm);
    let refs = results();
    let mut resid = Vec::with_capacity(5);
    gaussian_loglik(&zd, &model_of(&refs["mle"]["ARMA(2,1)"]), &mut resid).expect("loglik");
    let want = f64s(&refs["ljung_box_arma21_mle_resid"]["resid_first5"]);
    assert_all_rel("resid_first5", &resid[..5], &want, 1e-9, 0.0);
}

#[test]
fn loglik_matches_statsmodels_on_noise_free_series() {
    let xd = demeaned(&series().x_nm);
    let refs = results();
    let mut resid = Vec::new();
    for name in NAMES {
        let fit = &refs["noise_free_x"]["mle"][name];
        let llf = gaussian_loglik(&xd, &model_of(fit), &mut resid).expect("loglik");
        assert_rel(
            &format!("noise-free llf {name}"),
            llf,
            num(&fit["llf"]),
            1e-9,
            0.0,
        );
    }
}

#[test]
fn rejects_bad_models_and_data() {
    let x = [1.0, -0.5, 0.3, 0.2];
    let mut r = Vec::new();
    let bad = [
        ArmaModel {
            phi: vec![1.0],
            theta: vec![],
            sigma2: 1.0,
        },
        ArmaModel {
            phi: vec![0.5, 0.6],
            theta: vec![],
            sigma2: 1.0,
        },
        ArmaModel {
            phi: vec![f64::NAN],
            theta: vec![],
            sigma2: 1.0,
        },
        ArmaModel {
            phi: vec![0.5],
            theta: vec![f64::INFINITY],
            sigma2: 1.0,
        },
        ArmaModel {
            phi: vec![0.5],
            theta: vec![],
            sigma2: 0.0,
        },
        ArmaModel {
            phi: vec![0.5],
            theta: vec![],
            sigma2: f64::NAN,
        },
    ];
    for m in &bad {
        assert!(gaussian_loglik(&x, m, &mut r).is_err(), "{m:?} accepted");
    }
    let good = ArmaModel {
        phi: vec![0.5],
        theta: vec![0.2],
        sigma2: 1.0,
    };
    assert!(gaussian_loglik(&[], &good, &mut r).is_err());
    assert!(gaussian_loglik(&[1.0, f64::NAN, 2.0], &good, &mut r).is_err());
    assert!(gaussian_loglik(&[1.0, f64::INFINITY], &good, &mut r).is_err());
}
