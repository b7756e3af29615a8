//! The messages of the live-correction protocol (`/v1/stream`), as serde types.
//!
//! Text frames carry one JSON object with a `"type"`: the client sends `start` (once, first)
//! and `stop`; the server sends `ready`, `stats`, `error` and `summary`. Samples travel in
//! binary frames of little-endian `f32` or `f64` values; for each binary frame in, the server
//! sends exactly one binary frame out, same length, same order (see `docs/stream.md` for the
//! whole exchange, including how the replies to `auto` warm-up frames are delayed until
//! `ready`). Field names carry their units (`rate_hz`, `variance_in_nm2`, `tau_s`).
//!
//! [`StartMessage::validate`] checks a `start` against the documented limits before anything
//! is allocated for the stream: the rate in 1e-3..=1e9 Hz, `allan_max_m` a power of two up to
//! [`MAX_ALLAN_M`] (the running Allan deviation holds `32 (2 m + 4096)` bytes), `warmup_samples`
//! within [`StartLimits`] (at most [`MAX_WARMUP_SAMPLES`]),
//! an offset within the readers' sample magnitude, a `from_job` id of at most
//! [`MAX_JOB_ID_CHARS`] characters, `channels` in 1..=[`MAX_CHANNELS`], the drift method's
//! rules (its model from a job or the warm-up, an AR order in 1..=4, a warm-up long enough
//! for its fit, no Kalman-only output settings), and the filter settings and an explicit
//! model within the batch pipeline's limits (`pipeline::CompensationOptions::validate`). O(1)
//! apart from the model's coefficients.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::StreamError;
use super::warmup::MAX_WARMUP_SAMPLES;
use crate::analysis::ArmaModel;
use crate::analysis::drift::{self, DriftKind, Fit, Params, Spec};
use crate::analysis::kalman::KalmanOptions;
use crate::analysis::pipeline::{
    self, CompensatedOutput, CompensationMethod, CompensationOptions, OptionError,
};
use crate::analysis::state_space::{Form, MeasurementNoise};
use crate::trace::{DEFAULT_MIN_SAMPLES, MAX_ABS_SAMPLE_NM, MAX_RATE_HZ, MIN_RATE_HZ, Unit};

/// How samples are encoded in binary frames (both directions).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SampleFormat {
    /// 4-byte IEEE 754 little-endian.
    F32le,
    /// 8-byte IEEE 754 little-endian.
    F64le,
}

impl SampleFormat {
    /// Bytes per sample.
    pub fn sample_bytes(self) -> usize {
        match self {
            SampleFormat::F32le => 4,
            SampleFormat::F64le => 8,
        }
    }

    /// The name used on the wire (`f32le`, `f64le`).
    pub fn as_str(self) -> &'static str {
        match self {
            SampleFormat::F32le => "f32le",
            SampleFormat::F64le => "f64le",
        }
    }
}

/// Where the stream's ARMA model comes from.
///
/// On the wire: `"auto"`, `{"from_job": "<id>"}`, or an explicit model
/// `{"phi": [..], "theta": [..], "sigma2": ..}` ("+" MA sign, sigma2 in nm^2).
#[derive(Debug, Clone, PartialEq, Default)]
pub enum ModelSpec {
    /// Identify the model on the first `warmup_samples` with the batch pipeline's engine.
    #[default]
    Auto,
    /// The model selected by a finished analysis job.
    FromJob(String),
    /// A model given by the client.
    Explicit(ArmaModel),
}

/// An explicit model as the client writes it (unknown fields rejected).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ExplicitModel {
    phi: Vec<f64>,
    #[serde(default)]
    theta: Vec<f64>,
    sigma2: f64,
}

/// A `from_job` object (unknown fields rejected).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FromJob {
    from_job: String,
}

const MODEL_FORMS: &str =
    r#""auto", {"from_job": "<job id>"} or {"phi": [..], "theta": [..], "sigma2": <nm^2>}"#;

impl<'de> Deserialize<'de> for ModelSpec {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let v = serde_json::Value::deserialize(d)?;
        match &v {
            serde_json::Value::String(s) if s == "auto" => Ok(ModelSpec::Auto),
            serde_json::Value::Object(map) if map.contains_key("from_job") => {
                let f: FromJob = serde_json::from_value(v.clone())
                    .map_err(|e| D::Error::custom(format!("model: {e}")))?;
                Ok(ModelSpec::FromJob(f.from_job))
            }
            serde_json::Value::Object(_) => {
                let m: ExplicitModel = serde_json::from_value(v.clone())
                    .map_err(|e| D::Error::custom(format!("model: {e}; expected {MODEL_FORMS}")))?;
                Ok(ModelSpec::Explicit(ArmaModel {
                    phi: m.phi,
                    theta: m.theta,
                    sigma2: m.sigma2,
                }))
            }
            _ => Err(D::Error::custom(format!(
                "model must be {MODEL_FORMS}, got {v}"
            ))),
        }
    }
}

