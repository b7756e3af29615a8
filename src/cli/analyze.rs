//! `driftlab analyze FILE`: the whole pipeline on one trace, JSON report on stdout.

use std::io::Write;
use std::path::PathBuf;

use clap::{Args, ValueEnum};

use super::input::{FormatArg, InputArgs};
use crate::analysis::allan::{Deviation, TauSpec};
use crate::analysis::calibration::{CalibrationOptions, Diode};
use crate::analysis::drift::DriftKind;
use crate::analysis::pipeline::{self, CompensatedOutput, CompensationMethod, Control, Options};
use crate::analysis::selection::{CandidateSpec, Criterion};
use crate::analysis::spectrum::Overlap;
use crate::analysis::state_space::{Form, MeasurementNoise};
use crate::trace::{self, ColumnSelector, Format, WriteOptions};
use sha2::{Digest, Sha256};

/// Options of `driftlab analyze`.
#[derive(Debug, Clone, Args)]
pub struct AnalyzeArgs {
    #[command(flatten)]
    pub input: InputArgs,
    /// Runs-test segments (the paper and Bendat-Piersol use 20).
    #[arg(long, default_value_t = 20)]
    pub segments: usize,
    /// Largest lag of the ACF/PACF in the report.
    #[arg(long, default_value_t = 50)]
    pub max_lag: usize,
    /// Candidate models, comma separated: AR1,AR2,AR3,ARMA11,ARMA21 (any AR(p<=8), ARMA(p<=8,q<=4)).
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    pub candidates: Option<Vec<CandidateSpec>>,
    /// Selection criterion.
    #[arg(long, value_enum, default_value_t = CriterionArg::Aic)]
    pub criterion: CriterionArg,
    /// Prefer the lowest-order candidate within this many criterion units of the best
    /// (the paper's caution that AIC over-fits). Off by default.
    #[arg(long, value_name = "UNITS")]
    pub parsimony: Option<f64>,
    /// Overlap of the Welch segments of each candidate's residual spectrum: none (disjoint
    /// Hann segments) or half (scipy's default; twice the FFTs).
    #[arg(long, value_enum, default_value_t = OverlapArg::None)]
    pub psd_overlap: OverlapArg,
    /// Difference the series when a runs test rejects stationarity.
    #[arg(long)]
    pub difference: bool,
    /// State-space form of the Kalman filter: the paper's equations, or the correct ARMA
    /// (Harvey) form.
    #[arg(long, value_enum, default_value_t = FormArg::Paper)]
    pub form: FormArg,
    /// Q = q_scale * sigma_a^2 in the paper form.
    #[arg(long, default_value_t = 10.0)]
    pub q_scale: f64,
    /// Measurement-noise variance R in nm^2, or `sigma-a2` (the paper's reading) or
    /// `estimated` (from the data).
    #[arg(
        long,
        value_name = "NM2|sigma-a2|estimated",
        default_value = "sigma-a2"
    )]
    pub measurement_noise: String,
    /// What the compensated trace is: the filtered estimate (the paper's output) or the
    /// measurement minus the estimate.
    #[arg(long, value_enum, default_value_t = OutputArg::Estimate)]
    pub output: OutputArg,
    /// Compensation method: the Kalman filter on the identified model (the paper's), or the
    /// structural drift model (bead AR(1) + drift + white noise by maximum likelihood), whose
    /// smoothed drift is subtracted (--corrected then writes y - d).
    #[arg(long, value_enum, default_value_t = MethodArg::Kalman)]
    pub method: MethodArg,
    /// Drift model of --method drift: a random walk (level) or a local linear trend (trend).
    #[arg(long, value_enum, default_value_t = DriftModelArg::Level)]
    pub drift_model: DriftModelArg,
    /// Averaging factors of the Allan deviation: octave, decade, all, or a comma-separated list.
    #[arg(long, default_value = "octave")]
    pub taus: String,
    /// Deviations of the Allan family in the report, comma-separated: adev, mdev, hdev,
    /// tdev, totdev.
    #[arg(long, default_value = "adev")]
    pub deviations: String,
    /// Confidence level of the Allan deviation intervals.
    #[arg(long, default_value_t = 0.683)]
    pub confidence: f64,
    /// Calibrate the trap from the trace's power spectrum first (needs --bead-diameter-um);
    /// a volt trace without a scale is then analysed in nm through the calibrated Rd.
    #[arg(long)]
    pub calibrate: bool,
    /// Bead diameter for --calibrate, um.
    #[arg(long, value_name = "UM")]
    pub bead_diameter_um: Option<f64>,
    /// Temperature for --calibrate, C.
    #[arg(long, value_name = "C", default_value_t = 20.0)]
    pub temperature_c: f64,
    /// Viscosity for --calibrate, Pa s (default: water's at --temperature-c).
    #[arg(long, value_name = "ETA")]
    pub viscosity_pa_s: Option<f64>,
    /// Fit range of --calibrate, Hz (default 100,23000 clipped to fs/2).
    #[arg(long, value_name = "LO,HI", value_delimiter = ',')]
    pub fit_range_hz: Option<Vec<f64>>,
    /// Periodogram points per block for --calibrate.
    #[arg(long, value_name = "N", default_value_t = 100)]
    pub points_per_block: usize,
    /// Photodiode filter of --calibrate: fitted or none.
    #[arg(long, value_enum, default_value_t = DiodeArg::Fitted)]
    pub diode: DiodeArg,
    /// Fit the aliased Lorentzian (point-sampled position) in --calibrate.
    #[arg(long)]
    pub aliasing: bool,
    /// Full options as JSON (the REST API's `options` object); flags above are ignored.
    #[arg(long, value_name = "FILE")]
    pub options: Option<PathBuf>,
    /// Write the compensated trace here (format from the extension, or --corrected-format).
    #[arg(long, value_name = "OUT")]
    pub corrected: Option<PathBuf>,
    /// Format of --corrected; by default from its extension, else the input's format.
    #[arg(long, value_enum)]
    pub corrected_format: Option<FormatArg>,
    /// Pretty-print the JSON report.
    #[arg(long)]
    pub pretty: bool,
}

