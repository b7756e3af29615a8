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
//! Identification runs [`crate::analysis::selection::identify`] with the selection options
//! of the batch pipeline on the demeaned warm-up samples (mean removed as the pipeline's
//! preprocessing does), so the same samples give the same model as `driftlab analyze`.

use crate::analysis::selection::{SelectionOptions, identify as select};
use crate::analysis::state_space::StateSpace;
use crate::analysis::stationarity::remove_mean;
use crate::analysis::{AnalysisError, ArmaModel};

use super::StreamError;
use super::corrector::state_space;
use super::protocol::{CandidateSummary, KalmanSettings};

/// The outcome of the warm-up identification.
#[derive(Debug, Clone, PartialEq)]
pub struct Identified {
    /// The selected model.
    pub model: ArmaModel,
    /// The state space built for it with the stream's settings.
    pub state_space: StateSpace,
    /// The measurement variance R that runs, nm^2.
    pub measurement_variance_nm2: f64,
    /// Mean of the warm-up samples, nm (the pipeline's removed mean).
    pub mean_nm: f64,
    /// Every candidate with its criterion value.
    pub candidates: Vec<CandidateSummary>,
}

/// Identifies the model on the warm-up samples as the batch pipeline does: remove the mean
/// ([`remove_mean`]), run [`crate::analysis::selection::identify`] with `selection` (the
/// pipeline's default options unless the client chose others), take the selected model,
/// resolve R with `settings.measurement_noise` on the demeaned samples, and build the state
/// space of `settings.form`. Cost: that of `identify` on the warm-up samples, plus one copy.
pub fn identify(
    samples_nm: &[f64],
    rate_hz: f64,
    settings: &KalmanSettings,
    selection: &SelectionOptions,
) -> Result<Identified, StreamError> {
    let mut x = samples_nm.to_vec();
    let mean_nm = remove_mean(&mut x);
    let found = select(&x, rate_hz, selection, &mut |_, _| Ok(()))?;
    let model = found
        .selected_model()
        .ok_or_else(|| AnalysisError::UnusableModel {
            model: found.selected.clone(),
            reason: "the selected candidate has no parameters".into(),
        })?;
    let r = settings.measurement_noise.resolve(&x, &model)?;
    let ss = state_space(&model, settings, r)?;
    let candidates = found
        .candidates
        .iter()
        .map(|c| CandidateSummary {
            name: c.name.clone(),
            aic: (c.error.is_none() && c.aic.is_finite()).then_some(c.aic),
        })
        .collect();
    Ok(Identified {
        model,
        state_space: ss,
        measurement_variance_nm2: r,
        mean_nm,
        candidates,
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
    /// A warm-up that identifies on `target` samples (>= 1). The buffer is reserved up front
    /// for `target + max_frame_samples` samples, so holding never reallocates.
    pub fn new(target: usize, max_frame_samples: usize) -> Result<Warmup, StreamError> {
        if target == 0 {
            return Err(StreamError::invalid("warmup_samples", "must be >= 1"));
        }
        Ok(Warmup {
            target,
            samples: Vec::with_capacity(target + max_frame_samples),
            frame_lens: Vec::new(),
        })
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
    }
}
