//! Analysis jobs: a bounded queue, a pool of workers, progress, cancellation, time limits.
//!
//! A job is a row in the [`Store`] first and an id in the [`queue::JobQueue`] second; workers
//! take ids, claim the row (queued -> running, atomically), read the trace's sample file
//! (checksum verified), and run [`pipeline::run`] on tokio's blocking pool, never on the async
//! runtime. The pipeline reports progress and polls for cancellation through
//! [`pipeline::Control`]; the poll also enforces the per-job time limit. The report is stored
//! as JSON text and the compensated samples as a checksummed file (fsynced before the row
//! says `done`).
//!
//! Crash safety: a job is acknowledged (202) only after its row is committed. At start,
//! [`JobManager::recover`] queues again every job left queued or running; a job interrupted
//! `max_attempts` times is failed with that reason instead of looping forever. On a graceful
//! shutdown running jobs get a grace period, then are cancelled and put back to `queued`.
//!
//! Several replicas ([`JobManager::new_shared`], over PostgreSQL): there is no in-memory
//! queue; the database is the queue. Idle workers claim the oldest claimable row
//! ([`Store::claim_next`], `FOR UPDATE SKIP LOCKED`) under a lease, woken by a local
//! submission, by the store's notification (LISTEN/NOTIFY) or by their poll interval. While a
//! job runs, a heartbeat renews its lease every third of it and reads the row's cancel
//! request, so a cancel sent to any replica reaches the one running it. A replica that dies
//! stops renewing; once the lease has run out another replica claims the job (a new attempt),
//! and the dead attempt could no longer record anything ([`Store::finish_claimed_job`] is
//! fenced by worker and attempt). There is no start-up recovery in this mode: other replicas'
//! running jobs are alive, and dead ones are found by their leases.
//!
//! Costs: one blocking thread per running job (at most `workers`), the trace and its
//! compensated copy in memory while it runs (16 bytes per sample) plus what the pipeline needs.

pub mod channels;
pub mod queue;
pub mod summary;
pub(crate) mod trim;

use std::collections::HashMap;
use std::sync::atomic::{AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;
use tokio::sync::{Notify, oneshot, watch};
use tokio::task::JoinHandle;
use utoipa::ToSchema;
use uuid::Uuid;

use crate::analysis::AnalysisError;
use crate::analysis::pipeline::{self, Control, Options, Stage};
use crate::store::files::{FileError, SampleFiles};
use crate::store::{
    JobOutcome, JobRecord, JobStatus, JobSummary, Lease, Recovery, Store, StoreError, TraceRecord,
    now_ms,
};
use crate::trace::{Source, Trace};

use queue::JobQueue;

/// How the job system is sized and bounded.
#[derive(Debug, Clone)]
pub struct JobConfig {
    /// Jobs running at once (default: the number of cores).
    pub workers: usize,
    /// Jobs waiting at most; beyond it submissions get 503.
    pub queue_capacity: usize,
    /// Wall-clock limit of one run.
    pub job_timeout: Duration,
    /// A job interrupted by this many crashes is failed instead of retried.
    pub max_attempts: u32,
}

/// How replicas share their jobs through the database ([`JobManager::new_shared`]).
#[derive(Debug, Clone)]
pub struct SharedQueue {
    /// This process's name in the rows it claims (unique among the replicas).
    pub worker: String,
    /// How long a claim holds without a heartbeat; a dead replica's job is taken over after
    /// it.
    pub lease: Duration,
    /// How often an idle worker looks for jobs when nothing woke it.
    pub poll: Duration,
}

impl SharedQueue {
    /// A worker name that names the host and the process: `host/pid/random`.
    pub fn worker_name() -> String {
        let mut buf = [0u8; 256];
        // SAFETY: gethostname writes at most buf.len() bytes into buf.
        let host = if unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) } == 0 {
            let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
            String::from_utf8_lossy(&buf[..end]).into_owned()
        } else {
            "unknown-host".into()
        };
        let random = Uuid::new_v4().simple().to_string();
        format!("{host}/{}/{}", std::process::id(), &random[..8])
    }
}

/// Why a submission was refused.
#[derive(Debug)]
pub enum SubmitError {
    /// The queue is full; retry after this many seconds.
    QueueFull {
        capacity: usize,
        retry_after_s: u64,
    },
    /// The trace does not exist (or was deleted meanwhile).
    TraceNotFound,
    /// The server is stopping.
    ShuttingDown,
    Store(StoreError),
}

