//! `/v1/jobs`: create an analysis job, follow it, fetch its report and compensated trace,
//! cancel it, list jobs.

use axum::extract::{Path, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use utoipa::{IntoParams, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;
use uuid::Uuid;

use super::AppState;
use super::error::{ApiError, ApiJson, ApiQuery};
use super::traces::{
    DownloadQuery, JsonSamples, RawBytes, next_before, page, parse_id, samples_response,
    with_location,
};
use crate::analysis::pipeline::{Options, Report};
use crate::jobs::{CancelOutcome, Progress, SubmitError};
use crate::store::files::SampleFiles;
use crate::store::{DeleteOutcome, JobRecord, JobStatus, JobSummary, TraceRecord, rfc3339};
use crate::trace::{Format, Unit, select_channel};

/// The routes of this module.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(create_job, list_jobs))
        .routes(routes!(get_job, cancel_job))
        .routes(routes!(get_result))
        .routes(routes!(get_corrected))
}

/// A new job.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateJob {
    /// The trace to analyse.
    pub trace_id: Uuid,
    /// Pipeline options; omitted or `{}` means the paper's settings.
    #[serde(default)]
    #[schema(value_type = Option<Options>)]
    pub options: Option<Value>,
}

/// A job's state.
#[derive(Debug, Serialize, ToSchema)]
pub struct JobInfo {
    pub id: Uuid,
    pub trace_id: Uuid,
    pub status: JobStatus,
    /// The running stage and the fraction done (only while running).
    pub progress: Option<Progress>,
    /// The options it runs with, every default written out.
    #[schema(value_type = Options)]
    pub options: Value,
    /// Samples of the trace.
    pub samples: u64,
    /// Sampling rate of the trace, Hz.
    pub rate_hz: f64,
    /// Times a worker started it (more than 1 after a restart interrupted it).
    pub attempts: u32,
    /// Why it failed or was cancelled: a stable slug (`too-few-samples`, `time-limit`, ...).
    pub error_kind: Option<String>,
    /// Why it failed or was cancelled, in words.
    pub error: Option<String>,
    /// RFC 3339 UTC.
    pub created_at: String,
    pub started_at: Option<String>,
    pub finished_at: Option<String>,
    /// Seconds from start to finish.
    pub run_s: Option<f64>,
    /// The report, once done.
    pub result_url: Option<String>,
    /// The compensated trace, once done.
    pub corrected_url: Option<String>,
    /// The trace's name when the job was submitted (the uploaded file's, if given).
    pub trace_name: Option<String>,
    /// The trace's analysed column (`z_nm`), for files with several.
    pub channel: Option<String>,
    /// The report's headline (model, variance ratio, Allan deviation at 1 s), once done.
    pub summary: Option<JobSummary>,
}

impl JobInfo {
    /// The API view of a job row (with live progress if it runs).
    pub fn new(job: &JobRecord, progress: Option<Progress>) -> JobInfo {
        let done = job.status == JobStatus::Done;
        JobInfo {
            id: job.id,
            trace_id: job.trace_id,
            status: job.status,
            progress: if job.status == JobStatus::Running {
                progress
            } else {
                None
            },
            options: serde_json::from_str(&job.options_json).unwrap_or(Value::Null),
            samples: job.samples,
            rate_hz: job.rate_hz,
            attempts: job.attempts,
            error_kind: job.error_kind.clone(),
            error: job.error.clone(),
            created_at: rfc3339(job.created_ms),
            started_at: job.started_ms.map(rfc3339),
            finished_at: job.finished_ms.map(rfc3339),
            run_s: match (job.started_ms, job.finished_ms) {
                (Some(s), Some(f)) => Some((f - s) as f64 / 1e3),
                _ => None,
            },
            result_url: done.then(|| format!("/v1/jobs/{}/result", job.id)),
            corrected_url: done.then(|| format!("/v1/jobs/{}/corrected", job.id)),
            trace_name: job.trace_name.clone(),
            channel: job.channel.clone(),
            summary: job.summary.clone(),
        }
    }
}

/// A page of jobs, newest first.
#[derive(Debug, Serialize, ToSchema)]
pub struct JobList {
    pub items: Vec<JobInfo>,
    /// Pass as `before` for the next page; null on the last page.
    pub next_before: Option<Uuid>,
}

