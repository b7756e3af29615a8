//! HDF5 files in the layout LUMICKS Bluelake writes into a [`Trace`]: one channel (a 1-D
//! dataset), chosen by `group/dataset` or its bare name, through the pure-Rust
//! `hdf5-reader` crate.
//!
//! Reference: the HDF5 file format specification (read by the crate), and Bluelake's layout
//! as its documentation and pylake describe it: groups per signal ("Force HF", ...) holding
//! 1-D datasets ("Force 1x", ...) with the attributes "Sample rate (Hz)", "Start time (ns)"
//! and "Kind" ("Continuous" for a uniformly sampled channel); checked against files written
//! by h5py (tests/data/formats), contiguous and chunked.
//!
//! Contract: channels are the datasets at the root (named by their name) and in the root's
//! groups (named `group/dataset`), in the file's order; the choice follows
//! [`channels`](super::channels). A channel must be 1-D of float32, float64, int8/16/32 or
//! uint8/16/32 (other types, more dimensions, and a "Kind" other than "Continuous", such as
//! Bluelake's time-stamped "TimeSeries", are refused). The rate is the "Sample rate (Hz)"
//! attribute, else the options'; a "Unit" attribute of nm, um or V states the unit (Bluelake's
//! force channels in pN state none). A dataset's length is checked against the file's size
//! ([`MAX_HDF5_EXPANSION`](super::limits::MAX_HDF5_EXPANSION) values per byte) before it is
//! read; the crate bounds its own allocations by the file's size. A truncated or malformed
//! file is an error, never a panic.
//!
//! Cost: the crate reads the group structure and the chosen dataset only (positioned reads),
//! O(metadata + dataset bytes) time; memory the dataset once in its stored type and once as
//! f64.

use std::fs::File;
use std::sync::Arc;

use hdf5_reader::{Datatype, Hdf5File, OpenOptions, storage::FileStorage};

use super::channels;
use super::error::TraceError;
use super::limits::{self, MAX_HDF5_EXPANSION};
use super::meta::{self, FileMeta};
use super::options::ReadOptions;
use super::{Format, Source, Trace, Unit};

const FORMAT: &str = "HDF5";
const RATE: &str = "Sample rate (Hz)";

/// The bytes of an HDF5 file: on disk (positioned reads) or in memory.
pub(crate) enum Input {
    File(File),
    Bytes(Vec<u8>),
}

fn convert_error(e: hdf5_reader::error::Error) -> TraceError {
    use hdf5_reader::error::Error as E;
    let inner = match &e {
        E::Context { source, .. } => source.as_ref(),
        other => other,
    };
    let detail = limits::bounded(&e.to_string());
    match inner {
        E::Io(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => TraceError::Truncated {
            format: FORMAT,
            detail,
        },
        E::Io(_) => TraceError::io("input", std::io::Error::other(detail)),
        E::UnexpectedEof { .. } | E::OffsetOutOfBounds(_) => TraceError::Truncated {
            format: FORMAT,
            detail,
        },
        E::UnsupportedDatatypeClass(_)
        | E::UnsupportedLayoutClass(_)
        | E::UnsupportedFilter(_)
        | E::UnsupportedEncoding(_)
        | E::ResourceLimit(_) => TraceError::UnsupportedData {
            format: FORMAT,
            detail,
        },
        _ => TraceError::BadFile {
            format: FORMAT,
            detail,
        },
    }
}

fn unsupported(detail: String) -> TraceError {
    TraceError::UnsupportedData {
        format: FORMAT,
        detail,
    }
}

/// Reads the channel `opts.column` of an HDF5 file.
pub(crate) fn read_hdf5(
    input: Input,
    opts: &ReadOptions,
    name: Option<String>,
) -> Result<Trace, TraceError> {
    // The crate is hardened against malformed files; a panic in it on an input nobody
    // foresaw must still end as an error for that input, not take the caller down.
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        read_inner(input, opts, name)
    }))
    .unwrap_or_else(|_| {
        Err(TraceError::BadFile {
            format: FORMAT,
            detail: "the file's structure could not be decoded".to_string(),
        })
    })
}

