//! The error type of the trace layer.
//!
//! Every variant names the problem and where it sits in the input (line and column for text,
//! sample index for binary data, the field for metadata), so that a message shown to a person
//! can be acted on without opening a debugger. Every message is at most
//! [`MAX_DETAIL_BYTES`](super::limits::MAX_DETAIL_BYTES) long: texts taken from the input are
//! shortened and lists cut where the error is built. [`TraceError::kind`] gives a stable slug per
//! variant for machine use (the HTTP layer puts it in the problem+json `type`).

use std::io;

use thiserror::Error;

/// Everything that can go wrong reading or writing a trace.
#[derive(Debug, Error)]
pub enum TraceError {
    /// The input holds no samples at all.
    #[error("empty input: {detail}")]
    Empty {
        /// What was found instead (e.g. "only comments and a header").
        detail: String,
    },

    /// Fewer samples than the caller's minimum.
    #[error("too few samples: found {found}, need at least {required}")]
    TooFewSamples {
        /// Number of samples read.
        found: usize,
        /// The minimum asked for (`ReadOptions::min_samples`).
        required: usize,
    },

    /// A NaN or an infinity (also an overflow like `1e400`, or a value that overflows on unit
    /// conversion).
    #[error("non-finite {what} (NaN or infinity) at index {index}{}", line_suffix(*.line))]
    NonFinite {
        /// "sample" or "time value".
        what: &'static str,
        /// 0-based index of the first offending value.
        index: usize,
        /// 1-based line number, for text input.
        line: Option<usize>,
    },

