//! `/v1/traces`: upload, list, metadata, sample download, delete.

use axum::extract::{Path, Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::openapi::schema::{KnownFormat, ObjectBuilder, SchemaFormat, Type};
use utoipa::openapi::{RefOr, Schema};
use utoipa::{IntoParams, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;
use uuid::Uuid;

use super::AppState;
use super::error::{ApiError, ApiQuery};
use super::trace_io;
use super::upload::{self, UnitParam, UploadForm, UploadQuery};
use crate::store::files::SampleFiles;
use crate::store::{ChannelRecord, DeleteOutcome, Page, TraceRecord, rfc3339};
use crate::trace::{Format, Unit};

/// The routes of this module that answer within the request timeout.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list_traces))
        .routes(routes!(get_trace, delete_trace))
        .routes(routes!(download_samples))
}

/// The upload route: no total timeout (its body reads have an idle timeout instead).
pub fn upload_router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(upload_trace))
}

/// Raw bytes in a request or response body (OpenAPI `string`/`binary`).
pub struct RawBytes;

impl utoipa::PartialSchema for RawBytes {
    fn schema() -> RefOr<Schema> {
        ObjectBuilder::new()
            .schema_type(Type::String)
            .format(Some(SchemaFormat::KnownFormat(KnownFormat::Binary)))
            .into()
    }
}

impl ToSchema for RawBytes {}

/// A trace as JSON (`Content-Type: application/json`).
#[derive(Debug, Deserialize, ToSchema)]
#[allow(dead_code)]
#[schema(example = json!({
    "rate_hz": 1000.0,
    "unit": "nm",
    "samples": [0.5, 1.9, 2.2, 0.7, -0.4, -1.8, -2.5, -1.1, 0.3, 1.6,
                2.4, 1.2, -0.2, -1.5, -2.1, -0.9, 0.8, 1.7, 0.1, -1.3]
}))]
pub struct JsonTrace {
    /// Sampling rate in Hz.
    #[schema(exclusive_minimum = 0)]
    pub rate_hz: Option<f64>,
    /// The samples, in `unit` (at least 20).
    #[schema(min_items = 20)]
    pub samples: Vec<f64>,
    pub unit: Option<UnitParam>,
    #[schema(exclusive_minimum = 0)]
    pub scale_nm_per_v: Option<f64>,
}

/// Samples as JSON, as the downloads write them (`format=json`): in nm, any length. A
/// stored trace has at least 20 samples, but a compensated trace of a differenced series
/// has one fewer, so the response has no minimum (unlike [`JsonTrace`], the upload).
#[derive(Debug, ToSchema)]
#[allow(dead_code)]
pub struct JsonSamples {
    /// Sampling rate in Hz.
    pub rate_hz: f64,
    /// Always `nm`.
    #[schema(example = "nm")]
    pub unit: String,
    /// The samples, nm.
    pub samples: Vec<f64>,
}

/// A stored trace.
#[derive(Debug, Serialize, ToSchema)]
pub struct TraceInfo {
    pub id: Uuid,
    /// The uploaded file's name, if known.
    pub name: Option<String>,
    /// The format it was uploaded in.
    #[schema(example = "csv")]
    pub format: String,
    /// The column read from a multi-column file: channel 0's name.
    pub column: Option<String>,
    /// The unit it was recorded in; stored samples are in nm.
    #[schema(example = "nm")]
    pub unit: String,
    /// Calibration of a volt trace, nm per V.
    pub scale_nm_per_v: Option<f64>,
    /// Number of samples.
    pub samples: u64,
    pub rate_hz: f64,
    pub duration_s: f64,
    /// Size of the stored f64 sample file.
    pub bytes: u64,
    /// SHA-256 of the stored f64 sample file (`GET .../samples?format=f64`), hex.
    pub checksum_sha256: String,
    /// RFC 3339 UTC.
    pub created_at: String,
    /// Where to download the samples.
    pub samples_url: String,
    /// Every channel the trace keeps, channel 0 (the one described above) first: all the
    /// data channels of a multi-channel upload, each in its own sample file.
    pub channels: Vec<ChannelRecord>,
}

impl From<&TraceRecord> for TraceInfo {
    fn from(t: &TraceRecord) -> Self {
        TraceInfo {
            id: t.id,
            name: t.name.clone(),
            format: t.format.clone(),
            column: t.column.clone(),
            unit: t.unit.clone(),
            scale_nm_per_v: t.scale_nm_per_v,
            samples: t.samples,
            rate_hz: t.rate_hz,
            duration_s: t.samples as f64 / t.rate_hz,
            bytes: t.bytes,
            checksum_sha256: t.checksum_sha256.clone(),
            created_at: rfc3339(t.created_ms),
            samples_url: format!("/v1/traces/{}/samples", t.id),
            channels: t.channels.clone(),
        }
    }
}

