//! Service benchmark, end to end over loopback against the release binary
//! (`cargo bench --bench service`).
//!
//! 1. idle memory: RSS of a freshly started `driftlab serve` (VmRSS from /proc);
//! 2. one 1e7-sample f64 upload (80 MB) and its job to completion: upload, job, total, and
//!    the same through `POST /v1/analyze` in one call. The job's time is split into the
//!    pipeline's own (the report's `timings.total_s`) and the service's (reading the samples
//!    back and checking their checksum, writing the compensated trace and the report, the
//!    queue); the service's overhead is the upload plus that share. The server's CPU time
//!    (utime + stime from /proc) is printed beside the wall time, since the machine is shared;
//! 3. 200 concurrent clients, each uploading its own 1e5-sample trace, submitting a job and
//!    polling it to completion: wall time, errors (must be 0);
//! 4. RSS again once the server is idle after that load; then the same load once more, with
//!    other traces, and RSS again: memory the server keeps (allocator caches) stays level
//!    from one burst to the next, a leak would grow.
//!
//! Prints figures only; no assertion on time. Data: a seeded AR(1) series.
//!
//! The last line printed is the host's speed at the start and at the end and the steal
//! time in between (`common::HostWatch`), to tell a slow host from slow code.

mod common;

use std::time::{Duration, Instant};

use common::server::Server;
use common::{HostWatch, load_average, pid_cpu_s};
use serde_json::Value;

fn ar1(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed | 1;
    let mut x = 0.0;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let u = ((s >> 11) as f64 + 0.5) / (1u64 << 53) as f64 - 0.5;
            x = 0.8 * x + 20.0 * u;
            x
        })
        .collect()
}

fn bytes(samples: &[f64]) -> Vec<u8> {
    samples.iter().flat_map(|x| x.to_le_bytes()).collect()
}

async fn upload(c: &reqwest::Client, base: &str, body: Vec<u8>) -> Result<String, String> {
    let r = c
        .post(format!("{base}/v1/traces?rate_hz=100000"))
        .header("content-type", "application/octet-stream")
        .body(body)
        .send()
        .await
        .map_err(|e| e.to_string())?;
    if r.status() != 201 {
        return Err(format!("upload: {}", r.status()));
    }
    let v: Value = r.json().await.map_err(|e| e.to_string())?;
    Ok(v["id"].as_str().unwrap_or("").to_string())
}

async fn job(c: &reqwest::Client, base: &str, trace: &str) -> Result<Value, String> {
    let r = c
        .post(format!("{base}/v1/jobs"))
        .json(&serde_json::json!({ "trace_id": trace }))
        .send()
        .await
        .map_err(|e| e.to_string())?;
    if r.status() != 202 {
        return Err(format!(
            "submit: {} {}",
            r.status(),
            r.text().await.unwrap_or_default()
        ));
    }
    let v: Value = r.json().await.map_err(|e| e.to_string())?;
    let id = v["id"].as_str().unwrap_or("").to_string();
    loop {
        let v: Value = c
            .get(format!("{base}/v1/jobs/{id}"))
            .send()
            .await
            .map_err(|e| e.to_string())?
            .json()
            .await
            .map_err(|e| e.to_string())?;
        match v["status"].as_str() {
            Some("queued" | "running") => tokio::time::sleep(Duration::from_millis(5)).await,
            Some("done") => return Ok(v),
            _ => return Err(format!("job ended {v}")),
        }
    }
}

