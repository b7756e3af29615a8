//! The one analysis pipeline: `Trace + Options -> Report` (steps 1-6 of docs/method.md).
//!
//! The CLI, the HTTP jobs, the live stream's warm-up and the dashboard's demo all call
//! [`run`]. Progress is reported per stage through [`Control`], and the same object lets a
//! caller cancel cooperatively.
//!
//! Stages and what they keep in memory (N samples of f64 = 8N bytes, besides the trace):
//! 1. preprocessing on the raw samples (moments, normality, runs tests), then a working copy
//!    that is optionally differenced and always demeaned, made in one pass (+8N);
//! 2. identification on the working copy: correlogram and every candidate model;
//! 3. compensation: the Kalman filter overwrites the working copy with the compensated trace
//!    block by block, accumulating the variances as it goes (no further buffer). From the
//!    start of identification to here the Allan "before" curve of the raw samples runs on a
//!    thread of its own (its phase store, 8 bytes per sample, +8N), filling the gaps that
//!    identification and the single-threaded filter leave on two cores; for a differenced
//!    series that curve is computed before the filter instead, from the working copy;
//! 4. Allan deviation after compensation (+8N, the "before" store is gone by then).
//!
//! Peak: the trace, the working copy and one phase store, 24N bytes, unless identification
//! needs more. When `allan.deviations` asks for more than ADEV, the rest of the family of
//! each trace follows its ADEV curve with a phase store of its own (the "after" one on a
//! second thread beside the "after" ADEV), so up to two stores are alive, 32N bytes.
//!
//! Defaults are the paper's settings: 20 runs-test segments at 5 %, lags to 50, the five
//! candidates AR(1..3), ARMA(1,1), ARMA(2,1) scored by AIC, the paper's state space with
//! Q = 10 sigma_a^2 and R = sigma_a^2, overlapping ADEV at octave taus with 68.3 % intervals.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::analysis::allan::{self, AllanCurve, AllanOptions, DataKind, TauSpec};
use crate::analysis::calibration::{Calibration, CalibrationOptions};
use crate::analysis::drift::{self, DriftKind, DriftReport};
use crate::analysis::interrupt::{Interrupt, POLL_STRIDE};
use crate::analysis::kalman::{self, KalmanOptions};
use crate::analysis::moments::{self, Moments, Normality};
use crate::analysis::selection::{self, Identification, SelectionOptions};
use crate::analysis::state_space::{Form, MeasurementNoise, StateSpace};
use crate::analysis::stationarity::{self, RunsTest};
use crate::analysis::{AnalysisError, ArmaModel};
use crate::trace::{Source, Trace, Unit};

mod calibrate;
mod limits;

pub use limits::{
    ALLAN_FACTOR_BUDGET, MAX_ACF_LAG, MAX_ALPHA_PER_M, MAX_CANDIDATES, MAX_INITIAL_AR_ORDER,
    MAX_LJUNG_BOX_LAG, MAX_LJUNG_BOX_LAGS, MAX_PSD_SEGMENT_LEN, MAX_Q_SCALE, MAX_SEGMENTS,
    MAX_VARIANCE_NM2, MIN_ALLAN_FACTOR_CAP, OptionError, max_allan_factors,
};

/// The stages of the pipeline, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    Preprocessing,
    Identification,
    Compensation,
    Allan,
}

impl Stage {
    /// The stage's name as it appears in the report and the job status.
    pub fn as_str(self) -> &'static str {
        match self {
            Stage::Preprocessing => "preprocessing",
            Stage::Identification => "identification",
            Stage::Compensation => "compensation",
            Stage::Allan => "allan",
        }
    }

    /// The share of the overall run at which this stage starts and ends, for progress bars.
    fn span(self) -> (f64, f64) {
        match self {
            Stage::Preprocessing => (0.0, 0.1),
            Stage::Identification => (0.1, 0.6),
            Stage::Compensation => (0.6, 0.8),
            Stage::Allan => (0.8, 1.0),
        }
    }
}

/// How a caller observes and steers a run.
pub struct Control<'a> {
    /// Called with the current stage and the overall fraction done in [0, 1].
    pub progress: &'a (dyn Fn(Stage, f64) + Sync),
    /// Polled between and inside stages; `true` stops the run with `AnalysisError::Cancelled`.
    pub cancelled: &'a (dyn Fn() -> bool + Sync),
}

impl Control<'static> {
    /// No progress reporting, never cancelled.
    pub fn none() -> Self {
        Control {
            progress: &|_, _| {},
            cancelled: &|| false,
        }
    }
}

