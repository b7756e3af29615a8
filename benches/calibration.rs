//! Benchmark of the trap calibration on a 1e7-sample volt trace (a point-sampled OU bead at
//! 78,125 Hz seen through a photodiode filter, `simulate_calibration_trace`): the whole
//! `calibrate` call (periodogram by one real FFT, blocking, the multi-start fit with a
//! fitted diode, physics, equipartition), with pylake's settings (100 points per block,
//! 100-23,000 Hz) and with the aliased model. Plain `main`, timed with `Instant`; prints the
//! best of several runs (the machine is shared).
//!
//! A/B of the blocked spectrum: the single real FFT of the whole record then blocking (the
//! former `blocked_spectrum`, kept here as `blocked_by_one_fft`) against `blocked_spectrum`
//! (the record split into even and odd samples, two FFTs of N/2 on two threads, the kept
//! bins formed in the blocking pass), alternating, five rounds each.
//!
//! With `DRIFTLAB_CALIBRATION_TRACE_OUT=FILE` the simulated trace is also written to FILE as
//! raw little-endian f64 volts, for `scripts/bench/pylake_calibration.py` to time pylake on
//! the same samples.
//!
//! The last line printed is the host's speed at the start and at the end and the steal
//! time in between (`common::HostWatch`), to tell a slow host from slow code.

mod common;

use common::{HostWatch, best_wall_and_mean_cpu as time};

use driftlab::analysis::calibration::{
    BlockedSpectrum, CalibrationOptions, blocked, calibrate, physics,
};
use driftlab::analysis::interrupt::Interrupt;
use driftlab::analysis::simulate::{CalibrationTrace, simulate_calibration_trace};

fn report(label: &str, (wall, cpu): (f64, Option<f64>)) {
    match cpu {
        Some(cpu) => println!("  {label:<40} {wall:.3} s (CPU {cpu:.3} s per call)"),
        None => println!("  {label:<40} {wall:.3} s"),
    }
}

/// The blocking of one real FFT's periodogram (the former implementation).
fn blocked_by_one_fft(
    samples: &[f64],
    rate_hz: f64,
    range: (f64, f64),
    nb: usize,
) -> BlockedSpectrum {
    let (freq, power) = blocked::periodogram(samples, rate_hz);
    let (mut bf, mut bp) = (Vec::new(), Vec::new());
    let (mut sf, mut sp, mut c) = (0.0, 0.0, 0);
    for (&f, &p) in freq.iter().zip(&power) {
        if f < range.0 || f >= range.1 {
            continue;
        }
        sf += f;
        sp += p;
        c += 1;
        if c == nb {
            bf.push(sf / nb as f64);
            bp.push(sp / nb as f64);
            (sf, sp, c) = (0.0, 0.0, 0);
        }
    }
    BlockedSpectrum {
        frequency_hz: bf,
        power: bp,
        points_per_block: nb,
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
    if let Some(path) = std::env::var_os("DRIFTLAB_CALIBRATION_TRACE_OUT") {
        let bytes: Vec<u8> = volts.iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(&path, bytes).expect("write the trace");
    }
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
    let range = (100.0, 23_000.0);
    let old = blocked_by_one_fft(&volts, p.rate_hz, range, 100);
    let new = blocked::blocked_spectrum(&volts, p.rate_hz, range, &[], 100, Interrupt::NEVER)
        .expect("blocked");
    let worst = old
        .power
        .iter()
        .zip(&new.power)
        .map(|(a, b)| ((a - b) / a).abs())
        .fold(0.0, f64::max);
    println!(
        "  blocked spectra: {} / {} blocks, largest relative difference {worst:.1e}",
        old.power.len(),
        new.power.len()
    );
    let (mut walls_old, mut walls_new) = (Vec::new(), Vec::new());
    for _ in 0..5 {
        walls_old.push(time(1, || blocked_by_one_fft(&volts, p.rate_hz, range, 100)).0);
        walls_new.push(
            time(1, || {
                blocked::blocked_spectrum(&volts, p.rate_hz, range, &[], 100, Interrupt::NEVER)
            })
            .0,
        );
    }
    let span = |w: &[f64]| {
        let lo = w.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = w.iter().copied().fold(0.0, f64::max);
        (lo, hi)
    };
    let (o, n) = (span(&walls_old), span(&walls_new));
    println!(
        "  blocked spectrum A/B, alternating: one FFT {:.3}-{:.3} s, split on two threads {:.3}-{:.3} s (best new/old {:.2})",
        o.0,
        o.1,
        n.0,
        n.1,
        n.0 / o.0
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