/// Photodiode filter choices on the command line (a fixed filter needs --options).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DiodeArg {
    Fitted,
    None,
}

/// Criterion names on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum CriterionArg {
    Aic,
    Bic,
}

/// Welch segment overlaps on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OverlapArg {
    None,
    Half,
}

/// State-space forms on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FormArg {
    Paper,
    Harvey,
}

/// Compensation methods on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    Kalman,
    Drift,
}

/// Drift models on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DriftModelArg {
    Level,
    Trend,
}

/// Compensated-output choices on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OutputArg {
    Estimate,
    Residual,
}

impl AnalyzeArgs {
    /// The pipeline options these flags describe.
    pub fn options(&self) -> Result<Options, String> {
        if let Some(path) = &self.options {
            let text = std::fs::read_to_string(path)
                .map_err(|err| format!("{}: {err}", path.display()))?;
            return serde_json::from_str(&text).map_err(|err| format!("{}: {err}", path.display()));
        }
        let mut options = Options::default();
        options.preprocessing.segments = self.segments;
        options.preprocessing.difference_if_nonstationary = self.difference;
        let selection = &mut options.identification;
        selection.acf_max_lag = self.max_lag;
        if let Some(candidates) = &self.candidates {
            selection.candidates = candidates.clone();
        }
        selection.criterion = match self.criterion {
            CriterionArg::Aic => Criterion::Aic,
            CriterionArg::Bic => Criterion::Bic,
        };
        selection.parsimony_threshold = self.parsimony;
        selection.psd_overlap = match self.psd_overlap {
            OverlapArg::None => Overlap::None,
            OverlapArg::Half => Overlap::Half,
        };
        let compensation = &mut options.compensation;
        compensation.form = match self.form {
            FormArg::Paper => Form::Paper,
            FormArg::Harvey => Form::Harvey,
        };
        compensation.q_scale = self.q_scale;
        compensation.measurement_noise = parse_measurement_noise(&self.measurement_noise)?;
        compensation.output = match self.output {
            OutputArg::Estimate => CompensatedOutput::Estimate,
            OutputArg::Residual => CompensatedOutput::Residual,
        };
        compensation.method = match self.method {
            MethodArg::Kalman => CompensationMethod::Kalman,
            MethodArg::Drift => CompensationMethod::Drift,
        };
        compensation.drift_model = match self.drift_model {
            DriftModelArg::Level => DriftKind::Level,
            DriftModelArg::Trend => DriftKind::Trend,
        };
        options.allan.taus = parse_taus(&self.taus)?;
        options.allan.confidence = self.confidence;
        options.allan.deviations = parse_deviations(&self.deviations)?;
        options.calibration = self.calibration()?;
        Ok(options)
    }