/// What a cancel request did.
#[derive(Debug)]
pub enum CancelOutcome {
    NotFound,
    /// It was queued and is now cancelled.
    Cancelled(JobRecord),
    /// It is running; the worker stops it at the pipeline's next poll.
    Requested(JobRecord),
    /// It had already finished (done, failed or cancelled).
    AlreadyFinished(JobRecord),
}

/// A running job's progress.
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
pub struct Progress {
    /// The pipeline stage now running.
    #[schema(value_type = String, example = "identification")]
    pub stage: Stage,
    /// Fraction of the whole run done, in [0, 1].
    pub fraction: f64,
}

/// Counters for `/metrics`.
#[derive(Debug, Default)]
pub struct JobStats {
    /// Samples of all jobs that finished `done`.
    pub samples_processed: AtomicU64,
    /// Jobs finished done / failed / cancelled since start.
    pub finished_done: AtomicU64,
    pub finished_failed: AtomicU64,
    pub finished_cancelled: AtomicU64,
    /// Exponentially weighted mean run time in ms (for Retry-After).
    pub mean_run_ms: AtomicU64,
}

const CANCEL_NONE: u8 = 0;
const CANCEL_USER: u8 = 1;
const CANCEL_SHUTDOWN: u8 = 2;
/// The lease was lost to another replica: stop, record nothing.
const CANCEL_LEASE_LOST: u8 = 3;

const NO_STAGE: u8 = u8::MAX;
const STAGES: [Stage; 4] = [
    Stage::Preprocessing,
    Stage::Identification,
    Stage::Compensation,
    Stage::Allan,
];

/// Shared between a worker, its blocking thread and cancel requests.
#[derive(Debug)]
struct ActiveJob {
    /// CANCEL_* why the run should stop.
    cancel: AtomicU8,
    /// Index into STAGES, or NO_STAGE before the first report.
    stage: AtomicU8,
    /// f64 bits of the fraction done.
    fraction: AtomicU64,
}

impl ActiveJob {
    fn new() -> ActiveJob {
        ActiveJob {
            cancel: AtomicU8::new(CANCEL_NONE),
            stage: AtomicU8::new(NO_STAGE),
            fraction: AtomicU64::new(0f64.to_bits()),
        }
    }

    fn report(&self, stage: Stage, fraction: f64) {
        let i = STAGES.iter().position(|&s| s == stage).unwrap_or(0) as u8;
        self.stage.store(i, Ordering::Relaxed);
        self.fraction
            .store(fraction.clamp(0.0, 1.0).to_bits(), Ordering::Relaxed);
    }

    fn progress(&self) -> Option<Progress> {
        let i = self.stage.load(Ordering::Relaxed);
        let stage = *STAGES.get(usize::from(i))?;
        Some(Progress {
            stage,
            fraction: f64::from_bits(self.fraction.load(Ordering::Relaxed)),
        })
    }
}

/// How a run ended, before it is recorded.
enum RunEnd {
    Record(JobOutcome),
    /// Stopped by the shutdown: back to queued.
    Requeue,
    /// Another replica took the job over (shared queue): nothing to record.
    Abandon,
}

/// The job system: queue, workers, and the bookkeeping of running jobs.
pub struct JobManager {
    store: Arc<dyn Store>,
    files: Arc<SampleFiles>,
    queue: JobQueue,
    config: JobConfig,
    /// Jobs a worker holds now (claimed or about to be).
    active: Mutex<HashMap<Uuid, Arc<ActiveJob>>>,
    /// Callers of [`JobManager::wait`] per job.
    waiters: Mutex<HashMap<Uuid, Vec<oneshot::Sender<()>>>>,
    /// Serialises submissions so the capacity check and the push agree.
    submit_lock: tokio::sync::Mutex<()>,
    /// `true` once the shutdown started: workers take no new job.
    stopping: watch::Sender<bool>,
    workers: Mutex<Vec<JoinHandle<()>>>,
    /// Set when the database is the queue (several replicas).
    shared: Option<SharedQueue>,
    /// Wakes an idle shared-queue worker after a submission to this replica.
    submitted: Notify,
    /// Counters for `/metrics`.
    pub stats: JobStats,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // Critical sections are single map operations; a poisoned lock holds consistent data.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl JobManager {
    /// A job system over `store` and `files`; call [`recover`](Self::recover) and
    /// [`start`](Self::start) next.
    pub fn new(store: Arc<dyn Store>, files: Arc<SampleFiles>, config: JobConfig) -> Arc<Self> {
        Self::build(store, files, config, None)
    }

