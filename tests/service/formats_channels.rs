//! Multi-channel uploads through `POST /v1/traces`: every data channel of a TDMS, HDF5 or CSV
//! file is stored, the chosen `column` (else the first position channel) as channel 0; each
//! channel downloads (`?channel=`) bit-identical to the samples npTDMS and h5py read back
//! (tests/data/formats) or to the values written into the CSV; a single-channel upload keeps
//! one channel; mixed rates are a 422; deleting the trace removes every channel's file. Jobs
//! on several channels report each as a job on that channel alone does, and `driftlab
//! analyze --column x,y` likewise.

use std::path::Path;
use std::process::Command;

use serde_json::Value;

use super::service_support::{TestServer, assert_problem, fixture, npy_f64, parse_f64, post_trace};

fn assert_bits(got: &[f64], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (a, b)) in got.iter().zip(want).enumerate() {
        assert_eq!(a.to_bits(), b.to_bits(), "{what}: sample {i}");
    }
}

async fn upload(srv: &TestServer, query: &str, content_type: &str, body: Vec<u8>) -> Value {
    let resp = post_trace(srv, query, content_type, body).await;
    assert_eq!(resp.status(), 201, "{:?}", resp.text().await);
    resp.json().await.expect("json")
}

async fn channel_samples(srv: &TestServer, id: &str, channel: &str) -> Vec<f64> {
    let resp = srv
        .get(&format!(
            "/v1/traces/{id}/samples?format=f64&channel={}",
            channel.replace(' ', "%20")
        ))
        .await;
    assert_eq!(resp.status(), 200, "channel {channel}");
    parse_f64(&resp.bytes().await.expect("bytes"))
}

