//! How `analysis::pipeline::run` wires its stages together: which series each Allan curve is
//! computed from (the raw samples, or the differenced working copy), that the compensated
//! trace is what the "after" curve sees, and that cancellation during identification stops
//! the run cleanly while the "before" curve is being computed on its own thread.
//!
//! The statistics themselves are tested against their references elsewhere (allan_*,
//! kalman_*, identification_*); here each curve is compared with the public Allan function
//! applied to the series the pipeline documents it uses.

use std::sync::atomic::{AtomicUsize, Ordering};

use driftlab::analysis::AnalysisError;
use driftlab::analysis::allan::{DataKind, overlapping_adev};
use driftlab::analysis::pipeline::{self, Control, Options, Stage};
use driftlab::analysis::stationarity;
use driftlab::trace::{Source, Trace, Unit};

/// SplitMix64 normals (Box-Muller), seeded.
fn normals(n: usize, seed: u64) -> Vec<f64> {
    let mut state = seed;
    let mut uniform = move || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 + 1e-300
    };
    (0..n)
        .map(|_| (-2.0 * uniform().ln()).sqrt() * (2.0 * std::f64::consts::PI * uniform()).cos())
        .collect()
}

fn trace(samples: Vec<f64>) -> Trace {
    Trace {
        samples,
        rate_hz: 1000.0,
        unit: Unit::Nm,
        scale_nm_per_v: None,
        source: Source::default(),
    }
}

/// An AR(1) bead-like series on an offset: stationary, so the runs tests accept it.
fn stationary(n: usize) -> Vec<f64> {
    let mut x = 0.0;
    normals(n, 7)
        .into_iter()
        .map(|e| {
            x = 0.6 * x + e;
            250.0 + x
        })
        .collect()
}

/// A random walk: its segment means wander, so the runs test rejects stationarity.
fn wandering(n: usize) -> Vec<f64> {
    let mut x = 0.0;
    normals(n, 11)
        .into_iter()
        .map(|e| {
            x += e;
            x
        })
        .collect()
}

/// The report's "before" curve is that of `before_series`, its "after" curve that of the
/// compensated output.
fn assert_curves_of(out: &pipeline::Output, before_series: &[f64], options: &Options) {
    let curve = |x: &[f64]| {
        overlapping_adev(x, 1000.0, DataKind::Frequency, &options.allan).expect("curve")
    };
    assert_eq!(out.report.allan.before, curve(before_series));
    assert_eq!(out.report.allan.after, curve(&out.compensated));
}

#[test]
fn undifferenced_curves_are_those_of_the_raw_and_the_compensated_samples() {
    let trace = trace(stationary(200_000));
    let options = Options::default();
    let out = pipeline::run(&trace, &options, &Control::none()).expect("pipeline");
    assert!(!out.report.preprocessing.differenced);
    assert_eq!(out.compensated.len(), trace.samples.len());

    assert_curves_of(&out, &trace.samples, &options);
    let t = &out.report.timings;
    let stages = t.preprocessing_s + t.identification_s + t.compensation_s + t.allan_s;
    assert!(
        stages <= t.total_s,
        "stages {stages} s exceed the total {} s",
        t.total_s
    );
}

#[test]
fn differenced_before_curve_is_that_of_the_differenced_demeaned_series() {
    let trace = trace(wandering(200_000));
    let mut options = Options::default();
    options.preprocessing.difference_if_nonstationary = true;
    let out = pipeline::run(&trace, &options, &Control::none()).expect("pipeline");
    assert!(
        !out.report.preprocessing.stationary,
        "a random walk must fail the runs test"
    );
    assert!(out.report.preprocessing.differenced);
    assert_eq!(out.compensated.len(), trace.samples.len() - 1);

    let mut working = stationarity::difference(&trace.samples);
    stationarity::remove_mean(&mut working);
    assert_curves_of(&out, &working, &options);
}

