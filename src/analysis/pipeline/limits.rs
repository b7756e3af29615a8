//! The documented limits of the pipeline's options, and [`Options::validate`], which checks
//! a set of options against them and against the trace they are to run on.
//!
//! Why: every option that scales a run's time or memory (lags, model orders, list lengths,
//! segment counts, averaging factors) has a cap, so that the work of a job is bounded by a
//! fixed multiple of its trace's length before it starts; every value that has a meaning only
//! in a range (levels in (0, 1), variances >= 0) is checked here, so that a bad request is
//! refused when it is made rather than failing at the stage that trips over it. The caps are
//! far above the paper's settings (lags to 50, orders to 3, 20 segments) and the defaults of
//! the tools the conventions follow.
//!
//! Contract: [`Options::validate`] accepts the defaults on every trace of
//! [`DEFAULT_MIN_SAMPLES`](crate::trace::DEFAULT_MIN_SAMPLES) samples or more; an error names
//! the option by its JSON path inside `Options` (`identification.acf_max_lag`), the value found
//! and the allowed range for this trace. Values that the stages clamp by design stay accepted
//! (an ACF lag beyond N - 1 is clamped to N - 1, a Ljung-Box lag at or beyond N is reported as
//! NaN). [`run`](super::run) calls it first, so every caller is covered.
//!
//! Complexity: O(number of listed values), plus O(p^2) for an explicit model's stationarity.

use std::collections::HashSet;

use thiserror::Error;

use super::{CompensationOptions, Options, PreprocessingOptions};
use crate::analysis::allan::{AllanOptions, Deviation, TauSpec};
use crate::analysis::ar::is_stationary;
use crate::analysis::arma::{MAX_AR_ORDER, MAX_MA_ORDER};
use crate::analysis::selection::SelectionOptions;
use crate::analysis::spectrum::MIN_SEGMENT_LEN;
use crate::analysis::state_space::MeasurementNoise;
use crate::analysis::stationarity::MIN_SEGMENTS;
use crate::analysis::{AnalysisError, ArmaModel};
use crate::trace::{MAX_ABS_SAMPLE_NM, MAX_RATE_HZ, MIN_RATE_HZ};

/// Most runs-test segments (`preprocessing.segments`).
pub const MAX_SEGMENTS: usize = 10_000;

/// Most candidate models: every distinct order up to AR 8, MA 4.
pub const MAX_CANDIDATES: usize = (MAX_AR_ORDER + 1) * (MAX_MA_ORDER + 1);

/// Largest ACF/PACF lag (`identification.acf_max_lag`).
pub const MAX_ACF_LAG: usize = 10_000;

/// Largest Ljung-Box lag (each entry of `identification.ljung_box_lags`).
pub const MAX_LJUNG_BOX_LAG: usize = 100;

/// Most entries of `identification.ljung_box_lags`.
pub const MAX_LJUNG_BOX_LAGS: usize = 100;

/// Largest long-AR order of the Hannan-Rissanen fits
/// (`identification.hannan_rissanen.initial_ar_order`).
pub const MAX_INITIAL_AR_ORDER: usize = 1000;

/// Largest Welch segment of the residual spectra (`identification.psd_segment_len`).
pub const MAX_PSD_SEGMENT_LEN: usize = 1 << 20;

/// Largest `compensation.q_scale`.
pub const MAX_Q_SCALE: f64 = 1e12;

/// Largest variance (nm^2) accepted for R and for an explicit model's sigma2: the square of
/// the largest sample magnitude the readers accept.
pub const MAX_VARIANCE_NM2: f64 = MAX_ABS_SAMPLE_NM * MAX_ABS_SAMPLE_NM;

/// Averaging factors always allowed in `allan.taus`, whatever the trace's length (more than
/// an octave list ever has).
pub const MIN_ALLAN_FACTOR_CAP: usize = 64;