impl<'a> Control<'a> {
    /// The cancellation signal for the loops inside a stage.
    pub fn interrupt(&self) -> Interrupt<'a> {
        Interrupt::new(self.cancelled)
    }

    /// Reports `fraction` (0..1) of `stage` and fails if the caller has cancelled.
    fn checkpoint(&self, stage: Stage, fraction: f64) -> Result<(), AnalysisError> {
        if (self.cancelled)() {
            return Err(AnalysisError::Cancelled);
        }
        let (start, end) = stage.span();
        (self.progress)(stage, start + (end - start) * fraction.clamp(0.0, 1.0));
        Ok(())
    }
}

/// Every option of the pipeline; `Default` is the paper's settings.
///
/// Limits, checked against the trace (N samples) before any work starts; an error names the
/// option's path:
/// - `preprocessing.segments` in 4..=min(10000, N); `runs_alpha`, `normality_alpha` in (0, 1);
/// - `identification.candidates`: 1 to 45 distinct models, AR order p <= 8, MA order q <= 4;
///   `acf_max_lag` in 0..=10000 (clamped to N - 1); `ljung_box_lags`: at most 100 lags, each
///   in 1..=100 (NaN at or beyond N); `hannan_rissanen.initial_ar_order` in
///   1..=min(1000, N/2); `psd_segment_len` in 4..=1048576; `parsimony_threshold` finite and
///   >= 0;
/// - `compensation.q_scale` in (0, 1e12]; `measurement_noise` `{"value": R}` with R in
///   0..=1e100 nm^2; an explicit `model` within the candidates' orders, finite, AR part
///   stationary, `sigma2` in (0, 1e100] nm^2; `kalman.convergence_tolerance` in [0, 1);
/// - `allan.confidence` in (0, 1); `alpha` and the alphas of `alpha_per_m` in -2..=2,
///   `alpha_per_m` at most 10000 entries; `taus` at most max(64, 2^32 / N) averaging factors
///   (`"all"` gives N/4 of them), explicit factors in 1..=N/2; `deviations` 1 to 5 distinct
///   of adev, mdev, hdev, tdev, totdev, and explicit factors leaving a term of each
///   (1..=(N+1)/3 for mdev and tdev, 1..=N/3 for hdev, 1..=N/2 for totdev);
/// - the trace's rate in 1e-3..=1e9 Hz.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct Options {
    pub preprocessing: PreprocessingOptions,
    /// Steps 2-4: the correlogram (`acf_max_lag`), candidates, estimators, criterion.
    pub identification: SelectionOptions,
    pub compensation: CompensationOptions,
    pub allan: AllanOptions,
    /// Trap calibration from the same trace (report section `calibration`); absent: none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calibration: Option<CalibrationOptions>,
    /// Service jobs on a multi-channel trace: the channels to analyse, by name (`group/channel`,
    /// the bare name where unique) or 0-based index; absent: every position channel (not a
    /// sum, total, force, time or trigger channel), or the only one. `run` analyses the trace
    /// it is given and ignores this (the job reads the channels, `jobs::channels`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub channels: Option<Vec<String>>,
    /// Service jobs: a channel of the trace subtracted sample by sample from every analysed
    /// channel (a reference bead). Ignored by `run`, like `channels`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reference_channel: Option<String>,
}

/// Step 1: checks and transformations before identification.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct PreprocessingOptions {
    /// Segments of the runs test (default 20, the paper's and Bendat-Piersol's choice; 4 to
    /// 10000, at most one per sample).
    pub segments: usize,
    /// Two-sided level of the runs test (default 0.05; in (0, 1)).
    pub runs_alpha: f64,
    /// Level of the Jarque-Bera normality verdict (default 0.05; in (0, 1)).
    pub normality_alpha: f64,
    /// Difference the series when a runs test says non-stationary (default false: the
    /// verdict is reported and the analysis goes on, as for the paper's own record).
    pub difference_if_nonstationary: bool,
}

impl Default for PreprocessingOptions {
    fn default() -> Self {
        PreprocessingOptions {
            segments: stationarity::DEFAULT_SEGMENTS,
            runs_alpha: 0.05,
            normality_alpha: 0.05,
            difference_if_nonstationary: false,
        }
    }
}

/// What the compensated trace is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum CompensatedOutput {
    /// The filtered estimate Y_hat(k) = C x(k|k), the paper's filter output (default).
    #[default]
    Estimate,
    /// The measurement minus the filtered estimate, y(k) - Y_hat(k).
    Residual,
}

/// How step 5 compensates the trace.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum CompensationMethod {
    /// The Kalman filter on the identified model (the paper's method; default).
    #[default]
    Kalman,
    /// The structural drift model (`analysis::drift`): the smoothed drift is subtracted.
    Drift,
}