impl Serialize for ModelSpec {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            ModelSpec::Auto => s.serialize_str("auto"),
            ModelSpec::FromJob(id) => {
                use serde::ser::SerializeMap;
                let mut m = s.serialize_map(Some(1))?;
                m.serialize_entry("from_job", id)?;
                m.end()
            }
            ModelSpec::Explicit(model) => model.serialize(s),
        }
    }
}

/// The filter settings of a stream: the compensation options of the batch pipeline
/// ([`CompensationOptions`], same names, same defaults; see
/// [`KalmanSettings::compensation_options`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KalmanSettings {
    /// `"kalman"` (default: the Kalman filter of an ARMA model) or `"drift"` (the structural
    /// drift model: the output is the samples minus their filtered drift; the model from a
    /// drift-method job or fitted on the `auto` warm-up).
    #[serde(skip_serializing_if = "is_kalman")]
    pub method: CompensationMethod,
    /// `"drift"` with `auto`: the drift component, `"level"` (default) or `"trend"`.
    #[serde(skip_serializing_if = "is_level")]
    pub drift_model: DriftKind,
    /// `"drift"` with `auto`: the bead's AR order, 1..=4 (default 1).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub drift_ar_order: Option<usize>,
    /// State-space form: `"paper"` (default, Wang et al. 2014 as written) or `"harvey"`.
    pub form: Form,
    /// Paper form: Q = q_scale sigma_a^2 I (default 10, the paper's).
    pub q_scale: f64,
    /// Measurement variance R: `"sigma_a2"` (default, the paper's reading),
    /// `{"value": <nm^2>}`, or `"estimated"` (only with `"model": "auto"`: estimated on the
    /// warm-up samples).
    pub measurement_noise: MeasurementNoise,
    /// Relative gain change below which the steady-state gain is used (default 1e-14).
    pub convergence_tolerance: f64,
    /// Switch to the steady-state gain once converged (default true).
    pub steady_state: bool,
    /// What the output frames carry: `"estimate"` (default, the filtered estimate, the
    /// paper's filter output) or `"residual"` (the measurement minus the estimate).
    pub output: CompensatedOutput,
}

impl Default for KalmanSettings {
    fn default() -> Self {
        let k = KalmanOptions::default();
        KalmanSettings {
            method: CompensationMethod::Kalman,
            drift_model: DriftKind::Level,
            drift_ar_order: None,
            form: Form::Paper,
            q_scale: 10.0,
            measurement_noise: MeasurementNoise::SigmaA2,
            convergence_tolerance: k.convergence_tolerance,
            steady_state: k.steady_state,
            output: CompensatedOutput::Estimate,
        }
    }
}

impl KalmanSettings {
    /// The filter options part.
    pub fn kalman_options(&self) -> KalmanOptions {
        KalmanOptions {
            convergence_tolerance: self.convergence_tolerance,
            steady_state: self.steady_state,
        }
    }

    /// The batch pipeline's compensation options with these settings (the model is the
    /// selected one).
    pub fn compensation_options(&self) -> CompensationOptions {
        CompensationOptions {
            method: self.method,
            drift_model: self.drift_model,
            drift_ar_order: self.drift_ar_order,
            form: self.form,
            q_scale: self.q_scale,
            measurement_noise: self.measurement_noise,
            model: None,
            output: self.output,
            kalman: self.kalman_options(),
        }
    }

    /// The batch pipeline's options that the `"auto"` warm-up runs: the pipeline's defaults
    /// (preprocessing, identification, Allan) with these compensation settings.
    pub fn pipeline_options(&self) -> pipeline::Options {
        pipeline::Options {
            compensation: self.compensation_options(),
            ..pipeline::Options::default()
        }
    }
}

fn is_kalman(m: &CompensationMethod) -> bool {
    *m == CompensationMethod::Kalman
}

fn is_level(k: &DriftKind) -> bool {
    *k == DriftKind::Level
}

/// Most interleaved channels of one stream (`"channels"`).
pub const MAX_CHANNELS: usize = 8;

/// Default `warmup_samples` for `"model": "auto"`: 100,000 (1 s at 100 kHz).
pub const DEFAULT_WARMUP_SAMPLES: usize = 100_000;

/// Largest `allan_max_m` of a stream: 2^18 (16.9 MB of running-Allan rings per stream; a
/// largest tau of 2.6 s at 100 kHz).
pub const MAX_ALLAN_M: usize = 1 << 18;

/// Longest `from_job` id accepted, in characters (a job id is a 36-character UUID).
pub const MAX_JOB_ID_CHARS: usize = 64;

/// The limits a server puts on `start` messages, within the protocol's own maxima.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StartLimits {
    /// Largest `allan_max_m` (capped at [`MAX_ALLAN_M`]).
    pub max_allan_m: usize,
    /// Smallest `warmup_samples` (at least [`DEFAULT_MIN_SAMPLES`], what the pipeline's
    /// default identification needs).
    pub min_warmup_samples: usize,
    /// Largest `warmup_samples` (capped at [`MAX_WARMUP_SAMPLES`]).
    pub max_warmup_samples: usize,
}