/// A page of traces, newest first.
#[derive(Debug, Serialize, ToSchema)]
pub struct TraceList {
    pub items: Vec<TraceInfo>,
    /// Pass as `before` for the next page; null on the last page.
    pub next_before: Option<Uuid>,
}

/// Paging of a list.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct ListQuery {
    /// Page size, 1 to 1000 (default 50).
    #[param(minimum = 1, maximum = 1000)]
    pub limit: Option<u32>,
    /// Only items older than this id (the previous page's `next_before`).
    pub before: Option<Uuid>,
}

/// The store's page for a list query's `limit` (default 50, checked) and `before`.
pub fn page(limit: Option<u32>, before: Option<Uuid>) -> Result<Page, ApiError> {
    let limit = limit.unwrap_or(50);
    if !(1..=1000).contains(&limit) {
        return Err(ApiError::bad_request(
            "invalid-query",
            format!("limit must be between 1 and 1000, got {limit}"),
        ));
    }
    Ok(Page { limit, before })
}

/// The cursor of the next page: the last row's id when the page is full, else none.
pub fn next_before<T>(rows: &[T], page: Page, id: impl Fn(&T) -> Uuid) -> Option<Uuid> {
    if rows.len() == page.limit as usize {
        rows.last().map(id)
    } else {
        None
    }
}

/// The format of a sample download.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct DownloadQuery {
    /// csv, f32, f64 (raw little-endian), npy or json; samples in nm.
    pub format: Option<DownloadFormat>,
    /// The channel of a multi-channel trace (`/samples`; default channel 0) or of a
    /// multi-channel job (`/corrected`; default the first analysed): its name
    /// (`group/channel`, or the bare name where unique) or its 0-based position.
    pub channel: Option<String>,
}

/// The formats samples are downloaded in (TDMS and HDF5 are read, never written).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum DownloadFormat {
    /// Delimited text: a time column and the samples.
    Csv,
    /// Raw little-endian f32.
    F32,
    /// Raw little-endian f64.
    F64,
    /// NumPy `.npy`.
    Npy,
    /// JSON `{"rate_hz": .., "samples": [..], "unit": ..}`.
    Json,
}

impl From<DownloadFormat> for Format {
    fn from(f: DownloadFormat) -> Format {
        match f {
            DownloadFormat::Csv => Format::Csv,
            DownloadFormat::F32 => Format::F32,
            DownloadFormat::F64 => Format::F64,
            DownloadFormat::Npy => Format::Npy,
            DownloadFormat::Json => Format::Json,
        }
    }
}

/// A CSV upload for the docs: a time column (giving the rate, 1 kHz) and 20 samples in nm.
pub const EXAMPLE_CSV: &str = "t_s,x_nm\n0.000,0.5\n0.001,1.9\n0.002,2.2\n0.003,0.7\n\
    0.004,-0.4\n0.005,-1.8\n0.006,-2.5\n0.007,-1.1\n0.008,0.3\n0.009,1.6\n0.010,2.4\n\
    0.011,1.2\n0.012,-0.2\n0.013,-1.5\n0.014,-2.1\n0.015,-0.9\n0.016,0.8\n0.017,1.7\n\
    0.018,0.1\n0.019,-1.3\n";

/// Parses an id from a path; a malformed id is as unknown as a missing one.
pub fn parse_id(raw: &str, what: &str) -> Result<Uuid, ApiError> {
    Uuid::parse_str(raw).map_err(|_| ApiError::not_found(what, raw))
}

/// Upload a trace.
///
/// The body is CSV/TSV, raw little-endian samples, NumPy `.npy`, JSON, or a browser's
/// multipart form with a `file` part; the format comes from `?format`, else `Content-Type`.
/// The samples are stored (fsynced, checksummed) before the 201.
#[utoipa::path(
    post,
    path = "/v1/traces",
    tag = "traces",
    params(UploadQuery),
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
        (status = 201, description = "Stored", body = TraceInfo,
         headers(("Location" = String, description = "The trace's URL")))
    )
)]
pub async fn upload_trace(
    State(state): State<AppState>,
    ApiQuery(query): ApiQuery<UploadQuery>,
    req: Request,
) -> Result<Response, ApiError> {
    let started = std::time::Instant::now();
    let spooled = upload::receive(&state, query, req).await?;
    let received = started.elapsed();
    let record = upload::store(&state, spooled).await?;
    tracing::info!(
        trace = %record.id,
        samples = record.samples,
        receive_ms = received.as_millis() as u64,
        store_ms = (started.elapsed() - received).as_millis() as u64,
        "trace stored"
    );
    Ok(created(&record))
}

