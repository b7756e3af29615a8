//! The Allan-variance fit of a trapped bead (Lansdorp & Saleh 2012; `calibration::allan_fit`):
//! - the model against independent computations: the point-sampled form against the direct
//!   double sum of the AR(1) autocorrelation over two adjacent blocks, and L&S's eq. 17
//!   (continuous averaging) against the point-sampled form in the limit of many samples per
//!   average;
//! - the fit of a noise-free model curve returns the model's parameters;
//! - on simulated point-sampled OU traces with known truth (`simulate_calibration_trace`, 2^18
//!   samples at 100 kHz, without and with a photodiode filter) the 95 % intervals of kappa
//!   and D cover the truth in at least 17 of 20 seeds (a binomial(20, 0.95) count is below 17
//!   with probability 1.6 %). These hold with the correlated errors (the points' joint
//!   covariance, `allan_covariance`) and the diode filter's factor on the model
//!   (`allan_diode`); with independent points the z-scores of kappa had a standard deviation
//!   near 2, and without the factor the diode case was biased by about one standard error.
//!   `cargo test --release --test engine calibration_allan -- --nocapture` prints the counts
//!   and z-scores.

use driftlab::analysis::allan::{AllanOptions, DataKind, overlapping_adev};
use driftlab::analysis::calibration::allan_fit::normalised_allan_variance;
use driftlab::analysis::calibration::{
    AllanDetector, AllanErrors, AllanSample, add_allan_fit, calibrate, fit_allan,
};
use driftlab::analysis::simulate::{BOLTZMANN_J_PER_K, simulate_calibration_trace};

use crate::calibration_support::trap;

const Z95: f64 = 1.959_964;

/// `sigma^2(m) / s2` of an AR(1) series with lag-one correlation `c`, by the definition:
/// `Var(mean of a block) - Cov(two adjacent blocks)`, each a double sum of `c^|i-j|`.
fn direct_point_allan(m: usize, c: f64) -> f64 {
    let rho = |k: i64| c.powi(k.unsigned_abs() as i32);
    let mut var = 0.0;
    let mut cov = 0.0;
    for i in 0..m as i64 {
        for j in 0..m as i64 {
            var += rho(i - j);
            cov += rho(j + m as i64 - i);
        }
    }
    (var - cov) / (m * m) as f64
}

#[test]
fn the_point_sampled_model_is_the_ar1_double_sum() {
    for &u in &[0.003f64, 0.05, 0.4, 2.0] {
        for m in [1usize, 2, 3, 8, 33, 100] {
            let closed = normalised_allan_variance(AllanDetector::Point, m, u);
            let direct = direct_point_allan(m, (-u).exp());
            assert!(
                (closed - direct).abs() <= 1e-10 * direct,
                "u {u}, m {m}: {closed} vs {direct}"
            );
        }
    }
}

#[test]
fn eq17_is_the_limit_of_many_point_samples_per_average() {
    let m = 1usize << 14;
    for &a in &[0.01, 0.1, 1.0, 3.0, 30.0] {
        let continuous = normalised_allan_variance(AllanDetector::Integrating, 1, a);
        let points = normalised_allan_variance(AllanDetector::Point, m, a / m as f64);
        // The point form exceeds the continuous one by O(1/m) at small a.
        assert!(
            (continuous - points).abs() <= 4.0 / m as f64 * continuous.max(points),
            "a {a}: {continuous} vs {points}"
        );
    }
}

