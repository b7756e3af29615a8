//! Persistence for the service: trace metadata, job rows, and the sample files beside them.
//!
//! Two halves with one job each:
//! - [`Store`], a small object-safe trait over the metadata database (traces, jobs, their
//!   status, options, timings and result JSON). [`sqlite::SqliteStore`] is the embedded
//!   default; [`postgres::PgStore`] is the one several replicas share (`--database-url
//!   postgres://...`). Both apply the same logical schema (`migrations/` and its dialect copy
//!   `migrations/postgres/`, with the same versions) and pass the same tests
//!   ([`conformance`]).
//! - [`files::SampleFiles`], the samples themselves as raw little-endian f64 files in the data
//!   directory, written atomically (temp file, fsync, rename, fsync of the directory) with their
//!   SHA-256 (FIPS 180-4) recorded in the row, and verified on every read.
//!
//! Ordering rule that keeps acknowledged data safe: a sample file is complete and fsynced
//! before its row is inserted, and a row is committed (SQLite `synchronous=FULL`) before the
//! HTTP answer is sent. A crash in between leaves at most an orphan file, removed at start.
//!
//! Costs: every call is one indexed statement (or one short transaction); lists are paged.

#[cfg(test)]
mod conformance;
pub mod files;
pub mod postgres;
pub mod sqlite;

use std::future::Future;
use std::pin::Pin;
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use thiserror::Error;
use utoipa::ToSchema;
use uuid::Uuid;

/// Why the store could not answer.
#[derive(Debug, Error)]
pub enum StoreError {
    /// The database failed (I/O, locking, constraint).
    #[error("database error: {0}")]
    Database(String),
    /// A row holds a value this version cannot interpret.
    #[error("corrupt row: {0}")]
    Corrupt(String),
}

/// Result of a store call.
pub type StoreResult<T> = Result<T, StoreError>;

/// The boxed future every [`Store`] method returns, so that the trait stays object-safe.
pub type StoreFuture<'a, T> = Pin<Box<dyn Future<Output = StoreResult<T>> + Send + 'a>>;

/// The life of a job.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum JobStatus {
    /// Waiting in the queue.
    Queued,
    /// A worker is running the pipeline.
    Running,
    /// Finished; the report and the compensated trace are available.
    Done,
    /// Finished without a result; `error` says why.
    Failed,
    /// Cancelled by a client before it finished.
    Cancelled,
}

impl JobStatus {
    /// Every status, in the order of a job's life.
    pub const ALL: [JobStatus; 5] = [
        JobStatus::Queued,
        JobStatus::Running,
        JobStatus::Done,
        JobStatus::Failed,
        JobStatus::Cancelled,
    ];

    /// The name stored in the database and shown in the API.
    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Queued => "queued",
            JobStatus::Running => "running",
            JobStatus::Done => "done",
            JobStatus::Failed => "failed",
            JobStatus::Cancelled => "cancelled",
        }
    }

    /// Parses a stored name.
    pub fn parse(s: &str) -> Option<JobStatus> {
        JobStatus::ALL.into_iter().find(|st| st.as_str() == s)
    }

    /// Whether the job can still change (queued or running).
    pub fn is_active(self) -> bool {
        matches!(self, JobStatus::Queued | JobStatus::Running)
    }
}

/// One stored trace (its samples are in the file named by its id).
#[derive(Debug, Clone, PartialEq)]
pub struct TraceRecord {
    pub id: Uuid,
    /// The uploaded file's name, if the client gave one.
    pub name: Option<String>,
    /// The format it was uploaded in (`csv`, `f32`, `f64`, `npy`, `json`).
    pub format: String,
    /// The column chosen in a multi-column file.
    pub column: Option<String>,
    /// The unit it was recorded in (`nm`, `um`, `V`); the stored samples are nm, except for a
    /// `V` trace without `scale_nm_per_v`, stored in volts until a calibrating job scales it.
    pub unit: String,
    /// The nm/V calibration of a volt trace.
    pub scale_nm_per_v: Option<f64>,
    pub rate_hz: f64,
    pub samples: u64,
    /// Size of the sample file in bytes (8 per sample).
    pub bytes: u64,
    /// SHA-256 of the sample file, lower-case hex.
    pub checksum_sha256: String,
    pub created_ms: i64,
    /// Every channel of the trace, channel 0 (this record's own samples, column and unit)
    /// first; a single-channel trace has that one. All share `rate_hz` and `samples`.
    pub channels: Vec<ChannelRecord>,
}

