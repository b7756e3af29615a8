//! Autoregressive fits: Yule-Walker (Durbin-Levinson) and Burg, plus stationarity and
//! invertibility checks by the Schur-Cohn step-down recursion.
//!
//! References: Brockwell & Davis, *Introduction to Time Series and Forecasting* (3rd ed.,
//! 2016), 5.1.1 (Yule-Walker, Durbin-Levinson 2.5.3) and 5.1.2 (Burg); Box, Jenkins, Reinsel &
//! Ljung (2015), 3.2; conventions as statsmodels `regression.linear_model.yule_walker` with
//! `method="mle"` and `burg`:
//!
//! - Yule-Walker solves `Gamma_p phi = gamma_p` on the *biased* autocovariances (divide by N)
//!   and reports `sigma2 = c_0 - sum_i phi_i c_i`.
//! - Burg picks each reflection coefficient to minimise the sum of forward and backward
//!   prediction error energies over `t = m..N-1`; `sigma2 = (1 - k_p^2) D_p / (2 (N - p))`
//!   where `D_p` is that energy sum before the last step (statsmodels `pacf_burg`).
//!
//! AR polynomial convention: `x(k) = sum_i phi_i x(k-i) + a(k)`, i.e. `1 - sum phi_i z^i`.
//!
//! Complexity: Durbin-Levinson O(p^2). Burg here needs no copy of the series: the forward and
//! backward errors are linear in `x`, so every energy and cross sum over `t = m..N-1` is a
//! quadratic form in the lag-product sums `S_d` (one O(N p) pass, shared with the ACF) minus at
//! most m edge products. Time O(N p + p^4) in total, memory O(p^2).

use serde::{Deserialize, Serialize};

use super::AnalysisError;
use super::correlation::{accurate_mean, lag_product_sums};

/// An AR(p) fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArFit {
    /// `phi_1..phi_p`.
    pub phi: Vec<f64>,
    /// Innovation variance in the units of the series squared (nm^2 for positions).
    pub sigma2: f64,
}

/// Output of the Durbin-Levinson recursion.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct DurbinLevinson {
    /// AR coefficients of the highest order reached.
    pub phi: Vec<f64>,
    /// Reflection coefficients (partial autocorrelations) `k_1..k_m` for the orders reached.
    pub reflection: Vec<f64>,
    /// Prediction error variance `v_m` of the highest order reached.
    pub error_variance: f64,
}

/// Durbin-Levinson on `acov[0..=p]` (any positive scaling, e.g. the ACF). Stops early, with
/// fewer than p reflections, if the prediction error variance stops being positive.
pub(crate) fn durbin_levinson(acov: &[f64], p: usize) -> DurbinLevinson {
    let p = p.min(acov.len().saturating_sub(1));
    let mut phi: Vec<f64> = Vec::with_capacity(p);
    let mut prev: Vec<f64> = Vec::with_capacity(p);
    let mut reflection = Vec::with_capacity(p);
    let mut v = acov.first().copied().unwrap_or(f64::NAN);
    for m in 1..=p {
        if !(v > 0.0 && v.is_finite()) {
            break;
        }
        let mut num = acov[m];
        for j in 1..m {
            num -= phi[j - 1] * acov[m - j];
        }
        let k = num / v;
        if !k.is_finite() {
            break;
        }
        prev.clear();
        prev.extend_from_slice(&phi);
        for j in 1..m {
            phi[j - 1] = prev[j - 1] - k * prev[m - j - 1];
        }
        phi.push(k);
        reflection.push(k);
        v *= 1.0 - k * k;
    }
    DurbinLevinson {
        phi,
        reflection,
        error_variance: v,
    }
}