/// Samples times averaging factors allowed in `allan.taus` (each factor costs a pass over the
/// samples): at most `max(MIN_ALLAN_FACTOR_CAP, ALLAN_FACTOR_BUDGET / N)` factors.
pub const ALLAN_FACTOR_BUDGET: usize = 1 << 32;

/// Most entries of `allan.alpha_per_m`.
pub const MAX_ALPHA_PER_M: usize = 10_000;

/// An option outside its documented range for the trace it is to run on.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("invalid option {path}: got {found}, allowed {allowed}")]
pub struct OptionError {
    /// The option's JSON path inside `Options`, e.g. `identification.acf_max_lag`.
    pub path: &'static str,
    /// What was found, e.g. `1000000000` or `AR order 200`.
    pub found: String,
    /// The allowed values, e.g. `0..=10000`.
    pub allowed: String,
}

impl From<OptionError> for AnalysisError {
    fn from(e: OptionError) -> Self {
        AnalysisError::InvalidOption {
            name: e.path,
            reason: format!("got {}, allowed {}", e.found, e.allowed),
        }
    }
}

fn bad(path: &'static str, found: impl ToString, allowed: impl ToString) -> OptionError {
    OptionError {
        path,
        found: found.to_string(),
        allowed: allowed.to_string(),
    }
}

/// `lo <= v <= hi` on integers.
fn within(path: &'static str, v: usize, lo: usize, hi: usize) -> Result<(), OptionError> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(bad(path, v, format!("{lo}..={hi}")))
    }
}

/// A level strictly between 0 and 1.
fn level(path: &'static str, v: f64) -> Result<(), OptionError> {
    if v > 0.0 && v < 1.0 {
        Ok(())
    } else {
        Err(bad(path, v, "a number strictly between 0 and 1"))
    }
}

impl Options {
    /// Checks every option against its documented cap and against the trace (`samples`
    /// values at `rate_hz`); see the module doc of `pipeline::limits` and the caps on
    /// [`Options`].
    pub fn validate(&self, samples: usize, rate_hz: f64) -> Result<(), OptionError> {
        if !(MIN_RATE_HZ..=MAX_RATE_HZ).contains(&rate_hz) {
            return Err(bad("rate_hz", rate_hz, "1e-3..=1e9 Hz"));
        }
        self.preprocessing.validate(samples)?;
        validate_identification(&self.identification, samples)?;
        self.compensation.validate()?;
        validate_drift(&self.compensation, samples)?;
        // The "after" curve runs on the working copy, one shorter when differenced.
        let after = if self.preprocessing.difference_if_nonstationary {
            samples.saturating_sub(1)
        } else {
            samples
        };
        validate_allan(&self.allan, after)?;
        if let Some(c) = &self.calibration {
            c.validate(samples, rate_hz)?;
        }
        Ok(())
    }
}

impl PreprocessingOptions {
    /// Segments within `4..=min(10000, N)`, both levels in (0, 1).
    pub fn validate(&self, samples: usize) -> Result<(), OptionError> {
        let most = MAX_SEGMENTS.min(samples);
        if !(MIN_SEGMENTS..=most).contains(&self.segments) {
            return Err(bad(
                "preprocessing.segments",
                self.segments,
                format!(
                    "{MIN_SEGMENTS}..={most} (at most {MAX_SEGMENTS}, and one sample per \
                     segment: the trace has {samples})"
                ),
            ));
        }
        level("preprocessing.runs_alpha", self.runs_alpha)?;
        level("preprocessing.normality_alpha", self.normality_alpha)
    }
}