fn read_inner(input: Input, opts: &ReadOptions, name: Option<String>) -> Result<Trace, TraceError> {
    if let Some(t) = &opts.time_column {
        return Err(TraceError::UnknownColumn {
            requested: format!("time column {t}"),
            available: "an HDF5 channel carries its rate in its \"Sample rate (Hz)\" attribute; \
                        leave time_column unset"
                .to_string(),
        });
    }
    let (file, file_len) = open(input)?;
    let (found, names) = members(&file)?;
    let chosen = channels::select(&names, opts.column.as_ref(), FORMAT)?;
    let (ds, channel) = (&found[chosen], names[chosen].clone());

    let shape = ds.shape().to_vec();
    let n = match shape.as_slice() {
        [n] => *n,
        [n, 1] | [1, n] => *n,
        other => {
            return Err(unsupported(format!(
                "channel {channel} has shape {other:?}; a channel is one-dimensional"
            )));
        }
    };
    if n > file_len.saturating_mul(MAX_HDF5_EXPANSION) {
        return Err(TraceError::BadFile {
            format: FORMAT,
            detail: format!(
                "channel {channel} declares {n} values, more than a {file_len}-byte file can \
                 hold"
            ),
        });
    }
    if let Ok(kind) = ds.attribute("Kind")
        && let Some(k) = attr_string(&kind)
        && k != "Continuous"
    {
        return Err(unsupported(format!(
            "channel {channel} is of Kind {:?}; supported is \"Continuous\" (uniformly sampled)",
            limits::shorten(&k)
        )));
    }

    let mut stated = FileMeta::default();
    if let Ok(attr) = ds.attribute(RATE) {
        let rate = attr_number(&attr).ok_or_else(|| TraceError::BadFile {
            format: FORMAT,
            detail: format!("the attribute {RATE:?} of channel {channel} is not a number"),
        })?;
        stated.set_rate(
            rate,
            format!("the attribute {RATE:?} of the HDF5 channel {channel}"),
        )?;
    }
    if let Ok(attr) = ds.attribute("Unit")
        && let Some(u) = attr_string(&attr)
        && let Ok(unit) = u.parse::<Unit>()
    {
        stated.set_unit(
            unit,
            format!("the attribute \"Unit\" of the HDF5 channel {channel}"),
        )?;
    }
    let resolved = meta::resolve(&stated, opts)?;
    let rate_hz = meta::require_rate(
        &resolved,
        &format!("the HDF5 channel {channel} (it has no {RATE:?} attribute)"),
    )?;

    let raw = read_values(ds, &channel)?;
    let factor = resolved.factor_to_nm;
    let mut samples = raw;
    for (i, v) in samples.iter_mut().enumerate() {
        *v *= factor;
        if !limits::sample_in_range(*v) {
            return Err(limits::sample_error(*v, i, None));
        }
    }
    let source = Source {
        format: Some(Format::Hdf5),
        column: Some(channel.clone()),
        name,
    };
    meta::finish_trace(samples, rate_hz, &resolved, source, opts, || {
        format!("the HDF5 channel {channel} has no values")
    })
}

/// Opens the file with the crate's reads bounded by its size; returns it and that size.
fn open(input: Input) -> Result<(Hdf5File, u64), TraceError> {
    Ok(match input {
        Input::File(f) => {
            let len = f.metadata().map_err(|e| TraceError::io("input", e))?.len();
            let storage = FileStorage::from_file(f).map_err(convert_error)?;
            let max_read =
                usize::try_from(len.saturating_mul(8 * MAX_HDF5_EXPANSION)).unwrap_or(usize::MAX);
            let options = OpenOptions::default().with_max_read_bytes(max_read);
            (
                Hdf5File::from_storage_with_options(Arc::new(storage), options)
                    .map_err(convert_error)?,
                len,
            )
        }
        Input::Bytes(b) => {
            let len = b.len() as u64;
            if len == 0 {
                return Err(TraceError::Empty {
                    detail: "the HDF5 file has no bytes".to_string(),
                });
            }
            let max_read =
                usize::try_from(len.saturating_mul(8 * MAX_HDF5_EXPANSION)).unwrap_or(usize::MAX);
            let options = OpenOptions::default().with_max_read_bytes(max_read);
            (
                Hdf5File::from_vec_with_options(b, options).map_err(convert_error)?,
                len,
            )
        }
    })
}