impl Default for StartLimits {
    /// `allan_max_m` up to 2^18, `warmup_samples` from 1,000 to 1,000,000.
    fn default() -> Self {
        StartLimits {
            max_allan_m: MAX_ALLAN_M,
            min_warmup_samples: 1_000,
            max_warmup_samples: MAX_WARMUP_SAMPLES,
        }
    }
}

/// The start message's name for a compensation option of the pipeline.
fn start_field(path: &'static str) -> &'static str {
    match path {
        "compensation.q_scale" => "kalman.q_scale",
        "compensation.measurement_noise" => "kalman.measurement_noise",
        "compensation.kalman.convergence_tolerance" => "kalman.convergence_tolerance",
        other => other.strip_prefix("compensation.").unwrap_or(other),
    }
}

impl From<OptionError> for StreamError {
    fn from(e: OptionError) -> Self {
        StreamError::invalid(
            start_field(e.path),
            format!("got {}, allowed {}", e.found, e.allowed),
        )
    }
}

/// The client's first message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartMessage {
    /// Sampling rate of the instrument, Hz.
    pub rate_hz: f64,
    /// Unit of the samples: `"nm"` (default), `"um"` or `"V"` (then `scale_nm_per_v`).
    #[serde(default)]
    pub unit: Unit,
    /// Calibration for volt samples, nm per V.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale_nm_per_v: Option<f64>,
    /// Encoding of the binary frames, both directions.
    pub sample_format: SampleFormat,
    /// The model (default `"auto"`).
    #[serde(default)]
    pub model: ModelSpec,
    /// With `"auto"`: how many samples identify the model (default 100,000).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warmup_samples: Option<usize>,
    /// Filter settings (defaults: the paper's).
    #[serde(default)]
    pub kalman: KalmanSettings,
    /// Level subtracted (in nm) before the zero-mean model filters the samples. Default: the
    /// warm-up mean with `"auto"` (as the batch pipeline removes the mean before
    /// identification), otherwise 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offset_nm: Option<f64>,
    /// Add the offset back to the output (default false: the output is the compensated
    /// deviation from the offset, like the batch pipeline's compensated trace).
    #[serde(default)]
    pub restore_offset: bool,
    /// Largest averaging factor of the running Allan deviation, a power of two (default
    /// 131072; at most 262144, [`MAX_ALLAN_M`]). Memory is 32 (2 m + 4096) bytes per stream.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub allan_max_m: Option<usize>,
    /// Number of interleaved channels, 1..=[`MAX_CHANNELS`] (absent: one). Frames carry
    /// sample groups `x0 y0 x1 y1 ..`, a whole number of groups each; every channel has its
    /// own filter state, and the reply is interleaved the same way. `warmup_samples` counts
    /// samples per channel.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub channels: Option<usize>,
}

impl StartMessage {
    /// Number of interleaved channels (1 when `channels` is absent).
    pub fn channel_count(&self) -> usize {
        self.channels.unwrap_or(1)
    }

    /// Checks the message against `limits` and the protocol's documented maxima (see the
    /// module doc); the error names the field.
    pub fn validate(&self, limits: &StartLimits) -> Result<(), StreamError> {
        if !(MIN_RATE_HZ..=MAX_RATE_HZ).contains(&self.rate_hz) {
            return Err(StreamError::invalid(
                "rate_hz",
                format!("got {}, allowed 1e-3..=1e9 Hz", self.rate_hz),
            ));
        }
        if let Some(s) = self.scale_nm_per_v
            && !(s.is_finite() && s > 0.0)
        {
            return Err(StreamError::invalid(
                "scale_nm_per_v",
                format!("got {s}, allowed a finite number > 0"),
            ));
        }
        let most_m = limits.max_allan_m.min(MAX_ALLAN_M);
        if let Some(m) = self.allan_max_m
            && !(m.is_power_of_two() && m <= most_m)
        {
            return Err(StreamError::invalid(
                "allan_max_m",
                format!("got {m}, allowed a power of two <= {most_m}"),
            ));
        }
        if let Some(o) = self.offset_nm
            && !(o.is_finite() && o.abs() <= MAX_ABS_SAMPLE_NM)
        {
            return Err(StreamError::invalid(
                "offset_nm",
                format!("got {o}, allowed a finite number within +-{MAX_ABS_SAMPLE_NM:e} nm"),
            ));
        }
        if self.restore_offset && self.kalman.output == CompensatedOutput::Residual {
            return Err(StreamError::invalid(
                "restore_offset",
                "applies to the estimate output only; a residual carries no offset",
            ));
        }
        if let Some(n) = self.channels
            && !(1..=MAX_CHANNELS).contains(&n)
        {
            return Err(StreamError::invalid(
                "channels",
                format!("got {n}, allowed 1..={MAX_CHANNELS}"),
            ));
        }
        self.validate_drift()?;
        let mut compensation = self.kalman.compensation_options();
        match &self.model {
            ModelSpec::Auto => {
                let least = limits.min_warmup_samples.max(DEFAULT_MIN_SAMPLES);
                let most = limits.max_warmup_samples.min(MAX_WARMUP_SAMPLES);
                let n = self.warmup_samples.unwrap_or(DEFAULT_WARMUP_SAMPLES);
                if !(least..=most).contains(&n) {
                    return Err(StreamError::invalid(
                        "warmup_samples",
                        format!("got {n}, allowed {least}..={most}"),
                    ));
                }
                if self.kalman.method == CompensationMethod::Drift {
                    let needed = drift::fit::min_samples(&Spec {
                        drift: self.kalman.drift_model,
                        ar_order: self.kalman.drift_ar_order.unwrap_or(1),
                    });
                    if n < needed {
                        return Err(StreamError::invalid(
                            "warmup_samples",
                            format!("got {n}, the drift model's fit needs at least {needed}"),
                        ));
                    }
                }
            }
            other => {
                if self.warmup_samples.is_some() {
                    return Err(StreamError::invalid(
                        "warmup_samples",
                        "applies only to \"model\": \"auto\"",
                    ));
                }
                if self.kalman.measurement_noise == MeasurementNoise::Estimated {
                    return Err(StreamError::invalid(
                        "kalman.measurement_noise",
                        "\"estimated\" needs the warm-up samples: use \"model\": \"auto\" \
                         or give {\"value\": <nm^2>}",
                    ));
                }
                match other {
                    ModelSpec::Explicit(m) => compensation.model = Some(m.clone()),
                    ModelSpec::FromJob(id) => {
                        let chars = id.chars().count();
                        if chars == 0 || chars > MAX_JOB_ID_CHARS {
                            return Err(StreamError::invalid(
                                "model.from_job",
                                format!(
                                    "got an id of {chars} characters, allowed 1..={MAX_JOB_ID_CHARS}"
                                ),
                            ));
                        }
                    }
                    ModelSpec::Auto => {}
                }
            }
        }
        compensation.validate()?;
        Ok(())
    }

