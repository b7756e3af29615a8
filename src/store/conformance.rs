//! The store contract, checked on every [`Store`]: each test runs on SQLite (in memory) and on
//! PostgreSQL (a fresh schema of its own, dropped afterwards).
//!
//! PostgreSQL is found at `DRIFTLAB_TEST_POSTGRES_URL`, or else at the conventional
//! `postgres://postgres@127.0.0.1:5432/test`. When the variable is set and no server answers,
//! the PostgreSQL tests fail saying so; when it is not set they print
//! `not run: no PostgreSQL at <url>` and pass, so a machine without PostgreSQL still runs
//! `cargo test` (CI sets the variable).

use std::sync::Arc;

use uuid::Uuid;

use super::postgres::PgStore;
use super::sqlite::SqliteStore;
use super::{
    ChannelRecord, DeleteOutcome, JobOutcome, JobRecord, JobStatus, JobSummary, Lease, Page, Store,
    TraceRecord,
};

/// The variable that makes a missing PostgreSQL a failure.
pub const POSTGRES_URL_VAR: &str = "DRIFTLAB_TEST_POSTGRES_URL";
const DEFAULT_POSTGRES_URL: &str = "postgres://postgres@127.0.0.1:5432/test";

/// A schema of its own in the test database, and a store on it.
struct PgSchema {
    admin: sqlx::PgPool,
    name: String,
    store: Arc<PgStore>,
}

impl PgSchema {
    async fn drop_schema(self) {
        self.store.close().await.expect("close");
        sqlx::query(sqlx::AssertSqlSafe(format!(
            "DROP SCHEMA {} CASCADE",
            self.name
        )))
        .execute(&self.admin)
        .await
        .expect("drop the test schema");
    }
}

/// A PostgreSQL store in a fresh schema, or `None` (with the "not run" line) when no server
/// answers and the variable is not set.
async fn pg_schema() -> Option<PgSchema> {
    let (url, required) = match std::env::var(POSTGRES_URL_VAR) {
        Ok(u) if !u.trim().is_empty() => (u.trim().to_string(), true),
        _ => (DEFAULT_POSTGRES_URL.to_string(), false),
    };
    let admin = match sqlx::postgres::PgPoolOptions::new()
        .max_connections(1)
        .acquire_timeout(std::time::Duration::from_secs(5))
        .connect(&url)
        .await
    {
        Ok(p) => p,
        Err(e) if required => {
            panic!("{POSTGRES_URL_VAR}={url} is set but no PostgreSQL answers there: {e}")
        }
        Err(_) => {
            eprintln!("not run: no PostgreSQL at {url} (set {POSTGRES_URL_VAR} to require it)");
            return None;
        }
    };
    let name = format!("driftlab_test_{}", Uuid::now_v7().simple());
    sqlx::query(sqlx::AssertSqlSafe(format!("CREATE SCHEMA {name}")))
        .execute(&admin)
        .await
        .expect("create a test schema");
    let sep = if url.contains('?') { '&' } else { '?' };
    let store = PgStore::connect(&format!("{url}{sep}options[search_path]={name}"), 8)
        .await
        .expect("PostgreSQL store on the test schema");
    Some(PgSchema {
        admin,
        name,
        store: Arc::new(store),
    })
}

/// Defines `<name>_sqlite` and `<name>_postgres` running `async fn name(Arc<dyn Store>)`.
macro_rules! on_every_store {
    ($($name:ident),* $(,)?) => {
        mod sqlite_store {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $name() {
                    let store = super::SqliteStore::in_memory().await.expect("sqlite");
                    super::$name(std::sync::Arc::new(store)).await;
                }
            )*
        }
        mod postgres_store {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $name() {
                    let Some(pg) = super::pg_schema().await else { return };
                    super::$name(pg.store.clone()).await;
                    pg.drop_schema().await;
                }
            )*
        }
    };
}

on_every_store!(
    life_cycle,
    trace_channels,
    recovery_fails_a_job_interrupted_too_often,
    lease_claim_renew_and_takeover,
    cancel_request_reaches_the_heartbeat,
    concurrent_claims_take_each_job_once,
);

