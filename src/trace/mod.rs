//! Traces: ingestion from lab file formats and export to them.
//!
//! Every reader produces one [`Trace`] whose samples are displacements in nanometres; the unit
//! the file was recorded in is kept for the report. [`read_channels`] reads every data
//! channel of a file, each as its own `Trace` (`multi`).
//!
//! Entry points: [`read_path`] (a file: format from the option, the extension, or sniffing),
//! [`read`] (any `io::Read`, e.g. an HTTP body, with an explicit format), [`write()`] and
//! [`write_path`]. One module per format (`csv`, `raw`, `npy`, `json`, `tdms`, `hdf5`), plus
//! `channels` (choosing a `group/channel` of TDMS and HDF5 files), `reference` (the
//! reference-bead difference), `meta` (units,
//! calibration, file-versus-options rule), `timebase` (rate from a time column), `limits`
//! (line length, columns, sample magnitude, rate range, name length, message size) and
//! `error`. Every reader streams: the samples vector is the only allocation that grows with
//! the input, and the [`limits`] bound everything else.

use std::fmt;
use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

mod channels;
mod csv;
pub mod error;
mod hdf5;
mod json;
pub mod limits;
mod meta;
mod multi;
mod npy;
pub mod options;
mod raw;
mod reference;
mod tdms;
pub mod timebase;
mod write;

pub use error::TraceError;
pub use limits::{
    MAX_ABS_SAMPLE_NM, MAX_CHANNELS, MAX_COLUMNS, MAX_DETAIL_BYTES, MAX_LINE_BYTES, MAX_NAME_CHARS,
    MAX_RATE_HZ, MIN_RATE_HZ, check_name, check_rate,
};
pub use multi::{
    ChannelRef, default_primary, is_position_channel, list_channels, read_channels,
    read_other_channels,
};
pub use options::{ColumnSelector, DEFAULT_MIN_SAMPLES, ReadOptions, WriteOptions};
pub use write::{write, write_csv_channels, write_path};

/// The index in `names` of the channel `wanted` names, by the rule of a TDMS or HDF5 channel
/// ([`ColumnSelector`] text: the full name, the bare name after the last `/` where unique,
/// either case-insensitively where unique, or a 0-based index): for choosing among the
/// channels of a stored trace. An unknown name is an `unknown-column` error listing `names`.
pub fn select_channel(names: &[String], wanted: &str) -> Result<usize, TraceError> {
    let sel = wanted
        .parse::<ColumnSelector>()
        .unwrap_or_else(|never| match never {});
    channels::select(names, Some(&sel), "stored trace")
}

/// Read buffer size: large enough that per-call overhead vanishes for raw data, small enough
/// to stay in L2.
const READ_BUFFER: usize = 1 << 16;

/// The unit a trace was recorded in. Downstream everything is nm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Unit {
    /// Nanometres.
    #[default]
    Nm,
    /// Micrometres (x 1000 to nm).
    #[serde(alias = "µm")]
    Um,
    /// Volts from the QPD (x `scale_nm_per_v` to nm).
    #[serde(rename = "V", alias = "v")]
    V,
}

/// The file formats driftlab reads and writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    /// Delimited text (comma, semicolon, tab or whitespace), optional header.
    Csv,
    /// Raw little-endian f32 samples.
    F32,
    /// Raw little-endian f64 samples.
    F64,
    /// NumPy `.npy`.
    Npy,
    /// JSON `{"rate_hz": .., "samples": [..], "unit": ..}`.
    Json,
    /// NI TDMS (LabVIEW, DAQmx): a channel `group/channel`, the rate from `wf_increment`.
    Tdms,
    /// HDF5 in LUMICKS Bluelake's layout: a dataset `group/name`, the rate from its
    /// "Sample rate (Hz)" attribute.
    Hdf5,
}

/// Where a trace came from, for the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, utoipa::ToSchema)]
pub struct Source {
    /// The format it was read from, if it was read from a file.
    pub format: Option<Format>,
    /// The column chosen in a multi-column file (its header name, or its index as text).
    pub column: Option<String>,
    /// The file name, without directories, if known.
    pub name: Option<String>,
}

/// A uniformly sampled displacement trace.
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    /// Displacements in nm (converted from `unit` on reading).
    pub samples: Vec<f64>,
    /// Sampling rate in Hz.
    pub rate_hz: f64,
    /// The unit the data was recorded in.
    pub unit: Unit,
    /// The calibration used for a volt trace, in nm per V.
    pub scale_nm_per_v: Option<f64>,
    /// Where the trace came from.
    pub source: Source,
}

