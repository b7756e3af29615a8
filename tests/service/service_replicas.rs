//! Several `driftlab serve` processes on one PostgreSQL database and one shared sample
//! directory: what one replica accepts the others see; a job runs on whichever replica claims
//! it; a replica killed with SIGKILL mid-job loses it to another once its lease has run out;
//! a cancel sent to one replica stops the job another runs; and 50 concurrent jobs on 4
//! replicas each run exactly once, as read from the database's own attempt log (`job_runs`).
//!
//! Each test works in a fresh schema of the test database (dropped afterwards). PostgreSQL is
//! found at `DRIFTLAB_TEST_POSTGRES_URL`, or else at `postgres://postgres@127.0.0.1:5432/test`;
//! with the variable set a missing server fails the tests, without it they print
//! `not run: no PostgreSQL at <url>`.

use crate::service_support as support;

use std::collections::BTreeSet;
use std::path::Path;
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use sqlx::Row;
use support::*;

/// The lease where a dead replica's job is to be taken over within the test.
const TAKEOVER_LEASE_S: &str = "3";

/// A replica on `dir` and `schema` with `lease_s`: short where a takeover is awaited, long
/// enough elsewhere that a heartbeat delayed by a loaded machine does not lose it.
fn replica(dir: &Path, schema: &TestSchema, workers: &str, lease_s: &str) -> Spawned {
    let url = schema.url();
    Spawned::start(
        dir,
        &[
            "--database-url",
            &url,
            "--workers",
            workers,
            "--job-lease-s",
            lease_s,
            "--job-poll-s",
            "0.2",
            "--shutdown-grace-s",
            "1",
        ],
    )
}

struct Uploaded {
    id: String,
    sha256: String,
}

async fn upload(c: &reqwest::Client, base: &str, samples: &[f64], name: &str) -> Uploaded {
    let bytes = f64_bytes(samples);
    let sha256 = sha256_hex(&bytes);
    let r = c
        .post(format!("{base}/v1/traces?rate_hz=100000&name={name}"))
        .header("content-type", "application/octet-stream")
        .body(bytes)
        .send()
        .await
        .expect("upload");
    assert_eq!(r.status(), 201, "upload to {base}");
    let info: Value = r.json().await.expect("json");
    assert_eq!(info["checksum_sha256"], &*sha256);
    Uploaded {
        id: info["id"].as_str().expect("id").to_string(),
        sha256,
    }
}

async fn submit(c: &reqwest::Client, base: &str, trace: &str) -> String {
    let r = c
        .post(format!("{base}/v1/jobs"))
        .json(&json!({ "trace_id": trace }))
        .send()
        .await
        .expect("submit");
    assert_eq!(r.status(), 202, "submit to {base}: {:?}", r.text().await);
    let job: Value = r.json().await.expect("json");
    job["id"].as_str().expect("id").to_string()
}

/// The ids a list route returns (one page of up to 200).
async fn listed(c: &reqwest::Client, base: &str, path: &str) -> BTreeSet<String> {
    let page: Value = c
        .get(format!("{base}{path}?limit=200"))
        .send()
        .await
        .expect("list")
        .json()
        .await
        .expect("json");
    page["items"]
        .as_array()
        .expect("items")
        .iter()
        .map(|i| i["id"].as_str().expect("id").to_string())
        .collect()
}

/// Every trace is there through `base`, with the checksum of the bytes sent, and its samples
/// read back (checksum verified by the server) equal to them.
async fn check_traces(c: &reqwest::Client, base: &str, traces: &[Uploaded]) {
    for t in traces {
        let r = c
            .get(format!("{base}/v1/traces/{}/samples?format=f64", t.id))
            .send()
            .await
            .expect("samples");
        assert_eq!(r.status(), 200, "trace {} through {base}", t.id);
        let bytes = r.bytes().await.expect("bytes");
        assert_eq!(sha256_hex(&bytes), t.sha256, "samples of {}", t.id);
    }
}

/// The job's row: status and the worker that holds (or last held) it.
async fn job_row(pool: &sqlx::PgPool, id: &str) -> (String, Option<String>) {
    let row = sqlx::query("SELECT status, worker FROM jobs WHERE id = $1")
        .bind(id)
        .fetch_one(pool)
        .await
        .expect("job row");
    (row.get("status"), row.get("worker"))
}

