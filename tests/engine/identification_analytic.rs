//! Identification estimators against analytic results on long seeded simulations (run in
//! release mode: `cargo test --release --test identification_analytic`).
//!
//! Tolerances come from the estimators' asymptotic standard errors (Bartlett's formula for
//! the ACF; the ARMA information matrix for the parameters), not from the runs themselves.

// Lag and parameter indices read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

use crate::identification_support;

use driftlab::analysis::ar::yule_walker;
use driftlab::analysis::arma::{HannanRissanenOptions, hannan_rissanen};
use driftlab::analysis::correlation::{acf, autocovariance};
use driftlab::analysis::selection::{SelectionOptions, identify};
use identification_support::{arma, demean};

const PAPER_PHI: [f64; 2] = [0.7358, 0.01263];
const PAPER_THETA: f64 = 0.1592;
const PAPER_SIGMA2: f64 = 66.5146;

#[test]
fn acf_of_ar1_follows_phi_to_the_k() {
    let n = 1_000_000;
    let phi: f64 = 0.8;
    let x = arma(n, &[phi], &[], 1.0, 11);
    let r = acf(&x, 20).unwrap();
    for k in 1..=20 {
        let want = phi.powi(k as i32);
        // Bartlett: var r_k = [(1+phi^2)(1-phi^2k)/(1-phi^2) - 2k phi^2k] / N for an AR(1).
        let p2k = phi.powi(2 * k as i32);
        let var =
            ((1.0 + phi * phi) * (1.0 - p2k) / (1.0 - phi * phi) - 2.0 * k as f64 * p2k) / n as f64;
        let se = var.sqrt();
        assert!(
            (r[k] - want).abs() < 4.0 * se,
            "lag {k}: r = {}, phi^k = {want}, se = {se}",
            r[k]
        );
    }
}

/// Asymptotic standard errors of (phi_1, phi_2, theta_1) of an ARMA(2,1) ("+" MA sign) from
/// N samples: sqrt(diag(Gamma^-1)/N), Gamma the covariance of (u_{t-1}, u_{t-2}, -v_{t-1})
/// with phi(B) u = a and theta(B) v = a, unit-variance a (Brockwell & Davis 2016, 5.2).
fn arma21_standard_errors(phi: [f64; 2], theta: f64, n: usize) -> [f64; 3] {
    let k = 4000;
    let mut psi = vec![0.0; k];
    psi[0] = 1.0;
    for i in 1..k {
        psi[i] = phi[0] * psi[i - 1] + if i >= 2 { phi[1] * psi[i - 2] } else { 0.0 };
    }
    let pi: Vec<f64> = (0..k).map(|i| (-theta).powi(i as i32)).collect();
    let g = |h: usize| (0..k - h).map(|i| psi[i] * psi[i + h]).sum::<f64>();
    let uv0: f64 = (0..k).map(|i| psi[i] * pi[i]).sum();
    let uv1: f64 = (0..k - 1).map(|i| psi[i] * pi[i + 1]).sum();
    let m = [
        [g(0), g(1), -uv0],
        [g(1), g(0), -uv1],
        [-uv0, -uv1, 1.0 / (1.0 - theta * theta)],
    ];
    let inv = invert3(m);
    std::array::from_fn(|i| (inv[i][i] / n as f64).sqrt())
}

fn invert3(m: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let c = |r: usize, s: usize| {
        let (r1, r2) = ((r + 1) % 3, (r + 2) % 3);
        let (s1, s2) = ((s + 1) % 3, (s + 2) % 3);
        m[r1][s1] * m[r2][s2] - m[r1][s2] * m[r2][s1]
    };
    let det = m[0][0] * c(0, 0) + m[0][1] * c(0, 1) + m[0][2] * c(0, 2);
    std::array::from_fn(|i| std::array::from_fn(|j| c(j, i) / det))
}

/// Autocorrelations r_1, r_2 implied by an ARMA(2,1) with "+" MA sign, from its psi weights.
fn arma21_acf12(phi: [f64; 2], theta: f64) -> (f64, f64) {
    let k = 4000;
    let mut psi = vec![0.0; k];
    psi[0] = 1.0;
    for i in 1..k {
        let ar = phi[0] * psi[i - 1] + if i >= 2 { phi[1] * psi[i - 2] } else { 0.0 };
        psi[i] = ar + if i == 1 { theta } else { 0.0 };
    }
    let g = |h: usize| (0..k - h).map(|i| psi[i] * psi[i + h]).sum::<f64>();
    (g(1) / g(0), g(2) / g(0))
}