impl CompensationMethod {
    fn is_kalman(&self) -> bool {
        *self == CompensationMethod::Kalman
    }
}

fn is_level(kind: &DriftKind) -> bool {
    *kind == DriftKind::Level
}

/// Step 5: the Kalman compensation, or the drift model's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct CompensationOptions {
    /// `kalman` (default) or `drift`.
    #[serde(skip_serializing_if = "CompensationMethod::is_kalman")]
    pub method: CompensationMethod,
    /// Drift method: `level` (a random walk, default) or `trend` (a local linear trend).
    #[serde(skip_serializing_if = "is_level")]
    pub drift_model: DriftKind,
    /// Drift method: AR order of the bead, 1..=4 (default 1, the overdamped bead).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub drift_ar_order: Option<usize>,
    /// State-space form (default the paper's).
    pub form: Form,
    /// Q = q_scale * sigma_a^2 (paper form; default 10; in (0, 1e12]).
    pub q_scale: f64,
    /// The measurement-noise variance R (default sigma_a^2, the paper's reading; a given
    /// value in 0..=1e100 nm^2).
    pub measurement_noise: MeasurementNoise,
    /// Use this model instead of the selected candidate (orders as the candidates', p <= 8,
    /// q <= 4; finite coefficients, a stationary AR part, sigma2 in (0, 1e100] nm^2).
    pub model: Option<ArmaModel>,
    /// What the compensated trace is.
    pub output: CompensatedOutput,
    /// Filter numerics.
    pub kalman: KalmanOptions,
}

impl Default for CompensationOptions {
    fn default() -> Self {
        CompensationOptions {
            method: CompensationMethod::Kalman,
            drift_model: DriftKind::Level,
            drift_ar_order: None,
            form: Form::Paper,
            q_scale: 10.0,
            measurement_noise: MeasurementNoise::SigmaA2,
            model: None,
            output: CompensatedOutput::Estimate,
            kalman: KalmanOptions::default(),
        }
    }
}

/// The report: one schema shared by the CLI, the REST API and the dashboard.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Report {
    /// driftlab's version that produced the report.
    pub software_version: String,
    /// Conventions behind the numbers.
    pub conventions: Conventions,
    /// The options that ran, defaults filled in.
    pub options: Options,
    pub trace: TraceSummary,
    pub preprocessing: Preprocessing,
    /// Steps 2-4: correlogram, every candidate, the selected model.
    pub identification: Identification,
    /// The Kalman compensation (`compensation.method: kalman`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub compensation: Option<Compensation>,
    /// The drift model's compensation (`compensation.method: drift`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drift: Option<DriftReport>,
    pub allan: AllanReport,
    /// Trap calibration (`calibration` option).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<Calibration>,
    pub timings: Timings,
    /// A job on several channels of a trace: one section per analysed channel, in the
    /// order analysed (the report's top level is the first one's); absent for one channel.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub channels: Vec<ChannelSection>,
}

/// One analysed channel of a multi-channel job.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ChannelSection {
    /// The channel's name in the trace (with ` - <reference>` when a reference was
    /// subtracted); none for an unnamed channel.
    pub name: Option<String>,
    /// SHA-256 of its compensated trace (`GET /v1/jobs/{id}/corrected?channel=`), hex.
    pub corrected_checksum_sha256: String,
    /// That channel's report, of the same schema as the top level (without `channels`).
    #[schema(value_type = Object)]
    pub report: Box<Report>,
}

/// Conventions stated once in every report.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Conventions {
    pub ma_sign: String,
    pub acf: String,
    pub information_criteria: String,
    pub allan: String,
    pub units: String,
}

impl Default for Conventions {
    fn default() -> Self {
        Conventions {
            ma_sign: "+ form: x(k) = sum_i phi_i x(k-i) + a(k) + sum_j theta_j a(k-j)".into(),
            acf: "biased: c_k = (1/N) sum (x_t - mean)(x_{t-k} - mean), r_k = c_k/c_0; PACF by \
                  Durbin-Levinson; band +-1.96/sqrt(N)"
                .into(),
            information_criteria: "exact Gaussian log-likelihood at the estimated parameters; \
                                   AIC = -2 lnL + 2k, BIC = -2 lnL + k ln N, k = p + q + 1"
                .into(),
            allan: "overlapping Allan deviation of tau-averaged positions (frequency-data \
                    convention), Greenhall EDF, chi-squared intervals"
                .into(),
            units: "positions in nm, variances in nm^2, times in s, frequencies in Hz".into(),
        }
    }
}

