//! Cross-checks against an independent exact computation: the Durbin-Levinson recursion on
//! autocovariances from the MA(infinity) weights (Brockwell & Davis 1991, sec. 5.2) gives the
//! exact Gaussian likelihood, one-step prediction errors and their variances of any stationary
//! series. Covers state dimensions 1..10 (fixed-size and slice loops, the Kronecker and the
//! doubling Lyapunov solvers), MA-only, non-invertible and near-non-invertible MA parts, and
//! the filter with measurement noise.

use crate::kalman_support;

use driftlab::analysis::ArmaModel;
use driftlab::analysis::kalman::{KalmanOptions, filter};
use driftlab::analysis::likelihood::gaussian_loglik;
use driftlab::analysis::state_space::{StateSpace, is_stationary};
use kalman_support::*;

fn models() -> Vec<ArmaModel> {
    let m = |phi: &[f64], theta: &[f64], sigma2: f64| ArmaModel {
        phi: phi.to_vec(),
        theta: theta.to_vec(),
        sigma2,
    };
    vec![
        m(&[], &[], 3.0),                            // white noise, m = 1
        m(&[0.8], &[], 66.5),                        // m = 1
        m(&[0.7358, 0.01263], &[0.1592], 66.5),      // m = 2
        m(&[], &[0.4, -0.3], 2.0),                   // MA(2), m = 3
        m(&[0.9, -0.13, 0.02], &[], 1.0),            // m = 3
        m(&[0.5, 0.2, -0.1], &[0.3, 0.2, 0.1], 1.5), // m = 4
        m(
            &[0.3, 0.1, 0.1, 0.05, 0.05, 0.05, 0.05, 0.02, 0.02, 0.01],
            &[],
            1.0,
        ), // m = 10
        m(&[0.6], &[0.99], 1.0),                     // near non-invertible
        m(&[0.6], &[2.0], 1.0),                      // non-invertible MA
    ]
}

#[test]
fn loglik_and_residuals_equal_durbin_levinson() {
    let n = 1500;
    for (i, model) in models().iter().enumerate() {
        let x = simulate_arma(&model.phi, &model.theta, model.sigma2, n, 100 + i as u64);
        let gamma = arma_autocov(&model.phi, &model.theta, model.sigma2, n, 6000);
        let (ll_ref, innov_ref, _) = durbin_levinson_loglik(&x, &gamma);
        let mut resid = Vec::new();
        let ll = gaussian_loglik(&x, model, &mut resid).expect("loglik");
        assert_rel(&format!("llf {}", model.name()), ll, ll_ref, 1e-9, 0.0);
        let scale = model.sigma2.sqrt();
        assert_all_rel(
            &format!("residuals {}", model.name()),
            &resid,
            &innov_ref,
            1e-9,
            scale,
        );
    }
}

#[test]
fn non_invertible_ma_has_the_likelihood_of_its_invertible_twin() {
    // theta = 2, sigma2 = 1 and theta = 0.5, sigma2 = 4 have the same autocovariances.
    let x = simulate_arma(&[0.3], &[0.5], 4.0, 5000, 11);
    let mut r = Vec::new();
    let a = gaussian_loglik(
        &x,
        &ArmaModel {
            phi: vec![0.3],
            theta: vec![2.0],
            sigma2: 1.0,
        },
        &mut r,
    )
    .unwrap();
    let b = gaussian_loglik(
        &x,
        &ArmaModel {
            phi: vec![0.3],
            theta: vec![0.5],
            sigma2: 4.0,
        },
        &mut r,
    )
    .unwrap();
    assert_rel("twin llf", a, b, 1e-12, 0.0);
}

#[test]
fn filter_with_measurement_noise_equals_durbin_levinson() {
    // y = x + w with Var w = H: gamma_y(k) = gamma_x(k) + H [k = 0].
    let n = 1200;
    let h: f64 = 10.0;
    let mut g = Normal::new(99);
    for (i, model) in models().iter().enumerate() {
        let x = simulate_arma(&model.phi, &model.theta, model.sigma2, n, 200 + i as u64);
        let y: Vec<f64> = x.iter().map(|v| v + h.sqrt() * g.sample()).collect();
        let mut gamma = arma_autocov(&model.phi, &model.theta, model.sigma2, n, 6000);
        gamma[0] += h;
        let (ll_ref, innov_ref, vars_ref) = durbin_levinson_loglik(&y, &gamma);
        let ss = StateSpace::harvey(model, h).expect("harvey");
        let mut innov = Vec::new();
        let run = filter(&ss, &y, &KalmanOptions::default(), Some(&mut innov)).expect("filter");
        let name = model.name();
        assert_rel(&format!("filter llf {name}"), run.loglik, ll_ref, 1e-9, 0.0);
        assert_all_rel(
            &format!("innovations {name}"),
            &innov,
            &innov_ref,
            1e-9,
            gamma[0].sqrt(),
        );
        assert_all_rel(
            &format!("F head {name}"),
            &run.innovation_variances_head,
            &vars_ref[..50],
            1e-9,
            0.0,
        );
        assert_rel(
            &format!("steady F {name}"),
            run.steady_state_innovation_variance,
            vars_ref[n - 1],
            1e-9,
            0.0,
        );
    }
}

#[test]
fn stationary_covariance_solves_the_lyapunov_equation() {
    for model in models() {
        let ss = StateSpace::harvey(&model, 0.0).expect("harvey");
        let m = ss.dim;
        let (t, p, q) = (
            &ss.transition,
            &ss.initial_covariance,
            &ss.state_noise_covariance,
        );
        let gamma0 = arma_autocov(&model.phi, &model.theta, model.sigma2, 0, 6000)[0];
        assert_rel(
            &format!("P0[0][0] = gamma(0) {}", model.name()),
            p[(0, 0)],
            gamma0,
            1e-12,
            0.0,
        );
        let scale = p.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        for i in 0..m {
            for j in 0..m {
                let tpt: f64 = (0..m)
                    .flat_map(|k| (0..m).map(move |l| (k, l)))
                    .map(|(k, l)| t[(i, k)] * p[(k, l)] * t[(j, l)])
                    .sum();
                let res = (tpt + q[(i, j)] - p[(i, j)]).abs() / scale;
                assert!(
                    res < 1e-13,
                    "{} Lyapunov residual {res:e} at ({i},{j})",
                    model.name()
                );
                assert_eq!(p[(i, j)], p[(j, i)]);
            }
        }
    }
}

#[test]
fn stationarity_test_by_step_down() {
    assert!(is_stationary(&[]));
    assert!(is_stationary(&[0.999]));
    assert!(!is_stationary(&[1.0]));
    assert!(!is_stationary(&[-1.0]));
    // 1 - 1.2 z + 0.5 z^2: complex roots of modulus sqrt(2) > 1.
    assert!(is_stationary(&[1.2, -0.5]));
    // Unit root: 1 - 0.5 z - 0.5 z^2 vanishes at z = 1.
    assert!(!is_stationary(&[0.5, 0.5]));
    assert!(!is_stationary(&[0.5, 0.6]));
    // (1 - 0.9 z)^3 = 1 - 2.7 z + 2.43 z^2 - 0.729 z^3: stationary; (1 - 1.1 z)(1 - 0.5 z)^2 not.
    assert!(is_stationary(&[2.7, -2.43, 0.729]));
    assert!(!is_stationary(&[2.1, -1.35, 0.275]));
    assert!(!is_stationary(&[f64::NAN]));
}
