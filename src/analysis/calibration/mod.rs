//! Trap calibration from the trace itself: the blocked power spectrum fitted with an
//! (aliased) Lorentzian times the photodiode filter, the physics that turns `fc` and `D` into
//! a stiffness and sensitivities, the equipartition stiffness, and the Allan-variance fit of
//! the calibrated position with the three stiffnesses' consistency verdict.
//!
//! One estimator per file: [`blocked`] (the blocked periodogram), [`model`] (Lorentzian,
//! aliasing, diode filter), [`fit`] (weighted least squares, errors, support), [`physics`]
//! (viscosity, drag, kappa, Rd, Rf), [`equipartition`], [`allan_fit`] (Lansdorp & Saleh's
//! maximum-likelihood fit of the Allan variance), [`allan_covariance`] (the Allan points'
//! joint covariance, for that fit's errors), [`allan_diode`] (the photodiode filter's factor
//! on that fit's model), [`consistency`] (the verdict). References
//! are in each file; the method and conventions in `docs/calibration.md`. [`calibrate`] runs
//! the spectrum's estimators in order; [`add_allan_fit`] adds the Allan fit and the verdict
//! once the Allan curve of the calibrated trace exists (the pipeline's Allan step).
//!
//! Contract: `samples` are the recorded signal in one unit (volts, or nm for a trace already
//! scaled), `rate_hz` the sampling rate. Errors: options out of range (`InvalidOption`),
//! a fit that cannot be made or trusted (`Calibration`), a raised interrupt (`Cancelled`,
//! [`calibrate_polled`]). Complexity: one real FFT of the whole record (in polyphase
//! components, [`blocked`]), O(N log N) time and O(N) memory, then O(blocks) per fit
//! iteration.

pub mod allan_covariance;
pub mod allan_diode;
pub mod allan_fit;
pub mod blocked;
pub mod consistency;
pub mod equipartition;
pub mod fit;
pub mod model;
pub mod physics;

use serde::{Deserialize, Serialize};

pub use allan_diode::DiodeSeen;
pub use allan_fit::{AllanDetector, AllanErrors, AllanFit, AllanSample, fit_allan};
pub use blocked::{BlockedSpectrum, blocked_spectrum};
pub use consistency::{Consistency, consistency};
pub use equipartition::Equipartition;
pub use fit::{SpectrumFit, fit_spectrum};
pub use model::{Diode, SpectrumModel};
pub use physics::{Physics, Sensitivity, water_viscosity_pa_s};

use crate::analysis::AnalysisError;
use crate::analysis::interrupt::Interrupt;
use crate::analysis::pipeline::OptionError;

/// Most entries of `excluded_ranges_hz`.
pub const MAX_EXCLUDED_RANGES: usize = 1000;

/// Fit range used when none is given: pylake's default, clipped to Nyquist.
pub const DEFAULT_FIT_RANGE_HZ: [f64; 2] = [100.0, 23_000.0];

/// The known diode filter of `diode: "fixed"`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct FixedDiode {
    /// -3 dB frequency of the diode's slow part, Hz (> 0).
    pub f_diode_hz: f64,
    /// Fraction of the signal passed instantly, in [0, 1].
    pub alpha: f64,
}

/// Calibration options (job option `calibration`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationOptions {
    /// Bead diameter, um (required, > 0).
    pub bead_diameter_um: f64,
    /// Temperature, C (default 20; -20 to 150).
    pub temperature_c: f64,
    /// Viscosity of the medium, Pa s (default: water's at `temperature_c`, Kestin et al.
    /// 1978, accepted for 0-100 C).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub viscosity_pa_s: Option<f64>,
    /// Distance from the surface to the bead's centre, um (Faxen's correction; more than
    /// the radius). Absent: far from any surface.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub distance_to_surface_um: Option<f64>,
    /// `[low, high)` in Hz, `0 < low < high <= fs/2` (default 100-23,000 Hz, the upper end
    /// clipped to fs/2).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<(f64, f64)>)]
    pub fit_range_hz: Option<[f64; 2]>,
    /// Ranges `[a, b)` in Hz left out of the fit (e.g. electrical noise peaks).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    #[schema(value_type = Vec<(f64, f64)>)]
    pub excluded_ranges_hz: Vec<[f64; 2]>,
    /// Periodogram points averaged per block (default 100, at least 1).
    pub points_per_block: usize,
    /// The photodiode filter: fitted (default), fixed (`fixed_diode`), or none.
    pub diode: Diode,
    /// The filter of `diode: "fixed"`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fixed_diode: Option<FixedDiode>,
    /// Fit the aliased Lorentzian of the sampled position (default false: the plain
    /// Lorentzian, pylake's model).
    pub aliasing: bool,
    /// Multiply D by n_b / (n_b + 1) (default false).
    pub bias_correction: bool,
    /// The detector's sampling for the Allan-variance fit: "point" (default, a photodiode
    /// read by a DAQ) or "integrating" (a camera exposing for the whole frame).
    pub allan_detector: AllanDetector,
    /// Shortest averaging time of the Allan-variance fit, s (> 0). Default: none without a
    /// diode filter, else `ALLAN_DIODE_TAUS / f_diode` (where the filter no longer matters).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub allan_min_tau_s: Option<f64>,
}

