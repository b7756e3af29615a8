//! The shared [`Store`]: PostgreSQL through sqlx (pure Rust wire protocol, no libpq), for
//! several replicas over one database (`--database-url postgres://...`).
//!
//! The schema is `migrations/postgres/`, the PostgreSQL dialect of `migrations/` with the same
//! versions and descriptions (a unit test compares the two lists), embedded with
//! `include_str!` and applied at connect by sqlx's migrator, which holds an advisory lock so
//! that replicas starting together apply it once.
//!
//! Contract beside [`Store`]'s: jobs are claimed with `SELECT ... FOR UPDATE SKIP LOCKED`
//! (concurrent claimers skip each other's rows instead of waiting or taking the same one);
//! a trace row is locked `FOR SHARE` by a job insert and `FOR UPDATE` by its deletion, so a job
//! is never created for a trace being deleted; every insert or release of a queued job sends
//! `NOTIFY driftlab_jobs`, which [`Store::job_signal`] turns into a wake-up of idle workers.
//! Queries use sqlx's runtime-checked functions, so building needs no database.
//! Costs: every call is one indexed statement or one short transaction, as in SQLite.

use std::borrow::Cow;
use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

use sqlx::Row;
use sqlx::SqlSafeStr;
use sqlx::migrate::{Migration, MigrationType, Migrator};
use sqlx::postgres::{PgConnectOptions, PgListener, PgPool, PgPoolOptions, PgRow};
use tokio::sync::Notify;
use tokio::task::JoinHandle;
use uuid::Uuid;

use super::{
    ChannelRecord, DeleteOutcome, JobOutcome, JobRecord, JobRun, JobStatus, JobSummary, Lease,
    Page, Recovery, Store, StoreError, StoreFuture, StoreResult, TraceRecord,
};

/// The channel of the "a job was queued" notifications.
const JOBS_CHANNEL: &str = "driftlab_jobs";

/// The embedded migrations (`migrations/postgres/*.sql`), versions and descriptions as in
/// [`super::sqlite`].
pub(crate) fn migrations() -> Vec<Migration> {
    [
        (
            20260101000000,
            "init",
            include_str!("../../migrations/postgres/20260101000000_init.sql"),
        ),
        (
            20260301000000,
            "job summary",
            include_str!("../../migrations/postgres/20260301000000_job_summary.sql"),
        ),
        (
            20261201000000,
            "job lease",
            include_str!("../../migrations/postgres/20261201000000_job_lease.sql"),
        ),
        (
            20261222000000,
            "trace channels",
            include_str!("../../migrations/postgres/20261222000000_trace_channels.sql"),
        ),
    ]
    .into_iter()
    .map(|(version, description, sql)| {
        Migration::new(
            version,
            Cow::Borrowed(description),
            MigrationType::Simple,
            sql.into_sql_str(),
            false,
        )
    })
    .collect()
}

fn migrator() -> Migrator {
    Migrator {
        migrations: Cow::Owned(migrations()),
        ..Migrator::DEFAULT
    }
}

/// PostgreSQL-backed metadata store.
#[derive(Debug)]
pub struct PgStore {
    pool: PgPool,
    /// Fired on every `NOTIFY driftlab_jobs`.
    signal: Arc<Notify>,
    listener: JoinHandle<()>,
}

// Column lists as macros, so that every statement stays a `&'static str`.
macro_rules! trace_columns {
    () => {
        "id, name, format, column_name, unit, scale_nm_per_v, rate_hz, samples, bytes, \
         checksum_sha256, created_ms"
    };
}
macro_rules! channel_columns {
    () => {
        "trace_id, idx, name, unit, scale_nm_per_v, samples, bytes, checksum_sha256"
    };
}
macro_rules! job_columns {
    () => {
        "id, trace_id, status, options_json, samples, rate_hz, attempts, created_ms, \
         started_ms, finished_ms, error_kind, error, corrected_checksum_sha256, trace_name, \
         channel, model, variance_ratio, allan_1s_before_nm, allan_1s_after_nm"
    };
}