/// What was analysed.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct TraceSummary {
    pub samples: usize,
    pub rate_hz: f64,
    pub duration_s: f64,
    /// The unit the trace was recorded in (samples are converted to nm).
    pub recorded_unit: Unit,
    pub scale_nm_per_v: Option<f64>,
    pub source: Source,
}

/// Step 1 and its verdicts.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Preprocessing {
    /// Moments of the raw trace (nm).
    pub moments: Moments,
    pub normality: Normality,
    /// Runs test on segment means.
    pub runs_mean: RunsTest,
    /// Runs test on segment mean squares.
    pub runs_mean_square: RunsTest,
    /// Both runs tests accept stationarity.
    pub stationary: bool,
    /// The series was differenced before identification.
    pub differenced: bool,
    /// The mean subtracted before identification, nm.
    pub mean_removed_nm: f64,
    /// Each step and its verdict, in order, for people.
    pub steps: Vec<String>,
}

/// Step 5.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Compensation {
    pub form: Form,
    /// The model the filter ran on.
    pub model: ArmaModel,
    /// `selected` (the identified candidate) or `given` (options.compensation.model).
    pub model_source: String,
    /// The matrices that ran.
    pub state_space: StateSpace,
    /// How R was chosen and its value.
    pub measurement_noise: MeasurementNoise,
    pub measurement_variance_nm2: f64,
    pub q_scale: f64,
    /// What the compensated trace is.
    pub output: CompensatedOutput,
    /// Variance of the series fed to the filter.
    pub variance_before_nm2: f64,
    /// Variance of the compensated trace.
    pub variance_after_nm2: f64,
    /// Variance of the filtered estimate and of the residual (input - estimate), both nm^2.
    pub variance_estimate_nm2: f64,
    pub variance_residual_nm2: f64,
    /// variance_before / variance_after.
    pub reduction_ratio: f64,
    /// Gaussian log-likelihood of the input under the state space.
    pub loglik: f64,
    /// Sample index from which the steady-state gain was used.
    pub converged_at: Option<usize>,
    pub steady_state_gain: Vec<f64>,
}

/// Step 6.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct AllanReport {
    pub before: AllanCurve,
    pub after: AllanCurve,
    pub minimum_before: Option<AllanExtreme>,
    pub minimum_after: Option<AllanExtreme>,
    /// Deviation at tau = 1 s (nm), where the record is long enough.
    pub at_1s_before_nm: Option<f64>,
    pub at_1s_after_nm: Option<f64>,
    /// The deviations of `allan.deviations` other than ADEV (which is `before` and `after`),
    /// in the order asked, each before and after compensation; absent when none is asked.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub family: Vec<FamilyCurves>,
}

/// One deviation of the Allan family before and after compensation (units in
/// `allan::family`'s doc: nm, and nm s for `tdev`).
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct FamilyCurves {
    pub deviation: allan::Deviation,
    pub before: AllanCurve,
    pub after: AllanCurve,
}

/// Where an Allan curve has its minimum.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct AllanExtreme {
    pub tau_s: f64,
    pub deviation_nm: f64,
}

/// Wall-clock seconds per stage. The "before" Allan curve runs on its own thread during
/// identification and compensation, so `allan_s` is the wall time the Allan stage adds after
/// compensation (waiting for that curve, if it is still running, and the "after" curve); the
/// stages sum to `total_s` (up to the report's own assembly).
#[derive(Debug, Clone, Default, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Timings {
    pub preprocessing_s: f64,
    pub identification_s: f64,
    pub compensation_s: f64,
    pub allan_s: f64,
    pub total_s: f64,
}

/// The result of a run: the report and the compensated trace (nm, same rate).
#[derive(Debug, Clone)]
pub struct Output {
    pub report: Report,
    /// The compensated trace; one shorter than the input when the series was differenced.
    pub compensated: Vec<f64>,
}

