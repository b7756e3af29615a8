//! The service's metrics: one prometheus-client registry for HTTP requests, uploads, jobs and
//! the live streams, rendered in the Prometheus text format 0.0.4
//! (<https://prometheus.io/docs/instrumenting/exposition_formats/>) by `GET /metrics`.
//!
//! - HTTP ([`track`]): a request counter per (method, route template, status) and a latency
//!   histogram per (method, route template). The route is the matched template
//!   (`/v1/jobs/{id}`), `unmatched` for paths no route takes, and methods outside the
//!   standard ones count as `other`, so the label sets stay bounded by the routes.
//! - Uploads: samples and bytes accepted.
//! - Jobs (`JobsCollector`): queue depth and capacity, running jobs, workers, jobs finished by
//!   outcome and samples processed, read from the job system at scrape time; jobs in the store
//!   by state ([`Metrics::render`], from one store query per scrape).
//! - Streams: registered by [`super::stream::StreamHub::register_metrics`] (aggregates over
//!   all streams; no per-stream labels).
//!
//! Costs: one counter and one histogram update per request (a read-locked map lookup each);
//! memory bounded by routes x statuses.

use std::fmt::Write as _;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Instant;

use axum::extract::{MatchedPath, Request, State};
use axum::http::Method;
use axum::middleware::Next;
use axum::response::Response;
use prometheus_client::collector::Collector;
use prometheus_client::encoding::prometheus_text;
use prometheus_client::encoding::{DescriptorEncoder, EncodeLabelSet, EncodeMetric};
use prometheus_client::metrics::counter::{ConstCounter, Counter};
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::{ConstGauge, Gauge};
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::registry::Registry;

use super::stream::StreamHub;
use crate::jobs::JobManager;
use crate::store::JobStatus;

/// The `Content-Type` of `/metrics`.
pub const CONTENT_TYPE: &str = prometheus_text::CONTENT_TYPE;

/// Upper bounds of the latency buckets, in seconds.
const BUCKETS_S: [f64; 12] = [
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 10.0,
];

/// Labels of the request counter.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RequestLabels {
    method: &'static str,
    route: String,
    status: u16,
}

/// Labels of the latency histogram.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RouteLabels {
    method: &'static str,
    route: String,
}

/// Label of the jobs-by-state gauge.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct StateLabel {
    state: &'static str,
}

/// Label of the finished-jobs counter.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct OutcomeLabel {
    outcome: &'static str,
}

type LatencyFamily = Family<RouteLabels, Histogram, fn() -> Histogram>;

fn latency_histogram() -> Histogram {
    Histogram::new(BUCKETS_S)
}

/// The service's registry and the handles its parts update.
#[derive(Debug)]
pub struct Metrics {
    registry: Registry,
    requests: Family<RequestLabels, Counter>,
    latency: LatencyFamily,
    /// Samples accepted by uploads.
    pub samples_uploaded: Counter,
    /// Bytes of request bodies accepted by uploads.
    pub bytes_uploaded: Counter,
}

impl Metrics {
    /// The registry of a server with this job system and these streams.
    pub fn new(jobs: Arc<JobManager>, streams: &StreamHub) -> Metrics {
        let mut registry = Registry::default();
        let requests = Family::<RequestLabels, Counter>::default();
        let latency: LatencyFamily = Family::new_with_constructor(latency_histogram);
        let samples_uploaded = Counter::default();
        let bytes_uploaded = Counter::default();
        registry.register(
            "driftlab_http_requests",
            "HTTP requests by method, route and status",
            requests.clone(),
        );
        registry.register(
            "driftlab_http_request_duration_seconds",
            "HTTP request latency",
            latency.clone(),
        );
        registry.register(
            "driftlab_samples_uploaded",
            "Samples accepted by uploads",
            samples_uploaded.clone(),
        );
        registry.register(
            "driftlab_upload_bytes",
            "Request body bytes accepted by uploads",
            bytes_uploaded.clone(),
        );
        registry.register_collector(Box::new(JobsCollector {
            jobs,
            started: Instant::now(),
        }));
        streams.register_metrics(&mut registry);
        Metrics {
            registry,
            requests,
            latency,
            samples_uploaded,
            bytes_uploaded,
        }
    }

    fn record(&self, method: &'static str, route: String, status: u16, seconds: f64) {
        self.latency
            .get_or_create(&RouteLabels {
                method,
                route: route.clone(),
            })
            .observe(seconds);
        self.requests
            .get_or_create(&RequestLabels {
                method,
                route,
                status,
            })
            .inc();
    }