/// With a photodiode filter the Allan fit starts at `ALLAN_DIODE_TAUS / f_diode` seconds: the
/// filter changes the Allan variance at `tau` by a fraction of order
/// `(1 - alpha^2) fs fc^2 / (2 pi^2 m f_diode^3)` beyond that (`docs/calibration.md`).
pub const ALLAN_DIODE_TAUS: f64 = 3.0;

impl Default for CalibrationOptions {
    fn default() -> Self {
        CalibrationOptions {
            bead_diameter_um: 0.0,
            temperature_c: 20.0,
            viscosity_pa_s: None,
            distance_to_surface_um: None,
            fit_range_hz: None,
            excluded_ranges_hz: Vec::new(),
            points_per_block: 100,
            diode: Diode::Fitted,
            fixed_diode: None,
            aliasing: false,
            bias_correction: false,
            allan_detector: AllanDetector::Point,
            allan_min_tau_s: None,
        }
    }
}

impl CalibrationOptions {
    /// The fit range at sampling rate `rate_hz` (the default clipped to fs/2).
    pub fn fit_range(&self, rate_hz: f64) -> (f64, f64) {
        match self.fit_range_hz {
            Some([lo, hi]) => (lo, hi),
            None => (
                DEFAULT_FIT_RANGE_HZ[0],
                DEFAULT_FIT_RANGE_HZ[1].min(rate_hz / 2.0),
            ),
        }
    }

    /// The viscosity used: the given one or water's.
    pub fn viscosity(&self) -> f64 {
        self.viscosity_pa_s
            .unwrap_or_else(|| water_viscosity_pa_s(self.temperature_c))
    }

    fn model(&self, rate_hz: f64) -> SpectrumModel {
        SpectrumModel {
            rate_hz,
            aliasing: self.aliasing,
            diode: self.diode,
            fixed_diode: self
                .fixed_diode
                .map_or((f64::INFINITY, 1.0), |d| (d.f_diode_hz, d.alpha)),
        }
    }