    /// A job system whose queue is the database shared with other replicas; call
    /// [`start`](Self::start) next (no recovery: see the module doc).
    pub fn new_shared(
        store: Arc<dyn Store>,
        files: Arc<SampleFiles>,
        config: JobConfig,
        shared: SharedQueue,
    ) -> Arc<Self> {
        Self::build(store, files, config, Some(shared))
    }

    fn build(
        store: Arc<dyn Store>,
        files: Arc<SampleFiles>,
        config: JobConfig,
        shared: Option<SharedQueue>,
    ) -> Arc<Self> {
        Arc::new(JobManager {
            store,
            files,
            queue: JobQueue::new(config.queue_capacity),
            config,
            active: Mutex::new(HashMap::new()),
            waiters: Mutex::new(HashMap::new()),
            submit_lock: tokio::sync::Mutex::new(()),
            stopping: watch::channel(false).0,
            workers: Mutex::new(Vec::new()),
            shared,
            submitted: Notify::new(),
            stats: JobStats::default(),
        })
    }

    /// Queues again every job left queued or running by the previous process.
    pub async fn recover(&self) -> Result<Recovery, StoreError> {
        let recovery = self
            .store
            .recover(self.config.max_attempts, now_ms())
            .await?;
        for &id in &recovery.requeued {
            self.queue.push_unbounded(id);
        }
        Ok(recovery)
    }

    /// Starts the workers.
    pub fn start(self: &Arc<Self>) {
        let mut workers = lock(&self.workers);
        for _ in 0..self.config.workers.max(1) {
            let this = self.clone();
            let stopping = self.stopping.subscribe();
            workers.push(match self.shared.clone() {
                Some(shared) => tokio::spawn(this.shared_worker_loop(shared, stopping)),
                None => tokio::spawn(this.worker_loop(stopping)),
            });
        }
    }

    /// The sizing this manager runs with.
    pub fn config(&self) -> &JobConfig {
        &self.config
    }

    /// Ids waiting in the queue.
    pub fn queue_depth(&self) -> usize {
        self.queue.len()
    }

    /// Whether a submission now would be refused for lack of room.
    pub fn queue_is_full(&self) -> bool {
        self.queue.len() >= self.queue.capacity()
    }

    /// Jobs running now.
    pub fn running(&self) -> usize {
        lock(&self.active).len()
    }

    /// Whether the workers still take jobs.
    pub fn is_accepting(&self) -> bool {
        !*self.stopping.borrow()
    }

    /// Progress of a running job.
    pub fn progress(&self, id: Uuid) -> Option<Progress> {
        lock(&self.active).get(&id).and_then(|a| a.progress())
    }

    /// The shared queue's settings, when the database is the queue.
    pub fn shared(&self) -> Option<&SharedQueue> {
        self.shared.as_ref()
    }

    /// A hint for `Retry-After` when the queue is full: the queue's expected drain time.
    pub fn retry_after_s(&self) -> u64 {
        self.retry_after_for(self.queue.len() as u64)
    }

    fn retry_after_for(&self, queued: u64) -> u64 {
        let mean_ms = self.stats.mean_run_ms.load(Ordering::Relaxed).max(100);
        let waiting = queued + 1;
        let s = (mean_ms * waiting).div_ceil(1000 * self.config.workers.max(1) as u64);
        s.clamp(1, 300)
    }

