//! The live-stream integration tests as one test binary: the stream core, the WebSocket
//! endpoint, the service wiring, automatic model selection, the drift method, interleaved
//! channels and the `driftlab stream` client,
//! each in its own module (`stream_support` holds the shared helpers). One binary instead of
//! one per file keeps the link step of `cargo test` short.

mod stream_auto;
mod stream_channels;
mod stream_cli;
mod stream_core;
mod stream_drift;
mod stream_service;
mod stream_support;
mod stream_ws;