    /// The drift method's own rules: its model from a job or the warm-up, its output the
    /// samples minus the drift, an AR order in 1..=4. (A warm-up cut short by `stop` below
    /// the fit's minimum fails at the fit, with `identification_failed`.)
    fn validate_drift(&self) -> Result<(), StreamError> {
        let k = &self.kalman;
        if k.method != CompensationMethod::Drift {
            if k.drift_ar_order.is_some() || k.drift_model != DriftKind::Level {
                return Err(StreamError::invalid(
                    "kalman.drift_model",
                    "drift_model and drift_ar_order apply to \"method\": \"drift\" only",
                ));
            }
            return Ok(());
        }
        if k.output != CompensatedOutput::Estimate || self.restore_offset {
            return Err(StreamError::invalid(
                "kalman.method",
                "\"drift\" outputs the samples minus the filtered drift; restore_offset and \
                 output \"residual\" apply to \"kalman\" only",
            ));
        }
        let ar_order = k.drift_ar_order.unwrap_or(1);
        if !(1..=drift::MAX_AR_ORDER).contains(&ar_order) {
            return Err(StreamError::invalid(
                "kalman.drift_ar_order",
                format!("got {ar_order}, allowed 1..={}", drift::MAX_AR_ORDER),
            ));
        }
        match &self.model {
            ModelSpec::Explicit(_) => Err(StreamError::invalid(
                "model",
                "\"method\": \"drift\" takes its model from a drift-method job \
                 ({\"from_job\": <id>}) or fits it on the warm-up (\"auto\"), not from ARMA \
                 coefficients",
            )),
            ModelSpec::FromJob(_)
                if k.drift_ar_order.is_some() || k.drift_model != DriftKind::Level =>
            {
                Err(StreamError::invalid(
                    "kalman.drift_model",
                    "drift_model and drift_ar_order apply to the auto warm-up; a job's drift \
                     model has its own",
                ))
            }
            ModelSpec::Auto | ModelSpec::FromJob(_) => Ok(()),
        }
    }
}

/// A message from the client.
// Parsed once or twice per stream; boxing `start` would only change its users' types.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ClientMessage {
    /// Opens the stream; must come first and only once.
    Start(StartMessage),
    /// Ends the stream: the server answers with `summary` and closes (code 1000).
    Stop,
}

/// Where the running model came from, in `ready`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelSource {
    /// Identified on the warm-up samples.
    Auto,
    /// Taken from a finished job.
    FromJob,
    /// Given in `start`.
    Explicit,
}

/// One candidate of the warm-up identification, in `ready`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CandidateSummary {
    /// e.g. `ARMA(2,1)`.
    pub name: String,
    /// AIC of the candidate on the warm-up samples (null when not fitted).
    pub aic: Option<f64>,
}

