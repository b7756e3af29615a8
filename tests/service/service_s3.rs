//! The service with its sample objects in an S3-compatible store (`--object-store-url
//! s3://bucket/prefix`): an upload, a job, its preview and the corrected download go through
//! the bucket, the data directory holds no sample file, a corrupted object is refused without
//! naming the store, and deleting removes the objects.
//!
//! Runs when `DRIFTLAB_TEST_S3_URL` names a bucket (`s3://bucket/prefix`, reached through the
//! standard `AWS_*` variables, as the server itself reaches it); each test works under a
//! prefix of its own. Without the variable it prints `not run: ...` and passes; with it, an
//! unreachable store fails the test. References: the expected samples and checksums are the
//! test's own inputs and SHA-256 of their bytes; the compensated trace is what the library's
//! pipeline gives for the same trace.

use crate::service_support as support;

use std::sync::Arc;

use driftlab::analysis::pipeline::{self, Control, Options};
use driftlab::trace::{Format, Source, Trace, Unit};
use futures_util::StreamExt;
use object_store::aws::AmazonS3Builder;
use object_store::path::Path as Key;
use object_store::{ObjectStore, ObjectStoreExt};
use serde_json::Value;
use support::*;

/// The variable that makes these tests run (and a missing store a failure).
pub const S3_URL_VAR: &str = "DRIFTLAB_TEST_S3_URL";

/// `s3://bucket/prefix` of a fresh prefix under [`S3_URL_VAR`], with the bucket and the
/// prefix; `None` after the "not run" line when the variable is not set.
fn fresh_prefix(tag: &str) -> Option<(String, String, String)> {
    let Some(base) = std::env::var(S3_URL_VAR)
        .ok()
        .filter(|u| !u.trim().is_empty())
    else {
        eprintln!(
            "not run: no S3 store ({S3_URL_VAR}=s3://bucket/prefix and the AWS_* variables \
             name one)"
        );
        return None;
    };
    let rest = base
        .trim()
        .strip_prefix("s3://")
        .unwrap_or_else(|| panic!("{S3_URL_VAR} must be s3://bucket/prefix, got {base}"));
    let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
    let prefix = format!(
        "{}/{tag}-{}",
        prefix.trim_matches('/'),
        uuid::Uuid::now_v7().simple()
    );
    let prefix = prefix.trim_start_matches('/').to_string();
    Some((
        format!("s3://{bucket}/{prefix}"),
        bucket.to_string(),
        prefix,
    ))
}

/// The bucket itself, as the test sees it (the same `AWS_*` variables as the server).
fn bucket(name: &str) -> Arc<dyn ObjectStore> {
    Arc::new(
        AmazonS3Builder::from_env()
            .with_bucket_name(name)
            .build()
            .expect("S3 client"),
    )
}

/// The keys under `prefix`.
async fn keys(store: &Arc<dyn ObjectStore>, prefix: &str) -> Vec<String> {
    let mut listing = store.list(Some(&Key::from(prefix)));
    let mut out = Vec::new();
    while let Some(meta) = listing.next().await {
        out.push(meta.expect("list").location.to_string());
    }
    out.sort();
    out
}