impl Trace {
    /// Duration in seconds (`samples / rate`).
    pub fn duration_s(&self) -> f64 {
        self.samples.len() as f64 / self.rate_hz
    }
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Format::Csv => "csv",
            Format::F32 => "f32",
            Format::F64 => "f64",
            Format::Npy => "npy",
            Format::Json => "json",
            Format::Tdms => "tdms",
            Format::Hdf5 => "hdf5",
        })
    }
}

impl FromStr for Format {
    type Err = String;

    /// Case-insensitive: `csv` (also `tsv`, `txt`, `text`), `f32` (`float32`), `f64`
    /// (`float64`), `npy`, `json`, `tdms`, `hdf5` (`h5`).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_lowercase().as_str() {
            "csv" | "tsv" | "txt" | "text" => Ok(Format::Csv),
            "f32" | "float32" => Ok(Format::F32),
            "f64" | "float64" => Ok(Format::F64),
            "npy" => Ok(Format::Npy),
            "json" => Ok(Format::Json),
            "tdms" => Ok(Format::Tdms),
            "hdf5" | "h5" => Ok(Format::Hdf5),
            other => Err(format!(
                "unknown format {other:?}; use csv, f32, f64, npy, json, tdms or hdf5"
            )),
        }
    }
}

/// The format a file name's extension names (case-insensitive): `.csv .tsv .txt .dat` ->
/// CSV, `.f32` -> F32, `.f64` -> F64, `.npy` -> Npy, `.json` -> Json, `.tdms` -> Tdms,
/// `.h5 .hdf5` -> Hdf5.
///
/// `.bin` (and `.raw`) name no format on purpose: raw samples carry no dtype, and reading f32
/// data as f64 (or the reverse) yields plausible-looking garbage, so the caller must say which.
pub fn format_from_extension(path: impl AsRef<Path>) -> Option<Format> {
    let ext = path.as_ref().extension()?.to_str()?.to_lowercase();
    match ext.as_str() {
        "csv" | "tsv" | "txt" | "dat" => Some(Format::Csv),
        "f32" => Some(Format::F32),
        "f64" => Some(Format::F64),
        "npy" => Some(Format::Npy),
        "json" => Some(Format::Json),
        "tdms" => Some(Format::Tdms),
        "h5" | "hdf5" => Some(Format::Hdf5),
        _ => None,
    }
}

/// Guesses the format from the first bytes of an input (up to a few KiB): the NumPy magic
/// `\x93NUMPY` -> Npy; the TDMS segment tag `TDSm` -> Tdms; the HDF5 signature
/// `\x89HDF\r\n\x1a\n` -> Hdf5; `{` or `[` as the first non-blank character -> Json; otherwise text
/// without control characters (valid UTF-8) -> Csv. Binary data gives `None`: raw f32 and f64
/// cannot be told apart, the caller has to name them.
pub fn sniff_format(prefix: &[u8]) -> Option<Format> {
    if prefix.starts_with(b"\x93NUMPY") {
        return Some(Format::Npy);
    }
    if prefix.starts_with(b"TDSm") {
        return Some(Format::Tdms);
    }
    if prefix.starts_with(HDF5_SIGNATURE) {
        return Some(Format::Hdf5);
    }
    let body = prefix.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(prefix);
    let Some(first) = body.iter().find(|b| !b.is_ascii_whitespace()) else {
        // Empty or blank: let the CSV reader report it as empty input.
        return Some(Format::Csv);
    };
    if *first == b'{' || *first == b'[' {
        return Some(Format::Json);
    }
    // A multi-byte character may be cut at the end of the prefix; judge what is complete.
    let text = match std::str::from_utf8(body) {
        Ok(t) => t,
        Err(e) if e.error_len().is_none() => std::str::from_utf8(&body[..e.valid_up_to()]).ok()?,
        Err(_) => return None,
    };
    let textual = text
        .chars()
        .all(|c| !c.is_control() || c == '\n' || c == '\r' || c == '\t');
    textual.then_some(Format::Csv)
}

/// The signature at the start of an HDF5 file (without a user block).
const HDF5_SIGNATURE: &[u8] = b"\x89HDF\r\n\x1a\n";

