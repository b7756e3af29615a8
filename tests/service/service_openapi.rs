//! The OpenAPI document: the committed `openapi/openapi.json` must equal what the code
//! generates (regenerate with
//! `DRIFTLAB_UPDATE_OPENAPI=1 cargo test --test service service_openapi`
//! or `driftlab serve --openapi > openapi/openapi.json`); every route of the design is in it
//! with its error responses; the server serves it and an offline Swagger UI.

use crate::service_support as support;

use serde_json::Value;
use support::*;

const COMMITTED: &str = "openapi/openapi.json";

#[test]
fn the_committed_spec_matches_the_code() {
    let generated = driftlab::api::openapi_json();
    if std::env::var_os("DRIFTLAB_UPDATE_OPENAPI").is_some() {
        std::fs::write(COMMITTED, &generated).expect("write openapi/openapi.json");
    }
    let committed = std::fs::read_to_string(COMMITTED).unwrap_or_default();
    assert!(
        committed == generated,
        "openapi/openapi.json is stale; regenerate it with \
         `DRIFTLAB_UPDATE_OPENAPI=1 cargo test --test service service_openapi` and commit it"
    );
}

#[test]
fn every_route_is_documented_with_its_errors() {
    let spec: Value = serde_json::from_str(&driftlab::api::openapi_json()).expect("json");
    let routes = [
        ("post", "/v1/traces", "201"),
        ("get", "/v1/traces", "200"),
        ("get", "/v1/traces/{id}", "200"),
        ("delete", "/v1/traces/{id}", "204"),
        ("get", "/v1/traces/{id}/samples", "200"),
        ("post", "/v1/jobs", "202"),
        ("get", "/v1/jobs", "200"),
        ("get", "/v1/jobs/{id}", "200"),
        ("delete", "/v1/jobs/{id}", "200"),
        ("get", "/v1/jobs/{id}/result", "200"),
        ("get", "/v1/jobs/{id}/corrected", "200"),
        ("post", "/v1/analyze", "200"),
        ("get", "/healthz", "200"),
        ("get", "/readyz", "200"),
        ("get", "/metrics", "200"),
    ];
    for (method, path, ok) in routes {
        let op = &spec["paths"][path][method];
        assert!(op.is_object(), "{method} {path} is not documented");
        let responses = &op["responses"];
        assert!(responses[ok].is_object(), "{method} {path} lacks {ok}");
        assert!(responses["400"].is_object(), "{method} {path} lacks 400");
        if path.contains("{id}") {
            assert!(responses["404"].is_object(), "{method} {path} lacks 404");
        }
        if method == "post" {
            assert!(responses["422"].is_object(), "{method} {path} lacks 422");
        }
        assert!(op["summary"].is_string(), "{method} {path} has no summary");
    }
    let problem =
        &spec["components"]["responses"]["NotFound"]["content"]["application/problem+json"];
    assert_eq!(problem["schema"]["$ref"], "#/components/schemas/Problem");
    let upload = &spec["paths"]["/v1/traces"]["post"]["requestBody"]["content"];
    for ct in [
        "text/csv",
        "application/octet-stream",
        "application/x-npy",
        "application/json",
        "multipart/form-data",
    ] {
        assert!(upload[ct].is_object(), "upload body {ct} not documented");
    }
    assert_eq!(
        spec["components"]["securitySchemes"]["bearer"]["scheme"],
        "bearer"
    );
}