/// Paging and filtering of the job list.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct JobListQuery {
    /// Page size, 1 to 1000 (default 50).
    #[param(minimum = 1, maximum = 1000)]
    pub limit: Option<u32>,
    /// Only jobs older than this id (the previous page's `next_before`).
    pub before: Option<Uuid>,
    /// Only jobs in this state.
    pub status: Option<JobStatus>,
}

/// Options a client sent, validated against the pipeline's schema: parsed, and as the JSON
/// (with defaults written out) that the job row stores.
#[derive(Debug)]
pub struct SubmittedOptions {
    pub parsed: Options,
    pub json: String,
}

/// Validates options against the pipeline's schema; returns them with defaults written out.
pub fn options_json(options: Option<Value>) -> Result<SubmittedOptions, ApiError> {
    let parsed: Options = match options {
        None | Some(Value::Null) => Options::default(),
        Some(mut v) => {
            // JSON Schema's integers include `2056.0`; serde's do not.
            super::whole_numbers::rewrite_as_integers(&mut v);
            serde_json::from_value(v)
                .map_err(|e| ApiError::unprocessable("invalid-options", format!("options: {e}")))?
        }
    };
    let json =
        serde_json::to_string(&parsed).map_err(|e| ApiError::internal("serialising options", e))?;
    Ok(SubmittedOptions { parsed, json })
}

/// Checks validated options against the trace they will run on: every cap of
/// `pipeline::limits`, so a job that could not run, or would run unbounded, is refused at
/// submit with the option's path instead of failing later.
pub fn check_against_trace(options: &Options, trace: &TraceRecord) -> Result<(), ApiError> {
    if trace.unit == "V" && trace.scale_nm_per_v.is_none() && options.calibration.is_none() {
        return Err(ApiError::unprocessable(
            "missing-scale",
            "the trace is in volts without a scale_nm_per_v: give calibration options (at \
             least calibration.bead_diameter_um), so that the job calibrates it and analyses \
             it in nm, or upload it again with scale_nm_per_v"
                .to_string(),
        )
        .with("option", "calibration"));
    }
    if let Err(reason) = crate::jobs::channels::plan(trace, options) {
        let option = if reason.starts_with("options.reference_channel") {
            "reference_channel"
        } else {
            "channels"
        };
        return Err(ApiError::unprocessable(
            "invalid-options",
            format!("{reason} (trace {})", trace.id),
        )
        .with("option", option));
    }
    let samples = usize::try_from(trace.samples).unwrap_or(usize::MAX);
    options.validate(samples, trace.rate_hz).map_err(|e| {
        ApiError::unprocessable(
            "invalid-options",
            format!(
                "options: {} is {}, allowed {} (for this trace of {} samples at {} Hz)",
                e.path, e.found, e.allowed, trace.samples, trace.rate_hz
            ),
        )
        .with("option", e.path)
    })
}

/// The problem for a refused submission.
pub fn submit_error(e: SubmitError, trace_id: Uuid) -> ApiError {
    match e {
        SubmitError::QueueFull {
            capacity,
            retry_after_s,
        } => ApiError::unavailable(
            "queue-full",
            format!(
                "the job queue is full ({capacity} jobs waiting, --queue-capacity); retry in \
                 about {retry_after_s} s"
            ),
            retry_after_s,
        ),
        SubmitError::TraceNotFound => ApiError::not_found("trace", &trace_id.to_string()),
        SubmitError::ShuttingDown => ApiError::unavailable(
            "shutting-down",
            "the server is shutting down and takes no new jobs",
            5,
        ),
        SubmitError::Store(e) => e.into(),
    }
}

