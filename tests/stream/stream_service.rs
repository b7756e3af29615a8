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
