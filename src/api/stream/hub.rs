//! [`StreamHub`]: what the live streams of one server share: the limits, one permit per stream
//! that may be open, the `from_job` model lookup, the metrics and the shutdown signal.
//!
//! Contract: at most [`StreamConfig::max_streams`] connections hold a permit at once, and the
//! memory the started streams reserved stays within [`StreamConfig::memory_budget_bytes`]; after
//! [`StreamHub::shutdown`] every open stream ends and no new one gets a permit.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use prometheus_client::registry::Registry;
use tokio::sync::{OwnedSemaphorePermit, Semaphore, watch};

use super::StreamConfig;
use super::metrics::StreamMetrics;
use super::models::JobModels;
use crate::api::Shutdown;

/// The live streams of one server. Build one with [`StreamHub::new`], mount
/// [`super::router`], and call [`StreamHub::shutdown`] when the server stops.
pub struct StreamHub {
    /// Limits and timings.
    pub(super) config: StreamConfig,
    /// One permit per stream that may be open.
    slots: Arc<Semaphore>,
    /// The memory budget of all streams, one permit per KiB.
    memory_kib: Arc<Semaphore>,
    /// Finished jobs' models, for `from_job`.
    pub(super) jobs: Option<Arc<dyn JobModels>>,
    /// Server-wide counters for `/metrics`.
    pub(super) metrics: StreamMetrics,
    /// Flipped once when the server stops.
    pub(super) shutdown: watch::Sender<bool>,
    /// Stream ids, for the log.
    next_id: AtomicU64,
}

impl std::fmt::Debug for StreamHub {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StreamHub")
            .field("config", &self.config)
            .field("open", &self.active_streams())
            .finish_non_exhaustive()
    }
}

impl StreamHub {
    /// A hub with these limits; `jobs` resolves `from_job` models (without it, `from_job`
    /// is refused).
    pub fn new(config: StreamConfig, jobs: Option<Arc<dyn JobModels>>) -> Arc<StreamHub> {
        Arc::new(StreamHub {
            slots: Arc::new(Semaphore::new(config.max_streams)),
            memory_kib: Arc::new(Semaphore::new(
                (config.memory_budget_bytes / 1024).min(Semaphore::MAX_PERMITS),
            )),
            metrics: StreamMetrics::new(config.max_streams),
            config,
            jobs,
            shutdown: watch::channel(false).0,
            next_id: AtomicU64::new(1),
        })
    }

    /// The limits in force.
    pub fn config(&self) -> &StreamConfig {
        &self.config
    }

    /// Closes every open stream (error `shutting_down`, close 1001) and refuses new ones.
    pub fn shutdown(&self) {
        self.shutdown.send_replace(true);
    }

    /// Whether [`StreamHub::shutdown`] was called.
    pub(super) fn is_shut_down(&self) -> bool {
        *self.shutdown.borrow()
    }

    /// Calls [`StreamHub::shutdown`] when the server's `signal` fires (spawns a task; call
    /// from within the runtime).
    pub fn close_on(self: &Arc<Self>, signal: Shutdown) {
        let hub = self.clone();
        tokio::spawn(async move {
            signal.wait().await;
            hub.shutdown();
        });
    }

    /// A stream's permit, or `None` when the server is full or stopping.
    pub(super) fn admit(&self) -> Option<OwnedSemaphorePermit> {
        if self.is_shut_down() {
            return None;
        }
        self.slots.clone().try_acquire_owned().ok()
    }

    /// Reserves `bytes` of the streams' memory budget until the permit is dropped, or `None`
    /// when the budget has not that much left.
    pub(super) fn reserve_memory(&self, bytes: usize) -> Option<OwnedSemaphorePermit> {
        let kib = u32::try_from(bytes.div_ceil(1024)).ok()?;
        self.memory_kib.clone().try_acquire_many_owned(kib).ok()
    }

    /// A fresh stream id, for the log.
    pub(super) fn next_id(&self) -> u64 {
        self.next_id.fetch_add(1, Ordering::Relaxed)
    }

    /// Number of streams open now.
    pub fn active_streams(&self) -> usize {
        usize::try_from(self.metrics.open.get()).unwrap_or(0)
    }

    /// Adds the stream metrics to a registry (the server's `/metrics`).
    pub fn register_metrics(&self, registry: &mut Registry) {
        self.metrics.register(registry);
    }

    /// Appends the stream metrics alone, in the Prometheus text format, to `out`.
    pub fn render_metrics(&self, out: &mut String) {
        crate::api::metrics::render_alone(out, |r| self.register_metrics(r));
    }
}
