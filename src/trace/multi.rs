//! Every data channel of one file: listing them, reading them all, and the rule for which of
//! them are positions.
//!
//! The data channels, in file order: the numeric columns of delimited text except its time
//! and index columns (named by header, or by index `"0"`, `"1"`, ... without one); the
//! columns of a 2-D `.npy` except `time_column` (named by index); the numeric channels of a
//! TDMS file and the readable datasets of an HDF5 file (named `group/channel`); the one
//! channel of raw, JSON and 1-D files. Each channel is read by the single-channel reader of
//! its format with the column set to it, so a channel of [`read_channels`] has exactly the
//! samples, unit and name a single read of that column gives.
//!
//! Contract of [`read_channels`]: at most [`MAX_CHANNELS`] channels (else `TooManyChannels`);
//! all at one rate (else `MixedRates`) and of one length (else `LengthMismatch`), since a
//! stored trace has one time base; together at most the caller's sample limit (else
//! `TooManySamples`, raised as soon as the limit is passed, so memory stays within the limit
//! plus one channel). A volt channel the options give no calibration for (a detector sum
//! beside calibrated positions) is kept in volts (unit V, no scale), as
//! `volts_unscaled` reads it. The options' `unit` applies to the channels whose file states
//! none; a channel whose file states another unit (a sum channel in V beside positions the
//! user calls nm) keeps the file's, since the options describe the chosen column, which the
//! caller reads and checks on its own. With `reference_column` set, the reference is read once, left
//! out of the channels, and subtracted from each channel in nm
//! ([`reference`](super::reference)); volt channels kept in volts are left as they are.
//!
//! Cost: one pass over the file per channel (a header or metadata pass to list them), memory
//! the samples of the channels read plus the reference.

use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use super::error::TraceError;
use super::limits::{MAX_CHANNELS, shorten};
use super::options::{ColumnSelector, ReadOptions};
use super::{Format, READ_BUFFER, Trace, csv, hdf5, meta, npy, reference, tdms};

/// One data channel of a file: its name and the selector that reads it (`None` for the only
/// channel of a one-channel file, read as a single read without `column` reads it).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelRef {
    /// The name a single read gives the channel (header name, index as text, `group/channel`).
    pub name: String,
    /// What to set `column` to.
    pub selector: Option<ColumnSelector>,
}

/// Bare names of channels that are not bead positions (case-insensitive, a unit token such
/// as `_V` ignored): detector sums, forces, time bases and triggers.
const NOT_POSITIONS: [&str; 6] = ["sum", "total", "force", "time", "t", "trigger"];

/// Whether a channel named `name` (`x_nm`, `QPD/sum`) is a position channel: its bare name
/// (after the last `/`) without a unit token is none of sum, total, force, time, t, trigger.
pub fn is_position_channel(name: &str) -> bool {
    let bare = name.rsplit_once('/').map_or(name, |(_, c)| c).trim();
    let base = match meta::split_last_token(bare) {
        Some((base, token)) if token.parse::<super::Unit>().is_ok() => base,
        _ => bare.to_lowercase(),
    };
    !NOT_POSITIONS.contains(&base.as_str())
}

/// The data channels of the file at `path` in `format`, in file order (see the module doc).
pub fn list_channels(
    path: &Path,
    format: Format,
    opts: &ReadOptions,
) -> Result<Vec<ChannelRef>, TraceError> {
    let open = || File::open(path).map_err(|e| TraceError::io("input", e));
    let buffered = || open().map(|f| BufReader::with_capacity(READ_BUFFER, f));
    let single = |name: &str| {
        vec![ChannelRef {
            name: name.to_string(),
            selector: None,
        }]
    };
    let by_index = |(name, i): (String, usize)| ChannelRef {
        name,
        selector: Some(ColumnSelector::Index(i)),
    };
    let by_name = |name: String| ChannelRef {
        selector: Some(ColumnSelector::Name(name.clone())),
        name,
    };
    Ok(match format {
        Format::Csv => csv::data_columns(buffered()?, opts)?
            .into_iter()
            .map(by_index)
            .collect(),
        Format::Npy => {
            let cols = npy::column_count(buffered()?)?;
            if cols == 1 {
                single("0")
            } else {
                let time = match &opts.time_column {
                    Some(ColumnSelector::Index(i)) => Some(*i as u64),
                    _ => None,
                };
                (0..cols)
                    .filter(|&c| Some(c) != time)
                    .map(|c| by_index((c.to_string(), c as usize)))
                    .collect()
            }
        }
        Format::Tdms => tdms::numeric_channels(buffered()?)?
            .into_iter()
            .map(by_name)
            .collect(),
        Format::Hdf5 => hdf5::numeric_channels(hdf5::Input::File(open()?))?
            .into_iter()
            .map(by_name)
            .collect(),
        Format::F32 | Format::F64 | Format::Json => single("0"),
    })
}

/// The channel to read first when the caller names none and the file has several: the first
/// position channel ([`is_position_channel`]) other than the reference, else the first
/// channel; `None` for a file without data channels.
pub fn default_primary(
    path: &Path,
    format: Format,
    opts: &ReadOptions,
) -> Result<Option<ChannelRef>, TraceError> {
    let mut plain = opts.clone();
    plain.reference_column = None;
    plain.column = None;
    let mut list = list_channels(path, format, &plain)?;
    if let Some(sel) = &opts.reference_column {
        plain.column = Some(sel.clone());
        let reference = super::read_file(path, format, &plain)?;
        list.retain(|c| Some(&c.name) != reference.source.column.as_ref());
    }
    let position = list.iter().position(|c| is_position_channel(&c.name));
    Ok(position
        .or((!list.is_empty()).then_some(0))
        .map(|i| list.swap_remove(i)))
}

