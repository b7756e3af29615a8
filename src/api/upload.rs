//! Receiving a trace upload: the body (raw, or the file part of a multipart form) is streamed
//! to a temp file with a byte limit and an idle timeout, then parsed by the trace reader on the
//! blocking pool, stored as a checksummed f64 file, and only then recorded in the store.
//!
//! The body never sits in memory whole: it goes to `tmp/` as it arrives (buffered 256 KiB), and
//! the reader streams from that file. The idle timeout replaces a total timeout for uploads, so
//! a large trace on a slow link is not cut while bytes keep coming.
//!
//! Costs: the body once on disk (temp), the samples once in memory (8 bytes each) while they
//! are parsed and written, the sample file on disk.

use std::path::PathBuf;
use std::time::Duration;

use axum::body::Body;
use axum::extract::{FromRequest, Multipart, Request};
use axum::http::{StatusCode, header};
use http_body_util::BodyExt;
use serde::Deserialize;
use sha2::{Digest, Sha256};
use tokio::io::AsyncWriteExt;
use utoipa::{IntoParams, ToSchema};
use uuid::Uuid;

use super::AppState;
use super::error::{ApiError, rejection};
use super::trace_io::{self, ReadParams};
use crate::store::files::{self, SampleFiles, Written};
use crate::store::{ChannelRecord, TraceRecord, now_ms};
use crate::trace::{Format, Trace, Unit};

/// The unit a trace was recorded in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum UnitParam {
    /// Nanometres.
    Nm,
    /// Micrometres.
    Um,
    /// Volts from the QPD; needs `scale_nm_per_v`.
    #[serde(rename = "V", alias = "v")]
    V,
}

impl From<UnitParam> for Unit {
    fn from(u: UnitParam) -> Unit {
        match u {
            UnitParam::Nm => Unit::Nm,
            UnitParam::Um => Unit::Um,
            UnitParam::V => Unit::V,
        }
    }
}

/// A trace file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum FormatParam {
    /// Delimited text (comma, semicolon, tab or whitespace), optional header.
    Csv,
    /// Raw little-endian f32.
    F32,
    /// Raw little-endian f64.
    F64,
    /// NumPy `.npy`.
    Npy,
    /// JSON `{"rate_hz": .., "samples": [..], "unit": ..}`.
    Json,
    /// NI TDMS (upload only): the channel by `column` (`group/channel` or its bare name),
    /// the rate from its `wf_increment`.
    Tdms,
    /// HDF5 in LUMICKS Bluelake's layout (upload only): the dataset by `column`
    /// (`group/dataset` or its bare name), the rate from its "Sample rate (Hz)" attribute.
    #[serde(alias = "h5")]
    Hdf5,
}

impl From<FormatParam> for Format {
    fn from(f: FormatParam) -> Format {
        match f {
            FormatParam::Csv => Format::Csv,
            FormatParam::F32 => Format::F32,
            FormatParam::F64 => Format::F64,
            FormatParam::Npy => Format::Npy,
            FormatParam::Json => Format::Json,
            FormatParam::Tdms => Format::Tdms,
            FormatParam::Hdf5 => Format::Hdf5,
        }
    }
}

/// The sample type of a raw `application/octet-stream` body.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Dtype {
    F32,
    F64,
}

/// How to read an uploaded trace (query parameters, or fields of a multipart form).
#[derive(Debug, Clone, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct UploadQuery {
    /// Sampling rate in Hz; required unless the file carries it (a CSV time column, JSON
    /// `rate_hz`).
    #[param(exclusive_minimum = 0)]
    pub rate_hz: Option<f64>,
    /// The unit of the samples (default nm).
    pub unit: Option<UnitParam>,
    /// Calibration in nm per volt, required for `unit=V`.
    #[param(exclusive_minimum = 0)]
    pub scale_nm_per_v: Option<f64>,
    /// The column of a multi-column CSV or 2-D `.npy` (a header name or a 0-based index), or
    /// the channel of a TDMS or HDF5 file (`group/channel`, or the bare name where unique):
    /// the trace's channel 0. Every other data channel of the file is kept too; without
    /// `column`, channel 0 is the first position channel (not a sum, total, force, time or
    /// trigger channel).
    pub column: Option<String>,
    /// A reference column or channel of the same file (a fixed bead) subtracted sample by
    /// sample from `column`; it must have the same rate and length.
    pub reference_column: Option<String>,
    /// Sample type of a raw `application/octet-stream` body (default f64).
    pub dtype: Option<Dtype>,
    /// The format, overriding the one implied by `Content-Type`.
    pub format: Option<FormatParam>,
    /// A name for the trace (a multipart upload uses the file's name).
    pub name: Option<String>,
}

