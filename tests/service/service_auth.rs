//! Authentication on and off, the refusal to listen on a non-loopback address without a
//! token, the token never printed, and CORS (off unless configured).

use crate::service_support as support;

use std::process::{Command, Stdio};
use std::time::Duration;

use driftlab::server;
use support::*;

const TOKEN: &str = "lab-token-0123456789";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_a_token_every_route_but_the_probes_needs_it() {
    let srv = TestServer::with(|c| c.api_token = Some(TOKEN.into())).await;
    for path in ["/v1/traces", "/v1/jobs", "/metrics"] {
        let r = srv.get(path).await;
        let challenge = r.headers().get("www-authenticate").cloned();
        assert_problem(r, 401, &["Authorization: Bearer"]).await;
        assert_eq!(challenge.expect("challenge"), "Bearer realm=\"driftlab\"");
        let r = srv
            .client
            .get(srv.url(path))
            .bearer_auth("lab-token-0123456788")
            .send()
            .await
            .expect("get");
        assert_problem(r, 401, &["not valid"]).await;
        let r = srv
            .client
            .get(srv.url(path))
            .header("authorization", format!("bearer {TOKEN}"))
            .send()
            .await
            .expect("get");
        assert_eq!(
            r.status(),
            200,
            "{path} with the token (scheme is case-insensitive)"
        );
    }
    let r = srv
        .client
        .post(srv.url("/v1/traces?rate_hz=10"))
        .header("content-type", "application/octet-stream")
        .body(f64_bytes(&ar1(50, 1)))
        .send()
        .await
        .expect("upload");
    assert_problem(r, 401, &["Bearer"]).await;
    for path in ["/healthz", "/readyz", "/openapi.json", "/docs/"] {
        let r = srv.get(path).await;
        assert_eq!(r.status(), 200, "{path} is public");
    }
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_a_token_loopback_is_open() {
    let srv = TestServer::start().await;
    let r = srv.get("/v1/traces").await;
    assert_eq!(r.status(), 200);
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_non_loopback_address_needs_a_token_or_the_opt_out() {
    let mut config = test_config("exposed");
    config.host = "0.0.0.0".into();
    let err = match server::start(config.clone()).await {
        Ok(_) => panic!("must refuse 0.0.0.0 without a token"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains("refusing to listen on 0.0.0.0"), "{err}");
    assert!(
        err.contains("--api-token") && err.contains("--allow-unauthenticated"),
        "{err}"
    );

    // The same through the binary: exit code 2 and the reason on stderr.
    let out = Command::new(binary())
        .args(["serve", "--host", "0.0.0.0", "--port", "0", "--data-dir"])
        .arg(&config.data_dir)
        .env_remove("DRIFTLAB_API_TOKEN")
        .stdin(Stdio::null())
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("refusing to listen on 0.0.0.0"), "{stderr}");

    // With a token from the environment it starts, and the token is not printed.
    let mut child = Spawned::start_env(
        &config.data_dir,
        &["--host", "0.0.0.0"],
        &[("DRIFTLAB_API_TOKEN", TOKEN)],
    );
    let port = child.base.rsplit(':').next().expect("port").to_string();
    let c = client();
    let r = c
        .get(format!("http://127.0.0.1:{port}/v1/traces"))
        .send()
        .await
        .expect("get");
    assert_eq!(r.status(), 401);
    let r = c
        .get(format!("http://127.0.0.1:{port}/v1/traces"))
        .bearer_auth(TOKEN)
        .send()
        .await
        .expect("get");
    assert_eq!(r.status(), 200);
    child.signal("TERM");
    let status = child.wait(Duration::from_secs(30));
    assert!(status.success(), "clean exit on SIGTERM: {status}");
    let stderr = child.stderr();
    assert!(stderr.contains("api_token=<redacted>"), "{stderr}");
    assert!(stderr.contains("host=0.0.0.0"), "{stderr}");
    assert!(
        !stderr.contains(TOKEN),
        "the token leaked into the log:\n{stderr}"
    );

    // The explicit opt-out.
    let mut opt_out = config.clone();
    opt_out.allow_unauthenticated = true;
    let running = server::start(opt_out)
        .await
        .expect("starts with the opt-out");
    running.shutdown();
    running.wait().await.expect("stops");
    let _ = std::fs::remove_dir_all(&config.data_dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cors_is_off_unless_configured() {
    let origin = "http://lab-pc.example:3000";
    let srv = TestServer::start().await;
    let r = srv
        .client
        .get(srv.url("/v1/traces"))
        .header("origin", origin)
        .send()
        .await
        .expect("get");
    assert!(r.headers().get("access-control-allow-origin").is_none());
    srv.stop().await;

    let srv = TestServer::with(|c| c.cors_origins = vec![origin.into()]).await;
    let preflight = srv
        .client
        .request(reqwest::Method::OPTIONS, srv.url("/v1/traces"))
        .header("origin", origin)
        .header("access-control-request-method", "POST")
        .header(
            "access-control-request-headers",
            "authorization,content-type",
        )
        .send()
        .await
        .expect("preflight");
    assert!(preflight.status().is_success(), "{}", preflight.status());
    assert_eq!(preflight.headers()["access-control-allow-origin"], origin);
    let methods = preflight.headers()["access-control-allow-methods"]
        .to_str()
        .expect("methods")
        .to_string();
    assert!(
        methods.contains("POST") && methods.contains("DELETE"),
        "{methods}"
    );
    let r = srv
        .client
        .get(srv.url("/v1/traces"))
        .header("origin", "http://elsewhere.example")
        .send()
        .await
        .expect("get");
    assert!(r.headers().get("access-control-allow-origin").is_none());
    srv.stop().await;
}

/// A request over a raw socket with the given extra header lines; the status line back.
fn raw_status(addr: &str, request_head: &str) -> String {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(30)))
        .expect("timeout");
    s.write_all(request_head.as_bytes()).expect("send");
    let mut buf = [0u8; 1024];
    let n = s.read(&mut buf).unwrap_or(0);
    String::from_utf8_lossy(&buf[..n])
        .lines()
        .next()
        .unwrap_or("")
        .to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_a_token_foreign_hosts_and_pages_are_refused() {
    let srv = TestServer::start().await;
    let addr = srv.addr();
    // DNS rebinding: a foreign Host name is misdirected.
    let r = srv
        .client
        .get(srv.url("/v1/traces"))
        .header("host", "attacker.example")
        .send()
        .await
        .expect("get");
    assert_problem(r, 421, &["attacker.example"]).await;
    let r = srv
        .client
        .get(srv.url("/v1/traces"))
        .header(
            "host",
            format!("localhost:{}", addr.rsplit(':').next().unwrap()),
        )
        .send()
        .await
        .expect("get");
    assert_eq!(r.status(), 200, "localhost is a loopback name");
    // A cross-origin write (a form or a text/plain fetch from another page) is forbidden.
    let upload = |origin: Option<String>| {
        let mut req = srv
            .client
            .post(srv.url("/v1/traces?rate_hz=10&format=csv"))
            .header("content-type", "text/plain")
            .body("x\n1\n2\n3\n4\n5\n6\n7\n8\n9\n10\n11\n12\n13\n14\n15\n16\n17\n18\n19\n20\n");
        if let Some(o) = origin {
            req = req.header("origin", o);
        }
        req.send()
    };
    let r = upload(Some("http://evil.example".into()))
        .await
        .expect("post");
    assert_problem(r, 403, &["evil.example", "--cors-origin"]).await;
    let r = upload(Some(format!("http://{addr}"))).await.expect("post");
    assert_eq!(r.status(), 201, "the same origin (the dashboard) may write");
    let r = upload(None).await.expect("post");
    assert_eq!(
        r.status(),
        201,
        "clients that send no Origin are not browsers"
    );
    // The WebSocket upgrade checks the Origin too.
    let ws = |origin: &str| {
        format!(
            "GET /v1/stream HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\n\
             Connection: Upgrade\r\nSec-WebSocket-Version: 13\r\n\
             Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nOrigin: {origin}\r\n\r\n"
        )
    };
    let evil = ws("http://evil.example");
    let same = ws(&format!("http://{addr}"));
    let a = addr.clone();
    let (evil, same) =
        tokio::task::spawn_blocking(move || (raw_status(&a, &evil), raw_status(&a, &same)))
            .await
            .expect("join");
    assert!(evil.starts_with("HTTP/1.1 403"), "{evil}");
    assert!(same.starts_with("HTTP/1.1 101"), "{same}");
    srv.stop().await;

    // A configured CORS origin may write.
    let origin = "http://lab-pc.example:3000";
    let srv = TestServer::with(|c| c.cors_origins = vec![origin.into()]).await;
    let r = srv
        .client
        .post(srv.url("/v1/traces?rate_hz=10&format=csv"))
        .header("origin", origin)
        .header("content-type", "text/csv")
        .body("x\n1\n2\n3\n4\n5\n6\n7\n8\n9\n10\n11\n12\n13\n14\n15\n16\n17\n18\n19\n20\n")
        .send()
        .await
        .expect("post");
    assert_eq!(r.status(), 201);
    srv.stop().await;

    // With a token the checks are the token's: a foreign page cannot present it.
    let srv = TestServer::with(|c| c.api_token = Some(TOKEN.into())).await;
    let r = srv
        .client
        .get(srv.url("/v1/traces"))
        .header("host", "driftlab.lab.example")
        .bearer_auth(TOKEN)
        .send()
        .await
        .expect("get");
    assert_eq!(r.status(), 200);
    srv.stop().await;
}