    /// Every metric in the text format; `jobs_by_state` is the store's count per job state.
    pub fn render(&self, jobs_by_state: &[(JobStatus, u64)]) -> Result<String, std::fmt::Error> {
        let mut out = String::with_capacity(8192);
        prometheus_text::encode(&mut out, &self.registry)?;
        let mut scrape = Registry::default();
        let by_state = Family::<StateLabel, Gauge>::default();
        for (status, n) in jobs_by_state {
            by_state
                .get_or_create(&StateLabel {
                    state: status.as_str(),
                })
                .set(i64::try_from(*n).unwrap_or(i64::MAX));
        }
        scrape.register("driftlab_jobs", "Jobs in the store by state", by_state);
        prometheus_text::encode(&mut out, &scrape)?;
        Ok(out)
    }
}

/// A method as a bounded label value.
fn method_label(method: &Method) -> &'static str {
    const KNOWN: [(Method, &str); 9] = [
        (Method::GET, "GET"),
        (Method::POST, "POST"),
        (Method::DELETE, "DELETE"),
        (Method::PUT, "PUT"),
        (Method::PATCH, "PATCH"),
        (Method::HEAD, "HEAD"),
        (Method::OPTIONS, "OPTIONS"),
        (Method::CONNECT, "CONNECT"),
        (Method::TRACE, "TRACE"),
    ];
    KNOWN
        .iter()
        .find(|(m, _)| m == method)
        .map_or("other", |(_, s)| s)
}

/// Layer: counts and times every request under its route template.
pub async fn track(State(metrics): State<Arc<Metrics>>, req: Request, next: Next) -> Response {
    let started = Instant::now();
    let method = method_label(req.method());
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |m| m.as_str().to_string());
    let response = next.run(req).await;
    metrics.record(
        method,
        route,
        response.status().as_u16(),
        started.elapsed().as_secs_f64(),
    );
    response
}

/// The job system's figures, read at scrape time.
struct JobsCollector {
    jobs: Arc<JobManager>,
    started: Instant,
}

impl std::fmt::Debug for JobsCollector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("JobsCollector").finish_non_exhaustive()
    }
}

fn gauge<V>(
    encoder: &mut DescriptorEncoder,
    name: &str,
    help: &str,
    value: V,
) -> Result<(), std::fmt::Error>
where
    ConstGauge<V>: EncodeMetric,
{
    let g = ConstGauge::new(value);
    g.encode(encoder.encode_descriptor(name, help, None, g.metric_type())?)
}

impl Collector for JobsCollector {
    fn encode(&self, mut encoder: DescriptorEncoder) -> Result<(), std::fmt::Error> {
        let jobs = &self.jobs;
        let stats = &jobs.stats;
        let count = |n: usize| i64::try_from(n).unwrap_or(i64::MAX);
        gauge(
            &mut encoder,
            "driftlab_uptime_seconds",
            "Seconds since the server started",
            self.started.elapsed().as_secs_f64(),
        )?;
        gauge(
            &mut encoder,
            "driftlab_queue_depth",
            "Jobs waiting for a worker",
            count(jobs.queue_depth()),
        )?;
        gauge(
            &mut encoder,
            "driftlab_queue_capacity",
            "Jobs that may wait at most",
            count(jobs.config().queue_capacity),
        )?;
        gauge(
            &mut encoder,
            "driftlab_jobs_running",
            "Jobs running now",
            count(jobs.running()),
        )?;
        gauge(
            &mut encoder,
            "driftlab_workers",
            "Worker slots",
            count(jobs.config().workers),
        )?;
        let finished = [
            ("done", &stats.finished_done),
            ("failed", &stats.finished_failed),
            ("cancelled", &stats.finished_cancelled),
        ];
        let kind = ConstCounter::new(0u64).metric_type();
        let mut family = encoder.encode_descriptor(
            "driftlab_jobs_finished",
            "Jobs finished since start, by outcome",
            None,
            kind,
        )?;
        for (outcome, n) in finished {
            ConstCounter::new(n.load(Ordering::Relaxed))
                .encode(family.encode_family(&OutcomeLabel { outcome })?)?;
        }
        let processed = ConstCounter::new(stats.samples_processed.load(Ordering::Relaxed));
        processed.encode(encoder.encode_descriptor(
            "driftlab_samples_processed",
            "Samples analysed by jobs that finished done",
            None,
            processed.metric_type(),
        )?)?;
        Ok(())
    }
}

/// Appends `text` rendered from a registry holding only `register`'s metrics (for parts
/// served or tested on their own, such as the stream router).
pub fn render_alone(out: &mut String, register: impl FnOnce(&mut Registry)) {
    let mut registry = Registry::default();
    register(&mut registry);
    if prometheus_text::encode(out, &registry).is_err() {
        let _ = writeln!(out, "# the metrics could not be encoded");
    }
}