/// The multipart form of an upload (what a browser's file input sends). Other fields are
/// refused.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
pub struct UploadForm {
    /// The trace file; its format comes from `format`, else its extension (`.csv`, `.tsv`,
    /// `.txt`, `.npy`, `.json`, `.f32`, `.f64`, `.bin`, `.tdms`, `.h5`, `.hdf5`), else its part's
    /// content type.
    #[schema(value_type = String, format = Binary)]
    pub file: Vec<u8>,
    #[schema(exclusive_minimum = 0)]
    pub rate_hz: Option<f64>,
    pub unit: Option<UnitParam>,
    #[schema(exclusive_minimum = 0)]
    pub scale_nm_per_v: Option<f64>,
    pub column: Option<String>,
    pub reference_column: Option<String>,
    pub dtype: Option<Dtype>,
    pub format: Option<FormatParam>,
    pub name: Option<String>,
    /// Only for `POST /v1/analyze`: pipeline options (JSON).
    #[schema(value_type = Option<crate::analysis::pipeline::Options>)]
    pub options: Option<serde_json::Value>,
}

/// A temp file removed when dropped.
#[derive(Debug)]
pub struct TempFile(pub PathBuf);

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// An upload whose body is on disk, not yet parsed.
#[derive(Debug)]
pub struct Spooled {
    pub file: TempFile,
    pub bytes: u64,
    /// SHA-256 (hex) of the body as received.
    pub sha256: String,
    pub format: Format,
    pub params: UploadQuery,
    /// Pipeline options given as a multipart field (for `/v1/analyze`).
    pub options: Option<String>,
}

const ACCEPTED: &str = "text/csv, text/tab-separated-values, text/plain, \
                        application/octet-stream (with ?dtype=f32|f64), application/x-npy, \
                        application/json, application/x-tdms, application/x-hdf5, \
                        multipart/form-data";

/// The format implied by a media type (`None` when it implies none).
fn format_of_media_type(essence: &str, dtype: Option<Dtype>) -> Option<Format> {
    match essence {
        "text/csv" | "text/tab-separated-values" | "text/plain" | "application/csv" => {
            Some(Format::Csv)
        }
        "application/octet-stream" => Some(match dtype {
            Some(Dtype::F32) => Format::F32,
            _ => Format::F64,
        }),
        "application/x-npy" | "application/npy" => Some(Format::Npy),
        "application/json" => Some(Format::Json),
        "application/x-tdms" | "application/tdms" => Some(Format::Tdms),
        "application/x-hdf5" | "application/x-hdf" | "application/hdf5" => Some(Format::Hdf5),
        _ => None,
    }
}

/// The format implied by a file name's extension.
fn format_of_name(name: &str, dtype: Option<Dtype>) -> Option<Format> {
    let ext = name.rsplit_once('.')?.1.to_ascii_lowercase();
    match ext.as_str() {
        "csv" | "tsv" | "txt" | "dat" => Some(Format::Csv),
        "npy" => Some(Format::Npy),
        "json" => Some(Format::Json),
        "f32" => Some(Format::F32),
        "f64" => Some(Format::F64),
        "tdms" => Some(Format::Tdms),
        "h5" | "hdf5" => Some(Format::Hdf5),
        "bin" | "raw" => Some(match dtype {
            Some(Dtype::F32) => Format::F32,
            _ => Format::F64,
        }),
        _ => None,
    }
}

fn media_essence(req: &Request) -> Option<String> {
    let ct = req.headers().get(header::CONTENT_TYPE)?.to_str().ok()?;
    Some(ct.split(';').next()?.trim().to_ascii_lowercase())
}

