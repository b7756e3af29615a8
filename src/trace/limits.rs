//! The documented limits of the trace layer and the checks that enforce them.
//!
//! Every reader holds its input to these bounds while it reads, so that neither the memory a
//! read takes nor the size of the error it reports depends on how large or how malformed the
//! input is:
//! - [`MAX_LINE_BYTES`] and [`MAX_COLUMNS`]: a text line is never buffered beyond 1 MiB and a
//!   row never split into more than 1024 cells;
//! - [`MAX_CHANNELS`]: a multi-channel read takes at most 64 data channels;
//! - [`MAX_DETAIL_BYTES`]: an error message is at most 4 KiB; lists in it (column names) are
//!   cut with "... and N more", quoted texts shortened;
//! - [`MAX_ABS_SAMPLE_NM`]: samples beyond 1e50 nm in magnitude are refused, so that the
//!   fourth powers in the moments and the products in the filter cannot overflow (1e50 nm is
//!   far beyond any physical displacement; normal data is never rescaled);
//! - [`MIN_RATE_HZ`]..=[`MAX_RATE_HZ`]: sampling rates from 1 mHz to 1 GHz;
//! - [`MAX_NAME_CHARS`]: a trace's name (a file name) is at most 256 characters;
//! - [`MAX_METADATA_BYTES`]: a TDMS segment's metadata is read whole only up to 64 MiB;
//! - [`MAX_HDF5_EXPANSION`]: an HDF5 dataset may declare at most 64 values per byte of its
//!   file (compressed or unwritten chunks would otherwise let a small file claim any size).
//!
//! Cost: O(1) per sample (one comparison replaces the finiteness test), O(length) per checked
//! text.

use super::error::TraceError;

/// Longest text line (without its line ending) the CSV reader accepts: 1 MiB.
pub const MAX_LINE_BYTES: usize = 1 << 20;

/// Most cells in one CSV row (and header): 1024.
pub const MAX_COLUMNS: usize = 1024;

/// Most data channels read together from one file ([`read_channels`](super::read_channels)):
/// 64. Every channel of a text file is a pass over the whole file, so this bounds the work of
/// a multi-channel read to 64 single reads.
pub const MAX_CHANNELS: usize = 64;

/// Largest error message of the trace layer, in bytes: 4 KiB.
pub const MAX_DETAIL_BYTES: usize = 4096;

/// Largest sample magnitude accepted, in nm (after the unit conversion): 1e50.
pub const MAX_ABS_SAMPLE_NM: f64 = 1e50;

/// Smallest sampling rate accepted, Hz (one sample per 1000 s).
pub const MIN_RATE_HZ: f64 = 1e-3;

/// Largest sampling rate accepted, Hz (1 GHz).
pub const MAX_RATE_HZ: f64 = 1e9;

/// Longest trace name accepted, in characters.
pub const MAX_NAME_CHARS: usize = 256;

/// Largest metadata block of one TDMS segment the reader loads: 64 MiB (metadata of a few
/// thousand channels takes well under 1 MiB).
pub const MAX_METADATA_BYTES: u64 = 64 << 20;

/// Most values an HDF5 dataset may declare per byte of the file holding it: 64.
pub const MAX_HDF5_EXPANSION: u64 = 64;

/// Longest single text (a cell, a column name, a value) quoted back in an error, in
/// characters.
pub(crate) const MAX_QUOTED_CHARS: usize = 40;

/// Budget for a list of names, or a message quoted from a parser, inside an error message, in
/// bytes: with the fixed text and a few shortened values around it the whole stays below
/// [`MAX_DETAIL_BYTES`].
const MAX_LIST_BYTES: usize = 1024;

/// Whether a sample in nm is within [`MAX_ABS_SAMPLE_NM`] (false for NaN and infinities too).
#[inline]
pub(crate) fn sample_in_range(nm: f64) -> bool {
    nm.abs() <= MAX_ABS_SAMPLE_NM
}

/// The error for a sample that failed [`sample_in_range`]: non-finite, or too large.
pub(crate) fn sample_error(nm: f64, index: usize, line: Option<usize>) -> TraceError {
    if nm.is_finite() {
        TraceError::SampleOutOfRange {
            index,
            line,
            value: nm,
        }
    } else {
        TraceError::NonFinite {
            what: "sample",
            index,
            line,
        }
    }
}

