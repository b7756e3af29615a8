//! The corrector of one live stream: frames in, compensated frames out, running statistics.
//!
//! [`Corrector::process`] subtracts the stream's offset (the zero-mean model's level), runs
//! [`KalmanFilter::process`] on the frame (for the `residual` output, subtracts the estimate
//! from the measurement, as the pipeline does), and folds input and output into the running
//! variance and Allan deviation. A corrector of `"method": "drift"` ([`Corrector::drift`])
//! runs the structural drift model's [`OnlineDriftFilter`] instead and outputs the samples
//! minus their filtered drift, `y - d(t|t)`, the same values as
//! `analysis::drift::filtered_drift` on the concatenated samples. The filter carries its whole state across calls and its
//! switch to the steady-state gain depends only on the sample index, so frames of any sizes
//! give exactly the output of `analysis::kalman::filter` on the concatenated samples (the
//! batch pipeline's compensation step).
//!
//! [`Codec`] turns binary frames into samples in nm and back: little-endian f32 or f64,
//! scaled by the unit (`um` x 1000, `V` x `scale_nm_per_v`), checked for a whole, non-zero
//! number of samples, the frame limit and finiteness before anything is filtered, so a bad
//! frame leaves the stream's state untouched.
//!
//! Per frame of n samples: O(n m^2) for the filter (m the state dimension, after the first
//! tens of samples), O(n K) for the running Allan deviations at K octave factors, O(n) for
//! the rest; per `stats`, O(K) for the Allan intervals (one EDF and one chi-squared interval
//! per factor). Memory: the two Allan rings (`32 (2 m_max + 4096)` bytes, 8.5 MB at the default
//! `m_max = 2^17`) plus one scratch frame; nothing is allocated per sample, and the scratch
//! buffers are reused from frame to frame.

use crate::analysis::allan::{chi2_interval, greenhall_edf};
use crate::analysis::drift::{OnlineDriftFilter, StructuralStateSpace};
use crate::analysis::kalman::{KalmanFilter, KalmanOptions};
use crate::analysis::pipeline::CompensatedOutput;
use crate::analysis::state_space::{Form, StateSpace};
use crate::analysis::{AnalysisError, ArmaModel};
use crate::trace::Unit;

use super::StreamError;

/// Confidence of the running Allan deviation's intervals (Stable32's, the batch default).
const LIVE_CONFIDENCE: f64 = 0.683;
use super::protocol::{AllanPair, KalmanSettings, SampleFormat};
use super::running_allan::{DEFAULT_MAX_M, RunningAllan};
use super::running_variance::RunningVariance;

/// Decoder and encoder of binary sample frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Codec {
    /// Wire encoding, both directions.
    pub format: SampleFormat,
    /// Factor from the wire unit to nm on input.
    pub nm_per_unit: f64,
    /// Largest number of samples in one frame.
    pub max_frame_samples: usize,
}

impl Codec {
    /// A codec for `format` samples in `unit` (`scale_nm_per_v` required for volts).
    pub fn new(
        format: SampleFormat,
        unit: Unit,
        scale_nm_per_v: Option<f64>,
        max_frame_samples: usize,
    ) -> Result<Codec, StreamError> {
        let nm_per_unit = match (unit, scale_nm_per_v) {
            (Unit::Nm, _) => 1.0,
            (Unit::Um, _) => 1000.0,
            (Unit::V, Some(s)) if s.is_finite() && s > 0.0 => s,
            (Unit::V, Some(s)) => {
                return Err(StreamError::invalid(
                    "scale_nm_per_v",
                    format!("must be finite and > 0, got {s}"),
                ));
            }
            (Unit::V, None) => {
                return Err(StreamError::invalid(
                    "scale_nm_per_v",
                    "is required when the unit is volts",
                ));
            }
        };
        if max_frame_samples == 0 {
            return Err(StreamError::invalid("max_frame_samples", "must be >= 1"));
        }
        Ok(Codec {
            format,
            nm_per_unit,
            max_frame_samples,
        })
    }

