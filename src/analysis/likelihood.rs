//! Exact Gaussian log-likelihood of a zero-mean ARMA(p, q) model by the Kalman filter.
//!
//! Reference: Harvey (1989), *Forecasting, Structural Time Series Models and the Kalman
//! Filter*, ch. 3 (the ARMA state space, sec. 3.4, and the prediction-error decomposition);
//! Durbin & Koopman (2012), sec. 7.2; the same computation as statsmodels' `ARIMA(..).llf`
//! with `trend='n'`. The model is put in the Harvey form with its stationary prior and no
//! measurement noise ([`StateSpace::harvey`]), and
//! `ln L = -0.5 sum_t (ln(2 pi F_t) + v_t^2 / F_t)` with the one-step prediction errors `v_t`
//! and their variances `F_t`.
//!
//! This is the [`KalmanFilter`] on that state space, asked for innovations only: the
//! covariance recursion runs until the gain has converged (tolerance
//! [`DEFAULT_CONVERGENCE_TOLERANCE`](super::kalman::DEFAULT_CONVERGENCE_TOLERANCE)), after
//! which `F` is constant and each sample costs O(m) in the filter's steady-state loop
//! (`m = max(p, q + 1)`, fixed-size arrays for m <= 8).
//! Cost: O(N m) time after a transient of typically tens of samples; memory: the residual
//! buffer (N values, caller-owned, capacity reused) and O(m^2), or, for the streamed form
//! used by model selection, one block of 4096 prediction errors instead of the buffer.

use super::kalman::{KalmanFilter, KalmanOptions};
use super::state_space::StateSpace;
use super::{AnalysisError, ArmaModel};

/// Residuals are appended in blocks of this many samples: growing the vector block by block
/// zeroes each block while it is in cache, instead of a separate pass over N values.
const BLOCK: usize = 4096;

/// Exact Gaussian log-likelihood of the zero-mean series `x` under `model`.
///
/// `residuals` is cleared and filled with the N one-step prediction errors
/// `v_t = x_t - E[x_t | x_0..x_{t-1}]` (its capacity is reused). Errors: an empty series,
/// a non-stationary or non-finite model, or non-finite samples.
pub fn gaussian_loglik(
    x: &[f64],
    model: &ArmaModel,
    residuals: &mut Vec<f64>,
) -> Result<f64, AnalysisError> {
    if x.is_empty() {
        return Err(AnalysisError::TooFewSamples {
            step: "Gaussian log-likelihood",
            needed: 1,
            got: 0,
        });
    }
    let ss = StateSpace::harvey(model, 0.0)?;
    let mut kf = KalmanFilter::new(&ss, &KalmanOptions::default())?;
    residuals.clear();
    residuals.reserve(x.len());
    for block in x.chunks(BLOCK) {
        let start = residuals.len();
        residuals.resize(start + block.len(), 0.0);
        kf.innovations(block, &mut residuals[start..]);
    }
    finish(&kf, model)
}

/// [`gaussian_loglik`] without a series-length buffer: the prediction errors are handed to
/// `on_block` in blocks of at most 4096 values, in order, while they are in cache (the same
/// blocks and arithmetic as [`gaussian_loglik`], so the log-likelihood is identical). An
/// `Err` from `on_block` stops the pass and is returned. Memory O(m^2 + 4096).
pub(crate) fn gaussian_loglik_streamed(
    x: &[f64],
    model: &ArmaModel,
    on_block: &mut dyn FnMut(&[f64]) -> Result<(), AnalysisError>,
) -> Result<f64, AnalysisError> {
    if x.is_empty() {
        return Err(AnalysisError::TooFewSamples {
            step: "Gaussian log-likelihood",
            needed: 1,
            got: 0,
        });
    }
    let ss = StateSpace::harvey(model, 0.0)?;
    let mut kf = KalmanFilter::new(&ss, &KalmanOptions::default())?;
    let mut buf = vec![0.0; BLOCK.min(x.len())];
    for block in x.chunks(BLOCK) {
        let v = &mut buf[..block.len()];
        kf.innovations(block, v);
        on_block(v)?;
    }
    finish(&kf, model)
}

/// The checks and the log-likelihood at the end of a filter pass.
fn finish(kf: &KalmanFilter, model: &ArmaModel) -> Result<f64, AnalysisError> {
    if kf.missing_samples() > 0 {
        return Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: format!(
                "the series contains {} non-finite values",
                kf.missing_samples()
            ),
        });
    }
    if let Some(t) = kf.degenerate_at() {
        return Err(AnalysisError::UnusableModel {
            model: model.name(),
            reason: format!("prediction error variance is not positive at sample {t}"),
        });
    }
    let llf = kf.loglik();
    if !llf.is_finite() {
        return Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: "the log-likelihood is not finite (samples too large?)".into(),
        });
    }
    Ok(llf)
}