    /// Creates a queued job for `trace` with `options` (validated JSON of [`Options`]).
    pub async fn submit(
        &self,
        trace: &TraceRecord,
        options_json: String,
    ) -> Result<JobRecord, SubmitError> {
        if !self.is_accepting() {
            return Err(SubmitError::ShuttingDown);
        }
        let _guard = self.submit_lock.lock().await;
        if self.shared.is_some() {
            // The bound is on the jobs queued in the database, by every replica together
            // (checked, not reserved: replicas submitting at once may pass it by a few).
            let counts = self.store.job_counts().await.map_err(SubmitError::Store)?;
            let queued = counts
                .iter()
                .find(|(s, _)| *s == JobStatus::Queued)
                .map_or(0, |&(_, n)| n);
            if queued >= self.queue.capacity() as u64 {
                return Err(SubmitError::QueueFull {
                    capacity: self.queue.capacity(),
                    retry_after_s: self.retry_after_for(queued),
                });
            }
        } else if self.queue.len() >= self.queue.capacity() {
            return Err(SubmitError::QueueFull {
                capacity: self.queue.capacity(),
                retry_after_s: self.retry_after_s(),
            });
        }
        let channel = first_channel(trace, &options_json);
        let job = JobRecord {
            id: Uuid::now_v7(),
            trace_id: trace.id,
            status: JobStatus::Queued,
            options_json,
            samples: trace.samples,
            rate_hz: trace.rate_hz,
            attempts: 0,
            created_ms: now_ms(),
            started_ms: None,
            finished_ms: None,
            error_kind: None,
            error: None,
            corrected_checksum_sha256: None,
            trace_name: trace.name.clone(),
            channel,
            summary: None,
        };
        if !self
            .store
            .insert_job(&job)
            .await
            .map_err(SubmitError::Store)?
        {
            return Err(SubmitError::TraceNotFound);
        }
        if self.shared.is_some() {
            self.submitted.notify_one();
            return Ok(job);
        }
        // Only submitters push, under this lock, after the length check: this cannot fail.
        // Should it ever, the committed row is picked up at the next start.
        if self.queue.try_push(job.id).is_err() {
            tracing::error!(job = %job.id, "queue refused a checked push; job waits for restart");
        }
        Ok(job)
    }

    /// Cancels a job: at once if queued, at the pipeline's next poll if running.
    pub async fn cancel(&self, id: Uuid) -> Result<CancelOutcome, StoreError> {
        let Some(job) = self.store.get_job(id).await? else {
            return Ok(CancelOutcome::NotFound);
        };
        if !job.status.is_active() {
            return Ok(CancelOutcome::AlreadyFinished(job));
        }
        self.queue.remove(id);
        // A worker may be between popping the id and claiming the row: flag it too, so that
        // whichever wins, the job stops.
        if let Some(active) = lock(&self.active).get(&id) {
            active.cancel.store(CANCEL_USER, Ordering::Relaxed);
        }
        if self
            .store
            .cancel_queued_job(
                id,
                "cancelled on request before it started".into(),
                now_ms(),
            )
            .await?
        {
            self.stats
                .finished_cancelled
                .fetch_add(1, Ordering::Relaxed);
            self.notify_finished(id);
            let job = self.store.get_job(id).await?.unwrap_or(job);
            return Ok(CancelOutcome::Cancelled(job));
        }
        if self.shared.is_some() {
            // Another replica may run it: its heartbeat reads this.
            self.store.request_cancel(id).await?;
        }
        let job = self.store.get_job(id).await?.unwrap_or(job);
        Ok(if job.status.is_active() {
            CancelOutcome::Requested(job)
        } else {
            CancelOutcome::AlreadyFinished(job)
        })
    }

    /// Waits until the job is no longer queued or running; `None` if it does not exist or the
    /// server stops first.
    pub async fn wait(&self, id: Uuid) -> Result<Option<JobRecord>, StoreError> {
        loop {
            let (tx, rx) = oneshot::channel();
            lock(&self.waiters).entry(id).or_default().push(tx);
            match self.store.get_job(id).await? {
                None => return Ok(None),
                Some(job) if !job.status.is_active() => return Ok(Some(job)),
                Some(_) => {}
            }
            let mut stopping = self.stopping.subscribe();
            // Another replica's worker does not notify this one: look again every poll.
            let poll = self.shared.as_ref().map_or(Duration::MAX, |s| s.poll);
            tokio::select! {
                r = rx => if r.is_err() { return Ok(None) },
                _ = stopping.wait_for(|s| *s) => return Ok(None),
                _ = tokio::time::sleep(poll) => {}
            }
        }
    }

    fn notify_finished(&self, id: Uuid) {
        if let Some(list) = lock(&self.waiters).remove(&id) {
            for tx in list {
                let _ = tx.send(());
            }
        }
    }

    /// Stops taking jobs, lets running ones finish within `grace`, then cancels the rest and
    /// puts them back to queued (they resume at the next start).
    pub async fn shutdown(&self, grace: Duration) {
        self.stopping.send_replace(true);
        let handles: Vec<_> = lock(&self.workers).drain(..).collect();
        let all = futures_join(handles);
        tokio::pin!(all);
        if tokio::time::timeout(grace, &mut all).await.is_err() {
            let n = {
                let active = lock(&self.active);
                for a in active.values() {
                    a.cancel.store(CANCEL_SHUTDOWN, Ordering::Relaxed);
                }
                active.len()
            };
            tracing::warn!(
                jobs = n,
                "grace period over; running jobs are queued again for the next start"
            );
            // The pipeline polls often; a run that does not stop soon is left running in the
            // database and requeued by the next start.
            let _ = tokio::time::timeout(Duration::from_secs(5), &mut all).await;
        }
        lock(&self.waiters).clear();
    }