fn validate_identification(o: &SelectionOptions, samples: usize) -> Result<(), OptionError> {
    const PATH: &str = "identification.candidates";
    if o.candidates.is_empty() || o.candidates.len() > MAX_CANDIDATES {
        return Err(bad(
            PATH,
            format!("{} models", o.candidates.len()),
            format!("1..={MAX_CANDIDATES} distinct models"),
        ));
    }
    let mut seen = HashSet::new();
    for c in &o.candidates {
        if c.p > MAX_AR_ORDER || c.q > MAX_MA_ORDER {
            return Err(bad(PATH, c, orders_allowed()));
        }
        if !seen.insert(*c) {
            return Err(bad(PATH, format!("{c} twice"), "distinct models"));
        }
    }
    within("identification.acf_max_lag", o.acf_max_lag, 0, MAX_ACF_LAG)?;
    const LB: &str = "identification.ljung_box_lags";
    if o.ljung_box_lags.len() > MAX_LJUNG_BOX_LAGS {
        return Err(bad(
            LB,
            format!("{} lags", o.ljung_box_lags.len()),
            format!("at most {MAX_LJUNG_BOX_LAGS} lags"),
        ));
    }
    for &h in &o.ljung_box_lags {
        within(LB, h, 1, MAX_LJUNG_BOX_LAG)?;
    }
    if let Some(l) = o.hannan_rissanen.initial_ar_order {
        let most = MAX_INITIAL_AR_ORDER.min(samples / 2);
        if !(1..=most).contains(&l) {
            return Err(bad(
                "identification.hannan_rissanen.initial_ar_order",
                l,
                format!(
                    "1..={most} (at most {MAX_INITIAL_AR_ORDER}, and half the trace's \
                     {samples} samples)"
                ),
            ));
        }
    }
    if let Some(d) = o.parsimony_threshold
        && !(d.is_finite() && d >= 0.0)
    {
        return Err(bad(
            "identification.parsimony_threshold",
            d,
            "a finite number >= 0",
        ));
    }
    within(
        "identification.psd_segment_len",
        o.psd_segment_len,
        MIN_SEGMENT_LEN,
        MAX_PSD_SEGMENT_LEN,
    )
}

fn orders_allowed() -> String {
    format!("AR order p <= {MAX_AR_ORDER}, MA order q <= {MAX_MA_ORDER}")
}

/// The drift method's AR order in 1..=4 and a trace long enough for its model.
fn validate_drift(c: &CompensationOptions, samples: usize) -> Result<(), OptionError> {
    use crate::analysis::drift::{MAX_AR_ORDER as MAX_DRIFT_AR_ORDER, Spec, fit::min_samples};
    if c.method != super::CompensationMethod::Drift {
        return Ok(());
    }
    let ar_order = c.drift_ar_order.unwrap_or(1);
    within(
        "compensation.drift_ar_order",
        ar_order,
        1,
        MAX_DRIFT_AR_ORDER,
    )?;
    let needed = min_samples(&Spec {
        drift: c.drift_model,
        ar_order,
    });
    if samples < needed {
        return Err(bad(
            "compensation.method",
            format!("drift on a trace of {samples} samples"),
            format!("a trace of at least {needed} samples for the drift model"),
        ));
    }
    Ok(())
}

impl CompensationOptions {
    /// q_scale in (0, 1e12], R in [0, 1e100] nm^2, an explicit model within the candidates'
    /// orders with finite coefficients, a stationary AR part and sigma2 in (0, 1e100] nm^2,
    /// a convergence tolerance in [0, 1).
    pub fn validate(&self) -> Result<(), OptionError> {
        let q = self.q_scale;
        if !(q > 0.0 && q <= MAX_Q_SCALE) {
            return Err(bad(
                "compensation.q_scale",
                q,
                format!("a number > 0 and <= {MAX_Q_SCALE:e}"),
            ));
        }
        if let MeasurementNoise::Value(r) = self.measurement_noise
            && !(0.0..=MAX_VARIANCE_NM2).contains(&r)
        {
            return Err(bad(
                "compensation.measurement_noise",
                r,
                format!("a variance in 0..={MAX_VARIANCE_NM2:e} nm^2"),
            ));
        }
        if let Some(m) = &self.model {
            validate_model(m)?;
        }
        let tol = self.kalman.convergence_tolerance;
        if !(0.0..1.0).contains(&tol) {
            return Err(bad(
                "compensation.kalman.convergence_tolerance",
                tol,
                "a number >= 0 and < 1",
            ));
        }
        Ok(())
    }
}

