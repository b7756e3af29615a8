//! The REST API end to end over real HTTP on an ephemeral loopback port: uploads in every
//! format, metadata, downloads, jobs to completion, /v1/analyze, lists, cancel, delete,
//! probes and metrics.
//!
//! References: the expected samples are the test's own inputs (encoded by hand here, not by
//! driftlab's writer); the expected checksum is SHA-256 of their little-endian f64 bytes; a
//! job's report and compensated trace must equal what the library's pipeline gives for the
//! same trace (the service must not alter results).

use crate::service_support as support;

use driftlab::analysis::pipeline::{self, Control, Options};
use driftlab::trace::{Format, Source, Trace, Unit};
use serde_json::Value;
use support::*;

const RATE: f64 = 1000.0;

/// name, content type, query, body, the samples it must give.
type Upload<'a> = (&'a str, &'a str, &'a str, Vec<u8>, &'a Vec<f64>);

fn csv_text(samples: &[f64], sep: &str) -> String {
    csv_with_header(samples, sep, "x_nm")
}

fn csv_with_header(samples: &[f64], sep: &str, column: &str) -> String {
    let mut s = format!("# a test trace\nt_s{sep}{column}\n");
    for (i, x) in samples.iter().enumerate() {
        s.push_str(&format!("{:?}{sep}{x:?}\n", i as f64 / RATE));
    }
    s
}

async fn upload(
    srv: &TestServer,
    query: &str,
    content_type: &str,
    body: Vec<u8>,
) -> (reqwest::StatusCode, Option<String>, Value) {
    let resp = srv
        .client
        .post(srv.url(&format!("/v1/traces{query}")))
        .header("content-type", content_type)
        .body(body)
        .send()
        .await
        .expect("upload");
    let status = resp.status();
    let location = resp
        .headers()
        .get("location")
        .and_then(|v| v.to_str().ok())
        .map(String::from);
    let text = resp.text().await.expect("text");
    (
        status,
        location,
        serde_json::from_str(&text).unwrap_or(Value::String(text)),
    )
}