/// Fails unless `rate_hz` is finite and within [`MIN_RATE_HZ`]..=[`MAX_RATE_HZ`]; `place`
/// says where the rate was stated.
pub fn check_rate(rate_hz: f64, place: &str) -> Result<(), TraceError> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(TraceError::InvalidValue {
            what: "rate_hz",
            value: rate_hz,
            place: shorten(place),
        });
    }
    if !(MIN_RATE_HZ..=MAX_RATE_HZ).contains(&rate_hz) {
        return Err(TraceError::OutOfRange {
            what: "rate_hz",
            value: rate_hz,
            place: shorten(place),
            range: "1e-3 to 1e9 Hz",
        });
    }
    Ok(())
}

/// Fails when a trace name is longer than [`MAX_NAME_CHARS`] characters.
pub fn check_name(name: &str) -> Result<(), TraceError> {
    let chars = name.chars().count();
    if chars > MAX_NAME_CHARS {
        return Err(TraceError::NameTooLong {
            chars,
            limit: MAX_NAME_CHARS,
        });
    }
    Ok(())
}

/// `text` cut to [`MAX_QUOTED_CHARS`] characters, with "..." when cut.
pub(crate) fn shorten(text: &str) -> String {
    match text.char_indices().nth(MAX_QUOTED_CHARS) {
        Some((cut, _)) => format!("{}...", &text[..cut]),
        None => text.to_string(),
    }
}

/// A message from elsewhere (a parser's), cut to a fixed byte budget with "..." when longer.
pub(crate) fn bounded(text: &str) -> String {
    if text.len() <= MAX_LIST_BYTES {
        return text.to_string();
    }
    let mut cut = MAX_LIST_BYTES;
    while !text.is_char_boundary(cut) {
        cut -= 1;
    }
    format!("{}...", &text[..cut])
}

/// `items` joined with ", ", each shortened, the list cut once it passes a fixed byte budget
/// with "... and N more".
pub(crate) fn join_bounded<'a>(items: impl ExactSizeIterator<Item = &'a str>) -> String {
    let total = items.len();
    let mut out = String::new();
    for (shown, item) in items.enumerate() {
        if out.len() >= MAX_LIST_BYTES {
            out.push_str(&format!(", ... and {} more", total - shown));
            break;
        }
        if shown > 0 {
            out.push_str(", ");
        }
        out.push_str(&shorten(item));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shortening_keeps_whole_characters() {
        assert_eq!(shorten("abc"), "abc");
        let long = "µ".repeat(100);
        let s = shorten(&long);
        assert_eq!(s.chars().count(), MAX_QUOTED_CHARS + 3);
        assert!(s.ends_with("..."));
    }

    #[test]
    fn long_lists_are_cut_and_counted() {
        let names: Vec<String> = (0..10_000).map(|i| format!("column_{i}")).collect();
        let joined = join_bounded(names.iter().map(String::as_str));
        assert!(joined.len() < MAX_LIST_BYTES + 100, "{}", joined.len());
        assert!(joined.starts_with("column_0, column_1"));
        assert!(joined.ends_with("more"), "{joined}");
        let short = join_bounded(["a", "b"].into_iter());
        assert_eq!(short, "a, b");
    }

    #[test]
    fn rates_and_samples_at_the_limits() {
        assert!(check_rate(MIN_RATE_HZ, "x").is_ok());
        assert!(check_rate(MAX_RATE_HZ, "x").is_ok());
        assert_eq!(check_rate(1e-300, "x").unwrap_err().kind(), "out-of-range");
        assert_eq!(check_rate(1e308, "x").unwrap_err().kind(), "out-of-range");
        assert_eq!(check_rate(0.0, "x").unwrap_err().kind(), "invalid-value");
        assert!(sample_in_range(-MAX_ABS_SAMPLE_NM));
        assert!(!sample_in_range(1e308));
        assert!(!sample_in_range(f64::NAN));
        assert_eq!(sample_error(1e308, 0, None).kind(), "sample-out-of-range");
        assert_eq!(sample_error(f64::INFINITY, 0, None).kind(), "non-finite");
        assert!(check_name(&"n".repeat(MAX_NAME_CHARS)).is_ok());
        assert_eq!(
            check_name(&"n".repeat(9600)).unwrap_err().kind(),
            "name-too-long"
        );
    }
}