    /// A finite sample beyond the supported magnitude
    /// ([`MAX_ABS_SAMPLE_NM`](super::limits::MAX_ABS_SAMPLE_NM), after the unit conversion).
    #[error(
        "sample at index {index}{} is {value:e} nm, beyond the supported magnitude of {:e} nm",
        line_suffix(*.line),
        super::limits::MAX_ABS_SAMPLE_NM
    )]
    SampleOutOfRange {
        /// 0-based index of the first offending sample.
        index: usize,
        /// 1-based line number, for text input.
        line: Option<usize>,
        /// The sample, in nm.
        value: f64,
    },

    /// A text line longer than [`MAX_LINE_BYTES`](super::limits::MAX_LINE_BYTES).
    #[error("line {line} is longer than the limit of {limit} bytes")]
    LineTooLong {
        /// 1-based line number.
        line: usize,
        /// The limit in bytes.
        limit: usize,
    },

    /// A text row with more cells than [`MAX_COLUMNS`](super::limits::MAX_COLUMNS).
    #[error("line {line} has more than the limit of {limit} columns")]
    TooManyColumns {
        /// 1-based line number.
        line: usize,
        /// The limit.
        limit: usize,
    },

    /// Text that must be UTF-8 (a header) and is not.
    #[error("line {line}, column {column}: the header is not valid UTF-8")]
    InvalidUtf8 {
        /// 1-based line number.
        line: usize,
        /// 1-based column (cell) number.
        column: usize,
    },

    /// A trace name longer than [`MAX_NAME_CHARS`](super::limits::MAX_NAME_CHARS).
    #[error("the trace name has {chars} characters, more than the limit of {limit}")]
    NameTooLong {
        /// Characters in the name.
        chars: usize,
        /// The limit.
        limit: usize,
    },

    /// A cell that does not parse as a number.
    #[error("line {line}, column {column}: expected a number, found {text:?}{hint}")]
    NonNumeric {
        /// 1-based line number.
        line: usize,
        /// 1-based column number.
        column: usize,
        /// The text found (shortened if long).
        text: String,
        /// An optional hint (e.g. about decimal commas), starting with "; " when present.
        hint: String,
    },

    /// A data row with a different number of fields than the first row (or the header).
    #[error("line {line}: found {found} fields, expected {expected} (as on line {reference_line})")]
    RaggedRow {
        /// 1-based line number of the row.
        line: usize,
        /// Fields found on it.
        found: usize,
        /// Fields expected.
        expected: usize,
        /// The line that set the expectation (header or first data row).
        reference_line: usize,
    },

    /// The requested column does not exist.
    #[error("unknown column {requested}: {available}")]
    UnknownColumn {
        /// The selector as given.
        requested: String,
        /// The columns there are, as a sentence ("available: k, t_s, z_nm").
        available: String,
    },

    /// Several columns could be the signal and none was chosen.
    #[error(
        "{count} candidate data columns ({candidates}); choose one with `column` (a name or a 0-based index)"
    )]
    AmbiguousColumn {
        /// Number of candidates.
        count: usize,
        /// The candidates, comma separated.
        candidates: String,
    },

    /// The signal column and the time column are the same column.
    #[error("column {column} was chosen both as the signal and as the time column")]
    ColumnClash {
        /// The column.
        column: String,
    },

    /// The time column is not uniformly sampled (or does not increase).
    #[error(
        "time column {column} is not uniform: the step ending on {at} {line} is {step_s:.6e} s, \
         expected {expected_s:.6e} s +- {tolerance_s:.3e} s"
    )]
    NonUniformTime {
        /// Name or index of the time column.
        column: String,
        /// "line" for text (1-based) or "row" for npy (0-based).
        at: &'static str,
        /// The line or row where the worst step ends.
        line: usize,
        /// That step, in seconds.
        step_s: f64,
        /// The mean step, in seconds.
        expected_s: f64,
        /// The tolerance applied, in seconds.
        tolerance_s: f64,
    },

    /// Two statements of the sampling rate disagree (the options and the file, or two places
    /// in the file, e.g. a `# rate_hz:` comment and the time column).
    #[error(
        "rate conflict: {stated_hz} Hz from {stated_place}, but {found_hz} Hz from {found_place}"
    )]
    RateConflict {
        /// The first rate.
        stated_hz: f64,
        /// Where it comes from ("the options").
        stated_place: String,
        /// The other rate.
        found_hz: f64,
        /// Where that comes from ("the time column t_s").
        found_place: String,
    },

    /// A unit or calibration given in the options disagrees with the file (or two places in
    /// the file disagree).
    #[error("{field} conflict: {first} from {first_place}, but {second} from {second_place}")]
    MetadataConflict {
        /// "unit" or "scale_nm_per_v".
        field: &'static str,
        /// One value.
        first: String,
        /// Where it comes from.
        first_place: String,
        /// The other value.
        second: String,
        /// Where that comes from.
        second_place: String,
    },

    /// Raw binary input whose length is not a whole number of samples.
    #[error("raw {dtype} input is {length} bytes, not a multiple of the {size}-byte sample size")]
    RawLength {
        /// "f32" or "f64".
        dtype: &'static str,
        /// Total length in bytes.
        length: u64,
        /// Bytes per sample.
        size: usize,
    },

    /// A `.npy` file this reader does not handle (dtype, order or shape).
    #[error("unsupported npy {what}: {detail}")]
    UnsupportedNpy {
        /// "dtype", "shape" or "order".
        what: &'static str,
        /// What the file has and what is supported.
        detail: String,
    },

    /// A `.npy` file whose header cannot be parsed.
    #[error("bad npy header: {detail}")]
    BadNpy {
        /// The parser's message.
        detail: String,
    },

    /// A TDMS or HDF5 file whose structure cannot be parsed (a bad tag, an offset beyond the
    /// file, an inconsistent index).
    #[error("malformed {format} file: {detail}")]
    BadFile {
        /// "TDMS" or "HDF5".
        format: &'static str,
        /// What is wrong and where (byte offset, object).
        detail: String,
    },

    /// A TDMS or HDF5 channel this reader does not handle (its data type, layout or scaling).
    #[error("unsupported {format} data: {detail}")]
    UnsupportedData {
        /// "TDMS" or "HDF5".
        format: &'static str,
        /// What the file has and what is supported.
        detail: String,
    },

    /// Channels chosen together (a signal and its reference) with different sampling rates.
    #[error("mixed rates: {first} is sampled at {first_hz} Hz but {second} at {second_hz} Hz")]
    MixedRates {
        /// The first channel.
        first: String,
        /// Its rate.
        first_hz: f64,
        /// The other channel.
        second: String,
        /// Its rate.
        second_hz: f64,
    },

    /// Channels chosen together (a signal and its reference) with different lengths.
    #[error("length mismatch: {first} has {first_len} samples but {second} has {second_len}")]
    LengthMismatch {
        /// The first channel.
        first: String,
        /// Its length.
        first_len: usize,
        /// The other channel.
        second: String,
        /// Its length.
        second_len: usize,
    },

    /// A file with more data channels than a multi-channel read takes.
    #[error(
        "too many channels: the file has {count} data channels, more than the {limit} read together"
    )]
    TooManyChannels {
        /// The data channels found.
        count: usize,
        /// The limit ([`MAX_CHANNELS`](super::limits::MAX_CHANNELS)).
        limit: usize,
    },

    /// The channels of a multi-channel read hold more samples together than the caller's
    /// limit.
    #[error(
        "too many samples: the channels hold more than {limit} samples together (at least {samples})"
    )]
    TooManySamples {
        /// The samples read when the limit was passed.
        samples: u64,
        /// The limit.
        limit: u64,
    },

    /// Binary input that ends before its header says it should.
    #[error("truncated {format} data: {detail}")]
    Truncated {
        /// The format ("npy", "TDMS", "HDF5").
        format: &'static str,
        /// How much was expected and found.
        detail: String,
    },

    /// No sampling rate: neither the options nor the file give one.
    #[error("missing sampling rate: {detail}")]
    MissingRate {
        /// What was looked at.
        detail: String,
    },

    /// A volt trace without a calibration.
    #[error(
        "missing scale: the trace is in volts ({place}); give scale_nm_per_v (nm per V, finite and > 0)"
    )]
    MissingScale {
        /// Where the unit V came from.
        place: String,
    },

    /// A numeric parameter out of its domain (rate <= 0, scale <= 0, NaN, ...).
    #[error("invalid {what}: {value} ({place}); it must be finite and > 0")]
    InvalidValue {
        /// The parameter ("rate_hz", "scale_nm_per_v").
        what: &'static str,
        /// The value given.
        value: f64,
        /// Where it comes from.
        place: String,
    },

    /// A finite, positive parameter outside its supported range (a rate of 1e-300 Hz).
    #[error("{what} {value} ({place}) is outside the supported range, {range}")]
    OutOfRange {
        /// The parameter ("rate_hz").
        what: &'static str,
        /// The value given.
        value: f64,
        /// Where it comes from.
        place: String,
        /// The range, in words.
        range: &'static str,
    },

    /// A unit name that is not nm, um or V.
    #[error("unknown unit {text:?} ({place}); use nm, um or V")]
    UnknownUnit {
        /// The text found.
        text: String,
        /// Where it comes from.
        place: String,
    },

    /// The format could not be decided (no known extension and sniffing failed).
    #[error("cannot tell the format of {name}: {detail}")]
    UnknownFormat {
        /// The file name or "input".
        name: String,
        /// Why, and what to do.
        detail: String,
    },

    /// Malformed JSON (or JSON of the wrong shape), with serde's position.
    #[error("bad JSON at line {line}, column {column}: {detail}")]
    BadJson {
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// serde's message.
        detail: String,
    },

    /// An I/O error, with the file or stream it happened on.
    #[error("I/O error on {place}: {source}")]
    Io {
        /// The path or "input"/"output".
        place: String,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
}

