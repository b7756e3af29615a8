//! driftlab: drift modelling and Kalman compensation for optical-tweezer traces.
//!
//! It implements the method of Wang et al., "Modeling and compensation of random drift error
//! for optical tweezer system", Optics and Precision Engineering 22(6):1403-1409 (2014): a
//! trapped bead's recorded fluctuation is modelled as a low-order ARMA process, compensated by a
//! Kalman filter built on that model, and judged by its variance and Allan deviation before and
//! after.
//!
//! # A tour of the layout
//! Data flows down; nothing below imports anything above.
//!
//! - [`trace`]: ingestion and export of traces (CSV/TSV, raw little-endian f32/f64, NumPy
//!   `.npy`, JSON) into one [`trace::Trace`] whose samples are in nanometres.
//! - [`analysis`]: the numerics, pure functions with no I/O: moments and the runs test,
//!   ACF/PACF, AR and ARMA estimation, model selection, the ARMA state space and the Kalman
//!   filter, the Allan deviation, simulation, and the [`analysis::pipeline`] that turns a trace
//!   and options into one report.
//! - [`store`]: persistence of the service: trace and job rows behind a small trait (SQLite
//!   by default) and the checksummed sample files beside them.
//! - [`jobs`]: the bounded job queue and the worker pool that runs the pipeline off the async
//!   runtime, with progress, cancellation and time limits.
//! - [`stream`]: the online corrector of one live stream (streaming Kalman filter across
//!   frames, running variance and Allan deviation, the `/v1/stream` protocol types).
//! - [`api`]: the HTTP API, one module per resource, problem+json errors, OpenAPI.
//! - [`server`]: assembling and running the service, graceful shutdown.
//! - [`cli`]: the `driftlab` command line (`analyze`, `simulate`, ...).
//!
//! The conventions that matter for the numbers (the "+" sign of the MA terms, biased
//! autocovariances, how AIC counts parameters) are stated in the module docs of the files that
//! use them and in `docs/architecture.md`.

pub mod analysis;
pub mod api;
pub mod cli;
pub mod jobs;
pub mod server;
pub mod store;
pub mod stream;
pub mod trace;
