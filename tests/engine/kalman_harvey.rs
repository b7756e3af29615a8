//! The Harvey-form filter against statsmodels 0.15 SARIMAX(2,0,1, measurement_error=True)
//! outputs in tests/data/ref_results.json (`kalman_harvey`): the state-space matrices, the
//! stationary prior, the first 50 filtered/predicted states, innovations and their variances,
//! the log-likelihood, the steady-state gain and innovation variance, and full-series
//! variances. Input: raw z (not demeaned), measurement variance 10 nm^2.

use crate::kalman_support;

use driftlab::analysis::ArmaModel;
use driftlab::analysis::kalman::{KalmanFilter, KalmanOptions, filter};
use driftlab::analysis::state_space::{Form, StateSpace};
use kalman_support::*;
use serde_json::Value;

const TOL: f64 = 1e-9;
/// Values are O(10) nm; near zero the error is taken relative to 1 nm.
const FLOOR: f64 = 1.0;

fn setup() -> (Vec<f64>, Value, StateSpace) {
    let refs = results();
    let kh = refs["kalman_harvey"].clone();
    let p = &kh["params"];
    let model = ArmaModel {
        phi: vec![num(&p["ar.L1"]), num(&p["ar.L2"])],
        theta: vec![num(&p["ma.L1"])],
        sigma2: num(&p["sigma2"]),
    };
    let ss = StateSpace::harvey(&model, num(&p["var.measurement_error"])).expect("harvey");
    (series().z_nm, kh, ss)
}

#[test]
fn state_space_matrices_and_stationary_prior() {
    let (_, kh, ss) = setup();
    assert_eq!(ss.form, Form::Harvey);
    assert_eq!(ss.dim, 2);
    for (a, b) in rows(&ss.transition).iter().zip(matrix(&kh["T"])) {
        assert_all_rel("T", a, &b, 1e-15, 1e-300);
    }
    let loading: Vec<f64> = ss.noise_loading.column(0).iter().copied().collect();
    assert_all_rel("R_select", &loading, &f64s(&kh["R_select"]), 1e-15, 1e-300);
    assert_all_rel("Z", ss.observation.as_slice(), &f64s(&kh["Z"]), 0.0, 1e-300);
    for (a, b) in rows(&ss.state_noise_covariance)
        .iter()
        .zip(matrix(&kh["Q"]))
    {
        assert_all_rel("Q", a, &b, 1e-14, 1e-300);
    }
    for (a, b) in rows(&ss.initial_covariance)
        .iter()
        .zip(matrix(&kh["P0_stationary"]))
    {
        assert_all_rel("P0_stationary", a, &b, 1e-12, 1e-300);
    }
    assert_all_rel(
        "a0",
        ss.initial_state.as_slice(),
        &f64s(&kh["a0"]),
        0.0,
        1e-300,
    );
    assert_eq!(ss.measurement_variance, num(&kh["H"]));
}

#[test]
fn first_50_steps_match() {
    let (z, kh, ss) = setup();
    let mut kf = KalmanFilter::new(&ss, &KalmanOptions::default()).expect("filter");
    let steps: Vec<_> = z[..50].iter().map(|&y| kf.step(y)).collect();
    let col =
        |f: fn(&driftlab::analysis::kalman::Step) -> f64| steps.iter().map(f).collect::<Vec<_>>();
    assert_all_rel(
        "filtered_x",
        &col(|s| s.filtered),
        &f64s(&kh["filtered_x_first50"]),
        TOL,
        FLOOR,
    );
    assert_all_rel(
        "predicted_x",
        &col(|s| s.predicted),
        &f64s(&kh["predicted_x_first50"]),
        TOL,
        FLOOR,
    );
    assert_all_rel(
        "innovation",
        &col(|s| s.innovation),
        &f64s(&kh["innovation_first50"]),
        TOL,
        FLOOR,
    );
    assert_all_rel(
        "innovation_var",
        &col(|s| s.innovation_variance),
        &f64s(&kh["innovation_var_first50"]),
        TOL,
        FLOOR,
    );
}

#[test]
fn batch_run_loglik_steady_state_and_variances() {
    let (z, kh, ss) = setup();
    let mut innov = Vec::new();
    let run = filter(&ss, &z, &KalmanOptions::default(), Some(&mut innov)).expect("filter");
    assert_eq!(run.form, Form::Harvey);
    assert_eq!(run.filtered.len(), z.len());
    assert_eq!(innov.len(), z.len());
    assert_all_rel(
        "batch filtered_x",
        &run.filtered[..50],
        &f64s(&kh["filtered_x_first50"]),
        TOL,
        FLOOR,
    );
    assert_all_rel(
        "batch innovation",
        &innov[..50],
        &f64s(&kh["innovation_first50"]),
        TOL,
        FLOOR,
    );
    assert_all_rel(
        "innovation_variances_head",
        &run.innovation_variances_head,
        &f64s(&kh["innovation_var_first50"]),
        TOL,
        FLOOR,
    );
    assert_rel("llf", run.loglik, num(&kh["llf"]), TOL, 0.0);
    let at = run.converged_at.expect("the gain converges");
    assert!(at < 200, "converged only at {at}");
    eprintln!("converged at sample {at}");
    assert_all_rel(
        "steady_state_gain",
        &run.steady_state_gain,
        &f64s(&kh["steady_state_gain"]),
        TOL,
        1e-300,
    );
    assert_rel(
        "steady_state_S",
        run.steady_state_innovation_variance,
        num(&kh["steady_state_S"]),
        TOL,
        0.0,
    );
    assert_rel(
        "var_filtered_full",
        var_pop(&run.filtered),
        num(&kh["var_filtered_full"]),
        TOL,
        0.0,
    );
    let resid: Vec<f64> = z.iter().zip(&run.filtered).map(|(a, b)| a - b).collect();
    assert_rel(
        "var_z_minus_filtered_full",
        var_pop(&resid),
        num(&kh["var_z_minus_filtered_full"]),
        TOL,
        0.0,
    );
}
