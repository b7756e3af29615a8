//! How soon a running analysis notices a cancellation or a passed time limit: the pipeline on
//! the paper preset with the heaviest options a job may ask for (long-AR order, ACF lags and the
//! whole Allan family at their caps), once with the Kalman filter and once with the drift
//! model, recording the time of every poll of `Control::cancelled`. Prints the longest gap
//! between two polls and the stage it fell in; a cancel request waits at most that long.
//!
//! A third run calibrates a simulated volt trace without a scale (the calibration's
//! spectrum of the whole record first, then the default analysis in nm).
//!
//! Run: `cargo bench --bench cancel`. `DRIFTLAB_BENCH_SAMPLES` overrides N (default 1e8, the
//! service's default `--max-samples`); `DRIFTLAB_BENCH_DRIFT_SAMPLES` the drift run's N
//! (default 1e7); `DRIFTLAB_BENCH_CALIBRATION_SAMPLES` the calibration run's (default 1e8).
//!
//! The last line printed is the host's speed at the start and at the end and the steal
//! time in between (`common::HostWatch`), to tell a slow host from slow code.

mod common;

use std::sync::Mutex;
use std::time::Instant;

use common::HostWatch;
use driftlab::analysis::allan::Deviation;
use driftlab::analysis::calibration::{CalibrationOptions, Diode};
use driftlab::analysis::pipeline::{
    self, CompensationMethod, Control, MAX_ACF_LAG, MAX_INITIAL_AR_ORDER, Options, Stage,
};

use driftlab::analysis::simulate;
use driftlab::trace::{Source, Trace, Unit};

fn samples_from_env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
        .map_or(default, |v| v as usize)
}

/// The longest intervals between consecutive polls, each with the progress report that
/// preceded it (the place the gap started), and the poll count.
struct Gaps {
    longest: Vec<(f64, Stage, f64)>,
    polls: usize,
    total_s: f64,
}

/// How many of the longest gaps to print.
const SHOWN: usize = 4;

fn measure(trace: &Trace, options: &Options) -> Gaps {
    struct State {
        last_poll: Instant,
        at: (Stage, f64),
        gaps: Vec<(f64, Stage, f64)>,
        polls: usize,
    }
    let state = Mutex::new(State {
        last_poll: Instant::now(),
        at: (Stage::Preprocessing, 0.0),
        gaps: Vec::new(),
        polls: 0,
    });
    let started = Instant::now();
    let progress = |stage: Stage, fraction: f64| {
        if let Ok(mut s) = state.lock() {
            s.at = (stage, fraction);
        }
    };
    let cancelled = || {
        if let Ok(mut s) = state.lock() {
            let now = Instant::now();
            let gap = (now - s.last_poll).as_secs_f64();
            let (stage, fraction) = s.at;
            s.gaps.push((gap, stage, fraction));
            s.last_poll = now;
            s.polls += 1;
        }
        false
    };
    let control = Control {
        progress: &progress,
        cancelled: &cancelled,
    };
    pipeline::run(trace, options, &control).expect("pipeline");
    let total_s = started.elapsed().as_secs_f64();
    let mut s = state.into_inner().expect("poll state");
    // The tail after the last poll counts too: a cancel there waits for the end.
    let tail = s.last_poll.elapsed().as_secs_f64();
    s.gaps.push((tail, s.at.0, s.at.1));
    s.gaps.sort_by(|a, b| b.0.total_cmp(&a.0));
    s.gaps.truncate(SHOWN);
    Gaps {
        longest: s.gaps,
        polls: s.polls,
        total_s,
    }
}

fn trace_of(n: usize) -> Trace {
    let params = simulate::paper_preset_with(n, 11);
    let samples = simulate::simulate_bead(&params).expect("simulate");
    Trace {
        samples,
        rate_hz: params.rate_hz,
        unit: Unit::Nm,
        scale_nm_per_v: None,
        source: Source::default(),
    }
}

fn show(label: &str, n: usize, g: &Gaps) {
    println!(
        "{label}, {n} samples: run {:.2} s, {} polls; longest gaps:",
        g.total_s, g.polls
    );
    for (gap, stage, fraction) in &g.longest {
        println!(
            "  {gap:8.3} s  after the {} report at {:.3}",
            stage.as_str(),
            fraction
        );
    }
}

fn main() {
    let host = HostWatch::start();
    let n = samples_from_env("DRIFTLAB_BENCH_SAMPLES", 100_000_000);
    let n_drift = samples_from_env("DRIFTLAB_BENCH_DRIFT_SAMPLES", 10_000_000);

    let mut heavy = Options::default();
    heavy.identification.acf_max_lag = MAX_ACF_LAG;
    heavy.identification.hannan_rissanen.initial_ar_order = Some(MAX_INITIAL_AR_ORDER);
    heavy.allan.deviations = Deviation::ALL.to_vec();

    let trace = trace_of(n);
    show("kalman, heaviest options", n, &measure(&trace, &heavy));
    drop(trace);

    let mut drift = Options::default();
    drift.compensation.method = CompensationMethod::Drift;
    drift.allan.deviations = Deviation::ALL.to_vec();
    let trace = trace_of(n_drift);
    show(
        "drift model, whole family",
        n_drift,
        &measure(&trace, &drift),
    );

    let n_calibration = samples_from_env("DRIFTLAB_BENCH_CALIBRATION_SAMPLES", 100_000_000);
    let trap = simulate::CalibrationTrace {
        rate_hz: 100_000.0,
        kappa_pn_per_nm: 0.05,
        gamma_kg_per_s: 3.0 * std::f64::consts::PI * 0.89e-3 * 1e-6,
        temperature_k: 298.15,
        nm_per_v: 800.0,
        diode: None,
    };
    let volts = Trace {
        samples: simulate::simulate_calibration_trace(&trap, n_calibration, 5),
        rate_hz: trap.rate_hz,
        unit: Unit::V,
        scale_nm_per_v: None,
        source: Source::default(),
    };
    let calibrating = Options {
        calibration: Some(CalibrationOptions {
            bead_diameter_um: 1.0,
            temperature_c: 25.0,
            diode: Diode::None,
            aliasing: true,
            ..CalibrationOptions::default()
        }),
        ..Options::default()
    };
    show(
        "calibration of an unscaled volt trace, then the default analysis",
        n_calibration,
        &measure(&volts, &calibrating),
    );
    println!("{}", host.finish());
}
