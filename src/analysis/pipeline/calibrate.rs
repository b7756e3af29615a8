//! The pipeline's calibration step: runs [`crate::analysis::calibration`] on the recorded
//! signal of a trace when the options ask for it, and gives a volt trace without a scale its
//! nm scale from the calibration.
//!
//! Contract: a volt trace with a recorded `scale_nm_per_v` has nm samples; the recorded
//! volts are recovered as samples / scale, so Rd and Rf are reported per volt and can be set
//! beside the recorded scale. A volt trace without a scale has volt samples; it is
//! calibrated and then returned in nm (`samples x Rd`), with `scale_nm_per_v = Rd` and
//! `scale_source: "calibration"`. A trace recorded in nm or um is calibrated in nm (D in
//! nm^2/s, no Rd). O(N log N) (the calibration's FFT), one N-sized copy when the samples must
//! be rescaled.
//!
//! [`add_allan_fit`] fits the octave Allan variance of the analysed trace (in nm): the
//! report's "before" curve when it is that curve (octave taus, no differencing), else an
//! octave curve of the trace computed for the fit (O(N) more, one phase store).

use crate::analysis::AnalysisError;
use crate::analysis::allan::{self, AllanCurve, AllanOptions, DataKind, Deviation, TauSpec};
use crate::analysis::calibration::{self, AllanSample, Calibration, CalibrationOptions};
use crate::analysis::interrupt::{Interrupt, POLL_STRIDE};
use crate::trace::{Trace, Unit};

/// Adds the Allan-variance fit and the verdict to `calibration` (module doc); `octave_curve`
/// is the report's curve of `trace` when it has octave taus of the undifferenced samples.
pub fn add_allan_fit(
    calibration: &mut Calibration,
    octave_curve: Option<&AllanCurve>,
    trace: &Trace,
    options: &CalibrationOptions,
    allan_options: &AllanOptions,
    interrupt: Interrupt,
) -> Result<(), AnalysisError> {
    let computed;
    let curve = match octave_curve {
        Some(c) => c,
        None => {
            let octave = AllanOptions {
                taus: TauSpec::Octave,
                deviations: vec![Deviation::Adev],
                ..allan_options.clone()
            };
            computed = allan::overlapping_adev_reusing(
                &trace.samples,
                trace.rate_hz,
                DataKind::Frequency,
                &octave,
                &mut allan::AllanBuffers::default(),
                interrupt,
            )?;
            &computed
        }
    };
    let points: Vec<AllanSample> = curve
        .points
        .iter()
        .map(|p| AllanSample {
            m: p.m,
            variance_nm2: p.deviation * p.deviation,
            edf: p.edf,
        })
        .collect();
    let nm_per_unit = match trace.unit {
        Unit::V => trace.scale_nm_per_v.unwrap_or(1.0),
        Unit::Nm | Unit::Um => 1.0,
    };
    calibration::add_allan_fit(
        calibration,
        &points,
        trace.samples.len(),
        trace.rate_hz,
        nm_per_unit,
        options,
    )
}

/// The calibration of `trace`, and the trace rescaled to nm when it had no scale.
pub fn calibrate_trace(
    trace: &Trace,
    options: &CalibrationOptions,
    interrupt: Interrupt,
) -> Result<(Calibration, Option<Trace>), AnalysisError> {
    match (trace.unit, trace.scale_nm_per_v) {
        (Unit::V, Some(scale)) => {
            let volts = map_polled(&trace.samples, |x| x / scale, interrupt)?;
            let mut c =
                calibration::calibrate_polled(&volts, trace.rate_hz, false, options, interrupt)?;
            c.scale_source = Some("trace".into());
            Ok((c, None))
        }
        (Unit::V, None) => {
            let mut c = calibration::calibrate_polled(
                &trace.samples,
                trace.rate_hz,
                false,
                options,
                interrupt,
            )?;
            let nm_per_v = c
                .sensitivity
                .map(|s| s.rd_um_per_v * 1e3)
                .filter(|s| s.is_finite() && *s > 0.0)
                .ok_or_else(|| AnalysisError::Calibration {
                    reason: "the displacement sensitivity is not a positive number".into(),
                })?;
            c.scale_source = Some("calibration".into());
            let samples = map_polled(&trace.samples, |x| x * nm_per_v, interrupt)?;
            let scaled = Trace {
                samples,
                scale_nm_per_v: Some(nm_per_v),
                ..trace.clone()
            };
            Ok((c, Some(scaled)))
        }
        (Unit::Nm | Unit::Um, _) => {
            let mut c = calibration::calibrate_polled(
                &trace.samples,
                trace.rate_hz,
                true,
                options,
                interrupt,
            )?;
            c.scale_source = Some("nm".into());
            Ok((c, None))
        }
    }
}

/// `samples` mapped by `f` into a new vector, polling `interrupt` every [`POLL_STRIDE`].
fn map_polled(
    samples: &[f64],
    f: impl Fn(f64) -> f64,
    interrupt: Interrupt,
) -> Result<Vec<f64>, AnalysisError> {
    let mut out = Vec::with_capacity(samples.len());
    for chunk in samples.chunks(POLL_STRIDE) {
        interrupt.check()?;
        out.extend(chunk.iter().map(|&x| f(x)));
    }
    Ok(out)
}
