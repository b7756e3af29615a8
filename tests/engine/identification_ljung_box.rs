//! Ljung-Box on white noise: Q(h) ~ chi-squared(h), so its mean is h and its p-values are
//! uniform (Ljung & Box 1978).

use crate::identification_support;

use driftlab::analysis::selection::ljung_box;
use identification_support::arma;

#[test]
fn white_noise_q_has_chi2_mean_and_uniform_p_values() {
    let reps = 400;
    let n = 2000;
    let mut q10 = Vec::with_capacity(reps);
    let mut p20 = Vec::with_capacity(reps);
    for seed in 0..reps as u64 {
        let e = arma(n, &[], &[], 1.0, 1000 + seed);
        let lb = ljung_box(&e, &[10, 20], 0);
        assert_eq!(lb[0].dof, 10);
        q10.push(lb[0].q);
        p20.push(lb[1].p_value.unwrap());
    }
    // Mean of chi2(10) is 10 with variance 20; 400 replicates: se 0.22.
    let mean = q10.iter().sum::<f64>() / reps as f64;
    assert!(
        (mean - 10.0).abs() < 4.0 * (20.0f64 / reps as f64).sqrt(),
        "mean Q(10) {mean}"
    );
    // Uniform p: each fraction below a has binomial se sqrt(a(1-a)/400).
    for a in [0.05, 0.25, 0.5, 0.75] {
        let frac = p20.iter().filter(|&&p| p < a).count() as f64 / reps as f64;
        let se = (a * (1.0 - a) / reps as f64).sqrt();
        assert!((frac - a).abs() < 4.0 * se, "P(p < {a}) = {frac}");
    }
}

#[test]
fn model_df_reduces_degrees_of_freedom_only() {
    let e = arma(5000, &[], &[], 1.0, 7);
    let a = ljung_box(&e, &[10], 0);
    let b = ljung_box(&e, &[10], 3);
    assert_eq!(a[0].q, b[0].q);
    assert_eq!(b[0].dof, 7);
    // With fewer degrees of freedom the same Q is less likely under the null.
    assert!(b[0].p_value.unwrap() < a[0].p_value.unwrap());
    // Invalid lags give NaN and no p-value instead of a panic.
    let bad = ljung_box(&e[..5], &[0, 5, 9], 0);
    assert!(bad.iter().all(|l| l.q.is_nan() && l.p_value.is_none()));
    let constant = ljung_box(&[1.0; 50], &[5], 0);
    assert!(constant[0].q.is_nan());
}