async fn download(srv: &TestServer, path: &str) -> Vec<u8> {
    let resp = srv.get(path).await;
    assert_eq!(resp.status(), 200, "{path}");
    resp.bytes().await.expect("bytes").to_vec()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn uploads_jobs_and_downloads_go_through_an_s3_bucket() {
    let Some((url, bucket_name, prefix)) = fresh_prefix("service") else {
        return;
    };
    let store = bucket(&bucket_name);
    let srv = TestServer::with(|c| c.object_store_url = Some(url.clone())).await;

    // A small raw upload (one PUT) to analyse, a 9.6 MB one (a multipart upload) to read back.
    let samples = ar1(20_000, 3);
    let trace = srv.upload_f64(&samples, 1000.0, "s3.f64").await;
    let trace_id = trace["id"].as_str().expect("id").to_string();
    assert_eq!(trace["checksum_sha256"], &*sha256_hex(&f64_bytes(&samples)));
    let big = ar1(1_200_000, 4);
    let big_trace = srv.upload_f64(&big, 1000.0, "big.f64").await;
    let big_id = big_trace["id"].as_str().expect("id").to_string();
    let back = download(&srv, &format!("/v1/traces/{big_id}/samples?format=f64")).await;
    assert_eq!(back, f64_bytes(&big), "the multipart object reads back");

    let job = srv.submit(&trace_id).await;
    let job_id = job["id"].as_str().expect("id").to_string();
    let done = srv.wait_job(&job_id).await;
    assert_eq!(done["status"], "done", "{done}");
    let expected = pipeline::run(
        &Trace {
            samples: samples.clone(),
            rate_hz: 1000.0,
            unit: Unit::Nm,
            scale_nm_per_v: None,
            source: Source {
                format: Some(Format::F64),
                column: None,
                name: Some("s3.f64".into()),
            },
        },
        &Options::default(),
        &Control::none(),
    )
    .expect("library run");
    let corrected = download(&srv, &format!("/v1/jobs/{job_id}/corrected?format=f64")).await;
    assert_eq!(parse_f64(&corrected), expected.compensated, "bit for bit");
    let preview: Value = srv
        .get(&format!("/v1/jobs/{job_id}/preview?points=100"))
        .await
        .json()
        .await
        .expect("preview");
    assert_eq!(preview["raw"]["min_nm"].as_array().map(Vec::len), Some(100));
    assert_eq!(
        preview["compensated"]["max_nm"].as_array().map(Vec::len),
        Some(100)
    );

    // The objects are in the bucket under the layout's keys, none in the data directory.
    let mut expected_keys = vec![
        format!("{prefix}/results/{job_id}.f64"),
        format!("{prefix}/traces/{trace_id}.f64"),
        format!("{prefix}/traces/{big_id}.f64"),
    ];
    expected_keys.sort();
    assert_eq!(keys(&store, &prefix).await, expected_keys);
    assert!(!srv.dir.join("traces").exists() && !srv.dir.join("results").exists());

    // A corrupted object: the download is a 500 and the job a failure, neither naming the
    // store, the bucket or the endpoint.
    let key = Key::from(format!("{prefix}/traces/{trace_id}.f64"));
    let mut bytes = f64_bytes(&samples);
    bytes[0] ^= 0xff;
    store.put(&key, bytes.into()).await.expect("corrupt");
    let r = srv.get(&format!("/v1/traces/{trace_id}/samples")).await;
    assert_eq!(r.status(), 500);
    let body = r.text().await.expect("body");
    let failed = srv.submit(&trace_id).await;
    let failed = srv
        .wait_job(failed["id"].as_str().expect("id"))
        .await
        .to_string();
    assert!(failed.contains("corrupted"), "{failed}");
    let endpoint = std::env::var("AWS_ENDPOINT_URL")
        .or_else(|_| std::env::var("AWS_ENDPOINT"))
        .unwrap_or_else(|_| "amazonaws.com".into());
    for text in [&body, &failed] {
        for secret in [&url, &bucket_name, &endpoint] {
            assert!(!text.contains(secret.as_str()), "{secret} shown: {text}");
        }
    }

    // Purging the job and deleting the traces removes their objects (the failed job's
    // trace first loses its jobs).
    let r = srv.delete(&format!("/v1/jobs/{job_id}?purge=true")).await;
    assert_eq!(r.status(), 204);
    let r = srv.delete(&format!("/v1/traces/{big_id}")).await;
    assert_eq!(r.status(), 204);
    assert_eq!(
        keys(&store, &prefix).await,
        vec![format!("{prefix}/traces/{trace_id}.f64")]
    );
    srv.stop().await;
    store
        .delete(&key)
        .await
        .expect("remove the test's last object");
}

/// Two replicas (PostgreSQL and one bucket, each with a data directory of its own): an
/// upload through one is analysed through the other and its compensated trace served by
/// the first, read from the bucket.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_replicas_share_one_bucket() {
    let Some((url, bucket_name, prefix)) = fresh_prefix("replicas") else {
        return;
    };
    let Some(schema) = TestSchema::create().await else {
        return;
    };
    let db = schema.url();
    let args = [
        "--database-url",
        db.as_str(),
        "--object-store-url",
        url.as_str(),
        "--workers",
        "1",
        "--job-poll-s",
        "0.2",
        "--shutdown-grace-s",
        "1",
    ];
    let (dir_a, dir_b) = (temp_dir("s3-a"), temp_dir("s3-b"));
    let (a, b) = (Spawned::start(&dir_a, &args), Spawned::start(&dir_b, &args));
    let c = client();

    let samples = ar1(20_000, 21);
    let r = c
        .post(format!("{}/v1/traces?rate_hz=1000&name=shared.f64", a.base))
        .header("content-type", "application/octet-stream")
        .body(f64_bytes(&samples))
        .send()
        .await
        .expect("upload");
    assert_eq!(r.status(), 201);
    let trace: Value = r.json().await.expect("json");
    let trace_id = trace["id"].as_str().expect("id").to_string();
    let r = c
        .post(format!("{}/v1/jobs", b.base))
        .json(&serde_json::json!({ "trace_id": trace_id }))
        .send()
        .await
        .expect("submit");
    assert_eq!(r.status(), 202);
    let job: Value = r.json().await.expect("json");
    let job_id = job["id"].as_str().expect("id").to_string();
    let done = wait_job(&c, &b.base, &job_id, std::time::Duration::from_secs(120)).await;
    assert_eq!(done["status"], "done", "{done}");
    for base in [&a.base, &b.base] {
        let r = c
            .get(format!("{base}/v1/jobs/{job_id}/corrected?format=f64"))
            .send()
            .await
            .expect("corrected");
        assert_eq!(r.status(), 200, "through {base}");
        assert_eq!(
            parse_f64(&r.bytes().await.expect("bytes")).len(),
            samples.len()
        );
    }
    for dir in [&dir_a, &dir_b] {
        assert!(!dir.join("traces").exists(), "no sample files in {dir:?}");
    }
    let store = bucket(&bucket_name);
    let mut expected = vec![
        format!("{prefix}/results/{job_id}.f64"),
        format!("{prefix}/traces/{trace_id}.f64"),
    ];
    expected.sort();
    assert_eq!(keys(&store, &prefix).await, expected);
    drop((a, b));
    for key in expected {
        store.delete(&Key::from(key)).await.expect("clean up");
    }
}