#[test]
fn cancelling_during_identification_stops_the_run() {
    let trace = trace(stationary(1 << 20));
    let polls = AtomicUsize::new(0);
    let seen_identification = AtomicUsize::new(0);
    let progress = |stage: Stage, _fraction: f64| {
        if stage == Stage::Identification {
            seen_identification.fetch_add(1, Ordering::SeqCst);
        }
    };
    // Cancel at the first poll after identification has reported progress, i.e. while the
    // "before" curve is running on its thread.
    let cancelled = || {
        polls.fetch_add(1, Ordering::SeqCst);
        seen_identification.load(Ordering::SeqCst) > 0
    };
    let control = Control {
        progress: &progress,
        cancelled: &cancelled,
    };
    let result = pipeline::run(&trace, &Options::default(), &control);
    assert!(
        matches!(result, Err(AnalysisError::Cancelled)),
        "expected Cancelled, got {:?}",
        result.map(|o| o.report.identification.selected)
    );
    assert!(seen_identification.load(Ordering::SeqCst) > 0);
}

/// Polls of `Control::cancelled` per stage (the stage of the last progress report) in one
/// run of `options` on `trace`, cancelling at the `cancel_at`-th poll of `cancel_in` if given;
/// returns the outcome, the polls per stage and the polls after the cancel was raised.
fn polls_per_stage(
    trace: &Trace,
    options: &Options,
    cancel: Option<(Stage, usize)>,
) -> (Result<(), AnalysisError>, Vec<(Stage, usize)>, usize) {
    use std::sync::Mutex;
    let stages = [
        Stage::Preprocessing,
        Stage::Identification,
        Stage::Compensation,
        Stage::Allan,
    ];
    let state = Mutex::new((Stage::Preprocessing, [0usize; 4], None::<usize>, 0usize));
    let index = |s: Stage| stages.iter().position(|&t| t == s).expect("a stage");
    let progress = |stage: Stage, _fraction: f64| {
        state.lock().expect("state").0 = stage;
    };
    let cancelled = || {
        let mut s = state.lock().expect("state");
        let at = index(s.0);
        s.1[at] += 1;
        s.3 += 1;
        if s.2.is_none()
            && let Some((stage, nth)) = cancel
            && stage == s.0
            && s.1[at] >= nth
        {
            s.2 = Some(s.3);
        }
        s.2.is_some()
    };
    let control = Control {
        progress: &progress,
        cancelled: &cancelled,
    };
    let outcome = pipeline::run(trace, options, &control).map(|_| ());
    let (_, counts, raised_at, total) = state.into_inner().expect("state");
    let per_stage = stages.iter().copied().zip(counts).collect();
    (outcome, per_stage, raised_at.map_or(0, |r| total - r))
}

fn drift_with_family() -> Options {
    let mut options = Options::default();
    options.compensation.method = pipeline::CompensationMethod::Drift;
    options.allan.deviations = driftlab::analysis::allan::Deviation::ALL.to_vec();
    options
}

/// Every stage whose work grows with the record asks for cancellation at least once per
/// `POLL_STRIDE` samples it walks (the bound on the delay of a cancel request or a time
/// limit; `benches/cancel.rs` measures it in seconds), not only at its start and end.
#[test]
fn every_long_stage_polls_for_cancellation_at_the_interrupt_stride() {
    use driftlab::analysis::interrupt::POLL_STRIDE;
    let n = 1 << 20;
    let trace = trace(stationary(n));
    let strides = n / POLL_STRIDE;
    for (label, options) in [
        ("kalman", Options::default()),
        ("drift", drift_with_family()),
    ] {
        let (outcome, per_stage, _) = polls_per_stage(&trace, &options, None);
        assert_eq!(outcome, Ok(()), "{label}");
        for (stage, polls) in per_stage {
            assert!(
                polls >= strides,
                "{label}: {polls} polls in {}, want at least {strides}",
                stage.as_str()
            );
        }
    }
}

/// A cancel raised in the middle of the drift model's fit ends the run within a few polls
/// (each thread returns at its next one), not at the end of the stage.
#[test]
fn a_cancel_inside_the_drift_fit_ends_the_run_at_the_next_polls() {
    let trace = trace(stationary(1 << 18));
    let options = drift_with_family();
    let (_, uncancelled, _) = polls_per_stage(&trace, &options, None);
    let in_fit = uncancelled
        .iter()
        .find(|(s, _)| *s == Stage::Compensation)
        .map(|(_, p)| *p)
        .expect("compensation polls");
    let (outcome, _, after) =
        polls_per_stage(&trace, &options, Some((Stage::Compensation, in_fit / 4)));
    assert_eq!(outcome, Err(AnalysisError::Cancelled));
    assert!(
        after <= 8,
        "{after} polls after the cancel (the stage makes {in_fit})"
    );
}