fn validate_model(m: &ArmaModel) -> Result<(), OptionError> {
    const PATH: &str = "compensation.model";
    if m.p() > MAX_AR_ORDER || m.q() > MAX_MA_ORDER {
        return Err(bad(
            PATH,
            format!("AR order {}, MA order {}", m.p(), m.q()),
            orders_allowed(),
        ));
    }
    if m.phi.iter().chain(&m.theta).any(|v| !v.is_finite()) {
        return Err(bad(PATH, "a non-finite coefficient", "finite coefficients"));
    }
    if !(m.sigma2 > 0.0 && m.sigma2 <= MAX_VARIANCE_NM2) {
        return Err(bad(
            "compensation.model.sigma2",
            m.sigma2,
            format!("a variance > 0 and <= {MAX_VARIANCE_NM2:e} nm^2"),
        ));
    }
    if !is_stationary(&m.phi) {
        return Err(bad(
            "compensation.model.phi",
            format!("{:?}", m.phi),
            "a stationary AR part (every root of the AR polynomial outside the unit circle)",
        ));
    }
    Ok(())
}

/// The most averaging factors `allan.taus` may give on `samples` samples.
pub fn max_allan_factors(samples: usize) -> usize {
    MIN_ALLAN_FACTOR_CAP.max(ALLAN_FACTOR_BUDGET / samples.max(1))
}

fn validate_allan(o: &AllanOptions, samples: usize) -> Result<(), OptionError> {
    level("allan.confidence", o.confidence)?;
    if let Some(a) = o.alpha
        && !(-2..=2).contains(&a)
    {
        return Err(bad("allan.alpha", a, "-2..=2"));
    }
    if let Some(list) = &o.alpha_per_m {
        const PATH: &str = "allan.alpha_per_m";
        if list.len() > MAX_ALPHA_PER_M {
            return Err(bad(
                PATH,
                format!("{} entries", list.len()),
                format!("at most {MAX_ALPHA_PER_M} entries"),
            ));
        }
        if let Some((m, a)) = list.iter().find(|(_, a)| !(-2..=2).contains(a)) {
            return Err(bad(
                PATH,
                format!("alpha {a} at m = {m}"),
                "alpha in -2..=2",
            ));
        }
    }
    validate_deviations(o, samples)?;
    let cap = max_allan_factors(samples);
    let allowed = || {
        format!(
            "at most {cap} averaging factors on {samples} samples (max({MIN_ALLAN_FACTOR_CAP}, \
             2^32 / N)); octave and decade lists always fit"
        )
    };
    match &o.taus {
        TauSpec::Octave | TauSpec::Decade => Ok(()),
        TauSpec::All => {
            let factors = samples / 4;
            if factors > cap {
                Err(bad(
                    "allan.taus",
                    format!("\"all\": {factors} factors"),
                    allowed(),
                ))
            } else {
                Ok(())
            }
        }
        TauSpec::Explicit(list) => {
            if list.len() > cap {
                return Err(bad(
                    "allan.taus",
                    format!("{} factors", list.len()),
                    allowed(),
                ));
            }
            // Each factor must leave a term: 2 m < N + 1 phase points.
            let largest = samples / 2;
            match list.iter().find(|&&m| m == 0 || m > largest) {
                Some(&m) => Err(bad("allan.taus", m, format!("factors in 1..={largest}"))),
                None => Ok(()),
            }
        }
    }
}

