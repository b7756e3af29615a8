//! Options for reading and writing traces, and the column selector.
//!
//! Reading options carry what the caller knows about a file; where the file also says
//! something (a JSON `rate_hz`, a time column, a `# unit: um` comment, a `_um` header suffix)
//! the option is checked against it: the option fills in only what the file leaves unsaid, and
//! a disagreement is an error rather than a silent choice.

use std::fmt;
use std::str::FromStr;

use super::{Format, Unit};

/// The default for [`ReadOptions::min_samples`]: 20, what the pipeline's default job needs
/// (its runs test splits the record into 20 segments of at least one sample,
/// `analysis::stationarity::DEFAULT_SEGMENTS`), so that every trace the readers accept by
/// default can be analysed with the default options. A file that short is almost always a
/// mistake anyway.
pub const DEFAULT_MIN_SAMPLES: usize = crate::analysis::stationarity::DEFAULT_SEGMENTS;

/// What the caller tells the reader about the input.
#[derive(Debug, Clone, PartialEq)]
pub struct ReadOptions {
    /// The format; `None` means: from the file extension, then by sniffing the first bytes
    /// (`read_path` only; [`read`](super::read) takes the format as an argument).
    pub format: Option<Format>,
    /// The signal column of a multi-column file (CSV, 2-D npy), or the channel of a TDMS or
    /// HDF5 file (`group/channel`, or the bare channel name where unique). `None` picks the
    /// only data column, see the CSV module for the rule.
    pub column: Option<ColumnSelector>,
    /// A reference channel (a second bead, a fixed-bead signal) to subtract sample by
    /// sample from `column`: any column or channel of the same file, with the same rate and
    /// length. `None`: no subtraction.
    pub reference_column: Option<ColumnSelector>,
    /// The time column; `None` auto-detects a header named `t`, `time`, `t_s`, `time_s`,
    /// `t_ms`, `time (s)`, ... in CSV files. 2-D npy files have no names: give an index.
    pub time_column: Option<ColumnSelector>,
    /// Sampling rate in Hz. Required for raw data and for files without a time column or a
    /// rate field; checked against the file's rate where it has one.
    pub rate_hz: Option<f64>,
    /// The unit the values were recorded in. `None` means the file's own statement (JSON
    /// `unit`, a `# unit:` comment, a `_nm`/`_um`/`_V` header suffix) or else nm.
    pub unit: Option<Unit>,
    /// Calibration for volt traces in nm per V (finite, > 0). Required when the unit is V.
    pub scale_nm_per_v: Option<f64>,
    /// Accept a volt trace without a scale: its samples stay in volts (unit V,
    /// `scale_nm_per_v` none) for a caller that calibrates them before any analysis
    /// (`analysis::pipeline` with calibration options). Default false: such a trace is a
    /// `missing-scale` error.
    pub volts_unscaled: bool,
    /// Fewer samples than this is an error ([`DEFAULT_MIN_SAMPLES`] = 20 by default).
    pub min_samples: usize,
    /// Total input size in bytes if known; only used to reserve the samples vector up front
    /// (`read_path` fills it from the file's metadata, an HTTP handler from the body length).
    pub size_hint_bytes: Option<u64>,
}

impl Default for ReadOptions {
    fn default() -> Self {
        ReadOptions {
            format: None,
            column: None,
            reference_column: None,
            time_column: None,
            rate_hz: None,
            unit: None,
            scale_nm_per_v: None,
            volts_unscaled: false,
            min_samples: DEFAULT_MIN_SAMPLES,
            size_hint_bytes: None,
        }
    }
}

/// A column chosen by header name or by 0-based index.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum ColumnSelector {
    /// A header name (matched exactly after trimming, then case-insensitively if unique).
    Name(String),
    /// A 0-based column index.
    Index(usize),
}

impl FromStr for ColumnSelector {
    type Err = std::convert::Infallible;

    /// All ASCII digits is a 0-based index (`"2"`); anything else is a name (`"z_nm"`).
    /// Numbers too large for `usize` stay names, so they fail later as an unknown column.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim();
        if !t.is_empty()
            && t.bytes().all(|b| b.is_ascii_digit())
            && let Ok(i) = t.parse::<usize>()
        {
            return Ok(ColumnSelector::Index(i));
        }
        Ok(ColumnSelector::Name(t.to_string()))
    }
}

impl fmt::Display for ColumnSelector {
    /// The name, or the index in decimal: the inverse of [`FromStr`] (except for names made
    /// only of digits, which cannot be written as names).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ColumnSelector::Name(n) => f.write_str(n),
            ColumnSelector::Index(i) => write!(f, "{i}"),
        }
    }
}

/// How to write a trace.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct WriteOptions {
    /// The unit to write in; samples (always nm in memory) are converted to it.
    pub unit: Unit,
    /// Calibration in nm per V, required when `unit` is V unless `volts_unscaled`.
    pub scale_nm_per_v: Option<f64>,
    /// V only: the samples are volts already (a volt trace read with
    /// [`ReadOptions::volts_unscaled`] and no scale); they are written as they are, with no
    /// scale stated.
    pub volts_unscaled: bool,
    /// CSV only: write a `t_s` column before the samples.
    pub with_time_column: bool,
    /// CSV only: the name of the channel the samples are (the analysed column, e.g.
    /// `z_nm`); the header names it, with its unit token replaced by `unit`'s. `None`: `x`.
    pub channel: Option<String>,
}
