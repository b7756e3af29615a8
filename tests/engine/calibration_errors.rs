//! Bad input to the calibration: a fit range outside (0, fs/2), too few blocks, a spectrum
//! with no corner below Nyquist (white noise) and a flat-topped one are typed errors with
//! the reason, never a panic or a meaningless fit.

use driftlab::analysis::AnalysisError;
use driftlab::analysis::calibration::{CalibrationOptions, Diode, calibrate};
use driftlab::analysis::simulate::{CalibrationTrace, simulate_calibration_trace};

const RATE: f64 = 100_000.0;

fn options() -> CalibrationOptions {
    CalibrationOptions {
        bead_diameter_um: 1.0,
        diode: Diode::None,
        aliasing: true,
        ..CalibrationOptions::default()
    }
}

fn trace(fc_hz: f64, n: usize) -> Vec<f64> {
    let gamma = 3.0 * std::f64::consts::PI * 1.002e-3 * 1e-6;
    let p = CalibrationTrace {
        rate_hz: RATE,
        kappa_pn_per_nm: fc_hz * std::f64::consts::TAU * gamma * 1e3,
        gamma_kg_per_s: gamma,
        temperature_k: 293.15,
        nm_per_v: 1000.0,
        diode: None,
    };
    simulate_calibration_trace(&p, n, 11)
}

fn reason(e: AnalysisError) -> String {
    e.to_string()
}

#[test]
fn fit_ranges_outside_zero_to_nyquist_are_invalid_options() {
    let x = trace(1000.0, 1 << 14);
    for range in [
        [0.0, 1000.0],
        [-5.0, 1000.0],
        [100.0, 50_001.0],
        [2000.0, 1000.0],
    ] {
        let o = CalibrationOptions {
            fit_range_hz: Some(range),
            ..options()
        };
        match calibrate(&x, RATE, false, &o) {
            Err(e @ AnalysisError::InvalidOption { name, .. }) => {
                assert_eq!(name, "calibration.fit_range_hz");
                assert!(reason(e).contains("fs/2 = 50000"));
            }
            other => panic!("{range:?}: {other:?}"),
        }
    }
}

#[test]
fn too_few_blocks_is_refused_before_the_fit() {
    let x = trace(1000.0, 4096);
    let o = CalibrationOptions {
        points_per_block: 1000,
        ..options()
    };
    match calibrate(&x, RATE, false, &o) {
        Err(e @ AnalysisError::InvalidOption { name, .. }) => {
            assert_eq!(name, "calibration.points_per_block");
            assert!(reason(e).contains("blocks"));
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_corner_near_nyquist_is_a_calibration_error() {
    let x = trace(30_000.0, 1 << 16);
    match calibrate(&x, RATE, false, &options()) {
        Err(AnalysisError::Calibration { reason }) => {
            assert!(reason.contains("Nyquist"), "{reason}")
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_constant_trace_is_a_calibration_error() {
    let x = vec![1.0; 1 << 14];
    assert!(matches!(
        calibrate(&x, RATE, false, &options()),
        Err(AnalysisError::Calibration { .. })
    ));
}