impl PgStore {
    /// Connects to `url` (`postgres://user@host:port/db`, sqlx's URL syntax: `sslmode`,
    /// `options=-c search_path=...` and the rest), applies the migrations and starts listening
    /// for queued jobs.
    pub async fn connect(url: &str, max_connections: u32) -> StoreResult<PgStore> {
        let options = PgConnectOptions::from_str(url)?.application_name("driftlab");
        let pool = PgPoolOptions::new()
            .max_connections(max_connections.max(2))
            .min_connections(1)
            .acquire_timeout(Duration::from_secs(10))
            .connect_with(options)
            .await?;
        migrator().run(&pool).await?;
        let signal = Arc::new(Notify::new());
        let listener = tokio::spawn(listen(pool.clone(), signal.clone()));
        Ok(PgStore {
            pool,
            signal,
            listener,
        })
    }

    /// The pool (for tests that read the database directly).
    pub fn pool(&self) -> &PgPool {
        &self.pool
    }

    /// Wakes idle workers of every replica. The row is committed already, so a failure here
    /// only delays the job until a worker's next poll: it is logged, not returned.
    async fn notify_jobs(&self) {
        if let Err(e) = sqlx::query("SELECT pg_notify($1, '')")
            .bind(JOBS_CHANNEL)
            .execute(&self.pool)
            .await
        {
            tracing::warn!(error = %e, "cannot NOTIFY the other replicas of a queued job");
        }
    }
}

impl Drop for PgStore {
    fn drop(&mut self) {
        self.listener.abort();
    }
}

/// Wakes idle workers on every notification; after a connection loss sqlx's listener
/// reconnects, and a notification sent meanwhile is covered by the workers' polling.
async fn listen(pool: PgPool, signal: Arc<Notify>) {
    loop {
        let mut listener = match PgListener::connect_with(&pool).await {
            Ok(l) => l,
            Err(e) => {
                if pool.is_closed() {
                    return;
                }
                tracing::warn!(error = %e, "cannot LISTEN for queued jobs; retrying in 5 s");
                tokio::time::sleep(Duration::from_secs(5)).await;
                continue;
            }
        };
        if let Err(e) = listener.listen(JOBS_CHANNEL).await {
            tracing::warn!(error = %e, "cannot LISTEN for queued jobs; retrying in 5 s");
            tokio::time::sleep(Duration::from_secs(5)).await;
            continue;
        }
        loop {
            match listener.recv().await {
                Ok(_) => signal.notify_waiters(),
                Err(e) => {
                    if pool.is_closed() {
                        return;
                    }
                    tracing::warn!(error = %e, "LISTEN connection lost; reconnecting");
                    break;
                }
            }
        }
    }
}

fn uuid_col(row: &PgRow, col: &str) -> StoreResult<Uuid> {
    let s: String = row.try_get(col)?;
    Uuid::parse_str(&s).map_err(|e| StoreError::Corrupt(format!("{col} '{s}': {e}")))
}

fn u64_col(row: &PgRow, col: &str) -> StoreResult<u64> {
    let v: i64 = row.try_get(col)?;
    u64::try_from(v).map_err(|_| StoreError::Corrupt(format!("{col} is negative: {v}")))
}

fn u32_col(row: &PgRow, col: &str) -> StoreResult<u32> {
    let v: i64 = row.try_get(col)?;
    u32::try_from(v).map_err(|_| StoreError::Corrupt(format!("{col} {v}")))
}

fn trace_from_row(row: &PgRow) -> StoreResult<TraceRecord> {
    Ok(TraceRecord {
        id: uuid_col(row, "id")?,
        name: row.try_get("name")?,
        format: row.try_get("format")?,
        column: row.try_get("column_name")?,
        unit: row.try_get("unit")?,
        scale_nm_per_v: row.try_get("scale_nm_per_v")?,
        rate_hz: row.try_get("rate_hz")?,
        samples: u64_col(row, "samples")?,
        bytes: u64_col(row, "bytes")?,
        checksum_sha256: row.try_get("checksum_sha256")?,
        created_ms: row.try_get("created_ms")?,
        channels: Vec::new(),
    })
}

