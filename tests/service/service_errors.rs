//! Every error class answers a 4xx `application/problem+json` with a useful detail: axum's
//! own rejections (bad JSON, missing field, wrong content type, body too large, bad query),
//! unknown ids and routes, every bad-input class of the trace reader, the sample limit, the
//! queue bound, stalled uploads and the concurrency limit. Nothing here may answer 5xx.

use crate::service_support as support;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::Duration;

use serde_json::{Value, json};
use support::*;

/// name, content type, query, body, expected problem type, words the detail must contain.
type BadUpload<'a> = (&'a str, &'a str, &'a str, Vec<u8>, &'a str, Vec<&'a str>);

fn column(values: &[f64]) -> String {
    let mut s = String::from("x\n");
    for v in values {
        s.push_str(&format!("{v:?}\n"));
    }
    s
}

async fn post(
    srv: &TestServer,
    path: &str,
    ct: &str,
    body: impl Into<reqwest::Body>,
) -> reqwest::Response {
    srv.client
        .post(srv.url(path))
        .header("content-type", ct)
        .body(body)
        .send()
        .await
        .expect("request")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn axum_rejections_are_problems() {
    let srv = TestServer::with(|c| c.max_body_bytes = 4096).await;
    // Malformed JSON.
    let r = post(&srv, "/v1/jobs", "application/json", "{\"trace_id\": ").await;
    assert_problem(r, 400, &["JSON"]).await;
    // Missing field.
    let r = post(&srv, "/v1/jobs", "application/json", "{}").await;
    assert_problem(r, 422, &["missing field `trace_id`"]).await;
    // Wrong type / unknown field.
    let r = post(&srv, "/v1/jobs", "application/json", "{\"trace_id\": 5}").await;
    assert_problem(r, 422, &["trace_id"]).await;
    let r = post(
        &srv,
        "/v1/jobs",
        "application/json",
        json!({"trace_id": uuid::Uuid::now_v7(), "extra": 1}).to_string(),
    )
    .await;
    assert_problem(r, 422, &["unknown field `extra`"]).await;
    // Wrong content type.
    let r = post(&srv, "/v1/jobs", "text/plain", "{}").await;
    assert_problem(r, 415, &["application/json"]).await;
    // Body too large, for a JSON route and for uploads (declared and streamed lengths).
    let big = format!("{{\"trace_id\": \"{}\"}}", "x".repeat(5000));
    let r = post(&srv, "/v1/jobs", "application/json", big).await;
    let p = assert_problem(r, 413, &["4096 bytes", "--max-body-bytes"]).await;
    assert_eq!(p["limit_bytes"], 4096);
    let r = post(
        &srv,
        "/v1/traces?rate_hz=10",
        "application/octet-stream",
        vec![0u8; 8000],
    )
    .await;
    assert_problem(r, 413, &["4096 bytes"]).await;
    let chunks: Vec<Result<Vec<u8>, std::io::Error>> =
        (0..10).map(|_| Ok(vec![0u8; 800])).collect();
    let streamed = reqwest::Body::wrap_stream(futures_util::stream::iter(chunks));
    let r = post(
        &srv,
        "/v1/traces?rate_hz=10",
        "application/octet-stream",
        streamed,
    )
    .await;
    assert_problem(r, 413, &["4096 bytes"]).await;
    let form = reqwest::multipart::Form::new().part(
        "file",
        reqwest::multipart::Part::bytes(vec![b'1'; 8000]).file_name("a.csv"),
    );
    let r = srv
        .client
        .post(srv.url("/v1/traces"))
        .multipart(form)
        .send()
        .await
        .expect("multipart");
    assert_problem(r, 413, &["4096 bytes"]).await;
    // Bad query strings.
    let r = srv.get("/v1/jobs?limit=abc").await;
    assert_problem(r, 400, &["limit"]).await;
    let r = srv.get("/v1/jobs?limit=0").await;
    assert_problem(r, 400, &["between 1 and 1000"]).await;
    let r = srv.get("/v1/jobs?status=sleeping").await;
    assert_problem(r, 400, &["status"]).await;
    let r = srv.get("/v1/traces?page=2").await;
    assert_problem(r, 400, &["unknown field `page`"]).await;
    let r = post(&srv, "/v1/traces?rate_hz=-3", "text/csv", "x\n1\n").await;
    assert_problem(r, 400, &["rate_hz must be a positive"]).await;
    let r = post(
        &srv,
        "/v1/traces?rate_hz=1&unit=furlong",
        "text/csv",
        "x\n1\n",
    )
    .await;
    assert_problem(r, 400, &["unit"]).await;
    // Unknown routes and methods.
    let r = srv.get("/v2/traces").await;
    assert_problem(r, 404, &["GET /v2/traces"]).await;
    let r = srv
        .client
        .put(srv.url("/v1/traces"))
        .send()
        .await
        .expect("method");
    assert_problem(r, 405, &["PUT", "allowed"]).await;
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_ids_are_404() {
    let srv = TestServer::start().await;
    let missing = uuid::Uuid::now_v7().to_string();
    for path in [
        format!("/v1/traces/{missing}"),
        format!("/v1/traces/{missing}/samples"),
        format!("/v1/jobs/{missing}"),
        format!("/v1/jobs/{missing}/result"),
        format!("/v1/jobs/{missing}/corrected"),
    ] {
        let r = srv.get(&path).await;
        assert_problem(r, 404, &[&missing]).await;
    }
    for path in ["/v1/traces/not-an-id", "/v1/jobs/42"] {
        let r = srv.get(path).await;
        assert_problem(r, 404, &["no "]).await;
    }
    let r = srv.delete(&format!("/v1/traces/{missing}")).await;
    assert_problem(r, 404, &[&missing]).await;
    let r = srv.delete(&format!("/v1/jobs/{missing}")).await;
    assert_problem(r, 404, &[&missing]).await;
    let r = post(
        &srv,
        "/v1/jobs",
        "application/json",
        json!({ "trace_id": missing }).to_string(),
    )
    .await;
    assert_problem(r, 404, &["trace", &missing]).await;
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_bad_trace_input_is_a_422_naming_the_problem() {
    let srv = TestServer::start().await;
    let ok: Vec<f64> = (0..40).map(|i| f64::from(i % 7) - 3.0).collect();
    let mut with_nan = column(&ok);
    with_nan.push_str("NaN\n");
    let mut non_numeric = column(&ok[..20]);
    non_numeric.push_str("1.5e\n");
    let mut ragged = String::from("a,b\n");
    for i in 0..30 {
        ragged.push_str(&format!("{i},{}\n", i * 2));
    }
    ragged.push_str("7\n");
    let mut jumpy = String::from("t_s,x\n");
    for i in 0..40 {
        let t = if i < 20 {
            i as f64 * 0.001
        } else {
            i as f64 * 0.001 + 0.0005
        };
        jumpy.push_str(&format!("{t:?},{}\n", i % 5));
    }
    let cases: Vec<BadUpload> = vec![
        (
            "empty",
            "?rate_hz=10",
            "text/csv",
            Vec::new(),
            "empty-input",
            vec!["empty"],
        ),
        (
            "comments only",
            "?rate_hz=10",
            "text/csv",
            b"# nothing\nx\n".to_vec(),
            "empty-input",
            vec!["empty"],
        ),
        (
            "too few",
            "?rate_hz=10",
            "text/csv",
            column(&ok[..5]).into_bytes(),
            "too-few-samples",
            vec!["found 5", "at least 20"],
        ),
        (
            "NaN",
            "?rate_hz=10",
            "text/csv",
            with_nan.into_bytes(),
            "non-finite",
            vec!["index 40", "line 42"],
        ),
        (
            "raw NaN",
            "?rate_hz=10",
            "application/octet-stream",
            f64_bytes(&[ok.as_slice(), &[f64::INFINITY]].concat()),
            "non-finite",
            vec!["index 40"],
        ),
        (
            "non-numeric",
            "?rate_hz=10",
            "text/csv",
            non_numeric.into_bytes(),
            "non-numeric-cell",
            vec!["line 22, column 1", "1.5e"],
        ),
        (
            "ragged",
            "?rate_hz=10&column=b",
            "text/csv",
            ragged.clone().into_bytes(),
            "ragged-row",
            vec!["line 32"],
        ),
        (
            "unknown column",
            "?rate_hz=10&column=z_nm",
            "text/csv",
            ragged.into_bytes(),
            "unknown-column",
            vec!["z_nm", "a, b"],
        ),
        (
            "non-uniform time",
            "",
            "text/csv",
            jumpy.into_bytes(),
            "non-uniform-time",
            vec!["t_s", "line 22"],
        ),
        (
            "raw length",
            "?rate_hz=10",
            "application/octet-stream",
            vec![0u8; 8 * 20 + 3],
            "raw-length",
            vec!["163 bytes", "8-byte"],
        ),
        (
            "npy dtype",
            "?rate_hz=10",
            "application/x-npy",
            npy("<c16", "(20,)", &vec![0u8; 320]),
            "unsupported-npy",
            vec!["dtype", "c16"],
        ),
        (
            "npy truncated",
            "?rate_hz=10",
            "application/x-npy",
            npy("<f8", "(20,)", &[0u8; 100]),
            "truncated",
            vec!["npy"],
        ),
        (
            "npy header",
            "?rate_hz=10",
            "application/x-npy",
            b"not an npy file at all".to_vec(),
            "bad-npy",
            vec!["npy"],
        ),
        (
            "missing rate",
            "",
            "application/octet-stream",
            f64_bytes(&ok),
            "missing-rate",
            vec!["rate"],
        ),
        (
            "bad JSON trace",
            "",
            "application/json",
            b"{\"rate_hz\": 10, \"samples\": [1, 2,".to_vec(),
            "bad-json",
            vec!["line 1"],
        ),
    ];
    for (label, query, ct, body, reason, needles) in cases {
        let r = post(&srv, &format!("/v1/traces{query}"), ct, body.clone()).await;
        let p = assert_problem(r, 422, &needles).await;
        assert_eq!(p["reason"], reason, "{label}: {p}");
        // /v1/analyze reads the same way and fails the same way, before any job exists.
        let r = post(&srv, &format!("/v1/analyze{query}"), ct, body).await;
        let p = assert_problem(r, 422, &needles).await;
        assert_eq!(p["reason"], reason, "{label} via analyze: {p}");
    }
    // Nothing was stored by the failures.
    let list: serde_json::Value = srv.get("/v1/traces").await.json().await.expect("json");
    assert_eq!(list["items"], json!([]));
    let leftovers = std::fs::read_dir(srv.dir.join("tmp")).expect("tmp").count();
    assert_eq!(leftovers, 0, "temp files are removed");
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn content_types_samples_and_options_are_checked() {
    let srv = TestServer::with(|c| c.max_samples = 100).await;
    let r = srv
        .client
        .post(srv.url("/v1/traces?rate_hz=10"))
        .body(f64_bytes(&[1.0; 20]))
        .send()
        .await
        .expect("no type");
    assert_problem(r, 415, &["Content-Type", "?format="]).await;
    let r = post(&srv, "/v1/traces?rate_hz=10", "image/png", vec![1u8; 16]).await;
    assert_problem(r, 415, &["image/png"]).await;
    let r = post(
        &srv,
        "/v1/traces?rate_hz=10",
        "application/octet-stream",
        f64_bytes(&[1.0; 101]),
    )
    .await;
    let p = assert_problem(r, 413, &["101 samples", "limit of 100", "--max-samples"]).await;
    assert_eq!(p["limit_samples"], 100);
    let r = post(
        &srv,
        "/v1/traces?rate_hz=10",
        "text/csv",
        column(&[1.0; 150]),
    )
    .await;
    assert_problem(r, 413, &["150 samples"]).await;
    // A multipart form without a file, or with an unknown field.
    let form = reqwest::multipart::Form::new().text("rate_hz", "10");
    let r = srv
        .client
        .post(srv.url("/v1/traces"))
        .multipart(form)
        .send()
        .await
        .expect("mp");
    assert_problem(r, 400, &["no file part"]).await;
    let form = reqwest::multipart::Form::new().text("colour", "red").part(
        "file",
        reqwest::multipart::Part::bytes(column(&[1.0; 20]).into_bytes()).file_name("a.csv"),
    );
    let r = srv
        .client
        .post(srv.url("/v1/traces"))
        .multipart(form)
        .send()
        .await
        .expect("mp");
    assert_problem(r, 400, &["unknown form field 'colour'"]).await;
    let form = reqwest::multipart::Form::new().part(
        "file",
        reqwest::multipart::Part::bytes(vec![1u8; 16]).file_name("trace.xyz"),
    );
    let r = srv
        .client
        .post(srv.url("/v1/traces"))
        .multipart(form)
        .send()
        .await
        .expect("mp");
    assert_problem(r, 415, &["trace.xyz", "format="]).await;
    let r = post(&srv, "/v1/traces", "multipart/form-data", "no boundary").await;
    assert_problem(r, 400, &["multipart"]).await;
    // Options the pipeline does not know.
    let t = srv.upload_f64(&ar1(50, 1), 10.0, "o").await;
    let r = post(
        &srv,
        "/v1/jobs",
        "application/json",
        json!({ "trace_id": t["id"], "options": { "no_such_option": 1 } }).to_string(),
    )
    .await;
    assert_problem(r, 422, &["options", "no_such_option"]).await;
    let r = post(
        &srv,
        "/v1/analyze?rate_hz=10&options=%7Bnot%20json",
        "text/csv",
        column(&[1.0; 20]),
    )
    .await;
    assert_problem(r, 400, &["options is not valid JSON"]).await;
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_queue_is_503_with_retry_after_and_unfinished_jobs_409() {
    let srv = TestServer::paused(2, 1 << 20).await;
    let t = srv.upload_f64(&ar1(100, 4), 10.0, "q").await;
    let tid = t["id"].as_str().expect("id").to_string();
    let first = srv.submit(&tid).await;
    srv.submit(&tid).await;
    let r = post(
        &srv,
        "/v1/jobs",
        "application/json",
        json!({ "trace_id": tid }).to_string(),
    )
    .await;
    let retry = r.headers().get("retry-after").cloned();
    let p = assert_problem(r, 503, &["queue is full", "2 jobs"]).await;
    let retry = retry
        .expect("Retry-After")
        .to_str()
        .expect("ascii")
        .parse::<u64>()
        .expect("seconds");
    assert!(retry >= 1);
    assert_eq!(p["retry_after_s"], retry);
    let r = post(
        &srv,
        "/v1/analyze?rate_hz=10",
        "application/octet-stream",
        f64_bytes(&ar1(50, 2)),
    )
    .await;
    assert_problem(r, 503, &["queue is full"]).await;
    let id = first["id"].as_str().expect("id");
    for path in ["result", "corrected"] {
        let r = srv.get(&format!("/v1/jobs/{id}/{path}")).await;
        let p = assert_problem(r, 409, &["queued", &format!("GET /v1/jobs/{id}")]).await;
        assert_eq!(p["job_status"], "queued");
    }
    srv.stop().await;
}

/// Sends request headers and part of a body over a raw socket, leaving the rest unsent.
fn partial_upload(addr: &str, path: &str, declared: usize, sent: &[u8]) -> TcpStream {
    let mut s = TcpStream::connect(addr).expect("connect");
    write!(
        s,
        "POST {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/octet-stream\r\n\
         Content-Length: {declared}\r\n\r\n"
    )
    .expect("headers");
    s.write_all(sent).expect("body");
    s
}

fn read_response(mut s: TcpStream) -> String {
    s.set_read_timeout(Some(Duration::from_secs(30)))
        .expect("timeout");
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => {
                out.extend_from_slice(&buf[..n]);
                let text = String::from_utf8_lossy(&out);
                if let Some((head, body)) = text.split_once("\r\n\r\n")
                    && let Some(len) = head.lines().find_map(|l| {
                        l.to_ascii_lowercase()
                            .strip_prefix("content-length: ")
                            .map(String::from)
                    })
                    && body.len() >= len.trim().parse::<usize>().unwrap_or(0)
                {
                    break;
                }
            }
            Err(_) => break,
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_upload_is_408_but_a_slow_one_completes() {
    let srv = TestServer::with(|c| c.request_timeout = Duration::from_millis(800)).await;
    let addr = srv.addr();
    let stalled = tokio::task::spawn_blocking({
        let addr = addr.clone();
        move || {
            let s = partial_upload(&addr, "/v1/traces?rate_hz=10", 800, &[0u8; 80]);
            read_response(s)
        }
    })
    .await
    .expect("join");
    assert!(stalled.starts_with("HTTP/1.1 408"), "{stalled}");
    assert!(stalled.contains("application/problem+json"), "{stalled}");
    assert!(stalled.contains("no data arrived for 0.8 s"), "{stalled}");

    // 100 samples in 5 chunks, 400 ms apart: 1.6 s in all, twice the timeout, never idle for
    // longer than it. The upload must be accepted.
    let samples = ar1(100, 8);
    let bytes = f64_bytes(&samples);
    let slow = tokio::task::spawn_blocking(move || {
        let mut s = partial_upload(&addr, "/v1/traces?rate_hz=10", bytes.len(), &bytes[..160]);
        for chunk in bytes[160..].chunks(160) {
            std::thread::sleep(Duration::from_millis(400));
            s.write_all(chunk).expect("chunk");
        }
        read_response(s)
    })
    .await
    .expect("join");
    assert!(slow.starts_with("HTTP/1.1 201"), "{slow}");
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn past_the_concurrency_limit_requests_get_503_but_probes_answer() {
    let srv = TestServer::with(|c| c.max_concurrent_requests = 1).await;
    let addr = srv.addr();
    // Hold the only permit with an upload that has not finished sending.
    let holder = partial_upload(&addr, "/v1/traces?rate_hz=10", 800, &[0u8; 8]);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let r = srv.get("/v1/traces").await;
    let retry = r.headers().get("retry-after").cloned();
    assert_problem(
        r,
        503,
        &["1 concurrent requests", "--max-concurrent-requests"],
    )
    .await;
    assert!(retry.is_some());
    let r = srv.get("/healthz").await;
    assert_eq!(r.status(), 200);
    drop(holder);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let r = srv.get("/v1/traces").await;
    assert_eq!(r.status(), 200);
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_problem_names_its_request_id() {
    let srv = TestServer::start().await;
    // The server's own id: a UUID, in the header and in the problem.
    let p = assert_problem(srv.get("/v1/nothing-here").await, 404, &["no route"]).await;
    let id = p["request_id"].as_str().expect("request_id");
    assert!(uuid::Uuid::parse_str(id).is_ok(), "{id}");
    // A client's short plain id is kept, so its own logs can be matched.
    let r = srv
        .client
        .get(srv.url("/v1/jobs/not-a-uuid"))
        .header("x-request-id", "lab-run-42.a")
        .send()
        .await
        .expect("get");
    let p = assert_problem(r, 404, &["not-a-uuid"]).await;
    assert_eq!(p["request_id"], "lab-run-42.a");
    // A long or unusual one is replaced.
    let r = srv
        .client
        .delete(srv.url("/v1/traces/0190a0a0-0000-7000-8000-000000000000"))
        .header("x-request-id", "x".repeat(200))
        .send()
        .await
        .expect("delete");
    let p = assert_problem(r, 404, &[]).await;
    let id = p["request_id"].as_str().expect("request_id");
    assert!(uuid::Uuid::parse_str(id).is_ok(), "{id}");
    // Successful responses carry the header too.
    let r = srv.get("/healthz").await;
    assert!(r.headers().contains_key("x-request-id"));
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn json_and_the_spec_are_gzipped_for_clients_that_accept_it() {
    let srv = TestServer::start().await;
    let get = |path: &str, gzip: bool| {
        let mut req = srv.client.get(srv.url(path));
        if gzip {
            req = req.header("accept-encoding", "gzip");
        }
        req.send()
    };
    let encoding = |r: &reqwest::Response| {
        r.headers()
            .get("content-encoding")
            .map(|v| v.to_str().expect("ascii").to_string())
    };
    let r = get("/openapi.json", true).await.expect("spec");
    assert_eq!(r.status(), 200);
    assert_eq!(encoding(&r).as_deref(), Some("gzip"));
    let body = r.bytes().await.expect("body");
    assert_eq!(&body[..2], &[0x1f, 0x8b], "a gzip member");
    let r = get("/openapi.json", false).await.expect("spec");
    assert_eq!(encoding(&r), None);
    let plain: serde_json::Value = r.json().await.expect("plain JSON");
    assert!(plain["paths"].is_object());
    // A large enough problem is compressed too; binary samples are not.
    let r = get(&format!("/v1/nothing/{}", "y".repeat(300)), true)
        .await
        .expect("404");
    assert_eq!(r.status(), 404);
    assert_eq!(encoding(&r).as_deref(), Some("gzip"));
    let trace = srv.upload_f64(&ar1(400, 3), 10.0, "gz").await;
    let id = trace["id"].as_str().expect("id");
    let r = get(&format!("/v1/traces/{id}/samples"), true)
        .await
        .expect("samples");
    assert_eq!(r.status(), 200);
    assert_eq!(encoding(&r), None);
    assert_eq!(r.bytes().await.expect("body").len(), 400 * 8);
    srv.stop().await;
}

/// Reads until the server closes the connection (or 30 s pass); whether it closed.
fn closed_by_server(mut s: TcpStream) -> bool {
    s.set_read_timeout(Some(Duration::from_secs(30)))
        .expect("timeout");
    let mut buf = [0u8; 4096];
    loop {
        match s.read(&mut buf) {
            Ok(0) => return true,
            Ok(_) => continue,
            Err(e) => {
                return !matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                );
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn half_sent_headers_and_idle_connections_are_closed() {
    let srv = TestServer::with(|c| c.header_timeout = Duration::from_millis(500)).await;
    let addr = srv.addr();
    let (half, idle) = tokio::task::spawn_blocking(move || {
        let mut half = TcpStream::connect(&addr).expect("connect");
        write!(half, "GET /healthz HTTP/1.1\r\nHost: {addr}\r\nX-Slow:").expect("half");
        let mut idle = TcpStream::connect(&addr).expect("connect");
        write!(idle, "GET /healthz HTTP/1.1\r\nHost: {addr}\r\n\r\n").expect("request");
        (closed_by_server(half), closed_by_server(idle))
    })
    .await
    .expect("join");
    assert!(
        half,
        "a half-sent header is closed after the header timeout"
    );
    assert!(idle, "an idle kept-alive connection is closed");
    assert_eq!(srv.get("/healthz").await.status(), 200);
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn past_the_connection_cap_new_connections_are_refused() {
    let srv = TestServer::with(|c| {
        c.max_connections = 3;
        c.header_timeout = Duration::from_secs(60);
    })
    .await;
    let addr = srv.addr();
    let holders: Vec<TcpStream> = (0..3)
        .map(|_| {
            let mut s = TcpStream::connect(&addr).expect("connect");
            write!(s, "GET /healthz HTTP/1.1\r\nHost: {addr}\r\n").expect("half");
            s
        })
        .collect();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let refused = srv.client.get(srv.url("/healthz")).send().await;
    assert!(
        refused.is_err(),
        "a fourth connection is closed: {refused:?}"
    );
    drop(holders);
    let mut status = None;
    for _ in 0..100 {
        if let Ok(r) = srv.client.get(srv.url("/healthz")).send().await {
            status = Some(r.status().as_u16());
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!(status, Some(200), "served again once the holders left");
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_json_body_is_408() {
    let srv = TestServer::with(|c| c.request_timeout = Duration::from_millis(800)).await;
    let addr = srv.addr();
    let answer = tokio::task::spawn_blocking(move || {
        let mut s = TcpStream::connect(&addr).expect("connect");
        write!(
            s,
            "POST /v1/jobs HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\n\
             Content-Length: 100\r\n\r\n{{\"trace_id\":"
        )
        .expect("partial");
        read_response(s)
    })
    .await
    .expect("join");
    assert!(answer.starts_with("HTTP/1.1 408"), "{answer}");
    assert!(
        answer.contains("urn:driftlab:problem:request-timeout"),
        "{answer}"
    );
    assert!(answer.contains("\"request_id\""), "{answer}");
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn small_http_points() {
    let srv = TestServer::start().await;
    // Unknown query parameters on POST /v1/jobs are refused, naming the first.
    let r = post(
        &srv,
        "/v1/jobs?optoins=1",
        "application/json",
        json!({ "trace_id": uuid::Uuid::now_v7().to_string() }).to_string(),
    )
    .await;
    assert_problem(r, 422, &["optoins"]).await;
    // An 8 KB id is not echoed in full.
    let long = "a".repeat(8192);
    let r = srv.get(&format!("/v1/jobs/{long}")).await;
    let p = assert_problem(r, 404, &["no job"]).await;
    assert!(p.to_string().len() < 1024, "{} bytes", p.to_string().len());
    let r = srv.get(&format!("/v1/{long}")).await;
    let p = assert_problem(r, 404, &["no route"]).await;
    assert!(p.to_string().len() < 1024, "{} bytes", p.to_string().len());
    // A 405 names the allowed methods, never an empty list.
    let r = srv
        .client
        .put(srv.url("/v1/jobs"))
        .send()
        .await
        .expect("put");
    let p = assert_problem(r, 405, &["PUT is not allowed"]).await;
    let detail = p["detail"].as_str().expect("detail");
    assert!(!detail.trim_end().ends_with("allowed:"), "{detail}");
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refused_analyze_leaves_no_trace_behind() {
    // Workers paused: accepted jobs stay queued, so the queue of 2 fills for good.
    let srv = TestServer::paused(2, 1 << 20).await;
    let body = f64_bytes(&ar1(200, 5));
    let mut calls = Vec::new();
    for _ in 0..12 {
        let req = srv
            .client
            .post(srv.url("/v1/analyze?rate_hz=10"))
            .header("content-type", "application/octet-stream")
            .timeout(Duration::from_secs(5))
            .body(body.clone())
            .send();
        calls.push(tokio::spawn(req));
    }
    let mut refused = 0;
    for call in calls {
        if let Ok(Ok(r)) = call.await
            && r.status() == 503
        {
            refused += 1;
        }
    }
    assert!(refused >= 10, "{refused} of 12 refused with a queue of 2");
    let traces: serde_json::Value = srv.get("/v1/traces").await.json().await.expect("list");
    let jobs: serde_json::Value = srv.get("/v1/jobs").await.json().await.expect("list");
    let n_traces = traces["items"].as_array().expect("items").len();
    let n_jobs = jobs["items"].as_array().expect("items").len();
    assert_eq!(n_traces, n_jobs, "every stored trace has its job");
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_corrupted_sample_file_fails_its_job_without_showing_paths() {
    let srv = TestServer::start().await;
    let trace = srv.upload_f64(&ar1(500, 6), 10.0, "corrupt").await;
    let id = trace["id"].as_str().expect("id");
    let file = srv.dir.join("traces").join(format!("{id}.f64"));
    let mut bytes = std::fs::read(&file).expect("sample file");
    bytes[0] ^= 0xff;
    std::fs::write(&file, &bytes).expect("corrupt it");
    let job = srv.submit(id).await;
    let job_id = job["id"].as_str().expect("job id");
    let done = srv.wait_job(job_id).await;
    assert_eq!(done["status"], "failed", "{done}");
    let dir = srv.dir.to_string_lossy().to_string();
    assert!(!done.to_string().contains(&dir), "{done}");
    assert!(
        done.to_string().contains("corrupted"),
        "the reason is still given: {done}"
    );
    let r = srv.get(&format!("/v1/jobs/{job_id}/result")).await;
    let p = assert_problem(r, 409, &[]).await;
    assert!(!p.to_string().contains(&dir), "{p}");
    let r = srv.get(&format!("/v1/traces/{id}/samples")).await;
    let status = r.status().as_u16();
    let body = r.text().await.expect("body");
    assert_eq!(status, 500, "{body}");
    assert!(!body.contains(&dir), "{body}");
    srv.stop().await;
}

/// Options that a job could not run with, or would run unbounded with, are refused at submit
/// (422 naming the option) rather than accepted with 202 and failed later; through
/// `/v1/analyze` the upload is not kept either.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn options_that_cannot_run_are_refused_at_submit() {
    let srv = TestServer::start().await;
    let trace = srv.upload_f64(&ar1(2000, 11), 100.0, "limits").await;
    let id = trace["id"].as_str().expect("id");
    let phi200 = vec![0.001; 200];
    let cases = [
        (
            json!({"compensation": {"q_scale": -1}}),
            "compensation.q_scale",
        ),
        (
            json!({"compensation": {"q_scale": 0}}),
            "compensation.q_scale",
        ),
        (
            json!({"compensation": {"measurement_noise": {"value": -5}}}),
            "compensation.measurement_noise",
        ),
        (json!({"allan": {"confidence": 5}}), "allan.confidence"),
        (
            json!({"preprocessing": {"segments": 0}}),
            "preprocessing.segments",
        ),
        (
            json!({"preprocessing": {"runs_alpha": 2}}),
            "preprocessing.runs_alpha",
        ),
        (
            json!({"identification": {"candidates": []}}),
            "identification.candidates",
        ),
        (
            json!({"identification": {"acf_max_lag": 1_000_000_000u64}}),
            "identification.acf_max_lag",
        ),
        (
            json!({"compensation": {"model": {"phi": phi200, "theta": [], "sigma2": 1}}}),
            "compensation.model",
        ),
    ];
    for (options, path) in &cases {
        let r = srv
            .client
            .post(format!("{}/v1/jobs", srv.base))
            .json(&json!({"trace_id": id, "options": options}))
            .send()
            .await
            .expect("submit");
        let p = assert_problem(r, 422, &[path]).await;
        assert_eq!(p["option"], *path, "{p}");
    }
    let jobs: Value = srv.get("/v1/jobs").await.json().await.expect("json");
    assert_eq!(jobs["items"].as_array().map(Vec::len), Some(0), "{jobs}");

    // The same through /v1/analyze: refused, and no trace is left behind.
    let bytes = f64_bytes(&ar1(2000, 12));
    // options={"compensation":{"q_scale":0}}, URL-encoded
    let options = "%7B%22compensation%22%3A%7B%22q_scale%22%3A0%7D%7D";
    let r = srv
        .client
        .post(format!(
            "{}/v1/analyze?rate_hz=100&options={options}",
            srv.base
        ))
        .header("content-type", "application/octet-stream")
        .body(bytes)
        .send()
        .await
        .expect("analyze");
    assert_problem(r, 422, &["compensation.q_scale", "2000 samples"]).await;
    let traces: Value = srv.get("/v1/traces").await.json().await.expect("json");
    assert_eq!(
        traces["items"].as_array().map(Vec::len),
        Some(1),
        "only the first upload stays: {traces}"
    );
    srv.stop().await;
}
