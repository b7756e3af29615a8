//! The dashboard's routes over real HTTP: the page and its assets (content types, cache
//! headers, ETag revalidation), `POST /v1/simulate` (stored samples equal the library's
//! simulation of the same preset and seed), `GET /v1/jobs/{id}/preview` (min/max envelopes
//! equal a direct computation on the downloaded samples) and their problem+json errors.

use crate::service_support;

use std::time::Duration;

use driftlab::analysis::simulate::{paper_preset_with, simulate_bead};
use serde_json::{Value, json};
use service_support::{TestServer, assert_problem, parse_f64, wait_job};

async fn simulate(s: &TestServer, samples: u64, seed: u64) -> Value {
    let resp = s
        .client
        .post(format!("{}/v1/simulate", s.base))
        .json(&json!({"preset": "paper", "samples": samples, "seed": seed}))
        .send()
        .await
        .expect("simulate");
    assert_eq!(resp.status(), 201);
    assert!(resp.headers().get("location").is_some());
    resp.json().await.expect("json")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn page_and_assets_are_served_with_types_caching_and_etags() {
    let s = TestServer::start().await;
    let resp = s
        .client
        .get(format!("{}/", s.base))
        .send()
        .await
        .expect("get /");
    assert_eq!(resp.status(), 200);
    let h = resp.headers().clone();
    assert_eq!(h["content-type"], "text/html; charset=utf-8");
    assert_eq!(h["cache-control"], "no-cache");
    assert!(
        h["content-security-policy"]
            .to_str()
            .expect("csp")
            .contains("default-src 'self'")
    );
    let etag = h["etag"].to_str().expect("etag").to_string();
    assert!(etag.starts_with('"') && etag.ends_with('"'));
    let page = resp.text().await.expect("page");
    // The page names its versioned assets; each is served with its type and a long cache.
    let start = page.find("/assets/").expect("asset link");
    let version: String = page[start + 8..]
        .chars()
        .take_while(|c| *c != '/')
        .collect();
    // Every asset the page links (the entry module, the preloaded modules, the stylesheet,
    // the icon) and every module those modules import.
    let mut names: Vec<String> = page
        .match_indices(&format!("/assets/{version}/"))
        .map(|(i, m)| {
            let rest = &page[i + m.len()..];
            rest[..rest.find('"').expect("end of link")].to_string()
        })
        .collect();
    for name in ["app.js", "plot.js", "style.css", "favicon.svg"] {
        assert!(names.iter().any(|n| n == name), "the page links {name}");
    }
    let mut i = 0;
    while i < names.len() {
        let name = names[i].clone();
        i += 1;
        let ty = match name.rsplit('.').next() {
            Some("js") => "text/javascript; charset=utf-8",
            Some("css") => "text/css; charset=utf-8",
            Some("svg") => "image/svg+xml",
            other => panic!("unexpected asset type {other:?} of {name}"),
        };
        let url = format!("{}/assets/{version}/{name}", s.base);
        let r = s.client.get(&url).send().await.expect("asset");
        assert_eq!(r.status(), 200, "{name}");
        assert_eq!(r.headers()["content-type"], ty, "{name}");
        assert_eq!(
            r.headers()["cache-control"],
            "public, max-age=31536000, immutable"
        );
        let tag = r.headers()["etag"].to_str().expect("etag").to_string();
        if ty.starts_with("text/javascript") {
            let text = r.text().await.expect("module");
            for (j, m) in text.match_indices(" from './") {
                let rest = &text[j + m.len()..];
                let import = rest[..rest.find('\'').expect("end of import")].to_string();
                if !names.contains(&import) {
                    names.push(import);
                }
            }
        }
        let again = s
            .client
            .get(&url)
            .header("if-none-match", &tag)
            .send()
            .await
            .expect("revalidate");
        assert_eq!(again.status(), 304, "{name}");
        assert!(again.bytes().await.expect("body").is_empty());
        // Under another version the same file is served, but never pinned in a cache.
        let old = s
            .client
            .get(format!("{}/assets/0000000000000000/{name}", s.base))
            .send()
            .await
            .expect("old");
        assert_eq!(old.headers()["cache-control"], "no-cache");
    }
    let again = s
        .client
        .get(format!("{}/", s.base))
        .header("if-none-match", &etag)
        .send()
        .await
        .expect("revalidate");
    assert_eq!(again.status(), 304);
    let missing = s
        .client
        .get(format!("{}/assets/{version}/jquery.js", s.base))
        .send()
        .await
        .expect("missing");
    assert_problem(missing, 404, &["jquery.js"]).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn simulate_stores_the_presets_samples() {
    let s = TestServer::start().await;
    let trace = simulate(&s, 50_000, 11).await;
    assert_eq!(trace["samples"], 50_000);
    assert_eq!(trace["rate_hz"], 100_000.0);
    assert_eq!(trace["unit"], "nm");
    let id = trace["id"].as_str().expect("id");
    let bytes = s
        .client
        .get(format!("{}/v1/traces/{id}/samples?format=f64", s.base))
        .send()
        .await
        .expect("samples")
        .bytes()
        .await
        .expect("bytes");
    let stored = parse_f64(&bytes);
    let direct = simulate_bead(&paper_preset_with(50_000, 11)).expect("simulate");
    assert_eq!(stored, direct);
    // Default length and seed.
    let resp = s
        .client
        .post(format!("{}/v1/simulate", s.base))
        .json(&json!({"preset": "paper"}))
        .send()
        .await
        .expect("default");
    assert_eq!(resp.status(), 201);
    let t: Value = resp.json().await.expect("json");
    assert_eq!(t["samples"], 1_000_000);
    assert!(t["name"].as_str().expect("name").contains("seed2014"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn simulate_refuses_bad_requests_with_problems() {
    let s = TestServer::start().await;
    let post = |body: Value| {
        s.client
            .post(format!("{}/v1/simulate", s.base))
            .json(&body)
            .send()
    };
    // Each bad body and what its problem must name. The seed is the schema's int64, so 2^63
    // is out of range; a fraction or a negative number is not a whole number.
    let cases = [
        (
            json!({"preset": "paper", "samples": 0}),
            &["samples", "between 20 and"][..],
        ),
        // Fewer than an upload may have: such a trace could not be analysed.
        (
            json!({"preset": "paper", "samples": 19}),
            &["samples", "between 20 and", "got 19"][..],
        ),
        (
            json!({"preset": "paper", "samples": 20_000_000}),
            &["20000000"][..],
        ),
        (json!({"preset": "lab"}), &["lab"][..]),
        (json!({"preset": "paper", "rate": 5}), &["rate"][..]),
        (
            json!({"preset": "paper", "samples": 1000, "seed": 9_223_372_036_854_775_808_u64}),
            &["seed", "whole number"][..],
        ),
        (
            json!({"preset": "paper", "samples": 1000.5}),
            &["samples", "whole number"][..],
        ),
        (
            json!({"preset": "paper", "samples": 1000, "seed": -1}),
            &["seed", "whole number"][..],
        ),
    ];
    for (body, words) in cases {
        let r = post(body).await.expect("simulate");
        assert_problem(r, 422, words).await;
    }
}

/// JSON Schema's `integer` admits a number with a zero fraction; so does the API.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn simulate_takes_whole_numbers_written_as_floats() {
    let s = TestServer::start().await;
    let resp = s
        .client
        .post(format!("{}/v1/simulate", s.base))
        .json(&json!({"preset": "paper", "samples": 2000.0, "seed": 5.0}))
        .send()
        .await
        .expect("float fields");
    assert_eq!(resp.status(), 201);
    let t: Value = resp.json().await.expect("json");
    assert_eq!(t["samples"], 2000);
    assert!(t["name"].as_str().expect("name").contains("seed5-"));
}

/// Min and max of each `per`-sample chunk of `xs[start..end]`.
fn naive(xs: &[f64], start: usize, end: usize, per: usize) -> (Vec<f64>, Vec<f64>) {
    let chunks = xs[start..end].chunks(per);
    let lo = chunks
        .clone()
        .map(|c| c.iter().copied().fold(f64::INFINITY, f64::min))
        .collect();
    let hi = chunks
        .map(|c| c.iter().copied().fold(f64::NEG_INFINITY, f64::max))
        .collect();
    (lo, hi)
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

/// `GET /v1/jobs/{jid}/preview?{query}` as JSON.
async fn preview(s: &TestServer, jid: &str, query: &str) -> Value {
    s.client
        .get(format!("{}/v1/jobs/{jid}/preview?{query}", s.base))
        .send()
        .await
        .expect("preview")
        .json()
        .await
        .expect("json")
}

/// Runs a job with `options` on trace `tid` to completion; returns its id, the trace's
/// samples and the compensated ones, as the downloads give them.
async fn finished_job(s: &TestServer, tid: &str, options: Value) -> (String, Vec<f64>, Vec<f64>) {
    let resp = s
        .client
        .post(format!("{}/v1/jobs", s.base))
        .json(&json!({"trace_id": tid, "options": options}))
        .send()
        .await
        .expect("job");
    assert_eq!(resp.status(), 202);
    let job: Value = resp.json().await.expect("json");
    let jid = job["id"].as_str().expect("id").to_string();
    let done = wait_job(&s.client, &s.base, &jid, Duration::from_secs(120)).await;
    assert_eq!(done["status"], "done", "{done}");
    let get = |url: String| {
        let c = s.client.clone();
        async move {
            c.get(url)
                .send()
                .await
                .expect("get")
                .bytes()
                .await
                .expect("bytes")
        }
    };
    let raw = parse_f64(&get(format!("{}/v1/traces/{tid}/samples?format=f64", s.base)).await);
    let comp = parse_f64(&get(format!("{}/v1/jobs/{jid}/corrected?format=f64", s.base)).await);
    (jid, raw, comp)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn preview_envelopes_equal_a_direct_computation() {
    let s = TestServer::start().await;
    let trace = simulate(&s, 123_457, 3).await;
    let tid = trace["id"].as_str().expect("id");
    let (jid, raw, comp) = finished_job(&s, tid, json!({})).await;
    for (query, start, end, per) in [
        ("points=1000", 0usize, 123_457usize, 124usize),
        ("points=300&start=1000&end=51000", 1000, 51_000, 167),
        ("points=2000&start=77&end=577", 77, 577, 1),
    ] {
        let pv = preview(&s, &jid, query).await;
        assert_eq!(pv["start"], start as u64, "{query}");
        assert_eq!(pv["end"], end as u64);
        assert_eq!(pv["samples"], 123_457);
        assert_eq!(pv["bucket_samples"], per as u64, "{query}");
        for (key, xs) in [("raw", &raw), ("compensated", &comp)] {
            let (lo, hi) = naive(xs, start, end, per);
            assert_eq!(floats(&pv[key]["min_nm"]), lo, "{key} {query}");
            assert_eq!(floats(&pv[key]["max_nm"]), hi, "{key} {query}");
            assert_eq!(pv["buckets"], lo.len() as u64);
            let mean = xs[start..end].iter().sum::<f64>() / (end - start) as f64;
            let got = pv[key]["mean_nm"].as_f64().expect("mean");
            assert!(
                (got - mean).abs() <= 1e-9 * mean.abs().max(1.0),
                "{got} vs {mean}"
            );
        }
    }
    // Errors: a bad range, too many points, an unknown job.
    let unknown = "01a27000-0000-7000-8000-000000000000";
    let cases = [
        (
            format!("{jid}/preview?start=10&end=10"),
            400,
            &["start < end", "123457"][..],
        ),
        (format!("{jid}/preview?end=200000"), 400, &["200000"][..]),
        (format!("{jid}/preview?points=0"), 400, &["points"][..]),
        (format!("{unknown}/preview"), 404, &["job"][..]),
    ];
    for (path, status, words) in cases {
        let r = s
            .client
            .get(format!("{}/v1/jobs/{path}", s.base))
            .send()
            .await
            .expect("preview");
        assert_problem(r, status, words).await;
    }
    // After the trace is deleted the compensated series is still there, the raw one is null.
    let r = s
        .client
        .delete(format!("{}/v1/traces/{tid}", s.base))
        .send()
        .await
        .expect("delete");
    assert_eq!(r.status(), 204);
    let pv = preview(&s, &jid, "points=10").await;
    assert!(pv["raw"].is_null());
    assert!(pv["drift"].is_null(), "a Kalman job has no drift series");
    assert_eq!(floats(&pv["compensated"]["max_nm"]).len(), 10);
}

/// A drift-method job's preview carries the drift it removed, `raw - compensated` per
/// sample, min/max-decimated like the other series.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_drift_job_previews_the_drift_it_removed() {
    let s = TestServer::start().await;
    let trace = simulate(&s, 20_000, 4).await;
    let tid = trace["id"].as_str().expect("id");
    let (jid, raw, comp) =
        finished_job(&s, tid, json!({"compensation": {"method": "drift"}})).await;
    let drift: Vec<f64> = raw.iter().zip(&comp).map(|(r, c)| r - c).collect();
    let pv = preview(&s, &jid, "points=300").await;
    let per = pv["bucket_samples"].as_u64().expect("per") as usize;
    let (lo, hi) = naive(&drift, 0, drift.len(), per);
    assert_eq!(floats(&pv["drift"]["min_nm"]), lo);
    assert_eq!(floats(&pv["drift"]["max_nm"]), hi);
}