/// Runs the whole analysis on `trace`, after checking the options against it
/// ([`Options::validate`]).
pub fn run(trace: &Trace, options: &Options, control: &Control) -> Result<Output, AnalysisError> {
    let started = Instant::now();
    let mut timings = Timings::default();
    options.validate(trace.samples.len(), trace.rate_hz)?;
    if trace.unit == Unit::V && trace.scale_nm_per_v.is_none() && options.calibration.is_none() {
        return Err(AnalysisError::InvalidOption {
            name: "calibration",
            reason: "the trace is in volts without scale_nm_per_v: give the scale, or \
                     calibration options so that the calibration gives it one"
                .into(),
        });
    }
    // Calibration first: a volt trace without a scale is analysed in nm from here on.
    let rescaled;
    let (calibration, trace) = match &options.calibration {
        None => (None, trace),
        Some(o) => {
            control.checkpoint(Stage::Preprocessing, 0.0)?;
            let (c, scaled) = calibrate::calibrate_trace(trace, o, control.interrupt())?;
            rescaled = scaled;
            (Some(c), rescaled.as_ref().unwrap_or(trace))
        }
    };

    control.checkpoint(Stage::Preprocessing, 0.0)?;
    let (preprocessing, mut series) =
        preprocess(&trace.samples, &options.preprocessing, control.interrupt())?;
    timings.preprocessing_s = started.elapsed().as_secs_f64();

    // Steps 2-6. The filter overwrites the working copy with the compensated trace, so the
    // "before" curve must come from something else or first. Undifferenced, the raw samples
    // serve (the Allan deviation ignores a constant offset), and that curve runs on its own
    // thread from the start of identification: identification keeps both cores busy only
    // part of the time (its collecting thread, the tail of the last candidate, the
    // single-threaded filter after it), and the curve fills those gaps. Differenced, the
    // curve is computed from the working copy before the filter. Either way at most one
    // phase store (8 bytes per sample) is alive next to the trace and the working copy.
    // The "before" curve leaves its phase store's memory to the "after" one (a fresh 80 MB
    // store costs page faults and kernel zeroing on the critical path).
    let curve_in = |x: &[f64], buffers: &mut allan::AllanBuffers| {
        allan::overlapping_adev_reusing(
            x,
            trace.rate_hz,
            DataKind::Frequency,
            &options.allan,
            buffers,
            control.interrupt(),
        )
    };
    // The rest of the family, each with its own phase store next to ADEV's.
    let extra: Vec<allan::Deviation> = options
        .allan
        .deviations
        .iter()
        .copied()
        .filter(|&d| d != allan::Deviation::Adev)
        .collect();
    let family_of = |x: &[f64]| {
        if extra.is_empty() {
            return Ok(Vec::new());
        }
        allan::allan_family_interruptible(
            x,
            trace.rate_hz,
            DataKind::Frequency,
            &options.allan,
            &extra,
            control.interrupt(),
        )
    };
    // The drift model's smoother holds two values per sample while the "before" curve's
    // phase store would wait for reuse; that method frees the store instead.
    let reuse_store = options.compensation.method == CompensationMethod::Kalman;
    let before_curve = |x: &[f64]| {
        let mut buffers = allan::AllanBuffers::default();
        let curve = curve_in(x, &mut buffers)?;
        let family = family_of(x)?;
        if !reuse_store {
            buffers = allan::AllanBuffers::default();
        }
        Ok::<_, AnalysisError>((curve, buffers, family))
    };
    let (identification, compensation, before, after, family) = std::thread::scope(|scope| {
        let before_worker =
            (!preprocessing.differenced).then(|| scope.spawn(|| before_curve(&trace.samples)));

        let stage_start = Instant::now();
        control.checkpoint(Stage::Identification, 0.0)?;
        let identification = identify(&series, trace.rate_hz, &options.identification, control)?;
        timings.identification_s = stage_start.elapsed().as_secs_f64();

        control.checkpoint(Stage::Compensation, 0.0)?;
        let before = match before_worker {
            Some(worker) => BeforeCurve::Running(worker),
            None => BeforeCurve::Done(before_curve(&series)?),
        };
        let stage_start = Instant::now();
        let compensation = match options.compensation.method {
            CompensationMethod::Kalman => (
                Some(compensate(
                    &mut series,
                    &identification,
                    &options.compensation,
                    control,
                )?),
                None,
            ),
            CompensationMethod::Drift => (
                None,
                Some(compensate_drift(
                    &mut series,
                    &identification,
                    &options.compensation,
                    trace.rate_hz,
                    control.interrupt(),
                )?),
            ),
        };
        timings.compensation_s = stage_start.elapsed().as_secs_f64();

        let stage_start = Instant::now();
        let (before, mut buffers, family_before) = match before {
            // The worker runs only the Allan code; a panic there is a bug, so re-raise it.
            BeforeCurve::Running(worker) => worker
                .join()
                .unwrap_or_else(|p| std::panic::resume_unwind(p))?,
            BeforeCurve::Done(done) => done,
        };
        control.checkpoint(Stage::Allan, 0.5)?;
        let (after, family_after) = std::thread::scope(|scope| {
            let family = (!extra.is_empty()).then(|| scope.spawn(|| family_of(&series)));
            let after = curve_in(&series, &mut buffers);
            let family_after = match family {
                // The worker runs only the Allan code; a panic there is a bug, re-raise it.
                Some(worker) => worker
                    .join()
                    .unwrap_or_else(|p| std::panic::resume_unwind(p)),
                None => Ok(Vec::new()),
            };
            (after, family_after)
        });
        let (after, family_after) = (after?, family_after?);
        timings.allan_s = stage_start.elapsed().as_secs_f64();
        let family = family_before
            .into_iter()
            .zip(family_after)
            .map(|(b, a)| FamilyCurves {
                deviation: b.deviation,
                before: b.curve,
                after: a.curve,
            })
            .collect();
        Ok::<_, AnalysisError>((identification, compensation, before, after, family))
    })?;
    let compensated = series;
    let (compensation, drift) = compensation;

    let allan = allan_report(before, after, family);
    let mut calibration = calibration;
    if let (Some(c), Some(o)) = (calibration.as_mut(), &options.calibration) {
        let octave_before = (!preprocessing.differenced && options.allan.taus == TauSpec::Octave)
            .then_some(&allan.before);
        calibrate::add_allan_fit(
            c,
            octave_before,
            trace,
            o,
            &options.allan,
            control.interrupt(),
        )?;
    }
    timings.total_s = started.elapsed().as_secs_f64();
    control.checkpoint(Stage::Allan, 1.0)?;

    let report = Report {
        software_version: env!("CARGO_PKG_VERSION").to_string(),
        conventions: Conventions::default(),
        options: options.clone(),
        trace: TraceSummary {
            samples: trace.samples.len(),
            rate_hz: trace.rate_hz,
            duration_s: trace.duration_s(),
            recorded_unit: trace.unit,
            scale_nm_per_v: trace.scale_nm_per_v,
            source: trace.source.clone(),
        },
        preprocessing,
        identification,
        compensation,
        drift,
        allan,
        calibration,
        timings,
        channels: Vec::new(),
    };
    Ok(Output {
        report,
        compensated,
    })
}