fn trace(id: Uuid) -> TraceRecord {
    TraceRecord {
        id,
        name: Some("a.csv".into()),
        format: "csv".into(),
        column: Some("z_nm".into()),
        unit: "nm".into(),
        scale_nm_per_v: Some(12.5),
        rate_hz: 100_000.0,
        samples: 10,
        bytes: 80,
        checksum_sha256: "00".into(),
        created_ms: 1,
        channels: vec![ChannelRecord {
            idx: 0,
            name: Some("z_nm".into()),
            unit: "nm".into(),
            scale_nm_per_v: Some(12.5),
            samples: 10,
            bytes: 80,
            checksum_sha256: "00".into(),
        }],
    }
}

/// A trace of three channels: x (its primary), a volt sum and an unnamed one.
fn multi_channel_trace(id: Uuid) -> TraceRecord {
    let mut t = trace(id);
    t.format = "tdms".into();
    t.column = Some("QPD/x".into());
    t.scale_nm_per_v = None;
    t.channels = vec![t.primary_channel()];
    t.channels.push(ChannelRecord {
        idx: 1,
        name: Some("QPD/sum".into()),
        unit: "V".into(),
        scale_nm_per_v: Some(250.0),
        samples: 10,
        bytes: 80,
        checksum_sha256: "11".into(),
    });
    t.channels.push(ChannelRecord {
        idx: 2,
        name: None,
        unit: "um".into(),
        scale_nm_per_v: None,
        samples: 10,
        bytes: 80,
        checksum_sha256: "22".into(),
    });
    t
}

/// A trace's channels come back in order with every field, in a get and in a list, and go
/// with the trace when it is deleted (a later trace of the same id has only its own).
async fn trace_channels(store: Arc<dyn Store>) {
    let t = Uuid::now_v7();
    let record = multi_channel_trace(t);
    store.insert_trace(&record).await.expect("trace");
    let got = store.get_trace(t).await.expect("get").expect("stored");
    assert_eq!(got, record);
    assert_eq!(got.channels[0], record.primary_channel());
    let page = Page {
        limit: 10,
        before: None,
    };
    let listed = store.list_traces(page).await.expect("list");
    assert_eq!(listed, vec![record.clone()]);
    assert_eq!(
        store.delete_trace(t).await.expect("del"),
        DeleteOutcome::Deleted
    );
    assert_eq!(store.get_trace(t).await.expect("get"), None);
    store.insert_trace(&trace(t)).await.expect("again");
    assert_eq!(
        store
            .get_trace(t)
            .await
            .expect("get")
            .map(|r| r.channels.len()),
        Some(1)
    );
}

fn job(id: Uuid, trace_id: Uuid) -> JobRecord {
    JobRecord {
        id,
        trace_id,
        status: JobStatus::Queued,
        options_json: "{}".into(),
        samples: 10,
        rate_hz: 100_000.0,
        attempts: 0,
        created_ms: 2,
        started_ms: None,
        finished_ms: None,
        error_kind: None,
        error: None,
        corrected_checksum_sha256: None,
        trace_name: Some("a.csv".into()),
        channel: Some("z_nm".into()),
        summary: None,
    }
}

fn done() -> JobOutcome {
    JobOutcome::Done {
        result_json: "{\"x\":1}".into(),
        summary: JobSummary {
            model: "ARMA(2,1)".into(),
            variance_ratio: Some(1.25),
            allan_1s_before_nm: Some(0.5),
            allan_1s_after_nm: None,
        },
        corrected_checksum_sha256: "ab".into(),
    }
}

