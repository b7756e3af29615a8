//! The default [`Store`]: an embedded SQLite database through sqlx.
//!
//! WAL journal (readers never block the writer), `synchronous=FULL` (a committed row survives
//! a power cut, not only a process crash), foreign keys on, a 5 s busy timeout. The schema is
//! in `migrations/`, embedded in the binary with `include_str!` and applied at open by sqlx's
//! migrator (the same versions, descriptions and checksums `sqlx::migrate!` would record, without
//! building sqlx's proc-macros and a second SQLite for the host).
//! Queries use sqlx's runtime-checked functions, so building needs no database.

use std::borrow::Cow;
use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

use sqlx::Row;
use sqlx::SqlSafeStr;
use sqlx::migrate::{Migration, MigrationType, Migrator};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteRow,
    SqliteSynchronous,
};
use uuid::Uuid;

use super::{
    ChannelRecord, DeleteOutcome, JobOutcome, JobRecord, JobRun, JobStatus, JobSummary, Lease,
    Page, Recovery, Store, StoreError, StoreFuture, StoreResult, TraceRecord,
};

/// The embedded migrations (`migrations/*.sql`): version and description as the file name
/// states them (`<version>_<description>.sql`).
pub(crate) fn migrations() -> Vec<Migration> {
    [
        (
            20260101000000,
            "init",
            include_str!("../../migrations/20260101000000_init.sql"),
        ),
        (
            20260301000000,
            "job summary",
            include_str!("../../migrations/20260301000000_job_summary.sql"),
        ),
        (
            20261201000000,
            "job lease",
            include_str!("../../migrations/20261201000000_job_lease.sql"),
        ),
        (
            20261222000000,
            "trace channels",
            include_str!("../../migrations/20261222000000_trace_channels.sql"),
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

/// SQLite-backed metadata store.
#[derive(Debug, Clone)]
pub struct SqliteStore {
    pool: SqlitePool,
}

impl From<sqlx::Error> for StoreError {
    fn from(e: sqlx::Error) -> Self {
        StoreError::Database(e.to_string())
    }
}

impl From<sqlx::migrate::MigrateError> for StoreError {
    fn from(e: sqlx::migrate::MigrateError) -> Self {
        StoreError::Database(format!("migration failed: {e}"))
    }
}

// Column lists as macros, so that every statement stays a `&'static str` (sqlx refuses
// dynamic SQL strings).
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

impl SqliteStore {
    /// Opens (creating if needed) the database file and applies the migrations.
    pub async fn open(path: &Path) -> StoreResult<SqliteStore> {
        let options = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Full)
            .foreign_keys(true)
            .busy_timeout(Duration::from_secs(5));
        Self::connect(options).await
    }

    /// An in-memory database (for tests).
    pub async fn in_memory() -> StoreResult<SqliteStore> {
        let options = SqliteConnectOptions::from_str("sqlite::memory:")?;
        let pool = SqlitePoolOptions::new()
            .max_connections(1)
            .connect_with(options)
            .await?;
        migrator().run(&pool).await?;
        Ok(SqliteStore { pool })
    }

    async fn connect(options: SqliteConnectOptions) -> StoreResult<SqliteStore> {
        let pool = SqlitePoolOptions::new()
            .max_connections(4)
            .min_connections(1)
            .connect_with(options)
            .await?;
        migrator().run(&pool).await?;
        Ok(SqliteStore { pool })
    }
}

fn uuid_col(row: &SqliteRow, col: &str) -> StoreResult<Uuid> {
    let s: String = row.try_get(col)?;
    Uuid::parse_str(&s).map_err(|e| StoreError::Corrupt(format!("{col} '{s}': {e}")))
}

fn u64_col(row: &SqliteRow, col: &str) -> StoreResult<u64> {
    let v: i64 = row.try_get(col)?;
    u64::try_from(v).map_err(|_| StoreError::Corrupt(format!("{col} is negative: {v}")))
}

fn trace_from_row(row: &SqliteRow) -> StoreResult<TraceRecord> {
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

fn channel_from_row(row: &SqliteRow) -> StoreResult<ChannelRecord> {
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

fn job_from_row(row: &SqliteRow) -> StoreResult<JobRecord> {
    let status: String = row.try_get("status")?;
    let attempts: i64 = row.try_get("attempts")?;
    Ok(JobRecord {
        id: uuid_col(row, "id")?,
        trace_id: uuid_col(row, "trace_id")?,
        status: JobStatus::parse(&status)
            .ok_or_else(|| StoreError::Corrupt(format!("job status '{status}'")))?,
        options_json: row.try_get("options_json")?,
        samples: u64_col(row, "samples")?,
        rate_hz: row.try_get("rate_hz")?,
        attempts: u32::try_from(attempts)
            .map_err(|_| StoreError::Corrupt(format!("attempts {attempts}")))?,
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

/// SQLite stores integers as i64; our counts fit (a trace of 2^63 samples cannot be uploaded).
fn to_i64(v: u64) -> i64 {
    i64::try_from(v).unwrap_or(i64::MAX)
}

type Tx<'c> = sqlx::Transaction<'c, sqlx::Sqlite>;

/// Logs the attempt a claim just started.
async fn log_run(tx: &mut Tx<'_>, job: &JobRecord, worker: Option<&str>) -> StoreResult<()> {
    sqlx::query("INSERT INTO job_runs (job_id, attempt, worker, started_ms) VALUES (?, ?, ?, ?)")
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
        "UPDATE job_runs SET finished_ms = ?1, outcome = ?2 WHERE job_id = ?3 \
         AND attempt = (SELECT attempts FROM jobs WHERE id = ?3) AND finished_ms IS NULL",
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
        "UPDATE jobs SET status = ?1, finished_ms = ?2, error_kind = ?3, error = ?4, \
         result_json = ?5, corrected_checksum_sha256 = ?6, model = ?7, variance_ratio = ?8, \
         allan_1s_before_nm = ?9, allan_1s_after_nm = ?10, lease_until_ms = NULL \
         WHERE id = ?11 AND (?12 IS NULL OR (status = 'running' AND worker = ?12 \
         AND attempts = ?13))",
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

impl SqliteStore {
    /// A trace's channels, in order.
    async fn channels_of(&self, id: Uuid) -> StoreResult<Vec<ChannelRecord>> {
        let rows = sqlx::query(concat!(
            "SELECT ",
            channel_columns!(),
            " FROM trace_channels WHERE trace_id = ? ORDER BY idx"
        ))
        .bind(id.to_string())
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(channel_from_row).collect()
    }
}

impl Store for SqliteStore {
    fn insert_trace<'a>(&'a self, t: &'a TraceRecord) -> StoreFuture<'a, ()> {
        Box::pin(async move {
            // The trace and its channels are one transaction: a reader sees all or none.
            let mut tx = self.pool.begin().await?;
            sqlx::query(concat!(
                "INSERT INTO traces (",
                trace_columns!(),
                ") VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"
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
                    ") VALUES (?, ?, ?, ?, ?, ?, ?, ?)"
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
                " FROM traces WHERE id = ?"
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
                " FROM traces WHERE (?1 IS NULL OR id < ?1) ORDER BY id DESC LIMIT ?2"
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
            // IMMEDIATE: take the write lock before the check. A deferred transaction would
            // read first and then have to upgrade, which SQLite refuses at once (SQLITE_BUSY,
            // no busy timeout) when another connection has written in between.
            let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
            let active: i64 = sqlx::query_scalar(
                "SELECT COUNT(*) FROM jobs WHERE trace_id = ? AND status IN ('queued', 'running')",
            )
            .bind(&id)
            .fetch_one(&mut *tx)
            .await?;
            if active > 0 {
                return Ok(DeleteOutcome::InUse {
                    active_jobs: active as u64,
                });
            }
            sqlx::query("DELETE FROM trace_channels WHERE trace_id = ?")
                .bind(&id)
                .execute(&mut *tx)
                .await?;
            let done = sqlx::query("DELETE FROM traces WHERE id = ?")
                .bind(&id)
                .execute(&mut *tx)
                .await?;
            tx.commit().await?;
            Ok(if done.rows_affected() == 0 {
                DeleteOutcome::NotFound
            } else {
                DeleteOutcome::Deleted
            })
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
            // The trace check and the insert are one statement, so a concurrent delete of the
            // trace cannot slip in between.
            let done = sqlx::query(concat!(
                "INSERT INTO jobs (",
                job_columns!(),
                ") SELECT ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ? \
                 WHERE EXISTS (SELECT 1 FROM traces WHERE id = ?)"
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
            Ok(done.rows_affected() == 1)
        })
    }

    fn delete_job(&self, id: Uuid) -> StoreFuture<'_, DeleteOutcome> {
        Box::pin(async move {
            let id = id.to_string();
            // IMMEDIATE for the same reason as in `delete_trace`: the check and the delete
            // must see the same row, and a deferred read-then-write can fail with SQLITE_BUSY.
            let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
            let status: Option<String> = sqlx::query_scalar("SELECT status FROM jobs WHERE id = ?")
                .bind(&id)
                .fetch_optional(&mut *tx)
                .await?;
            let outcome = match status.as_deref() {
                None => DeleteOutcome::NotFound,
                Some("queued" | "running") => DeleteOutcome::InUse { active_jobs: 1 },
                Some(_) => {
                    sqlx::query("DELETE FROM jobs WHERE id = ?")
                        .bind(&id)
                        .execute(&mut *tx)
                        .await?;
                    sqlx::query("DELETE FROM job_runs WHERE job_id = ?")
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
                " FROM jobs WHERE id = ?"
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
                sqlx::query_scalar("SELECT result_json FROM jobs WHERE id = ?")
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
                " FROM jobs WHERE (?1 IS NULL OR id < ?1) \
                 AND (?2 IS NULL OR status = ?2) ORDER BY id DESC LIMIT ?3"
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
            let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
            let row = sqlx::query(concat!(
                "UPDATE jobs SET status = 'running', started_ms = ?, attempts = attempts + 1 \
                 WHERE id = ? AND status = 'queued' RETURNING ",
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
            let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
            record_outcome(&mut tx, id, None, outcome, now_ms).await?;
            tx.commit().await?;
            Ok(())
        })
    }

    fn cancel_queued_job(&self, id: Uuid, reason: String, now_ms: i64) -> StoreFuture<'_, bool> {
        Box::pin(async move {
            let done = sqlx::query(
                "UPDATE jobs SET status = 'cancelled', finished_ms = ?, error_kind = 'cancelled', \
                 error = ? WHERE id = ? AND status = 'queued'",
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
            let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
            close_run(&mut tx, id, "queued", super::now_ms()).await?;
            sqlx::query(
                "UPDATE jobs SET status = 'queued', started_ms = NULL, worker = NULL, \
                 lease_until_ms = NULL WHERE id = ? AND status = 'running'",
            )
            .bind(id.to_string())
            .execute(&mut *tx)
            .await?;
            tx.commit().await?;
            Ok(())
        })
    }

    fn recover(&self, max_attempts: u32, now_ms: i64) -> StoreFuture<'_, Recovery> {
        Box::pin(async move {
            let mut tx = self.pool.begin().await?;
            let abandoned = sqlx::query(
                "UPDATE jobs SET status = 'failed', finished_ms = ?, error_kind = 'interrupted', \
                 error = 'the server stopped while this job ran, ' || attempts || \
                 ' times; not retried again' \
                 WHERE status = 'running' AND attempts >= ? RETURNING id",
            )
            .bind(now_ms)
            .bind(i64::from(max_attempts))
            .fetch_all(&mut *tx)
            .await?;
            let interrupted = sqlx::query(
                "UPDATE jobs SET status = 'queued', started_ms = NULL WHERE status = 'running'",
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
            // One writer at a time (IMMEDIATE): the pick and the update cannot interleave
            // with another claim.
            let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
            let row = sqlx::query(concat!(
                "UPDATE jobs SET status = 'running', started_ms = ?1, attempts = attempts + 1, \
                 worker = ?2, lease_until_ms = ?1 + ?3 \
                 WHERE id = (SELECT id FROM jobs WHERE status = 'queued' \
                   OR (status = 'running' AND lease_until_ms < ?1 AND attempts < ?4) \
                   ORDER BY id LIMIT 1) RETURNING ",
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
                "UPDATE jobs SET lease_until_ms = ? WHERE id = ? AND status = 'running' \
                 AND worker = ? AND attempts = ? RETURNING cancel_requested",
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
                "UPDATE jobs SET cancel_requested = 1 WHERE id = ? AND status = 'running'",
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
            let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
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
            let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
            let released = sqlx::query(
                "UPDATE jobs SET status = 'queued', started_ms = NULL, worker = NULL, \
                 lease_until_ms = NULL WHERE id = ? AND status = 'running' AND worker = ? \
                 AND attempts = ?",
            )
            .bind(id.to_string())
            .bind(worker)
            .bind(i64::from(attempt))
            .execute(&mut *tx)
            .await?;
            if released.rows_affected() == 1 {
                close_run(&mut tx, id, "queued", now_ms).await?;
            }
            tx.commit().await?;
            Ok(())
        })
    }

    fn fail_expired(&self, max_attempts: u32, now_ms: i64) -> StoreFuture<'_, Vec<Uuid>> {
        Box::pin(async move {
            let rows = sqlx::query(
                "UPDATE jobs SET status = 'failed', finished_ms = ?1, error_kind = 'interrupted', \
                 error = 'the replica running this job stopped answering, ' || attempts || \
                 ' times; not retried again', lease_until_ms = NULL \
                 WHERE status = 'running' AND lease_until_ms < ?1 AND attempts >= ?2 RETURNING id",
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
                 WHERE job_id = ? ORDER BY attempt",
            )
            .bind(id.to_string())
            .fetch_all(&self.pool)
            .await?;
            rows.iter()
                .map(|r| {
                    let attempt: i64 = r.try_get("attempt")?;
                    Ok(JobRun {
                        attempt: u32::try_from(attempt)
                            .map_err(|_| StoreError::Corrupt(format!("attempt {attempt}")))?,
                        worker: r.try_get("worker")?,
                        started_ms: r.try_get("started_ms")?,
                        finished_ms: r.try_get("finished_ms")?,
                        outcome: r.try_get("outcome")?,
                    })
                })
                .collect()
        })
    }

    fn ping(&self) -> StoreFuture<'_, ()> {
        Box::pin(async move {
            sqlx::query("SELECT 1").execute(&self.pool).await?;
            Ok(())
        })
    }

    fn close(&self) -> StoreFuture<'_, ()> {
        Box::pin(async move {
            self.pool.close().await;
            Ok(())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A database of version 1 gets its jobs' names and headlines from its traces and reports
    /// when version 2 is applied.
    #[tokio::test]
    async fn the_summary_migration_fills_in_old_jobs() {
        let options = SqliteConnectOptions::from_str("sqlite::memory:").expect("url");
        let pool = SqlitePoolOptions::new()
            .max_connections(1)
            .connect_with(options)
            .await
            .expect("pool");
        let v1 = Migrator {
            migrations: Cow::Owned(migrations()[..1].to_vec()),
            ..Migrator::DEFAULT
        };
        v1.run(&pool).await.expect("v1");
        let t = Uuid::now_v7();
        sqlx::query(
            "INSERT INTO traces VALUES (?, 'ref.csv', 'csv', 'z_nm', 'nm', NULL, 1000.0, 10, 80, \
             '00', 1)",
        )
        .bind(t.to_string())
        .execute(&pool)
        .await
        .expect("trace");
        let kalman = r#"{"compensation":{"model":{"phi":[0.5,0.1],"theta":[0.2]},
            "reduction_ratio":1.5},"allan":{"at_1s_before_nm":2.0,"at_1s_after_nm":null}}"#;
        let drift = r#"{"drift":{"fit":{"drift":"level","ar_order":1},
            "variance_before_nm2":9.0,"variance_after_nm2":3.0},"allan":{}}"#;
        let ids = [Uuid::now_v7(), Uuid::now_v7(), Uuid::now_v7()];
        for (id, status, report) in [
            (ids[0], "done", Some(kalman)),
            (ids[1], "done", Some(drift)),
            (ids[2], "failed", None),
        ] {
            sqlx::query(
                "INSERT INTO jobs (id, trace_id, status, options_json, samples, rate_hz, \
                 created_ms, result_json) VALUES (?, ?, ?, '{}', 10, 1000.0, 2, ?)",
            )
            .bind(id.to_string())
            .bind(t.to_string())
            .bind(status)
            .bind(report)
            .execute(&pool)
            .await
            .expect("job");
        }
        migrator().run(&pool).await.expect("v2");
        let store = SqliteStore { pool };
        let get = |i: usize| {
            let store = store.clone();
            async move { store.get_job(ids[i]).await.expect("get").expect("row") }
        };
        let k = get(0).await;
        assert_eq!(
            (k.trace_name.as_deref(), k.channel.as_deref()),
            (Some("ref.csv"), Some("z_nm"))
        );
        assert_eq!(
            k.summary,
            Some(JobSummary {
                model: "ARMA(2,1)".into(),
                variance_ratio: Some(1.5),
                allan_1s_before_nm: Some(2.0),
                allan_1s_after_nm: None,
            })
        );
        let d = get(1).await.summary.expect("drift summary");
        assert_eq!(d.model, "drift: level + AR(1)");
        assert_eq!(d.variance_ratio, Some(3.0));
        assert_eq!(get(2).await.summary, None);
    }

    /// A trace stored before version 4 gets its one channel, channel 0, from its own row.
    #[tokio::test]
    async fn the_channel_migration_gives_old_traces_their_channel() {
        let options = SqliteConnectOptions::from_str("sqlite::memory:").expect("url");
        let pool = SqlitePoolOptions::new()
            .max_connections(1)
            .connect_with(options)
            .await
            .expect("pool");
        let v3 = Migrator {
            migrations: Cow::Owned(migrations()[..3].to_vec()),
            ..Migrator::DEFAULT
        };
        v3.run(&pool).await.expect("v3");
        let t = Uuid::now_v7();
        sqlx::query(
            "INSERT INTO traces VALUES (?, 'ref.csv', 'csv', 'z_nm', 'V', 12.5, 1000.0, 10, 80, \
             'ab', 1)",
        )
        .bind(t.to_string())
        .execute(&pool)
        .await
        .expect("trace");
        migrator().run(&pool).await.expect("v4");
        let store = SqliteStore { pool };
        let got = store.get_trace(t).await.expect("get").expect("row");
        assert_eq!(got.channels, vec![got.primary_channel()]);
        assert_eq!(got.channels[0].name.as_deref(), Some("z_nm"));
        assert_eq!(got.channels[0].unit, "V");
        assert_eq!(got.channels[0].checksum_sha256, "ab");
    }
}
