//! `simulate_arma` against analytic ARMA moments, reproducibility and input validation.

use crate::simulate_common;

use driftlab::analysis::simulate::simulate_arma;
use driftlab::analysis::{AnalysisError, ArmaModel};
use simulate_common::{acf, acf_se, assert_within, autocov, variance_se};

/// psi-weights of the "+" form: x = sum psi_i a(k-i), psi_0 = 1,
/// psi_i = theta_i + sum_j phi_j psi_{i-j}.
fn psi_weights(m: &ArmaModel, count: usize) -> Vec<f64> {
    let mut psi = vec![0.0; count];
    psi[0] = 1.0;
    for i in 1..count {
        let mut v = m.theta.get(i - 1).copied().unwrap_or(0.0);
        for (j, phi) in m.phi.iter().enumerate() {
            if i > j {
                v += phi * psi[i - 1 - j];
            }
        }
        psi[i] = v;
    }
    psi
}

/// Theoretical autocovariance gamma_k = sigma2 sum_i psi_i psi_{i+k}.
fn theoretical_autocov(m: &ArmaModel, max_lag: usize) -> Vec<f64> {
    let psi = psi_weights(m, 4000);
    (0..=max_lag)
        .map(|k| m.sigma2 * (0..psi.len() - k).map(|i| psi[i] * psi[i + k]).sum::<f64>())
        .collect()
}

fn paper_arma21() -> ArmaModel {
    ArmaModel {
        phi: vec![0.7358, 0.01263],
        theta: vec![0.1592],
        sigma2: 66.514614584784,
    }
}

#[test]
fn same_seed_same_output_different_seed_different() {
    let m = paper_arma21();
    let a = simulate_arma(&m, 5000, 11, 100).unwrap();
    let b = simulate_arma(&m, 5000, 11, 100).unwrap();
    let c = simulate_arma(&m, 5000, 12, 100).unwrap();
    assert_eq!(a.len(), 5000);
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
    assert!(a.iter().zip(&c).filter(|(x, y)| x != y).count() > 4990);
    // The burn-in is a prefix of one innovation stream: the output is its tail.
    let longer = simulate_arma(&m, 5100, 11, 0).unwrap();
    assert!(
        a.iter()
            .zip(&longer[100..])
            .all(|(x, y)| x.to_bits() == y.to_bits())
    );
}

#[test]
fn ar1_variance_and_autocorrelation() {
    // AR(1), phi = 0.8, sigma2 = 1: variance 1/(1 - 0.64), rho_k = 0.8^k.
    let phi: f64 = 0.8;
    let m = ArmaModel {
        phi: vec![phi],
        theta: vec![],
        sigma2: 1.0,
    };
    let n = 1_000_000;
    let x = simulate_arma(&m, n, 2024, 1000).unwrap();
    let var = 1.0 / (1.0 - phi * phi);
    let c = autocov(&x, 2);
    let r = acf(&x, 2);
    let cov = |j: usize| var * phi.powi(j as i32);
    let rho = |j: usize| phi.powi(j as i32);
    assert_within("AR(1) variance", c[0], var, variance_se(cov, n, 400), 4.0);
    assert_within("AR(1) r1", r[1], 0.8, acf_se(rho, 1, n, 400), 4.0);
    assert_within("AR(1) r2", r[2], 0.64, acf_se(rho, 2, n, 400), 4.0);
}

#[test]
fn paper_arma21_variance_and_acf_in_plus_convention() {
    let m = paper_arma21();
    let gamma = theoretical_autocov(&m, 400);
    // The reference value: sigma2 = 66.514614584784 was chosen to make var(x) = 188.90.
    assert!(
        (gamma[0] - 188.90).abs() < 1e-6,
        "analytic variance {}",
        gamma[0]
    );
    let rho1 = gamma[1] / gamma[0];
    // "+" convention (docs/method.md): lag 1 ~0.802; the "-" form would give ~0.65.
    assert!((rho1 - 0.802).abs() < 0.002, "analytic rho1 {rho1}");

    let n = 1_000_000;
    let x = simulate_arma(&m, n, 7, 2000).unwrap();
    let c = autocov(&x, 2);
    let r = acf(&x, 2);
    let rho = |j: usize| gamma[j.min(400)] / gamma[0];
    assert_within(
        "ARMA(2,1) variance",
        c[0],
        gamma[0],
        variance_se(|j| gamma[j.min(400)], n, 400),
        4.0,
    );
    assert_within("ARMA(2,1) r1", r[1], rho(1), acf_se(rho, 1, n, 400), 4.0);
    assert_within("ARMA(2,1) r2", r[2], rho(2), acf_se(rho, 2, n, 400), 4.0);
}

