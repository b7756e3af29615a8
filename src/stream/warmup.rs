//! The `"model": "auto"` warm-up: hold the first frames, identify the model on the first
//! `warmup_samples` samples, then compensate the held frames too.
//!
//! The protocol keeps one output frame per input frame, same length, same order, and drops
//! nothing, so the replies to the warm-up frames are delayed: the server reads frames and
//! holds their samples (in nm) until at least `warmup_samples` have arrived, identifies the
//! model on exactly the first `warmup_samples` of them, sends `ready`, and then sends the
//! replies to the held frames in their order before answering any later frame. The frame
//! that completes the warm-up is held whole, so the buffer holds fewer than
//! `warmup_samples + max_frame_samples` samples (`8 (warmup_samples + max_frame_samples)`
//! bytes plus one length per held frame): it is capped by `warmup_samples`, which the server
//! limits. While the model is being identified the server reads nothing more, so a client
//! that keeps sending is back-pressured by TCP rather than buffered.
//!
//! Identification is the batch pipeline itself: [`crate::analysis::pipeline::run`] on the
//! warm-up samples with the pipeline's default preprocessing, identification and Allan
//! options and the stream's `kalman` settings as the compensation options
//! ([`KalmanSettings::pipeline_options`]). The stream takes the report's selected model, its
//! state space (form, Q, R, prior) and its removed mean, so a stream with default settings and
//! `driftlab analyze` on the same samples pick the same model and filter with the same state
//! space. The pipeline's default preprocessing does not difference a series a runs test calls
//! non-stationary (it reports the verdict); neither does the stream, which reports the verdict
//! in `ready` (`warmup_stationary`).
//!
//! With `"kalman": {"method": "drift"}` the warm-up fits the structural drift model instead
//! ([`identify_drift`]): `analysis::drift::fit` (exact maximum likelihood, the fit of the
//! batch drift method) on the warm-up samples minus their mean, as the pipeline fits the
//! demeaned series.
//!
//! With `"channels": N` every channel is identified on its own `warmup_samples` samples
//! (the held frames carry `N warmup_samples` samples, interleaved); the buffer bound is N
//! times the one above.

use std::sync::atomic::{AtomicBool, Ordering};

use crate::analysis::drift::{self, Fit, FitOptions, Spec, StructuralStateSpace};
use crate::analysis::interrupt::Interrupt;
use crate::analysis::pipeline::{self, Control};
use crate::analysis::state_space::StateSpace;
use crate::analysis::{AnalysisError, ArmaModel};
use crate::trace::{Source, Trace, Unit};

use super::StreamError;
use super::protocol::{CandidateSummary, KalmanSettings};

/// Most samples a warm-up identifies on: 1,000,000 (8 MB held, 10 s at 100 kHz).
pub const MAX_WARMUP_SAMPLES: usize = 1_000_000;

/// The outcome of the warm-up identification.
#[derive(Debug, Clone, PartialEq)]
pub struct Identified {
    /// The selected model.
    pub model: ArmaModel,
    /// The state space the pipeline built for it with the stream's settings.
    pub state_space: StateSpace,
    /// The measurement variance R that runs, nm^2.
    pub measurement_variance_nm2: f64,
    /// Mean of the warm-up samples, nm (the pipeline's removed mean).
    pub mean_nm: f64,
    /// Whether the pipeline's runs tests found the warm-up samples stationary.
    pub stationary: bool,
    /// Every candidate with its criterion value.
    pub candidates: Vec<CandidateSummary>,
}

/// Identifies the model on the warm-up samples (nm) with the batch pipeline
/// ([`pipeline::run`] with [`KalmanSettings::pipeline_options`]). `cancelled` is polled by
/// the pipeline, so a stream that ends stops its identification. Cost: that of the pipeline
/// on the warm-up samples (dominated by the candidate fits), plus one copy of them.
pub fn identify(
    samples_nm: &[f64],
    rate_hz: f64,
    settings: &KalmanSettings,
    cancelled: &AtomicBool,
) -> Result<Identified, StreamError> {
    let trace = Trace {
        samples: samples_nm.to_vec(),
        rate_hz,
        unit: Unit::Nm,
        scale_nm_per_v: None,
        source: Source::default(),
    };
    let is_cancelled = || cancelled.load(Ordering::Relaxed);
    let control = Control {
        progress: &|_, _| {},
        cancelled: &is_cancelled,
    };
    let report = pipeline::run(&trace, &settings.pipeline_options(), &control)?.report;
    let comp = report
        .compensation
        .ok_or_else(|| AnalysisError::UnusableModel {
            model: "warm-up".into(),
            reason: "the warm-up analysis ran no Kalman compensation".into(),
        })?;
    if report.preprocessing.differenced {
        // Not reachable with the default preprocessing; the stream filters level-removed
        // samples and cannot follow a differenced model.
        return Err(AnalysisError::UnusableModel {
            model: comp.model.name(),
            reason: "the pipeline differenced the warm-up samples".into(),
        }
        .into());
    }
    let candidates = report
        .identification
        .candidates
        .iter()
        .map(|c| CandidateSummary {
            name: c.name.clone(),
            aic: (c.error.is_none() && c.aic.is_finite()).then_some(c.aic),
        })
        .collect();
    Ok(Identified {
        model: comp.model,
        state_space: comp.state_space,
        measurement_variance_nm2: comp.measurement_variance_nm2,
        mean_nm: report.preprocessing.mean_removed_nm,
        stationary: report.preprocessing.stationary,
        candidates,
    })
}