/// Sent once the filter runs: immediately after `start` for a given model, after the warm-up
/// for `"auto"` (and then before the replies to the warm-up frames).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReadyMessage {
    /// The model the filter runs.
    pub model: ArmaModel,
    /// Its short name, e.g. `ARMA(2,1)`.
    pub model_name: String,
    /// Where it came from.
    pub model_source: ModelSource,
    /// The job it came from (`from_job`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub job_id: Option<String>,
    /// State-space form that runs.
    pub form: Form,
    /// Paper form's Q scale.
    pub q_scale: f64,
    /// Measurement variance R that runs, nm^2.
    pub measurement_variance_nm2: f64,
    /// Level subtracted before filtering, nm.
    pub offset_nm: f64,
    /// Whether the offset is added back to the output.
    pub restore_offset: bool,
    /// What the output frames carry (`estimate` or `residual`).
    #[serde(default)]
    pub output: CompensatedOutput,
    /// `auto`: whether both runs tests of the pipeline's preprocessing found the warm-up
    /// samples stationary (the stream, like the pipeline by default, does not difference).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warmup_stationary: Option<bool>,
    /// Samples used to identify the model (0 unless `auto`).
    pub warmup_samples: usize,
    /// Frames whose replies follow this message (the held warm-up frames; 0 unless `auto`).
    pub warmup_frames: usize,
    /// The candidates compared on the warm-up samples (empty unless `auto`).
    #[serde(default)]
    pub candidates: Vec<CandidateSummary>,
    /// `"drift"` when the structural drift model runs (absent for `"kalman"`).
    #[serde(default, skip_serializing_if = "is_kalman")]
    pub method: CompensationMethod,
    /// `"drift"`: the structural model that runs (of channel 0 with several channels); then
    /// `model` is its bead's AR(p) and `measurement_variance_nm2` its irregular variance.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drift: Option<DriftModelInfo>,
    /// With `"channels"` in `start`: every channel's model, in channel order (the fields
    /// above are channel 0's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub channels: Option<Vec<ChannelModel>>,
}

/// The structural drift model a `"method": "drift"` stream runs, in `ready` and `summary`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriftModelInfo {
    /// `"level"` or `"trend"`.
    pub drift_model: DriftKind,
    /// The bead's AR order.
    pub ar_order: usize,
    /// The parameters (statsmodels' `UnobservedComponents` names and order; variances per
    /// sample, nm^2).
    pub params: Params,
    /// The drift's diffusion coefficient, nm^2/s (`sigma2_level * rate_hz`).
    pub diffusion_nm2_per_s: f64,
    /// The fit's maximised log-likelihood (exact diffuse).
    pub loglik: f64,
    /// p-value of the fit's likelihood-ratio test against the drift-free model.
    pub drift_free_p_value: f64,
}

impl DriftModelInfo {
    /// The model of a finished fit, for a stream at `rate_hz`.
    pub fn from_fit(fit: &Fit, rate_hz: f64) -> DriftModelInfo {
        DriftModelInfo {
            drift_model: fit.drift,
            ar_order: fit.ar_order,
            params: fit.params.clone(),
            diffusion_nm2_per_s: fit.params.sigma2_level * rate_hz,
            loglik: fit.loglik,
            drift_free_p_value: fit.drift_free.p_value,
        }
    }

    /// The model's shape.
    pub fn spec(&self) -> Spec {
        Spec {
            drift: self.drift_model,
            ar_order: self.ar_order,
        }
    }

    /// The bead component as an ARMA model (AR(p), innovation variance `sigma2_ar`).
    pub fn bead_model(&self) -> ArmaModel {
        ArmaModel {
            phi: self.params.ar.clone(),
            theta: Vec::new(),
            sigma2: self.params.sigma2_ar,
        }
    }

    /// A short name, e.g. `level + AR(1)`.
    pub fn name(&self) -> String {
        let kind = match self.drift_model {
            DriftKind::Level => "level",
            DriftKind::Trend => "trend",
        };
        format!("{kind} + AR({})", self.ar_order)
    }
}

/// One channel's model, in `ready` and `summary` of a stream with `"channels"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelModel {
    /// Channel index, 0-based (its position in a sample group).
    pub channel: usize,
    /// The ARMA model (for `"drift"`, the bead's AR(p)).
    pub model: ArmaModel,
    pub model_name: String,
    /// Measurement variance R (for `"drift"`, the irregular variance), nm^2.
    pub measurement_variance_nm2: f64,
    /// Level subtracted before filtering, nm.
    pub offset_nm: f64,
    /// `"drift"`: the structural model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drift: Option<DriftModelInfo>,
    /// `auto` with `"kalman"`: the warm-up's stationarity verdict.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warmup_stationary: Option<bool>,
    /// `auto` with `"kalman"`: the candidates compared on this channel's warm-up samples.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub candidates: Vec<CandidateSummary>,
    /// In `summary`: the first sample of this channel filtered with the steady-state gain.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub converged_at: Option<usize>,
}

/// One channel's running statistics, in `stats` and `summary` of a stream with `"channels"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelStats {
    /// Channel index, 0-based.
    pub channel: usize,
    pub variance_in_nm2: Option<f64>,
    pub variance_out_nm2: Option<f64>,
    pub allan: Vec<AllanPair>,
    /// `"drift"`: the last sample's filtered drift, nm, and its standard deviation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drift_nm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drift_sd_nm: Option<f64>,
}