/// Reads every data channel of the file at `path` (see the module doc for the contract);
/// `opts.column` is ignored. `max_total_samples` bounds the samples of all channels
/// together.
pub fn read_channels(
    path: &Path,
    format: Format,
    opts: &ReadOptions,
    max_total_samples: u64,
) -> Result<Vec<Trace>, TraceError> {
    read_channels_besides(path, format, opts, max_total_samples, None)
}

/// [`read_channels`] without the channel `read` the caller has already (a single read of
/// the chosen column, whose samples count towards `max_total_samples` and whose rate and
/// length the others must share): the other channels, in file order.
pub fn read_other_channels(
    path: &Path,
    format: Format,
    opts: &ReadOptions,
    max_total_samples: u64,
    read: &Trace,
) -> Result<Vec<Trace>, TraceError> {
    read_channels_besides(path, format, opts, max_total_samples, Some(read))
}

fn read_channels_besides(
    path: &Path,
    format: Format,
    opts: &ReadOptions,
    max_total_samples: u64,
    known: Option<&Trace>,
) -> Result<Vec<Trace>, TraceError> {
    let mut plain = opts.clone();
    plain.reference_column = None;
    plain.column = None;
    let reference = match &opts.reference_column {
        Some(sel) => {
            let mut o = plain.clone();
            o.column = Some(sel.clone());
            Some(super::read_file(path, format, &o)?)
        }
        None => None,
    };
    let reference_name = reference
        .as_ref()
        .and_then(|r| r.source.column.clone())
        .unwrap_or_default();
    let mut list = list_channels(path, format, &plain)?;
    if reference.is_some() {
        list.retain(|c| c.name != reference_name);
    }
    if list.is_empty() {
        return Err(TraceError::Empty {
            detail: "the file has no data channel besides its time, index and reference columns"
                .to_string(),
        });
    }
    if list.len() > MAX_CHANNELS {
        return Err(TraceError::TooManyChannels {
            count: list.len(),
            limit: MAX_CHANNELS,
        });
    }
    let known_name = known.and_then(|t| t.source.column.as_deref());
    let mut out: Vec<Trace> = Vec::with_capacity(list.len());
    let mut total = known.map_or(0, |t| t.samples.len() as u64);
    // A volt channel without a scale is kept in volts rather than refusing the file.
    let read_one = |mut o: ReadOptions| match super::read_file(path, format, &o) {
        Err(TraceError::MissingScale { .. }) => {
            o.volts_unscaled = true;
            super::read_file(path, format, &o)
        }
        other => other,
    };
    for channel in &list {
        // The caller's read names its channel as a read of it does: with a reference,
        // `signal - reference`.
        let is_known = known_name.is_some_and(|k| {
            k == channel.name
                || (reference.is_some() && k == format!("{} - {reference_name}", channel.name))
        });
        if is_known {
            continue;
        }
        let mut o = plain.clone();
        o.column = channel.selector.clone();
        let mut trace = match read_one(o.clone()) {
            // The options' unit is the chosen channel's (read, and checked, on its own); a
            // further channel whose file states another unit keeps the file's.
            Err(TraceError::MetadataConflict { field: "unit", .. }) => {
                o.unit = None;
                o.scale_nm_per_v = None;
                read_one(o)?
            }
            other => other?,
        };
        let unscaled = trace.unit == super::Unit::V && trace.scale_nm_per_v.is_none();
        if let Some(r) = reference.as_ref().filter(|_| !unscaled) {
            trace = reference::subtract(trace, r, &reference_name)?;
        }
        total = total.saturating_add(trace.samples.len() as u64);
        if total > max_total_samples {
            return Err(TraceError::TooManySamples {
                samples: total,
                limit: max_total_samples,
            });
        }
        if let Some(first) = known.or(out.first()) {
            check_same_base(first, &trace, &channel.name)?;
        }
        out.push(trace);
    }
    Ok(out)
}

fn label(t: &Trace, fallback: &str) -> String {
    shorten(t.source.column.as_deref().unwrap_or(fallback))
}

/// Channels stored together share one rate and one length.
fn check_same_base(first: &Trace, other: &Trace, name: &str) -> Result<(), TraceError> {
    if !meta::same_value(first.rate_hz, other.rate_hz) {
        return Err(TraceError::MixedRates {
            first: label(first, "the first channel"),
            first_hz: first.rate_hz,
            second: label(other, name),
            second_hz: other.rate_hz,
        });
    }
    if first.samples.len() != other.samples.len() {
        return Err(TraceError::LengthMismatch {
            first: label(first, "the first channel"),
            first_len: first.samples.len(),
            second: label(other, name),
            second_len: other.samples.len(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn position_channels_by_bare_name() {
        for name in ["x", "y_nm", "QPD/x", "Force HF/Force 1x", "z (um)", "0"] {
            assert!(is_position_channel(name), "{name}");
        }
        for name in [
            "sum", "QPD/sum", "Sum_V", "total", "force", "time", "t", "Trigger",
        ] {
            assert!(!is_position_channel(name), "{name}");
        }
    }
}
