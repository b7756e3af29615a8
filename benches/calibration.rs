//! Benchmark of the trap calibration on a 1e7-sample volt trace (a point-sampled OU bead at
//! 78,125 Hz seen through a photodiode filter, `simulate_calibration_trace`): the whole
//! `calibrate` call (periodogram by one real FFT, blocking, the multi-start fit with a
//! fitted diode, physics, equipartition), with pylake's settings (100 points per block,
//! 100-23,000 Hz) and with the aliased model. Plain `main`, timed with `Instant`; prints the
//! best of several runs (the machine is shared).
//!
//! The last line printed is the host's speed at the start and at the end and the steal
//! time in between (`common::HostWatch`), to tell a slow host from slow code.

mod common;

use common::{HostWatch, best_wall_and_mean_cpu as time};

use driftlab::analysis::calibration::{CalibrationOptions, blocked, calibrate, physics};
use driftlab::analysis::simulate::{CalibrationTrace, simulate_calibration_trace};

fn report(label: &str, (wall, cpu): (f64, Option<f64>)) {
    match cpu {
        Some(cpu) => println!("  {label:<40} {wall:.3} s (CPU {cpu:.3} s per call)"),
        None => println!("  {label:<40} {wall:.3} s"),
    }
}

fn main() {
    let host = HostWatch::start();
    let n = 10_000_000;
    let eta = physics::water_viscosity_pa_s(20.0);
    let p = CalibrationTrace {
        rate_hz: 78_125.0,
        kappa_pn_per_nm: 0.17,
        gamma_kg_per_s: 3.0 * std::f64::consts::PI * eta * 4.4e-6,
        temperature_k: 293.15,
        nm_per_v: 7250.0,
        diode: Some((8000.0, 0.5)),
    };
    let volts = simulate_calibration_trace(&p, n, 1);
    let plain = CalibrationOptions {
        bead_diameter_um: 4.4,
        fit_range_hz: Some([100.0, 23_000.0]),
        ..CalibrationOptions::default()
    };
    let aliased = CalibrationOptions {
        aliasing: true,
        ..plain.clone()
    };
    let c = calibrate(&volts, p.rate_hz, false, &plain).expect("calibration");
    println!(
        "calibration, {n} samples at {} Hz, {} blocks of {}, diode fitted (fc {:.1} Hz, truth {:.1})",
        p.rate_hz,
        c.spectrum.frequency_hz.len(),
        c.spectrum.points_per_block,
        c.fc_hz,
        p.fc_hz()
    );
    let a = calibrate(&volts, p.rate_hz, false, &aliased).expect("aliased calibration");
    println!(
        "  fc of the aliased model {:.1} +- {:.1} Hz, of the plain model {:.1} +- {:.1} Hz",
        a.fc_hz, a.fc_std_error, c.fc_hz, c.fc_std_error
    );
    report(
        "periodogram alone (one real FFT):",
        time(5, || blocked::periodogram(&volts, p.rate_hz)),
    );
    report(
        "plain Lorentzian x diode (pylake's):",
        time(5, || calibrate(&volts, p.rate_hz, false, &plain)),
    );
    report(
        "aliased Lorentzian x diode:",
        time(5, || calibrate(&volts, p.rate_hz, false, &aliased)),
    );
    println!("{}", host.finish());
}
