//! Graceful shutdown of the real binary on SIGTERM: it stops accepting connections at once,
//! closes an open WebSocket with 1001 "going away", lets the running job finish within the
//! grace period (so it is done after one attempt, not run again), leaves the queued job for
//! the next start, and exits 0. (`service_durability.rs` covers the other branch: a grace
//! period too short, so the running job is queued again.)

use crate::service_support as support;

use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use support::*;
use tokio_tungstenite::connect_async;
use tokio_tungstenite::tungstenite::Message;

/// A stream start that needs no job: a given model.
const START: &str = r#"{"type":"start","rate_hz":100000,"sample_format":"f64le",
    "model":{"phi":[0.7],"theta":[],"sigma2":1.0}}"#;

async fn get_json(c: &reqwest::Client, url: &str) -> Value {
    c.get(url)
        .send()
        .await
        .expect("get")
        .json()
        .await
        .expect("json")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_drains_the_running_job_and_closes_streams() {
    let dir = temp_dir("shutdown");
    let c = client();
    let mut server = Spawned::start(&dir, &["--workers", "1", "--shutdown-grace-s", "300"]);
    let base = server.base.clone();

    let r = c
        .post(format!("{base}/v1/traces?rate_hz=100000"))
        .header("content-type", "application/octet-stream")
        .body(f64_bytes(&ar1(4_000_000, 7)))
        .send()
        .await
        .expect("upload");
    assert_eq!(r.status(), 201);
    let trace: Value = r.json().await.expect("json");
    let mut jobs = Vec::new();
    for _ in 0..2 {
        let r = c
            .post(format!("{base}/v1/jobs"))
            .json(&json!({ "trace_id": trace["id"] }))
            .send()
            .await
            .expect("submit");
        assert_eq!(r.status(), 202);
        let job: Value = r.json().await.expect("json");
        jobs.push(job["id"].as_str().expect("id").to_string());
    }
    let (running, queued) = (&jobs[0], &jobs[1]);
    let start = Instant::now();
    while get_json(&c, &format!("{base}/v1/jobs/{running}")).await["status"] != "running" {
        assert!(start.elapsed() < Duration::from_secs(60), "job never ran");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }

    let ws_url = format!("{}/v1/stream", base.replace("http://", "ws://"));
    let (mut ws, _) = connect_async(ws_url.as_str()).await.expect("ws connect");
    ws.send(Message::text(START)).await.expect("start");

    server.signal("TERM");

    // The stream is closed "going away" (after an error message saying why).
    let code = loop {
        match tokio::time::timeout(Duration::from_secs(30), ws.next()).await {
            Ok(Some(Ok(Message::Close(frame)))) => break frame.map(|f| u16::from(f.code)),
            Ok(Some(Ok(_))) => continue,
            other => panic!("stream not closed cleanly: {other:?}"),
        }
    };
    assert_eq!(code, Some(1001));

    // New connections are refused while the job still runs.
    let fresh = client();
    let start = Instant::now();
    loop {
        match fresh.get(format!("{base}/healthz")).send().await {
            Err(e) if e.is_connect() => break,
            Ok(r) if r.status() == 503 => break,
            _ => {}
        }
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "still accepting 10 s after SIGTERM"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(
        server.child.try_wait().expect("try_wait").is_none(),
        "exited before the running job finished"
    );

    let status = server.wait(Duration::from_secs(300));
    assert!(status.success(), "exit status {status}");
    let log = server.stderr();
    assert!(log.contains("shutting down"), "{log}");
    assert!(!log.contains("grace period over"), "{log}");
    drop(server);

    let second = Spawned::start(&dir, &[]);
    let first = get_json(&c, &format!("{}/v1/jobs/{running}", second.base)).await;
    assert_eq!(first["status"], "done", "{first}");
    assert_eq!(
        first["attempts"], 1,
        "finished in the grace period: {first}"
    );
    let next = wait_job(&c, &second.base, queued, Duration::from_secs(300)).await;
    assert_eq!(
        next["status"], "done",
        "the queued job runs after the restart: {next}"
    );
    drop(second);
    let _ = std::fs::remove_dir_all(&dir);
}