/// `allan.deviations`: 1 to 5 distinct deviations, and with explicit `allan.taus` every
/// factor leaving a term of each of them beyond ADEV (`N + 1` phase points; the error names the
/// deviation).
fn validate_deviations(o: &AllanOptions, samples: usize) -> Result<(), OptionError> {
    const PATH: &str = "allan.deviations";
    let list = &o.deviations;
    if list.is_empty() {
        return Err(bad(
            PATH,
            "[]",
            format!("1 to 5 of {}", Deviation::known_names()),
        ));
    }
    for (i, d) in list.iter().enumerate() {
        if list[..i].contains(d) {
            return Err(bad(
                PATH,
                format!("{} twice", d.name()),
                "distinct deviations",
            ));
        }
    }
    if let TauSpec::Explicit(factors) = &o.taus {
        let n_phase = samples + 1;
        // ADEV's own range is checked with `allan.taus` below.
        for d in list.iter().filter(|&&d| d != Deviation::Adev) {
            let largest = d.explicit_limit(n_phase);
            if let Some(&m) = factors.iter().find(|&&m| m == 0 || m > largest) {
                return Err(bad(
                    "allan.taus",
                    m,
                    format!(
                        "factors in 1..={largest}: {m} leaves no term of {} on {samples} samples",
                        d.name()
                    ),
                ));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::selection::CandidateSpec;

    fn path_of(o: &Options, n: usize) -> &'static str {
        o.validate(n, 1e5).expect_err("should be refused").path
    }

    #[test]
    fn defaults_pass_on_the_shortest_accepted_trace() {
        let o = Options::default();
        o.validate(crate::trace::DEFAULT_MIN_SAMPLES, 100.0)
            .expect("defaults on the minimum");
        o.validate(100_000_000, 1e5)
            .expect("defaults on a long trace");
        let mut d = Options::default();
        d.preprocessing.difference_if_nonstationary = true;
        d.validate(crate::trace::DEFAULT_MIN_SAMPLES, 100.0)
            .expect("differencing defaults");
    }

    #[test]
    fn each_cap_names_its_path() {
        let n = 1_000_000;
        let mut o = Options::default();
        o.identification.acf_max_lag = 1_000_000_000;
        assert_eq!(path_of(&o, n), "identification.acf_max_lag");

        let mut o = Options::default();
        o.identification.ljung_box_lags = vec![10, 100_000];
        assert_eq!(path_of(&o, n), "identification.ljung_box_lags");
        o.identification.ljung_box_lags = vec![0];
        assert_eq!(path_of(&o, n), "identification.ljung_box_lags");

        let mut o = Options::default();
        o.identification.candidates = vec![];
        assert_eq!(path_of(&o, n), "identification.candidates");
        o.identification.candidates = vec![CandidateSpec { p: 1, q: 0 }; 2];
        assert_eq!(path_of(&o, n), "identification.candidates");
        o.identification.candidates = vec![CandidateSpec { p: 9, q: 0 }];
        assert_eq!(path_of(&o, n), "identification.candidates");

        let mut o = Options::default();
        o.identification.hannan_rissanen.initial_ar_order = Some(0);
        assert_eq!(
            path_of(&o, n),
            "identification.hannan_rissanen.initial_ar_order"
        );
        o.identification.hannan_rissanen.initial_ar_order = Some(30);
        assert_eq!(
            path_of(&o, 40),
            "identification.hannan_rissanen.initial_ar_order"
        );

        let mut o = Options::default();
        o.identification.psd_segment_len = 1 << 30;
        assert_eq!(path_of(&o, n), "identification.psd_segment_len");
        let mut o = Options::default();
        o.identification.parsimony_threshold = Some(f64::NAN);
        assert_eq!(path_of(&o, n), "identification.parsimony_threshold");

        for q in [-1.0, 0.0, f64::NAN, f64::INFINITY, 1e300] {
            let mut o = Options::default();
            o.compensation.q_scale = q;
            assert_eq!(path_of(&o, n), "compensation.q_scale", "{q}");
        }
        let mut o = Options::default();
        o.compensation.measurement_noise = MeasurementNoise::Value(-5.0);
        assert_eq!(path_of(&o, n), "compensation.measurement_noise");
        let mut o = Options::default();
        o.compensation.kalman.convergence_tolerance = f64::NAN;
        assert_eq!(path_of(&o, n), "compensation.kalman.convergence_tolerance");

        for (segments, len) in [(0, n), (3, n), (20_000, n), (21, 20)] {
            let mut o = Options::default();
            o.preprocessing.segments = segments;
            assert_eq!(path_of(&o, len), "preprocessing.segments", "{segments}");
        }
        for a in [0.0, 1.0, 2.0, f64::NAN] {
            let mut o = Options::default();
            o.preprocessing.runs_alpha = a;
            assert_eq!(path_of(&o, n), "preprocessing.runs_alpha", "{a}");
            let mut o = Options::default();
            o.allan.confidence = a * 5.0;
            assert_eq!(path_of(&o, n), "allan.confidence", "{a}");
        }
        let mut o = Options::default();
        o.preprocessing.normality_alpha = -1.0;
        assert_eq!(path_of(&o, n), "preprocessing.normality_alpha");

        let mut o = Options::default();
        o.allan.taus = TauSpec::All;
        assert_eq!(path_of(&o, n), "allan.taus");
        o.validate(100_000, 1e5).expect("all taus on 1e5 samples");
        o.allan.taus = TauSpec::Explicit(vec![1, n]);
        assert_eq!(path_of(&o, n), "allan.taus");
        o.allan.taus = TauSpec::Explicit((1..=10_000).collect());
        assert_eq!(path_of(&o, 10_000_000), "allan.taus");
        let mut o = Options::default();
        o.allan.alpha = Some(3);
        assert_eq!(path_of(&o, n), "allan.alpha");
        o.allan.alpha = None;
        o.allan.alpha_per_m = Some(vec![(1, -3)]);
        assert_eq!(path_of(&o, n), "allan.alpha_per_m");

        for rate in [1e-300, 1e308, f64::NAN] {
            let e = Options::default().validate(n, rate).unwrap_err();
            assert_eq!(e.path, "rate_hz");
        }
    }

    #[test]
    fn explicit_models_have_the_candidates_caps() {
        let model = |phi: Vec<f64>, theta: Vec<f64>, sigma2: f64| {
            let mut o = Options::default();
            o.compensation.model = Some(ArmaModel { phi, theta, sigma2 });
            o.validate(100_000, 1e5)
        };
        assert!(model(vec![0.5, 0.1], vec![0.2], 1.0).is_ok());
        let e = model(vec![0.001; 200], vec![], 1.0).unwrap_err();
        assert_eq!(e.path, "compensation.model");
        assert!(e.to_string().contains("AR order 200"), "{e}");
        assert_eq!(
            model(vec![0.1], vec![0.1; 5], 1.0).unwrap_err().path,
            "compensation.model"
        );
        assert_eq!(
            model(vec![f64::NAN], vec![], 1.0).unwrap_err().path,
            "compensation.model"
        );
        assert_eq!(
            model(vec![0.5], vec![], 0.0).unwrap_err().path,
            "compensation.model.sigma2"
        );
        assert_eq!(
            model(vec![1.5], vec![], 1.0).unwrap_err().path,
            "compensation.model.phi"
        );
    }

    #[test]
    fn messages_name_the_path_and_the_range() {
        let mut o = Options::default();
        o.identification.acf_max_lag = 1_000_000_000;
        let e = o.validate(1_000_000, 1e5).unwrap_err();
        let text = e.to_string();
        assert!(text.contains("identification.acf_max_lag"), "{text}");
        assert!(text.contains("1000000000"), "{text}");
        assert!(text.contains("0..=10000"), "{text}");
        let a: AnalysisError = e.into();
        assert!(
            matches!(
                a,
                AnalysisError::InvalidOption {
                    name: "identification.acf_max_lag",
                    ..
                }
            ),
            "{a}"
        );
    }
}
