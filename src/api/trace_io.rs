//! The API's bridge to the trace layer: reading an upload from its temp file with the
//! client's parameters, and encoding samples for a download.
//!
//! Reading goes through [`crate::trace::read_file`] with an explicit format (no sniffing: the
//! client said, or the content type did), so an error names the input's problem and place
//! but never our temp file's path. Costs: those of the readers and writers (streaming, the
//! samples vector is the only allocation that grows with the input).

use std::path::Path;

use crate::trace::{self, ColumnSelector, Format, ReadOptions, Trace, Unit, WriteOptions};

/// What the client said about an upload.
#[derive(Debug, Clone, Default)]
pub struct ReadParams {
    pub rate_hz: Option<f64>,
    pub unit: Option<Unit>,
    pub scale_nm_per_v: Option<f64>,
    pub column: Option<String>,
    pub reference_column: Option<String>,
    pub name: Option<String>,
}

/// An upload that cannot be read.
#[derive(Debug, Clone)]
pub struct ReadFailure {
    /// The trace layer's stable slug (`non-numeric-cell`, `raw-length`, ...).
    pub kind: &'static str,
    /// Its message, naming the problem and where.
    pub detail: String,
    /// Whether the input is at fault (4xx) rather than the server (I/O on our side).
    pub input: bool,
}

fn failure(e: trace::TraceError) -> ReadFailure {
    ReadFailure {
        kind: e.kind(),
        detail: e.to_string(),
        input: e.is_input_error(),
    }
}

fn selector(c: &str) -> ColumnSelector {
    c.parse::<ColumnSelector>()
        .unwrap_or_else(|never| match never {})
}

/// The reader's options for a spooled upload with the client's parameters.
fn options(path: &Path, format: Format, p: &ReadParams) -> Result<ReadOptions, ReadFailure> {
    let size = std::fs::metadata(path)
        .map_err(|e| ReadFailure {
            kind: "io",
            detail: format!("cannot reopen the upload: {e}"),
            input: false,
        })?
        .len();
    Ok(ReadOptions {
        format: Some(format),
        column: p.column.as_deref().map(selector),
        reference_column: p.reference_column.as_deref().map(selector),
        rate_hz: p.rate_hz,
        unit: p.unit,
        scale_nm_per_v: p.scale_nm_per_v,
        // A volt trace without a scale is stored in volts, for a job that calibrates it
        // first (`api::jobs::check_against_trace` refuses any other job on it).
        volts_unscaled: true,
        size_hint_bytes: Some(size),
        ..ReadOptions::default()
    })
}

/// Reads a spooled upload in `format`.
pub fn read_path(path: &Path, format: Format, p: &ReadParams) -> Result<Trace, ReadFailure> {
    let opts = options(path, format, p)?;
    let mut t = trace::read_file(path, format, &opts).map_err(failure)?;
    if t.source.name.is_none() {
        t.source.name = p.name.clone();
    }
    Ok(t)
}

/// How many data channels a spooled upload has ([`trace::list_channels`]), the reference
/// column not counted.
pub fn channel_count(path: &Path, format: Format, p: &ReadParams) -> Result<usize, ReadFailure> {
    let opts = options(path, format, p)?;
    let n = trace::list_channels(path, format, &opts)
        .map_err(failure)?
        .len();
    Ok(n - usize::from(p.reference_column.is_some() && n > 0))
}

/// The column an upload without one stores first ([`trace::default_primary`]), as a
/// `column` parameter.
pub fn default_column(
    path: &Path,
    format: Format,
    p: &ReadParams,
) -> Result<Option<String>, ReadFailure> {
    let opts = options(path, format, p)?;
    Ok(trace::default_primary(path, format, &opts)
        .map_err(failure)?
        .and_then(|c| c.selector)
        .map(|s| s.to_string()))
}

/// Reads the data channels of a spooled upload besides `primary`, the one already read
/// ([`trace::read_other_channels`]), at most `max_total_samples` together with it.
pub fn read_other_channels(
    path: &Path,
    format: Format,
    p: &ReadParams,
    max_total_samples: u64,
    primary: &Trace,
) -> Result<Vec<Trace>, ReadFailure> {
    let opts = options(path, format, p)?;
    trace::read_other_channels(path, format, &opts, max_total_samples, primary).map_err(failure)
}

/// Encodes samples (in `unit`: nm, or V for a volt trace stored without a scale) in a
/// download format (CSV and JSON carry the rate and the unit; CSV also a `t_s` column and
/// the channel's name, `channel` being the column the trace was read from, so that the file
/// reads back as the same trace).
pub fn encode(
    samples: &[f64],
    rate_hz: f64,
    unit: Unit,
    format: Format,
    channel: Option<&str>,
) -> Result<Vec<u8>, String> {
    let mut out = Vec::with_capacity(samples.len() * 8 + 128);
    let opts = WriteOptions {
        unit,
        volts_unscaled: unit == Unit::V,
        scale_nm_per_v: None,
        with_time_column: true,
        channel: channel.map(str::to_string),
    };
    trace::write(&mut out, samples, rate_hz, format, &opts).map_err(|e| e.to_string())?;
    Ok(out)
}