/// The "before" Allan curve and the memory it leaves for the "after" one.
type BeforeResult = Result<BeforeCurves, AnalysisError>;

/// The "before" ADEV curve, the memory it leaves, and the rest of the family before.
type BeforeCurves = (AllanCurve, allan::AllanBuffers, Vec<allan::DeviationCurve>);

/// The "before" Allan curve: still being computed on a worker thread, or already done.
enum BeforeCurve<'scope> {
    Running(std::thread::ScopedJoinHandle<'scope, BeforeResult>),
    Done(BeforeCurves),
}

/// Step 1: moments, normality and runs tests on the raw samples; returns the series to model
/// (differenced if asked and needed, always demeaned).
fn preprocess(
    raw: &[f64],
    options: &PreprocessingOptions,
    interrupt: Interrupt,
) -> Result<(Preprocessing, Vec<f64>), AnalysisError> {
    // The runs tests look at the demeaned series, so that the mean-square statistic follows
    // the variance of the fluctuation rather than the square of a constant offset. The
    // moments, the mean, the demeaned working copy and both runs tests come from one fused
    // two-pass, two-thread step (the same numbers as the separate calls).
    let stationarity::Prepared {
        moments,
        mean_removed_nm,
        demeaned,
        runs_mean,
        runs_mean_square,
    } = stationarity::prepare(raw, options.segments, options.runs_alpha, interrupt)?;
    let normality = moments::normality(&moments, options.normality_alpha)?;
    let stationary = runs_mean.stationary && runs_mean_square.stationary;

    let mut steps = vec![
        format!(
            "moments: mean {:.6} nm, variance {:.6} nm^2, skewness {:.4}, kurtosis {:.4}",
            moments.mean_nm, moments.variance_population_nm2, moments.skewness, moments.kurtosis
        ),
        format!(
            "normality: {} ({})",
            if normality.normal {
                "accepted"
            } else {
                "rejected"
            },
            normality.rule
        ),
        runs_step("segment means", &runs_mean),
        runs_step("segment mean squares", &runs_mean_square),
    ];

    let differenced = !stationary && options.difference_if_nonstationary;
    let (series, mean_removed_nm) = if differenced {
        steps.push("differenced: x(k) - x(k-1), because a runs test rejected stationarity".into());
        let mut series = stationarity::difference(raw);
        let mean = stationarity::remove_mean(&mut series);
        (series, mean)
    } else {
        if !stationary {
            steps.push(
                "not differenced although a runs test rejected stationarity \
                 (preprocessing.difference_if_nonstationary is false)"
                    .into(),
            );
        }
        (demeaned, mean_removed_nm)
    };
    steps.push(format!("mean removed: {mean_removed_nm:.6} nm"));

    let preprocessing = Preprocessing {
        moments,
        normality,
        runs_mean,
        runs_mean_square,
        stationary,
        differenced,
        mean_removed_nm,
        steps,
    };
    Ok((preprocessing, series))
}

