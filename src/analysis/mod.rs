//! The numerics of driftlab: pure functions over `&[f64]`, no I/O, no async, no HTTP types.
//!
//! One estimator or statistic per file, each naming its reference in its module doc.
//! All sample slices are positions in nanometres; rates are in Hz.
//!
//! Sign convention for MA terms throughout (the "+" form, as statsmodels and the paper's
//! eq. 2 use; see `docs/method.md`):
//! `x(k) = phi_1 x(k-1) + ... + phi_p x(k-p) + a(k) + theta_1 a(k-1) + ... + theta_q a(k-q)`.

pub mod allan;
pub mod ar;
pub(crate) mod ar_residual_sums;
pub mod arma;
pub mod calibration;
pub mod correlation;
pub mod cpu;
pub mod drift;
pub mod error;
pub mod interrupt;
pub mod kalman;
pub mod likelihood;
pub mod ljung_box;
pub mod model;
pub mod moments;
mod parallel;
pub mod pipeline;
pub mod selection;
pub mod simulate;
pub mod spectrum;
pub mod state_space;
pub mod stationarity;

pub use error::AnalysisError;
pub use model::ArmaModel;
