//! The fixed-interval smoother against the exact Gaussian conditional expectation
//! `E[x | y_obs] = Gamma_x[:, obs] (Gamma_x + H I)[obs, obs]^-1 y_obs`, computed by a dense
//! Cholesky solve on autocovariances from the MA(infinity) weights (independent of any
//! state-space code), with and without missing samples.

use crate::kalman_support;

use driftlab::analysis::ArmaModel;
use driftlab::analysis::kalman::{KalmanOptions, smooth};
use driftlab::analysis::state_space::StateSpace;
use kalman_support::*;

/// Solves the symmetric positive definite system `a x = b` (row-major n x n) by Cholesky.
fn cholesky_solve(a: &[f64], b: &[f64], n: usize) -> Vec<f64> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let s: f64 = a[i * n + j] - (0..j).map(|k| l[i * n + k] * l[j * n + k]).sum::<f64>();
            l[i * n + j] = if i == j { s.sqrt() } else { s / l[j * n + j] };
        }
    }
    let mut z = vec![0.0; n];
    for i in 0..n {
        z[i] = (b[i] - (0..i).map(|k| l[i * n + k] * z[k]).sum::<f64>()) / l[i * n + i];
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        x[i] = (z[i] - (i + 1..n).map(|k| l[k * n + i] * x[k]).sum::<f64>()) / l[i * n + i];
    }
    x
}

fn exact_smoother(y: &[f64], gamma: &[f64], h: f64) -> Vec<f64> {
    let obs: Vec<usize> = (0..y.len()).filter(|&k| y[k].is_finite()).collect();
    let n = obs.len();
    let mut a = vec![0.0; n * n];
    for (i, &ti) in obs.iter().enumerate() {
        for (j, &tj) in obs.iter().enumerate() {
            a[i * n + j] = gamma[ti.abs_diff(tj)] + if i == j { h } else { 0.0 };
        }
    }
    let yo: Vec<f64> = obs.iter().map(|&k| y[k]).collect();
    let w = cholesky_solve(&a, &yo, n);
    (0..y.len())
        .map(|t| {
            obs.iter()
                .zip(&w)
                .map(|(&o, wi)| gamma[t.abs_diff(o)] * wi)
                .sum()
        })
        .collect()
}

fn models() -> Vec<(ArmaModel, f64)> {
    vec![
        (
            ArmaModel {
                phi: vec![0.7358, 0.01263],
                theta: vec![0.1592],
                sigma2: 66.5,
            },
            10.0,
        ),
        (
            ArmaModel {
                phi: vec![0.8],
                theta: vec![],
                sigma2: 4.0,
            },
            5.0,
        ),
        (
            ArmaModel {
                phi: vec![0.5, 0.2, -0.1],
                theta: vec![0.3, 0.2, 0.1],
                sigma2: 1.5,
            },
            2.0,
        ),
    ]
}

#[test]
fn smoother_equals_the_exact_conditional_expectation() {
    let n = 400;
    let mut g = Normal::new(31);
    for (i, (model, h)) in models().into_iter().enumerate() {
        let x = simulate_arma(&model.phi, &model.theta, model.sigma2, n, 300 + i as u64);
        let mut y: Vec<f64> = x.iter().map(|v| v + h.sqrt() * g.sample()).collect();
        let gamma = arma_autocov(&model.phi, &model.theta, model.sigma2, n, 6000);
        let ss = StateSpace::harvey(&model, h).unwrap();
        let scale = gamma[0].sqrt();
        let got = smooth(&ss, &y, &KalmanOptions::default()).unwrap();
        assert_all_rel(
            &format!("smoothed {}", model.name()),
            &got,
            &exact_smoother(&y, &gamma, h),
            1e-9,
            scale,
        );
        let full = smooth(
            &ss,
            &y,
            &KalmanOptions {
                steady_state: false,
                ..Default::default()
            },
        )
        .unwrap();
        assert_all_rel("smoothed, full recursion", &full, &got, 1e-12, scale);
        for k in [0, 150, 151, 152, 260, n - 1] {
            y[k] = f64::NAN;
        }
        let got = smooth(&ss, &y, &KalmanOptions::default()).unwrap();
        assert_all_rel(
            &format!("smoothed with gaps {}", model.name()),
            &got,
            &exact_smoother(&y, &gamma, h),
            1e-9,
            scale,
        );
    }
}

#[test]
fn without_measurement_noise_the_smoother_returns_the_data() {
    // P(k+1|k) is singular here; the backward recursion needs no inverse of it.
    let model = ArmaModel {
        phi: vec![0.7358, 0.01263],
        theta: vec![0.1592],
        sigma2: 66.5,
    };
    let ss = StateSpace::harvey(&model, 0.0).unwrap();
    let y = simulate_arma(&model.phi, &model.theta, model.sigma2, 5000, 3);
    let got = smooth(&ss, &y, &KalmanOptions::default()).unwrap();
    assert_all_rel("noise-free smoother", &got, &y, 1e-12, 1.0);
    let ar = ArmaModel {
        phi: vec![0.9, -0.2],
        theta: vec![],
        sigma2: 1.0,
    };
    let y = simulate_arma(&ar.phi, &ar.theta, ar.sigma2, 1000, 4);
    let got = smooth(
        &StateSpace::harvey(&ar, 0.0).unwrap(),
        &y,
        &KalmanOptions::default(),
    )
    .unwrap();
    assert_all_rel("noise-free AR(2) smoother", &got, &y, 1e-12, 1.0);
}