    fn calibration(&self) -> Result<Option<CalibrationOptions>, String> {
        if !self.calibrate {
            if self.bead_diameter_um.is_some() || self.fit_range_hz.is_some() {
                return Err("--bead-diameter-um and --fit-range-hz need --calibrate".into());
            }
            return Ok(None);
        }
        let bead_diameter_um = self
            .bead_diameter_um
            .ok_or("--calibrate needs --bead-diameter-um")?;
        let fit_range_hz = match self.fit_range_hz.as_deref() {
            None => None,
            Some(&[lo, hi]) => Some([lo, hi]),
            Some(other) => {
                return Err(format!(
                    "--fit-range-hz: expected LO,HI (two numbers), got {} values",
                    other.len()
                ));
            }
        };
        Ok(Some(CalibrationOptions {
            bead_diameter_um,
            temperature_c: self.temperature_c,
            viscosity_pa_s: self.viscosity_pa_s,
            fit_range_hz,
            points_per_block: self.points_per_block,
            diode: match self.diode {
                DiodeArg::Fitted => Diode::Fitted,
                DiodeArg::None => Diode::None,
            },
            aliasing: self.aliasing,
            ..CalibrationOptions::default()
        }))
    }
}

/// The flag that sets the option at `path` when no `--options` file is given.
fn flag_of(path: &str) -> Option<&'static str> {
    Some(match path {
        "preprocessing.segments" => "--segments",
        "identification.acf_max_lag" => "--max-lag",
        "identification.candidates" => "--candidates",
        "identification.parsimony_threshold" => "--parsimony",
        "compensation.q_scale" => "--q-scale",
        "compensation.measurement_noise" => "--measurement-noise",
        "compensation.method" => "--method",
        "allan.taus" => "--taus",
        "allan.confidence" => "--confidence",
        "allan.deviations" => "--deviations",
        "calibration.bead_diameter_um" => "--bead-diameter-um",
        "calibration.temperature_c" => "--temperature-c",
        "calibration.viscosity_pa_s" => "--viscosity-pa-s",
        "calibration.fit_range_hz" => "--fit-range-hz",
        "calibration.points_per_block" => "--points-per-block (or --fit-range-hz)",
        _ => return None,
    })
}

fn parse_measurement_noise(text: &str) -> Result<MeasurementNoise, String> {
    match text {
        "sigma-a2" | "sigma_a2" => Ok(MeasurementNoise::SigmaA2),
        "estimated" => Ok(MeasurementNoise::Estimated),
        value => value
            .parse::<f64>()
            .map(MeasurementNoise::Value)
            .map_err(|_| {
                format!("--measurement-noise: expected nm^2, sigma-a2 or estimated, got {value:?}")
            }),
    }
}

fn parse_taus(text: &str) -> Result<TauSpec, String> {
    match text {
        "octave" => Ok(TauSpec::Octave),
        "decade" => Ok(TauSpec::Decade),
        "all" => Ok(TauSpec::All),
        list => list
            .split(',')
            .map(|m| m.trim().parse::<usize>())
            .collect::<Result<Vec<_>, _>>()
            .map(TauSpec::Explicit)
            .map_err(|_| {
                format!(
                    "--taus: expected octave, decade, all or a list like 1,10,100, got {list:?}"
                )
            }),
    }
}

fn parse_deviations(text: &str) -> Result<Vec<Deviation>, String> {
    text.split(',')
        .map(|name| {
            Deviation::from_name(name.trim()).ok_or_else(|| {
                format!(
                    "--deviations: unknown deviation {:?} (known: {})",
                    name.trim(),
                    Deviation::known_names()
                )
            })
        })
        .collect()
}

/// Runs `driftlab analyze`.
pub fn run(args: AnalyzeArgs) -> i32 {
    match analyze(&args) {
        Ok(()) => 0,
        Err(message) => super::fail(message),
    }
}

