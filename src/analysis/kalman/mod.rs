//! The Kalman filter (Kalman 1960; Durbin & Koopman, *Time Series Analysis by State Space
//! Methods*, 2nd ed. 2012, sec. 4.3; the paper's eq. 14) on a [`StateSpace`](super::state_space::StateSpace), streaming and
//! batch, with a switch to the steady-state gain once the gain has converged, and the
//! fixed-interval smoother.
//!
//! Recursion per sample k (update, then predict, as statsmodels and the paper order it), with
//! the prior `s(k|k-1), P(k|k-1)` (at k = 0 the state space's `initial_state` and
//! `initial_covariance`):
//! ```text
//! predicted  = C s(k|k-1)                 innovation v = y(k) - predicted
//! F          = C P(k|k-1) C' + R          K = P(k|k-1) C' / F
//! s(k|k)     = s(k|k-1) + K v             P(k|k) = P(k|k-1) - K F K'
//! filtered   = C s(k|k)
//! s(k+1|k)   = T s(k|k)                   P(k+1|k) = T P(k|k) T' + Q
//! ln L      += -0.5 (ln(2 pi F) + v^2 / F)
//! ```
//! `K` is the update gain (what [`KalmanFilter::gain`] returns and [`FilterRun`]'s
//! `steady_state_gain` is). For a time-invariant model `K` and `F` converge geometrically;
//! once the convergence test passes ([`KalmanOptions::convergence_tolerance`], the test is
//! described in `filter.rs`), the covariance recursion stops and each sample is one step of
//! `s(k+1|k) = A s(k|k-1) + b y(k)` with `A = T (I - K C)`, `b = T K`, and
//! `filtered = predicted + (C K) v`.
//!
//! Files: `filter` (the filter, the transient's covariance recursion on nalgebra, the
//! convergence test), `steady` (the steady-state loop), `smoother` (the fixed-interval
//! smoother of de Jong 1989 / Durbin & Koopman 2012, sec. 4.4.4).
//!
//! Missing samples: a non-finite y(k) is treated as missing (no update: filtered = predicted,
//! innovation NaN, no log-likelihood term), which takes the filter off its steady state until
//! the gain has converged again. A step with a non-positive innovation variance (only
//! possible for a degenerate state space with R = 0) is treated the same way and flagged.
//!
//! Streaming contract: [`KalmanFilter::process`] carries the whole state between calls and the
//! switch to the steady state depends only on the sample index, so any chunking gives exactly
//! the batch output. No allocation per sample.
//! Complexity: O(m^3) per sample during the transient (typically tens of samples), O(m^2)
//! after; memory O(m^2) plus the caller's buffers.

mod filter;
mod smoother;
mod steady;

use serde::{Deserialize, Serialize};

use super::state_space::Form;

pub use filter::{KalmanFilter, filter};
pub use smoother::smooth;

/// Default [`KalmanOptions::convergence_tolerance`]: a relative change of 1e-14, a few tens of
/// ulps, so that switching changes the output by far less than 1e-12 relative.
pub const DEFAULT_CONVERGENCE_TOLERANCE: f64 = 1e-14;

/// ln(2 pi), the constant of the Gaussian log-likelihood.
const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Options of the Kalman filter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default)]
pub struct KalmanOptions {
    /// Relative change of the gain (and of the innovation variance) below which the gain is
    /// taken as converged and the steady-state gain is used (the test: see the module doc).
    /// Default [`DEFAULT_CONVERGENCE_TOLERANCE`] (1e-14).
    pub convergence_tolerance: f64,
    /// Use the steady-state gain after convergence (default true). With false the full
    /// covariance recursion runs for every sample (convergence is still reported).
    pub steady_state: bool,
}

impl Default for KalmanOptions {
    fn default() -> Self {
        KalmanOptions {
            convergence_tolerance: DEFAULT_CONVERGENCE_TOLERANCE,
            steady_state: true,
        }
    }
}

/// What one filter step produced, in nm (variances in nm^2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Step {
    /// `C s(k|k)`, the filtered (compensated) value.
    pub filtered: f64,
    /// `C s(k|k-1)`, the prediction of y(k) before seeing it.
    pub predicted: f64,
    /// `y(k) - predicted` (NaN for a missing sample).
    pub innovation: f64,
    /// `F = C P(k|k-1) C' + R`.
    pub innovation_variance: f64,
}

/// The result of [`filter`] over a whole series.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FilterRun {
    /// Which state-space form ran.
    pub form: Form,
    /// `C s(k|k)` for every sample, nm.
    pub filtered: Vec<f64>,
    /// Gaussian log-likelihood of the series under the state space (missing samples skipped).
    pub loglik: f64,
    /// Index of the first sample filtered with the steady-state gain (or, with
    /// `steady_state: false`, at which the gain was found converged).
    pub converged_at: Option<usize>,
    /// The update gain K of the last sample: the steady-state gain once converged.
    pub steady_state_gain: Vec<f64>,
    /// The innovation variance F of the last sample (the steady-state one once converged),
    /// nm^2.
    pub steady_state_innovation_variance: f64,
    /// F for the first up to 50 samples, nm^2.
    pub innovation_variances_head: Vec<f64>,
}