/// The running Allan deviation at one averaging factor, before and after compensation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AllanPair {
    /// Averaging factor.
    pub m: usize,
    /// Averaging time, s.
    pub tau_s: f64,
    /// Number of terms so far (`N - 2m + 1`).
    pub terms: u64,
    /// Of the input, nm.
    pub deviation_in_nm: f64,
    /// Of the output, nm.
    pub deviation_out_nm: f64,
    /// Equivalent degrees of freedom of both deviations under white noise (Greenhall &
    /// Riley's EDF at alpha = 0, the case of a trapped bead past its corner time: the stream
    /// identifies no noise type); null where it has none.
    #[serde(default)]
    pub edf: Option<f64>,
    /// 68.3 % chi-squared interval of the input's deviation with that EDF, nm.
    #[serde(default)]
    pub lower_in_nm: Option<f64>,
    #[serde(default)]
    pub upper_in_nm: Option<f64>,
    /// The same of the output's deviation, nm.
    #[serde(default)]
    pub lower_out_nm: Option<f64>,
    #[serde(default)]
    pub upper_out_nm: Option<f64>,
}

/// Running statistics of one stream; the body of `stats` and of `summary`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StreamStats {
    /// Samples received in binary frames.
    pub samples_in: u64,
    /// Samples sent back.
    pub samples_out: u64,
    /// Binary frames received.
    pub frames_in: u64,
    /// Binary frames sent.
    pub frames_out: u64,
    /// Samples received but not yet answered (held warm-up samples).
    pub samples_held: u64,
    /// Time since `start`, s.
    pub elapsed_s: f64,
    /// Population variance of the filtered input (after the unit scale), nm^2; null before
    /// the first filtered sample.
    pub variance_in_nm2: Option<f64>,
    /// Population variance of the compensated output, nm^2.
    pub variance_out_nm2: Option<f64>,
    /// Overlapping Allan deviation before and after, at the octave factors that have terms.
    pub allan: Vec<AllanPair>,
    /// `"drift"`: the filtered drift of the last sample, in the input's frame (offset
    /// included), nm; absent for `"kalman"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drift_nm: Option<f64>,
    /// `"drift"`: its standard deviation from the filter's variance, nm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drift_sd_nm: Option<f64>,
    /// With `"channels"`: every channel's statistics (the fields above are channel 0's; the
    /// counts are of all channels' samples).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub channels: Option<Vec<ChannelStats>>,
}

/// A message from the server.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    /// The filter runs (see [`ReadyMessage`]).
    Ready(ReadyMessage),
    /// Every ~0.5 s while the stream is open.
    Stats(StreamStats),
    /// Something went wrong; a close frame with `close_code` follows.
    Error(ErrorMessage),
    /// The answer to `stop`: the final statistics and the model; then close code 1000.
    Summary(SummaryMessage),
}

/// Why the server closes a stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// The first text message is not a valid `start` (JSON, fields, values). Close 1008.
    BadStart,
    /// `from_job` names no finished job with a selected model. Close 1008.
    UnknownJob,
    /// A binary frame arrived before `start`. Close 1008.
    NotStarted,
    /// A text frame other than `stop` after `start`, or a second `start`. Close 1003.
    WrongFrameType,
    /// A binary frame whose length is zero or not a whole number of samples. Close 1007.
    BadFrameLength,
    /// A NaN or infinite sample. Close 1007.
    NonFiniteSample,
    /// A frame with more samples than the server's limit. Close 1009.
    FrameTooLarge,
    /// The warm-up samples could not be modelled. Close 1007.
    IdentificationFailed,
    /// No message within the idle timeout. Close 1008.
    IdleTimeout,
    /// The server's limit on concurrent streams is reached. Close 1013 (try again later).
    ServerFull,
    /// The server is shutting down. Close 1001 (going away).
    ShuttingDown,
    /// A fault on the server's side. Close 1011.
    Internal,
}

impl ErrorCode {
    /// The WebSocket close code (RFC 6455, sec. 7.4.1) sent after the error message.
    pub fn close_code(self) -> u16 {
        match self {
            ErrorCode::BadStart
            | ErrorCode::UnknownJob
            | ErrorCode::NotStarted
            | ErrorCode::IdleTimeout => 1008,
            ErrorCode::WrongFrameType => 1003,
            ErrorCode::BadFrameLength
            | ErrorCode::NonFiniteSample
            | ErrorCode::IdentificationFailed => 1007,
            ErrorCode::FrameTooLarge => 1009,
            ErrorCode::ServerFull => 1013,
            ErrorCode::ShuttingDown => 1001,
            ErrorCode::Internal => 1011,
        }
    }