fn analyze(args: &AnalyzeArgs) -> Result<(), String> {
    if let Some(columns) = column_list(args) {
        return analyze_channels(args, &columns);
    }
    let options = args.options()?;
    // With calibration options a volt trace needs no scale: the calibration gives it one.
    let trace = args.input.read_calibrating(options.calibration.is_some())?;
    // Checked against the trace before any work, naming the flag that set the option.
    options
        .validate(trace.samples.len(), trace.rate_hz)
        .map_err(
            |e| match flag_of(e.path).filter(|_| args.options.is_none()) {
                Some(flag) => format!("{e} (set by {flag})"),
                None => e.to_string(),
            },
        )?;
    let output = pipeline::run(&trace, &options, &Control::none()).map_err(|e| e.to_string())?;
    if let Some(path) = &args.corrected {
        let format = args
            .corrected_format
            .map(Format::from)
            .or_else(|| trace::format_from_extension(path))
            .or(args.input.format())
            .unwrap_or(Format::Csv);
        // The analysed channel's name and a time column, so the file says what it holds and
        // reads back at the same rate.
        // The analysed trace's scale: the recorded one, or the calibration's.
        let write_options = WriteOptions {
            unit: trace.unit,
            scale_nm_per_v: output.report.trace.scale_nm_per_v,
            volts_unscaled: false,
            with_time_column: true,
            channel: trace.source.column.clone(),
        };
        trace::write_path(
            path,
            &output.compensated,
            trace.rate_hz,
            Some(format),
            &write_options,
        )
        .map_err(|err| format!("{}: {err}", path.display()))?;
    }
    print_report(args, &output.report)
}

fn print_report(args: &AnalyzeArgs, report: &pipeline::Report) -> Result<(), String> {
    let json = if args.pretty {
        serde_json::to_string_pretty(report)
    } else {
        serde_json::to_string(report)
    }
    .map_err(|err| err.to_string())?;
    let mut stdout = std::io::stdout().lock();
    writeln!(stdout, "{json}").map_err(|err| format!("writing the report: {err}"))
}

/// `--column x,y`: the channels listed (a name with a comma is no column of a delimited
/// file, so a comma always separates).
fn column_list(args: &AnalyzeArgs) -> Option<Vec<ColumnSelector>> {
    match &args.input.column {
        Some(ColumnSelector::Name(list)) if list.contains(',') => Some(
            list.split(',')
                .map(|c| c.parse().unwrap_or_else(|never| match never {}))
                .collect(),
        ),
        _ => None,
    }
}

/// Several channels: each read and analysed as `--column` alone would, the report of the
/// first at the top level with a section per channel (`channels`, the shape of a
/// multi-channel job's report), and `--corrected` a CSV with one column per channel (nm).
fn analyze_channels(args: &AnalyzeArgs, columns: &[ColumnSelector]) -> Result<(), String> {
    let options = args.options()?;
    let mut sections = Vec::with_capacity(columns.len());
    let mut corrected: Vec<(Option<String>, Vec<f64>)> = Vec::new();
    let mut rate_hz = None;
    for column in columns {
        if columns.iter().filter(|c| *c == column).count() > 1 {
            return Err(format!("--column names {column} twice"));
        }
        let mut input = args.input.clone();
        input.column = Some(column.clone());
        let trace = input.read_calibrating(options.calibration.is_some())?;
        options
            .validate(trace.samples.len(), trace.rate_hz)
            .map_err(|e| format!("channel {column}: {e}"))?;
        let output = pipeline::run(&trace, &options, &Control::none())
            .map_err(|e| format!("channel {column}: {e}"))?;
        let first_rate = *rate_hz.get_or_insert(trace.rate_hz);
        if args.corrected.is_some() && first_rate != trace.rate_hz {
            return Err(format!(
                "--corrected: channel {column} is sampled at {} Hz, the first at {first_rate} Hz; \
                 one file holds one rate",
                trace.rate_hz
            ));
        }
        let bytes: Vec<u8> = output
            .compensated
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        sections.push(pipeline::ChannelSection {
            name: trace.source.column.clone(),
            // The checksum a job records for the same samples in its f64 file.
            corrected_checksum_sha256: crate::store::files::hex(&Sha256::digest(&bytes)),
            report: Box::new(output.report),
        });
        if args.corrected.is_some() {
            corrected.push((trace.source.column.clone(), output.compensated));
        }
    }
    if let Some(path) = &args.corrected {
        let format = args
            .corrected_format
            .map(Format::from)
            .or_else(|| trace::format_from_extension(path))
            .unwrap_or(Format::Csv);
        if format != Format::Csv {
            return Err(format!(
                "--corrected {}: several channels are written as CSV, one column each",
                path.display()
            ));
        }
        let columns: Vec<(Option<&str>, &[f64])> = corrected
            .iter()
            .map(|(n, s)| (n.as_deref(), s.as_slice()))
            .collect();
        let file = std::fs::File::create(path).map_err(|e| format!("{}: {e}", path.display()))?;
        trace::write_csv_channels(file, &columns, rate_hz.unwrap_or(1.0))
            .map_err(|err| format!("{}: {err}", path.display()))?;
    }
    let mut report = (*sections[0].report).clone();
    report.channels = sections;
    print_report(args, &report)
}