/// Empty `column` and `name` mean "not given" (what an empty form field or `?column=` sends).
fn normalise(params: &mut UploadQuery) {
    for field in [
        &mut params.column,
        &mut params.reference_column,
        &mut params.name,
    ] {
        if field.as_deref().is_some_and(|v| v.trim().is_empty()) {
            *field = None;
        }
    }
}

/// Checks the numeric parameters before any byte of the body is read.
fn validate(params: &UploadQuery) -> Result<(), ApiError> {
    if let Some(r) = params.rate_hz
        && !(r.is_finite() && r > 0.0)
    {
        return Err(ApiError::bad_request(
            "invalid-parameter",
            format!("rate_hz must be a positive finite number of Hz, got {r}"),
        ));
    }
    if let Some(s) = params.scale_nm_per_v
        && !(s.is_finite() && s > 0.0)
    {
        return Err(ApiError::bad_request(
            "invalid-parameter",
            format!("scale_nm_per_v must be a positive finite number of nm/V, got {s}"),
        ));
    }
    Ok(())
}

/// Streams the request body (raw or multipart) to a temp file.
pub async fn receive(
    state: &AppState,
    mut params: UploadQuery,
    req: Request,
) -> Result<Spooled, ApiError> {
    normalise(&mut params);
    validate(&params)?;
    let limit = state.limits.max_body_bytes;
    if let Some(len) = req
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok())
        && len > limit
    {
        return Err(ApiError::body_too_large(limit));
    }
    let essence = media_essence(&req);
    if essence.as_deref() == Some("multipart/form-data") {
        return receive_multipart(state, params, req).await;
    }
    let format = match params.format {
        Some(f) => Format::from(f),
        None => essence
            .as_deref()
            .and_then(|e| format_of_media_type(e, params.dtype))
            .ok_or_else(|| {
                ApiError::new(
                    StatusCode::UNSUPPORTED_MEDIA_TYPE,
                    "unsupported-media-type",
                    format!(
                        "cannot tell the trace's format from Content-Type {}; send one of \
                         {ACCEPTED}, or name it with ?format=csv|f32|f64|npy|json|tdms|hdf5",
                        essence
                            .as_deref()
                            .map_or("(none)".to_string(), |e| format!("'{e}'"))
                    ),
                )
            })?,
    };
    let file = TempFile(state.files.tmp_path("upload"));
    let mut out = Spool::create(&file, limit).await?;
    spool_body(req.into_body(), &mut out, state.limits.request_timeout).await?;
    let (bytes, sha256) = out.finish().await?;
    Ok(Spooled {
        file,
        bytes,
        sha256,
        format,
        params,
        options: None,
    })
}

/// Write buffer of one upload's temp file: few system calls, and 200 concurrent uploads still
/// hold only 50 MB of buffers.
const SPOOL_BUFFER: usize = 256 << 10;

/// An upload being written to its temp file, hashed (SHA-256) and counted as it arrives, so
/// that a raw f64 upload's temp file can become the sample file without a second pass.
struct Spool {
    out: tokio::io::BufWriter<tokio::fs::File>,
    hasher: Sha256,
    bytes: u64,
    limit: u64,
}

impl Spool {
    async fn create(file: &TempFile, limit: u64) -> Result<Spool, ApiError> {
        let f = tokio::fs::File::create(&file.0)
            .await
            .map_err(|e| ApiError::internal("creating the upload's temp file", e))?;
        Ok(Spool {
            out: tokio::io::BufWriter::with_capacity(SPOOL_BUFFER, f),
            hasher: Sha256::new(),
            bytes: 0,
            limit,
        })
    }

    async fn write(&mut self, data: &[u8]) -> Result<(), ApiError> {
        self.bytes += data.len() as u64;
        if self.bytes > self.limit {
            return Err(ApiError::body_too_large(self.limit));
        }
        self.hasher.update(data);
        self.out
            .write_all(data)
            .await
            .map_err(|e| ApiError::internal("writing the upload's temp file", e))
    }

    /// Flushes; returns the size and the SHA-256 (hex) of what was written.
    async fn finish(mut self) -> Result<(u64, String), ApiError> {
        self.out
            .flush()
            .await
            .map_err(|e| ApiError::internal("writing the upload's temp file", e))?;
        Ok((self.bytes, files::hex(&self.hasher.finalize())))
    }
}

