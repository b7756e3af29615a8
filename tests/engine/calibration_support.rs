//! The simulated trap both calibration recovery suites use: a 1 um bead in water at 25 C,
//! kappa 0.05 pN/nm, sampled at 100 kHz and recorded at 800 nm/V, optionally behind a
//! photodiode filter `(f_diode, alpha)`, with the calibration options that fit it (aliased
//! Lorentzian, 100 Hz - 45 kHz, 200 points per block, bias correction).

use driftlab::analysis::calibration::{CalibrationOptions, Diode, physics};
use driftlab::analysis::simulate::CalibrationTrace;

/// The trap's parameters and the options that calibrate it.
pub fn trap(diode: Option<(f64, f64)>) -> (CalibrationTrace, CalibrationOptions) {
    let temperature_c = 25.0;
    let bead_diameter_um = 1.0;
    let eta = physics::water_viscosity_pa_s(temperature_c);
    let p = CalibrationTrace {
        rate_hz: 100_000.0,
        kappa_pn_per_nm: 0.05,
        gamma_kg_per_s: 3.0 * std::f64::consts::PI * eta * bead_diameter_um * 1e-6,
        temperature_k: temperature_c + physics::ZERO_CELSIUS_K,
        nm_per_v: 800.0,
        diode,
    };
    let o = CalibrationOptions {
        bead_diameter_um,
        temperature_c,
        fit_range_hz: Some([100.0, 45_000.0]),
        points_per_block: 200,
        diode: if diode.is_some() {
            Diode::Fitted
        } else {
            Diode::None
        },
        aliasing: true,
        bias_correction: true,
        ..CalibrationOptions::default()
    };
    (p, o)
}