/// The 201 answer for a stored trace.
pub fn created(record: &TraceRecord) -> Response {
    let response = (StatusCode::CREATED, axum::Json(TraceInfo::from(record))).into_response();
    with_location(response, &format!("/v1/traces/{}", record.id))
}

/// `response` with a `Location` header (ids and paths are always valid header text).
pub fn with_location(mut response: Response, path: &str) -> Response {
    if let Ok(v) = HeaderValue::from_str(path) {
        response.headers_mut().insert(header::LOCATION, v);
    }
    response
}

/// List traces, newest first.
#[utoipa::path(
    get,
    path = "/v1/traces",
    tag = "traces",
    params(ListQuery),
    responses((status = 200, description = "A page of traces", body = TraceList))
)]
pub async fn list_traces(
    State(state): State<AppState>,
    ApiQuery(query): ApiQuery<ListQuery>,
) -> Result<axum::Json<TraceList>, ApiError> {
    let page = page(query.limit, query.before)?;
    let rows = state.store.list_traces(page).await?;
    Ok(axum::Json(TraceList {
        items: rows.iter().map(TraceInfo::from).collect(),
        next_before: next_before(&rows, page, |t| t.id),
    }))
}

/// A trace's metadata.
#[utoipa::path(
    get,
    path = "/v1/traces/{id}",
    tag = "traces",
    params(("id" = String, Path, description = "Trace id")),
    responses((status = 200, description = "The trace", body = TraceInfo))
)]
pub async fn get_trace(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<axum::Json<TraceInfo>, ApiError> {
    let uuid = parse_id(&id, "trace")?;
    let record = state
        .store
        .get_trace(uuid)
        .await?
        .ok_or_else(|| ApiError::not_found("trace", &id))?;
    Ok(axum::Json(TraceInfo::from(&record)))
}

/// How many channel files a trace has (read before its row is deleted; at least channel 0,
/// which a failed look-up still removes).
async fn channel_count(state: &AppState, id: Uuid) -> u32 {
    match state.store.get_trace(id).await {
        Ok(Some(t)) => (t.channels.len() as u32).max(1),
        _ => 1,
    }
}

/// Removes the sample files of a deleted trace's channels. A failure is logged: the row is
/// gone, so the file is an orphan that the next start removes.
async fn remove_files(state: &AppState, id: Uuid, channels: u32) {
    for idx in 0..channels {
        if let Err(e) = state
            .files
            .remove(&SampleFiles::channel_key(&state.files.trace_key(id), idx))
            .await
        {
            tracing::warn!(trace = %id, channel = idx, error = %e, "cannot remove the sample file");
        }
    }
}

/// Removes a trace stored by a request that then failed (its row, then its sample file);
/// failures are logged, the file left for the next start's sweep.
pub async fn discard(state: &AppState, id: Uuid) {
    let channels = channel_count(state, id).await;
    match state.store.delete_trace(id).await {
        Ok(DeleteOutcome::Deleted) => remove_files(state, id, channels).await,
        Ok(other) => tracing::warn!(trace = %id, ?other, "the refused upload was not removed"),
        Err(e) => tracing::warn!(trace = %id, error = %e, "cannot remove the refused upload"),
    }
}

/// Delete a trace and its samples (refused while queued or running jobs use it).
#[utoipa::path(
    delete,
    path = "/v1/traces/{id}",
    tag = "traces",
    params(("id" = String, Path, description = "Trace id")),
    responses((status = 204, description = "Deleted"))
)]
pub async fn delete_trace(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    let uuid = parse_id(&id, "trace")?;
    let channels = channel_count(&state, uuid).await;
    match state.store.delete_trace(uuid).await? {
        DeleteOutcome::NotFound => Err(ApiError::not_found("trace", &id)),
        DeleteOutcome::InUse { active_jobs } => Err(ApiError::conflict(
            "trace-in-use",
            format!(
                "trace {id} is used by {active_jobs} queued or running job(s); cancel them \
                 (DELETE /v1/jobs/{{id}}) or wait for them to finish"
            ),
        )
        .with("active_jobs", active_jobs)),
        DeleteOutcome::Deleted => {
            remove_files(&state, uuid, channels).await;
            Ok(StatusCode::NO_CONTENT)
        }
    }
}