/// Rows in and out, paging, deletion rules, the single-process claim, recovery, counts.
async fn life_cycle(store: Arc<dyn Store>) {
    let t = Uuid::now_v7();
    assert!(
        !store
            .insert_job(&job(Uuid::now_v7(), t))
            .await
            .expect("insert"),
        "a job for an unknown trace must be refused"
    );
    store.insert_trace(&trace(t)).await.expect("trace");
    assert_eq!(store.get_trace(t).await.expect("get"), Some(trace(t)));
    let t2 = Uuid::now_v7();
    store.insert_trace(&trace(t2)).await.expect("trace 2");
    let first = Page {
        limit: 1,
        before: None,
    };
    let listed = store.list_traces(first).await.expect("list");
    assert_eq!(listed.iter().map(|r| r.id).collect::<Vec<_>>(), vec![t2]);
    let rest = Page {
        limit: 10,
        before: Some(t2),
    };
    let listed = store.list_traces(rest).await.expect("list");
    assert_eq!(listed.iter().map(|r| r.id).collect::<Vec<_>>(), vec![t]);
    let mut ids = store.trace_ids().await.expect("ids");
    ids.sort();
    assert_eq!(ids, vec![t, t2]);

    let (a, b) = (Uuid::now_v7(), Uuid::now_v7());
    assert!(store.insert_job(&job(a, t)).await.expect("a"));
    assert!(store.insert_job(&job(b, t)).await.expect("b"));
    assert_eq!(
        store.delete_trace(t).await.expect("del"),
        DeleteOutcome::InUse { active_jobs: 2 }
    );
    assert_eq!(
        store.delete_job(a).await.expect("del job"),
        DeleteOutcome::InUse { active_jobs: 1 }
    );
    let claimed = store.claim_job(a, 5).await.expect("claim").expect("queued");
    assert_eq!((claimed.status, claimed.attempts), (JobStatus::Running, 1));
    assert!(store.claim_job(a, 6).await.expect("again").is_none());
    // A crash now: `a` is running, `b` queued. Both come back, oldest first.
    let rec = store.recover(3, 7).await.expect("recover");
    assert_eq!(rec.requeued, vec![a, b]);
    assert_eq!(rec.interrupted, 1);
    assert!(
        store
            .cancel_queued_job(b, "asked".into(), 8)
            .await
            .expect("cancel")
    );
    assert!(
        !store
            .cancel_queued_job(b, "again".into(), 8)
            .await
            .expect("cancel again")
    );
    store.claim_job(a, 9).await.expect("claim").expect("queued");
    store.finish_job(a, &done(), 10).await.expect("finish");
    let got = store.get_job(a).await.expect("get").expect("row");
    let JobOutcome::Done { summary, .. } = done() else {
        unreachable!()
    };
    assert_eq!(got.status, JobStatus::Done);
    assert_eq!((got.attempts, got.finished_ms), (2, Some(10)));
    assert_eq!(got.summary, Some(summary));
    assert_eq!(got.corrected_checksum_sha256.as_deref(), Some("ab"));
    assert_eq!(
        (got.trace_name.as_deref(), got.channel.as_deref()),
        (Some("a.csv"), Some("z_nm"))
    );
    assert_eq!(
        store.get_job_result(a).await.expect("r").as_deref(),
        Some("{\"x\":1}")
    );
    assert_eq!(store.result_ids().await.expect("results"), vec![a]);
    // The attempt log: the first attempt was cut off by the "crash", the second finished.
    let runs = store.job_runs(a).await.expect("runs");
    assert_eq!(runs.len(), 2, "{runs:?}");
    assert_eq!((runs[0].attempt, runs[0].outcome.as_deref()), (1, None));
    assert_eq!(
        (
            runs[1].attempt,
            runs[1].outcome.as_deref(),
            runs[1].finished_ms
        ),
        (2, Some("done"), Some(10))
    );
    let cancelled = store.get_job(b).await.expect("get").expect("row");
    assert_eq!(
        (cancelled.status, cancelled.error.as_deref()),
        (JobStatus::Cancelled, Some("asked"))
    );
    let page = Page {
        limit: 10,
        before: None,
    };
    let done_only = store
        .list_jobs(page, Some(JobStatus::Done))
        .await
        .expect("list");
    assert_eq!(done_only.iter().map(|j| j.id).collect::<Vec<_>>(), vec![a]);
    let all = store.list_jobs(page, None).await.expect("list");
    assert_eq!(all.iter().map(|j| j.id).collect::<Vec<_>>(), vec![b, a]);
    let newest = Page {
        limit: 1,
        before: None,
    };
    let listed = store.list_jobs(newest, None).await.expect("list");
    assert_eq!(listed.iter().map(|j| j.id).collect::<Vec<_>>(), vec![b]);
    let older = Page {
        limit: 10,
        before: Some(b),
    };
    let listed = store.list_jobs(older, None).await.expect("list");
    assert_eq!(listed.iter().map(|j| j.id).collect::<Vec<_>>(), vec![a]);
    let counts = store.job_counts().await.expect("counts");
    assert!(counts.contains(&(JobStatus::Done, 1)), "{counts:?}");
    assert!(counts.contains(&(JobStatus::Cancelled, 1)), "{counts:?}");
    assert!(counts.contains(&(JobStatus::Queued, 0)), "{counts:?}");
    assert_eq!(
        store.delete_job(b).await.expect("del job"),
        DeleteOutcome::Deleted
    );
    assert_eq!(store.get_job(b).await.expect("get"), None);
    assert_eq!(
        store.delete_trace(t).await.expect("del"),
        DeleteOutcome::Deleted
    );
    assert_eq!(
        store.delete_trace(t).await.expect("del"),
        DeleteOutcome::NotFound
    );
    store.ping().await.expect("ping");
}