    /// The code's name on the wire (also the `code` label in `/metrics`).
    pub fn as_str(self) -> &'static str {
        match self {
            ErrorCode::BadStart => "bad_start",
            ErrorCode::UnknownJob => "unknown_job",
            ErrorCode::NotStarted => "not_started",
            ErrorCode::WrongFrameType => "wrong_frame_type",
            ErrorCode::BadFrameLength => "bad_frame_length",
            ErrorCode::NonFiniteSample => "non_finite_sample",
            ErrorCode::FrameTooLarge => "frame_too_large",
            ErrorCode::IdentificationFailed => "identification_failed",
            ErrorCode::IdleTimeout => "idle_timeout",
            ErrorCode::ServerFull => "server_full",
            ErrorCode::ShuttingDown => "shutting_down",
            ErrorCode::Internal => "internal",
        }
    }

    /// Every code, for metrics.
    pub const ALL: [ErrorCode; 12] = [
        ErrorCode::BadStart,
        ErrorCode::UnknownJob,
        ErrorCode::NotStarted,
        ErrorCode::WrongFrameType,
        ErrorCode::BadFrameLength,
        ErrorCode::NonFiniteSample,
        ErrorCode::FrameTooLarge,
        ErrorCode::IdentificationFailed,
        ErrorCode::IdleTimeout,
        ErrorCode::ServerFull,
        ErrorCode::ShuttingDown,
        ErrorCode::Internal,
    ];
}

/// An error report; the server closes the connection right after it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorMessage {
    /// Stable machine-readable code.
    pub code: ErrorCode,
    /// What was wrong, for a person.
    pub message: String,
    /// The close code that follows.
    pub close_code: u16,
}

impl ErrorMessage {
    /// An error with its close code.
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        ErrorMessage {
            code,
            message: message.into(),
            close_code: code.close_code(),
        }
    }
}

