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

use crate::analysis::AnalysisError;
use crate::analysis::calibration::{self, Calibration, CalibrationOptions};
use crate::trace::{Trace, Unit};

/// The calibration of `trace`, and the trace rescaled to nm when it had no scale.
pub fn calibrate_trace(
    trace: &Trace,
    options: &CalibrationOptions,
) -> Result<(Calibration, Option<Trace>), AnalysisError> {
    match (trace.unit, trace.scale_nm_per_v) {
        (Unit::V, Some(scale)) => {
            let volts: Vec<f64> = trace.samples.iter().map(|x| x / scale).collect();
            let mut c = calibration::calibrate(&volts, trace.rate_hz, false, options)?;
            c.scale_source = Some("trace".into());
            Ok((c, None))
        }
        (Unit::V, None) => {
            let mut c = calibration::calibrate(&trace.samples, trace.rate_hz, false, options)?;
            let nm_per_v = c
                .sensitivity
                .map(|s| s.rd_um_per_v * 1e3)
                .filter(|s| s.is_finite() && *s > 0.0)
                .ok_or_else(|| AnalysisError::Calibration {
                    reason: "the displacement sensitivity is not a positive number".into(),
                })?;
            c.scale_source = Some("calibration".into());
            let scaled = Trace {
                samples: trace.samples.iter().map(|x| x * nm_per_v).collect(),
                scale_nm_per_v: Some(nm_per_v),
                ..trace.clone()
            };
            Ok((c, Some(scaled)))
        }
        (Unit::Nm | Unit::Um, _) => {
            let mut c = calibration::calibrate(&trace.samples, trace.rate_hz, true, options)?;
            c.scale_source = Some("nm".into());
            Ok((c, None))
        }
    }
}