async fn recovery_fails_a_job_interrupted_too_often(store: Arc<dyn Store>) {
    let t = Uuid::now_v7();
    store.insert_trace(&trace(t)).await.expect("trace");
    let a = Uuid::now_v7();
    store.insert_job(&job(a, t)).await.expect("a");
    for now in 0..3 {
        store
            .claim_job(a, now)
            .await
            .expect("claim")
            .expect("queued");
        store.recover(3, now).await.expect("recover");
    }
    let j = store.get_job(a).await.expect("get").expect("row");
    assert_eq!(j.status, JobStatus::Failed);
    assert_eq!(j.error_kind.as_deref(), Some("interrupted"));
    assert!(
        j.error.as_deref().unwrap_or("").contains("3 times"),
        "{j:?}"
    );
}

/// The shared queue: a claim takes the oldest queued job under a lease; the holder renews it;
/// once it has run out another worker takes the job over and the first one can neither renew
/// nor record it; after `max_attempts` dead holders the job is failed.
async fn lease_claim_renew_and_takeover(store: Arc<dyn Store>) {
    let t = Uuid::now_v7();
    store.insert_trace(&trace(t)).await.expect("trace");
    let (a, b) = (Uuid::now_v7(), Uuid::now_v7());
    store.insert_job(&job(a, t)).await.expect("a");
    store.insert_job(&job(b, t)).await.expect("b");
    let lease = 1_000;
    let first = store
        .claim_next("r1", 100, lease, 3)
        .await
        .expect("claim")
        .expect("a job");
    assert_eq!((first.id, first.attempts), (a, 1), "oldest first");
    let second = store
        .claim_next("r2", 100, lease, 3)
        .await
        .expect("claim")
        .expect("a job");
    assert_eq!(second.id, b);
    // Nothing claimable: both leases run until 1100.
    assert!(
        store
            .claim_next("r3", 1_099, lease, 3)
            .await
            .expect("claim")
            .is_none()
    );
    assert_eq!(
        store.renew_lease(a, "r1", 1, 2_000).await.expect("renew"),
        Lease::Held { cancel: false }
    );
    // r2 dies; its lease on b ends at 1100 and r3 takes b over at 1101.
    let taken = store
        .claim_next("r3", 1_101, lease, 3)
        .await
        .expect("claim")
        .expect("b again");
    assert_eq!((taken.id, taken.attempts), (b, 2));
    assert_eq!(
        store.renew_lease(b, "r2", 1, 5_000).await.expect("renew"),
        Lease::Lost
    );
    assert!(
        !store
            .finish_claimed_job(b, "r2", 1, &done(), 1_200)
            .await
            .expect("finish"),
        "a worker whose lease was taken over cannot record the job"
    );
    assert!(
        store
            .finish_claimed_job(b, "r3", 2, &done(), 1_300)
            .await
            .expect("finish")
    );
    let runs = store.job_runs(b).await.expect("runs");
    let summary: Vec<_> = runs
        .iter()
        .map(|r| (r.attempt, r.worker.as_deref(), r.outcome.as_deref()))
        .collect();
    assert_eq!(
        summary,
        vec![(1, Some("r2"), None), (2, Some("r3"), Some("done"))]
    );
    // a: handed back at a shutdown, claimed again, then its holders die three times.
    store.release_job(a, "r1", 1, 1_500).await.expect("release");
    let again = store.get_job(a).await.expect("get").expect("row");
    assert_eq!(again.status, JobStatus::Queued);
    let mut now = 2_000;
    for attempt in 2..=3 {
        let j = store
            .claim_next("r4", now, lease, 3)
            .await
            .expect("claim")
            .expect("a again");
        assert_eq!((j.id, j.attempts), (a, attempt));
        now += lease + 1;
    }
    assert!(
        store
            .claim_next("r5", now, lease, 3)
            .await
            .expect("claim")
            .is_none(),
        "a job started max_attempts times is not claimed again"
    );
    assert_eq!(store.fail_expired(3, now).await.expect("fail"), vec![a]);
    let failed = store.get_job(a).await.expect("get").expect("row");
    assert_eq!(
        (failed.status, failed.error_kind.as_deref()),
        (JobStatus::Failed, Some("interrupted"))
    );
    let runs = store.job_runs(a).await.expect("runs");
    assert_eq!(runs[0].outcome.as_deref(), Some("queued"), "{runs:?}");
    assert_eq!(runs.len(), 3, "{runs:?}");
}