fn stalled(idle: Duration) -> ApiError {
    ApiError::new(
        StatusCode::REQUEST_TIMEOUT,
        "upload-stalled",
        format!(
            "the upload stalled: no data arrived for {} s (--request-timeout-s)",
            idle.as_secs_f64()
        ),
    )
}

async fn spool_body(body: Body, out: &mut Spool, idle: Duration) -> Result<(), ApiError> {
    let mut body = body;
    loop {
        let frame = match tokio::time::timeout(idle, body.frame()).await {
            Err(_) => return Err(stalled(idle)),
            Ok(None) => return Ok(()),
            Ok(Some(Err(e))) if over_limit(&e) => {
                return Err(ApiError::body_too_large(out.limit));
            }
            Ok(Some(Err(e))) => {
                return Err(ApiError::bad_request(
                    "body-read",
                    format!("the request body could not be read: {e}"),
                ));
            }
            Ok(Some(Ok(frame))) => frame,
        };
        if let Ok(data) = frame.into_data() {
            out.write(&data).await?;
        }
    }
}

/// Whether a body read failed on the body limit (tower-http's `RequestBodyLimitLayer`).
fn over_limit(e: &axum::Error) -> bool {
    let mut source: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(err) = source {
        if err.is::<http_body_util::LengthLimitError>() {
            return true;
        }
        source = err.source();
    }
    false
}

fn form_value<T: std::str::FromStr>(field: &str, text: &str) -> Result<T, ApiError>
where
    T::Err: std::fmt::Display,
{
    text.trim().parse::<T>().map_err(|e| {
        ApiError::bad_request(
            "invalid-form-field",
            format!("form field '{field}': '{text}' is not valid: {e}"),
        )
    })
}

fn form_enum<T: serde::de::DeserializeOwned>(field: &str, text: &str) -> Result<T, ApiError> {
    serde_json::from_value(serde_json::Value::String(text.trim().to_string())).map_err(|e| {
        ApiError::bad_request("invalid-form-field", format!("form field '{field}': {e}"))
    })
}

const KNOWN_FIELDS: [&str; 9] = [
    "rate_hz",
    "unit",
    "scale_nm_per_v",
    "column",
    "reference_column",
    "dtype",
    "format",
    "name",
    "options",
];

fn unknown_field(name: &str) -> ApiError {
    ApiError::bad_request(
        "invalid-form-field",
        format!(
            "unknown form field '{name}'; expected file, {}",
            KNOWN_FIELDS.join(", ")
        ),
    )
}

