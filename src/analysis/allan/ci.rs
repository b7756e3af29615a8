//! Chi-squared confidence interval of a deviation from its equivalent degrees of freedom.
//!
//! Reference: W. J. Riley, NIST SP 1065 (2008), sec. 5.3.1, eq. 45: with `edf` degrees of
//! freedom, `edf s^2 / sigma^2` is chi-squared distributed, so a two-sided interval of
//! confidence `c` for the deviation is
//! `[s sqrt(edf / chi2((1 + c)/2, edf)), s sqrt(edf / chi2((1 - c)/2, edf))]`,
//! chi-squared quantiles from `statrs`. O(1) (a few dozen CDF evaluations per quantile).

use statrs::distribution::{ChiSquared, ContinuousCDF};

use crate::analysis::AnalysisError;

/// The `(lower, upper)` bounds of a deviation `dev` at confidence `confidence` (in (0, 1))
/// given `edf` equivalent degrees of freedom. The lower bound uses the upper quantile
/// `(1 + c)/2`, the upper bound the lower quantile `(1 - c)/2`.
pub fn chi2_interval(dev: f64, edf: f64, confidence: f64) -> Result<(f64, f64), AnalysisError> {
    if !(confidence > 0.0 && confidence < 1.0) {
        return Err(AnalysisError::InvalidOption {
            name: "confidence",
            reason: format!("must lie strictly between 0 and 1, got {confidence}"),
        });
    }
    if !(edf.is_finite() && edf > 0.0) {
        return Err(AnalysisError::InvalidOption {
            name: "edf",
            reason: format!("equivalent degrees of freedom must be positive and finite, got {edf}"),
        });
    }
    let chi2 = ChiSquared::new(edf).map_err(|e| AnalysisError::InvalidOption {
        name: "edf",
        reason: e.to_string(),
    })?;
    let q_hi = chi2.inverse_cdf(0.5 * (1.0 + confidence));
    let q_lo = chi2.inverse_cdf(0.5 * (1.0 - confidence));
    Ok((dev * (edf / q_hi).sqrt(), dev * (edf / q_lo).sqrt()))
}