    async fn worker_loop(self: Arc<Self>, mut stopping: watch::Receiver<bool>) {
        loop {
            let id = tokio::select! {
                biased;
                _ = stopping.wait_for(|s| *s) => break,
                id = self.queue.pop() => id,
            };
            self.run_job(id).await;
        }
    }

    /// Claims jobs from the database until the shutdown; sleeps until woken or the poll
    /// interval has passed when there is none.
    async fn shared_worker_loop(
        self: Arc<Self>,
        shared: SharedQueue,
        mut stopping: watch::Receiver<bool>,
    ) {
        // A store without notifications gets a signal nobody fires: workers then poll.
        let remote = self.store.job_signal().unwrap_or_default();
        let lease_ms = i64::try_from(shared.lease.as_millis()).unwrap_or(i64::MAX);
        loop {
            if *stopping.borrow() {
                break;
            }
            // Interest first, then the look: a wake-up in between is not lost.
            let woken_remote = remote.notified();
            let woken_local = self.submitted.notified();
            tokio::pin!(woken_remote, woken_local);
            woken_remote.as_mut().enable();
            woken_local.as_mut().enable();
            let claimed = self
                .store
                .claim_next(&shared.worker, now_ms(), lease_ms, self.config.max_attempts)
                .await;
            match claimed {
                Ok(Some(job)) => {
                    let active = Arc::new(ActiveJob::new());
                    lock(&self.active).insert(job.id, active.clone());
                    self.run_claimed(job, active).await;
                    continue;
                }
                Ok(None) => match self
                    .store
                    .fail_expired(self.config.max_attempts, now_ms())
                    .await
                {
                    Ok(failed) => {
                        for id in failed {
                            tracing::warn!(job = %id, "job failed: its replicas died too often");
                            self.stats.finished_failed.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    Err(e) => tracing::warn!(error = %e, "cannot fail expired jobs"),
                },
                Err(e) => tracing::error!(error = %e, "cannot claim a job; retrying"),
            }
            tokio::select! {
                biased;
                _ = stopping.wait_for(|s| *s) => break,
                () = &mut woken_local => {}
                () = &mut woken_remote => {}
                () = tokio::time::sleep(shared.poll) => {}
            }
        }
    }

    /// Renews the lease of a shared-queue job until the run ends, and passes a cancel
    /// request or the loss of the lease on to the run.
    async fn heartbeat(&self, shared: &SharedQueue, job: &JobRecord, active: &ActiveJob) {
        let every = shared.lease / 3;
        let lease_ms = i64::try_from(shared.lease.as_millis()).unwrap_or(i64::MAX);
        loop {
            tokio::time::sleep(every).await;
            match self
                .store
                .renew_lease(job.id, &shared.worker, job.attempts, now_ms() + lease_ms)
                .await
            {
                Ok(Lease::Held { cancel: false }) => {}
                Ok(Lease::Held { cancel: true }) => {
                    let _ = active.cancel.compare_exchange(
                        CANCEL_NONE,
                        CANCEL_USER,
                        Ordering::Relaxed,
                        Ordering::Relaxed,
                    );
                }
                Ok(Lease::Lost) => {
                    tracing::warn!(job = %job.id, "lease lost to another replica; stopping");
                    active.cancel.store(CANCEL_LEASE_LOST, Ordering::Relaxed);
                    return;
                }
                // A database hiccup: keep running; if the lease runs out meanwhile, the next
                // renewal says so (or the fenced finish refuses).
                Err(e) => tracing::warn!(job = %job.id, error = %e, "cannot renew the lease"),
            }
        }
    }

    async fn run_job(&self, id: Uuid) {
        let active = Arc::new(ActiveJob::new());
        lock(&self.active).insert(id, active.clone());
        let job = match self.store.claim_job(id, now_ms()).await {
            Ok(Some(job)) => job,
            Ok(None) => {
                // Cancelled (or already taken) while it waited.
                lock(&self.active).remove(&id);
                return;
            }
            Err(e) => {
                tracing::error!(job = %id, error = %e, "cannot claim job; retrying in 1 s");
                lock(&self.active).remove(&id);
                tokio::time::sleep(Duration::from_secs(1)).await;
                self.queue.push_unbounded(id);
                return;
            }
        };
        self.run_claimed(job, active).await;
    }

    /// Runs a claimed job and records how it ended.
    async fn run_claimed(&self, job: JobRecord, active: Arc<ActiveJob>) {
        let id = job.id;
        let started = Instant::now();
        tracing::info!(job = %id, trace = %job.trace_id, attempt = job.attempts, "job started");
        let end = match &self.shared {
            Some(shared) => {
                let run = self.execute(&job, active.clone());
                tokio::pin!(run);
                tokio::select! {
                    end = &mut run => end,
                    // The heartbeat only returns once the lease is lost; the run then stops
                    // at its next poll.
                    () = self.heartbeat(shared, &job, &active) => run.await,
                }
            }
            None => self.execute(&job, active).await,
        };
        let elapsed_ms = started.elapsed().as_millis() as u64;
        // Counters first: a client that sees the row say `done` must also see them in
        // /metrics.
        match &end {
            RunEnd::Record(JobOutcome::Done { .. }) => {
                self.stats
                    .samples_processed
                    .fetch_add(job.samples, Ordering::Relaxed);
                self.stats.finished_done.fetch_add(1, Ordering::Relaxed);
                tracing::info!(job = %id, ms = elapsed_ms, "job done");
            }
            RunEnd::Record(JobOutcome::Failed { kind, reason }) => {
                self.stats.finished_failed.fetch_add(1, Ordering::Relaxed);
                tracing::info!(job = %id, ms = elapsed_ms, kind, reason, "job failed");
            }
            RunEnd::Record(JobOutcome::Cancelled { .. }) => {
                self.stats
                    .finished_cancelled
                    .fetch_add(1, Ordering::Relaxed);
                tracing::info!(job = %id, ms = elapsed_ms, "job cancelled");
            }
            RunEnd::Requeue => tracing::info!(job = %id, "job interrupted by shutdown, requeued"),
            RunEnd::Abandon => tracing::info!(job = %id, "job left to the replica that took it"),
        }
        let recorded = match (&end, &self.shared) {
            (RunEnd::Record(outcome), None) => self.store.finish_job(id, outcome, now_ms()).await,
            (RunEnd::Requeue, None) => self.store.requeue_job(id).await,
            (RunEnd::Record(outcome), Some(shared)) => self
                .store
                .finish_claimed_job(id, &shared.worker, job.attempts, outcome, now_ms())
                .await
                .map(|held| {
                    if !held {
                        tracing::warn!(job = %id, "finished after another replica took the job over; its result stands");
                    }
                }),
            (RunEnd::Requeue, Some(shared)) => {
                self.store
                    .release_job(id, &shared.worker, job.attempts, now_ms())
                    .await
            }
            (RunEnd::Abandon, _) => Ok(()),
        };
        lock(&self.active).remove(&id);
        if let Err(e) = recorded {
            // The row stays `running`; the next start queues it again.
            tracing::error!(job = %id, error = %e, "cannot record the job's end");
        }
        let old = self.stats.mean_run_ms.load(Ordering::Relaxed);
        let mean = if old == 0 {
            elapsed_ms
        } else {
            (old * 7 + elapsed_ms) / 8
        };
        self.stats.mean_run_ms.store(mean, Ordering::Relaxed);
        self.notify_finished(id);
    }

    async fn execute(&self, job: &JobRecord, active: Arc<ActiveJob>) -> RunEnd {
        let failed = |kind: &str, reason: String| {
            RunEnd::Record(JobOutcome::Failed {
                kind: kind.to_string(),
                reason,
            })
        };
        let trace = match self.store.get_trace(job.trace_id).await {
            Ok(Some(t)) => t,
            Ok(None) => {
                return failed(
                    "trace-missing",
                    format!("trace {} no longer exists", job.trace_id),
                );
            }
            Err(e) => return failed("store", format!("cannot read the trace's row: {e}")),
        };
        let options: Options = match serde_json::from_str(&job.options_json) {
            Ok(o) => o,
            Err(e) => return failed("invalid-options", format!("stored options: {e}")),
        };
        let files = self.files.clone();
        let job_id = job.id;
        let deadline = Instant::now() + self.config.job_timeout;
        let flags = active.clone();
        let ran = tokio::task::spawn_blocking(move || {
            let ran = run_blocking(&files, job_id, &trace, &options, &flags, deadline);
            // The job's trace, working copy and phase store are freed by now.
            trim::release_freed_memory();
            ran
        })
        .await;
        match ran {
            Ok(Ok((result_json, summary, corrected_checksum_sha256))) => {
                RunEnd::Record(JobOutcome::Done {
                    result_json,
                    summary,
                    corrected_checksum_sha256,
                })
            }
            Ok(Err(RunError::Analysis(AnalysisError::Cancelled))) => {
                match active.cancel.load(Ordering::Relaxed) {
                    CANCEL_USER => RunEnd::Record(JobOutcome::Cancelled {
                        reason: "cancelled on request while running".into(),
                    }),
                    CANCEL_SHUTDOWN => RunEnd::Requeue,
                    CANCEL_LEASE_LOST => RunEnd::Abandon,
                    _ => failed(
                        "time-limit",
                        format!(
                            "the job exceeded its time limit of {} s (--job-timeout-s)",
                            self.config.job_timeout.as_secs_f64()
                        ),
                    ),
                }
            }
            Ok(Err(RunError::Analysis(e))) => failed(analysis_kind(&e), e.to_string()),
            Ok(Err(RunError::Samples(e))) => {
                // The log keeps the file's path; the job's error, which clients see, does not.
                tracing::error!(job = %job.id, error = %e, "cannot read the trace's samples");
                failed("corrupted-trace", sample_file_problem(&e))
            }
            Ok(Err(RunError::Write(e))) => {
                // The store's error may name its address or a path: the log keeps it.
                tracing::error!(job = %job.id, error = %e, "cannot write the compensated trace");
                failed(
                    "storage",
                    "cannot write the compensated trace (the server's log has the cause)".into(),
                )
            }
            Ok(Err(RunError::Report(e))) => {
                failed("internal", format!("cannot serialise the report: {e}"))
            }
            Err(e) => failed("internal", format!("the analysis stopped abnormally: {e}")),
        }
    }
}

/// A sample-file failure in words for the client, without the server's paths.
fn sample_file_problem(e: &FileError) -> String {
    match e {
        FileError::Io { .. } => {
            "the trace's sample file cannot be read (the server's log has the cause)".into()
        }
        FileError::Checksum { .. } => "the trace's sample file is corrupted: its SHA-256 \
                                        differs from the one recorded at upload"
            .into(),
        FileError::Length { bytes, .. } => format!(
            "the trace's sample file is corrupted: {bytes} bytes is not a whole number of f64 \
             samples"
        ),
    }
}

/// What can stop a run on the blocking thread.
enum RunError {
    Analysis(AnalysisError),
    Samples(FileError),
    Write(std::io::Error),
    Report(serde_json::Error),
}

/// The blocking part of a job: read samples, run the pipeline, write the compensated file.
fn run_blocking(
    files: &SampleFiles,
    job_id: Uuid,
    rec: &TraceRecord,
    options: &Options,
    active: &ActiveJob,
    deadline: Instant,
) -> Result<(String, JobSummary, String), RunError> {
    let t0 = Instant::now();
    let plan = channels::plan(rec, options).map_err(|reason| {
        RunError::Analysis(AnalysisError::InvalidOption {
            name: "channels",
            reason,
        })
    })?;
    let reference = match plan.reference {
        Some(i) => Some(read_channel(files, rec, i)?),
        None => None,
    };
    let cancelled =
        || active.cancel.load(Ordering::Relaxed) != CANCEL_NONE || Instant::now() >= deadline;
    let count = plan.analysed.len();
    let mut top: Option<(pipeline::Report, String)> = None;
    let mut sections = Vec::new();
    for (j, &i) in plan.analysed.iter().enumerate() {
        let mut samples = read_channel(files, rec, i)?;
        if let Some(r) = &reference {
            for (s, r) in samples.iter_mut().zip(r) {
                *s -= r;
            }
        }
        let mut trace = trace_from_channel(rec, i, samples);
        if let (Some(r), Some(name)) = (plan.reference, trace.source.column.as_mut()) {
            let reference_name = rec.channel_names()[r].clone();
            *name = format!("{name} - {reference_name}");
        }
        // One job's progress over all its channels: channel j covers [j, j + 1) / count.
        let progress = |stage: Stage, fraction: f64| {
            active.report(stage, (j as f64 + fraction) / count as f64)
        };
        let control = Control {
            progress: &progress,
            cancelled: &cancelled,
        };
        let output = pipeline::run(&trace, options, &control).map_err(RunError::Analysis)?;
        let name = trace.source.column.clone();
        drop(trace);
        let key = SampleFiles::channel_key(&files.result_key(job_id), j as u32);
        let written = files
            .write(&key, &output.compensated)
            .map_err(RunError::Write)?;
        if count > 1 {
            sections.push(pipeline::ChannelSection {
                name,
                corrected_checksum_sha256: written.checksum_sha256.clone(),
                report: Box::new(output.report.clone()),
            });
        }
        if top.is_none() {
            top = Some((output.report, written.checksum_sha256));
        }
    }
    let (mut report, checksum) = top.ok_or_else(|| {
        RunError::Analysis(AnalysisError::InvalidOption {
            name: "channels",
            reason: "no channel to analyse".into(),
        })
    })?;
    report.channels = sections;
    let summary = summary::summary_of(&report);
    let report = serde_json::to_string(&report).map_err(RunError::Report)?;
    tracing::debug!(
        job = %job_id,
        channels = count,
        run_ms = t0.elapsed().as_millis() as u64,
        "job stages"
    );
    Ok((report, summary, checksum))
}

/// The samples of the trace's channel at position `i` of `rec.channels`, checked against the
/// recorded checksum.
fn read_channel(files: &SampleFiles, rec: &TraceRecord, i: usize) -> Result<Vec<f64>, RunError> {
    let channel = &rec.channels[i];
    let key = SampleFiles::channel_key(&files.trace_key(rec.id), channel.idx);
    files
        .read(&key, &channel.checksum_sha256)
        .map_err(RunError::Samples)
}

/// [`trace_from_record`] for the channel at position `i` of `rec.channels`: its own name,
/// unit and calibration. Channel 0 gives what `trace_from_record` gives.
pub fn trace_from_channel(rec: &TraceRecord, i: usize, samples: Vec<f64>) -> Trace {
    let channel = &rec.channels[i];
    let mut own = rec.clone();
    own.column = channel.name.clone();
    own.unit = channel.unit.clone();
    own.scale_nm_per_v = channel.scale_nm_per_v;
    trace_from_record(&own, samples)
}

/// The name of the first channel a job analyses (the one its top-level report and default
/// compensated trace are of): the trace's column for a single-channel trace.
fn first_channel(trace: &TraceRecord, options_json: &str) -> Option<String> {
    let planned = serde_json::from_str::<Options>(options_json)
        .ok()
        .and_then(|o| channels::plan(trace, &o).ok())
        .and_then(|p| trace.channels.get(p.analysed[0]));
    match planned {
        Some(c) => c.name.clone(),
        None => trace.column.clone(),
    }
}

/// Rebuilds the [`Trace`] the pipeline sees from a stored row and its samples (nm).
pub fn trace_from_record(rec: &TraceRecord, samples: Vec<f64>) -> Trace {
    fn parse<T: serde::de::DeserializeOwned>(s: &str) -> Result<T, serde_json::Error> {
        serde_json::from_value(serde_json::Value::String(s.to_string()))
    }
    Trace {
        samples,
        rate_hz: rec.rate_hz,
        unit: parse(&rec.unit).unwrap_or_default(),
        scale_nm_per_v: rec.scale_nm_per_v,
        source: Source {
            format: parse(&rec.format).ok(),
            column: rec.column.clone(),
            name: rec.name.clone(),
        },
    }
}

/// A stable slug for an analysis failure.
pub fn analysis_kind(e: &AnalysisError) -> &'static str {
    match e {
        AnalysisError::TooFewSamples { .. } => "too-few-samples",
        AnalysisError::InvalidOption { .. } => "invalid-option",
        AnalysisError::ZeroVariance => "zero-variance",
        AnalysisError::UnusableModel { .. } => "unusable-model",
        AnalysisError::Calibration { .. } => "calibration-failed",
        AnalysisError::Cancelled => "cancelled",
    }
}

/// Awaits all handles (join errors are logged: a worker task never panics by design).
async fn futures_join(handles: Vec<JoinHandle<()>>) {
    for h in handles {
        if let Err(e) = h.await {
            tracing::error!(error = %e, "worker task ended abnormally");
        }
    }
}
