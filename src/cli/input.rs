//! Options shared by every subcommand that reads a trace file.

use std::path::PathBuf;

use clap::{Args, ValueEnum};

use crate::trace::{self, ColumnSelector, Format, ReadOptions, Trace, Unit};

/// File format names on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FormatArg {
    /// Delimited text: comma, semicolon, tab or whitespace; optional header; `#` comments.
    Csv,
    /// Same reader as csv (tab-separated text).
    Tsv,
    /// Raw little-endian 32-bit floats.
    F32,
    /// Raw little-endian 64-bit floats.
    F64,
    /// NumPy .npy (f32, f64, i16, i32; 1-D or 2-D).
    Npy,
    /// JSON {"rate_hz": .., "samples": [..], "unit": ..}.
    Json,
    /// NI TDMS (LabVIEW, DAQmx); choose the channel with --column GROUP/CHANNEL.
    Tdms,
    /// HDF5 in LUMICKS Bluelake's layout; choose the dataset with --column GROUP/NAME.
    #[value(alias = "h5")]
    Hdf5,
}

impl From<FormatArg> for Format {
    fn from(value: FormatArg) -> Self {
        match value {
            FormatArg::Csv | FormatArg::Tsv => Format::Csv,
            FormatArg::F32 => Format::F32,
            FormatArg::F64 => Format::F64,
            FormatArg::Npy => Format::Npy,
            FormatArg::Json => Format::Json,
            FormatArg::Tdms => Format::Tdms,
            FormatArg::Hdf5 => Format::Hdf5,
        }
    }
}

/// Unit names on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum UnitArg {
    /// Nanometres.
    Nm,
    /// Micrometres.
    Um,
    /// Volts from the detector; needs --scale-nm-per-v, or --calibrate to get it from the
    /// calibration.
    #[value(name = "V", alias = "v")]
    V,
}

impl From<UnitArg> for Unit {
    fn from(value: UnitArg) -> Self {
        match value {
            UnitArg::Nm => Unit::Nm,
            UnitArg::Um => Unit::Um,
            UnitArg::V => Unit::V,
        }
    }
}

/// How to read the input trace.
#[derive(Debug, Clone, Args)]
pub struct InputArgs {
    /// The trace file (.csv/.tsv/.txt, .f32, .f64, .npy, .json, .tdms, .h5/.hdf5).
    pub file: PathBuf,
    /// Sampling rate in Hz (required for raw files and for text without a time column).
    #[arg(long, value_name = "HZ")]
    pub rate_hz: Option<f64>,
    /// Column to analyse in a multi-column file: a header name or a 0-based index; in a
    /// TDMS or HDF5 file a channel, GROUP/CHANNEL or its bare name where unique. `analyze`
    /// takes several, comma separated (x,y), and reports each.
    #[arg(long, value_name = "NAME|INDEX")]
    pub column: Option<ColumnSelector>,
    /// A reference column or channel of the same file (a fixed bead), subtracted sample by
    /// sample from --column; it must have the same rate and length.
    #[arg(long, value_name = "NAME|INDEX")]
    pub reference_column: Option<ColumnSelector>,
    /// Time column (seconds) to take the rate from: a header name or a 0-based index.
    /// By default a header named t, time, t_s or time_s is used when present.
    #[arg(long, value_name = "NAME|INDEX")]
    pub time_column: Option<ColumnSelector>,
    /// Unit of the recorded samples; everything downstream is in nm.
    #[arg(long, value_enum)]
    pub unit: Option<UnitArg>,
    /// Calibration of a volt trace, in nm per V.
    #[arg(long, value_name = "NM_PER_V")]
    pub scale_nm_per_v: Option<f64>,
    /// Sample type of a raw binary file (little-endian); sets the format to raw.
    #[arg(long, value_enum)]
    pub dtype: Option<DtypeArg>,
    /// Input format; by default taken from the file extension.
    #[arg(long, value_enum)]
    pub format: Option<FormatArg>,
}

/// Raw sample types.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DtypeArg {
    F32,
    F64,
}

impl InputArgs {
    /// The format this input will be read as, if the arguments decide it.
    pub fn format(&self) -> Option<Format> {
        match (self.dtype, self.format) {
            (Some(DtypeArg::F32), _) => Some(Format::F32),
            (Some(DtypeArg::F64), _) => Some(Format::F64),
            (None, Some(format)) => Some(format.into()),
            (None, None) => trace::format_from_extension(&self.file),
        }
    }

    /// Reads the trace the arguments describe.
    pub fn read(&self) -> Result<Trace, String> {
        self.read_calibrating(false)
    }

    /// Reads the trace; with `calibrating`, a volt trace without a scale is read in volts
    /// (the analysis calibrates it) instead of being refused.
    pub fn read_calibrating(&self, calibrating: bool) -> Result<Trace, String> {
        let options = ReadOptions {
            format: self.format(),
            column: self.column.clone(),
            reference_column: self.reference_column.clone(),
            time_column: self.time_column.clone(),
            rate_hz: self.rate_hz,
            unit: self.unit.map(Unit::from),
            scale_nm_per_v: self.scale_nm_per_v,
            volts_unscaled: calibrating,
            ..ReadOptions::default()
        };
        trace::read_path(&self.file, &options)
            .map_err(|err| format!("{}: {err}", self.file.display()))
    }
}
