//! The API's own documentation: `/openapi.json` and the Swagger UI at `/docs`.
//!
//! The Swagger UI's files are compiled into the binary (utoipa-swagger-ui's `vendored`
//! feature), so the docs work on a lab PC with no internet. [`finish`] adds what every
//! operation shares: the bearer security scheme and the problem+json error responses each
//! route can give; it also makes tuple schemas exact (see `exact_tuples`).

use axum::Router;
use utoipa::openapi::link::LinkBuilder;
use utoipa::openapi::path::{Operation, PathItem};
use utoipa::openapi::schema::ArrayItems;
use utoipa::openapi::security::{Http, HttpAuthScheme, SecurityRequirement, SecurityScheme};
use utoipa::openapi::{ContentBuilder, OpenApi, Ref, RefOr, ResponseBuilder, Schema};
use utoipa_swagger_ui::SwaggerUi;

use super::AppState;
use super::error::PROBLEM_JSON;

/// `/docs` (Swagger UI) and `/openapi.json`.
pub fn router(api: OpenApi) -> Router<AppState> {
    SwaggerUi::new("/docs").url("/openapi.json", api).into()
}

/// The error responses shared by operations: (status, component name, description).
const ERRORS: [(&str, &str, &str); 10] = [
    (
        "400",
        "BadRequest",
        "Malformed request (query, path, body syntax)",
    ),
    ("401", "Unauthorized", "Missing or wrong bearer token"),
    ("404", "NotFound", "Unknown id"),
    (
        "408",
        "UploadStalled",
        "The upload stalled (no data within the request timeout)",
    ),
    (
        "409",
        "Conflict",
        "The resource is not in a state that allows this",
    ),
    (
        "413",
        "TooLarge",
        "Body or trace larger than the server's limit (named in detail)",
    ),
    ("415", "UnsupportedMediaType", "Unknown content type"),
    (
        "422",
        "Unprocessable",
        "Well-formed but unusable content (the detail says why)",
    ),
    (
        "500",
        "Internal",
        "Server-side failure (logged with the reference given)",
    ),
    (
        "503",
        "Unavailable",
        "Busy, queue full or shutting down (see Retry-After)",
    ),
];

/// Which shared errors an operation can give.
fn errors_for(method: &str, path: &str) -> Vec<&'static str> {
    let mut codes = vec!["400"];
    if !matches!(path, "/healthz" | "/readyz") {
        codes.push("401");
    }
    if path.contains("{id}") {
        codes.push("404");
    }
    let upload = method == "post" && matches!(path, "/v1/traces" | "/v1/analyze");
    if upload {
        codes.extend(["408", "413", "415"]);
    }
    if method == "post" && path == "/v1/jobs" {
        codes.extend(["404", "413"]);
    }
    if method == "post" {
        // Every POST takes a body whose content type is checked.
        codes.extend(["415", "422"]);
    }
    let conflicts = path.ends_with("/result")
        || path.ends_with("/corrected")
        || path.ends_with("/samples")
        || method == "delete"
        || path == "/v1/analyze";
    if conflicts {
        codes.push("409");
    }
    codes.extend(["500", "503"]);
    codes
}

/// Adds the security scheme and the shared error responses to a generated document.
pub fn finish(mut api: OpenApi) -> OpenApi {
    let components = api.components.get_or_insert_with(Default::default);
    components.security_schemes.insert(
        "bearer".to_string(),
        RefOr::T(SecurityScheme::Http(Http::new(HttpAuthScheme::Bearer))),
    );
    for (_, name, description) in ERRORS {
        components.responses.insert(
            name.to_string(),
            RefOr::T(
                ResponseBuilder::new()
                    .description(description)
                    .content(
                        PROBLEM_JSON,
                        ContentBuilder::new()
                            .schema(Some(Ref::from_schema_name("Problem")))
                            .build(),
                    )
                    .build(),
            ),
        );
    }
    // Bearer when the server has a token; nothing when it runs unauthenticated on loopback.
    api.security = Some(vec![
        SecurityRequirement::new("bearer", Vec::<String>::new()),
        SecurityRequirement::default(),
    ]);
    for (path, item) in api.paths.paths.iter_mut() {
        let ops: [(&str, &mut Option<Operation>); 3] = [
            ("get", &mut item.get),
            ("post", &mut item.post),
            ("delete", &mut item.delete),
        ];
        for (method, op) in ops {
            let Some(op) = op.as_mut() else { continue };
            for code in errors_for(method, path) {
                let Some((_, name, _)) = ERRORS.iter().find(|(c, _, _)| *c == code) else {
                    continue;
                };
                op.responses
                    .responses
                    .entry(code.to_string())
                    .or_insert_with(|| RefOr::Ref(Ref::from_response_name(*name)));
            }
        }
    }
    add_links(&mut api);
    json_options_parameter(&mut api);
    if let Some(components) = api.components.as_mut() {
        for schema in components.schemas.values_mut() {
            exact_tuples(schema);
        }
    }
    api
}