/// Create an analysis job for a stored trace.
///
/// Answers 202 once the job is recorded and queued; follow `Location`.
#[utoipa::path(
    post,
    path = "/v1/jobs",
    tag = "jobs",
    request_body = CreateJob,
    responses(
        (status = 202, description = "Queued", body = JobInfo,
         headers(("Location" = String, description = "The job's URL")))
    )
)]
pub async fn create_job(
    State(state): State<AppState>,
    uri: axum::http::Uri,
    ApiJson(req): ApiJson<CreateJob>,
) -> Result<Response, ApiError> {
    if let Some(query) = uri.query().filter(|q| !q.is_empty()) {
        let name = query.split('&').next().unwrap_or("");
        let name = name.split('=').next().unwrap_or("");
        return Err(ApiError::unprocessable(
            "unknown-parameter",
            format!(
                "POST /v1/jobs takes no query parameters (the options go in the body), got \
                 '{}'",
                super::error::clip(name, 64)
            ),
        ));
    }
    let options = options_json(req.options)?;
    let trace = state
        .store
        .get_trace(req.trace_id)
        .await?
        .ok_or_else(|| ApiError::not_found("trace", &req.trace_id.to_string()))?;
    check_against_trace(&options.parsed, &trace)?;
    let job = state
        .jobs
        .submit(&trace, options.json)
        .await
        .map_err(|e| submit_error(e, req.trace_id))?;
    let response = (StatusCode::ACCEPTED, axum::Json(JobInfo::new(&job, None))).into_response();
    Ok(with_location(response, &format!("/v1/jobs/{}", job.id)))
}

/// List jobs, newest first.
#[utoipa::path(
    get,
    path = "/v1/jobs",
    tag = "jobs",
    params(JobListQuery),
    responses((status = 200, description = "A page of jobs", body = JobList))
)]
pub async fn list_jobs(
    State(state): State<AppState>,
    ApiQuery(query): ApiQuery<JobListQuery>,
) -> Result<axum::Json<JobList>, ApiError> {
    let page = page(query.limit, query.before)?;
    let rows = state.store.list_jobs(page, query.status).await?;
    Ok(axum::Json(JobList {
        items: rows
            .iter()
            .map(|j| JobInfo::new(j, state.jobs.progress(j.id)))
            .collect(),
        next_before: next_before(&rows, page, |j| j.id),
    }))
}

async fn find(state: &AppState, id: &str) -> Result<JobRecord, ApiError> {
    let uuid = parse_id(id, "job")?;
    state
        .store
        .get_job(uuid)
        .await?
        .ok_or_else(|| ApiError::not_found("job", id))
}

/// A job's status: queued, running (with stage and fraction), done, failed (with a reason),
/// cancelled.
#[utoipa::path(
    get,
    path = "/v1/jobs/{id}",
    tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses((status = 200, description = "The job", body = JobInfo))
)]
pub async fn get_job(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<axum::Json<JobInfo>, ApiError> {
    let job = find(&state, &id).await?;
    Ok(axum::Json(JobInfo::new(&job, state.jobs.progress(job.id))))
}

/// The problem for a job that has no result (yet).
pub fn not_done(job: &JobRecord) -> ApiError {
    let reason = job.error.as_deref().unwrap_or("no reason recorded");
    let e = match job.status {
        JobStatus::Queued | JobStatus::Running => ApiError::conflict(
            "job-not-finished",
            format!(
                "job {} is {}; poll GET /v1/jobs/{} until it is done",
                job.id,
                job.status.as_str(),
                job.id
            ),
        ),
        JobStatus::Failed => {
            ApiError::conflict("job-failed", format!("job {} failed: {reason}", job.id))
        }
        _ => ApiError::conflict(
            "job-cancelled",
            format!("job {} was cancelled: {reason}", job.id),
        ),
    };
    let e = e.with("job_status", job.status.as_str());
    match &job.error_kind {
        Some(kind) => e.with("reason", kind.as_str()),
        None => e,
    }
}

/// The report of a finished job.
#[utoipa::path(
    get,
    path = "/v1/jobs/{id}/result",
    tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses((status = 200, description = "The report", body = Report))
)]
pub async fn get_result(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let job = find(&state, &id).await?;
    if job.status != JobStatus::Done {
        return Err(not_done(&job));
    }
    let json = state
        .store
        .get_job_result(job.id)
        .await?
        .ok_or_else(|| ApiError::internal("reading the report", "done job without a report"))?;
    Ok(json_text(json))
}

/// A response with a JSON text body as stored.
pub fn json_text(json: String) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/json"),
        )],
        json,
    )
        .into_response()
}