fn channel_from_row(row: &PgRow) -> StoreResult<ChannelRecord> {
    let idx: i64 = row.try_get("idx")?;
    Ok(ChannelRecord {
        idx: u32::try_from(idx).map_err(|_| StoreError::Corrupt(format!("channel idx {idx}")))?,
        name: row.try_get("name")?,
        unit: row.try_get("unit")?,
        scale_nm_per_v: row.try_get("scale_nm_per_v")?,
        samples: u64_col(row, "samples")?,
        bytes: u64_col(row, "bytes")?,
        checksum_sha256: row.try_get("checksum_sha256")?,
    })
}

fn job_from_row(row: &PgRow) -> StoreResult<JobRecord> {
    let status: String = row.try_get("status")?;
    Ok(JobRecord {
        id: uuid_col(row, "id")?,
        trace_id: uuid_col(row, "trace_id")?,
        status: JobStatus::parse(&status)
            .ok_or_else(|| StoreError::Corrupt(format!("job status '{status}'")))?,
        options_json: row.try_get("options_json")?,
        samples: u64_col(row, "samples")?,
        rate_hz: row.try_get("rate_hz")?,
        attempts: u32_col(row, "attempts")?,
        created_ms: row.try_get("created_ms")?,
        started_ms: row.try_get("started_ms")?,
        finished_ms: row.try_get("finished_ms")?,
        error_kind: row.try_get("error_kind")?,
        error: row.try_get("error")?,
        corrected_checksum_sha256: row.try_get("corrected_checksum_sha256")?,
        trace_name: row.try_get("trace_name")?,
        channel: row.try_get("channel")?,
        summary: row
            .try_get::<Option<String>, _>("model")?
            .map(|model| -> StoreResult<JobSummary> {
                Ok(JobSummary {
                    model,
                    variance_ratio: row.try_get("variance_ratio")?,
                    allan_1s_before_nm: row.try_get("allan_1s_before_nm")?,
                    allan_1s_after_nm: row.try_get("allan_1s_after_nm")?,
                })
            })
            .transpose()?,
    })
}

/// BIGINT columns are i64; our counts fit.
fn to_i64(v: u64) -> i64 {
    i64::try_from(v).unwrap_or(i64::MAX)
}

type Tx<'c> = sqlx::Transaction<'c, sqlx::Postgres>;

/// Logs the attempt a claim just started.
async fn log_run(tx: &mut Tx<'_>, job: &JobRecord, worker: Option<&str>) -> StoreResult<()> {
    sqlx::query(
        "INSERT INTO job_runs (job_id, attempt, worker, started_ms) VALUES ($1, $2, $3, $4)",
    )
    .bind(job.id.to_string())
    .bind(i64::from(job.attempts))
    .bind(worker)
    .bind(job.started_ms.unwrap_or_default())
    .execute(&mut **tx)
    .await?;
    Ok(())
}

/// Closes the job's current attempt in `job_runs` with `outcome`.
async fn close_run(tx: &mut Tx<'_>, id: Uuid, outcome: &str, now_ms: i64) -> StoreResult<()> {
    sqlx::query(
        "UPDATE job_runs SET finished_ms = $1, outcome = $2 WHERE job_id = $3 \
         AND attempt = (SELECT attempts FROM jobs WHERE id = $3) AND finished_ms IS NULL",
    )
    .bind(now_ms)
    .bind(outcome)
    .bind(id.to_string())
    .execute(&mut **tx)
    .await?;
    Ok(())
}

/// Writes a job's end; with `held`, only while that worker holds that attempt. `true` when
/// the row was updated.
async fn record_outcome(
    tx: &mut Tx<'_>,
    id: Uuid,
    held: Option<(&str, u32)>,
    outcome: &JobOutcome,
    now_ms: i64,
) -> StoreResult<bool> {
    let c = outcome.columns();
    let done = sqlx::query(
        "UPDATE jobs SET status = $1, finished_ms = $2, error_kind = $3, error = $4, \
         result_json = $5, corrected_checksum_sha256 = $6, model = $7, variance_ratio = $8, \
         allan_1s_before_nm = $9, allan_1s_after_nm = $10, lease_until_ms = NULL \
         WHERE id = $11 AND ($12::TEXT IS NULL OR (status = 'running' AND worker = $12 \
         AND attempts = $13))",
    )
    .bind(c.status.as_str())
    .bind(now_ms)
    .bind(c.kind)
    .bind(c.reason)
    .bind(c.result)
    .bind(c.checksum)
    .bind(c.summary.map(|m| m.model.as_str()))
    .bind(c.summary.and_then(|m| m.variance_ratio))
    .bind(c.summary.and_then(|m| m.allan_1s_before_nm))
    .bind(c.summary.and_then(|m| m.allan_1s_after_nm))
    .bind(id.to_string())
    .bind(held.map(|(w, _)| w))
    .bind(held.map(|(_, a)| i64::from(a)))
    .execute(&mut **tx)
    .await?;
    let updated = done.rows_affected() == 1;
    if updated {
        close_run(tx, id, c.status.as_str(), now_ms).await?;
    }
    Ok(updated)
}