/// The datasets at the root and in the root's groups, with their names, in file order.
fn members(file: &Hdf5File) -> Result<(Vec<hdf5_reader::Dataset>, Vec<String>), TraceError> {
    let root = file.root_group().map_err(convert_error)?;
    let (groups, datasets) = root.members().map_err(convert_error)?;
    let mut found = datasets;
    let mut names: Vec<String> = found.iter().map(|d| d.name().to_string()).collect();
    for g in groups {
        for d in g.datasets().map_err(convert_error)? {
            names.push(format!("{}/{}", g.name(), d.name()));
            found.push(d);
        }
    }
    Ok((found, names))
}

/// The names of the channels [`read_hdf5`] can read, in file order: one-dimensional datasets
/// of a supported type whose "Kind", if stated, is "Continuous". Reads the structure and
/// attributes only.
pub(crate) fn numeric_channels(input: Input) -> Result<Vec<String>, TraceError> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let (file, _) = open(input)?;
        let (found, names) = members(&file)?;
        Ok(found
            .iter()
            .zip(names)
            .filter(|(ds, _)| readable(ds))
            .map(|(_, name)| name)
            .collect())
    }))
    .unwrap_or_else(|_| {
        Err(TraceError::BadFile {
            format: FORMAT,
            detail: "the file's structure could not be decoded".to_string(),
        })
    })
}

fn readable(ds: &hdf5_reader::Dataset) -> bool {
    let one_dim = matches!(ds.shape(), [_] | [_, 1] | [1, _]);
    let numeric = match ds.dtype() {
        Datatype::FloatingPoint { size, .. } => matches!(size, 4 | 8),
        Datatype::FixedPoint { size, .. } => matches!(size, 1 | 2 | 4),
        _ => false,
    };
    let continuous = match ds.attribute("Kind") {
        Ok(kind) => attr_string(&kind).is_none_or(|k| k == "Continuous"),
        Err(_) => true,
    };
    one_dim && numeric && continuous
}

/// The dataset's values as f64 (every supported type converts exactly).
fn read_values(ds: &hdf5_reader::Dataset, channel: &str) -> Result<Vec<f64>, TraceError> {
    fn all<T: hdf5_reader::H5Type + Copy + Into<f64>>(
        ds: &hdf5_reader::Dataset,
    ) -> Result<Vec<f64>, TraceError> {
        let a = ds.read_array::<T>().map_err(convert_error)?;
        Ok(a.iter().map(|&v| v.into()).collect())
    }
    match ds.dtype() {
        Datatype::FloatingPoint { size: 8, .. } => {
            let a = ds.read_array::<f64>().map_err(convert_error)?;
            Ok(a.into_raw_vec_and_offset().0)
        }
        Datatype::FloatingPoint { size: 4, .. } => all::<f32>(ds),
        Datatype::FixedPoint { size, signed, .. } => match (size, signed) {
            (1, true) => all::<i8>(ds),
            (1, false) => all::<u8>(ds),
            (2, true) => all::<i16>(ds),
            (2, false) => all::<u16>(ds),
            (4, true) => all::<i32>(ds),
            (4, false) => all::<u32>(ds),
            _ => Err(unsupported(format!(
                "channel {channel} holds {}-byte integers; {SUPPORTED}",
                size
            ))),
        },
        other => Err(unsupported(format!(
            "channel {channel} holds {}; {SUPPORTED}",
            limits::shorten(&format!("{other:?}"))
        ))),
    }
}

const SUPPORTED: &str =
    "supported are float32, float64, int8, int16, int32, uint8, uint16 and uint32";

fn attr_number(a: &hdf5_reader::Attribute) -> Option<f64> {
    match &a.datatype {
        Datatype::FloatingPoint { .. } => a.read_scalar::<f64>().ok(),
        Datatype::FixedPoint { signed: true, .. } => a.read_scalar::<i64>().ok().map(|v| v as f64),
        Datatype::FixedPoint { signed: false, .. } => a.read_scalar::<u64>().ok().map(|v| v as f64),
        _ => None,
    }
}

fn attr_string(a: &hdf5_reader::Attribute) -> Option<String> {
    if let Some(s) = a.decoded_strings.as_ref().and_then(|v| v.first()) {
        return Some(s.trim_end_matches('\0').to_string());
    }
    match &a.datatype {
        Datatype::String { .. } => Some(
            String::from_utf8_lossy(&a.raw_data)
                .trim_end_matches('\0')
                .to_string(),
        ),
        _ => None,
    }
}