/// The outcome of the drift warm-up fit.
#[derive(Debug, Clone)]
pub struct DriftIdentified {
    /// The maximum-likelihood fit.
    pub fit: Fit,
    /// Its state space.
    pub state_space: StructuralStateSpace,
    /// Mean of the warm-up samples, nm (removed before the fit).
    pub mean_nm: f64,
}

/// Fits the structural drift model (`settings.drift_model`, AR order
/// `settings.drift_ar_order`, default 1) on the warm-up samples (nm) minus their mean with
/// `analysis::drift::fit`. `cancelled` is polled by the fit. Fewer samples than the fit needs
/// is an error naming both counts. Cost: that of the fit (tens of likelihood passes over the
/// samples), plus one copy of them.
pub fn identify_drift(
    samples_nm: &[f64],
    settings: &KalmanSettings,
    cancelled: &AtomicBool,
) -> Result<DriftIdentified, StreamError> {
    let mean_nm = if samples_nm.is_empty() {
        0.0
    } else {
        samples_nm.iter().sum::<f64>() / samples_nm.len() as f64
    };
    let demeaned: Vec<f64> = samples_nm.iter().map(|v| v - mean_nm).collect();
    let options = FitOptions {
        drift: settings.drift_model,
        ar_order: settings.drift_ar_order.unwrap_or(1),
        ..FitOptions::default()
    };
    let is_cancelled = || cancelled.load(Ordering::Relaxed);
    let fit = drift::fit(&demeaned, &options, Interrupt::new(&is_cancelled))?;
    let spec = Spec {
        drift: fit.drift,
        ar_order: fit.ar_order,
    };
    let state_space = StructuralStateSpace::new(&spec, &fit.params)?;
    Ok(DriftIdentified {
        fit,
        state_space,
        mean_nm,
    })
}

/// The held warm-up frames of one stream.
#[derive(Debug, Clone)]
pub struct Warmup {
    /// Samples needed before identification.
    target: usize,
    /// Held samples in nm, in arrival order.
    samples: Vec<f64>,
    /// Lengths of the held frames, in arrival order.
    frame_lens: Vec<usize>,
}

impl Warmup {
    /// A warm-up that identifies on `target` samples (1..=[`MAX_WARMUP_SAMPLES`]). The buffer
    /// is reserved up front for `target + max_frame_samples` samples, so holding never
    /// reallocates.
    pub fn new(target: usize, max_frame_samples: usize) -> Result<Warmup, StreamError> {
        Warmup::for_channels(target, 1, max_frame_samples)
    }

    /// A warm-up of `channels` interleaved channels that identifies each on `per_channel`
    /// samples (1..=[`MAX_WARMUP_SAMPLES`]): it holds `channels * per_channel` samples plus
    /// one frame.
    pub fn for_channels(
        per_channel: usize,
        channels: usize,
        max_frame_samples: usize,
    ) -> Result<Warmup, StreamError> {
        if !(1..=MAX_WARMUP_SAMPLES).contains(&per_channel) {
            return Err(StreamError::invalid(
                "warmup_samples",
                format!("got {per_channel}, allowed 1..={MAX_WARMUP_SAMPLES}"),
            ));
        }
        let target = per_channel.saturating_mul(channels.max(1));
        Ok(Warmup {
            target,
            samples: Vec::with_capacity(target.saturating_add(max_frame_samples)),
            frame_lens: Vec::new(),
        })
    }

    /// Bytes a warm-up of `target` samples holds at most (its samples, reserved up front).
    pub fn held_bytes(target: usize, max_frame_samples: usize) -> usize {
        target
            .saturating_add(max_frame_samples)
            .saturating_mul(std::mem::size_of::<f64>())
    }

    /// Holds one frame (nm). Returns true once at least `target` samples are held.
    pub fn hold(&mut self, frame_nm: &[f64]) -> bool {
        self.samples.extend_from_slice(frame_nm);
        self.frame_lens.push(frame_nm.len());
        self.is_complete()
    }

    /// True once at least `target` samples are held.
    pub fn is_complete(&self) -> bool {
        self.samples.len() >= self.target
    }

    /// The samples that identify the model: the first `target` (all held ones if fewer,
    /// i.e. when the client stopped early).
    pub fn identification_samples(&self) -> &[f64] {
        &self.samples[..self.samples.len().min(self.target)]
    }

    /// Number of samples needed.
    pub fn target(&self) -> usize {
        self.target
    }

    /// Number of samples held.
    pub fn held_samples(&self) -> usize {
        self.samples.len()
    }

    /// Number of frames held.
    pub fn held_frames(&self) -> usize {
        self.frame_lens.len()
    }

    /// The held frames in arrival order.
    pub fn frames(&self) -> impl Iterator<Item = &[f64]> {
        let mut start = 0;
        self.frame_lens.iter().map(move |&n| {
            let f = &self.samples[start..start + n];
            start += n;
            f
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holds_frames_in_order_until_the_target() {
        let mut w = Warmup::new(5, 4).expect("valid");
        assert!(!w.hold(&[1.0, 2.0]));
        assert!(!w.hold(&[3.0]));
        assert!(w.hold(&[4.0, 5.0, 6.0]));
        assert_eq!(w.identification_samples(), &[1.0, 2.0, 3.0, 4.0, 5.0]);
        let frames: Vec<&[f64]> = w.frames().collect();
        assert_eq!(
            frames,
            vec![&[1.0, 2.0][..], &[3.0][..], &[4.0, 5.0, 6.0][..]]
        );
        assert_eq!(w.held_samples(), 6);
        assert!(Warmup::new(0, 4).is_err());
        assert!(Warmup::new(MAX_WARMUP_SAMPLES + 1, 4).is_err());
    }
}