/// The answer to `stop`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SummaryMessage {
    /// The final statistics.
    pub stats: StreamStats,
    /// The model that ran (null if the stream stopped before a model was ready).
    pub model: Option<ArmaModel>,
    /// Index of the first sample filtered with the steady-state gain.
    pub converged_at: Option<usize>,
    /// `"drift"`: the structural model that ran (channel 0's with several channels).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drift: Option<DriftModelInfo>,
    /// With `"channels"`: every channel's model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub channels: Option<Vec<ChannelModel>>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn start_parses_the_documented_forms() {
        let s: ClientMessage = serde_json::from_str(
            r#"{"type":"start","rate_hz":100000,"unit":"nm","sample_format":"f32le",
                "model":"auto","warmup_samples":5000,"kalman":{"form":"harvey"}}"#,
        )
        .expect("parses");
        let ClientMessage::Start(s) = s else {
            panic!("not a start")
        };
        assert_eq!(s.model, ModelSpec::Auto);
        assert_eq!(s.kalman.form, Form::Harvey);
        assert_eq!(s.kalman.q_scale, 10.0);
        assert_eq!(s.warmup_samples, Some(5000));

        let s: StartMessage = serde_json::from_str(
            r#"{"rate_hz":1,"sample_format":"f64le","model":{"from_job":"j1"}}"#,
        )
        .expect("parses");
        assert_eq!(s.model, ModelSpec::FromJob("j1".into()));

        let s: StartMessage = serde_json::from_str(
            r#"{"rate_hz":1,"sample_format":"f64le","model":{"phi":[0.5],"sigma2":2},
                "kalman":{"measurement_noise":{"value":3.0}}}"#,
        )
        .expect("parses");
        assert_eq!(
            s.model,
            ModelSpec::Explicit(ArmaModel {
                phi: vec![0.5],
                theta: vec![],
                sigma2: 2.0
            })
        );
        assert_eq!(s.kalman.measurement_noise, MeasurementNoise::Value(3.0));
        // Round trip.
        let back: StartMessage =
            serde_json::from_str(&serde_json::to_string(&s).expect("serialises")).expect("parses");
        assert_eq!(back, s);
    }

    #[test]
    fn bad_starts_name_the_problem() {
        let err = |txt: &str| {
            serde_json::from_str::<ClientMessage>(txt)
                .unwrap_err()
                .to_string()
        };
        assert!(err(r#"{"type":"start","rate_hz":1}"#).contains("sample_format"));
        assert!(err(r#"{"type":"start","rate_hz":1,"sample_format":"i16"}"#).contains("i16"));
        assert!(
            err(r#"{"type":"start","rate_hz":1,"sample_format":"f32le","bogus":1}"#)
                .contains("bogus")
        );
        assert!(
            err(r#"{"type":"start","rate_hz":1,"sample_format":"f32le","model":"best"}"#)
                .contains("model must be")
        );
        assert!(err(r#"{"type":"begin"}"#).contains("begin"));
    }

    fn start(json: &str) -> StartMessage {
        serde_json::from_str(json).expect("parses")
    }

    fn refused(json: &str) -> (&'static str, String) {
        match start(json).validate(&StartLimits::default()) {
            Err(StreamError::Invalid { name, reason }) => (name, reason),
            other => panic!("{json}: expected a refusal, got {other:?}"),
        }
    }

    #[test]
    fn start_limits_accept_the_documented_forms() {
        let limits = StartLimits::default();
        for json in [
            r#"{"rate_hz":100000,"sample_format":"f32le"}"#,
            r#"{"rate_hz":100000,"sample_format":"f32le","warmup_samples":1000,"allan_max_m":262144}"#,
            r#"{"rate_hz":1,"sample_format":"f64le","model":{"from_job":"0190d6a1-0000-7000-8000-000000000000"}}"#,
            r#"{"rate_hz":1e9,"sample_format":"f64le","model":{"phi":[0.5],"sigma2":2},
                "kalman":{"measurement_noise":{"value":3.0}},"offset_nm":-12.5}"#,
        ] {
            start(json).validate(&limits).expect(json);
        }
    }

    #[test]
    fn start_parameters_beyond_the_limits_name_the_field() {
        let cases = [
            (r#"{"rate_hz":1e-300,"sample_format":"f32le"}"#, "rate_hz"),
            (r#"{"rate_hz":1e308,"sample_format":"f32le"}"#, "rate_hz"),
            (
                r#"{"rate_hz":1,"sample_format":"f32le","allan_max_m":1048576}"#,
                "allan_max_m",
            ),
            (
                r#"{"rate_hz":1,"sample_format":"f32le","allan_max_m":1000}"#,
                "allan_max_m",
            ),
            (
                r#"{"rate_hz":1,"sample_format":"f32le","warmup_samples":1000000000}"#,
                "warmup_samples",
            ),
            (
                r#"{"rate_hz":1,"sample_format":"f32le","warmup_samples":10}"#,
                "warmup_samples",
            ),
            (
                r#"{"rate_hz":1,"sample_format":"f32le","offset_nm":1e300}"#,
                "offset_nm",
            ),
            (
                r#"{"rate_hz":1,"sample_format":"f32le","kalman":{"q_scale":-1}}"#,
                "kalman.q_scale",
            ),
            (
                r#"{"rate_hz":1,"sample_format":"f32le","kalman":{"measurement_noise":{"value":-5}}}"#,
                "kalman.measurement_noise",
            ),
            (
                r#"{"rate_hz":1,"sample_format":"f32le","kalman":{"convergence_tolerance":2}}"#,
                "kalman.convergence_tolerance",
            ),
            (
                r#"{"rate_hz":1,"sample_format":"f32le","model":{"phi":[1.5],"sigma2":1}}"#,
                "model.phi",
            ),
            (
                r#"{"rate_hz":1,"sample_format":"f32le","model":{"phi":[0.5],"sigma2":0}}"#,
                "model.sigma2",
            ),
            (
                r#"{"rate_hz":1,"sample_format":"f32le","model":{"phi":[0.5],"sigma2":1},"warmup_samples":5000}"#,
                "warmup_samples",
            ),
            (
                r#"{"rate_hz":1,"sample_format":"f32le","model":{"phi":[0.5],"sigma2":1},"kalman":{"measurement_noise":"estimated"}}"#,
                "kalman.measurement_noise",
            ),
            (
                r#"{"rate_hz":1,"sample_format":"f32le","restore_offset":true,"kalman":{"output":"residual"}}"#,
                "restore_offset",
            ),
        ];
        for (json, field) in cases {
            let (name, reason) = refused(json);
            assert_eq!(name, field, "{json}: {reason}");
        }
        let phi = vec!["0.001"; 200].join(",");
        let (name, reason) = refused(&format!(
            r#"{{"rate_hz":1,"sample_format":"f32le","model":{{"phi":[{phi}],"sigma2":1}}}}"#
        ));
        assert_eq!(name, "model");
        assert!(reason.contains("AR order 200"), "{reason}");
        let id = "j".repeat(8192);
        let (name, reason) = refused(&format!(
            r#"{{"rate_hz":1,"sample_format":"f32le","model":{{"from_job":"{id}"}}}}"#
        ));
        assert_eq!(name, "model.from_job");
        assert!(reason.len() < 200, "the id is not echoed: {reason}");
        // A server may lower the limits, never raise them past the protocol's.
        let lenient = StartLimits {
            max_allan_m: 1 << 30,
            min_warmup_samples: 1,
            max_warmup_samples: usize::MAX,
        };
        for json in [
            r#"{"rate_hz":1,"sample_format":"f32le","allan_max_m":1048576}"#,
            r#"{"rate_hz":1,"sample_format":"f32le","warmup_samples":5}"#,
            r#"{"rate_hz":1,"sample_format":"f32le","warmup_samples":2000000}"#,
        ] {
            assert!(start(json).validate(&lenient).is_err(), "{json}");
        }
    }

    #[test]
    fn close_codes_are_distinct_per_kind() {
        assert_eq!(ErrorCode::FrameTooLarge.close_code(), 1009);
        assert_eq!(ErrorCode::ServerFull.close_code(), 1013);
        let e = ServerMessage::Error(ErrorMessage::new(ErrorCode::NonFiniteSample, "x"));
        let v: serde_json::Value =
            serde_json::from_str(&serde_json::to_string(&e).expect("serialises")).expect("json");
        assert_eq!(v["type"], "error");
        assert_eq!(v["code"], "non_finite_sample");
        assert_eq!(v["close_code"], 1007);
    }
}