/// Download a trace's samples (nm).
#[utoipa::path(
    get,
    path = "/v1/traces/{id}/samples",
    tag = "traces",
    params(("id" = String, Path, description = "Trace id"), DownloadQuery),
    responses((status = 200, description = "The samples", content(
        (String = "text/csv"),
        (RawBytes = "application/octet-stream"),
        (RawBytes = "application/x-npy"),
        (JsonSamples = "application/json"),
    )))
)]
pub async fn download_samples(
    State(state): State<AppState>,
    Path(id): Path<String>,
    ApiQuery(query): ApiQuery<DownloadQuery>,
) -> Result<Response, ApiError> {
    let uuid = parse_id(&id, "trace")?;
    let record = state
        .store
        .get_trace(uuid)
        .await?
        .ok_or_else(|| ApiError::not_found("trace", &id))?;
    let format = query.format.map(Format::from).unwrap_or(Format::F64);
    // Stored samples are nm, except a volt channel uploaded without a scale.
    let unit_of = |unit: &str, scale: Option<f64>| {
        if unit == "V" && scale.is_none() {
            Unit::V
        } else {
            Unit::Nm
        }
    };
    let Some(wanted) = query.channel.as_deref().filter(|c| !c.trim().is_empty()) else {
        return samples_response(
            &state,
            state.files.trace_key(uuid),
            record.checksum_sha256.clone(),
            record.rate_hz,
            unit_of(&record.unit, record.scale_nm_per_v),
            record.column.as_deref(),
            format,
            &format!("trace-{uuid}"),
        )
        .await;
    };
    let channel = &record.channels[channel_index(&record, wanted)?];
    samples_response(
        &state,
        SampleFiles::channel_key(&state.files.trace_key(uuid), channel.idx),
        channel.checksum_sha256.clone(),
        record.rate_hz,
        unit_of(&channel.unit, channel.scale_nm_per_v),
        channel.name.as_deref(),
        format,
        &format!("trace-{uuid}-{}", channel.idx),
    )
    .await
}

/// The position in `record.channels` of the channel `wanted` names
/// ([`crate::trace::select_channel`]); else a 404 `unknown-channel` (the trace has no such
/// channel) listing the channels.
pub fn channel_index(record: &TraceRecord, wanted: &str) -> Result<usize, ApiError> {
    crate::trace::select_channel(&record.channel_names(), wanted).map_err(|e| {
        ApiError::new(
            StatusCode::NOT_FOUND,
            "unknown-channel",
            format!("trace {}: {e}", record.id),
        )
    })
}

fn ext_of(format: Format) -> &'static str {
    match format {
        Format::Csv => "csv",
        Format::F32 => "f32",
        Format::F64 => "f64",
        Format::Npy => "npy",
        Format::Json => "json",
        Format::Tdms => "tdms",
        Format::Hdf5 => "hdf5",
    }
}

/// Reads a checksummed sample object of samples in `unit` and answers it in `format`;
/// `channel` names the column the samples came from (the CSV header).
#[allow(clippy::too_many_arguments)]
pub async fn samples_response(
    state: &AppState,
    key: crate::store::files::Key,
    checksum: String,
    rate_hz: f64,
    unit: Unit,
    channel: Option<&str>,
    format: Format,
    stem: &str,
) -> Result<Response, ApiError> {
    if matches!(format, Format::Tdms | Format::Hdf5) {
        return Err(ApiError::bad_request(
            "invalid-parameter",
            format!(
                "{} is an upload format; download samples as csv, f32, f64, npy or json",
                ext_of(format)
            ),
        ));
    }
    let files = state.files.clone();
    let channel = channel.map(str::to_string);
    let encoded = tokio::task::spawn_blocking(move || {
        let samples = files
            .read(&key, &checksum)
            .map_err(|e| ApiError::internal("reading the sample file", e))?;
        trace_io::encode(&samples, rate_hz, unit, format, channel.as_deref()).map_err(|e| {
            // Values the format cannot hold (f32 overflow): the trace's data conflicts with the
            // representation asked for.
            ApiError::conflict(
                "not-representable",
                format!(
                    "the samples cannot be written as {}: {e}; ask for format=f64",
                    ext_of(format)
                ),
            )
        })
    })
    .await
    .map_err(|e| ApiError::internal("encoding the samples", e))??;
    let (content_type, ext) = match format {
        Format::Csv => ("text/csv", "csv"),
        Format::F32 => ("application/octet-stream", "f32"),
        Format::F64 => ("application/octet-stream", "f64"),
        Format::Npy => ("application/x-npy", "npy"),
        Format::Json => ("application/json", "json"),
        Format::Tdms | Format::Hdf5 => ("application/octet-stream", ext_of(format)),
    };
    let mut headers = HeaderMap::new();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{stem}.{ext}\"")) {
        headers.insert(header::CONTENT_DISPOSITION, v);
    }
    Ok((headers, encoded).into_response())
}
