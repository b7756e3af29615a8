//! `driftlab simulate`: seeded synthetic traces in every format the reader accepts.

use std::path::PathBuf;

use clap::{Args, ValueEnum};

use super::input::{FormatArg, UnitArg};
use crate::analysis::ArmaModel;
use crate::analysis::simulate::{self, BeadParams, Output as SimOutput};
use crate::trace::{self, Format, Unit, WriteOptions};

/// What to simulate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Preset {
    /// A 100 kHz trapped-bead trace resembling the paper's record (variance ~189 nm^2,
    /// ARMA(2,1)-like short-time structure, slow drift giving ~0.7 nm Allan deviation at 1 s).
    Paper,
    /// A trapped bead from the physical parameters given below.
    Bead,
    /// A pure ARMA(p,q) process from --phi, --theta, --sigma2.
    Arma,
}

/// Options of `driftlab simulate`.
#[derive(Debug, Clone, Args)]
pub struct SimulateArgs {
    /// What to simulate.
    #[arg(long, value_enum, default_value_t = Preset::Paper)]
    pub preset: Preset,
    /// Output file; the format is taken from its extension unless --format is given.
    #[arg(short, long, value_name = "OUT")]
    pub output: PathBuf,
    /// Output format.
    #[arg(long, value_enum)]
    pub format: Option<FormatArg>,
    /// Number of samples (default: 1e7 for paper, i.e. 100 s at 100 kHz; 1e6 otherwise).
    #[arg(long)]
    pub samples: Option<usize>,
    /// Sampling rate in Hz (bead and arma; the paper preset is 100 kHz).
    #[arg(long, value_name = "HZ")]
    pub rate_hz: Option<f64>,
    /// Seed of the random generator; the same seed gives the same trace.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// AR coefficients for --preset arma, comma separated.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub phi: Vec<f64>,
    /// MA coefficients for --preset arma ("+" sign convention), comma separated.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub theta: Vec<f64>,
    /// Innovation variance sigma_a^2 for --preset arma, nm^2.
    #[arg(long, default_value_t = 66.514614584784)]
    pub sigma2: f64,
    /// Bead radius in m (bead).
    #[arg(long, value_name = "M")]
    pub bead_radius_m: Option<f64>,
    /// Trap stiffness in N/m (bead).
    #[arg(long, value_name = "N_PER_M")]
    pub stiffness_n_per_m: Option<f64>,
    /// Medium viscosity in Pa s (bead).
    #[arg(long, value_name = "PA_S")]
    pub viscosity_pa_s: Option<f64>,
    /// Temperature in K (bead).
    #[arg(long, value_name = "K")]
    pub temperature_k: Option<f64>,
    /// Diffusion coefficient of the random-walk drift in nm^2/s (bead).
    #[arg(long, value_name = "NM2_PER_S")]
    pub drift_random_walk: Option<f64>,
    /// Amplitude (rms) of the 1/f-like drift in nm (bead).
    #[arg(long, value_name = "NM")]
    pub drift_flicker_nm: Option<f64>,
    /// White detector noise, rms nm (bead).
    #[arg(long, value_name = "NM")]
    pub detector_noise_nm: Option<f64>,
    /// Unit of the written samples; V needs --scale-nm-per-v.
    #[arg(long, value_enum, default_value_t = UnitArg::Nm)]
    pub unit: UnitArg,
    /// Detector calibration for volt output, nm per V.
    #[arg(long, value_name = "NM_PER_V")]
    pub scale_nm_per_v: Option<f64>,
    /// Add a time column t_s to text output.
    #[arg(long)]
    pub time_column: bool,
}

/// Runs `driftlab simulate`.
pub fn run(args: SimulateArgs) -> i32 {
    match simulate_to_file(&args) {
        Ok(()) => 0,
        Err(message) => super::fail(message),
    }
}

fn bead_params(args: &SimulateArgs) -> BeadParams {
    let mut params = match args.preset {
        Preset::Paper => simulate::paper_preset(),
        _ => BeadParams::default(),
    };
    params.seed = args.seed;
    if let Some(samples) = args.samples {
        params.samples = samples;
    } else if args.preset != Preset::Paper {
        params.samples = 1_000_000;
    }
    if args.preset == Preset::Bead {
        let set = |target: &mut f64, value: Option<f64>| {
            if let Some(value) = value {
                *target = value;
            }
        };
        set(&mut params.rate_hz, args.rate_hz);
        set(&mut params.bead_radius_m, args.bead_radius_m);
        set(&mut params.stiffness_n_per_m, args.stiffness_n_per_m);
        set(&mut params.viscosity_pa_s, args.viscosity_pa_s);
        set(&mut params.temperature_k, args.temperature_k);
        set(
            &mut params.drift_random_walk_nm2_per_s,
            args.drift_random_walk,
        );
        set(&mut params.drift_flicker_nm, args.drift_flicker_nm);
        set(&mut params.detector_noise_nm, args.detector_noise_nm);
    }
    // Samples are produced in nm; the writer converts to the requested unit.
    params.output = SimOutput::Nm;
    params
}

fn simulate_to_file(args: &SimulateArgs) -> Result<(), String> {
    let (samples, rate_hz) = match args.preset {
        Preset::Arma => {
            if args.phi.is_empty() && args.theta.is_empty() {
                return Err("--preset arma needs --phi and/or --theta".into());
            }
            let model = ArmaModel {
                phi: args.phi.clone(),
                theta: args.theta.clone(),
                sigma2: args.sigma2,
            };
            let n = args.samples.unwrap_or(1_000_000);
            let samples =
                simulate::simulate_arma(&model, n, args.seed, 2000).map_err(|e| e.to_string())?;
            (samples, args.rate_hz.unwrap_or(100_000.0))
        }
        Preset::Paper | Preset::Bead => {
            let params = bead_params(args);
            let samples = simulate::simulate_bead(&params).map_err(|e| e.to_string())?;
            (samples, params.rate_hz)
        }
    };
    let format = args
        .format
        .map(Format::from)
        .or_else(|| trace::format_from_extension(&args.output))
        .ok_or_else(|| {
            format!(
                "{}: cannot tell the format from the extension; give --format",
                args.output.display()
            )
        })?;
    let write_options = WriteOptions {
        unit: Unit::from(args.unit),
        scale_nm_per_v: args.scale_nm_per_v,
        volts_unscaled: false,
        with_time_column: args.time_column,
        channel: None,
    };
    trace::write_path(
        &args.output,
        &samples,
        rate_hz,
        Some(format),
        &write_options,
    )
    .map_err(|err| format!("{}: {err}", args.output.display()))
}
