//! The paper-form filter (Wang et al. 2014, eq. 14 as written) against
//! tests/data/ref_results.json `kalman_paper`: A, Q = B (10 sigma_a^2 I) B', R = sigma_a^2,
//! P(-1|-1) = I, and its first 50 filtered values and innovations and full-series variances
//! on raw z.

use crate::kalman_support;

use driftlab::analysis::ArmaModel;
use driftlab::analysis::kalman::{KalmanFilter, KalmanOptions, filter};
use driftlab::analysis::state_space::{Form, MeasurementNoise, StateSpace};
use kalman_support::*;

const TOL: f64 = 1e-9;
const FLOOR: f64 = 1.0;

fn paper_model() -> ArmaModel {
    let refs = results();
    let meta = &refs["meta"];
    ArmaModel {
        phi: f64s(&meta["phi"]),
        theta: vec![num(&meta["theta"])],
        sigma2: num(&meta["sigma_a2"]),
    }
}

#[test]
fn paper_matrices() {
    let refs = results();
    let kp = &refs["kalman_paper"];
    let model = paper_model();
    let r = MeasurementNoise::SigmaA2.resolve(&[], &model).expect("R");
    let ss = StateSpace::paper(&model, 10.0, r).expect("paper");
    assert_eq!(ss.form, Form::Paper);
    for (a, b) in rows(&ss.transition).iter().zip(matrix(&kp["A"])) {
        assert_all_rel("A", a, &b, 0.0, 1e-300);
    }
    for (a, b) in rows(&ss.state_noise_covariance)
        .iter()
        .zip(matrix(&kp["Q"]))
    {
        assert_all_rel("Q", a, &b, 1e-14, 1e-300);
    }
    assert_rel("R", ss.measurement_variance, num(&kp["R"]), 0.0, 0.0);
    // B = [[1, theta], [0, 0]] and the prior at k = 0 is A I A' + Q.
    assert_eq!(
        rows(&ss.noise_loading),
        vec![vec![1.0, 0.1592], vec![0.0, 0.0]]
    );
    let (p1, p2) = (model.phi[0], model.phi[1]);
    let q00 = 10.0 * model.sigma2 * (1.0 + 0.1592f64.powi(2));
    let want = [[p1 * p1 + p2 * p2 + q00, p1], [p1, 1.0]];
    for (got, want) in rows(&ss.initial_covariance).iter().zip(&want) {
        assert_all_rel("P(0|-1)", got, want, 1e-15, 1e-300);
    }
}

#[test]
fn paper_filter_matches_reference() {
    let refs = results();
    let kp = &refs["kalman_paper"];
    let model = paper_model();
    let ss = StateSpace::paper(&model, 10.0, model.sigma2).expect("paper");
    let z = series().z_nm;
    let mut innov = Vec::new();
    let run = filter(&ss, &z, &KalmanOptions::default(), Some(&mut innov)).expect("filter");
    assert_eq!(run.form, Form::Paper);
    assert_all_rel(
        "filtered_x",
        &run.filtered[..50],
        &f64s(&kp["filtered_x_first50"]),
        TOL,
        FLOOR,
    );
    assert_all_rel(
        "innovation",
        &innov[..50],
        &f64s(&kp["innovation_first50"]),
        TOL,
        FLOOR,
    );
    assert_rel(
        "var_filtered_full",
        var_pop(&run.filtered),
        num(&kp["var_filtered_full"]),
        TOL,
        0.0,
    );
    let resid: Vec<f64> = z.iter().zip(&run.filtered).map(|(a, b)| a - b).collect();
    assert_rel(
        "var_z_minus_filtered_full",
        var_pop(&resid),
        num(&kp["var_z_minus_filtered_full"]),
        TOL,
        0.0,
    );
    eprintln!("paper form converged at {:?}", run.converged_at);

    // The step-by-step filter gives the same numbers.
    let mut kf = KalmanFilter::new(&ss, &KalmanOptions::default()).expect("filter");
    let f: Vec<f64> = z[..50].iter().map(|&y| kf.step(y).filtered).collect();
    assert_all_rel(
        "step filtered_x",
        &f,
        &f64s(&kp["filtered_x_first50"]),
        TOL,
        FLOOR,
    );
}

#[test]
fn paper_form_general_orders() {
    // AR(3) and ARMA(1,2): companion dimension max(p, q + 1, 2), B's first row [1, theta..].
    let ar3 = ArmaModel {
        phi: vec![0.9, -0.13, 0.02],
        theta: vec![],
        sigma2: 2.0,
    };
    let ss = StateSpace::paper(&ar3, 10.0, 1.0).expect("paper AR(3)");
    assert_eq!(ss.dim, 3);
    assert_eq!(
        rows(&ss.transition),
        vec![
            vec![0.9, -0.13, 0.02],
            vec![1.0, 0.0, 0.0],
            vec![0.0, 1.0, 0.0]
        ]
    );
    assert_eq!(ss.state_noise_covariance[(0, 0)], 20.0);
    let arma12 = ArmaModel {
        phi: vec![0.5],
        theta: vec![0.3, 0.2],
        sigma2: 1.0,
    };
    let ss = StateSpace::paper(&arma12, 10.0, 1.0).expect("paper ARMA(1,2)");
    assert_eq!(ss.dim, 3);
    assert_eq!(rows(&ss.noise_loading)[0], vec![1.0, 0.3, 0.2]);
    assert_rel(
        "Q00",
        ss.state_noise_covariance[(0, 0)],
        10.0 * (1.0 + 0.09 + 0.04),
        1e-15,
        0.0,
    );
    assert!(StateSpace::paper(&arma12, -1.0, 1.0).is_err());
    assert!(StateSpace::paper(&arma12, 10.0, f64::NAN).is_err());
}