    /// Checks the options against a trace of `samples` points at `rate_hz`, before any
    /// computation: ranges, and enough blocks in the fit range for the fit. The error names
    /// the option by its path inside the job options (`calibration.fit_range_hz`).
    pub fn validate(&self, samples: usize, rate_hz: f64) -> Result<(), OptionError> {
        let bad = |path: &'static str, found: String, allowed: String| OptionError {
            path,
            found,
            allowed,
        };
        let d = self.bead_diameter_um;
        if !(d.is_finite() && d > 0.0 && d <= 1e3) {
            return Err(bad(
                "calibration.bead_diameter_um",
                d.to_string(),
                "a diameter in (0, 1000] um (required)".into(),
            ));
        }
        let t = self.temperature_c;
        if !(-20.0..=150.0).contains(&t) {
            return Err(bad(
                "calibration.temperature_c",
                t.to_string(),
                "-20..=150 C".into(),
            ));
        }
        match self.viscosity_pa_s {
            Some(eta) if !(eta.is_finite() && eta > 0.0 && eta < 1e3) => {
                return Err(bad(
                    "calibration.viscosity_pa_s",
                    eta.to_string(),
                    "a viscosity in (0, 1000) Pa s".into(),
                ));
            }
            None if !(0.0..=100.0).contains(&t) => {
                return Err(bad(
                    "calibration.viscosity_pa_s",
                    format!("none at {t} C"),
                    "a given viscosity outside 0-100 C (water's is known there only)".into(),
                ));
            }
            _ => {}
        }
        if let Some(h) = self.distance_to_surface_um
            && !(h.is_finite() && h > d / 2.0)
        {
            return Err(bad(
                "calibration.distance_to_surface_um",
                h.to_string(),
                format!("more than the bead's radius, {} um", d / 2.0),
            ));
        }
        match (self.diode, self.fixed_diode) {
            (Diode::Fixed, None) => {
                return Err(bad(
                    "calibration.fixed_diode",
                    "none".into(),
                    "{f_diode_hz, alpha} with diode \"fixed\"".into(),
                ));
            }
            (Diode::Fixed, Some(fd))
                if !(fd.f_diode_hz.is_finite()
                    && fd.f_diode_hz > 0.0
                    && (0.0..=1.0).contains(&fd.alpha)) =>
            {
                return Err(bad(
                    "calibration.fixed_diode",
                    format!("f_diode_hz {}, alpha {}", fd.f_diode_hz, fd.alpha),
                    "f_diode_hz > 0 and alpha in [0, 1]".into(),
                ));
            }
            _ => {}
        }
        if let Some(t) = self.allan_min_tau_s
            && !(t.is_finite() && t > 0.0)
        {
            return Err(bad(
                "calibration.allan_min_tau_s",
                t.to_string(),
                "a time > 0 s".into(),
            ));
        }
        if self.excluded_ranges_hz.len() > MAX_EXCLUDED_RANGES {
            return Err(bad(
                "calibration.excluded_ranges_hz",
                format!("{} ranges", self.excluded_ranges_hz.len()),
                format!("at most {MAX_EXCLUDED_RANGES}"),
            ));
        }
        let nyquist = rate_hz / 2.0;
        let (lo, hi) = self.fit_range(rate_hz);
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && hi > lo && hi <= nyquist) {
            return Err(bad(
                "calibration.fit_range_hz",
                format!("[{lo}, {hi}] Hz"),
                format!("0 < low < high <= fs/2 = {nyquist} Hz"),
            ));
        }
        for r in &self.excluded_ranges_hz {
            if !(r[0].is_finite() && r[1].is_finite() && r[1] > r[0]) {
                return Err(bad(
                    "calibration.excluded_ranges_hz",
                    format!("[{}, {}]", r[0], r[1]),
                    "ranges [a, b) with a < b".into(),
                ));
            }
        }
        // Periodogram points in the range (exclusions make it an upper bound; the fit
        // checks the exact count).
        let df = rate_hz / samples.max(1) as f64;
        let points = ((hi - lo) / df).floor() as usize;
        let needed = self.model(rate_hz).parameters() + 1;
        let nb = self.points_per_block;
        if nb == 0 || points / nb < needed {
            return Err(bad(
                "calibration.points_per_block",
                format!(
                    "{nb} (about {} blocks in the fit range)",
                    points / nb.max(1)
                ),
                format!(
                    "1..={} so that the fit has at least {needed} blocks (the fit range holds \
                     about {points} periodogram points, spaced fs/N = {df:.4} Hz; widen the \
                     range or record longer)",
                    points / needed
                ),
            ));
        }
        self.validate_allan_points(samples, rate_hz, bad)
    }

    /// Enough octave Allan points at or above the fit's shortest averaging time. With a fitted
    /// diode the shortest time is known only after the spectrum fit; its value then is
    /// checked by [`add_allan_fit`].
    fn validate_allan_points(
        &self,
        samples: usize,
        rate_hz: f64,
        bad: impl Fn(&'static str, String, String) -> OptionError,
    ) -> Result<(), OptionError> {
        let min_tau = self.allan_min_tau(None);
        let points = octave_factors(samples)
            .filter(|&m| m as f64 / rate_hz >= min_tau * (1.0 - 1e-12))
            .count();
        if points < allan_fit::MIN_POINTS {
            return Err(bad(
                "calibration.allan_min_tau_s",
                format!(
                    "{min_tau:e} s ({points} octave Allan points from there to the record's \
                     quarter, {samples} samples at {rate_hz} Hz)"
                ),
                format!(
                    "a shortest averaging time that leaves at least {} octave points (m = 1, \
                     2, 4, ... <= N/4, tau = m / fs); record longer or lower it",
                    allan_fit::MIN_POINTS
                ),
            ));
        }
        Ok(())
    }

    /// Shortest averaging time of the Allan fit: the given one, else
    /// `ALLAN_DIODE_TAUS / f_diode` with a diode filter (`f_diode` the fitted or fixed one;
    /// `None` before the fit, when only a fixed filter is known), else 0.
    pub fn allan_min_tau(&self, fitted_f_diode: Option<f64>) -> f64 {
        if let Some(t) = self.allan_min_tau_s {
            return t;
        }
        let f_diode = match self.diode {
            Diode::None => None,
            Diode::Fixed => self.fixed_diode.map(|d| d.f_diode_hz),
            Diode::Fitted => fitted_f_diode,
        };
        f_diode.map_or(0.0, |f| ALLAN_DIODE_TAUS / f)
    }
}

