//! The online corrector for one live stream: pure streaming numerics, no I/O, no async.
//!
//! The WebSocket route (`api::stream`) decodes messages and drives these types; everything
//! here is usable on its own for a lab program that filters frames in-process.
//!
//! - [`protocol`]: serde types of the `start`, `stop`, `ready`, `stats`, `error` and `summary`
//!   messages.
//! - [`corrector`]: [`corrector::Corrector`], the Kalman filter of `analysis::kalman` applied
//!   frame by frame with its state carried across frames, plus the running statistics; and the
//!   frame codec (little-endian f32/f64, validated: whole samples, finite values).
//! - [`channels`]: interleaved channels, one corrector each.
//! - [`warmup`]: the `"auto"` warm-up: the held frames (bounded by `warmup_samples` plus one
//!   frame) and the identification by the batch pipeline itself (`analysis::pipeline::run`).
//! - [`running_allan`]: running overlapping Allan deviation at octave factors in bounded
//!   memory.
//! - [`running_variance`]: running mean and variance (Welford / Chan merge).
//!
//! Streaming the samples of a trace through a [`corrector::Corrector`] in frames of any sizes
//! gives the same compensated samples as `analysis::kalman::filter` on the whole trace with
//! the same state space (the filter's steady-state switch depends only on the sample index),
//! and the running Allan deviation at the end equals the batch overlapping ADEV. The same
//! holds for `"method": "drift"` against `analysis::drift::filtered_drift`, and for each
//! channel of an interleaved stream against a stream of that channel alone.

pub mod channels;
pub mod corrector;
pub mod protocol;
pub mod running_allan;
pub mod running_variance;
pub mod warmup;

use thiserror::Error;

use crate::analysis::AnalysisError;

/// Why a stream could not be set up or a frame could not be processed.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum StreamError {
    /// A setting of the stream is invalid.
    #[error("invalid {name}: {reason}")]
    Invalid { name: &'static str, reason: String },
    /// A binary frame is empty or not a whole number of samples.
    #[error(
        "frame of {bytes} bytes is not a whole, non-zero number of {sample_bytes}-byte samples"
    )]
    BadFrameLength { bytes: usize, sample_bytes: usize },
    /// A frame of interleaved channels holds a partial sample group.
    #[error(
        "frame of {samples} samples is not a whole number of {channels}-channel sample groups          (samples are interleaved x0 y0 x1 y1 ..)"
    )]
    RaggedGroups { samples: usize, channels: usize },
    /// A binary frame holds more samples than allowed.
    #[error("frame of {samples} samples exceeds the limit of {max} samples per frame")]
    FrameTooLarge { samples: usize, max: usize },
    /// A sample is NaN or infinite (after the unit scale).
    #[error("sample {index} of the frame is not finite ({value})")]
    NonFinite { index: usize, value: f64 },
    /// The analysis layer refused (model, state space, identification).
    #[error(transparent)]
    Analysis(#[from] AnalysisError),
}

impl StreamError {
    pub(crate) fn invalid(name: &'static str, reason: impl Into<String>) -> Self {
        StreamError::Invalid {
            name,
            reason: reason.into(),
        }
    }
}
