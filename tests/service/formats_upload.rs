//! TDMS and HDF5 uploads through `POST /v1/traces` (raw body with its content type, and a
//! browser's multipart form), on the fixtures written by npTDMS and h5py
//! (tests/data/formats): the stored samples are bit-identical to what those tools read back;
//! truncated, hostile or wrongly addressed files get a 422 problem+json naming the problem.
//! Also `driftlab analyze file.tdms --column GROUP/CHANNEL` end to end.

use std::process::Command;

use serde_json::Value;

use super::service_support::{TestServer, assert_problem, fixture, npy_f64, parse_f64, post_trace};

async fn stored_samples(srv: &TestServer, id: &str) -> Vec<f64> {
    let resp = srv
        .get(&format!("/v1/traces/{id}/samples?format=f64"))
        .await;
    assert_eq!(resp.status(), 200);
    parse_f64(&resp.bytes().await.expect("bytes"))
}

fn same_bits(got: &[f64], want: &[f64]) -> bool {
    got.len() == want.len()
        && got
            .iter()
            .zip(want)
            .all(|(a, b)| a.to_bits() == b.to_bits())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tdms_upload_stores_the_chosen_channel() {
    let srv = TestServer::start().await;
    let resp = post_trace(
        &srv,
        "?column=QPD/y",
        "application/x-tdms",
        fixture("qpd.tdms"),
    )
    .await;
    assert_eq!(resp.status(), 201);
    let info: Value = resp.json().await.expect("json");
    assert_eq!(info["format"], "tdms");
    assert_eq!(info["column"], "QPD/y");
    assert_eq!(info["samples"], 4096);
    assert_eq!(info["rate_hz"], 1.0 / 1e-5);
    let got = stored_samples(&srv, info["id"].as_str().unwrap()).await;
    assert!(same_bits(&got, &npy_f64("qpd__QPD__y.npy")));

    // With the reference bead subtracted, by query parameter.
    let resp = post_trace(
        &srv,
        "?column=QPD/x&reference_column=Reference/x",
        "application/x-tdms",
        fixture("qpd.tdms"),
    )
    .await;
    assert_eq!(resp.status(), 201);
    let info: Value = resp.json().await.expect("json");
    let got = stored_samples(&srv, info["id"].as_str().unwrap()).await;
    let (x, r) = (npy_f64("qpd__QPD__x.npy"), npy_f64("qpd__Reference__x.npy"));
    let want: Vec<f64> = x.iter().zip(&r).map(|(a, b)| a - b).collect();
    assert!(same_bits(&got, &want));
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_hdf5_form_upload_stores_the_chosen_dataset() {
    let srv = TestServer::start().await;
    let form = reqwest::multipart::Form::new()
        .text("column", "Force HF/Force 1y")
        .part(
            "file",
            reqwest::multipart::Part::bytes(fixture("bluelake_chunked.h5"))
                .file_name("bluelake_chunked.h5")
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
    assert_eq!(info["format"], "hdf5");
    assert_eq!(info["rate_hz"], 78125.0);
    let got = stored_samples(&srv, info["id"].as_str().unwrap()).await;
    assert!(same_bits(
        &got,
        &npy_f64("bluelake_chunked__Force HF__Force 1y.npy")
    ));

    let resp = post_trace(
        &srv,
        "?column=Force%201x",
        "application/x-hdf5",
        fixture("bluelake.h5"),
    )
    .await;
    assert_eq!(resp.status(), 201);
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_instrument_files_are_422_problems() {
    let srv = TestServer::start().await;
    let tdms = fixture("qpd.tdms");
    let resp = post_trace(
        &srv,
        "?column=QPD/x",
        "application/x-tdms",
        tdms[..5000].to_vec(),
    )
    .await;
    let p = assert_problem(resp, 422, &["truncated"]).await;
    assert_eq!(p["reason"], "truncated");

    // A lead-in claiming an exabyte of data after it.
    let mut hostile = tdms[..28].to_vec();
    hostile[12..20].copy_from_slice(&(1u64 << 60).to_le_bytes());
    let resp = post_trace(&srv, "", "application/x-tdms", hostile).await;
    assert_problem(resp, 422, &["truncated"]).await;

    let resp = post_trace(&srv, "?column=QPD/z", "application/x-tdms", tdms.clone()).await;
    assert_problem(resp, 422, &["QPD/x, QPD/y, QPD/sum, Reference/x"]).await;

    let h5 = fixture("bluelake.h5");
    let resp = post_trace(
        &srv,
        "?column=Force%201x",
        "application/x-hdf5",
        h5[..3000].to_vec(),
    )
    .await;
    assert_problem(resp, 422, &["hdf5"]).await;
    let resp = post_trace(
        &srv,
        "?column=Force%201x",
        "application/x-hdf5",
        b"\x89HDF\r\n\x1a\n".to_vec(),
    )
    .await;
    assert_problem(resp, 422, &["hdf5"]).await;
    srv.stop().await;
}

#[test]
fn the_cli_analyses_a_tdms_channel() {
    let out = Command::new(env!("CARGO_BIN_EXE_driftlab"))
        .args([
            "analyze",
            "tests/data/formats/qpd.tdms",
            "--column",
            "QPD/x",
        ])
        .output()
        .expect("run driftlab");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: Value = serde_json::from_slice(&out.stdout).expect("report is JSON");
    let trace = &report["trace"];
    assert_eq!(trace["rate_hz"], 1.0 / 1e-5, "{trace}");
    assert_eq!(trace["samples"], 4096, "{trace}");
    assert_eq!(trace["source"]["format"], "tdms", "{trace}");
    assert_eq!(trace["source"]["column"], "QPD/x", "{trace}");

    let out = Command::new(env!("CARGO_BIN_EXE_driftlab"))
        .args(["analyze", "tests/data/formats/qpd.tdms", "--column", "nope"])
        .output()
        .expect("run driftlab");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("QPD/x, QPD/y, QPD/sum, Reference/x"), "{err}");
}