/// Waits until the job runs and returns the pid in its worker's name (`host/pid/random`).
async fn running_on(pool: &sqlx::PgPool, id: &str) -> Option<u32> {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(60) {
        match job_row(pool, id).await {
            (status, Some(worker)) if status == "running" => {
                return worker.split('/').nth(1).and_then(|p| p.parse().ok());
            }
            (status, _) if status != "queued" => return None,
            _ => tokio::time::sleep(Duration::from_millis(5)).await,
        }
    }
    panic!("job {id} did not start within 60 s");
}

/// `(attempt, worker, outcome)` of every logged attempt of a job.
async fn runs(pool: &sqlx::PgPool, id: &str) -> Vec<(i64, Option<String>, Option<String>)> {
    sqlx::query("SELECT attempt, worker, outcome FROM job_runs WHERE job_id = $1 ORDER BY attempt")
        .bind(id)
        .fetch_all(pool)
        .await
        .expect("runs")
        .iter()
        .map(|r| (r.get("attempt"), r.get("worker"), r.get("outcome")))
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_replicas_share_everything_and_survive_a_sigkill() {
    let Some(schema) = TestSchema::create().await else {
        return;
    };
    let dir = temp_dir("replicas");
    let c = client();
    let mut replicas = vec![
        replica(&dir, &schema, "1", TAKEOVER_LEASE_S),
        replica(&dir, &schema, "1", TAKEOVER_LEASE_S),
    ];
    let (a, b) = (replicas[0].base.clone(), replicas[1].base.clone());

    // Uploads through one, jobs through the other; both list the same.
    let mut traces = Vec::new();
    for i in 0..3 {
        traces.push(upload(&c, &a, &ar1(20_000, 300 + i), &format!("r{i}.f64")).await);
    }
    let mut jobs = Vec::new();
    for t in &traces {
        jobs.push(submit(&c, &b, &t.id).await);
    }
    for id in &jobs {
        let job = wait_job(&c, &a, id, Duration::from_secs(120)).await;
        assert_eq!(job["status"], "done", "{job}");
        let r = c
            .get(format!("{b}/v1/jobs/{id}/corrected?format=f64"))
            .send()
            .await
            .expect("corrected");
        assert_eq!(
            r.status(),
            200,
            "compensated trace of {id} through the other replica"
        );
    }
    for path in ["/v1/traces", "/v1/jobs"] {
        let (on_a, on_b) = (listed(&c, &a, path).await, listed(&c, &b, path).await);
        assert_eq!(on_a, on_b, "{path} differs between the replicas");
    }
    check_traces(&c, &b, &traces).await;

    // A cancel sent to one replica stops the job the other runs (its heartbeat reads it).
    // Long enough that its run spans several heartbeats (a third of the lease) on any host.
    let long = upload(&c, &a, &ar1(20_000_000, 7), "long.f64").await;
    let cancelled = submit(&c, &a, &long.id).await;
    if let Some(pid) = running_on(&schema.pool, &cancelled).await {
        let other = replicas
            .iter()
            .find(|r| r.child.id() != pid)
            .expect("the other replica");
        let r = c
            .delete(format!("{}/v1/jobs/{cancelled}", other.base))
            .send()
            .await
            .expect("cancel");
        assert!(
            r.status() == 202 || r.status() == 409,
            "cancel: {}",
            r.status()
        );
        let job = wait_job(&c, &other.base, &cancelled, Duration::from_secs(60)).await;
        // 409: it finished before the request; otherwise it must end cancelled.
        if r.status() == 202 {
            assert_eq!(job["status"], "cancelled", "{job}");
        }
    }
    jobs.push(cancelled);

    // SIGKILL of the replica running a job: the other takes it over after the lease.
    let mut taken_over = None;
    for _ in 0..5 {
        let id = submit(&c, &b, &long.id).await;
        jobs.push(id.clone());
        let Some(pid) = running_on(&schema.pool, &id).await else {
            continue;
        };
        let victim = replicas
            .iter()
            .position(|r| r.child.id() == pid)
            .expect("a replica of ours runs it");
        replicas[victim].child.kill().expect("SIGKILL");
        replicas[victim].child.wait().expect("reaped");
        if job_row(&schema.pool, &id).await.0 == "running" {
            replicas.remove(victim);
            taken_over = Some((id, pid));
            break;
        }
        // It had finished just before the kill: start that replica again and retry.
        replicas[victim] = replica(&dir, &schema, "1", TAKEOVER_LEASE_S);
    }
    let (id, dead_pid) = taken_over.expect("no kill landed while a job ran");
    let survivor = replicas[0].base.clone();
    let job = wait_job(&c, &survivor, &id, Duration::from_secs(120)).await;
    assert_eq!(job["status"], "done", "{job}");
    let log = runs(&schema.pool, &id).await;
    assert_eq!(log.len(), 2, "{log:?}");
    let dead = format!("/{dead_pid}/");
    assert!(
        log[0].1.as_deref().is_some_and(|w| w.contains(&dead)) && log[0].2.is_none(),
        "first attempt on the killed replica, never recorded: {log:?}"
    );
    assert!(
        log[1].1.as_deref().is_some_and(|w| !w.contains(&dead))
            && log[1].2.as_deref() == Some("done"),
        "second attempt done by the survivor: {log:?}"
    );

    // Nothing acknowledged is lost: every trace and every job, through the survivor.
    traces.push(long);
    check_traces(&c, &survivor, &traces).await;
    let listed_jobs = listed(&c, &survivor, "/v1/jobs").await;
    for id in &jobs {
        assert!(listed_jobs.contains(id), "job {id} lost");
        let job = wait_job(&c, &survivor, id, Duration::from_secs(120)).await;
        assert!(
            job["status"] == "done" || job["status"] == "cancelled",
            "{job}"
        );
    }
    drop(replicas);
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn four_replicas_run_fifty_concurrent_jobs_exactly_once() {
    let Some(schema) = TestSchema::create().await else {
        return;
    };
    let dir = temp_dir("replicas4");
    let c = client();
    let replicas: Vec<Spawned> = (0..4).map(|_| replica(&dir, &schema, "1", "20")).collect();
    let trace = upload(&c, &replicas[0].base, &ar1(20_000, 11), "many.f64").await;
    let submissions = (0..50).map(|i| {
        let (c, base, trace) = (c.clone(), replicas[i % 4].base.clone(), trace.id.clone());
        async move { submit(&c, &base, &trace).await }
    });
    let jobs: Vec<String> = futures_util::future::join_all(submissions).await;
    assert_eq!(jobs.iter().collect::<BTreeSet<_>>().len(), 50);
    for (i, id) in jobs.iter().enumerate() {
        let job = wait_job(
            &c,
            &replicas[(i + 1) % 4].base,
            id,
            Duration::from_secs(300),
        )
        .await;
        assert_eq!(job["status"], "done", "{job}");
    }
    // From the database: 50 rows, each claimed once (attempts = 1) and logged once, done.
    let rows = sqlx::query(
        "SELECT j.id, j.status, j.attempts, COUNT(r.attempt) AS runs, \
         MIN(r.outcome) AS outcome, MIN(r.worker) AS worker \
         FROM jobs j LEFT JOIN job_runs r ON r.job_id = j.id GROUP BY j.id, j.status, j.attempts",
    )
    .fetch_all(&schema.pool)
    .await
    .expect("rows");
    assert_eq!(rows.len(), 50);
    let mut workers = BTreeSet::new();
    for r in &rows {
        let (id, status): (String, String) = (r.get("id"), r.get("status"));
        let (attempts, run_count): (i64, i64) = (r.get("attempts"), r.get("runs"));
        let outcome: Option<String> = r.get("outcome");
        assert_eq!(
            (status.as_str(), attempts, run_count, outcome.as_deref()),
            ("done", 1, 1, Some("done")),
            "job {id}"
        );
        workers.insert(r.get::<Option<String>, _>("worker"));
    }
    eprintln!("50 jobs ran once each, on {} replicas", workers.len());
    drop(replicas);
    let _ = std::fs::remove_dir_all(&dir);
}
