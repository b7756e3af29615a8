//! The numerical engine's integration tests as one test binary: Allan deviation, ARMA
//! identification, Kalman filter and smoother, preprocessing, simulation, spectrum, the
//! pipeline and the trace readers, each area in its own module (`*_support` and
//! `simulate_common` are their shared helpers). One binary instead of one per file keeps
//! the link step of `cargo test` short; test names are `module::test`.

mod allan_analytic;
mod allan_api;
mod allan_edf;
mod allan_family;
mod allan_fused;
mod allan_precision;
mod allan_published;
mod allan_stable32;
mod allan_support;
mod calibration_allan;
mod calibration_errors;
mod calibration_pylake;
mod calibration_recovery;
mod calibration_support;
mod calibration_tweezepy;
mod drift_recovery;
mod drift_statsmodels;
mod formats_channels;
mod formats_hdf5;
mod formats_support;
mod formats_tdms;
mod formats_tdms_layouts;
mod identification_analytic;
mod identification_edge;
mod identification_ljung_box;
mod identification_reference;
mod identification_streamed;
mod identification_support;
mod kalman_exact;
mod kalman_harvey;
mod kalman_likelihood;
mod kalman_noise;
mod kalman_paper;
mod kalman_smoother;
mod kalman_streaming;
mod kalman_support;
mod pipeline_orchestration;
mod preprocessing_moments;
mod preprocessing_prepare;
mod preprocessing_stationarity;
mod reference_support;
mod simulate_arma;
mod simulate_bead;
mod simulate_common;
mod simulate_preset;
mod spectrum_welch;
mod trace_errors;
mod trace_npy;
mod trace_read;
mod trace_roundtrip;