async fn cancel_request_reaches_the_heartbeat(store: Arc<dyn Store>) {
    let t = Uuid::now_v7();
    store.insert_trace(&trace(t)).await.expect("trace");
    let a = Uuid::now_v7();
    store.insert_job(&job(a, t)).await.expect("a");
    assert!(
        !store.request_cancel(a).await.expect("request"),
        "a queued job is cancelled directly, not by request"
    );
    store
        .claim_next("r1", 0, 1_000, 3)
        .await
        .expect("claim")
        .expect("a");
    assert!(store.request_cancel(a).await.expect("request"));
    assert_eq!(
        store.renew_lease(a, "r1", 1, 500).await.expect("renew"),
        Lease::Held { cancel: true }
    );
    // r1 dies before it acts on the request: the replica that takes over sees it.
    let taken = store.claim_next("r2", 501, 1_000, 3).await.expect("claim");
    assert_eq!(taken.map(|j| (j.id, j.attempts)), Some((a, 2)));
    assert_eq!(
        store.renew_lease(a, "r2", 2, 1_000).await.expect("renew"),
        Lease::Held { cancel: true }
    );
    let outcome = JobOutcome::Cancelled {
        reason: "cancelled on request while running".into(),
    };
    assert!(
        store
            .finish_claimed_job(a, "r2", 2, &outcome, 600)
            .await
            .expect("finish")
    );
    let j = store.get_job(a).await.expect("get").expect("row");
    assert_eq!(
        (j.status, j.error_kind.as_deref()),
        (JobStatus::Cancelled, Some("cancelled"))
    );
    assert!(!store.request_cancel(a).await.expect("request"));
}

/// 40 jobs, 8 claimers racing on their own connections: every job is claimed exactly once.
async fn concurrent_claims_take_each_job_once(store: Arc<dyn Store>) {
    let t = Uuid::now_v7();
    store.insert_trace(&trace(t)).await.expect("trace");
    let mut ids: Vec<Uuid> = (0..40).map(|_| Uuid::now_v7()).collect();
    for &id in &ids {
        assert!(store.insert_job(&job(id, t)).await.expect("insert"));
    }
    let claimers: Vec<_> = (0..8)
        .map(|w| {
            let store = store.clone();
            tokio::spawn(async move {
                let name = format!("w{w}");
                let mut got = Vec::new();
                while let Some(j) = store.claim_next(&name, 10, 60_000, 3).await.expect("claim") {
                    got.push(j.id);
                }
                got
            })
        })
        .collect();
    let mut claimed = Vec::new();
    for c in claimers {
        claimed.extend(c.await.expect("claimer"));
    }
    claimed.sort();
    ids.sort();
    assert_eq!(claimed, ids, "each job claimed once");
    for id in ids {
        let runs = store.job_runs(id).await.expect("runs");
        assert_eq!(runs.len(), 1, "{id}: {runs:?}");
    }
}

/// Both dialects list the same migrations: versions and descriptions, in order.
#[test]
fn both_dialects_have_the_same_migrations() {
    let names = |ms: Vec<sqlx::migrate::Migration>| -> Vec<(i64, String)> {
        ms.into_iter()
            .map(|m| (m.version, m.description.to_string()))
            .collect()
    };
    let sqlite = names(super::sqlite::migrations());
    assert_eq!(sqlite, names(super::postgres::migrations()));
    // And the files on disk are the embedded ones, in both directories.
    let on_disk = |dir: &str| -> Vec<(i64, String)> {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(dir);
        let mut files: Vec<(i64, String)> = std::fs::read_dir(&root)
            .expect("migrations dir")
            .filter_map(|e| {
                let name = e.ok()?.file_name().into_string().ok()?;
                let stem = name.strip_suffix(".sql")?;
                let (version, description) = stem.split_once('_')?;
                Some((version.parse().ok()?, description.replace('_', " ")))
            })
            .collect();
        files.sort();
        files
    };
    assert_eq!(on_disk("migrations"), sqlite);
    assert_eq!(on_disk("migrations/postgres"), sqlite);
}
