//! The one error type of the analysis layer.

use thiserror::Error;

/// Why an analysis step could not produce a result.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum AnalysisError {
    /// The series is shorter than the step needs.
    #[error("{step} needs at least {needed} samples, the series has {got}")]
    TooFewSamples {
        step: &'static str,
        needed: usize,
        got: usize,
    },
    /// An option is outside its valid range.
    #[error("invalid option {name}: {reason}")]
    InvalidOption { name: &'static str, reason: String },
    /// The series has (numerically) zero variance, so correlations are undefined.
    #[error("the series is constant (zero variance); correlations are undefined")]
    ZeroVariance,
    /// A model is not usable for the requested step (e.g. non-stationary AR part).
    #[error("model {model} is not usable: {reason}")]
    UnusableModel { model: String, reason: String },
    /// A trap calibration could not be made or trusted (too few blocks, no convergence, a
    /// corner frequency near Nyquist, ...).
    #[error("calibration failed: {reason}")]
    Calibration { reason: String },
    /// The caller asked the computation to stop.
    #[error("cancelled")]
    Cancelled,
}