/// Streams the file part of a multipart form to a temp file; the other fields are parameters.
async fn receive_multipart(
    state: &AppState,
    mut params: UploadQuery,
    req: Request,
) -> Result<Spooled, ApiError> {
    let limit = state.limits.max_body_bytes;
    let idle = state.limits.request_timeout;
    let mp_err = |e: axum::extract::multipart::MultipartError| {
        rejection(e.status(), e.body_text(), limit, "multipart form")
    };
    let mut form = Multipart::from_request(req, state)
        .await
        .map_err(|e| rejection(e.status(), e.body_text(), limit, "multipart form"))?;
    type FilePart = (TempFile, u64, String, Option<String>, Option<String>);
    let mut file: Option<FilePart> = None;
    let mut options = None;
    loop {
        let field = match tokio::time::timeout(idle, form.next_field()).await {
            Err(_) => return Err(stalled(idle)),
            Ok(r) => r.map_err(mp_err)?,
        };
        let Some(mut field) = field else { break };
        let name = field.name().unwrap_or("").to_string();
        if name == "file" || field.file_name().is_some() {
            if file.is_some() {
                return Err(ApiError::bad_request(
                    "multiple-files",
                    "the form has more than one file; upload one trace per request",
                ));
            }
            let file_name = field.file_name().map(base_name);
            let part_type = field.content_type().map(|s| s.to_ascii_lowercase());
            let tmp = TempFile(state.files.tmp_path("upload"));
            let mut out = Spool::create(&tmp, limit).await?;
            loop {
                let chunk = match tokio::time::timeout(idle, field.chunk()).await {
                    Err(_) => return Err(stalled(idle)),
                    Ok(r) => r.map_err(mp_err)?,
                };
                let Some(chunk) = chunk else { break };
                out.write(&chunk).await?;
            }
            let (n, sha256) = out.finish().await?;
            file = Some((tmp, n, sha256, file_name, part_type));
            continue;
        }
        let text = match tokio::time::timeout(idle, field.text()).await {
            Err(_) => return Err(stalled(idle)),
            Ok(r) => r.map_err(mp_err)?,
        };
        // An empty field, or a client's rendering of a null, means "not given".
        let absent = matches!(text.trim(), "" | "null");
        if absent && name != "file" {
            if !KNOWN_FIELDS.contains(&name.as_str()) {
                return Err(unknown_field(&name));
            }
            continue;
        }
        match name.as_str() {
            "rate_hz" => params.rate_hz = Some(form_value(&name, &text)?),
            "scale_nm_per_v" => params.scale_nm_per_v = Some(form_value(&name, &text)?),
            "unit" => params.unit = Some(form_enum(&name, &text)?),
            "dtype" => params.dtype = Some(form_enum(&name, &text)?),
            "format" => params.format = Some(form_enum(&name, &text)?),
            "column" => params.column = Some(text.trim().to_string()),
            "reference_column" => params.reference_column = Some(text.trim().to_string()),
            "name" => params.name = Some(base_name(&text)),
            "options" => options = Some(text),
            other => return Err(unknown_field(other)),
        }
    }
    normalise(&mut params);
    validate(&params)?;
    let Some((tmp, bytes, sha256, file_name, part_type)) = file else {
        return Err(ApiError::bad_request(
            "missing-file",
            "the multipart form has no file part (a field named 'file')",
        ));
    };
    let format = params
        .format
        .map(Format::from)
        .or_else(|| {
            file_name
                .as_deref()
                .and_then(|n| format_of_name(n, params.dtype))
        })
        .or_else(|| {
            part_type
                .as_deref()
                .and_then(|t| format_of_media_type(t, params.dtype))
        })
        .ok_or_else(|| {
            ApiError::new(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "unsupported-media-type",
                format!(
                    "cannot tell the file's format from its name {:?} or type {:?}; add a form \
                     field format=csv|f32|f64|npy|json|tdms|hdf5",
                    file_name.as_deref().unwrap_or(""),
                    part_type.as_deref().unwrap_or("")
                ),
            )
        })?;
    if params.name.is_none() {
        params.name = file_name;
    }
    Ok(Spooled {
        file: tmp,
        bytes,
        sha256,
        format,
        params,
        options,
    })
}

/// The last path component of a client-supplied name (never a path on our side).
fn base_name(name: &str) -> String {
    let trimmed = name.trim();
    trimmed
        .rsplit(['/', '\\'])
        .next()
        .unwrap_or(trimmed)
        .chars()
        .take(255)
        .collect()
}

fn format_name(f: Format) -> &'static str {
    match f {
        Format::Csv => "csv",
        Format::F32 => "f32",
        Format::F64 => "f64",
        Format::Npy => "npy",
        Format::Json => "json",
        Format::Tdms => "tdms",
        Format::Hdf5 => "hdf5",
    }
}

fn unit_name(u: Unit) -> &'static str {
    match u {
        Unit::Nm => "nm",
        Unit::Um => "um",
        Unit::V => "V",
    }
}

/// What a further channel's row needs from its trace once its samples are written.
struct ChannelInfo {
    name: Option<String>,
    unit: String,
    scale_nm_per_v: Option<f64>,
}

impl ChannelInfo {
    fn of(t: &Trace) -> ChannelInfo {
        ChannelInfo {
            name: t.source.column.clone(),
            unit: unit_name(t.unit).to_string(),
            scale_nm_per_v: t.scale_nm_per_v,
        }
    }
}