/// Uploads must have 16 samples or more; downloads promise no minimum, since a compensated
/// trace of a differenced series has one sample fewer than its input (schemathesis found a
/// stored 2-sample trace violating the upload schema it was then described by).
#[test]
fn json_downloads_have_no_upload_minimum() {
    let spec: Value = serde_json::from_str(&driftlab::api::openapi_json()).expect("json");
    let schemas = &spec["components"]["schemas"];
    let json_ref = |op: &Value| {
        op["content"]["application/json"]["schema"]["$ref"]
            .as_str()
            .expect("a $ref")
            .trim_start_matches("#/components/schemas/")
            .to_string()
    };
    let upload = json_ref(&spec["paths"]["/v1/traces"]["post"]["requestBody"]);
    // The schema's minimum is the readers' (so schema-valid uploads are accepted).
    let least = driftlab::trace::DEFAULT_MIN_SAMPLES;
    assert_eq!(schemas[&upload]["properties"]["samples"]["minItems"], least);
    for path in ["/v1/traces/{id}/samples", "/v1/jobs/{id}/corrected"] {
        let download = json_ref(&spec["paths"][path]["get"]["responses"]["200"]);
        let samples = &schemas[&download]["properties"]["samples"];
        assert!(samples.is_object(), "{path}: {download}");
        assert!(samples.get("minItems").is_none(), "{path}: {samples}");
    }
    // And what a stored trace can be made with has the upload's minimum.
    let simulate = &spec["paths"]["/v1/simulate"]["post"]["requestBody"];
    let request = json_ref(simulate);
    assert_eq!(schemas[&request]["properties"]["samples"]["minimum"], least);
}

#[test]
fn the_report_and_the_options_have_their_real_schemas() {
    let spec: Value = serde_json::from_str(&driftlab::api::openapi_json()).expect("json");
    let json_schema = |path: &str, method: &str, status: &str| {
        spec["paths"][path][method]["responses"][status]["content"]["application/json"]["schema"]
            ["$ref"]
            .clone()
    };
    assert_eq!(
        json_schema("/v1/jobs/{id}/result", "get", "200"),
        "#/components/schemas/Report"
    );
    assert_eq!(
        json_schema("/v1/analyze", "post", "200"),
        "#/components/schemas/Report"
    );
    let schemas = &spec["components"]["schemas"];
    // Every field of the options the library writes out is described.
    let options =
        serde_json::to_value(driftlab::analysis::pipeline::Options::default()).expect("options");
    for key in options.as_object().expect("object").keys() {
        assert!(
            schemas["Options"]["properties"][key].is_object(),
            "Options.{key} undocumented"
        );
    }
    for key in [
        "software_version",
        "conventions",
        "options",
        "trace",
        "preprocessing",
        "identification",
        "compensation",
        "allan",
        "timings",
    ] {
        assert!(
            schemas["Report"]["properties"][key].is_object(),
            "Report.{key} undocumented"
        );
    }
    assert!(schemas["CandidateResult"]["properties"]["aic"].is_object());
    assert!(schemas["AllanCurve"]["properties"]["points"].is_object());
    assert_eq!(
        schemas["CreateJob"]["properties"]["options"]["oneOf"][0]["$ref"],
        "#/components/schemas/Options",
        "{}",
        schemas["CreateJob"]
    );
    assert_eq!(schemas["Options"]["additionalProperties"], false);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_server_serves_the_spec_and_offline_docs() {
    let srv = TestServer::start().await;
    let served: Value = srv.get("/openapi.json").await.json().await.expect("json");
    let generated: Value = serde_json::from_str(&driftlab::api::openapi_json()).expect("json");
    assert_eq!(served, generated);

    let page = srv.get("/docs/").await;
    assert_eq!(page.status(), 200);
    assert!(
        page.headers()["content-type"]
            .to_str()
            .expect("ct")
            .starts_with("text/html")
    );
    let html = page.text().await.expect("html");
    // Every script and stylesheet is served by the binary itself: no CDN, no internet.
    for attr in ["src=\"", "href=\""] {
        for piece in html.split(attr).skip(1) {
            let url = piece.split('"').next().unwrap_or("");
            assert!(!url.starts_with("http"), "external asset {url}");
            let resp = srv
                .get(&format!("/docs/{}", url.trim_start_matches("./")))
                .await;
            assert_eq!(resp.status(), 200, "asset {url}");
        }
    }
    let init = srv
        .get("/docs/swagger-initializer.js")
        .await
        .text()
        .await
        .expect("js");
    assert!(init.contains("/openapi.json"), "{init}");
    srv.stop().await;
}
