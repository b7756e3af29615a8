//! A minimal live-stream client, to start a lab integration from.
//!
//! ```text
//! cargo run --release --example stream_client -- TRACE.f32 [URL] [RATE_HZ]
//! ```
//! Streams a raw little-endian f32 file of positions in nm (default rate 100 kHz) to
//! `/v1/stream` (default `ws://127.0.0.1:8080/v1/stream`; `DRIFTLAB_API_TOKEN` is sent as a
//! bearer token when set) with `"model": "auto"`, writes the compensated samples to
//! `TRACE.f32.compensated.f32`, and prints the model, throughput and round-trip percentiles.
//!
//! The protocol in short (all of it is in `docs/stream.md`): one `start` text message, then
//! binary frames; each frame gets exactly one reply of the same length, in order. With `auto`
//! the replies to the first frames (the warm-up) arrive only after `ready`, so the sender must
//! not wait for replies: here a sender task and this reading loop run side by side.
//! `driftlab stream` is the full-featured version (any trace format, pacing, explicit models).

use std::time::Instant;

use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::connect_async_with_config;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

const FRAME: usize = 4096;

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let path = args
        .next()
        .ok_or("usage: stream_client TRACE.f32 [URL] [RATE_HZ]")?;
    let url = args
        .next()
        .unwrap_or_else(|| "ws://127.0.0.1:8080/v1/stream".into());
    let rate_hz: f64 = args.next().map_or(Ok(100_000.0), |r| r.parse())?;
    let bytes = std::fs::read(&path)?;
    if bytes.len() % 4 != 0 {
        return Err(format!("{path}: not a whole number of f32 samples").into());
    }

    let mut request = url.as_str().into_client_request()?;
    if let Ok(token) = std::env::var("DRIFTLAB_API_TOKEN") {
        request
            .headers_mut()
            .insert("authorization", format!("Bearer {token}").parse()?);
    }
    // Nagle off (the last argument), so no frame waits for the previous one's ACK.
    let (ws, _) = connect_async_with_config(request, None, true).await?;
    let (mut sink, mut source) = ws.split();
    let start = serde_json::json!({
        "type": "start", "rate_hz": rate_hz, "unit": "nm", "sample_format": "f32le",
        "model": "auto", "warmup_samples": 100_000,
    });
    sink.send(Message::text(start.to_string())).await?;

    // Sender: every frame as fast as TCP takes it, then stop. Frames are whole f32 samples.
    let frames: Vec<Vec<u8>> = bytes.chunks(FRAME * 4).map(<[u8]>::to_vec).collect();
    let count = frames.len();
    let t0 = Instant::now();
    let (sent_tx, mut sent_rx) = tokio::sync::mpsc::unbounded_channel::<Instant>();
    let sender = tokio::spawn(async move {
        for f in frames {
            // The send time of frame k, to time its reply k.
            let _ = sent_tx.send(Instant::now());
            sink.send(Message::binary(f)).await?;
        }
        sink.send(Message::text(r#"{"type":"stop"}"#)).await?;
        Ok::<_, tokio_tungstenite::tungstenite::Error>(sink)
    });

    // Reader: replies in order, plus the text messages.
    let mut out = Vec::with_capacity(bytes.len());
    let mut round_trips = Vec::with_capacity(count);
    while let Some(msg) = source.next().await {
        match msg? {
            Message::Binary(reply) => {
                if let Some(sent) = sent_rx.recv().await {
                    round_trips.push(sent.elapsed().as_secs_f64());
                }
                out.extend_from_slice(&reply);
            }
            Message::Text(text) => {
                let m: serde_json::Value = serde_json::from_str(text.as_str())?;
                match m["type"].as_str() {
                    Some("ready") => println!("model {} {}", m["model_name"], m["model"]),
                    Some("summary") => println!(
                        "variance {} -> {} nm^2",
                        m["stats"]["variance_in_nm2"], m["stats"]["variance_out_nm2"]
                    ),
                    Some("error") => return Err(format!("server: {}", m["message"]).into()),
                    _ => {}
                }
            }
            Message::Close(_) => break,
            _ => {}
        }
    }
    let elapsed = t0.elapsed().as_secs_f64();
    let _sink = sender.await??;
    let samples = out.len() / 4;
    // Percentiles over the frames after the warm-up (whose replies waited for `ready`).
    let mut rtt: Vec<f64> = round_trips
        .iter()
        .copied()
        .skip(100_000usize.div_ceil(FRAME))
        .collect();
    rtt.sort_by(f64::total_cmp);
    let pct = |q: f64| rtt.get(((q * rtt.len() as f64) as usize).min(rtt.len().saturating_sub(1)));
    println!(
        "{samples} samples in {count} frames, {elapsed:.2} s: {:.2} M samples/s; round trip p50 {:.2} ms, p99 {:.2} ms",
        samples as f64 / elapsed / 1e6,
        pct(0.5).map_or(f64::NAN, |v| v * 1e3),
        pct(0.99).map_or(f64::NAN, |v| v * 1e3),
    );
    std::fs::write(format!("{path}.compensated.f32"), out)?;
    Ok(())
}
