//! The service's integration tests as one test binary: the HTTP API, authentication, errors,
//! durability, shutdown, OpenAPI, the dashboard routes, the `driftlab analyze` command line
//! and the frozen paper-preset report, each in its own module (`service_support` holds the
//! shared servers and encoders).
//! One binary instead of one per file keeps the link step of `cargo test` short.

mod allan_family_api;
mod calibration_api;
mod cli_analyze;
mod dashboard_routes;
mod drift_compensation;
mod formats_channels;
mod formats_upload;
mod report_frozen;
mod service_api;
mod service_auth;
mod service_cli;
mod service_docs;
mod service_durability;
mod service_errors;
mod service_openapi;
mod service_replicas;
mod service_s3;
mod service_shutdown;
mod service_support;
