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
//! which `F` is constant and each sample is one step of the filter's steady-state loop
//! (`m = max(p, q + 1)`).
//! For a pure AR(p) model the steady state is exact from sample p on: the prediction error
//! is the FIR `v_t = x_t - sum_i phi_i x_{t-i}` with the constant variance F. So the filter
//! runs on the first block of 4096 samples only (where its gain converges), and the rest is
//! that FIR, which has no sample-to-sample dependency, its squares summed with the filter's
//! steady F. The numbers agree with the filter's to rounding (the same model, the same F); a
//! non-finite sample is counted as the filter counts it.
//!
//! Contract: [`gaussian_loglik`] and its streamed form `gaussian_loglik_streamed` return the
//! same value for the same input. Complexity: O(N m^2) time after a transient of typically
//! tens of samples (O(N p) for a pure AR); memory the residual buffer (N values,
//! caller-owned, capacity reused) and O(m^2), or, in the streamed form used by model
//! selection, one block of 4096 prediction errors instead of the buffer.

use super::ar::prediction_errors;
use super::kalman::{KalmanFilter, KalmanOptions};
use super::state_space::StateSpace;
use super::{AnalysisError, ArmaModel};

/// Residuals are appended in blocks of this many samples: growing the vector block by block
/// zeroes each block while it is in cache, instead of a separate pass over N values.
const BLOCK: usize = 4096;

/// ln(2 pi), the constant of the filter's own log-likelihood.
const LN_2PI: f64 = 1.837_877_066_409_345_5;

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
    residuals.clear();
    residuals.reserve(x.len());
    gaussian_loglik_streamed(x, model, &mut |v| {
        residuals.extend_from_slice(v);
        Ok(())
    })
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
    let mut tail = ArTail::new(model);
    let mut buf = vec![0.0; BLOCK.min(x.len())];
    for (b, block) in x.chunks(BLOCK).enumerate() {
        let v = &mut buf[..block.len()];
        if !tail.filter(&kf, x, b * BLOCK, v) {
            kf.innovations(block, v);
        }
        on_block(v)?;
    }
    finish(&kf, &tail, model)
}

/// The steady-state part of a pure AR(p) likelihood. Once the filter's gain has converged
/// (within the first block, after p samples in exact arithmetic), its prediction error is
/// the FIR `v_t = x_t - sum_i phi_i x_{t-i}` and its variance the constant steady F, so the
/// remaining blocks are filtered by that FIR (vectorised, independent of the latency of the
/// state recursion) and their squares summed; the filter has then seen only the first block.
struct ArTail {
    phi: Vec<f64>,
    /// Whether the model is a pure AR.
    eligible: bool,
    /// The steady F once the FIR has taken over.
    f: Option<f64>,
    ssq: f64,
    count: usize,
    missing: usize,
}

impl ArTail {
    fn new(model: &ArmaModel) -> Self {
        Self {
            phi: model.phi.clone(),
            eligible: model.theta.is_empty() && !model.phi.is_empty(),
            f: None,
            ssq: 0.0,
            count: 0,
            missing: 0,
        }
    }

    /// Prediction errors of `x[start..start + v.len()]` by the FIR, if the filter `kf` has
    /// reached its steady state without a missing sample; false when the filter must run.
    fn filter(&mut self, kf: &KalmanFilter, x: &[f64], start: usize, v: &mut [f64]) -> bool {
        if self.f.is_none() {
            let steady = self.eligible
                && start >= self.phi.len()
                && kf.converged_at().is_some()
                && kf.missing_samples() == 0
                && kf.degenerate_at().is_none();
            if !steady {
                return false;
            }
            self.f = Some(kf.innovation_variance());
        }
        let end = start + v.len();
        prediction_errors(&self.phi, &x[start - self.phi.len()..end], v);
        let mut lanes = [0.0f64; 4];
        let mut chunks = v.chunks_exact(4);
        for c in &mut chunks {
            for (acc, e) in lanes.iter_mut().zip(c) {
                *acc += e * e;
            }
        }
        let rest: f64 = chunks.remainder().iter().map(|e| e * e).sum();
        self.ssq += (lanes[0] + lanes[2]) + (lanes[1] + lanes[3]) + rest;
        self.count += v.len();
        if !self.ssq.is_finite() {
            self.missing += x[start..end].iter().filter(|s| !s.is_finite()).count();
        }
        true
    }

    /// `-0.5 sum (ln(2 pi F) + v^2 / F)` over the samples the FIR filtered.
    fn loglik(&self) -> f64 {
        match self.f {
            Some(f) if self.count > 0 => {
                -0.5 * (self.count as f64 * (LN_2PI + f.ln()) + self.ssq / f)
            }
            _ => 0.0,
        }
    }
}

/// The checks and the log-likelihood at the end of a filter pass.
fn finish(kf: &KalmanFilter, tail: &ArTail, model: &ArmaModel) -> Result<f64, AnalysisError> {
    let missing = kf.missing_samples() + tail.missing;
    if missing > 0 {
        return Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: format!("the series contains {missing} non-finite values"),
        });
    }
    if let Some(t) = kf.degenerate_at() {
        return Err(AnalysisError::UnusableModel {
            model: model.name(),
            reason: format!("prediction error variance is not positive at sample {t}"),
        });
    }
    let llf = kf.loglik() + tail.loglik();
    if !llf.is_finite() {
        return Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: "the log-likelihood is not finite (samples too large?)".into(),
        });
    }
    Ok(llf)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pure_ar_switches_to_the_fir_after_the_first_block() {
        let model = ArmaModel {
            phi: vec![0.6, -0.2],
            theta: Vec::new(),
            sigma2: 2.0,
        };
        let x: Vec<f64> = (0..3 * BLOCK + 17)
            .map(|t| ((t as f64) * 0.37).sin() + ((t * 7 % 13) as f64) * 0.1)
            .collect();
        let ss = StateSpace::harvey(&model, 0.0).unwrap();
        let mut kf = KalmanFilter::new(&ss, &KalmanOptions::default()).unwrap();
        let mut tail = ArTail::new(&model);
        let mut v = vec![0.0; BLOCK];
        kf.innovations(&x[..BLOCK], &mut v);
        let mut w = vec![0.0; BLOCK];
        assert!(tail.filter(&kf, &x, BLOCK, &mut w));
        // The filter's own prediction errors of the same block, to rounding.
        kf.innovations(&x[BLOCK..2 * BLOCK], &mut v);
        for (a, b) in v.iter().zip(&w) {
            assert!((a - b).abs() <= 1e-12, "{a} vs {b}");
        }
    }
}
