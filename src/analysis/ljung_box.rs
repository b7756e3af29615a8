//! The Ljung-Box portmanteau test of a candidate model's residuals: are their first `h`
//! autocorrelations jointly zero?
//!
//! Reference: G. M. Ljung and G. E. P. Box, "On a measure of lack of fit in time series
//! models", Biometrika 65(2):297-303 (1978); conventions as statsmodels 0.15
//! `acorr_ljungbox(model_df=p+q)`.
//!
//! Contract: `Q(h) = N (N+2) sum_{k=1}^h r_k^2 / (N-k)`, `r_k = S_k / S_0` the biased
//! autocorrelation of the demeaned residuals (`S_k` their lag-k sum about the mean); the
//! p-value is the chi-squared survival function of `Q` with `h - model_df` degrees of
//! freedom, `None` when that is not positive. A lag that the series does not have (`h = 0`,
//! `h >= N`) or residuals without a usable autocovariance (too short, constant, non-finite)
//! give `Q = NaN` and no p-value, never an error.
//!
//! Complexity: O(N h) for the lag sums (shared with `analysis::correlation`), then O(h) per
//! requested lag. `ljung_box_from_sums` takes sums that a caller already has (the scoring
//! pass of `analysis::selection` accumulates them while the residuals stream by).

use serde::{Deserialize, Serialize};
use statrs::distribution::{ChiSquared, ContinuousCDF};

use super::correlation::demeaned_lag_sums_checked;
use super::interrupt::Interrupt;

/// Ljung-Box portmanteau test at one lag.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct LjungBox {
    /// Number of autocorrelations summed, h.
    pub lag: usize,
    /// `Q(h)`; NaN when it cannot be computed (h = 0, h >= N, constant residuals).
    #[schema(nullable)]
    pub q: f64,
    /// Degrees of freedom `h - model_df` (0 when not positive).
    pub dof: usize,
    /// Chi-squared survival probability of `q`; `None` when `dof = 0` or `q` is NaN.
    pub p_value: Option<f64>,
}

/// Ljung-Box statistics of `residuals` at each lag in `lags`, with `model_df` (= p + q of the
/// fitted model) subtracted from the degrees of freedom. O(N max(lags)).
pub fn ljung_box(residuals: &[f64], lags: &[usize], model_df: usize) -> Vec<LjungBox> {
    let n = residuals.len();
    let max_lag = ljung_box_max_lag(lags, n);
    let sums = demeaned_lag_sums_checked(residuals, max_lag, Interrupt::NEVER)
        .ok()
        .map(|(_, s)| s);
    ljung_box_from_sums(sums.as_deref(), n, lags, model_df)
}

/// The largest lag of `lags` that a series of `n` samples has.
pub(crate) fn ljung_box_max_lag(lags: &[usize], n: usize) -> usize {
    lags.iter().copied().filter(|&h| h < n).max().unwrap_or(0)
}

/// Ljung-Box statistics from the demeaned lag sums `S_0..S_max` of `n` residuals (`None` when
/// they could not be computed: every Q is then NaN).
pub(crate) fn ljung_box_from_sums(
    sums: Option<&[f64]>,
    n: usize,
    lags: &[usize],
    model_df: usize,
) -> Vec<LjungBox> {
    let acf = sums.map(|s| {
        let c0 = s[0];
        s.iter().map(|v| v / c0).collect::<Vec<f64>>()
    });
    let nf = n as f64;
    lags.iter()
        .map(|&h| {
            let dof = h.saturating_sub(model_df);
            let q = match &acf {
                Some(r) if h >= 1 && h < n && h < r.len() => {
                    let s: f64 = (1..=h).map(|k| r[k] * r[k] / (nf - k as f64)).sum();
                    nf * (nf + 2.0) * s
                }
                _ => f64::NAN,
            };
            let p_value = if dof > 0 && q.is_finite() {
                ChiSquared::new(dof as f64).ok().map(|c| c.sf(q))
            } else {
                None
            };
            LjungBox {
                lag: h,
                q,
                dof,
                p_value,
            }
        })
        .collect()
}