    /// Decodes a frame into `out` (cleared first; its capacity is reused) in nm.
    /// Errors, with `out` left empty, for an empty or ragged frame, too many samples, or a
    /// non-finite sample.
    pub fn decode(&self, frame: &[u8], out: &mut Vec<f64>) -> Result<(), StreamError> {
        out.clear();
        let size = self.format.sample_bytes();
        if frame.is_empty() || !frame.len().is_multiple_of(size) {
            return Err(StreamError::BadFrameLength {
                bytes: frame.len(),
                sample_bytes: size,
            });
        }
        let samples = frame.len() / size;
        if samples > self.max_frame_samples {
            return Err(StreamError::FrameTooLarge {
                samples,
                max: self.max_frame_samples,
            });
        }
        let scale = self.nm_per_unit;
        match self.format {
            SampleFormat::F32le => out.extend(
                frame
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64 * scale),
            ),
            SampleFormat::F64le => out.extend(frame.chunks_exact(8).map(|b| {
                f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) * scale
            })),
        }
        // One branch-free pass to test, a second only to name the culprit.
        if !out.iter().fold(true, |ok, v| ok & v.is_finite()) {
            let index = out.iter().position(|v| !v.is_finite()).unwrap_or(0);
            let value = out[index];
            out.clear();
            return Err(StreamError::NonFinite { index, value });
        }
        Ok(())
    }

    /// Encodes samples in nm into `out` (cleared first) in the wire format.
    pub fn encode(&self, nm: &[f64], out: &mut Vec<u8>) {
        out.clear();
        out.reserve(nm.len() * self.format.sample_bytes());
        match self.format {
            SampleFormat::F32le => {
                for &v in nm {
                    out.extend_from_slice(&(v as f32).to_le_bytes());
                }
            }
            SampleFormat::F64le => {
                for &v in nm {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
    }
}

/// The state space the batch pipeline builds for `model` with `settings` and measurement
/// variance `r_nm2`: the paper form (Q = q_scale sigma_a^2 I) or the Harvey form.
pub fn state_space(
    model: &ArmaModel,
    settings: &KalmanSettings,
    r_nm2: f64,
) -> Result<StateSpace, AnalysisError> {
    match settings.form {
        Form::Paper => StateSpace::paper(model, settings.q_scale, r_nm2),
        Form::Harvey => StateSpace::harvey(model, r_nm2),
    }
}

/// Settings of a [`Corrector`] beyond its state space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CorrectorSettings {
    /// Sampling rate, Hz (for the Allan taus).
    pub rate_hz: f64,
    /// Level subtracted before filtering, nm.
    pub offset_nm: f64,
    /// Add the offset back to the output (estimate output only).
    pub restore_offset: bool,
    /// The filtered estimate or the residual `y - estimate` (the pipeline's
    /// `compensation.output`).
    pub output: CompensatedOutput,
    /// Largest Allan averaging factor (power of two).
    pub allan_max_m: usize,
}

impl Default for CorrectorSettings {
    fn default() -> Self {
        CorrectorSettings {
            rate_hz: 1.0,
            offset_nm: 0.0,
            restore_offset: false,
            output: CompensatedOutput::Estimate,
            allan_max_m: DEFAULT_MAX_M,
        }
    }
}

/// The filter of a corrector, its state carried across frames.
// One per stream channel, built once and never moved in a loop: boxing the larger variant
// would only add an indirection to every frame.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
enum Engine {
    /// The Kalman filter of an ARMA model (`"method": "kalman"`).
    Kalman(KalmanFilter),
    /// The structural drift model's filtered drift (`"method": "drift"`).
    Drift(OnlineDriftFilter),
}

/// The streaming compensation of one stream.
#[derive(Debug, Clone)]
pub struct Corrector {
    filter: Engine,
    /// Offset and output settings.
    settings: CorrectorSettings,
    /// Scratch: the current frame minus the offset (capacity reused).
    shifted: Vec<f64>,
    /// Running statistics of the (offset-free) input and of the compensated output.
    var_in: RunningVariance,
    var_out: RunningVariance,
    allan_in: RunningAllan,
    allan_out: RunningAllan,
}

impl Corrector {
    /// A corrector at sample 0.
    pub fn new(
        ss: &StateSpace,
        kalman: &KalmanOptions,
        settings: CorrectorSettings,
    ) -> Result<Corrector, StreamError> {
        if settings.restore_offset && settings.output == CompensatedOutput::Residual {
            return Err(StreamError::invalid(
                "restore_offset",
                "applies to the estimate output only; a residual carries no offset",
            ));
        }
        if !settings.offset_nm.is_finite() {
            return Err(StreamError::invalid(
                "offset_nm",
                format!("must be finite, got {}", settings.offset_nm),
            ));
        }
        Corrector::with_engine(Engine::Kalman(KalmanFilter::new(ss, kalman)?), settings)
    }

    /// A corrector of the structural drift model at sample 0: its output is the offset-free
    /// input minus the filtered drift. `settings.output` must be the default and
    /// `restore_offset` false (the output is a deviation from the drift, which carries the
    /// level).
    pub fn drift(
        ss: &StructuralStateSpace,
        settings: CorrectorSettings,
    ) -> Result<Corrector, StreamError> {
        if settings.restore_offset || settings.output != CompensatedOutput::Estimate {
            return Err(StreamError::invalid(
                "kalman.method",
                "\"drift\" outputs the samples minus the filtered drift; restore_offset and \
                 output \"residual\" apply to \"kalman\" only",
            ));
        }
        if !settings.offset_nm.is_finite() {
            return Err(StreamError::invalid(
                "offset_nm",
                format!("must be finite, got {}", settings.offset_nm),
            ));
        }
        Corrector::with_engine(Engine::Drift(OnlineDriftFilter::new(ss)), settings)
    }

    fn with_engine(filter: Engine, settings: CorrectorSettings) -> Result<Corrector, StreamError> {
        let allan_in = RunningAllan::octave(settings.rate_hz, settings.allan_max_m)?;
        Ok(Corrector {
            filter,
            settings,
            shifted: Vec::new(),
            var_in: RunningVariance::new(),
            var_out: RunningVariance::new(),
            allan_out: allan_in.clone(),
            allan_in,
        })
    }

    /// Compensates one frame of samples in nm into `out_nm` (same length).
    pub fn process(&mut self, input_nm: &[f64], out_nm: &mut [f64]) -> Result<(), StreamError> {
        if input_nm.len() != out_nm.len() {
            return Err(StreamError::invalid(
                "output frame",
                format!("has {} samples, the input {}", out_nm.len(), input_nm.len()),
            ));
        }
        let offset = self.settings.offset_nm;
        self.shifted.clear();
        self.shifted.extend(input_nm.iter().map(|&v| v - offset));
        let residual = match &mut self.filter {
            Engine::Kalman(filter) => {
                filter.process(&self.shifted, out_nm)?;
                self.settings.output == CompensatedOutput::Residual
            }
            Engine::Drift(filter) => {
                filter.process(&self.shifted, out_nm)?;
                true
            }
        };
        if residual {
            for (o, &y) in out_nm.iter_mut().zip(&self.shifted) {
                *o = y - *o;
            }
        }
        self.var_in.push(&self.shifted);
        self.var_out.push(out_nm);
        RunningAllan::push_pair(
            &mut self.allan_in,
            &self.shifted,
            &mut self.allan_out,
            out_nm,
        );
        if self.settings.restore_offset {
            for v in out_nm.iter_mut() {
                *v += offset;
            }
        }
        Ok(())
    }

    /// Like [`Corrector::process`], resizing `out_nm` to the frame (capacity reused).
    pub fn process_into(
        &mut self,
        input_nm: &[f64],
        out_nm: &mut Vec<f64>,
    ) -> Result<(), StreamError> {
        out_nm.clear();
        out_nm.resize(input_nm.len(), 0.0);
        self.process(input_nm, out_nm)
    }

    /// Samples filtered so far.
    pub fn samples(&self) -> u64 {
        self.var_in.count()
    }

    /// The settings it runs with.
    pub fn settings(&self) -> &CorrectorSettings {
        &self.settings
    }

    /// Population variance of the offset-free input, nm^2 (None before the first sample).
    pub fn variance_in_nm2(&self) -> Option<f64> {
        finite(self.var_in.variance())
    }

    /// Population variance of the compensated output (before the offset is restored), nm^2.
    pub fn variance_out_nm2(&self) -> Option<f64> {
        finite(self.var_out.variance())
    }

    /// Running Allan deviation of input and output at the octave factors with terms.
    pub fn allan(&self) -> Vec<AllanPair> {
        self.allan_in
            .points()
            .into_iter()
            .zip(self.allan_out.points())
            .map(|(i, o)| {
                // N samples give N - 2m + 1 terms and N + 1 phase points.
                let n_phase = usize::try_from(i.terms)
                    .unwrap_or(usize::MAX)
                    .saturating_add(2 * i.m);
                let edf = greenhall_edf(0, 2, i.m, n_phase, true, false).ok();
                let bounds = |dev: f64| {
                    edf.and_then(|e| chi2_interval(dev, e, LIVE_CONFIDENCE).ok())
                        .filter(|(lo, hi)| lo.is_finite() && hi.is_finite())
                };
                let (bi, bo) = (bounds(i.deviation_nm), bounds(o.deviation_nm));
                AllanPair {
                    m: i.m,
                    tau_s: i.tau_s,
                    terms: i.terms,
                    deviation_in_nm: i.deviation_nm,
                    deviation_out_nm: o.deviation_nm,
                    edf,
                    lower_in_nm: bi.map(|b| b.0),
                    upper_in_nm: bi.map(|b| b.1),
                    lower_out_nm: bo.map(|b| b.0),
                    upper_out_nm: bo.map(|b| b.1),
                }
            })
            .collect()
    }

    /// Index of the first sample filtered with the steady-state gain.
    pub fn converged_at(&self) -> Option<usize> {
        match &self.filter {
            Engine::Kalman(filter) => filter.converged_at(),
            Engine::Drift(filter) => filter.converged_at(),
        }
    }

    /// `"method": "drift"`: the filtered drift of the last sample in the input's frame (the
    /// offset added back), nm, and its standard deviation, nm; None for the Kalman method and
    /// before the first sample.
    pub fn drift_nm(&self) -> Option<(f64, f64)> {
        match &self.filter {
            Engine::Kalman(_) => None,
            Engine::Drift(filter) => filter
                .last()
                .map(|(d, var)| (d + self.settings.offset_nm, var.max(0.0).sqrt())),
        }
    }

    /// Heap memory held by the statistics and scratch, bytes.
    pub fn memory_bytes(&self) -> usize {
        self.allan_in.memory_bytes() + self.allan_out.memory_bytes() + self.shifted.capacity() * 8
    }
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn codec(format: SampleFormat) -> Codec {
        Codec::new(format, Unit::Nm, None, 4).expect("valid")
    }

    #[test]
    fn decode_checks_length_limit_and_finiteness() {
        let mut out = Vec::new();
        let c = codec(SampleFormat::F32le);
        assert!(matches!(
            c.decode(&[0; 6], &mut out),
            Err(StreamError::BadFrameLength {
                bytes: 6,
                sample_bytes: 4
            })
        ));
        assert!(matches!(
            c.decode(&[], &mut out),
            Err(StreamError::BadFrameLength { .. })
        ));
        assert!(matches!(
            c.decode(&[0; 20], &mut out),
            Err(StreamError::FrameTooLarge { samples: 5, max: 4 })
        ));
        let mut frame = Vec::new();
        for v in [1.0f32, f32::NAN] {
            frame.extend_from_slice(&v.to_le_bytes());
        }
        assert!(matches!(
            c.decode(&frame, &mut out),
            Err(StreamError::NonFinite { index: 1, .. })
        ));
        assert!(out.is_empty());
    }

    #[test]
    fn units_scale_to_nm_and_huge_volts_overflow_to_an_error() {
        let mut out = Vec::new();
        let um = Codec::new(SampleFormat::F64le, Unit::Um, None, 8).expect("valid");
        um.decode(&1.5f64.to_le_bytes(), &mut out).expect("decodes");
        assert_eq!(out, vec![1500.0]);
        let v = Codec::new(SampleFormat::F64le, Unit::V, Some(2.0), 8).expect("valid");
        assert!(v.decode(&f64::MAX.to_le_bytes(), &mut out).is_err());
        assert!(Codec::new(SampleFormat::F64le, Unit::V, None, 8).is_err());
        assert!(Codec::new(SampleFormat::F64le, Unit::V, Some(-1.0), 8).is_err());
    }

    #[test]
    fn encode_round_trips_f64_exactly() {
        let c = codec(SampleFormat::F64le);
        let x = [1.25, -3.0e-7, 4.0e9];
        let mut bytes = Vec::new();
        c.encode(&x, &mut bytes);
        let mut back = Vec::new();
        c.decode(&bytes, &mut back).expect("decodes");
        assert_eq!(back, x);
    }
}