/// The compensated trace of a finished job (nm), as CSV (default), raw f32/f64, .npy or JSON.
///
/// The CSV has a `t_s` column and the analysed channel's name with the unit (`t_s,z_nm`), so
/// it reads back as an upload at the same rate.
#[utoipa::path(
    get,
    path = "/v1/jobs/{id}/corrected",
    tag = "jobs",
    params(("id" = String, Path, description = "Job id"), DownloadQuery),
    responses((status = 200, description = "The compensated samples", content(
        (String = "text/csv"),
        (RawBytes = "application/octet-stream"),
        (RawBytes = "application/x-npy"),
        (JsonSamples = "application/json"),
    )))
)]
pub async fn get_corrected(
    State(state): State<AppState>,
    Path(id): Path<String>,
    ApiQuery(query): ApiQuery<DownloadQuery>,
) -> Result<Response, ApiError> {
    let job = find(&state, &id).await?;
    let checksum = match (&job.status, &job.corrected_checksum_sha256) {
        (JobStatus::Done, Some(c)) => c.clone(),
        _ => return Err(not_done(&job)),
    };
    let format = query.format.map(Format::from).unwrap_or(Format::Csv);
    // Which compensated channel: the first unless `channel` names another section.
    let (j, name, checksum) = match query.channel.as_deref().filter(|c| !c.trim().is_empty()) {
        None => (0, job.channel.clone(), checksum),
        Some(wanted) => {
            let sections = report_channels(&state, &job).await?;
            if sections.is_empty() {
                // One analysed channel: only it can be asked for.
                let names = vec![job.channel.clone().unwrap_or_else(|| "0".to_string())];
                select_channel(&names, wanted).map_err(|e| unknown_channel(&job, e))?;
                (0, job.channel.clone(), checksum)
            } else {
                let names: Vec<String> = sections
                    .iter()
                    .enumerate()
                    .map(|(j, (name, _))| name.clone().unwrap_or_else(|| j.to_string()))
                    .collect();
                let j = select_channel(&names, wanted).map_err(|e| unknown_channel(&job, e))?;
                let (name, checksum) = sections[j].clone();
                (j, name, checksum)
            }
        }
    };
    let stem = if j == 0 {
        format!("corrected-{}", job.id)
    } else {
        format!("corrected-{}-{j}", job.id)
    };
    samples_response(
        &state,
        SampleFiles::channel_key(&state.files.result_key(job.id), j as u32),
        checksum,
        job.rate_hz,
        Unit::Nm,
        name.as_deref(),
        format,
        &stem,
    )
    .await
}

/// A 404: the job has no compensated trace of that channel (the detail lists its channels).
fn unknown_channel(job: &JobRecord, e: crate::trace::TraceError) -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "unknown-channel",
        format!("job {} analysed no such channel: {e}", job.id),
    )
}

/// The (name, compensated checksum) of each channel section of a finished job's report;
/// empty for a job on one channel.
async fn report_channels(
    state: &AppState,
    job: &JobRecord,
) -> Result<Vec<(Option<String>, String)>, ApiError> {
    #[derive(Deserialize)]
    struct Section {
        name: Option<String>,
        corrected_checksum_sha256: String,
    }
    #[derive(Deserialize)]
    struct Sections {
        #[serde(default)]
        channels: Vec<Section>,
    }
    let Some(text) = state.store.get_job_result(job.id).await? else {
        return Ok(Vec::new());
    };
    let parsed: Sections = serde_json::from_str(&text)
        .map_err(|e| ApiError::internal("reading the stored report", e))?;
    Ok(parsed
        .channels
        .into_iter()
        .map(|s| (s.name, s.corrected_checksum_sha256))
        .collect())
}

/// What `DELETE /v1/jobs/{id}` does.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct DeleteJobQuery {
    /// `false` (default): cancel the job. `true`: delete a finished job with its report and
    /// compensated trace (409 while it is queued or running: cancel it first).
    pub purge: Option<bool>,
}