/// Reads an upload's channels: the primary one (`column`; without one, what a single read
/// takes, else, for a file of several data channels, the first position channel), read and
/// checked exactly as a single-channel upload, and the file's further data channels in file
/// order ([`trace_io::read_channels`], each minus the reference when there is one). A file of
/// one data channel is read once, as before channels were kept; one of more than
/// [`MAX_CHANNELS`](crate::trace::MAX_CHANNELS) keeps its primary channel only.
fn read_upload(
    path: &std::path::Path,
    format: Format,
    mut read: ReadParams,
    max: u64,
) -> Result<(Trace, Vec<Trace>), trace_io::ReadFailure> {
    let primary = match trace_io::read_path(path, format, &read) {
        Err(f) if f.kind == "ambiguous-column" && read.column.is_none() => {
            let Some(column) = trace_io::default_column(path, format, &read)? else {
                return Err(f);
            };
            read.column = Some(column);
            trace_io::read_path(path, format, &read)?
        }
        other => other?,
    };
    // A listing that fails where the single read did not (it never should) leaves the
    // upload as it was: one channel.
    let several = trace_io::channel_count(path, format, &read).is_ok_and(|n| n > 1);
    if !several || primary.samples.len() as u64 > max {
        return Ok((primary, Vec::new()));
    }
    let extra = match trace_io::read_other_channels(path, format, &read, max, &primary) {
        Err(f) if f.kind == "too-many-channels" => return Ok((primary, Vec::new())),
        other => other?,
    };
    let mut primary = primary;
    if primary.source.name.is_none() {
        primary.source.name = read.name.clone();
    }
    Ok((primary, extra))
}

