//! Shared helpers of the live-stream tests: a server on a loopback port and a small client.
#![allow(dead_code)]

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use axum::serve::ListenerExt;
use driftlab::api::stream::{JobModels, StreamConfig, StreamHub, router, set_nodelay};
use futures_util::{SinkExt, StreamExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream, connect_async_with_config};

/// The paper's eq. 2 model as an explicit `model` field.
pub const PAPER_MODEL: &str =
    r#"{"phi":[0.7358,0.01263],"theta":[0.1592],"sigma2":66.514614584784}"#;

/// A start message for f64 frames with the paper's model.
pub fn explicit_start() -> String {
    format!(
        r#"{{"type":"start","rate_hz":100000,"sample_format":"f64le","model":{PAPER_MODEL},"allan_max_m":1024}}"#
    )
}

/// Serves the stream router on 127.0.0.1 (random port).
pub async fn serve(
    config: StreamConfig,
    jobs: Option<Arc<dyn JobModels>>,
) -> (SocketAddr, Arc<StreamHub>) {
    let hub = StreamHub::new(config, jobs);
    let app: axum::Router = router(hub.clone());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .expect("bind");
    let addr = listener.local_addr().expect("addr");
    tokio::spawn(async move {
        let _ = axum::serve(listener.tap_io(set_nodelay), app).await;
    });
    (addr, hub)
}

/// A WebSocket client with helpers that fail the test on a timeout.
pub struct Client {
    pub ws: WebSocketStream<MaybeTlsStream<TcpStream>>,
}

const WAIT: Duration = Duration::from_secs(20);

impl Client {
    pub async fn connect(addr: SocketAddr) -> Client {
        let (ws, _) = connect_async_with_config(format!("ws://{addr}/v1/stream"), None, true)
            .await
            .expect("connect");
        Client { ws }
    }

    pub async fn text(&mut self, s: &str) {
        self.ws.send(Message::text(s)).await.expect("send text");
    }

    pub async fn binary(&mut self, b: Vec<u8>) {
        self.ws.send(Message::binary(b)).await.expect("send binary");
    }

    pub async fn f64s(&mut self, x: &[f64]) {
        self.binary(x.iter().flat_map(|v| v.to_le_bytes()).collect())
            .await;
    }

    /// The next message (fails after 20 s).
    pub async fn next(&mut self) -> Option<Message> {
        match tokio::time::timeout(WAIT, self.ws.next()).await {
            Ok(Some(Ok(m))) => Some(m),
            Ok(_) => None,
            Err(_) => panic!("no message within {WAIT:?}"),
        }
    }

    /// The next JSON text message of `kind`, skipping `stats`.
    pub async fn json(&mut self, kind: &str) -> serde_json::Value {
        loop {
            match self.next().await {
                Some(Message::Text(t)) => {
                    let v: serde_json::Value = serde_json::from_str(t.as_str()).expect("json");
                    if v["type"] == kind {
                        return v;
                    }
                    assert_eq!(v["type"], "stats", "unexpected message {v}");
                }
                other => panic!("expected a {kind} message, got {other:?}"),
            }
        }
    }

    /// The next binary reply as f64 samples, skipping `stats`.
    pub async fn reply_f64(&mut self) -> Vec<f64> {
        loop {
            match self.next().await {
                Some(Message::Binary(b)) => {
                    return b
                        .chunks_exact(8)
                        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                        .collect();
                }
                Some(Message::Text(t)) => {
                    let v: serde_json::Value = serde_json::from_str(t.as_str()).expect("json");
                    assert_eq!(v["type"], "stats", "unexpected message {v}");
                }
                other => panic!("expected a binary reply, got {other:?}"),
            }
        }
    }

    /// Reads to the error message and the close frame; returns (error, close code).
    pub async fn error_and_close(&mut self) -> (serde_json::Value, u16) {
        let err = self.json("error").await;
        loop {
            match self.next().await {
                Some(Message::Close(Some(frame))) => return (err, u16::from(frame.code)),
                Some(Message::Close(None)) | None => panic!("closed without a close code"),
                Some(_) => {}
            }
        }
    }
}

/// Sends `start` (explicit paper model) and waits for `ready`.
pub async fn started(addr: SocketAddr) -> Client {
    let mut c = Client::connect(addr).await;
    c.text(&explicit_start()).await;
    let ready = c.json("ready").await;
    assert_eq!(ready["model_name"], "ARMA(2,1)");
    c
}

/// A seeded test series around a level of 5 nm.
pub fn samples(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut x1 = 0.0;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let u = (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            x1 = 0.8 * x1 + 20.0 * u;
            5.0 + x1
        })
        .collect()
}

/// Standard normal draws: Box-Muller on SplitMix64 uniforms (seeded).
pub struct Normal {
    state: u64,
    spare: Option<f64>,
}

impl Normal {
    pub fn new(seed: u64) -> Normal {
        Normal {
            state: seed,
            spare: None,
        }
    }

    fn uniform(&mut self) -> f64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        // In (0, 1]: the logarithm below stays finite.
        (((z ^ (z >> 31)) >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }

    pub fn next(&mut self) -> f64 {
        if let Some(v) = self.spare.take() {
            return v;
        }
        let (u1, u2) = (self.uniform(), self.uniform());
        let r = (-2.0 * u1.ln()).sqrt();
        let a = 2.0 * std::f64::consts::PI * u2;
        self.spare = Some(r * a.sin());
        r * a.cos()
    }
}

/// A trapped bead with drift: `y = level + d + b + e` with the bead `b` an AR(1) of
/// coefficient `phi` and standard deviation `bead_sd` nm, the drift `d` a random walk from 0
/// with increment variance `q_level` nm^2 per sample, and white noise `e` of `noise_sd` nm.
/// Returns (y, level + d), seeded.
pub fn drifting_bead(
    n: usize,
    seed: u64,
    level: f64,
    phi: f64,
    bead_sd: f64,
    q_level: f64,
    noise_sd: f64,
) -> (Vec<f64>, Vec<f64>) {
    let mut g = Normal::new(seed);
    let shock = bead_sd * (1.0 - phi * phi).sqrt();
    let mut b = bead_sd * g.next();
    let mut d = 0.0;
    let mut y = Vec::with_capacity(n);
    let mut truth = Vec::with_capacity(n);
    for _ in 0..n {
        y.push(level + d + b + noise_sd * g.next());
        truth.push(level + d);
        b = phi * b + shock * g.next();
        d += q_level.sqrt() * g.next();
    }
    (y, truth)
}

/// Splits `n` samples into frames of 1..=`most` groups of `group` samples (seeded).
pub fn random_frames(
    n: usize,
    group: usize,
    most: usize,
    seed: u64,
) -> Vec<std::ops::Range<usize>> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut frames = Vec::new();
    let mut at = 0;
    while at < n {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        let len = (1 + (s % most as u64) as usize) * group;
        let end = (at + len).min(n);
        frames.push(at..end);
        at = end;
    }
    frames
}