fn runs_step(what: &str, test: &RunsTest) -> String {
    format!(
        "runs test on {} {what}: {} runs, accepted range {} < r <= {} at {}: {}",
        test.segments,
        test.runs,
        test.accept_lower,
        test.accept_upper,
        test.alpha,
        if test.stationary {
            "stationary"
        } else {
            "non-stationary"
        }
    )
}

/// Steps 2-4: correlogram and every candidate.
fn identify(
    series: &[f64],
    rate_hz: f64,
    options: &SelectionOptions,
    control: &Control,
) -> Result<Identification, AnalysisError> {
    let mut on_candidate = |done: usize, total: usize| {
        control.checkpoint(Stage::Identification, done as f64 / total.max(1) as f64)
    };
    selection::identify_interruptible(
        series,
        rate_hz,
        options,
        &mut on_candidate,
        control.interrupt(),
    )
}

/// The model the filter runs on: the given one, or the selected candidate.
fn chosen_model(
    selection: &Identification,
    options: &CompensationOptions,
) -> Result<(ArmaModel, &'static str), AnalysisError> {
    if let Some(model) = &options.model {
        return Ok((model.clone(), "given"));
    }
    let selected = selection
        .candidates
        .iter()
        .find(|c| c.name == selection.selected && c.error.is_none())
        .ok_or_else(|| AnalysisError::UnusableModel {
            model: selection.selected.clone(),
            reason: "no candidate model could be fitted".into(),
        })?;
    let model = ArmaModel {
        phi: selected.phi.clone(),
        theta: selected.theta.clone(),
        sigma2: selected.sigma2_nm2,
    };
    Ok((model, "selected"))
}

/// Samples per filter call in [`compensate`]: the input copy and the three spreads of a block
/// stay in L1.
const FILTER_BLOCK: usize = 4096;

/// Blocks between two cancellation checks in [`compensate`]: the interrupt stride.
const BLOCKS_PER_CHECK: usize = POLL_STRIDE / FILTER_BLOCK;

/// Step 5: the Kalman filter on the demeaned series, in place: `series` becomes the
/// compensated trace. The variances of the input, the estimate and the residual are
/// accumulated block by block as the filter goes (exact two-pass spreads per block, merged
/// by Chan's formula), so the stage is one pass over the samples with no other buffer.
fn compensate(
    series: &mut [f64],
    selection: &Identification,
    options: &CompensationOptions,
    control: &Control,
) -> Result<Compensation, AnalysisError> {
    if !(options.q_scale.is_finite() && options.q_scale > 0.0) {
        return Err(AnalysisError::InvalidOption {
            name: "compensation.q_scale",
            reason: format!("must be finite and > 0, got {}", options.q_scale),
        });
    }
    let (model, model_source) = chosen_model(selection, options)?;
    let measurement_variance = options.measurement_noise.resolve(series, &model)?;
    let state_space = match options.form {
        Form::Harvey => StateSpace::harvey(&model, measurement_variance)?,
        Form::Paper => StateSpace::paper(&model, options.q_scale, measurement_variance)?,
    };
    let mut kf = kalman::KalmanFilter::new(&state_space, &options.kalman)?;
    let mut input = [0.0_f64; FILTER_BLOCK];
    let mut difference = [0.0_f64; FILTER_BLOCK];
    let (mut before, mut estimate, mut residual) =
        (Spread::default(), Spread::default(), Spread::default());
    let total = series.len();
    for (b, block) in series.chunks_mut(FILTER_BLOCK).enumerate() {
        if b % BLOCKS_PER_CHECK == 0 {
            control.checkpoint(
                Stage::Compensation,
                (b * FILTER_BLOCK) as f64 / total as f64,
            )?;
        }
        let y = &mut input[..block.len()];
        y.copy_from_slice(block);
        kf.process(y, block)?;
        let d = &mut difference[..block.len()];
        for ((d, &a), &e) in d.iter_mut().zip(y.iter()).zip(block.iter()) {
            *d = a - e;
        }
        before.merge(Spread::of(y));
        estimate.merge(Spread::of(block));
        residual.merge(Spread::of(d));
        if options.output == CompensatedOutput::Residual {
            block.copy_from_slice(d);
        }
    }
    if let Some(k) = kf.degenerate_at() {
        return Err(AnalysisError::UnusableModel {
            model: format!("{:?} state space", state_space.form),
            reason: format!("innovation variance is not positive at sample {k}"),
        });
    }
    let variance_before = before.variance();
    let variance_estimate = estimate.variance();
    let variance_residual = residual.variance();
    let variance_after = match options.output {
        CompensatedOutput::Estimate => variance_estimate,
        CompensatedOutput::Residual => variance_residual,
    };
    Ok(Compensation {
        form: options.form,
        model,
        model_source: model_source.into(),
        measurement_noise: options.measurement_noise,
        measurement_variance_nm2: measurement_variance,
        q_scale: options.q_scale,
        output: options.output,
        variance_before_nm2: variance_before,
        variance_after_nm2: variance_after,
        variance_estimate_nm2: variance_estimate,
        variance_residual_nm2: variance_residual,
        reduction_ratio: variance_before / variance_after,
        loglik: kf.loglik(),
        converged_at: kf.converged_at(),
        steady_state_gain: kf.gain().to_vec(),
        state_space,
    })
}

