//! `POST /v1/analyze`: upload + analyse in one call for lab scripts; waits and returns the
//! report.
//!
//! It is the same as `POST /v1/traces` then `POST /v1/jobs` then waiting: the trace and the
//! job are stored like any other (so the result can be fetched again, and a restart does not
//! lose it), and the answer names both in headers.

use axum::extract::{Request, State};
use axum::http::{HeaderValue, StatusCode};
use axum::response::Response;
use serde::Deserialize;
use utoipa::IntoParams;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::AppState;
use super::error::{ApiError, ApiQuery};
use super::jobs::{
    SubmittedOptions, check_against_trace, json_text, not_done, options_json, submit_error,
};
use super::traces::{EXAMPLE_CSV, JsonTrace, RawBytes};
use super::upload::{self, Dtype, FormatParam, UnitParam, UploadForm, UploadQuery};
use crate::analysis::pipeline::Report;
use crate::store::JobStatus;

/// The routes of this module.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(analyze))
}

/// How to read the trace and how to analyse it.
#[derive(Debug, Clone, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct AnalyzeQuery {
    /// Sampling rate in Hz; required unless the file carries it.
    #[param(exclusive_minimum = 0)]
    pub rate_hz: Option<f64>,
    /// The unit of the samples (default nm).
    pub unit: Option<UnitParam>,
    /// Calibration in nm per volt, required for `unit=V`.
    #[param(exclusive_minimum = 0)]
    pub scale_nm_per_v: Option<f64>,
    /// The column of a multi-column file (a header name or a 0-based index), or the channel
    /// of a TDMS or HDF5 file (`group/channel`, or the bare name where unique).
    pub column: Option<String>,
    /// A reference column or channel of the same file subtracted sample by sample.
    pub reference_column: Option<String>,
    /// Sample type of a raw `application/octet-stream` body (default f64).
    pub dtype: Option<Dtype>,
    /// The format, overriding the one implied by `Content-Type`.
    pub format: Option<FormatParam>,
    /// A name for the trace.
    pub name: Option<String>,
    /// Pipeline options as JSON text (URL-encoded), e.g. `{}`.
    pub options: Option<String>,
}

fn parse_options(text: Option<&str>) -> Result<SubmittedOptions, ApiError> {
    let value = match text {
        None => None,
        Some(t) if t.trim().is_empty() => None,
        Some(t) => Some(serde_json::from_str(t).map_err(|e| {
            ApiError::bad_request("invalid-options", format!("options is not valid JSON: {e}"))
        })?),
    };
    options_json(value)
}

fn set_header(response: &mut Response, name: &'static str, value: String) {
    if let Ok(v) = HeaderValue::from_str(&value) {
        response.headers_mut().insert(name, v);
    }
}

/// Upload a trace, analyse it, wait, and return the report.
///
/// Takes the same bodies and parameters as `POST /v1/traces`, plus `options`. The trace and
/// the job are stored; `Location` names the job.
#[utoipa::path(
    post,
    path = "/v1/analyze",
    tag = "analyze",
    params(AnalyzeQuery),
    request_body(
        description = "The trace file",
        content(
            (String = "text/csv", example = json!(EXAMPLE_CSV)),
            (String = "text/tab-separated-values"),
            (RawBytes = "application/octet-stream"),
            (RawBytes = "application/x-npy"),
            (JsonTrace = "application/json"),
            (UploadForm = "multipart/form-data"),
        )
    ),
    responses(
        (status = 200, description = "The report", body = Report,
         headers(
            ("Location" = String, description = "The job's URL"),
            ("X-Driftlab-Job-Id" = String, description = "The job's id"),
            ("X-Driftlab-Trace-Id" = String, description = "The stored trace's id"),
         ))
    )
)]
pub async fn analyze(
    State(state): State<AppState>,
    ApiQuery(query): ApiQuery<AnalyzeQuery>,
    req: Request,
) -> Result<Response, ApiError> {
    // Fail fast, before the body is read: bad options, a full queue, a stopping server.
    let query_options = query
        .options
        .as_deref()
        .map(|t| parse_options(Some(t)))
        .transpose()?;
    if !state.jobs.is_accepting() {
        return Err(ApiError::unavailable(
            "shutting-down",
            "the server is shutting down and takes no new jobs",
            5,
        ));
    }
    if state.jobs.queue_is_full() {
        return Err(submit_error(
            crate::jobs::SubmitError::QueueFull {
                capacity: state.jobs.config().queue_capacity,
                retry_after_s: state.jobs.retry_after_s(),
            },
            uuid::Uuid::nil(),
        ));
    }
    let params = UploadQuery {
        rate_hz: query.rate_hz,
        unit: query.unit,
        scale_nm_per_v: query.scale_nm_per_v,
        column: query.column,
        reference_column: query.reference_column,
        dtype: query.dtype,
        format: query.format,
        name: query.name,
    };
    let spooled = upload::receive(&state, params, req).await?;
    let options = match (&spooled.options, query_options) {
        (Some(form), _) => parse_options(Some(form))?,
        (None, Some(q)) => q,
        (None, None) => options_json(None)?,
    };
    let trace = upload::store(&state, spooled).await?;
    if let Err(e) = check_against_trace(&options.parsed, &trace) {
        // The options do not fit this trace: nothing of the request stays behind.
        super::traces::discard(&state, trace.id).await;
        return Err(e);
    }
    let job = match state.jobs.submit(&trace, options.json).await {
        Ok(job) => job,
        Err(e) => {
            // Refused (queue filled meanwhile, server stopping): the upload is removed again,
            // so a client that retries does not leave duplicates behind.
            super::traces::discard(&state, trace.id).await;
            return Err(submit_error(e, trace.id));
        }
    };
    let finished = tokio::select! {
        r = state.jobs.wait(job.id) => r?,
        _ = state.shutdown.wait() => None,
    };
    let Some(finished) = finished else {
        return Err(ApiError::unavailable(
            "shutting-down",
            format!(
                "the server is shutting down; job {} resumes when it restarts: poll \
                 GET /v1/jobs/{}",
                job.id, job.id
            ),
            5,
        )
        .with("job_id", job.id.to_string()));
    };
    let mut response = match finished.status {
        JobStatus::Done => {
            let json = state.store.get_job_result(job.id).await?.ok_or_else(|| {
                ApiError::internal("reading the report", "done job without a report")
            })?;
            json_text(json)
        }
        JobStatus::Failed => {
            let kind = finished.error_kind.as_deref().unwrap_or("analysis-error");
            let reason = finished.error.as_deref().unwrap_or("no reason recorded");
            let status = match kind {
                "internal" | "storage" | "store" | "corrupted-trace" => {
                    StatusCode::INTERNAL_SERVER_ERROR
                }
                _ => StatusCode::UNPROCESSABLE_ENTITY,
            };
            return Err(ApiError::new(
                status,
                "analysis-failed",
                format!("the analysis failed: {reason}"),
            )
            .with("reason", kind)
            .with("job_id", job.id.to_string())
            .with("trace_id", trace.id.to_string()));
        }
        _ => {
            return Err(not_done(&finished)
                .with("job_id", job.id.to_string())
                .with("trace_id", trace.id.to_string()));
        }
    };
    set_header(&mut response, "location", format!("/v1/jobs/{}", job.id));
    set_header(&mut response, "x-driftlab-job-id", job.id.to_string());
    set_header(&mut response, "x-driftlab-trace-id", trace.id.to_string());
    Ok(response)
}
