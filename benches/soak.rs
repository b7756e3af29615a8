//! Bounded soak of the server's limits (`cargo bench --bench soak`), against the release
//! binary on loopback, each case bounded in count and time:
//!
//! 1. half-sent headers: 300 connections that send half a request header and then nothing;
//!    how many the server has closed after its header timeout (3 s here), and `/healthz`
//!    meanwhile;
//! 2. a long line: a 50 MB single-line CSV upload; the status, the size of the problem it
//!    gets, the server's peak RSS (VmHWM) before and after;
//! 3. 64 streams that ask for the largest Allan factor (2^18) and send no samples: how many
//!    the memory budget admits (the rest get `server_full`), RSS while they are open and
//!    after they close, `/healthz` meanwhile.
//!
//! Prints figures only, no assertion on time (the tests assert the outcomes); the figures go
//! to BENCHMARKS.md.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

mod common;

use common::server::Server;
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message;

/// Seconds to the status line of `GET /healthz` on a fresh connection (NaN on failure).
fn healthz_s(addr: &str) -> f64 {
    let t = Instant::now();
    let Ok(mut s) = TcpStream::connect(addr) else {
        return f64::NAN;
    };
    let _ = s.set_read_timeout(Some(Duration::from_secs(20)));
    let req = format!("GET /healthz HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    if s.write_all(req.as_bytes()).is_err() {
        return f64::NAN;
    }
    let mut first = [0u8; 12];
    match s.read_exact(&mut first) {
        Ok(()) if first.starts_with(b"HTTP/1.1 200") => t.elapsed().as_secs_f64(),
        _ => f64::NAN,
    }
}

fn half_headers(server: &Server) {
    let mut socks: Vec<TcpStream> = (0..300)
        .filter_map(|_| TcpStream::connect(&server.addr).ok())
        .collect();
    for s in &mut socks {
        let _ = s.write_all(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Half: ");
        let _ = s.set_read_timeout(Some(Duration::from_millis(10)));
    }
    let during = healthz_s(&server.addr);
    std::thread::sleep(Duration::from_secs(5));
    let closed = socks
        .iter_mut()
        .map(|s| {
            let mut b = [0u8; 256];
            // End of stream or an answer (a 408): the server gave up on it; an error other
            // than our read timeout: reset by the server.
            match s.read(&mut b) {
                Ok(0) => true,
                Ok(_answered) => true,
                Err(e) => !matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ),
            }
        })
        .filter(|&closed| closed)
        .count();
    println!(
        "half headers: {} opened, {closed} closed by the server 5 s later; /healthz {:.1} ms \
         with them open, {:.1} ms after; RSS {:.1} MB",
        socks.len(),
        during * 1e3,
        healthz_s(&server.addr) * 1e3,
        server.status_mb("VmRSS:")
    );
}

fn long_line(server: &Server) {
    let hwm_before = server.status_mb("VmHWM:");
    let body = "1.5,".repeat(50_000_000 / 4);
    let t = Instant::now();
    let mut s = TcpStream::connect(&server.addr).expect("connect");
    let _ = s.set_read_timeout(Some(Duration::from_secs(60)));
    let head = format!(
        "POST /v1/traces?rate_hz=1000 HTTP/1.1\r\nHost: {}\r\nContent-Type: text/csv\r\n\
         Content-Length: {}\r\nConnection: close\r\n\r\n",
        server.addr,
        body.len()
    );
    let _ = s.write_all(head.as_bytes());
    // The server may answer and close before the whole body is sent.
    let _ = s.write_all(body.as_bytes());
    let mut response = Vec::new();
    let _ = s.read_to_end(&mut response);
    let text = String::from_utf8_lossy(&response);
    let status = text.lines().next().unwrap_or("").to_string();
    println!(
        "long line: 50 MB single-line CSV -> {status:?}, {} response bytes, {:.2} s; peak RSS \
         {hwm_before:.1} MB before, {:.1} MB after; /healthz {:.1} ms",
        response.len(),
        t.elapsed().as_secs_f64(),
        server.status_mb("VmHWM:"),
        healthz_s(&server.addr) * 1e3
    );
}

async fn many_streams(server: &Server) {
    let start = r#"{"type":"start","rate_hz":100000,"sample_format":"f32le","model":{"phi":[0.7],"theta":[],"sigma2":1},"allan_max_m":262144}"#;
    let mut open = Vec::new();
    let (mut ready, mut full, mut other) = (0, 0, 0);
    for _ in 0..64 {
        let url = format!("ws://{}/v1/stream", server.addr);
        let Ok((mut ws, _)) = tokio_tungstenite::connect_async(url).await else {
            other += 1;
            continue;
        };
        if ws.send(Message::text(start)).await.is_err() {
            other += 1;
            continue;
        }
        match tokio::time::timeout(Duration::from_secs(10), ws.next()).await {
            Ok(Some(Ok(Message::Text(t)))) if t.contains("\"ready\"") => ready += 1,
            Ok(Some(Ok(Message::Text(t)))) if t.contains("server_full") => full += 1,
            _ => other += 1,
        }
        open.push(ws);
    }
    let health = tokio::task::spawn_blocking({
        let addr = server.addr.clone();
        move || healthz_s(&addr)
    })
    .await
    .unwrap_or(f64::NAN);
    let rss_open = server.status_mb("VmRSS:");
    for mut ws in open {
        let _ = ws.close(None).await;
    }
    tokio::time::sleep(Duration::from_secs(2)).await;
    println!(
        "64 streams, allan_max_m 2^18, no samples: {ready} ready, {full} server_full, {other} \
         other; /healthz {:.1} ms while open; RSS {rss_open:.1} MB open, {:.1} MB 2 s after \
         they closed",
        health * 1e3,
        server.status_mb("VmRSS:")
    );
}

fn main() {
    let dir = std::env::temp_dir().join(format!("driftlab-soak-{}", std::process::id()));
    let server = Server::start(&dir, &["--header-timeout-s", "3"]);
    println!(
        "idle: RSS {:.1} MB; /healthz {:.1} ms",
        server.status_mb("VmRSS:"),
        healthz_s(&server.addr) * 1e3
    );
    half_headers(&server);
    long_line(&server);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(many_streams(&server));
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}