impl PgStore {
    /// A trace's channels, in order.
    async fn channels_of(&self, id: Uuid) -> StoreResult<Vec<ChannelRecord>> {
        let rows = sqlx::query(concat!(
            "SELECT ",
            channel_columns!(),
            " FROM trace_channels WHERE trace_id = $1 ORDER BY idx"
        ))
        .bind(id.to_string())
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(channel_from_row).collect()
    }
}

impl Store for PgStore {
    fn insert_trace<'a>(&'a self, t: &'a TraceRecord) -> StoreFuture<'a, ()> {
        Box::pin(async move {
            // The trace and its channels are one transaction: a reader sees all or none.
            let mut tx = self.pool.begin().await?;
            sqlx::query(concat!(
                "INSERT INTO traces (",
                trace_columns!(),
                ") VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11)"
            ))
            .bind(t.id.to_string())
            .bind(&t.name)
            .bind(&t.format)
            .bind(&t.column)
            .bind(&t.unit)
            .bind(t.scale_nm_per_v)
            .bind(t.rate_hz)
            .bind(to_i64(t.samples))
            .bind(to_i64(t.bytes))
            .bind(&t.checksum_sha256)
            .bind(t.created_ms)
            .execute(&mut *tx)
            .await?;
            for c in &t.channels {
                sqlx::query(concat!(
                    "INSERT INTO trace_channels (",
                    channel_columns!(),
                    ") VALUES ($1, $2, $3, $4, $5, $6, $7, $8)"
                ))
                .bind(t.id.to_string())
                .bind(i64::from(c.idx))
                .bind(&c.name)
                .bind(&c.unit)
                .bind(c.scale_nm_per_v)
                .bind(to_i64(c.samples))
                .bind(to_i64(c.bytes))
                .bind(&c.checksum_sha256)
                .execute(&mut *tx)
                .await?;
            }
            tx.commit().await?;
            Ok(())
        })
    }