#[test]
fn yule_walker_recovers_a_pure_ar2() {
    // Asymptotic se of phi_i is sqrt((1 - phi_2^2)/N) = 3.2e-4 at N = 1e7: 0.002 is > 6 se.
    let x = arma(10_000_000, &PAPER_PHI, &[], PAPER_SIGMA2, 21);
    let acov = autocovariance(&x, 2, true);
    let fit = yule_walker(&acov, 2).unwrap();
    for i in 0..2 {
        assert!(
            (fit.phi[i] - PAPER_PHI[i]).abs() < 0.002,
            "phi {:?}",
            fit.phi
        );
    }
    // se of sigma2 is sigma2 sqrt(2/N) = 4.5e-4 relative.
    assert!(
        (fit.sigma2 / PAPER_SIGMA2 - 1.0).abs() < 0.002,
        "sigma2 {}",
        fit.sigma2
    );
}

#[test]
fn hannan_rissanen_recovers_a_well_identified_arma21() {
    // phi = (1.2, -0.5), theta = 0.6: asymptotic se ~3.3e-4 at N = 1e7, so 0.002 is ~6 se.
    let (phi, theta, s2) = ([1.2, -0.5], 0.6, 4.0);
    let x = arma(10_000_000, &phi, &[theta], s2, 31);
    let se = arma21_standard_errors(phi, theta, x.len());
    assert!(se.iter().all(|&s| s < 0.002 / 5.0), "se {se:?}");
    let fit = hannan_rissanen(&x, 2, 1, &HannanRissanenOptions::default()).unwrap();
    assert!(fit.bias_corrected);
    assert_eq!(fit.initial_ar_order, 259);
    let m = &fit.model;
    assert!((m.phi[0] - phi[0]).abs() < 0.002, "{m:?}");
    assert!((m.phi[1] - phi[1]).abs() < 0.002, "{m:?}");
    assert!((m.theta[0] - theta).abs() < 0.002, "{m:?}");
    assert!((m.sigma2 / s2 - 1.0).abs() < 0.002, "{m:?}");
}

/// The paper's ARMA(2,1), 1e7 samples: Yule-Walker for the long AR, Hannan-Rissanen for the
/// ARMA(2,1), and AIC's choice among the paper's candidates.
///
/// This model is nearly redundant (phi_2 is small, so it is close to an ARMA(1,1)): the
/// asymptotic standard errors of (phi_1, phi_2, theta_1) at N = 1e7 are (2.7, 2.2, 2.7)e-3,
/// so no estimator, not even the MLE, lands within 0.002 of every parameter reliably. The
/// parameters are checked within 4 se; the well-determined quantities (sigma2 and the implied
/// autocorrelations, whose se is ~3e-4) within 0.002.
#[test]
fn paper_arma21_hannan_rissanen_and_aic() {
    let mut x = arma(10_000_000, &PAPER_PHI, &[PAPER_THETA], PAPER_SIGMA2, 41);
    demean(&mut x);
    let se = arma21_standard_errors(PAPER_PHI, PAPER_THETA, x.len());
    let fit = hannan_rissanen(&x, 2, 1, &HannanRissanenOptions::default()).unwrap();
    let m = &fit.model;
    let got = [m.phi[0], m.phi[1], m.theta[0]];
    let want = [PAPER_PHI[0], PAPER_PHI[1], PAPER_THETA];
    for i in 0..3 {
        assert!(
            (got[i] - want[i]).abs() < 4.0 * se[i],
            "parameter {i}: {} vs {} (se {})",
            got[i],
            want[i],
            se[i]
        );
    }
    eprintln!(
        "HR ARMA(2,1) on the paper model: errors {:?} (se {se:?})",
        [got[0] - want[0], got[1] - want[1], got[2] - want[2]]
    );
    assert!(
        (m.sigma2 / PAPER_SIGMA2 - 1.0).abs() < 0.002,
        "sigma2 {}",
        m.sigma2
    );
    let (r1, r2) = arma21_acf12([m.phi[0], m.phi[1]], m.theta[0]);
    let (t1, t2) = arma21_acf12(PAPER_PHI, PAPER_THETA);
    assert!(
        (r1 - t1).abs() < 0.002 && (r2 - t2).abs() < 0.002,
        "r1 {r1} r2 {r2}"
    );

    let id = identify(&x, 1e5, &SelectionOptions::default(), &mut |_, _| Ok(())).unwrap();
    assert!(
        id.selected == "ARMA(2,1)" || id.selected == "AR(3)",
        "AIC chose {}: {}",
        id.selected,
        id.reason
    );
    let hr = id
        .candidates
        .iter()
        .find(|c| c.name == "ARMA(2,1)")
        .unwrap();
    // Same estimator (summation order may differ between worker splits).
    for (a, b) in hr
        .phi
        .iter()
        .chain(&hr.theta)
        .zip(m.phi.iter().chain(&m.theta))
    {
        assert!((a - b).abs() < 1e-10, "{a} vs {b}");
    }
    // AR(1) is clearly worse than the true model order.
    let ar1 = id.candidates.iter().find(|c| c.name == "AR(1)").unwrap();
    assert!(ar1.aic > hr.aic + 1000.0);
}