/// Cancel a job (at once if queued, at the pipeline's next checkpoint if running), or with
/// `purge=true` delete a finished one.
///
/// Cancel: 200 with the cancelled job, 202 when a running job was asked to stop, 409 when it
/// had already finished. Purge: 204 once the job, its report and its compensated trace are
/// gone; 409 while it is queued or running.
#[utoipa::path(
    delete,
    path = "/v1/jobs/{id}",
    tag = "jobs",
    params(("id" = String, Path, description = "Job id"), DeleteJobQuery),
    responses(
        (status = 200, description = "Cancelled", body = JobInfo),
        (status = 202, description = "Running; asked to stop", body = JobInfo),
        (status = 204, description = "Purged: the job, its report and its compensated trace are deleted"),
    )
)]
pub async fn cancel_job(
    State(state): State<AppState>,
    Path(id): Path<String>,
    ApiQuery(query): ApiQuery<DeleteJobQuery>,
) -> Result<Response, ApiError> {
    if query.purge == Some(true) {
        return purge_job(&state, &id).await;
    }
    let uuid = parse_id(&id, "job")?;
    match state.jobs.cancel(uuid).await? {
        CancelOutcome::NotFound => Err(ApiError::not_found("job", &id)),
        CancelOutcome::Cancelled(job) => Ok(axum::Json(JobInfo::new(&job, None)).into_response()),
        CancelOutcome::Requested(job) => Ok((
            StatusCode::ACCEPTED,
            axum::Json(JobInfo::new(&job, state.jobs.progress(job.id))),
        )
            .into_response()),
        CancelOutcome::AlreadyFinished(job) if job.status == JobStatus::Cancelled => {
            Ok(axum::Json(JobInfo::new(&job, None)).into_response())
        }
        CancelOutcome::AlreadyFinished(job) => Err(ApiError::conflict(
            "job-finished",
            format!(
                "job {id} has already finished ({}); there is nothing to cancel",
                job.status.as_str()
            ),
        )
        .with("job_status", job.status.as_str())),
    }
}

/// Deletes a finished job's row (report included), then its compensated trace file.
async fn purge_job(state: &AppState, id: &str) -> Result<Response, ApiError> {
    let uuid = parse_id(id, "job")?;
    let files = match state.store.get_job(uuid).await? {
        Some(job) => report_channels(state, &job)
            .await
            .map_or(1, |s| s.len().max(1)),
        None => 1,
    };
    match state.store.delete_job(uuid).await? {
        DeleteOutcome::NotFound => Err(ApiError::not_found("job", id)),
        DeleteOutcome::InUse { .. } => Err(ApiError::conflict(
            "job-active",
            format!(
                "job {id} is queued or running; cancel it first (DELETE /v1/jobs/{id}), then \
                 purge it once it has stopped"
            ),
        )),
        DeleteOutcome::Deleted => {
            for j in 0..files as u32 {
                let key = SampleFiles::channel_key(&state.files.result_key(uuid), j);
                if let Err(e) = state.files.remove(&key).await {
                    // The row is gone, so the file is an orphan that the next start removes.
                    tracing::warn!(job = %uuid, error = %e, "cannot remove the compensated trace");
                }
            }
            Ok(StatusCode::NO_CONTENT.into_response())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn accepted(v: Value) -> Options {
        serde_json::from_str(&options_json(Some(v)).unwrap().json).unwrap()
    }

    #[test]
    fn whole_numbers_written_as_floats_fill_integer_options() {
        let o = accepted(serde_json::json!({
            "allan": {"alpha_per_m": [[2056.0, -1.0]], "taus": [1.0, 1e3]},
            "identification": {"ljung_box_lags": [10.0, 2e1], "acf_max_lag": 5e1},
            "compensation": {"q_scale": 10}
        }));
        assert_eq!(o.allan.alpha_per_m, Some(vec![(2056, -1)]));
        assert_eq!(
            o.allan.taus,
            crate::analysis::allan::TauSpec::Explicit(vec![1, 1000])
        );
        assert_eq!(o.identification.ljung_box_lags, vec![10, 20]);
        assert_eq!(o.identification.acf_max_lag, 50);
        assert_eq!(o.compensation.q_scale, 10.0);
    }

    #[test]
    fn fractions_and_out_of_range_numbers_stay_errors() {
        for bad in [
            serde_json::json!({"identification": {"acf_max_lag": 50.5}}),
            serde_json::json!({"identification": {"acf_max_lag": -3.0}}),
            serde_json::json!({"identification": {"acf_max_lag": 1e30}}),
        ] {
            let err = options_json(Some(bad.clone())).unwrap_err();
            assert_eq!(err.status, StatusCode::UNPROCESSABLE_ENTITY, "{bad}");
            assert_eq!(err.kind, "invalid-options");
        }
    }
}