    fn get_trace(&self, id: Uuid) -> StoreFuture<'_, Option<TraceRecord>> {
        Box::pin(async move {
            let row = sqlx::query(concat!(
                "SELECT ",
                trace_columns!(),
                " FROM traces WHERE id = $1"
            ))
            .bind(id.to_string())
            .fetch_optional(&self.pool)
            .await?;
            let Some(row) = row else { return Ok(None) };
            let mut trace = trace_from_row(&row)?;
            trace.channels = self.channels_of(trace.id).await?;
            Ok(Some(trace))
        })
    }

    fn list_traces(&self, page: Page) -> StoreFuture<'_, Vec<TraceRecord>> {
        Box::pin(async move {
            let rows = sqlx::query(concat!(
                "SELECT ",
                trace_columns!(),
                " FROM traces WHERE ($1::TEXT IS NULL OR id < $1) ORDER BY id DESC LIMIT $2"
            ))
            .bind(page.before.map(|u| u.to_string()))
            .bind(i64::from(page.limit))
            .fetch_all(&self.pool)
            .await?;
            let mut traces = Vec::with_capacity(rows.len());
            for row in &rows {
                let mut trace = trace_from_row(row)?;
                trace.channels = self.channels_of(trace.id).await?;
                traces.push(trace);
            }
            Ok(traces)
        })
    }

    fn delete_trace(&self, id: Uuid) -> StoreFuture<'_, DeleteOutcome> {
        Box::pin(async move {
            let id = id.to_string();
            let mut tx = self.pool.begin().await?;
            // Lock the trace first: a job insert holds it FOR SHARE, so the count below sees
            // every job that can still be created for it.
            let exists: Option<String> =
                sqlx::query_scalar("SELECT id FROM traces WHERE id = $1 FOR UPDATE")
                    .bind(&id)
                    .fetch_optional(&mut *tx)
                    .await?;
            if exists.is_none() {
                return Ok(DeleteOutcome::NotFound);
            }
            let active: i64 = sqlx::query_scalar(
                "SELECT COUNT(*) FROM jobs WHERE trace_id = $1 AND status IN ('queued', 'running')",
            )
            .bind(&id)
            .fetch_one(&mut *tx)
            .await?;
            if active > 0 {
                return Ok(DeleteOutcome::InUse {
                    active_jobs: active as u64,
                });
            }
            sqlx::query("DELETE FROM trace_channels WHERE trace_id = $1")
                .bind(&id)
                .execute(&mut *tx)
                .await?;
            sqlx::query("DELETE FROM traces WHERE id = $1")
                .bind(&id)
                .execute(&mut *tx)
                .await?;
            tx.commit().await?;
            Ok(DeleteOutcome::Deleted)
        })
    }

    fn trace_ids(&self) -> StoreFuture<'_, Vec<Uuid>> {
        Box::pin(async move {
            let rows = sqlx::query("SELECT id FROM traces")
                .fetch_all(&self.pool)
                .await?;
            rows.iter().map(|r| uuid_col(r, "id")).collect()
        })
    }

    fn insert_job<'a>(&'a self, j: &'a JobRecord) -> StoreFuture<'a, bool> {
        Box::pin(async move {
            // The trace check and the insert are one statement, and the trace row stays
            // locked FOR SHARE until it commits, so a concurrent delete waits for it.
            let done = sqlx::query(concat!(
                "WITH t AS (SELECT id FROM traces WHERE id = $20 FOR SHARE) \
                 INSERT INTO jobs (",
                job_columns!(),
                ") SELECT $1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16, \
                 $17, $18, $19 FROM t"
            ))
            .bind(j.id.to_string())
            .bind(j.trace_id.to_string())
            .bind(j.status.as_str())
            .bind(&j.options_json)
            .bind(to_i64(j.samples))
            .bind(j.rate_hz)
            .bind(i64::from(j.attempts))
            .bind(j.created_ms)
            .bind(j.started_ms)
            .bind(j.finished_ms)
            .bind(&j.error_kind)
            .bind(&j.error)
            .bind(&j.corrected_checksum_sha256)
            .bind(&j.trace_name)
            .bind(&j.channel)
            .bind(j.summary.as_ref().map(|m| m.model.as_str()))
            .bind(j.summary.as_ref().and_then(|m| m.variance_ratio))
            .bind(j.summary.as_ref().and_then(|m| m.allan_1s_before_nm))
            .bind(j.summary.as_ref().and_then(|m| m.allan_1s_after_nm))
            .bind(j.trace_id.to_string())
            .execute(&self.pool)
            .await?;
            let inserted = done.rows_affected() == 1;
            if inserted && j.status == JobStatus::Queued {
                self.notify_jobs().await;
            }
            Ok(inserted)
        })
    }

    fn delete_job(&self, id: Uuid) -> StoreFuture<'_, DeleteOutcome> {
        Box::pin(async move {
            let id = id.to_string();
            let mut tx = self.pool.begin().await?;
            let status: Option<String> =
                sqlx::query_scalar("SELECT status FROM jobs WHERE id = $1 FOR UPDATE")
                    .bind(&id)
                    .fetch_optional(&mut *tx)
                    .await?;
            let outcome = match status.as_deref() {
                None => DeleteOutcome::NotFound,
                Some("queued" | "running") => DeleteOutcome::InUse { active_jobs: 1 },
                Some(_) => {
                    sqlx::query("DELETE FROM jobs WHERE id = $1")
                        .bind(&id)
                        .execute(&mut *tx)
                        .await?;
                    sqlx::query("DELETE FROM job_runs WHERE job_id = $1")
                        .bind(&id)
                        .execute(&mut *tx)
                        .await?;
                    DeleteOutcome::Deleted
                }
            };
            tx.commit().await?;
            Ok(outcome)
        })
    }

    fn get_job(&self, id: Uuid) -> StoreFuture<'_, Option<JobRecord>> {
        Box::pin(async move {
            let row = sqlx::query(concat!(
                "SELECT ",
                job_columns!(),
                " FROM jobs WHERE id = $1"
            ))
            .bind(id.to_string())
            .fetch_optional(&self.pool)
            .await?;
            row.as_ref().map(job_from_row).transpose()
        })
    }

    fn get_job_result(&self, id: Uuid) -> StoreFuture<'_, Option<String>> {
        Box::pin(async move {
            let v: Option<Option<String>> =
                sqlx::query_scalar("SELECT result_json FROM jobs WHERE id = $1")
                    .bind(id.to_string())
                    .fetch_optional(&self.pool)
                    .await?;
            Ok(v.flatten())
        })
    }

    fn list_jobs(&self, page: Page, status: Option<JobStatus>) -> StoreFuture<'_, Vec<JobRecord>> {
        Box::pin(async move {
            let rows = sqlx::query(concat!(
                "SELECT ",
                job_columns!(),
                " FROM jobs WHERE ($1::TEXT IS NULL OR id < $1) \
                 AND ($2::TEXT IS NULL OR status = $2) ORDER BY id DESC LIMIT $3"
            ))
            .bind(page.before.map(|u| u.to_string()))
            .bind(status.map(JobStatus::as_str))
            .bind(i64::from(page.limit))
            .fetch_all(&self.pool)
            .await?;
            rows.iter().map(job_from_row).collect()
        })
    }

    fn result_ids(&self) -> StoreFuture<'_, Vec<Uuid>> {
        Box::pin(async move {
            let rows =
                sqlx::query("SELECT id FROM jobs WHERE corrected_checksum_sha256 IS NOT NULL")
                    .fetch_all(&self.pool)
                    .await?;
            rows.iter().map(|r| uuid_col(r, "id")).collect()
        })
    }

    fn claim_job(&self, id: Uuid, now_ms: i64) -> StoreFuture<'_, Option<JobRecord>> {
        Box::pin(async move {
            let mut tx = self.pool.begin().await?;
            let row = sqlx::query(concat!(
                "UPDATE jobs SET status = 'running', started_ms = $1, attempts = attempts + 1 \
                 WHERE id = $2 AND status = 'queued' RETURNING ",
                job_columns!()
            ))
            .bind(now_ms)
            .bind(id.to_string())
            .fetch_optional(&mut *tx)
            .await?;
            let job = row.as_ref().map(job_from_row).transpose()?;
            if let Some(job) = &job {
                log_run(&mut tx, job, None).await?;
            }
            tx.commit().await?;
            Ok(job)
        })
    }

    fn finish_job<'a>(
        &'a self,
        id: Uuid,
        outcome: &'a JobOutcome,
        now_ms: i64,
    ) -> StoreFuture<'a, ()> {
        Box::pin(async move {
            let mut tx = self.pool.begin().await?;
            record_outcome(&mut tx, id, None, outcome, now_ms).await?;
            tx.commit().await?;
            Ok(())
        })
    }

    fn cancel_queued_job(&self, id: Uuid, reason: String, now_ms: i64) -> StoreFuture<'_, bool> {
        Box::pin(async move {
            let done = sqlx::query(
                "UPDATE jobs SET status = 'cancelled', finished_ms = $1, \
                 error_kind = 'cancelled', error = $2 WHERE id = $3 AND status = 'queued'",
            )
            .bind(now_ms)
            .bind(reason)
            .bind(id.to_string())
            .execute(&self.pool)
            .await?;
            Ok(done.rows_affected() == 1)
        })
    }

    fn requeue_job(&self, id: Uuid) -> StoreFuture<'_, ()> {
        Box::pin(async move {
            let mut tx = self.pool.begin().await?;
            close_run(&mut tx, id, "queued", super::now_ms()).await?;
            sqlx::query(
                "UPDATE jobs SET status = 'queued', started_ms = NULL, worker = NULL, \
                 lease_until_ms = NULL WHERE id = $1 AND status = 'running'",
            )
            .bind(id.to_string())
            .execute(&mut *tx)
            .await?;
            tx.commit().await?;
            self.notify_jobs().await;
            Ok(())
        })
    }

    fn recover(&self, max_attempts: u32, now_ms: i64) -> StoreFuture<'_, Recovery> {
        Box::pin(async move {
            let mut tx = self.pool.begin().await?;
            let abandoned = sqlx::query(
                "UPDATE jobs SET status = 'failed', finished_ms = $1, \
                 error_kind = 'interrupted', \
                 error = 'the server stopped while this job ran, ' || attempts || \
                 ' times; not retried again' \
                 WHERE status = 'running' AND attempts >= $2 RETURNING id",
            )
            .bind(now_ms)
            .bind(i64::from(max_attempts))
            .fetch_all(&mut *tx)
            .await?;
            let interrupted = sqlx::query(
                "UPDATE jobs SET status = 'queued', started_ms = NULL, worker = NULL, \
                 lease_until_ms = NULL WHERE status = 'running'",
            )
            .execute(&mut *tx)
            .await?
            .rows_affected();
            let queued = sqlx::query("SELECT id FROM jobs WHERE status = 'queued' ORDER BY id")
                .fetch_all(&mut *tx)
                .await?;
            tx.commit().await?;
            Ok(Recovery {
                requeued: queued
                    .iter()
                    .map(|r| uuid_col(r, "id"))
                    .collect::<StoreResult<_>>()?,
                interrupted,
                abandoned: abandoned
                    .iter()
                    .map(|r| uuid_col(r, "id"))
                    .collect::<StoreResult<_>>()?,
            })
        })
    }

    fn job_counts(&self) -> StoreFuture<'_, Vec<(JobStatus, u64)>> {
        Box::pin(async move {
            let rows = sqlx::query("SELECT status, COUNT(*) AS n FROM jobs GROUP BY status")
                .fetch_all(&self.pool)
                .await?;
            let mut counts: Vec<(JobStatus, u64)> =
                JobStatus::ALL.iter().map(|&s| (s, 0)).collect();
            for row in &rows {
                let status: String = row.try_get("status")?;
                let n = u64_col(row, "n")?;
                if let Some(slot) = counts.iter_mut().find(|(s, _)| s.as_str() == status) {
                    slot.1 = n;
                }
            }
            Ok(counts)
        })
    }

    fn claim_next<'a>(
        &'a self,
        worker: &'a str,
        now_ms: i64,
        lease_ms: i64,
        max_attempts: u32,
    ) -> StoreFuture<'a, Option<JobRecord>> {
        Box::pin(async move {
            let mut tx = self.pool.begin().await?;
            // SKIP LOCKED: a row another claimer has locked is passed over, so concurrent
            // claims neither queue up behind each other nor get the same job.
            let row = sqlx::query(concat!(
                "UPDATE jobs SET status = 'running', started_ms = $1, attempts = attempts + 1, \
                 worker = $2, lease_until_ms = $1 + $3 \
                 WHERE id = (SELECT id FROM jobs WHERE status = 'queued' \
                   OR (status = 'running' AND lease_until_ms < $1 AND attempts < $4) \
                   ORDER BY id LIMIT 1 FOR UPDATE SKIP LOCKED) RETURNING ",
                job_columns!()
            ))
            .bind(now_ms)
            .bind(worker)
            .bind(lease_ms)
            .bind(i64::from(max_attempts))
            .fetch_optional(&mut *tx)
            .await?;
            let job = row.as_ref().map(job_from_row).transpose()?;
            if let Some(job) = &job {
                log_run(&mut tx, job, Some(worker)).await?;
            }
            tx.commit().await?;
            Ok(job)
        })
    }

    fn renew_lease<'a>(
        &'a self,
        id: Uuid,
        worker: &'a str,
        attempt: u32,
        until_ms: i64,
    ) -> StoreFuture<'a, Lease> {
        Box::pin(async move {
            let cancel: Option<bool> = sqlx::query_scalar(
                "UPDATE jobs SET lease_until_ms = $1 WHERE id = $2 AND status = 'running' \
                 AND worker = $3 AND attempts = $4 RETURNING cancel_requested",
            )
            .bind(until_ms)
            .bind(id.to_string())
            .bind(worker)
            .bind(i64::from(attempt))
            .fetch_optional(&self.pool)
            .await?;
            Ok(match cancel {
                Some(cancel) => Lease::Held { cancel },
                None => Lease::Lost,
            })
        })
    }

    fn request_cancel(&self, id: Uuid) -> StoreFuture<'_, bool> {
        Box::pin(async move {
            let done = sqlx::query(
                "UPDATE jobs SET cancel_requested = TRUE WHERE id = $1 AND status = 'running'",
            )
            .bind(id.to_string())
            .execute(&self.pool)
            .await?;
            Ok(done.rows_affected() == 1)
        })
    }

    fn finish_claimed_job<'a>(
        &'a self,
        id: Uuid,
        worker: &'a str,
        attempt: u32,
        outcome: &'a JobOutcome,
        now_ms: i64,
    ) -> StoreFuture<'a, bool> {
        Box::pin(async move {
            let mut tx = self.pool.begin().await?;
            let held =
                record_outcome(&mut tx, id, Some((worker, attempt)), outcome, now_ms).await?;
            tx.commit().await?;
            Ok(held)
        })
    }

    fn release_job<'a>(
        &'a self,
        id: Uuid,
        worker: &'a str,
        attempt: u32,
        now_ms: i64,
    ) -> StoreFuture<'a, ()> {
        Box::pin(async move {
            let mut tx = self.pool.begin().await?;
            let released = sqlx::query(
                "UPDATE jobs SET status = 'queued', started_ms = NULL, worker = NULL, \
                 lease_until_ms = NULL WHERE id = $1 AND status = 'running' AND worker = $2 \
                 AND attempts = $3",
            )
            .bind(id.to_string())
            .bind(worker)
            .bind(i64::from(attempt))
            .execute(&mut *tx)
            .await?;
            let released = released.rows_affected() == 1;
            if released {
                close_run(&mut tx, id, "queued", now_ms).await?;
            }
            tx.commit().await?;
            if released {
                self.notify_jobs().await;
            }
            Ok(())
        })
    }

    fn fail_expired(&self, max_attempts: u32, now_ms: i64) -> StoreFuture<'_, Vec<Uuid>> {
        Box::pin(async move {
            let rows = sqlx::query(
                "UPDATE jobs SET status = 'failed', finished_ms = $1, \
                 error_kind = 'interrupted', \
                 error = 'the replica running this job stopped answering, ' || attempts || \
                 ' times; not retried again', lease_until_ms = NULL \
                 WHERE status = 'running' AND lease_until_ms < $1 AND attempts >= $2 \
                 RETURNING id",
            )
            .bind(now_ms)
            .bind(i64::from(max_attempts))
            .fetch_all(&self.pool)
            .await?;
            rows.iter().map(|r| uuid_col(r, "id")).collect()
        })
    }

    fn job_runs(&self, id: Uuid) -> StoreFuture<'_, Vec<JobRun>> {
        Box::pin(async move {
            let rows = sqlx::query(
                "SELECT attempt, worker, started_ms, finished_ms, outcome FROM job_runs \
                 WHERE job_id = $1 ORDER BY attempt",
            )
            .bind(id.to_string())
            .fetch_all(&self.pool)
            .await?;
            rows.iter()
                .map(|r| {
                    Ok(JobRun {
                        attempt: u32_col(r, "attempt")?,
                        worker: r.try_get("worker")?,
                        started_ms: r.try_get("started_ms")?,
                        finished_ms: r.try_get("finished_ms")?,
                        outcome: r.try_get("outcome")?,
                    })
                })
                .collect()
        })
    }

    fn job_signal(&self) -> Option<Arc<Notify>> {
        Some(self.signal.clone())
    }

    fn ping(&self) -> StoreFuture<'_, ()> {
        Box::pin(async move {
            sqlx::query("SELECT 1").execute(&self.pool).await?;
            Ok(())
        })
    }

    fn close(&self) -> StoreFuture<'_, ()> {
        Box::pin(async move {
            self.listener.abort();
            self.pool.close().await;
            Ok(())
        })
    }
}