/// One channel of a stored trace (its samples are in [`files::SampleFiles::channel_key`]).
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ChannelRecord {
    /// 0-based, in file order with the trace's primary channel first.
    pub idx: u32,
    /// The channel's name in the file (header name, column index, `group/channel`); none
    /// for a one-channel format (raw, JSON, 1-D npy).
    pub name: Option<String>,
    /// The unit it was recorded in; the stored samples are nm.
    #[schema(example = "nm")]
    pub unit: String,
    /// The nm/V calibration of a volt channel.
    pub scale_nm_per_v: Option<f64>,
    /// Number of samples (the trace's).
    pub samples: u64,
    /// Size of its sample file in bytes.
    pub bytes: u64,
    /// SHA-256 of its sample file, lower-case hex.
    pub checksum_sha256: String,
}

impl TraceRecord {
    /// The channels' names for choosing among them ([`crate::trace::select_channel`]): the
    /// name, or the index as text for an unnamed channel.
    pub fn channel_names(&self) -> Vec<String> {
        self.channels
            .iter()
            .map(|c| c.name.clone().unwrap_or_else(|| c.idx.to_string()))
            .collect()
    }

    /// Channel 0 as this record's own fields describe it (a single-channel trace's only
    /// channel).
    pub fn primary_channel(&self) -> ChannelRecord {
        ChannelRecord {
            idx: 0,
            name: self.column.clone(),
            unit: self.unit.clone(),
            scale_nm_per_v: self.scale_nm_per_v,
            samples: self.samples,
            bytes: self.bytes,
            checksum_sha256: self.checksum_sha256.clone(),
        }
    }
}

/// One stored job (without its result JSON, which is fetched on its own).
#[derive(Debug, Clone, PartialEq)]
pub struct JobRecord {
    pub id: Uuid,
    pub trace_id: Uuid,
    pub status: JobStatus,
    /// The pipeline options as JSON text, with every default written out.
    pub options_json: String,
    /// Samples of the trace (for metrics and estimates).
    pub samples: u64,
    /// Sampling rate of the trace (for the compensated download, even after the trace is
    /// deleted).
    pub rate_hz: f64,
    /// How many times a worker started it (a crash mid-job makes this grow).
    pub attempts: u32,
    pub created_ms: i64,
    pub started_ms: Option<i64>,
    pub finished_ms: Option<i64>,
    /// A stable slug for a failure (`too-few-samples`, `time-limit`, ...).
    pub error_kind: Option<String>,
    /// A human reason for a failure or cancellation.
    pub error: Option<String>,
    /// SHA-256 of the compensated trace file of a finished job.
    pub corrected_checksum_sha256: Option<String>,
    /// The trace's name at submit (kept after the trace is deleted).
    pub trace_name: Option<String>,
    /// The trace's analysed column at submit (names the compensated CSV's column).
    pub channel: Option<String>,
    /// The report's headline, once done.
    pub summary: Option<JobSummary>,
}

/// The headline of a finished job's report, stored beside it so that a list of jobs needs no
/// report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct JobSummary {
    /// The model the compensation ran on: `AR(1)`, `ARMA(2,1)` (Kalman), or
    /// `drift: level + AR(1)` (the drift method).
    pub model: String,
    /// Variance of the raw trace over that of the compensated one (above 1: reduced).
    pub variance_ratio: Option<f64>,
    /// Allan deviation at tau = 1 s of the raw trace (nm), where the record reaches it.
    pub allan_1s_before_nm: Option<f64>,
    /// The same of the compensated trace (nm).
    pub allan_1s_after_nm: Option<f64>,
}

/// How a job ended (what [`Store::finish_job`] records).
#[derive(Debug, Clone)]
pub enum JobOutcome {
    /// The report as JSON text, its headline and the checksum of the compensated samples
    /// file.
    Done {
        result_json: String,
        summary: JobSummary,
        corrected_checksum_sha256: String,
    },
    /// A failure with a slug and a reason.
    Failed { kind: String, reason: String },
    /// Cancelled on request.
    Cancelled { reason: String },
}

/// The columns [`JobOutcome`] sets on a job row, shared by the stores' finishing statements.
pub(crate) struct OutcomeColumns<'a> {
    pub status: JobStatus,
    pub kind: Option<&'a str>,
    pub reason: Option<&'a str>,
    pub result: Option<&'a str>,
    pub checksum: Option<&'a str>,
    pub summary: Option<&'a JobSummary>,
}