/// The octave averaging factors of a record of `samples` frequency values (`m = 1, 2, 4, ...
/// <= samples / 4`, the Allan curve's own limit).
fn octave_factors(samples: usize) -> impl Iterator<Item = usize> {
    let max = samples / 4;
    (0..usize::BITS)
        .map(|k| 1usize << k)
        .take_while(move |&m| m <= max)
}

/// The power-spectrum calibration (report section `calibration`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Calibration {
    /// Unit of the calibrated signal: "V" or "nm".
    pub signal_unit: String,
    /// Where the nm scale of the analysed trace came from: "trace" (the recorded
    /// `scale_nm_per_v`), "calibration" (this section's Rd, for a volt trace without a
    /// scale) or "nm" (the trace was recorded in length units).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale_source: Option<String>,
    /// Corner frequency, Hz.
    pub fc_hz: f64,
    pub fc_std_error: f64,
    /// Diffusion coefficient in signal units, V^2/s or nm^2/s.
    pub diffusion: f64,
    pub diffusion_std_error: f64,
    /// Diode filter frequency, Hz (fitted or fixed; absent without a filter).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub f_diode_hz: Option<f64>,
    /// Standard error of `f_diode_hz` when fitted.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub f_diode_std_error: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub alpha: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub alpha_std_error: Option<f64>,
    /// chi^2 per degree of freedom of the fit (1 for a good fit).
    pub chi2_per_dof: f64,
    pub dof: usize,
    /// The support: P(chi2_dof >= observed chi^2).
    pub support: f64,
    pub iterations: usize,
    pub physics: Physics,
    /// The sensitivities (volt traces only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sensitivity: Option<Sensitivity>,
    /// Stiffness by equipartition.
    pub equipartition: Equipartition,
    /// The Allan-variance fit of the calibrated position (Lansdorp & Saleh 2012); filled by
    /// the pipeline's Allan step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub allan_fit: Option<AllanFit>,
    /// The three stiffnesses side by side and their verdict; with `allan_fit`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub consistency: Option<Consistency>,
    /// The blocked spectrum, the fitted model at its frequencies, and the residuals
    /// `sqrt(n_b) (P_data/P_model - 1)`.
    pub spectrum: CalibrationSpectrum,
}

/// The fitted spectrum, for plots.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct CalibrationSpectrum {
    pub frequency_hz: Vec<f64>,
    /// Blocked power, signal unit^2/Hz.
    pub power: Vec<f64>,
    pub model: Vec<f64>,
    pub residual: Vec<f64>,
    pub points_per_block: usize,
}

/// Calibrates `samples` (recorded at `rate_hz`, in `signal_unit`: volts unless
/// `signal_is_nm`) with `options` (module doc).
pub fn calibrate(
    samples: &[f64],
    rate_hz: f64,
    signal_is_nm: bool,
    options: &CalibrationOptions,
) -> Result<Calibration, AnalysisError> {
    calibrate_polled(samples, rate_hz, signal_is_nm, options, Interrupt::NEVER)
}