/// Levinson-Durbin solution of the order-p Yule-Walker equations with its reflection
/// coefficients (partial autocorrelations) `k_1..k_p`.
///
/// `acov` must hold at least `p + 1` values with `acov[0] > 0`.
pub fn levinson(acov: &[f64], p: usize) -> Result<(ArFit, Vec<f64>), AnalysisError> {
    if acov.len() <= p {
        return Err(AnalysisError::InvalidOption {
            name: "order",
            reason: format!(
                "AR order {p} needs {} autocovariances, got {}",
                p + 1,
                acov.len()
            ),
        });
    }
    if !(acov[0] > 0.0 && acov[0].is_finite()) {
        return Err(AnalysisError::ZeroVariance);
    }
    let dl = durbin_levinson(acov, p);
    if dl.reflection.len() < p {
        return Err(AnalysisError::UnusableModel {
            model: format!("AR({p})"),
            reason: format!(
                "the Yule-Walker system is singular at order {}",
                dl.reflection.len() + 1
            ),
        });
    }
    // statsmodels reports sigma2 = c_0 - sum phi_i c_i (equal to v_p in exact arithmetic).
    let sigma2 = acov[0]
        - dl.phi
            .iter()
            .zip(&acov[1..])
            .map(|(f, c)| f * c)
            .sum::<f64>();
    Ok((
        ArFit {
            phi: dl.phi,
            sigma2,
        },
        dl.reflection,
    ))
}

/// Yule-Walker AR(p) from biased autocovariances `acov[0..=p]` (statsmodels `method="mle"`).
pub fn yule_walker(acov: &[f64], p: usize) -> Result<ArFit, AnalysisError> {
    levinson(acov, p).map(|(fit, _)| fit)
}

/// Burg AR(p) fit (statsmodels `burg(x, order=p, demean=demean)`), `p >= 1`, `N > p`.
///
/// O(N p) time (one lag-sum pass), O(p^2) memory.
pub fn burg(x: &[f64], p: usize, demean: bool) -> Result<ArFit, AnalysisError> {
    let n = x.len();
    if p == 0 {
        return Err(AnalysisError::InvalidOption {
            name: "order",
            reason: "Burg's method needs an AR order of at least 1".to_string(),
        });
    }
    if n <= p {
        return Err(AnalysisError::TooFewSamples {
            step: "Burg AR fit",
            needed: p + 1,
            got: n,
        });
    }
    let mean = if demean { accurate_mean(x) } else { 0.0 };
    let sums = lag_product_sums(x, mean, p);
    burg_from_sums(x, mean, &sums, p)
}

/// Burg with precomputed lag-product sums `S_0..S_p` of `x - mean`.
pub(crate) fn burg_from_sums(
    x: &[f64],
    mean: f64,
    sums: &[f64],
    p: usize,
) -> Result<ArFit, AnalysisError> {
    let n = x.len();
    let y = |t: usize| x[t] - mean;
    if !sums[0].is_finite() {
        return Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: "the series contains NaN or infinite values".to_string(),
        });
    }
    // a = prediction error filter of the current order, a[0] = 1: f_t = sum_j a_j y_{t-j},
    // b_t = sum_j a_{m-j} y_{t-j}.
    let mut a = vec![1.0];
    let mut alpha = vec![0.0; p + 1];
    let mut beta = vec![0.0; p + 1];
    let mut gram = vec![0.0; (p + 1) * (p + 1)];
    // D_1 = sum_{t=1}^{N-1} y_t^2 + y_{t-1}^2
    let mut energy = 2.0 * sums[0] - y(0) * y(0) - y(n - 1) * y(n - 1);
    let mut k_last = 0.0;
    for m in 1..=p {
        if m > 1 {
            // Energy over t = m..N-1 from the previous order's (Burg identity), less the two
            // error terms that leave the range (statsmodels' recursion).
            let order = m - 1;
            let f_first: f64 = (0..=order).map(|j| a[j] * y(order - j)).sum();
            let b_last: f64 = (0..=order).map(|j| a[order - j] * y(n - 1 - j)).sum();
            energy = (1.0 - k_last * k_last) * energy - b_last * b_last - f_first * f_first;
        }
        if !(energy > 0.0 && energy.is_finite()) {
            return Err(AnalysisError::ZeroVariance);
        }
        // f^{m-1}_t = sum_i alpha_i y_{t-i}, b^{m-1}_{t-1} = sum_i beta_i y_{t-i}, i = 0..m.
        for i in 0..=m {
            alpha[i] = if i < m { a[i] } else { 0.0 };
            beta[i] = if i >= 1 { a[m - i] } else { 0.0 };
        }
        fill_gram(x, mean, sums, m, &mut gram);
        let w = m + 1;
        let mut cross = 0.0;
        for i in 0..=m {
            let mut row = 0.0;
            for j in 0..=m {
                row += gram[i * w + j] * beta[j];
            }
            cross += alpha[i] * row;
        }
        let k = 2.0 * cross / energy;
        let prev = a.clone();
        a.push(0.0);
        for i in 1..=m {
            a[i] = prev.get(i).copied().unwrap_or(0.0) - k * prev[m - i];
        }
        k_last = k;
    }
    let sigma2 = (1.0 - k_last * k_last) * energy / (2.0 * (n - p) as f64);
    let phi: Vec<f64> = a[1..].iter().map(|v| -v).collect();
    Ok(ArFit { phi, sigma2 })
}