#[test]
fn ma1_autocorrelation_cuts_off() {
    // MA(1), theta = +0.5: rho_1 = theta / (1 + theta^2) = 0.4, rho_2 = 0.
    let m = ArmaModel {
        phi: vec![],
        theta: vec![0.5],
        sigma2: 2.0,
    };
    let n = 500_000;
    let x = simulate_arma(&m, n, 3, 1).unwrap();
    let c = autocov(&x, 2);
    let r = acf(&x, 2);
    let rho = |j: usize| match j {
        0 => 1.0,
        1 => 0.4,
        _ => 0.0,
    };
    let cov = |j: usize| 2.0 * 1.25 * rho(j);
    assert_within("MA(1) variance", c[0], 2.5, variance_se(cov, n, 3), 4.0);
    assert_within("MA(1) r1", r[1], 0.4, acf_se(rho, 1, n, 3), 4.0);
    assert_within("MA(1) r2", r[2], 0.0, acf_se(rho, 2, n, 3), 4.0);
}

#[test]
fn empty_and_white_cases() {
    let white = ArmaModel {
        phi: vec![],
        theta: vec![],
        sigma2: 4.0,
    };
    assert!(simulate_arma(&white, 0, 1, 10).unwrap().is_empty());
    let x = simulate_arma(&white, 200_000, 1, 0).unwrap();
    let c = autocov(&x, 0);
    assert_within(
        "white variance",
        c[0],
        4.0,
        variance_se(|j| if j == 0 { 4.0 } else { 0.0 }, 200_000, 1),
        4.0,
    );
}

fn error_text(m: &ArmaModel) -> String {
    simulate_arma(m, 10, 1, 0).unwrap_err().to_string()
}

#[test]
fn bad_models_are_rejected_naming_the_parameter() {
    let base = paper_arma21();
    let nan_phi = ArmaModel {
        phi: vec![f64::NAN, 0.0],
        ..base.clone()
    };
    assert!(matches!(
        simulate_arma(&nan_phi, 10, 1, 0),
        Err(AnalysisError::InvalidOption { name: "phi", .. })
    ));
    let inf_theta = ArmaModel {
        theta: vec![f64::INFINITY],
        ..base.clone()
    };
    assert!(matches!(
        simulate_arma(&inf_theta, 10, 1, 0),
        Err(AnalysisError::InvalidOption { name: "theta", .. })
    ));
    for s2 in [-1.0, f64::NAN] {
        let bad = ArmaModel {
            sigma2: s2,
            ..base.clone()
        };
        assert!(error_text(&bad).contains("sigma2"));
    }
    // Non-stationary AR parts: a unit root, phi1 + phi2 > 1, and an explosive AR(1).
    for phi in [vec![1.0], vec![0.5, 0.6], vec![-1.5], vec![1.75, -0.625]] {
        let bad = ArmaModel {
            phi: phi.clone(),
            ..base.clone()
        };
        let err = simulate_arma(&bad, 10, 1, 0).unwrap_err();
        assert!(
            matches!(err, AnalysisError::UnusableModel { .. }),
            "{phi:?}: {err}"
        );
        let text = err.to_string();
        assert!(
            text.contains("phi") && text.contains("stationary"),
            "{text}"
        );
    }
    let overflow = simulate_arma(&base, usize::MAX, 1, 1).unwrap_err();
    assert!(overflow.to_string().contains("burn_in"));
    assert!(matches!(
        simulate_arma(&base, usize::MAX, 1, 0),
        Err(AnalysisError::InvalidOption { name: "n", .. })
    ));
}
