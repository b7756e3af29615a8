//! `/v1/stream` inside the whole service (`server::start`): authentication as for the REST
//! API, the stream metrics in `/metrics`, `from_job` against the real store, and the server's
//! graceful shutdown closing streams with 1001.

use std::time::Duration;

use driftlab::server::{self, Config};
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::connect_async;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;

const TOKEN: &str = "stream-test-token";

const START: &str = r#"{"type":"start","rate_hz":100000,"sample_format":"f64le",
    "model":{"phi":[0.7358,0.01263],"theta":[0.1592],"sigma2":66.514614584784},"allan_max_m":64}"#;

fn temp_dir(tag: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "driftlab-stream-service-{tag}-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos())
    ));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

async fn start_server(tag: &str) -> server::Running {
    let config = Config {
        port: 0,
        data_dir: temp_dir(tag),
        api_token: Some(TOKEN.into()),
        workers: 1,
        ..Config::default()
    };
    server::start(config).await.expect("server starts")
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn connect(addr: std::net::SocketAddr, token: Option<&str>) -> Result<Ws, String> {
    let mut req = format!("ws://{addr}/v1/stream")
        .into_client_request()
        .expect("request");
    if let Some(t) = token {
        req.headers_mut().insert(
            "authorization",
            HeaderValue::from_str(&format!("Bearer {t}")).expect("header"),
        );
    }
    match connect_async(req).await {
        Ok((ws, _)) => Ok(ws),
        Err(tokio_tungstenite::tungstenite::Error::Http(resp)) => {
            Err(format!("HTTP {}", resp.status().as_u16()))
        }
        Err(e) => Err(e.to_string()),
    }
}

async fn next_json(ws: &mut Ws, kind: &str) -> serde_json::Value {
    loop {
        let msg = tokio::time::timeout(Duration::from_secs(20), ws.next())
            .await
            .expect("a message in time")
            .expect("open")
            .expect("ok");
        if let Message::Text(t) = msg {
            let v: serde_json::Value = serde_json::from_str(t.as_str()).expect("json");
            if v["type"] == kind {
                return v;
            }
        }
    }
}

async fn close_code(ws: &mut Ws) -> u16 {
    loop {
        match tokio::time::timeout(Duration::from_secs(20), ws.next())
            .await
            .expect("in time")
        {
            Some(Ok(Message::Close(Some(f)))) => return u16::from(f.code),
            Some(Ok(_)) => {}
            other => panic!("expected a close frame, got {other:?}"),
        }
    }
}

#[tokio::test]
async fn streams_need_the_token_and_show_in_metrics() {
    let running = start_server("auth").await;
    let addr = running.addr;
    assert_eq!(connect(addr, None).await.err().as_deref(), Some("HTTP 401"));
    assert_eq!(
        connect(addr, Some("wrong")).await.err().as_deref(),
        Some("HTTP 401")
    );

    let mut ws = connect(addr, Some(TOKEN)).await.expect("authorised");
    ws.send(Message::text(START)).await.expect("start");
    next_json(&mut ws, "ready").await;
    let x: Vec<u8> = (0..1000)
        .flat_map(|i| (i as f64 * 0.01).sin().to_le_bytes())
        .collect();
    ws.send(Message::binary(x)).await.expect("frame");
    loop {
        match ws.next().await.expect("open").expect("ok") {
            Message::Binary(b) => {
                assert_eq!(b.len(), 8000);
                break;
            }
            _ => continue,
        }
    }

    let http = reqwest::Client::new();
    let metrics = http
        .get(format!("http://{addr}/metrics"))
        .bearer_auth(TOKEN)
        .send()
        .await
        .expect("metrics")
        .text()
        .await
        .expect("body");
    assert!(metrics.contains("driftlab_streams_open 1"), "{metrics}");
    assert!(
        metrics.contains("driftlab_stream_samples_out_total 1000\n"),
        "{metrics}"
    );

    // Shutting the server down closes the stream "going away".
    running.shutdown();
    let err = next_json(&mut ws, "error").await;
    assert_eq!(err["code"], "shutting_down");
    assert_eq!(close_code(&mut ws).await, 1001);
}

#[tokio::test]
async fn from_job_reads_the_store() {
    let running = start_server("jobs").await;
    let addr = running.addr;
    for (id, why) in [
        ("not-a-uuid", "is not a job id"),
        ("0190f0e4-0000-7000-8000-000000000000", "no such job"),
    ] {
        let mut ws = connect(addr, Some(TOKEN)).await.expect("authorised");
        let start = format!(
            r#"{{"type":"start","rate_hz":1000,"sample_format":"f32le","model":{{"from_job":"{id}"}}}}"#
        );
        ws.send(Message::text(start)).await.expect("start");
        let err = next_json(&mut ws, "error").await;
        assert_eq!(err["code"], "unknown_job");
        let msg = err["message"].as_str().expect("message");
        assert!(msg.contains(why), "{msg}");
        assert_eq!(close_code(&mut ws).await, 1008);
    }
    running.shutdown();
}

/// Posts `body` to `path` with the token; returns the JSON answer after checking `status`.
async fn post_json(
    http: &reqwest::Client,
    addr: std::net::SocketAddr,
    path: &str,
    body: serde_json::Value,
    status: u16,
) -> serde_json::Value {
    let resp = http
        .post(format!("http://{addr}{path}"))
        .bearer_auth(TOKEN)
        .json(&body)
        .send()
        .await
        .expect("post");
    assert_eq!(resp.status().as_u16(), status, "{path}");
    resp.json().await.expect("json")
}

/// Runs a job on `trace` with `options` to completion; returns its id and its report text.
async fn finished_job(
    http: &reqwest::Client,
    addr: std::net::SocketAddr,
    trace: &str,
    options: serde_json::Value,
) -> (String, String) {
    let job = post_json(
        http,
        addr,
        "/v1/jobs",
        serde_json::json!({"trace_id": trace, "options": options}),
        202,
    )
    .await;
    let id = job["id"].as_str().expect("job id").to_string();
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    loop {
        let job: serde_json::Value = http
            .get(format!("http://{addr}/v1/jobs/{id}"))
            .bearer_auth(TOKEN)
            .send()
            .await
            .expect("poll")
            .json()
            .await
            .expect("json");
        match job["status"].as_str() {
            Some("done") => break,
            Some("queued" | "running") => {}
            other => panic!("job ended {other:?}: {job}"),
        }
        assert!(
            std::time::Instant::now() < deadline,
            "job {id} did not finish"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let report = http
        .get(format!("http://{addr}/v1/jobs/{id}/result"))
        .bearer_auth(TOKEN)
        .send()
        .await
        .expect("result")
        .text()
        .await
        .expect("body");
    (id, report)
}

/// `"kalman": {"method": "drift"}` with `from_job`: a drift-method job's fitted structural
/// model runs, bit for bit, and a Kalman-method job's report is refused with a sentence that
/// says why and what to use.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn from_job_runs_a_drift_jobs_model_and_refuses_a_kalman_job_for_drift() {
    use driftlab::analysis::drift::{Spec, StructuralStateSpace};
    use driftlab::api::stream::drift_fit_from_report;
    use driftlab::stream::corrector::{Corrector, CorrectorSettings};

    let running = start_server("drift").await;
    let addr = running.addr;
    let http = reqwest::Client::new();
    let trace = post_json(
        &http,
        addr,
        "/v1/simulate",
        serde_json::json!({"preset": "paper", "samples": 60000, "seed": 17}),
        201,
    )
    .await;
    let tid = trace["id"].as_str().expect("trace id");
    let (drift_job, report) = finished_job(
        &http,
        addr,
        tid,
        serde_json::json!({"compensation": {"method": "drift"}}),
    )
    .await;
    let (kalman_job, _) = finished_job(&http, addr, tid, serde_json::json!({})).await;
    let fit = drift_fit_from_report(&report).expect("the drift job's fit");

    let mut ws = connect(addr, Some(TOKEN)).await.expect("authorised");
    let start = format!(
        r#"{{"type":"start","rate_hz":100000,"sample_format":"f64le","model":{{"from_job":"{drift_job}"}},
            "kalman":{{"method":"drift"}},"allan_max_m":64}}"#
    );
    ws.send(Message::text(start)).await.expect("start");
    let ready = next_json(&mut ws, "ready").await;
    assert_eq!(ready["model_source"], "from_job");
    assert_eq!(ready["job_id"].as_str(), Some(drift_job.as_str()));
    assert_eq!(ready["method"], "drift");
    assert_eq!(
        ready["drift"]["params"],
        serde_json::to_value(&fit.params).expect("json")
    );
    let spec = Spec {
        drift: fit.drift,
        ar_order: fit.ar_order,
    };
    let ss = StructuralStateSpace::new(&spec, &fit.params).expect("state space");
    let settings = CorrectorSettings {
        rate_hz: 100_000.0,
        allan_max_m: 64,
        ..CorrectorSettings::default()
    };
    let mut local = Corrector::drift(&ss, settings).expect("corrector");
    let mut want = Vec::new();
    for k in 0..5 {
        let x: Vec<f64> = (0..997)
            .map(|i| 30.0 + ((k * 997 + i) as f64 * 0.013).sin() * 20.0)
            .collect();
        ws.send(Message::binary(
            x.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>(),
        ))
        .await
        .expect("frame");
        let got = loop {
            match ws.next().await.expect("open").expect("ok") {
                Message::Binary(b) => {
                    break b
                        .chunks_exact(8)
                        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                        .collect::<Vec<f64>>();
                }
                _ => continue,
            }
        };
        local.process_into(&x, &mut want).expect("local");
        assert_eq!(got, want, "frame {k}");
    }
    ws.send(Message::text(r#"{"type":"stop"}"#))
        .await
        .expect("stop");
    let summary = next_json(&mut ws, "summary").await;
    assert_eq!(
        summary["stats"]["drift_nm"].as_f64(),
        local.drift_nm().map(|d| d.0)
    );

    let mut ws = connect(addr, Some(TOKEN)).await.expect("authorised");
    let start = format!(
        r#"{{"type":"start","rate_hz":100000,"sample_format":"f64le","model":{{"from_job":"{kalman_job}"}},
            "kalman":{{"method":"drift"}}}}"#
    );
    ws.send(Message::text(start)).await.expect("start");
    let err = next_json(&mut ws, "error").await;
    assert_eq!(err["code"], "unknown_job");
    let msg = err["message"].as_str().expect("message");
    assert!(
        msg.contains(&kalman_job) && msg.contains("compensation method \"kalman\""),
        "{msg}"
    );
    assert_eq!(close_code(&mut ws).await, 1008);

    // The drift job's identified ARMA model still serves the Kalman method.
    let mut ws = connect(addr, Some(TOKEN)).await.expect("authorised");
    let start = format!(
        r#"{{"type":"start","rate_hz":100000,"sample_format":"f64le","model":{{"from_job":"{drift_job}"}}}}"#
    );
    ws.send(Message::text(start)).await.expect("start");
    let ready = next_json(&mut ws, "ready").await;
    assert!(ready.get("method").is_none(), "{ready}");
    running.shutdown();
}