#[tokio::main(flavor = "multi_thread")]
async fn main() {
    let host = HostWatch::start();
    let dir = std::env::temp_dir().join(format!("driftlab-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let server = Server::start(&dir, &[]);
    let base = server.base();
    let pid = server.child.id();
    tokio::time::sleep(Duration::from_secs(1)).await;
    println!(
        "service bench ({} cores)",
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    println!(
        "idle RSS at start: {:.1} MB; load average {}",
        server.status_mb("VmRSS:"),
        load_average()
    );

    let c = reqwest::Client::builder()
        .no_proxy()
        .build()
        .expect("client");
    let big = bytes(&ar1(10_000_000, 1));
    for round in 1..=3 {
        let cpu0 = pid_cpu_s(pid).unwrap_or(f64::NAN);
        let t0 = Instant::now();
        let trace = upload(&c, &base, big.clone()).await.expect("upload");
        let t1 = Instant::now();
        let cpu1 = pid_cpu_s(pid).unwrap_or(f64::NAN);
        let done = job(&c, &base, &trace).await.expect("job");
        let t2 = Instant::now();
        let cpu2 = pid_cpu_s(pid).unwrap_or(f64::NAN);
        let id = done["id"].as_str().unwrap_or("");
        let report: Value = c
            .get(format!("{base}/v1/jobs/{id}/result"))
            .send()
            .await
            .expect("result")
            .json()
            .await
            .expect("report");
        let pipeline = report["timings"]["total_s"].as_f64().unwrap_or(f64::NAN);
        let t3 = Instant::now();
        let corrected = c
            .get(format!("{base}/v1/jobs/{id}/corrected?format=f64"))
            .send()
            .await
            .expect("corrected")
            .bytes()
            .await
            .expect("body");
        assert_eq!(corrected.len(), 80_000_000, "compensated trace");
        let download = t3.elapsed().as_secs_f64();
        let (up, job_wall) = ((t1 - t0).as_secs_f64(), (t2 - t1).as_secs_f64());
        println!(
            "1e7 f64 (80 MB), round {round}: total {:.3} s = upload {up:.3} s + job {job_wall:.3} s \
             (worker run {} s, of which pipeline {pipeline:.3} s); service overhead {:.3} s; \
             server CPU upload {:.2} s, job {:.2} s; download of the compensated f64 {download:.3} s",
            (t2 - t0).as_secs_f64(),
            done["run_s"],
            up + job_wall - pipeline,
            cpu1 - cpu0,
            cpu2 - cpu1,
        );
        let t0 = Instant::now();
        let r = c
            .post(format!("{base}/v1/analyze?rate_hz=100000"))
            .header("content-type", "application/octet-stream")
            .body(big.clone())
            .send()
            .await
            .expect("analyze");
        assert_eq!(r.status(), 200, "analyze");
        let _ = r.bytes().await;
        println!(
            "1e7 f64 (80 MB), round {round}: POST /v1/analyze total {:.3} s",
            t0.elapsed().as_secs_f64()
        );
    }
    drop(big);

    let n = 200;
    for burst in 1..=2u64 {
        let small: Vec<Vec<u8>> = (0..n)
            .map(|i| bytes(&ar1(100_000, burst * 1000 + i as u64)))
            .collect();
        let cpu0 = pid_cpu_s(pid).unwrap_or(f64::NAN);
        let t0 = Instant::now();
        let tasks: Vec<_> = small
            .into_iter()
            .map(|body| {
                let c = c.clone();
                let base = base.clone();
                tokio::spawn(async move {
                    let trace = upload(&c, &base, body).await?;
                    job(&c, &base, &trace).await
                })
            })
            .collect();
        let mut errors = 0;
        for t in tasks {
            match t.await {
                Ok(Ok(_)) => {}
                Ok(Err(e)) => {
                    errors += 1;
                    eprintln!("error: {e}");
                }
                Err(e) => {
                    errors += 1;
                    eprintln!("task: {e}");
                }
            }
        }
        let wall = t0.elapsed().as_secs_f64();
        println!(
            "burst {burst}: {n} concurrent clients x (upload 1e5 f64 + job to done): {wall:.3} s \
             wall, {:.1} jobs/s, {errors} errors, server CPU {:.2} s",
            f64::from(n) / wall,
            pid_cpu_s(pid).unwrap_or(f64::NAN) - cpu0
        );
        tokio::time::sleep(Duration::from_secs(2)).await;
        println!(
            "idle RSS after burst {burst}: {:.1} MB; load average {}",
            server.status_mb("VmRSS:"),
            load_average()
        );
    }
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
    println!("{}", host.finish());
}