impl JobOutcome {
    pub(crate) fn columns(&self) -> OutcomeColumns<'_> {
        let none = |status| OutcomeColumns {
            status,
            kind: None,
            reason: None,
            result: None,
            checksum: None,
            summary: None,
        };
        match self {
            JobOutcome::Done {
                result_json,
                summary,
                corrected_checksum_sha256,
            } => OutcomeColumns {
                result: Some(result_json),
                checksum: Some(corrected_checksum_sha256),
                summary: Some(summary),
                ..none(JobStatus::Done)
            },
            JobOutcome::Failed { kind, reason } => OutcomeColumns {
                kind: Some(kind),
                reason: Some(reason),
                ..none(JobStatus::Failed)
            },
            JobOutcome::Cancelled { reason } => OutcomeColumns {
                kind: Some("cancelled"),
                reason: Some(reason),
                ..none(JobStatus::Cancelled)
            },
        }
    }
}

/// A page of a list, newest first.
#[derive(Debug, Clone, Copy)]
pub struct Page {
    /// At most this many rows.
    pub limit: u32,
    /// Only rows older than this id (ids are UUIDv7, so they sort by creation time).
    pub before: Option<Uuid>,
}

/// What [`Store::delete_trace`] or [`Store::delete_job`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeleteOutcome {
    Deleted,
    NotFound,
    /// Queued or running jobs still need it (for a job: it is queued or running itself).
    InUse {
        active_jobs: u64,
    },
}

/// What start-up recovery found.
#[derive(Debug, Clone, Default)]
pub struct Recovery {
    /// Jobs to queue again, oldest first (left queued, or running when the process died).
    pub requeued: Vec<Uuid>,
    /// Of those, how many had been running.
    pub interrupted: u64,
    /// Jobs marked failed because they were interrupted too often.
    pub abandoned: Vec<Uuid>,
}

/// One attempt at a job, as logged in `job_runs` when a worker claims it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JobRun {
    /// 1 for the first claim, then one more per claim.
    pub attempt: u32,
    /// The claiming worker's name (`None` for a single-process server's claim).
    pub worker: Option<String>,
    pub started_ms: i64,
    /// When the attempt's end was recorded; `None` while it runs or if its replica died.
    pub finished_ms: Option<i64>,
    /// The status it was recorded with (`done`, `failed`, `cancelled`, `queued` when put
    /// back at a shutdown).
    pub outcome: Option<String>,
}

/// What a heartbeat learnt about a leased job.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lease {
    /// Still held, until the new end; `cancel` when a client asked to stop it.
    Held { cancel: bool },
    /// No longer this worker's (its lease ran out and another claimed it, or it ended).
    Lost,
}

