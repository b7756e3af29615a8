//! The measurement-noise settings: `MeasurementNoise::Estimated` on ARMA + known white noise
//! (the reference series has sigma_v^2 = 10 nm^2, and a Monte Carlo of fresh series checks
//! the estimator for bias), the fixed settings, and the serde spelling the report uses.

use crate::kalman_support;

use driftlab::analysis::ArmaModel;
use driftlab::analysis::state_space::{Form, MeasurementNoise};
use kalman_support::*;

fn paper_model() -> ArmaModel {
    ArmaModel {
        phi: vec![0.7358, 0.01263],
        theta: vec![0.1592],
        sigma2: 66.51461458478457,
    }
}

#[test]
fn estimated_noise_is_unbiased_on_arma_plus_white_noise() {
    let model = paper_model();
    let sigma_v2: f64 = 10.0;
    let reps = 40;
    let n = 20_000;
    let mut g = Normal::new(5);
    let est: Vec<f64> = (0..reps)
        .map(|r| {
            let x = simulate_arma(&model.phi, &model.theta, model.sigma2, n, 1000 + r);
            let z: Vec<f64> = x.iter().map(|v| v + sigma_v2.sqrt() * g.sample()).collect();
            MeasurementNoise::Estimated
                .resolve(&z, &model)
                .expect("estimate")
        })
        .collect();
    let mean = est.iter().sum::<f64>() / reps as f64;
    let sd = (est.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (reps - 1) as f64).sqrt();
    let se = sd / (reps as f64).sqrt();
    eprintln!("Estimated R over {reps} series of {n}: mean {mean:.4}, sd {sd:.4}, se {se:.4}");
    assert!(
        (mean - sigma_v2).abs() < 4.0 * se,
        "mean {mean} differs from {sigma_v2} by more than 4 se = {}",
        4.0 * se
    );

    // The estimator's spread is what the module doc states (about 1 nm^2 at N = 20000).
    assert!(sd < 1.5, "per-series sd {sd}");
    // The reference series itself: within 4 standard deviations of the truth.
    let z = series().z_nm;
    let r = MeasurementNoise::Estimated
        .resolve(&z, &model)
        .expect("estimate");
    eprintln!("Estimated R on ref_series z: {r:.4} (truth 10, per-series sd {sd:.4})");
    assert!((r - sigma_v2).abs() < 4.0 * sd, "{r}");
    // The clean series has no measurement noise.
    let x0 = MeasurementNoise::Estimated
        .resolve(&series().x_nm, &model)
        .expect("estimate");
    eprintln!("Estimated R on ref_series x: {x0:.4}");
    assert!(x0 < 4.0 * sd, "{x0}");
}

#[test]
fn fixed_settings_and_errors() {
    let model = paper_model();
    assert_eq!(
        MeasurementNoise::SigmaA2.resolve(&[], &model).unwrap(),
        model.sigma2
    );
    assert_eq!(
        MeasurementNoise::Value(3.5).resolve(&[], &model).unwrap(),
        3.5
    );
    assert!(MeasurementNoise::Value(-1.0).resolve(&[], &model).is_err());
    assert!(
        MeasurementNoise::Value(f64::NAN)
            .resolve(&[], &model)
            .is_err()
    );
    assert!(
        MeasurementNoise::Estimated
            .resolve(&[1.0, 2.0], &model)
            .is_err()
    );
    assert!(
        MeasurementNoise::Estimated
            .resolve(&[2.0; 100], &model)
            .is_err()
    );
    let white = ArmaModel {
        phi: vec![],
        theta: vec![],
        sigma2: 1.0,
    };
    assert!(
        MeasurementNoise::Estimated
            .resolve(&series().z_nm, &white)
            .is_err()
    );
    let mut with_nan = series().z_nm;
    with_nan[3] = f64::NAN;
    assert!(
        MeasurementNoise::Estimated
            .resolve(&with_nan, &model)
            .is_err()
    );
}

#[test]
fn serde_spelling() {
    let j = |v: &MeasurementNoise| serde_json::to_string(v).unwrap();
    assert_eq!(j(&MeasurementNoise::SigmaA2), "\"sigma_a2\"");
    assert_eq!(j(&MeasurementNoise::Estimated), "\"estimated\"");
    assert_eq!(j(&MeasurementNoise::Value(2.5)), "{\"value\":2.5}");
    let back: MeasurementNoise = serde_json::from_str("{\"value\":4}").unwrap();
    assert_eq!(back, MeasurementNoise::Value(4.0));
    assert_eq!(serde_json::to_string(&Form::Harvey).unwrap(), "\"harvey\"");
    assert_eq!(
        serde_json::from_str::<Form>("\"paper\"").unwrap(),
        Form::Paper
    );
}