/// Reads a trace from a file. The format is `opts.format`, else the extension's
/// ([`format_from_extension`]), else sniffed from the content ([`sniff_format`]).
/// `opts.size_hint_bytes` is filled from the file's size when unset. The trace's
/// `source.name` is the file name. With `opts.reference_column`, the reference is read from
/// the same file and subtracted ([`reference`]).
pub fn read_path(path: &Path, opts: &ReadOptions) -> Result<Trace, TraceError> {
    let place = path.display().to_string();
    let format = match opts.format.or_else(|| format_from_extension(path)) {
        Some(f) => f,
        None => {
            let file = File::open(path).map_err(|e| TraceError::io(&place, e))?;
            let mut reader = BufReader::with_capacity(READ_BUFFER, file);
            let prefix = reader.fill_buf().map_err(|e| TraceError::io(&place, e))?;
            sniff_format(prefix).ok_or_else(|| TraceError::UnknownFormat {
                name: place.clone(),
                detail: "it looks binary; raw samples need an explicit format (f32 or f64)"
                    .to_string(),
            })?
        }
    };
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
    read_file_named(path, format, opts, name).map_err(|e| match e {
        TraceError::Io { source, .. } => TraceError::io(place, source),
        other => other,
    })
}

/// Reads a trace from a file in a known format (no extension or sniffing), without naming
/// the trace after the file or the file in messages: for a spooled upload, whose path is the
/// server's business. Like [`read_path`] otherwise (seekable formats read in place).
pub fn read_file(path: &Path, format: Format, opts: &ReadOptions) -> Result<Trace, TraceError> {
    read_file_named(path, format, opts, None)
}

fn read_file_named(
    path: &Path,
    format: Format,
    opts: &ReadOptions,
    name: Option<String>,
) -> Result<Trace, TraceError> {
    reference::with_reference(opts, name, |o, n| read_one_file(path, format, o, n))
}

fn read_one_file(
    path: &Path,
    format: Format,
    opts: &ReadOptions,
    name: Option<String>,
) -> Result<Trace, TraceError> {
    let file = File::open(path).map_err(|e| TraceError::io("input", e))?;
    let mut opts = opts.clone();
    if opts.size_hint_bytes.is_none() {
        opts.size_hint_bytes = file.metadata().ok().map(|m| m.len());
    }
    match format {
        Format::Tdms => tdms::read_tdms(BufReader::with_capacity(READ_BUFFER, file), &opts, name),
        Format::Hdf5 => hdf5::read_hdf5(hdf5::Input::File(file), &opts, name),
        _ => read_buffered(
            BufReader::with_capacity(READ_BUFFER, file),
            format,
            &opts,
            name,
        ),
    }
}

/// Reads a trace in `format` from any reader (a file, an HTTP body, a byte slice).
/// `opts.format` is ignored: the argument decides. The reader is buffered internally.
/// TDMS and HDF5 need random access, and a reference column a second read: for those the
/// input is first read whole into memory (prefer [`read_path`] or [`read_file`] for large
/// files).
pub fn read<R: Read>(
    mut reader: R,
    format: Format,
    opts: &ReadOptions,
) -> Result<Trace, TraceError> {
    let in_memory =
        opts.reference_column.is_some() || matches!(format, Format::Tdms | Format::Hdf5);
    if !in_memory {
        return read_buffered(
            BufReader::with_capacity(READ_BUFFER, reader),
            format,
            opts,
            None,
        );
    }
    let mut bytes = Vec::new();
    reader
        .read_to_end(&mut bytes)
        .map_err(|e| TraceError::io("input", e))?;
    reference::with_reference(opts, None, |o, n| match format {
        Format::Tdms => tdms::read_tdms(std::io::Cursor::new(&bytes[..]), o, n),
        Format::Hdf5 => hdf5::read_hdf5(hdf5::Input::Bytes(bytes.clone()), o, n),
        _ => read_buffered(&bytes[..], format, o, n),
    })
}

fn read_buffered<R: BufRead>(
    reader: R,
    format: Format,
    opts: &ReadOptions,
    name: Option<String>,
) -> Result<Trace, TraceError> {
    match format {
        Format::Csv => csv::read_csv(reader, opts, name),
        Format::F32 => raw::read_raw(reader, raw::Dtype::F32, opts, name),
        Format::F64 => raw::read_raw(reader, raw::Dtype::F64, opts, name),
        Format::Npy => npy::read_npy(reader, opts, name),
        Format::Json => json::read_json(reader, opts, name),
        Format::Tdms | Format::Hdf5 => {
            // Both need random access; `read` and `read_file` route them before this.
            Err(TraceError::UnknownFormat {
                name: name.unwrap_or_else(|| "input".to_string()),
                detail: format!("{format} needs a seekable input"),
            })
        }
    }
}