/// Parses a spooled upload, writes its sample files (fsynced) and records it.
pub async fn store(state: &AppState, spooled: Spooled) -> Result<TraceRecord, ApiError> {
    let max = state.limits.max_samples;
    let too_many = |n: u64| {
        ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "too-many-samples",
            format!(
                "the trace has {n} samples, more than this server's limit of {max} \
                 (--max-samples / DRIFTLAB_MAX_SAMPLES)"
            ),
        )
        .with("limit_samples", max)
    };
    let per_sample = match spooled.format {
        Format::F64 => Some(8),
        Format::F32 => Some(4),
        _ => None,
    };
    if let Some(size) = per_sample
        && spooled.bytes / size > max
    {
        return Err(too_many(spooled.bytes / size));
    }
    let id = Uuid::now_v7();
    let files = state.files.clone();
    type Parsed = Result<(Trace, Vec<ChannelInfo>, std::io::Result<Vec<Written>>), u64>;
    let dest = files.trace_key(id);
    let read = ReadParams {
        rate_hz: spooled.params.rate_hz,
        unit: spooled.params.unit.map(Unit::from),
        scale_nm_per_v: spooled.params.scale_nm_per_v,
        column: spooled.params.column.clone(),
        reference_column: spooled.params.reference_column.clone(),
        name: spooled.params.name.clone(),
    };
    let format = spooled.format;
    let (spool, spool_bytes, spool_sha) = (spooled.file, spooled.bytes, spooled.sha256);
    let dest2 = dest.clone();
    let parsed = tokio::task::spawn_blocking(move || -> Result<Parsed, trace_io::ReadFailure> {
        let (trace, extra) = read_upload(&spool.0, format, read, max)?;
        let n = trace.samples.len() as u64;
        let total = n * (1 + extra.len() as u64);
        if total > max {
            return Ok(Err(total));
        }
        if !trace.duration_s().is_finite() {
            return Err(trace_io::ReadFailure {
                kind: "invalid-value",
                detail: format!(
                    "a rate of {} Hz is too small: {n} samples would last longer than any \
                     representable time",
                    trace.rate_hz
                ),
                input: true,
            });
        }
        // Raw f64 in nm is stored as received: the temp file becomes the sample file, its
        // checksum the one computed while it arrived. Anything else is written anew.
        let as_received = format == Format::F64
            && trace.unit == Unit::Nm
            && spool_bytes == n * files::SAMPLE_BYTES;
        let written = if as_received {
            files.adopt(&spool.0, &dest2).map(|()| Written {
                checksum_sha256: spool_sha,
                bytes: spool_bytes,
            })
        } else {
            files.write(&dest2, &trace.samples)
        };
        let mut channels = Vec::with_capacity(extra.len());
        let mut written = written.map(|w| vec![w]);
        for (k, t) in extra.iter().enumerate() {
            let Ok(done) = written.as_mut() else { break };
            match files.write(
                &SampleFiles::channel_key(&files.trace_key(id), k as u32 + 1),
                &t.samples,
            ) {
                Ok(w) => done.push(w),
                Err(e) => written = Err(e),
            }
            channels.push(ChannelInfo::of(t));
        }
        if written.is_err() {
            // On this blocking thread of the runtime the store's async removal is waited for.
            let runtime = tokio::runtime::Handle::current();
            for k in 0..=extra.len() {
                let key = SampleFiles::channel_key(&files.trace_key(id), k as u32);
                let _ = runtime.block_on(files.remove(&key));
            }
        }
        Ok(Ok((trace, channels, written)))
    })
    .await
    .map_err(|e| ApiError::internal("reading the trace", e))?;
    let (trace, extra, written) = match parsed {
        Err(failure) if !failure.input => {
            return Err(ApiError::internal("reading the upload", failure.detail));
        }
        Err(failure) if failure.kind == "too-many-samples" => {
            return Err(ApiError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                "too-many-samples",
                format!(
                    "the trace's channels hold more samples together than this server's limit \
                     of {max} (--max-samples / DRIFTLAB_MAX_SAMPLES): {}",
                    failure.detail
                ),
            )
            .with("limit_samples", max));
        }
        Err(failure) => {
            return Err(ApiError::unprocessable(
                "invalid-trace",
                format!(
                    "the {} trace cannot be read: {}",
                    format_name(format),
                    failure.detail
                ),
            )
            .with("reason", failure.kind));
        }
        Ok(Err(n)) => return Err(too_many(n)),
        Ok(Ok(t)) => t,
    };
    let written = written.map_err(|e| ApiError::internal("writing the sample file", e))?;
    let mut record = TraceRecord {
        id,
        name: trace.source.name.clone(),
        format: format_name(format).to_string(),
        column: trace.source.column.clone(),
        unit: unit_name(trace.unit).to_string(),
        scale_nm_per_v: trace.scale_nm_per_v,
        rate_hz: trace.rate_hz,
        samples: trace.samples.len() as u64,
        bytes: written[0].bytes,
        checksum_sha256: written[0].checksum_sha256.clone(),
        created_ms: now_ms(),
        channels: Vec::new(),
    };
    record.channels.push(record.primary_channel());
    for (k, (c, w)) in extra.into_iter().zip(&written[1..]).enumerate() {
        record.channels.push(ChannelRecord {
            idx: k as u32 + 1,
            name: c.name,
            unit: c.unit,
            scale_nm_per_v: c.scale_nm_per_v,
            samples: record.samples,
            bytes: w.bytes,
            checksum_sha256: w.checksum_sha256.clone(),
        });
    }
    if let Err(e) = state.store.insert_trace(&record).await {
        for c in &record.channels {
            let _ = state
                .files
                .remove(&SampleFiles::channel_key(&state.files.trace_key(id), c.idx))
                .await;
        }
        return Err(e.into());
    }
    state.metrics.samples_uploaded.inc_by(record.samples);
    state.metrics.bytes_uploaded.inc_by(spool_bytes);
    Ok(record)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_from_names_and_types() {
        assert_eq!(format_of_name("run1.CSV", None), Some(Format::Csv));
        assert_eq!(format_of_name("a.b.npy", None), Some(Format::Npy));
        assert_eq!(format_of_name("x.bin", Some(Dtype::F32)), Some(Format::F32));
        assert_eq!(format_of_name("noext", None), None);
        assert_eq!(format_of_name("run.TDMS", None), Some(Format::Tdms));
        assert_eq!(format_of_name("bluelake.h5", None), Some(Format::Hdf5));
        assert_eq!(
            format_of_media_type("application/x-hdf5", None),
            Some(Format::Hdf5)
        );
        assert_eq!(
            format_of_media_type("application/x-tdms", None),
            Some(Format::Tdms)
        );
        assert_eq!(
            format_of_media_type("application/octet-stream", None),
            Some(Format::F64)
        );
        assert_eq!(format_of_media_type("image/png", None), None);
        assert_eq!(base_name("C:\\data\\run 1.csv"), "run 1.csv");
        assert_eq!(base_name("../../etc/passwd"), "passwd");
    }
}