#[test]
fn a_noise_free_model_curve_returns_its_parameters() {
    let rate_hz = 50_000.0;
    let kt = BOLTZMANN_J_PER_K * 298.15;
    let (kappa, d) = (0.02, 4.4e5); // pN/nm, nm^2/s
    let s2 = kt / kappa * 1e21;
    let tc = s2 / d;
    for detector in [AllanDetector::Point, AllanDetector::Integrating] {
        let points: Vec<AllanSample> = (0..16)
            .map(|k| {
                let m = 1usize << k;
                AllanSample {
                    m,
                    variance_nm2: s2 * normalised_allan_variance(detector, m, 1.0 / (rate_hz * tc)),
                    edf: (1u64 << 20) as f64 / m as f64,
                }
            })
            .collect();
        let fit = fit_allan(&points, rate_hz, detector, kt, None, None).expect("fit");
        let rel = |a: f64, b: f64| (a - b).abs() / b;
        assert!(
            rel(fit.kappa_pn_per_nm, kappa) < 1e-8,
            "{detector:?} {fit:?}"
        );
        assert!(
            rel(fit.diffusion_nm2_per_s, d) < 1e-8,
            "{detector:?} {fit:?}"
        );
        assert!(fit.deviance < 1e-6, "deviance {}", fit.deviance);
        assert!(fit.kappa_std_error > 0.0 && fit.diffusion_std_error > 0.0);
    }
}

fn coverage(diode: Option<(f64, f64)>) -> (usize, usize, usize) {
    let (p, o) = trap(diode);
    let kappa_true = p.kappa_pn_per_nm;
    let d_true = BOLTZMANN_J_PER_K * p.temperature_k / p.gamma_kg_per_s * 1e18;
    let (mut kappa, mut d, mut consistent) = (0, 0, 0);
    let (mut zk, mut zd) = (Vec::new(), Vec::new());
    for seed in 0..20 {
        let volts = simulate_calibration_trace(&p, 1 << 18, 1000 + seed);
        let mut c = calibrate(&volts, p.rate_hz, false, &o).expect("calibration");
        let nm: Vec<f64> = volts.iter().map(|v| v * p.nm_per_v).collect();
        let curve = overlapping_adev(
            &nm,
            p.rate_hz,
            DataKind::Frequency,
            &AllanOptions::default(),
        )
        .expect("curve");
        let points: Vec<AllanSample> = curve
            .points
            .iter()
            .map(|q| AllanSample {
                m: q.m,
                variance_nm2: q.deviation * q.deviation,
                edf: q.edf,
            })
            .collect();
        add_allan_fit(&mut c, &points, volts.len(), p.rate_hz, p.nm_per_v, &o).expect("Allan fit");
        let fit = c.allan_fit.as_ref().unwrap();
        assert_eq!(fit.errors, AllanErrors::Correlated);
        zk.push((fit.kappa_pn_per_nm - kappa_true) / fit.kappa_std_error);
        zd.push((fit.diffusion_nm2_per_s - d_true) / fit.diffusion_std_error);
        kappa += usize::from((fit.kappa_pn_per_nm - kappa_true).abs() <= Z95 * fit.kappa_std_error);
        d += usize::from((fit.diffusion_nm2_per_s - d_true).abs() <= Z95 * fit.diffusion_std_error);
        consistent += usize::from(c.consistency.as_ref().unwrap().consistent);
    }
    let fmt = |z: &[f64]| {
        z.iter()
            .map(|v| format!("{v:.2}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    eprintln!(
        "diode {diode:?}: z of kappa {}; z of D {}",
        fmt(&zk),
        fmt(&zd)
    );
    eprintln!(
        "diode {diode:?}: Allan fit covered kappa {kappa}, D {d} of 20; consistent {consistent} of 20"
    );
    (kappa, d, consistent)
}

#[test]
fn allan_fit_intervals_cover_the_truth_without_a_diode_filter() {
    let (kappa, d, _) = coverage(None);
    assert!(kappa >= 17, "kappa covered in {kappa} of 20");
    assert!(d >= 17, "D covered in {d} of 20");
}

#[test]
fn allan_fit_intervals_cover_the_truth_with_a_fitted_diode_filter() {
    let (kappa, d, _) = coverage(Some((10_000.0, 0.4)));
    assert!(kappa >= 17, "kappa covered in {kappa} of 20");
    assert!(d >= 17, "D covered in {d} of 20");
}
