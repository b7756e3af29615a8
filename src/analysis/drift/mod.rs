//! Drift as a component of its own: the structural model `y(t) = b(t) + d(t) + e(t)` with the
//! bead `b` an AR(p) process, the drift `d` a random walk (local level) or a local linear
//! trend, and white detector noise `e`, fitted by exact maximum likelihood; the smoothed
//! drift is what the compensation subtracts.
//!
//! References: Harvey, *Forecasting, Structural Time Series Models and the Kalman Filter*
//! (1989); Durbin & Koopman, *Time Series Analysis by State Space Methods* (2nd ed. 2012).
//! The parametrisation is statsmodels' `UnobservedComponents(level='llevel' | 'lltrend',
//! autoregressive=p, irregular=True)`, so parameters compare directly.
//!
//! Files: `model` (the state space and its parametrisation), `filter` (the Kalman filter and
//! the log-likelihood), `fixed_drift` (the drift-free model's likelihood by the augmented
//! filter), `fit` (maximum likelihood with argmin, standard errors, the
//! likelihood-ratio test), `smoother` (the smoothed drift), `online` (the filtered drift,
//! sample by sample, for a live stream), `summary` (the figures a physicist reports).

pub mod filter;
pub mod fit;
mod fixed_drift;
pub mod model;
pub mod online;
pub mod smoother;
pub mod summary;

pub use filter::{
    FilterSummary, FilteredDrift, Initialisation, filtered_drift, loglik, loglik_interruptible,
};
pub use fit::{Fit, FitOptions, fit};
pub use model::{DriftKind, MAX_AR_ORDER, Params, Spec, StructuralStateSpace};
pub use online::OnlineDriftFilter;
pub use smoother::{Smoothed, smooth};
pub use summary::{DriftReport, summarise};
