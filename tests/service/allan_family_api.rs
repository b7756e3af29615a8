//! `allan.deviations` through the REST API: an unknown name and taus that leave no term for
//! one deviation are refused at submission with a 422 naming the reason; a job asking for
//! the whole family carries each deviation before and after compensation, and a job with
//! the default options carries no `family` at all.

use crate::service_support as support;

use serde_json::{Value, json};
use support::*;

async fn report(srv: &TestServer, job: &Value) -> Value {
    let id = job["id"].as_str().expect("id");
    let done = srv.wait_job(id).await;
    assert_eq!(done["status"], "done", "{done}");
    let r = srv.get(&format!("/v1/jobs/{id}/result")).await;
    assert_eq!(r.status(), 200);
    r.json().await.expect("report json")
}

async fn submit(srv: &TestServer, trace_id: &Value, options: Value) -> reqwest::Response {
    srv.client
        .post(srv.url("/v1/jobs"))
        .json(&json!({ "trace_id": trace_id, "options": options }))
        .send()
        .await
        .expect("submit")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_deviations_are_422_naming_the_reason() {
    let srv = TestServer::start().await;
    let t = srv.upload_f64(&ar1(3000, 3), 100.0, "family").await;
    let r = submit(
        &srv,
        &t["id"],
        json!({ "allan": { "deviations": ["adev", "xdev"] } }),
    )
    .await;
    assert_problem(r, 422, &["xdev", "allan.deviations", "mdev", "totdev"]).await;
    let r = submit(&srv, &t["id"], json!({ "allan": { "deviations": [] } })).await;
    assert_problem(r, 422, &["allan.deviations"]).await;
    // 1400 leaves 3001 - 2800 = 201 Allan terms but none of the Hadamard deviation.
    let r = submit(
        &srv,
        &t["id"],
        json!({ "allan": { "deviations": ["adev", "hdev"], "taus": [1, 1400] } }),
    )
    .await;
    assert_problem(r, 422, &["allan.taus", "1400", "hdev"]).await;
    let r = submit(
        &srv,
        &t["id"],
        json!({ "allan": { "deviations": ["adev"], "taus": [1, 1400] } }),
    )
    .await;
    assert_eq!(r.status(), 202);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_report_carries_each_deviation_before_and_after() {
    let srv = TestServer::start().await;
    let t = srv.upload_f64(&ar1(20_000, 4), 1000.0, "family").await;
    let all = ["adev", "mdev", "hdev", "tdev", "totdev"];
    let r = submit(&srv, &t["id"], json!({ "allan": { "deviations": all } })).await;
    assert_eq!(r.status(), 202);
    let job: Value = r.json().await.expect("json");
    let full = report(&srv, &job).await;
    let allan = &full["allan"];
    let family = allan["family"].as_array().expect("family");
    let names: Vec<&str> = family
        .iter()
        .map(|f| f["deviation"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["mdev", "hdev", "tdev", "totdev"]);
    for f in family {
        for side in ["before", "after"] {
            let points = f[side]["points"].as_array().expect("points");
            assert!(!points.is_empty());
            for p in points {
                let (lo, dev, hi) = (
                    p["lower"].as_f64().unwrap(),
                    p["deviation"].as_f64().unwrap(),
                    p["upper"].as_f64().unwrap(),
                );
                assert!(lo > 0.0 && lo < dev && dev < hi, "{}: {p}", f["deviation"]);
            }
        }
    }
    assert_eq!(full["options"]["allan"]["deviations"], json!(all));

    let plain = srv.submit(t["id"].as_str().unwrap()).await;
    let plain = report(&srv, &plain).await;
    assert!(plain["allan"].get("family").is_none());
    assert!(plain["options"]["allan"].get("deviations").is_none());
    assert_eq!(plain["allan"]["before"], allan["before"]);
}