/// `G(i,j) = sum_{t=m}^{N-1} y_{t-i} y_{t-j}` for i, j = 0..m, from the full-range lag sums
/// minus the products that fall outside `t = m..N-1`.
fn fill_gram(x: &[f64], mean: f64, sums: &[f64], m: usize, gram: &mut [f64]) {
    let n = x.len();
    let y = |t: usize| x[t] - mean;
    let w = m + 1;
    for lo in 0..=m {
        for hi in lo..=m {
            let d = hi - lo;
            let mut g = sums[d];
            // u = t - hi runs over m-hi..=N-1-hi; the full sum runs over 0..=N-1-d.
            for u in 0..m - hi {
                g -= y(u + d) * y(u);
            }
            for u in n - hi..n - d {
                g -= y(u + d) * y(u);
            }
            gram[lo * w + hi] = g;
            gram[hi * w + lo] = g;
        }
    }
}

/// The AR prediction errors `out[k] = xs[k + p] - sum_{i<p} phi_i xs[k + p - 1 - i]`
/// (`p = phi.len()`, `xs.len() = out.len() + p`): the residuals of an AR fit, and the pure
/// AR likelihood's steady-state errors. For the paper's orders (p <= 3) one pass with the
/// products subtracted in order `i = 0, 1, ...`; otherwise a copy and one pass per
/// coefficient, which subtracts in the same order, so the values are the same either way.
pub(crate) fn prediction_errors(phi: &[f64], xs: &[f64], out: &mut [f64]) {
    let p = phi.len();
    assert_eq!(xs.len(), out.len() + p, "the series reaches p samples back");
    match *phi {
        [a] => fir(&[a], xs, out),
        [a, b] => fir(&[a, b], xs, out),
        [a, b, c] => fir(&[a, b, c], xs, out),
        _ => {
            let n = out.len();
            out.copy_from_slice(&xs[p..]);
            for (i, f) in phi.iter().enumerate() {
                for (o, x) in out.iter_mut().zip(&xs[p - 1 - i..p - 1 - i + n]) {
                    *o -= f * x;
                }
            }
        }
    }
}

/// [`prediction_errors`] for a fixed order (vectorised across `k`).
#[inline(always)]
fn fir<const P: usize>(phi: &[f64; P], xs: &[f64], out: &mut [f64]) {
    for (k, o) in out.iter_mut().enumerate() {
        let w = &xs[k..k + P + 1];
        let mut e = w[P];
        for (i, f) in phi.iter().enumerate() {
            e -= f * w[P - 1 - i];
        }
        *o = e;
    }
}