fn channel_names(info: &Value) -> Vec<String> {
    info["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .map(|c| c["name"].as_str().unwrap_or("").to_string())
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tdms_upload_keeps_every_channel() {
    let srv = TestServer::start().await;
    // No column: the first position channel (QPD/x) is channel 0.
    let info = upload(&srv, "", "application/x-tdms", fixture("qpd.tdms")).await;
    assert_eq!(info["column"], "QPD/x");
    assert_eq!(
        channel_names(&info),
        ["QPD/x", "QPD/y", "QPD/sum", "Reference/x"]
    );
    let id = info["id"].as_str().unwrap();
    for (k, c) in info["channels"].as_array().unwrap().iter().enumerate() {
        assert_eq!(c["idx"], k);
        assert_eq!(c["samples"], 4096);
        assert_eq!(c["bytes"], 4096 * 8);
        let name = c["name"].as_str().unwrap();
        let want = npy_f64(&format!("qpd__{}.npy", name.replace('/', "__")));
        assert_bits(&channel_samples(&srv, id, name).await, &want, name);
        assert_bits(
            &channel_samples(&srv, id, &k.to_string()).await,
            &want,
            "by index",
        );
    }
    assert_eq!(
        info["channels"][0]["checksum_sha256"],
        info["checksum_sha256"]
    );
    // The bare name where unique; an unknown channel lists those present.
    assert_bits(
        &channel_samples(&srv, id, "sum").await,
        &npy_f64("qpd__QPD__sum.npy"),
        "bare name",
    );
    let resp = srv
        .get(&format!("/v1/traces/{id}/samples?channel=QPD/z"))
        .await;
    let p = assert_problem(resp, 404, &["QPD/z", "QPD/x, QPD/y, QPD/sum"]).await;
    assert!(
        p["type"].as_str().unwrap().ends_with("unknown-channel"),
        "{p}"
    );
    let listed: Value = srv
        .get(&format!("/v1/traces/{id}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(listed["channels"], info["channels"]);

    // A chosen column is channel 0, the others follow in file order.
    let info = upload(
        &srv,
        "?column=QPD/y",
        "application/x-tdms",
        fixture("qpd.tdms"),
    )
    .await;
    assert_eq!(
        channel_names(&info),
        ["QPD/y", "QPD/x", "QPD/sum", "Reference/x"]
    );

    // Deleting the trace removes every channel's file.
    let id = info["id"].as_str().unwrap().to_string();
    let files: Vec<_> = (0..4)
        .map(|k| {
            let name = if k == 0 {
                format!("{id}.f64")
            } else {
                format!("{id}.{k}.f64")
            };
            srv.dir.join("traces").join(name)
        })
        .collect();
    assert!(files.iter().all(|f| f.exists()), "{files:?}");
    assert_eq!(srv.delete(&format!("/v1/traces/{id}")).await.status(), 204);
    assert!(files.iter().all(|f| !f.exists()), "{files:?}");
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hdf5_csv_and_single_channel_uploads() {
    let srv = TestServer::start().await;
    let info = upload(
        &srv,
        "",
        "application/x-hdf5",
        fixture("bluelake_chunked.h5"),
    )
    .await;
    assert_eq!(
        channel_names(&info),
        [
            "Force HF/Force 1x",
            "Force HF/Force 1y",
            "Force HF/Force 2x"
        ]
    );
    let id = info["id"].as_str().unwrap();
    for name in ["Force 1x", "Force 1y", "Force 2x"] {
        let want = npy_f64(&format!("bluelake_chunked__Force HF__{name}.npy"));
        assert_bits(&channel_samples(&srv, id, name).await, &want, name);
    }

    // CSV: the time and index columns are no channels; each column keeps its unit.
    let mut csv = String::from("k,t_s,x_nm,y_um\n");
    for k in 0..40 {
        csv.push_str(&format!("{k},{},{}.5,{}.25\n", k as f64 * 1e-3, k, -k));
    }
    let info = upload(&srv, "", "text/csv", csv.into_bytes()).await;
    assert_eq!(channel_names(&info), ["x_nm", "y_um"]);
    assert_eq!(info["channels"][1]["unit"], "um");
    let id = info["id"].as_str().unwrap();
    let y = channel_samples(&srv, id, "y_um").await;
    let want: Vec<f64> = (0..40)
        .map(|k| format!("{}.25", -k).parse::<f64>().unwrap() * 1000.0)
        .collect();
    assert_bits(&y, &want, "y_um");

    // One data column: one channel, described as the trace itself.
    let info = upload(
        &srv,
        "?column=Force%201x",
        "application/x-hdf5",
        fixture("bluelake.h5"),
    )
    .await;
    assert_eq!(info["channels"].as_array().unwrap().len(), 3);
    let one = srv.upload_f64(&[1.0; 30], 100.0, "one.f64").await;
    let channels = one["channels"].as_array().unwrap();
    assert_eq!(channels.len(), 1);
    assert_eq!(channels[0]["name"], Value::Null);
    assert_eq!(channels[0]["checksum_sha256"], one["checksum_sha256"]);
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn channels_at_different_rates_are_a_422() {
    let srv = TestServer::start().await;
    let resp = post_trace(
        &srv,
        "?column=QPD/x",
        "application/x-tdms",
        fixture("mixed_rates.tdms"),
    )
    .await;
    let p = assert_problem(resp, 422, &["mixed rates", "QPD/y"]).await;
    assert_eq!(p["reason"], "mixed-rates", "{p}");
    srv.stop().await;
}

async fn job(srv: &TestServer, body: Value) -> reqwest::Response {
    srv.client
        .post(srv.url("/v1/jobs"))
        .json(&body)
        .send()
        .await
        .expect("submit")
}

/// A finished job's report, without what differs between two runs of the same analysis.
async fn report_of(srv: &TestServer, body: Value) -> (String, Value) {
    let resp = job(srv, body).await;
    assert_eq!(resp.status(), 202, "{:?}", resp.text().await);
    let id = resp.json::<Value>().await.unwrap()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let done = srv.wait_job(&id).await;
    assert_eq!(done["status"], "done", "{done}");
    let report: Value = srv
        .get(&format!("/v1/jobs/{id}/result"))
        .await
        .json()
        .await
        .unwrap();
    (id, report)
}

fn comparable(report: &Value) -> Value {
    let mut r = report.clone();
    let o = r.as_object_mut().unwrap();
    for key in ["timings", "channels", "options", "software_version"] {
        o.remove(key);
    }
    r
}

async fn corrected(srv: &TestServer, job: &str, channel: Option<&str>) -> Vec<f64> {
    let query = channel.map_or(String::new(), |c| format!("&channel={c}"));
    let resp = srv
        .get(&format!("/v1/jobs/{job}/corrected?format=f64{query}"))
        .await;
    assert_eq!(resp.status(), 200, "{job} {channel:?}");
    parse_f64(&resp.bytes().await.unwrap())
}

/// A job on a multi-channel trace reports each analysed channel as a job on that channel
/// alone reports it (uploaded on its own, as today), and compensates each the same way.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_reports_every_chosen_channel() {
    let srv = TestServer::start().await;
    let all = upload(&srv, "", "application/x-tdms", fixture("qpd.tdms")).await;
    let all_id = all["id"].as_str().unwrap();
    let single = |column: &'static str| {
        let srv = &srv;
        async move {
            let info = upload(
                srv,
                &format!("?column={column}"),
                "application/x-tdms",
                fixture("qpd.tdms"),
            )
            .await;
            info["id"].as_str().unwrap().to_string()
        }
    };
    // A trace of every channel with the chosen one first, analysed on that channel alone.
    let (x_id, y_id) = (single("QPD/x").await, single("QPD/y").await);
    let alone = |id: &str| serde_json::json!({ "trace_id": id, "options": { "channels": ["0"] } });
    let (x_job, x) = report_of(&srv, alone(&x_id)).await;
    let (y_job, y) = report_of(&srv, alone(&y_id)).await;
    assert!(x.get("channels").is_none(), "one channel: no sections");
    assert_eq!(x["trace"]["source"]["column"], "QPD/x");

    // By default every position channel: QPD/x, QPD/y and Reference/x, not QPD/sum.
    let (default_job, report) = report_of(&srv, serde_json::json!({ "trace_id": all_id })).await;
    let names: Vec<&str> = report["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["QPD/x", "QPD/y", "Reference/x"]);
    assert_eq!(comparable(&report), comparable(&x), "top level: QPD/x");
    assert_eq!(comparable(&report["channels"][1]["report"]), comparable(&y));
    let done: Value = srv
        .get(&format!("/v1/jobs/{default_job}"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(done["channel"], "QPD/x");
    assert_bits(
        &corrected(&srv, &default_job, None).await,
        &corrected(&srv, &x_job, None).await,
        "default channel",
    );
    assert_bits(
        &corrected(&srv, &default_job, Some("y")).await,
        &corrected(&srv, &y_job, None).await,
        "QPD/y",
    );

    // The plot preview of an analysed channel: its raw and compensated traces.
    let preview = |job: String, channel: u32| {
        let srv = &srv;
        async move {
            let resp = srv
                .get(&format!(
                    "/v1/jobs/{job}/preview?points=50&channel={channel}"
                ))
                .await;
            assert_eq!(resp.status(), 200);
            resp.json::<Value>().await.unwrap()
        }
    };
    let (multi, alone) = (
        preview(default_job.clone(), 1).await,
        preview(y_job.clone(), 0).await,
    );
    assert_eq!(multi["raw"], alone["raw"]);
    assert_eq!(multi["compensated"], alone["compensated"]);
    let resp = srv
        .get(&format!("/v1/jobs/{default_job}/preview?channel=3"))
        .await;
    assert_eq!(resp.status(), 400);

    // Chosen channels, in the order given; the reference channel subtracted from each.
    let (pick, report) = report_of(
        &srv,
        serde_json::json!({ "trace_id": all_id,
            "options": { "channels": ["y", "QPD/x"], "reference_channel": "Reference/x" } }),
    )
    .await;
    let names: Vec<&str> = report["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["QPD/y - Reference/x", "QPD/x - Reference/x"]);
    let diff = upload(
        &srv,
        "?column=QPD/x&reference_column=Reference/x",
        "application/x-tdms",
        fixture("qpd.tdms"),
    )
    .await;
    // Each channel once, the chosen one first; the reference itself is not kept, and the
    // volt sum channel is left as it is.
    assert_eq!(
        channel_names(&diff),
        ["QPD/x - Reference/x", "QPD/y - Reference/x", "QPD/sum"]
    );
    let (diff_job, diff) = report_of(
        &srv,
        serde_json::json!({ "trace_id": diff["id"], "options": { "channels": ["0"] } }),
    )
    .await;
    assert_eq!(
        comparable(&report["channels"][1]["report"]),
        comparable(&diff)
    );
    assert_bits(
        &corrected(&srv, &pick, Some("1")).await,
        &corrected(&srv, &diff_job, None).await,
        "QPD/x - Reference/x",
    );

    // Unknown channels are refused at submit, listing those present.
    let present = "QPD/x, QPD/y, QPD/sum, Reference/x";
    for (options, needle) in [
        (serde_json::json!({ "channels": ["z"] }), present),
        (serde_json::json!({ "reference_channel": "QPD/z" }), present),
        (
            serde_json::json!({ "channels": ["x"] }),
            "QPD/x, Reference/x",
        ),
    ] {
        let resp = job(
            &srv,
            serde_json::json!({ "trace_id": all_id, "options": options }),
        )
        .await;
        assert_problem(resp, 422, &[needle]).await;
    }
    let resp = srv
        .get(&format!("/v1/jobs/{default_job}/corrected?channel=QPD/sum"))
        .await;
    assert_problem(resp, 404, &["QPD/x, QPD/y, Reference/x"]).await;
    srv.stop().await;
}

/// `--column x,y`: a section per channel, each the report `--column` of that channel alone
/// gives, the first at the top level; `--corrected` one CSV column per channel, each the
/// single-channel compensated trace.
#[test]
fn the_cli_analyses_several_channels() {
    let dir = std::env::temp_dir().join(format!("driftlab-cli-channels-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let run = |column: &str, out: &Path| -> Value {
        let out_text = out.to_str().unwrap();
        let o = Command::new(env!("CARGO_BIN_EXE_driftlab"))
            .args([
                "analyze",
                "tests/data/formats/qpd.tdms",
                "--column",
                column,
                "--corrected",
                out_text,
            ])
            .output()
            .expect("run driftlab");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).expect("report is JSON")
    };
    let strip = |r: &Value| {
        let mut r = r.clone();
        r.as_object_mut().unwrap().remove("timings");
        r.as_object_mut().unwrap().remove("channels");
        r
    };
    let both = run("QPD/y,QPD/x", &dir.join("both.csv"));
    let y = run("QPD/y", &dir.join("y.csv"));
    let x = run("QPD/x", &dir.join("x.csv"));
    let sections = both["channels"].as_array().expect("channels");
    assert_eq!(sections.len(), 2);
    assert_eq!(sections[0]["name"], "QPD/y");
    assert_eq!(sections[1]["name"], "QPD/x");
    assert_eq!(strip(&both), strip(&y));
    assert_eq!(strip(&sections[1]["report"]), strip(&x));

    // The columns of the CSV: t_s, then each channel as its own --corrected file has it.
    let values = |path: &Path, col: usize| -> Vec<f64> {
        std::fs::read_to_string(path)
            .unwrap()
            .lines()
            .filter(|l| !l.starts_with('#'))
            .skip(1)
            .map(|l| l.split(',').nth(col).unwrap().parse().unwrap())
            .collect()
    };
    let header = std::fs::read_to_string(dir.join("both.csv")).unwrap();
    assert!(header.contains("t_s,QPD/y_nm,QPD/x_nm"), "{header}");
    assert_eq!(
        values(&dir.join("both.csv"), 1),
        values(&dir.join("y.csv"), 1)
    );
    assert_eq!(
        values(&dir.join("both.csv"), 2),
        values(&dir.join("x.csv"), 1)
    );
    assert_eq!(
        values(&dir.join("both.csv"), 0),
        values(&dir.join("x.csv"), 0)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test]
async fn the_unit_given_applies_to_the_chosen_channel_and_a_stated_one_is_kept() {
    // The dashboard always sends a unit: `nm` for the positions of qpd.tdms, whose `QPD/sum`
    // says V in its own `unit_string`.
    let srv = TestServer::start().await;
    let info = upload(&srv, "?unit=nm", "application/x-tdms", fixture("qpd.tdms")).await;
    let units: Vec<(String, String)> = info["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            (
                c["name"].as_str().unwrap().to_string(),
                c["unit"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let sum = units.iter().find(|(n, _)| n == "QPD/sum").expect("QPD/sum");
    assert_eq!(sum.1, "V", "{units:?}");
    let x = units.iter().find(|(n, _)| n == "QPD/x").expect("QPD/x");
    assert_eq!(x.1, "nm", "{units:?}");
    // Kept in volts: the same samples as the file's.
    let id = info["id"].as_str().unwrap();
    assert_bits(
        &channel_samples(&srv, id, "QPD/sum").await,
        &npy_f64("qpd__QPD__sum.npy"),
        "QPD/sum in volts",
    );
    // For the chosen channel the file and the options must still agree.
    let resp = post_trace(
        &srv,
        "?unit=nm&column=QPD/sum",
        "application/x-tdms",
        fixture("qpd.tdms"),
    )
    .await;
    assert_problem(resp, 422, &["unit conflict", "QPD/sum"]).await;
    srv.stop().await;
}
