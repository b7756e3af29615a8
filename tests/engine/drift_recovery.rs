//! Recovery of a known drift: a simulated trapped bead (point-sampled, so its samples are an
//! exact AR(1)) with white detector noise, once with a random-walk drift and once without it.
//! The simulator draws each component from its own stream, so the difference of the two
//! traces is the drift itself. Issue 17's acceptance: the smoothed drift's RMS error within
//! 10 % of what the smoother's covariance predicts, and the bead's variance after removal
//! within 1 % of the drift-free trace's; and the averaging time from which the drift
//! dominates, from the fitted model, inside the octave where the measured Allan deviations
//! of the drift alone and of the drift-free trace cross.

use driftlab::analysis::allan::{AllanOptions, DataKind, overlapping_adev};
use driftlab::analysis::drift::{FitOptions, Spec, StructuralStateSpace, fit, smooth, summarise};
use driftlab::analysis::interrupt::Interrupt;
use driftlab::analysis::simulate::{BeadParams, simulate_bead};

fn trace(drift_nm2_per_s: f64) -> Vec<f64> {
    simulate_bead(&BeadParams {
        rate_hz: 100_000.0,
        samples: 1_000_000,
        stiffness_n_per_m: 2.6e-5,
        detector_averaging: false,
        drift_random_walk_nm2_per_s: drift_nm2_per_s,
        drift_flicker_nm: 0.0,
        detector_noise_nm: 1.0,
        seed: 17,
        ..BeadParams::default()
    })
    .expect("simulate")
}

fn variance(x: &[f64]) -> f64 {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n
}

#[test]
fn smoothed_drift_error_and_bead_variance_match_the_model() {
    let y = trace(100.0);
    let free = trace(0.0);
    let truth: Vec<f64> = y.iter().zip(&free).map(|(a, b)| a - b).collect();
    let fitted = fit(&y, &FitOptions::default(), Interrupt::NEVER).expect("fit");
    assert!(fitted.drift_free.p_value < 1e-6, "{:?}", fitted.drift_free);
    let spec = Spec {
        drift: fitted.drift,
        ar_order: fitted.ar_order,
    };
    let ss = StructuralStateSpace::new(&spec, &fitted.params).unwrap();
    let s = smooth(&ss, &y, true, Interrupt::NEVER).expect("smooth");
    let n = y.len() as f64;
    let mse: f64 = s
        .drift
        .iter()
        .zip(&truth)
        .map(|(d, t)| (d - t).powi(2))
        .sum::<f64>()
        / n;
    let predicted: f64 = s.drift_variance.as_ref().unwrap().iter().sum::<f64>() / n;
    let (rms, rms_predicted) = (mse.sqrt(), predicted.sqrt());
    let compensated: Vec<f64> = y.iter().zip(&s.drift).map(|(a, d)| a - d).collect();
    let (after, clean) = (variance(&compensated), variance(&free));
    eprintln!(
        "sigma2.level {:.4e} (truth 1e-3), drift RMS error {rms:.4} nm, predicted {rms_predicted:.4} \
         nm, bead variance after removal {after:.4} nm^2, drift-free {clean:.4} nm^2",
        fitted.params.sigma2_level
    );
    assert!(
        (rms / rms_predicted - 1.0).abs() <= 0.10,
        "RMS error {rms} vs predicted {rms_predicted}"
    );
    assert!(
        (after / clean - 1.0).abs() <= 0.01,
        "variance {after} vs {clean}"
    );
}

#[test]
fn the_drift_dominates_from_where_the_measured_allan_curves_cross() {
    let y = trace(100.0);
    let free = trace(0.0);
    let drift: Vec<f64> = y.iter().zip(&free).map(|(a, b)| a - b).collect();
    let rate = 100_000.0;
    let fitted = fit(&y, &FitOptions::default(), Interrupt::NEVER).expect("fit");
    let spec = Spec {
        drift: fitted.drift,
        ar_order: fitted.ar_order,
    };
    let ss = StructuralStateSpace::new(&spec, &fitted.params).unwrap();
    let s = smooth(&ss, &y, false, Interrupt::NEVER).expect("smooth");
    let compensated: Vec<f64> = y.iter().zip(&s.drift).map(|(a, d)| a - d).collect();
    let report = summarise(variance(&y), &compensated, fitted, &s, rate).expect("summary");
    let crossing = report.drift_dominates_from_s.expect("drift detected");
    let curve = |x: &[f64]| {
        overlapping_adev(x, rate, DataKind::Frequency, &AllanOptions::default()).expect("adev")
    };
    let (bead, walk) = (curve(&free), curve(&drift));
    let above = bead
        .points
        .iter()
        .zip(&walk.points)
        .position(|(b, w)| w.deviation > b.deviation)
        .expect("the drift's curve rises above the bead's");
    assert!(above > 0, "the drift dominates already at the shortest tau");
    let (low, high) = (bead.points[above - 1].tau_s, bead.points[above].tau_s);
    eprintln!("model crossing {crossing:.4e} s, measured between {low:.4e} and {high:.4e} s");
    assert!(
        low <= crossing && crossing <= high,
        "model crossing {crossing} s outside the measured octave {low}-{high} s"
    );
}