/// True if all roots of `1 - sum_k phi_k z^k` lie strictly outside the unit circle.
///
/// Schur-Cohn step-down: the coefficients are reduced order by order to reflection
/// coefficients, and the polynomial is stable iff every `|k| < 1`. No root finding, so it is
/// robust for the low orders used here (and exact at the boundary up to rounding).
pub fn is_stationary(phi: &[f64]) -> bool {
    if phi.iter().any(|v| !v.is_finite()) {
        return false;
    }
    let mut a = phi.to_vec();
    let mut next = Vec::with_capacity(a.len());
    while let Some(&k) = a.last() {
        if k.abs() >= 1.0 {
            return false;
        }
        let m = a.len();
        let denom = 1.0 - k * k;
        next.clear();
        next.extend((0..m - 1).map(|j| (a[j] + k * a[m - 2 - j]) / denom));
        std::mem::swap(&mut a, &mut next);
        if a.iter().any(|v| !v.is_finite()) {
            return false;
        }
    }
    true
}

/// True if all roots of `1 + sum_k theta_k z^k` lie strictly outside the unit circle ("+" MA
/// convention), i.e. the MA part is invertible.
pub fn is_invertible(theta: &[f64]) -> bool {
    let neg: Vec<f64> = theta.iter().map(|v| -v).collect();
    is_stationary(&neg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prediction_errors_are_the_definition_to_the_bit_for_every_order() {
        let x: Vec<f64> = (0..600)
            .map(|t| ((t as f64) * 0.37).sin() * 40.0 + ((t * 7 % 13) as f64))
            .collect();
        let phi = [0.7358, 0.01263, -0.31, 0.05, -0.02];
        for p in 0..=phi.len() {
            let start = 7;
            let mut out = vec![0.0; x.len() - start];
            prediction_errors(&phi[..p], &x[start - p..], &mut out);
            for (k, got) in out.iter().enumerate() {
                let t = start + k;
                // x_t - phi_1 x_{t-1} - ..., subtracted in this order.
                let want = (0..p).fold(x[t], |e, i| e - phi[i] * x[t - 1 - i]);
                assert_eq!(got.to_bits(), want.to_bits(), "p {p} t {t}");
            }
        }
    }

    #[test]
    fn stationarity_of_known_polynomials() {
        assert!(is_stationary(&[]));
        assert!(is_stationary(&[0.5]));
        assert!(!is_stationary(&[1.0]));
        assert!(!is_stationary(&[-1.2]));
        // AR(2) triangle: phi2 + phi1 < 1, phi2 - phi1 < 1, |phi2| < 1.
        assert!(is_stationary(&[0.7358, 0.01263]));
        assert!(is_stationary(&[1.5, -0.7]));
        assert!(!is_stationary(&[0.6, 0.5]));
        assert!(!is_stationary(&[0.2, -1.01]));
        // (1 - 0.9z)(1 - 1.1z) = 1 - 2z + 0.99z^2 has a root inside.
        assert!(!is_stationary(&[2.0, -0.99]));
        // (1 - 0.5z)^3 = 1 - 1.5z + 0.75z^2 - 0.125z^3
        assert!(is_stationary(&[1.5, -0.75, 0.125]));
        assert!(is_invertible(&[0.1592]));
        assert!(!is_invertible(&[-1.0]));
        assert!(!is_invertible(&[f64::NAN]));
    }

    #[test]
    fn levinson_recovers_ar1() {
        let acov: Vec<f64> = (0..5).map(|k| 0.5f64.powi(k)).collect();
        let fit = yule_walker(&acov, 3).unwrap();
        assert!((fit.phi[0] - 0.5).abs() < 1e-15);
        assert!(fit.phi[1].abs() < 1e-15 && fit.phi[2].abs() < 1e-15);
        assert!((fit.sigma2 - 0.75).abs() < 1e-15);
    }
}