async fn download(srv: &TestServer, path: &str) -> (String, Vec<u8>) {
    let resp = srv.get(path).await;
    assert_eq!(resp.status(), 200, "{path}");
    let ct = resp.headers()["content-type"]
        .to_str()
        .expect("ct")
        .to_string();
    (ct, resp.bytes().await.expect("bytes").to_vec())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn uploads_in_every_format_store_the_same_samples() {
    let srv = TestServer::start().await;
    let samples = ar1(500, 7);
    let as_f32: Vec<f32> = samples.iter().map(|&x| x as f32).collect();
    let f32_widened: Vec<f64> = as_f32.iter().map(|&x| f64::from(x)).collect();
    let json = serde_json::to_vec(&serde_json::json!({ "rate_hz": RATE, "samples": samples }))
        .expect("json");
    let cases: Vec<Upload> = vec![
        (
            "csv",
            "",
            "text/csv",
            csv_text(&samples, ",").into_bytes(),
            &samples,
        ),
        (
            "tsv",
            "",
            "text/tab-separated-values",
            csv_text(&samples, "\t").into_bytes(),
            &samples,
        ),
        (
            "f64",
            "?rate_hz=1000",
            "application/octet-stream",
            f64_bytes(&samples),
            &samples,
        ),
        (
            "f32",
            "?rate_hz=1000&dtype=f32",
            "application/octet-stream",
            f32_bytes(&as_f32),
            &f32_widened,
        ),
        (
            "npy",
            "?rate_hz=1000",
            "application/x-npy",
            npy("<f8", "(500,)", &f64_bytes(&samples)),
            &samples,
        ),
        ("json", "", "application/json", json, &samples),
        // curl's --data-binary default content type, with the format named explicitly.
        (
            "format param",
            "?rate_hz=1000&format=f64",
            "application/x-www-form-urlencoded",
            f64_bytes(&samples),
            &samples,
        ),
    ];
    for (label, query, ct, body, expected) in cases {
        let (status, location, info) = upload(&srv, query, ct, body).await;
        assert_eq!(status, 201, "{label}: {info}");
        let id = info["id"].as_str().expect("id");
        assert_eq!(
            location.as_deref(),
            Some(&*format!("/v1/traces/{id}")),
            "{label}"
        );
        assert_eq!(info["samples"], 500, "{label}");
        assert_eq!(info["rate_hz"], RATE, "{label}");
        assert_eq!(info["duration_s"], 0.5, "{label}");
        assert_eq!(info["unit"], "nm", "{label}");
        assert_eq!(info["bytes"], 4000, "{label}");
        let raw = f64_bytes(expected);
        assert_eq!(info["checksum_sha256"], sha256_hex(&raw), "{label}");
        let meta: Value = srv
            .get(&format!("/v1/traces/{id}"))
            .await
            .json()
            .await
            .expect("json");
        assert_eq!(meta, info, "{label}: metadata as uploaded");
        let (ct, bytes) = download(&srv, &format!("/v1/traces/{id}/samples")).await;
        assert_eq!(ct, "application/octet-stream");
        assert_eq!(bytes, raw, "{label}: f64 download is the stored samples");
    }
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_browser_multipart_form_uploads_a_file() {
    let srv = TestServer::start().await;
    let samples = ar1(300, 11);
    let form = reqwest::multipart::Form::new().text("unit", "um").part(
        "file",
        reqwest::multipart::Part::bytes(csv_with_header(&samples, ";", "x").into_bytes())
            .file_name("C:\\lab\\run 7.csv")
            .mime_str("application/octet-stream")
            .expect("mime"),
    );
    let resp = srv
        .client
        .post(srv.url("/v1/traces"))
        .multipart(form)
        .send()
        .await
        .expect("upload");
    assert_eq!(resp.status(), 201);
    let info: Value = resp.json().await.expect("json");
    // The extension decides the format, the directory part of the name is dropped, and um
    // samples are stored in nm (x 1000).
    assert_eq!(info["format"], "csv");
    assert_eq!(info["name"], "run 7.csv");
    assert_eq!(info["unit"], "um");
    let nm: Vec<f64> = samples.iter().map(|x| x * 1000.0).collect();
    let id = info["id"].as_str().expect("id");
    let (_, bytes) = download(&srv, &format!("/v1/traces/{id}/samples")).await;
    let got = parse_f64(&bytes);
    assert_eq!(got.len(), nm.len());
    for (g, e) in got.iter().zip(&nm) {
        assert!((g - e).abs() <= 1e-12 * e.abs().max(1.0), "{g} vs {e}");
    }
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_reference_csv_uploads_with_its_time_column() {
    let srv = TestServer::start().await;
    let csv = std::fs::read("tests/data/ref_series.csv").expect("reference data");
    let (status, _, info) = upload(&srv, "?column=z_nm", "text/csv", csv).await;
    assert_eq!(status, 201, "{info}");
    // 20,000 samples at 100 kHz (tests/data/README.md), the rate taken from t_s.
    assert_eq!(info["samples"], 20_000);
    assert_eq!(info["rate_hz"], 100_000.0);
    assert_eq!(info["column"], "z_nm");
    srv.stop().await;
}

/// What the service hands the pipeline for an f64 upload named `name`.
fn library_trace(samples: Vec<f64>, name: &str) -> Trace {
    Trace {
        samples,
        rate_hz: RATE,
        unit: Unit::Nm,
        scale_nm_per_v: None,
        source: Source {
            format: Some(Format::F64),
            column: None,
            name: Some(name.to_string()),
        },
    }
}

/// The report as JSON, without the wall-clock timings (which differ run to run).
fn without_timings(mut v: Value) -> Value {
    if let Some(o) = v.as_object_mut() {
        o.remove("timings");
    }
    v
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_runs_to_completion_and_matches_the_library() {
    let srv = TestServer::start().await;
    let samples = ar1(20_000, 3);
    let trace = srv.upload_f64(&samples, RATE, "job.f64").await;
    let trace_id = trace["id"].as_str().expect("id");
    let resp = srv
        .client
        .post(srv.url("/v1/jobs"))
        .json(&serde_json::json!({ "trace_id": trace_id, "options": {} }))
        .send()
        .await
        .expect("submit");
    assert_eq!(resp.status(), 202);
    let location = resp.headers()["location"]
        .to_str()
        .expect("loc")
        .to_string();
    let job: Value = resp.json().await.expect("json");
    let id = job["id"].as_str().expect("id").to_string();
    assert_eq!(location, format!("/v1/jobs/{id}"));
    assert_eq!(job["status"], "queued");
    assert_eq!(job["trace_id"], trace_id);

    let done = srv.wait_job(&id).await;
    assert_eq!(done["status"], "done", "{done}");
    assert_eq!(done["attempts"], 1);
    assert!(done["error"].is_null());
    assert_eq!(done["result_url"], format!("/v1/jobs/{id}/result"));

    let expected = pipeline::run(
        &library_trace(samples.clone(), "job.f64"),
        &Options::default(),
        &Control::none(),
    )
    .expect("library run");
    let (ct, report) = download(&srv, &format!("/v1/jobs/{id}/result")).await;
    assert_eq!(ct, "application/json");
    let report: Value = serde_json::from_slice(&report).expect("report json");
    assert_eq!(
        without_timings(report),
        without_timings(serde_json::to_value(&expected.report).expect("ser"))
    );

    let (ct, raw) = download(&srv, &format!("/v1/jobs/{id}/corrected?format=f64")).await;
    assert_eq!(ct, "application/octet-stream");
    assert_eq!(
        parse_f64(&raw),
        expected.compensated,
        "compensated f64, bit for bit"
    );
    let (ct, npy_bytes) = download(&srv, &format!("/v1/jobs/{id}/corrected?format=npy")).await;
    assert_eq!(ct, "application/x-npy");
    let data_at = npy_bytes.len() - raw.len();
    assert_eq!(&npy_bytes[..6], b"\x93NUMPY");
    assert_eq!(
        &npy_bytes[data_at..],
        &raw[..],
        "npy payload is the f64 samples"
    );
    let (ct, csv) = download(&srv, &format!("/v1/jobs/{id}/corrected")).await;
    assert_eq!(ct, "text/csv", "CSV is the default");
    let text = String::from_utf8(csv.clone()).expect("utf8");
    let mut rows = text.lines().filter(|l| !l.starts_with('#'));
    // A raw upload has no column name: the channel is `x`.
    assert_eq!(rows.next(), Some("t_s,x_nm"), "{}", &text[..80]);
    let values: Vec<f64> = rows
        .map(|l| l.rsplit(',').next().unwrap_or("").parse().expect("number"))
        .collect();
    assert_eq!(values, expected.compensated, "CSV round-trips f64 exactly");
    assert!(text.contains("# rate_hz: 1000"), "{}", &text[..80]);
    let back = driftlab::trace::read(
        &csv[..],
        driftlab::trace::Format::Csv,
        &driftlab::trace::ReadOptions::default(),
    )
    .expect("the corrected CSV reads back");
    assert_eq!(back.rate_hz, 1000.0);
    assert_eq!(back.samples, expected.compensated);
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn analyze_uploads_waits_and_returns_the_report() {
    let srv = TestServer::start().await;
    let samples = ar1(5_000, 5);
    let resp = srv
        .client
        .post(srv.url("/v1/analyze?rate_hz=1000&name=one-shot.f64&options=%7B%7D"))
        .header("content-type", "application/octet-stream")
        .body(f64_bytes(&samples))
        .send()
        .await
        .expect("analyze");
    assert_eq!(resp.status(), 200);
    let job_id = resp.headers()["x-driftlab-job-id"]
        .to_str()
        .expect("job id")
        .to_string();
    let trace_id = resp.headers()["x-driftlab-trace-id"]
        .to_str()
        .expect("trace id")
        .to_string();
    assert_eq!(resp.headers()["location"], &*format!("/v1/jobs/{job_id}"));
    let report: Value = resp.json().await.expect("json");
    let expected = pipeline::run(
        &library_trace(samples, "one-shot.f64"),
        &Options::default(),
        &Control::none(),
    )
    .expect("library run");
    assert_eq!(
        without_timings(report.clone()),
        without_timings(serde_json::to_value(&expected.report).expect("ser"))
    );
    // The trace and the job are stored like any other.
    let job: Value = srv
        .get(&format!("/v1/jobs/{job_id}"))
        .await
        .json()
        .await
        .expect("json");
    assert_eq!(job["status"], "done");
    assert_eq!(job["trace_id"], &*trace_id);
    let again: Value = srv
        .get(&format!("/v1/jobs/{job_id}/result"))
        .await
        .json()
        .await
        .expect("json");
    assert_eq!(again, report);
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lists_are_paged_newest_first() {
    let srv = TestServer::start().await;
    let mut traces = Vec::new();
    for i in 0..5 {
        let t = srv
            .upload_f64(&ar1(100, i + 1), RATE, &format!("t{i}"))
            .await;
        traces.push(t["id"].as_str().expect("id").to_string());
    }
    let mut seen = Vec::new();
    let mut url = srv.url("/v1/traces?limit=2");
    loop {
        let page: Value = srv
            .client
            .get(&url)
            .send()
            .await
            .expect("list")
            .json()
            .await
            .expect("json");
        let items = page["items"].as_array().expect("items");
        assert!(items.len() <= 2);
        seen.extend(
            items
                .iter()
                .map(|t| t["id"].as_str().expect("id").to_string()),
        );
        match page["next_before"].as_str() {
            Some(next) => url = srv.url(&format!("/v1/traces?limit=2&before={next}")),
            None => break,
        }
    }
    let newest_first: Vec<String> = traces.iter().rev().cloned().collect();
    assert_eq!(seen, newest_first);

    let mut jobs = Vec::new();
    for t in &traces[..3] {
        let j = srv.submit(t).await;
        jobs.push(j["id"].as_str().expect("id").to_string());
    }
    for j in &jobs {
        srv.wait_job(j).await;
    }
    let page: Value = srv
        .get("/v1/jobs?status=done&limit=10")
        .await
        .json()
        .await
        .expect("json");
    let ids: Vec<&str> = page["items"]
        .as_array()
        .expect("items")
        .iter()
        .map(|j| j["id"].as_str().expect("id"))
        .collect();
    let expected: Vec<&str> = jobs.iter().rev().map(String::as_str).collect();
    assert_eq!(ids, expected);
    assert!(page["next_before"].is_null());
    let none: Value = srv
        .get("/v1/jobs?status=failed")
        .await
        .json()
        .await
        .expect("json");
    assert_eq!(none["items"], serde_json::json!([]));
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn queued_jobs_cancel_and_traces_delete() {
    let srv = TestServer::paused(8, 1 << 20).await;
    let t = srv.upload_f64(&ar1(200, 9), RATE, "c").await;
    let tid = t["id"].as_str().expect("id").to_string();
    let a = srv.submit(&tid).await;
    let b = srv.submit(&tid).await;
    let (a, b) = (a["id"].as_str().expect("a"), b["id"].as_str().expect("b"));

    let resp = srv.delete(&format!("/v1/jobs/{a}")).await;
    assert_eq!(resp.status(), 200);
    let cancelled: Value = resp.json().await.expect("json");
    assert_eq!(cancelled["status"], "cancelled");
    assert_eq!(cancelled["error_kind"], "cancelled");
    // Cancelling again is harmless.
    let resp = srv.delete(&format!("/v1/jobs/{a}")).await;
    assert_eq!(resp.status(), 200);

    // b still needs the trace.
    let resp = srv.delete(&format!("/v1/traces/{tid}")).await;
    let p = assert_problem(resp, 409, &["1 queued or running job"]).await;
    assert_eq!(p["active_jobs"], 1);

    srv.jobs.as_ref().expect("paused").start();
    let done = srv.wait_job(b).await;
    assert_eq!(done["status"], "done");
    let resp = srv.delete(&format!("/v1/jobs/{b}")).await;
    assert_problem(resp, 409, &["already finished", "done"]).await;

    let resp = srv.delete(&format!("/v1/traces/{tid}")).await;
    assert_eq!(resp.status(), 204);
    let resp = srv.get(&format!("/v1/traces/{tid}")).await;
    assert_problem(resp, 404, &[&tid]).await;
    assert!(
        !srv.dir.join(format!("traces/{tid}.f64")).exists(),
        "file removed"
    );
    // The finished job keeps its result after its trace is gone.
    let resp = srv.get(&format!("/v1/jobs/{b}/corrected?format=f64")).await;
    assert_eq!(resp.status(), 200);

    // Purging a finished job deletes its row, report and compensated trace; once.
    assert!(srv.dir.join(format!("results/{b}.f64")).exists());
    let resp = srv.delete(&format!("/v1/jobs/{b}?purge=true")).await;
    assert_eq!(resp.status(), 204);
    assert_problem(srv.get(&format!("/v1/jobs/{b}")).await, 404, &[b]).await;
    assert_problem(srv.get(&format!("/v1/jobs/{b}/result")).await, 404, &[b]).await;
    assert!(
        !srv.dir.join(format!("results/{b}.f64")).exists(),
        "compensated trace removed"
    );
    let resp = srv.delete(&format!("/v1/jobs/{b}?purge=true")).await;
    assert_problem(resp, 404, &[b]).await;
    // A cancelled job can be purged too.
    let resp = srv.delete(&format!("/v1/jobs/{a}?purge=true")).await;
    assert_eq!(resp.status(), 204);
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_queued_job_cannot_be_purged() {
    let srv = TestServer::paused(8, 1 << 20).await;
    let t = srv.upload_f64(&ar1(200, 9), RATE, "q").await;
    let j = srv.submit(t["id"].as_str().expect("id")).await;
    let id = j["id"].as_str().expect("id");
    let resp = srv.delete(&format!("/v1/jobs/{id}?purge=true")).await;
    assert_problem(resp, 409, &["queued or running", "cancel it first"]).await;
    let resp = srv.delete(&format!("/v1/jobs/{id}?purge=maybe")).await;
    assert_eq!(resp.status(), 400);
    let job: Value = srv
        .get(&format!("/v1/jobs/{id}"))
        .await
        .json()
        .await
        .expect("json");
    assert_eq!(job["status"], "queued");
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn probes_and_metrics() {
    let srv = TestServer::start().await;
    let health: Value = srv.get("/healthz").await.json().await.expect("json");
    assert_eq!(health["status"], "ok");
    let ready = srv.get("/readyz").await;
    assert_eq!(ready.status(), 200);
    let t = srv.upload_f64(&ar1(1000, 2), RATE, "m").await;
    let j = srv.submit(t["id"].as_str().expect("id")).await;
    srv.wait_job(j["id"].as_str().expect("id")).await;
    let resp = srv.get("/metrics").await;
    assert_eq!(resp.status(), 200);
    assert!(
        resp.headers()["content-type"]
            .to_str()
            .expect("ct")
            .starts_with("text/plain; version=0.0.4")
    );
    let text = resp.text().await.expect("text");
    for line in [
        "driftlab_http_requests_total{method=\"GET\",route=\"/healthz\",status=\"200\"} 1",
        "driftlab_http_requests_total{method=\"POST\",route=\"/v1/traces\",status=\"201\"} 1",
        "driftlab_http_request_duration_seconds_count{method=\"POST\",route=\"/v1/jobs\"} 1",
        "driftlab_jobs{state=\"done\"} 1",
        "driftlab_jobs{state=\"queued\"} 0",
        "driftlab_queue_depth 0",
        "driftlab_samples_processed_total 1000",
        "driftlab_samples_uploaded_total 1000",
    ] {
        assert!(
            text.lines().any(|l| l == line),
            "missing {line:?} in\n{text}"
        );
    }
    // Every sample line is `name{labels} value` or `name value` with a numeric value.
    for l in text.lines().filter(|l| !l.starts_with('#')) {
        let value = l.rsplit_once(' ').expect("value").1;
        assert!(value.parse::<f64>().is_ok(), "bad sample line {l:?}");
    }
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_over_its_time_limit_fails_with_that_reason() {
    // 1 ms: the limit has passed by the time the samples are read, so the pipeline's first
    // checkpoint stops the run.
    let srv = TestServer::with(|c| c.job_timeout = std::time::Duration::from_millis(1)).await;
    let t = srv.upload_f64(&ar1(1_000_000, 12), RATE, "slow").await;
    let j = srv.submit(t["id"].as_str().expect("id")).await;
    let id = j["id"].as_str().expect("id");
    let done = srv.wait_job(id).await;
    assert_eq!(done["status"], "failed", "{done}");
    assert_eq!(done["error_kind"], "time-limit");
    assert!(
        done["error"]
            .as_str()
            .is_some_and(|e| e.contains("time limit of 0.001 s")),
        "{done}"
    );
    let r = srv.get(&format!("/v1/jobs/{id}/result")).await;
    let p = assert_problem(r, 409, &["failed", "time limit"]).await;
    assert_eq!(p["reason"], "time-limit");
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancelling_a_running_job_stops_it_at_a_checkpoint() {
    let srv = TestServer::start().await;
    let t = srv.upload_f64(&ar1(4_000_000, 13), RATE, "long").await;
    let j = srv.submit(t["id"].as_str().expect("id")).await;
    let id = j["id"].as_str().expect("id").to_string();
    // Wait until it runs, then cancel.
    let status = loop {
        let job: Value = srv
            .get(&format!("/v1/jobs/{id}"))
            .await
            .json()
            .await
            .expect("json");
        if job["status"] != "queued" {
            break job["status"].as_str().unwrap_or("").to_string();
        }
        tokio::time::sleep(std::time::Duration::from_millis(2)).await;
    };
    let r = srv.delete(&format!("/v1/jobs/{id}")).await;
    let code = r.status().as_u16();
    let body: Value = r.json().await.expect("json");
    let end = srv.wait_job(&id).await;
    match code {
        // Asked to stop while running: it stops at the pipeline's next checkpoint, unless it
        // was past the last one.
        202 => {
            assert_eq!(body["status"], "running");
            assert!(
                end["status"] == "cancelled" || end["status"] == "done",
                "{end}"
            );
            if end["status"] == "cancelled" {
                assert_eq!(end["error"], "cancelled on request while running");
            }
        }
        // It had already finished.
        409 => assert_eq!(end["status"], "done", "{end}"),
        other => panic!("cancel answered {other} while the job was {status}: {body}"),
    }
    srv.stop().await;
}
