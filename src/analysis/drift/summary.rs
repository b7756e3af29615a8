//! The figures a physicist reports from a drift fit: the drift's diffusion, its slope (trend
//! model), its share of the variance, the bead's variance and AR parameters once the drift is
//! removed, and the likelihood-ratio verdict.
//!
//! Reference: a random walk whose increment per sample of length `dt` has variance `s` has
//! diffusion `D = s / dt` in nm^2/s (its displacement over a time t has variance `D t`;
//! Harvey 1989, sec. 2.3.1 for the local level); the stationary variance of the AR(p) bead is
//! the (0, 0) entry of the solution of the Lyapunov equation (Brockwell & Davis 1991,
//! sec. 3.3), `sigma2_ar / (1 - phi^2)` for AR(1); the bead's AR parameters after removal are
//! Yule-Walker's on `y - d` (the detector noise stays in it, as in any record).
//!
//! The averaging time from which the drift dominates: the overlapping Allan variance of a
//! stationary series at averaging factor m tends to `S0 / m`, `S0 = sum_k gamma_k` its
//! long-run variance, `sigma2_ar / (1 - sum phi)^2 + sigma2_irregular` for the AR(p) bead plus
//! white noise (Brockwell & Davis 1991, sec. 5.2); that of a random walk of increment variance
//! `s` per sample is `s (2 m^2 + 1) / (6 m)` (NIST SP 1065, sec. 5.2.2, random-walk FM). The
//! two curves cross at `m* = sqrt(3 S0 / s - 1/2)`, reported as `m* / rate` in seconds; the
//! trend model's slope noise is left out of the drift's curve.
//!
//! Contract: `compensated = y - d`, `variance_before` the variance of `y`. Complexity: O(N)
//! time, O(1) memory besides the inputs.

use serde::{Deserialize, Serialize};

use super::fit::Fit;
use super::model::{DriftKind, Spec, StructuralStateSpace};
use super::smoother::Smoothed;
use crate::analysis::{AnalysisError, ar, correlation};

/// Below this p-value the likelihood-ratio test counts drift as detected.
pub const DRIFT_TEST_LEVEL: f64 = 0.05;

/// What the drift compensation found.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct DriftReport {
    /// The maximum-likelihood fit, with the likelihood-ratio test.
    pub fit: Fit,
    /// The drift's diffusion coefficient, nm^2/s (`sigma2.level * rate`).
    pub diffusion_nm2_per_s: f64,
    /// Its square root, nm/sqrt(s).
    pub diffusion_nm_per_sqrt_s: f64,
    /// Trend model: the mean smoothed slope, nm/s.
    pub slope_nm_per_s: Option<f64>,
    /// Trend model: the slope's diffusion, nm^2/s^3 (`sigma2.trend * rate^3`).
    pub slope_diffusion_nm2_per_s3: Option<f64>,
    /// Variance of the smoothed drift over the variance of the series.
    pub drift_variance_share: f64,
    /// Variance of the series, nm^2.
    pub variance_before_nm2: f64,
    /// Variance of the compensated trace `y - d` (bead plus detector noise), nm^2.
    pub variance_after_nm2: f64,
    /// The fitted bead's stationary variance, nm^2 (without the detector noise).
    pub bead_variance_model_nm2: f64,
    /// Yule-Walker AR coefficients of `y - d`, of the model's order.
    pub ar_after: Vec<f64>,
    /// Their innovation variance, nm^2.
    pub ar_after_sigma2_nm2: f64,
    /// The fitted bead's corner frequency for AR(1), `-rate ln(phi) / (2 pi)`, Hz.
    pub corner_frequency_hz: Option<f64>,
    /// The averaging time, s, beyond which the drift's Allan deviation exceeds the bead's and
    /// the detector noise's (the crossing of the model's curves, module doc); absent without
    /// detected drift.
    pub drift_dominates_from_s: Option<f64>,
    /// False when the likelihood-ratio test's p-value is at or above 0.05 or the drift
    /// variance sits at its bound: then `verdict` says "no drift detected".
    pub drift_detected: bool,
    pub verdict: String,
}

/// The figures of `fit` and `smoothed` on a series `y` of variance `variance_before`
/// recorded at `rate_hz`; `compensated` is `y - d`.
pub fn summarise(
    variance_before: f64,
    compensated: &[f64],
    fit: Fit,
    smoothed: &Smoothed,
    rate_hz: f64,
) -> Result<DriftReport, AnalysisError> {
    let spec = Spec {
        drift: fit.drift,
        ar_order: fit.ar_order,
    };
    let ss = StructuralStateSpace::new(&spec, &fit.params)?;
    let d = spec.drift.states();
    let bead_variance = ss.p_star[(d, d)];
    let variance = |x: &[f64]| {
        let n = x.len() as f64;
        let mean = x.iter().sum::<f64>() / n;
        x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n
    };
    let variance_after = variance(compensated);
    let drift_variance = variance(&smoothed.drift);
    let acov = correlation::autocovariance(compensated, spec.ar_order, true);
    let after = ar::yule_walker(&acov, spec.ar_order)?;
    let at_bound = fit.params.sigma2_level <= 1e-12 * fit.params.sigma2_ar
        && fit
            .params
            .sigma2_trend
            .is_none_or(|s| s <= 1e-12 * fit.params.sigma2_ar);
    let p = fit.drift_free.p_value;
    let detected = !at_bound && p < DRIFT_TEST_LEVEL;
    // A p-value below the smallest double prints as 0; say so.
    let p_text = if p > 0.0 {
        format!("{p:.3e}")
    } else {
        "0 (below 1e-300)".into()
    };
    let verdict = if detected {
        format!("drift detected: likelihood-ratio test against the drift-free model, p = {p_text}")
    } else {
        format!(
            "no drift detected: likelihood-ratio test against the drift-free model, p = {p_text}{}",
            if at_bound {
                " (the drift variance is at its bound 0)"
            } else {
                ""
            }
        )
    };
    let slope = (spec.drift == DriftKind::Trend).then(|| smoothed.mean_state[1] * rate_hz);
    let corner = (spec.ar_order == 1 && fit.params.ar[0] > 0.0)
        .then(|| -rate_hz * fit.params.ar[0].ln() / (2.0 * std::f64::consts::PI));
    let long_run = fit.params.sigma2_ar / (1.0 - fit.params.ar.iter().sum::<f64>()).powi(2)
        + fit.params.sigma2_irregular;
    let crossing = (detected && fit.params.sigma2_level > 0.0).then(|| {
        (3.0 * long_run / fit.params.sigma2_level - 0.5)
            .max(0.0)
            .sqrt()
            / rate_hz
    });
    Ok(DriftReport {
        drift_dominates_from_s: crossing,
        diffusion_nm2_per_s: fit.params.sigma2_level * rate_hz,
        diffusion_nm_per_sqrt_s: (fit.params.sigma2_level * rate_hz).sqrt(),
        slope_nm_per_s: slope,
        slope_diffusion_nm2_per_s3: fit.params.sigma2_trend.map(|s| s * rate_hz.powi(3)),
        drift_variance_share: drift_variance / variance_before,
        variance_before_nm2: variance_before,
        variance_after_nm2: variance_after,
        bead_variance_model_nm2: bead_variance,
        ar_after: after.phi,
        ar_after_sigma2_nm2: after.sigma2,
        corner_frequency_hz: corner,
        drift_detected: detected,
        verdict,
        fit,
    })
}