/// The metadata store. Every method is one short statement or transaction.
pub trait Store: Send + Sync + 'static {
    /// Inserts a trace, with its channels, whose sample files are already on disk.
    fn insert_trace<'a>(&'a self, trace: &'a TraceRecord) -> StoreFuture<'a, ()>;
    /// A trace by id, with its channels.
    fn get_trace(&self, id: Uuid) -> StoreFuture<'_, Option<TraceRecord>>;
    /// A page of traces, newest first.
    fn list_traces(&self, page: Page) -> StoreFuture<'_, Vec<TraceRecord>>;
    /// Deletes a trace (and its channels' rows) unless queued or running jobs use it.
    fn delete_trace(&self, id: Uuid) -> StoreFuture<'_, DeleteOutcome>;
    /// Every trace id (for the start-up sweep of orphan files).
    fn trace_ids(&self) -> StoreFuture<'_, Vec<Uuid>>;

    /// Inserts a queued job; `false` when its trace does not exist (checked atomically).
    fn insert_job<'a>(&'a self, job: &'a JobRecord) -> StoreFuture<'a, bool>;
    /// A job by id.
    fn get_job(&self, id: Uuid) -> StoreFuture<'_, Option<JobRecord>>;
    /// Deletes a finished (done, failed or cancelled) job's row, report included; a queued
    /// or running job is left alone (`InUse`).
    fn delete_job(&self, id: Uuid) -> StoreFuture<'_, DeleteOutcome>;
    /// The report JSON of a finished job.
    fn get_job_result(&self, id: Uuid) -> StoreFuture<'_, Option<String>>;
    /// A page of jobs, newest first, optionally of one status.
    fn list_jobs(&self, page: Page, status: Option<JobStatus>) -> StoreFuture<'_, Vec<JobRecord>>;
    /// Ids of jobs that have a compensated trace file (for the start-up sweep).
    fn result_ids(&self) -> StoreFuture<'_, Vec<Uuid>>;
    /// Moves a queued job to running (attempts + 1); `None` if it is no longer queued.
    fn claim_job(&self, id: Uuid, now_ms: i64) -> StoreFuture<'_, Option<JobRecord>>;
    /// Records how a running job ended.
    fn finish_job<'a>(
        &'a self,
        id: Uuid,
        outcome: &'a JobOutcome,
        now_ms: i64,
    ) -> StoreFuture<'a, ()>;
    /// Cancels a job if it is still queued; `true` when it was.
    fn cancel_queued_job(&self, id: Uuid, reason: String, now_ms: i64) -> StoreFuture<'_, bool>;
    /// Puts a running job back in the queued state (shutdown before it finished).
    fn requeue_job(&self, id: Uuid) -> StoreFuture<'_, ()>;
    /// At start: running jobs become queued again (or failed after `max_attempts`).
    fn recover(&self, max_attempts: u32, now_ms: i64) -> StoreFuture<'_, Recovery>;
    /// Number of jobs in each status.
    fn job_counts(&self) -> StoreFuture<'_, Vec<(JobStatus, u64)>>;

    /// Claims the oldest claimable job for `worker` (shared queue of several replicas): a
    /// queued one, or a running one whose lease ended before `now_ms` (its replica died) and
    /// that has been started fewer than `max_attempts` times. Sets it running with a lease
    /// until `now_ms + lease_ms`, counts the attempt and logs it in `job_runs`. Atomic across
    /// processes: two workers never get the same job.
    fn claim_next<'a>(
        &'a self,
        worker: &'a str,
        now_ms: i64,
        lease_ms: i64,
        max_attempts: u32,
    ) -> StoreFuture<'a, Option<JobRecord>>;
    /// Extends the lease of the attempt `attempt` of job `id` held by `worker` to `until_ms`.
    fn renew_lease<'a>(
        &'a self,
        id: Uuid,
        worker: &'a str,
        attempt: u32,
        until_ms: i64,
    ) -> StoreFuture<'a, Lease>;
    /// Records in the row that a client asked to stop a running job (the heartbeat of the
    /// replica running it reads it); `true` when the job was running.
    fn request_cancel(&self, id: Uuid) -> StoreFuture<'_, bool>;
    /// [`Store::finish_job`] for a leased attempt: recorded only while `worker` still holds
    /// attempt `attempt`; `false` when it no longer does (another replica took the job over).
    fn finish_claimed_job<'a>(
        &'a self,
        id: Uuid,
        worker: &'a str,
        attempt: u32,
        outcome: &'a JobOutcome,
        now_ms: i64,
    ) -> StoreFuture<'a, bool>;
    /// [`Store::requeue_job`] for a leased attempt (a replica shutting down hands it back).
    fn release_job<'a>(
        &'a self,
        id: Uuid,
        worker: &'a str,
        attempt: u32,
        now_ms: i64,
    ) -> StoreFuture<'a, ()>;
    /// Running jobs whose lease ended before `now_ms` after `max_attempts` starts are failed
    /// (their replicas died each time); returns their ids.
    fn fail_expired(&self, max_attempts: u32, now_ms: i64) -> StoreFuture<'_, Vec<Uuid>>;
    /// The logged attempts of a job, first first.
    fn job_runs(&self, id: Uuid) -> StoreFuture<'_, Vec<JobRun>>;
    /// Fires when another process may have queued a job (PostgreSQL LISTEN/NOTIFY); `None`
    /// when the store has no such signal and idle workers only poll.
    fn job_signal(&self) -> Option<std::sync::Arc<tokio::sync::Notify>> {
        None
    }

    /// A cheap round trip, for `/readyz`.
    fn ping(&self) -> StoreFuture<'_, ()>;
    /// Flushes and closes (checkpoints the WAL for SQLite).
    fn close(&self) -> StoreFuture<'_, ()>;
}

/// Now, in Unix milliseconds.
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

/// Formats Unix milliseconds as an RFC 3339 UTC timestamp (`2026-01-02T03:04:05.678Z`).
///
/// Civil date from days since 1970-01-01 by H. Hinnant's `civil_from_days` algorithm
/// (proleptic Gregorian calendar).
pub fn rfc3339(ms: i64) -> String {
    let secs = ms.div_euclid(1000);
    let millis = ms.rem_euclid(1000);
    let days = secs.div_euclid(86_400);
    let sod = secs.rem_euclid(86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}.{millis:03}Z",
        sod / 3600,
        (sod / 60) % 60,
        sod % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_matches_known_instants() {
        // Reference instants from `date -u -d @SECONDS +%FT%TZ`.
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(rfc3339(951_782_400_123), "2000-02-29T00:00:00.123Z");
        assert_eq!(rfc3339(1_767_225_599_999), "2025-12-31T23:59:59.999Z");
        assert_eq!(rfc3339(4_107_542_400_000), "2100-03-01T00:00:00.000Z");
    }

    #[test]
    fn status_names_round_trip() {
        for st in JobStatus::ALL {
            assert_eq!(JobStatus::parse(st.as_str()), Some(st));
        }
        assert_eq!(JobStatus::parse("running "), None);
    }
}