fn line_suffix(line: Option<usize>) -> String {
    match line {
        Some(l) => format!(" (line {l})"),
        None => String::new(),
    }
}

impl TraceError {
    /// A stable machine-readable slug for the variant (e.g. `"non-numeric-cell"`), used as the
    /// problem+json `type` by the HTTP layer. These strings are part of the public API.
    pub fn kind(&self) -> &'static str {
        match self {
            TraceError::Empty { .. } => "empty-input",
            TraceError::TooFewSamples { .. } => "too-few-samples",
            TraceError::NonFinite { .. } => "non-finite",
            TraceError::SampleOutOfRange { .. } => "sample-out-of-range",
            TraceError::LineTooLong { .. } => "line-too-long",
            TraceError::TooManyColumns { .. } => "too-many-columns",
            TraceError::InvalidUtf8 { .. } => "invalid-utf8",
            TraceError::NameTooLong { .. } => "name-too-long",
            TraceError::NonNumeric { .. } => "non-numeric-cell",
            TraceError::RaggedRow { .. } => "ragged-row",
            TraceError::UnknownColumn { .. } => "unknown-column",
            TraceError::AmbiguousColumn { .. } => "ambiguous-column",
            TraceError::ColumnClash { .. } => "column-clash",
            TraceError::NonUniformTime { .. } => "non-uniform-time",
            TraceError::RateConflict { .. } => "rate-conflict",
            TraceError::MetadataConflict { .. } => "metadata-conflict",
            TraceError::RawLength { .. } => "raw-length",
            TraceError::UnsupportedNpy { .. } => "unsupported-npy",
            TraceError::BadNpy { .. } => "bad-npy",
            TraceError::BadFile { .. } => "bad-file",
            TraceError::UnsupportedData { .. } => "unsupported-data",
            TraceError::MixedRates { .. } => "mixed-rates",
            TraceError::LengthMismatch { .. } => "length-mismatch",
            TraceError::TooManyChannels { .. } => "too-many-channels",
            TraceError::TooManySamples { .. } => "too-many-samples",
            TraceError::Truncated { .. } => "truncated",
            TraceError::MissingRate { .. } => "missing-rate",
            TraceError::MissingScale { .. } => "missing-scale",
            TraceError::InvalidValue { .. } => "invalid-value",
            TraceError::OutOfRange { .. } => "out-of-range",
            TraceError::UnknownUnit { .. } => "unknown-unit",
            TraceError::UnknownFormat { .. } => "unknown-format",
            TraceError::BadJson { .. } => "bad-json",
            TraceError::Io { .. } => "io",
        }
    }

    /// True when the error is about the input (the caller's fault, HTTP 4xx); false for I/O
    /// errors, which may be the server's.
    pub fn is_input_error(&self) -> bool {
        !matches!(self, TraceError::Io { .. })
    }

    pub(crate) fn io(place: impl Into<String>, source: io::Error) -> Self {
        TraceError::Io {
            place: place.into(),
            source,
        }
    }
}