/// [`calibrate`], stopping with `Cancelled` once `interrupt` is raised (polled in the
/// spectrum's transform, [`blocked`]).
pub fn calibrate_polled(
    samples: &[f64],
    rate_hz: f64,
    signal_is_nm: bool,
    options: &CalibrationOptions,
    interrupt: Interrupt,
) -> Result<Calibration, AnalysisError> {
    options.validate(samples.len(), rate_hz)?;
    if samples.len() < 2 {
        return Err(AnalysisError::TooFewSamples {
            step: "calibration",
            needed: 2,
            got: samples.len(),
        });
    }
    let excluded: Vec<(f64, f64)> = options
        .excluded_ranges_hz
        .iter()
        .map(|r| (r[0], r[1]))
        .collect();
    let spectrum = blocked_spectrum(
        samples,
        rate_hz,
        options.fit_range(rate_hz),
        &excluded,
        options.points_per_block,
        interrupt,
    )?;
    let model = options.model(rate_hz);
    let fit = fit_spectrum(&model, &spectrum)?;
    let mut params = fit.params.clone();
    let mut cov = fit.covariance.clone();
    if options.bias_correction {
        let nb = options.points_per_block as f64;
        let b = nb / (nb + 1.0);
        params[1] *= b;
        for i in 0..params.len() {
            cov[(1, i)] *= b;
            cov[(i, 1)] *= b;
        }
    }
    let se = |i: usize| cov[(i, i)].max(0.0).sqrt();
    let (fc, d) = (params[0], params[1]);
    let physics = physics::physics(
        fc,
        se(0),
        options.bead_diameter_um,
        options.temperature_c,
        options.viscosity(),
        options.distance_to_surface_um,
    );
    let sensitivity = (!signal_is_nm)
        .then(|| physics::sensitivity(&physics, fc, d, cov[(0, 0)], cov[(1, 1)], cov[(0, 1)]));
    let (nm_per_unit, scale_rel_se) = match &sensitivity {
        Some(s) => (s.rd_um_per_v * 1e3, s.rd_std_error / s.rd_um_per_v),
        None => (1.0, 0.0),
    };
    let equipartition = equipartition::equipartition(
        samples,
        nm_per_unit,
        scale_rel_se,
        &model,
        &params,
        physics.kt_j,
        interrupt,
    )?;
    let fitted_values: Vec<f64> = spectrum
        .frequency_hz
        .iter()
        .map(|&f| model.value(f, &fit.params))
        .collect();
    let sn = (spectrum.points_per_block as f64).sqrt();
    let residual = spectrum
        .power
        .iter()
        .zip(&fitted_values)
        .map(|(p, m)| sn * (p / m - 1.0))
        .collect();
    let (f_diode_hz, f_diode_std_error, alpha, alpha_std_error) = match options.diode {
        Diode::Fitted => (Some(params[2]), Some(se(2)), Some(params[3]), Some(se(3))),
        Diode::Fixed => (
            Some(model.fixed_diode.0),
            None,
            Some(model.fixed_diode.1),
            None,
        ),
        Diode::None => (None, None, None, None),
    };
    Ok(Calibration {
        signal_unit: if signal_is_nm { "nm" } else { "V" }.into(),
        scale_source: None,
        fc_hz: fc,
        fc_std_error: se(0),
        diffusion: d,
        diffusion_std_error: se(1),
        f_diode_hz,
        f_diode_std_error,
        alpha,
        alpha_std_error,
        chi2_per_dof: fit.chi2_per_dof,
        dof: fit.dof,
        support: fit.support,
        iterations: fit.iterations,
        physics,
        sensitivity,
        equipartition,
        allan_fit: None,
        consistency: None,
        spectrum: CalibrationSpectrum {
            frequency_hz: spectrum.frequency_hz,
            power: spectrum.power,
            model: fitted_values,
            residual,
            points_per_block: spectrum.points_per_block,
        },
    })
}

/// Adds the Allan-variance fit of `points` (the octave Allan curve of the calibrated trace in
/// nm, at `rate_hz`) and the consistency verdict to `calibration`. `nm_per_unit` converts the
/// spectrum's D from the signal's unit to nm^2/s (the scale of the analysed trace).
///
/// Errors (`Calibration`): too few points from the shortest averaging time on, a fit that
/// does not converge or leaves the parameters undetermined.
pub fn add_allan_fit(
    calibration: &mut Calibration,
    points: &[AllanSample],
    record_samples: usize,
    rate_hz: f64,
    nm_per_unit: f64,
    options: &CalibrationOptions,
) -> Result<(), AnalysisError> {
    let min_tau = options.allan_min_tau(calibration.f_diode_hz);
    let diode = calibration
        .f_diode_hz
        .zip(calibration.alpha)
        .map(|(f_diode_hz, alpha)| DiodeSeen {
            f_diode_hz,
            alpha,
            fc_hz: calibration.fc_hz,
        });
    let used: Vec<AllanSample> = points
        .iter()
        .copied()
        .filter(|p| p.m as f64 / rate_hz >= min_tau * (1.0 - 1e-12))
        .collect();
    let fit = fit_allan(
        &used,
        rate_hz,
        options.allan_detector,
        calibration.physics.kt_j,
        Some(record_samples),
        diode.as_ref(),
    )
    .map_err(|e| match e {
        AnalysisError::Calibration { reason } if used.len() < allan_fit::MIN_POINTS => {
            AnalysisError::Calibration {
                reason: format!("{reason}; the fit starts at tau = {min_tau:e} s"),
            }
        }
        e => e,
    })?;
    let scale2 = nm_per_unit * nm_per_unit;
    calibration.consistency = Some(consistency(
        (
            calibration.physics.kappa_pn_per_nm,
            calibration.physics.kappa_std_error,
        ),
        (fit.kappa_pn_per_nm, fit.kappa_std_error),
        (
            calibration.equipartition.kappa_pn_per_nm,
            calibration.equipartition.kappa_std_error,
        ),
        (
            calibration.diffusion * scale2,
            calibration.diffusion_std_error * scale2,
        ),
        (fit.diffusion_nm2_per_s, fit.diffusion_std_error),
    ));
    calibration.allan_fit = Some(fit);
    Ok(())
}
