//! Durability with the real binary: upload traces and submit jobs, kill the process with
//! SIGKILL while a job runs, start it again on the same data directory. Every acknowledged
//! trace must be there with its checksum intact (checked against SHA-256 of the bytes we
//! sent), and every acknowledged job must end done, or failed with a stated reason: none
//! lost, none stuck. Also: SIGTERM stops cleanly (exit 0) and nothing is lost either.

use crate::service_support as support;

use std::time::{Duration, Instant};

use serde_json::{Value, json};
use support::*;

struct Uploaded {
    id: String,
    sha256: String,
    bytes: usize,
}

async fn upload_and_submit(
    c: &reqwest::Client,
    base: &str,
    traces: usize,
    samples: usize,
    jobs_per_trace: usize,
) -> (Vec<Uploaded>, Vec<String>) {
    let mut uploaded = Vec::new();
    let mut jobs = Vec::new();
    for i in 0..traces {
        let bytes = f64_bytes(&ar1(samples, 100 + i as u64));
        let sha256 = sha256_hex(&bytes);
        let len = bytes.len();
        let r = c
            .post(format!("{base}/v1/traces?rate_hz=100000&name=d{i}.f64"))
            .header("content-type", "application/octet-stream")
            .body(bytes)
            .send()
            .await
            .expect("upload");
        assert_eq!(r.status(), 201);
        let info: Value = r.json().await.expect("json");
        assert_eq!(
            info["checksum_sha256"], &*sha256,
            "checksum of what we sent"
        );
        let id = info["id"].as_str().expect("id").to_string();
        for _ in 0..jobs_per_trace {
            let r = c
                .post(format!("{base}/v1/jobs"))
                .json(&json!({ "trace_id": id }))
                .send()
                .await
                .expect("submit");
            assert_eq!(r.status(), 202);
            let job: Value = r.json().await.expect("json");
            jobs.push(job["id"].as_str().expect("id").to_string());
        }
        uploaded.push(Uploaded {
            id,
            sha256,
            bytes: len,
        });
    }
    (uploaded, jobs)
}

/// Every trace is there, its recorded checksum is the one of the bytes we sent, and its
/// sample file still has it.
async fn check_traces(c: &reqwest::Client, base: &str, traces: &[Uploaded]) {
    for t in traces {
        let r = c
            .get(format!("{base}/v1/traces/{}", t.id))
            .send()
            .await
            .expect("get");
        assert_eq!(r.status(), 200, "trace {} lost", t.id);
        let info: Value = r.json().await.expect("json");
        assert_eq!(info["checksum_sha256"], &*t.sha256);
        let r = c
            .get(format!("{base}/v1/traces/{}/samples?format=f64", t.id))
            .send()
            .await
            .expect("samples");
        assert_eq!(r.status(), 200);
        let bytes = r.bytes().await.expect("bytes");
        assert_eq!(bytes.len(), t.bytes);
        assert_eq!(sha256_hex(&bytes), t.sha256, "samples of {} changed", t.id);
    }
}

/// Every job ends done, or failed with a reason.
async fn check_jobs(c: &reqwest::Client, base: &str, jobs: &[String]) -> Vec<Value> {
    let mut finished = Vec::new();
    for id in jobs {
        let job = wait_job(c, base, id, Duration::from_secs(600)).await;
        match job["status"].as_str() {
            Some("done") => {
                let r = c
                    .get(format!("{base}/v1/jobs/{id}/result"))
                    .send()
                    .await
                    .expect("result");
                assert_eq!(r.status(), 200);
                let r = c
                    .get(format!("{base}/v1/jobs/{id}/corrected?format=f64"))
                    .send()
                    .await
                    .expect("corrected");
                assert_eq!(r.status(), 200, "compensated trace of {id}");
            }
            Some("failed") => {
                let reason = job["error"].as_str().unwrap_or("");
                assert!(
                    !reason.is_empty(),
                    "job {id} failed without a reason: {job}"
                );
            }
            other => panic!("job {id} ended {other:?}: {job}"),
        }
        finished.push(job);
    }
    finished
}

/// The id of a job the server lists as running, polled for up to 60 s; `None` once no job
/// is queued or running any more.
async fn a_running_job(c: &reqwest::Client, base: &str) -> Option<String> {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(60) {
        let page: Value = c
            .get(format!("{base}/v1/jobs?status=running"))
            .send()
            .await
            .expect("list")
            .json()
            .await
            .expect("json");
        if let Some(j) = page["items"].as_array().and_then(|a| a.first()) {
            return j["id"].as_str().map(String::from);
        }
        let queued: Value = c
            .get(format!("{base}/v1/jobs?status=queued"))
            .send()
            .await
            .expect("list")
            .json()
            .await
            .expect("json");
        if queued["items"].as_array().is_some_and(|a| a.is_empty()) {
            return None;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    panic!("no job ran within 60 s");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_mid_job_loses_nothing() {
    let dir = temp_dir("durability");
    let c = client();
    let mut server = Spawned::start(&dir, &["--workers", "1"]);
    let (traces, jobs) = upload_and_submit(&c, &server.base, 4, 1_000_000, 4).await;

    // Kill it while a job runs: 16 jobs of 1e6 samples on one worker keep it busy for
    // seconds. A kill can still land between two jobs; the restarted server's recovery log
    // says whether a job was interrupted, and if none was, the kill is repeated.
    let mut running = None;
    let mut interrupted = false;
    for _ in 0..8 {
        running = a_running_job(&c, &server.base).await;
        if running.is_none() {
            break;
        }
        // std's Child::kill is SIGKILL on Unix: no handler runs, nothing is flushed.
        server.child.kill().expect("SIGKILL");
        server.child.wait().expect("reaped");
        drop(server);
        server = Spawned::start(&dir, &["--workers", "1"]);
        if server.stderr().contains("interrupted=1") {
            interrupted = true;
            break;
        }
    }
    assert!(interrupted, "no kill landed while a job ran");

    let second = server;
    check_traces(&c, &second.base, &traces).await;
    let finished = check_jobs(&c, &second.base, &jobs).await;
    assert_eq!(finished.len(), jobs.len());
    let rerun = finished
        .iter()
        .filter(|j| j["attempts"].as_u64().unwrap_or(0) >= 2)
        .count();
    eprintln!(
        "killed while {running:?} ran; {rerun} job(s) ran again after the restart; {} done",
        finished.iter().filter(|j| j["status"] == "done").count()
    );
    assert!(
        rerun >= 1,
        "the job killed mid-run was not run again: {finished:?}"
    );
    let log = second.stderr();
    drop(second);
    assert!(
        log.contains("recovered jobs from the previous run"),
        "{log}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_stops_cleanly_and_loses_nothing() {
    let dir = temp_dir("sigterm");
    let c = client();
    let mut first = Spawned::start(&dir, &["--workers", "1", "--shutdown-grace-s", "1"]);
    let (traces, jobs) = upload_and_submit(&c, &first.base, 3, 300_000, 3).await;
    first.signal("TERM");
    let status = first.wait(Duration::from_secs(60));
    assert!(status.success(), "exit status {status}");
    let log = first.stderr();
    assert!(log.contains("shutting down"), "{log}");
    drop(first);

    let second = Spawned::start(&dir, &[]);
    check_traces(&c, &second.base, &traces).await;
    let finished = check_jobs(&c, &second.base, &jobs).await;
    assert!(
        finished.iter().all(|j| j["status"] == "done"),
        "{finished:?}"
    );
    drop(second);
    let _ = std::fs::remove_dir_all(&dir);
}
