//! The live streams' metrics: server-wide aggregates in a prometheus-client registry, and the
//! per-stream tally behind each stream's `stats` messages.
//!
//! Series (Prometheus text): streams open and allowed, streams started and refused, streams
//! closed with an error by error code, and over all streams the samples and frames in and out,
//! the warm-up samples held and the processing time. No series is labelled by stream: the label
//! sets are bounded by the error codes. A single stream's figures go to its client, in `stats`.
//!
//! Costs: a few atomic additions per frame.

use std::sync::atomic::AtomicU64;
use std::time::Duration;

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;

use crate::stream::protocol::ErrorCode;

/// Label of the error counter.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct CodeLabel {
    code: &'static str,
}

/// Server-wide stream metrics (the handles are shared with the registry they are in).
#[derive(Debug, Default)]
pub(super) struct StreamMetrics {
    pub open: Gauge,
    pub max: Gauge,
    pub started: Counter,
    pub rejected: Counter,
    errors: Family<CodeLabel, Counter>,
    pub samples_in: Counter,
    pub samples_out: Counter,
    pub frames_in: Counter,
    pub frames_out: Counter,
    pub samples_held: Gauge,
    pub processing_seconds: Counter<f64, AtomicU64>,
}

impl StreamMetrics {
    /// Metrics of a hub allowing `max_streams`; every error code starts at zero.
    pub fn new(max_streams: usize) -> StreamMetrics {
        let m = StreamMetrics::default();
        m.max.set(i64::try_from(max_streams).unwrap_or(i64::MAX));
        for code in ErrorCode::ALL {
            let _ = m.errors.get_or_create(&CodeLabel {
                code: code.as_str(),
            });
        }
        m
    }

    /// Counts a stream closed with `code`.
    pub fn count_error(&self, code: ErrorCode) {
        self.errors
            .get_or_create(&CodeLabel {
                code: code.as_str(),
            })
            .inc();
    }

    /// Adds these metrics to `registry`.
    pub fn register(&self, registry: &mut Registry) {
        registry.register(
            "driftlab_streams_open",
            "Live streams open now",
            self.open.clone(),
        );
        registry.register(
            "driftlab_streams_max",
            "Live streams allowed at once",
            self.max.clone(),
        );
        registry.register(
            "driftlab_streams_started",
            "Live streams accepted",
            self.started.clone(),
        );
        registry.register(
            "driftlab_streams_rejected",
            "Live streams refused because the server was full or stopping",
            self.rejected.clone(),
        );
        registry.register(
            "driftlab_stream_errors",
            "Live streams closed with an error, by error code",
            self.errors.clone(),
        );
        registry.register(
            "driftlab_stream_samples_in",
            "Samples received, all streams",
            self.samples_in.clone(),
        );
        registry.register(
            "driftlab_stream_samples_out",
            "Compensated samples sent back, all streams",
            self.samples_out.clone(),
        );
        registry.register(
            "driftlab_stream_frames_in",
            "Binary frames received, all streams",
            self.frames_in.clone(),
        );
        registry.register(
            "driftlab_stream_frames_out",
            "Binary frames sent, all streams",
            self.frames_out.clone(),
        );
        registry.register(
            "driftlab_stream_samples_held",
            "Warm-up samples received and not yet answered, all streams",
            self.samples_held.clone(),
        );
        registry.register(
            "driftlab_stream_processing_seconds",
            "Time spent decoding, filtering and encoding frames, all streams",
            self.processing_seconds.clone(),
        );
    }
}

/// One stream's counts: what its `stats` messages report. Every change is added to the
/// server-wide [`StreamMetrics`] too.
#[derive(Debug, Default, Clone, Copy)]
pub(super) struct Tally {
    pub samples_in: u64,
    pub samples_out: u64,
    pub frames_in: u64,
    pub frames_out: u64,
    /// Samples received and not yet answered (warm-up).
    pub samples_held: u64,
}

impl Tally {
    /// A frame of `n` samples arrived.
    pub fn frame_in(&mut self, m: &StreamMetrics, n: u64) {
        self.samples_in += n;
        self.frames_in += 1;
        m.samples_in.inc_by(n);
        m.frames_in.inc();
    }

    /// A reply of `n` samples went out.
    pub fn frame_out(&mut self, m: &StreamMetrics, n: u64) {
        self.samples_out += n;
        self.frames_out += 1;
        m.samples_out.inc_by(n);
        m.frames_out.inc();
    }

    /// `n` samples are held for the warm-up.
    pub fn hold(&mut self, m: &StreamMetrics, n: u64) {
        self.samples_held += n;
        m.samples_held.inc_by(gauge_value(n));
    }

    /// `n` held samples were answered (or dropped with the stream).
    pub fn release(&mut self, m: &StreamMetrics, n: u64) {
        let n = n.min(self.samples_held);
        self.samples_held -= n;
        m.samples_held.dec_by(gauge_value(n));
    }

    /// Time spent processing.
    pub fn processing(m: &StreamMetrics, d: Duration) {
        m.processing_seconds.inc_by(d.as_secs_f64());
    }
}

fn gauge_value(n: u64) -> i64 {
    i64::try_from(n).unwrap_or(i64::MAX)
}