/// utoipa writes a Rust tuple as `prefixItems` with `items: false`, which still lets
/// shorter arrays through; serde wants every element, so say `minItems` too.
fn exact_tuples(schema: &mut RefOr<Schema>) {
    let RefOr::T(schema) = schema else { return };
    let nested: Vec<&mut RefOr<Schema>> = match schema {
        Schema::Array(array) => {
            if !array.prefix_items.is_empty() && matches!(array.items, ArrayItems::False) {
                array.min_items = Some(array.prefix_items.len());
                array.max_items = Some(array.prefix_items.len());
            }
            match &mut array.items {
                ArrayItems::RefOrSchema(items) => vec![&mut **items],
                _ => Vec::new(),
            }
        }
        Schema::Object(object) => object.properties.values_mut().collect(),
        Schema::OneOf(one) => one.items.iter_mut().collect(),
        Schema::AllOf(all) => all.items.iter_mut().collect(),
        Schema::AnyOf(any) => any.items.iter_mut().collect(),
        _ => Vec::new(),
    };
    for schema in nested {
        exact_tuples(schema);
    }
}

/// A path, its method, the status code, and the links that response offers.
type ResponseLinks<'a> = (
    &'a str,
    &'a str,
    &'a str,
    Vec<(&'a str, utoipa::openapi::link::Link)>,
);

/// OpenAPI links from the operations that create resources to those that use them, so that
/// clients (and schemathesis' stateful tests) can follow ids.
fn add_links(api: &mut OpenApi) {
    let from_body = |op: &str, description: &str| {
        LinkBuilder::new()
            .operation_id(op)
            .parameter("id", "$response.body#/id")
            .description(description)
            .build()
    };
    let links: [ResponseLinks; 3] = [
        (
            "/v1/traces",
            "post",
            "201",
            vec![
                ("GetTrace", from_body("get_trace", "The trace's metadata")),
                (
                    "DownloadSamples",
                    from_body("download_samples", "Its samples"),
                ),
                ("DeleteTrace", from_body("delete_trace", "Delete it")),
                (
                    "CreateJob",
                    LinkBuilder::new()
                        .operation_id("create_job")
                        .request_body(Some(
                            serde_json::json!({ "trace_id": "$response.body#/id" }),
                        ))
                        .description("Analyse it")
                        .build(),
                ),
            ],
        ),
        (
            "/v1/jobs",
            "post",
            "202",
            vec![
                ("GetJob", from_body("get_job", "The job's status")),
                ("GetResult", from_body("get_result", "Its report")),
                (
                    "GetCorrected",
                    from_body("get_corrected", "Its compensated trace"),
                ),
                ("CancelJob", from_body("cancel_job", "Cancel it")),
            ],
        ),
        (
            "/v1/analyze",
            "post",
            "200",
            vec![(
                "GetJob",
                LinkBuilder::new()
                    .operation_id("get_job")
                    .parameter("id", "$response.header.X-Driftlab-Job-Id")
                    .description("The job that produced the report")
                    .build(),
            )],
        ),
    ];
    for (path, method, status, list) in links {
        let Some(op) = api
            .paths
            .paths
            .get_mut(path)
            .and_then(|p| operation(p, method))
        else {
            continue;
        };
        if let Some(RefOr::T(response)) = op.responses.responses.get_mut(status) {
            for (name, link) in list {
                response.links.insert(name.to_string(), RefOr::T(link));
            }
        }
    }
}

fn operation<'a>(item: &'a mut PathItem, method: &str) -> Option<&'a mut Operation> {
    match method {
        "get" => item.get.as_mut(),
        "post" => item.post.as_mut(),
        "delete" => item.delete.as_mut(),
        _ => None,
    }
}

/// `/v1/analyze?options=` carries JSON text: describe it as `content: application/json`
/// with the options' schema, which a query parameter may have instead of a plain schema.
fn json_options_parameter(api: &mut OpenApi) {
    let Some(op) = api
        .paths
        .paths
        .get_mut("/v1/analyze")
        .and_then(|p| p.post.as_mut())
    else {
        return;
    };
    for param in op.parameters.iter_mut().flatten() {
        let RefOr::T(param) = param else { continue };
        if param.name == "options" {
            param.schema = None;
            param.content.insert(
                "application/json".to_string(),
                RefOr::T(
                    ContentBuilder::new()
                        .schema(Some(Ref::from_schema_name("Options")))
                        .build(),
                ),
            );
        }
    }
}