/// Step 5 with the drift model: fit, smooth, and subtract the smoothed drift from the
/// demeaned series in place. The bead's AR order is `drift_ar_order` (default 1); the
/// identified model starts its AR part when its AR order is the same.
fn compensate_drift(
    series: &mut [f64],
    selection: &Identification,
    options: &CompensationOptions,
    rate_hz: f64,
    interrupt: Interrupt,
) -> Result<DriftReport, AnalysisError> {
    let ar_order = options.drift_ar_order.unwrap_or(1);
    let start_model = chosen_model(selection, options)
        .ok()
        .map(|(m, _)| m)
        .filter(|m| m.p() == ar_order);
    let fit_options = drift::FitOptions {
        drift: options.drift_model,
        ar_order,
        start_model,
        ..drift::FitOptions::default()
    };
    let fitted = drift::fit(series, &fit_options, interrupt)?;
    let spec = drift::Spec {
        drift: fitted.drift,
        ar_order: fitted.ar_order,
    };
    let ss = drift::StructuralStateSpace::new(&spec, &fitted.params)?;
    let smoothed = drift::smooth(&ss, series, false, interrupt)?;
    let mut before = Spread::default();
    for block in series.chunks(FILTER_BLOCK) {
        before.merge(Spread::of(block));
    }
    for (y, d) in series.iter_mut().zip(&smoothed.drift) {
        *y -= d;
    }
    drift::summarise(before.variance(), series, fitted, &smoothed, rate_hz)
}

/// Count, mean and sum of squared deviations of a set of values; blocks merge exactly in
/// real arithmetic (Chan, Golub & LeVeque 1979), so block-wise accumulation is as accurate
/// as a two-pass variance over the whole series.
#[derive(Debug, Clone, Copy, Default)]
struct Spread {
    n: f64,
    mean: f64,
    m2: f64,
}

impl Spread {
    /// Two passes over one L1-resident block, each with independent lane accumulators (a
    /// single running sum would make every add wait for the previous one).
    fn of(values: &[f64]) -> Spread {
        if values.is_empty() {
            return Spread::default();
        }
        let n = values.len() as f64;
        let mean = moments::lane_sum(values) / n;
        const LANES: usize = 8;
        let mut lanes = [0.0_f64; LANES];
        let mut chunks = values.chunks_exact(LANES);
        for c in &mut chunks {
            for (acc, &v) in lanes.iter_mut().zip(c) {
                *acc += (v - mean) * (v - mean);
            }
        }
        let tail: f64 = chunks
            .remainder()
            .iter()
            .map(|v| (v - mean) * (v - mean))
            .sum();
        let m2 = lanes.iter().sum::<f64>() + tail;
        Spread { n, mean, m2 }
    }

    fn merge(&mut self, other: Spread) {
        if other.n == 0.0 {
            return;
        }
        let n = self.n + other.n;
        let delta = other.mean - self.mean;
        self.mean += delta * (other.n / n);
        self.m2 += other.m2 + delta * delta * (self.n * other.n / n);
        self.n = n;
    }

    /// Population variance (NaN when empty).
    fn variance(&self) -> f64 {
        self.m2 / self.n
    }
}

/// Step 6: the report of the two curves.
fn allan_report(before: AllanCurve, after: AllanCurve, family: Vec<FamilyCurves>) -> AllanReport {
    let extreme = |curve: &AllanCurve| {
        curve.minimum().map(|p| AllanExtreme {
            tau_s: p.tau_s,
            deviation_nm: p.deviation,
        })
    };
    AllanReport {
        minimum_before: extreme(&before),
        minimum_after: extreme(&after),
        at_1s_before_nm: before.at_tau(1.0),
        at_1s_after_nm: after.at_tau(1.0),
        before,
        after,
        family,
    }
}
