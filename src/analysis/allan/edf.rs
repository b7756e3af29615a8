//! Equivalent degrees of freedom of the Allan-family variances, by Greenhall's algorithm.
//!
//! Reference: C. A. Greenhall and W. J. Riley, "Uncertainty of stability variances based on
//! finite differences", Proc. 35th PTTI Meeting (2003); the same algorithm is in W. J. Riley,
//! NIST SP 1065 (2008), sec. 5.3, in Stable32 and in allantools' `edf_greenhall`.
//!
//! Conventions (the paper's): the variance is built from the `d`-th difference (`d = 1` first
//! difference, `d = 2` Allan, `d = 3` Hadamard) of `N` phase points at averaging factor `m`;
//! the filter factor `F` is `m` for the unmodified and `1` for the modified variances; the
//! stride factor `S` is `m` for the overlapping and `1` for the non-overlapping estimator.
//! `alpha` is the exponent of the power-law frequency spectrum `S_y(f) ~ f^alpha`
//! (2 white PM, 1 flicker PM, 0 white FM, -1 flicker FM, -2 random-walk FM, -3, -4); the
//! algorithm needs `alpha + 2 d > 1`.
//!
//! With `L = m/F + m d`, `M = 1 + floor(S (N - L) / m)` (the number of terms), `J = min(M,
//! (d + 1) S)`, `r = M / S` and `J_max = 100`:
//! - `J <= J_max`: the exact sum `BasicSum` (paper eq. 10) of squared autocovariances `sz`
//!   (eqs. 7-9), normalised by `sz(0)^2 M`;
//! - `J > J_max`, `r > d + 1`: the large-`M` fit `1/edf = (a0 - a1/r)/r` of the paper's
//!   tables 1 (modified) and 2 (unmodified), for flicker PM divided by `(b0 + b1 ln m)^2`
//!   (table 3);
//! - otherwise the same sum on a problem scaled to `J_max` terms with stride `J_max / r`.
//!
//! White PM with the unmodified variance has the closed form `1/edf = (1/M) [1 + 2 sum_{k=1}
//! ^{min(d, K-1)} (1 - k/r) C(2d, d-k)^2 / C(2d, d)^2]`, `K = ceil(r)` (the only non-zero
//! correlations of the `d`-th difference of white phase are at whole multiples of `tau`);
//! for `K > d` it is the paper's `(1/M)(a0 - a1/r)`.
//!
//! Cost: at most `J_max` evaluations of `sz`, each a fixed number of `sw` calls; memory O(1).
//!
//! Numerical note: for flicker PM and `J <= J_max` the filter factor stays finite (`F = m`)
//! and `sx` is a second difference with step `1/m`, which the paper warns loses accuracy
//! above `m ~ 1e6`; away from the origin (`|t| > 1000/m`) `sx` is therefore taken from its
//! Taylor expansion instead.

use crate::analysis::AnalysisError;

/// Largest number of lags summed exactly (the paper's `J_max`).
const J_MAX: f64 = 100.0;

/// Equivalent degrees of freedom of a `d`-difference variance (Greenhall & Riley 2003).
///
/// `n_phase` is the number of phase points (for frequency data, one more than the number of
/// frequency values). Returns an error for `d` outside 1..=3, `alpha` outside -4..=2 or with
/// `alpha + 2 d <= 1`, `m == 0`, or a record too short to hold one term.
pub fn greenhall_edf(
    alpha: i32,
    d: u32,
    m: usize,
    n_phase: usize,
    overlapping: bool,
    modified: bool,
) -> Result<f64, AnalysisError> {
    if !(1..=3).contains(&d) {
        return Err(AnalysisError::InvalidOption {
            name: "d",
            reason: format!("difference order must be 1, 2 or 3, got {d}"),
        });
    }
    if !(-4..=2).contains(&alpha) || alpha + 2 * d as i32 <= 1 {
        return Err(AnalysisError::InvalidOption {
            name: "alpha",
            reason: format!(
                "noise exponent {alpha} is outside -4..=2 or gives alpha + 2d <= 1 for d = {d}"
            ),
        });
    }
    if m == 0 {
        return Err(AnalysisError::InvalidOption {
            name: "m",
            reason: "averaging factor must be at least 1".into(),
        });
    }
    let mf = m as f64;
    let df = f64::from(d);
    let nf = n_phase as f64;
    let f = if modified { 1.0 } else { mf };
    let s = if overlapping { mf } else { 1.0 };
    let l = mf / f + mf * df;
    if nf < l {
        return Err(AnalysisError::TooFewSamples {
            step: "Greenhall EDF",
            needed: l.ceil() as usize,
            got: n_phase,
        });
    }
    let big_m = 1.0 + (s * (nf - l) / mf).floor();
    let j = big_m.min((df + 1.0) * s);
    let r = big_m / s;

    let inv_edf = if modified {
        // Case 1: modified variances, every alpha.
        if j <= J_MAX {
            basic_sum(j, big_m, s, 1.0, alpha, d) / (sz(0.0, 1.0, alpha, d).powi(2) * big_m)
        } else if r > df + 1.0 {
            let (a0, a1) = table1(alpha, d);
            (a0 - a1 / r) / r
        } else {
            let m_prime = J_MAX / r;
            basic_sum(J_MAX, J_MAX, m_prime, 1.0, alpha, d)
                / (sz(0.0, 1.0, alpha, d).powi(2) * J_MAX)
        }
    } else if alpha <= 0 {
        // Case 2: unmodified variances, alpha <= 0.
        if j <= J_MAX {
            let m_prime = if mf * (df + 1.0) <= J_MAX {
                mf
            } else {
                f64::INFINITY
            };
            basic_sum(j, big_m, s, m_prime, alpha, d) / (sz(0.0, m_prime, alpha, d).powi(2) * big_m)
        } else if r > df + 1.0 {
            let (a0, a1) = table2(alpha, d);
            (a0 - a1 / r) / r
        } else {
            let m_prime = J_MAX / r;
            basic_sum(J_MAX, J_MAX, m_prime, f64::INFINITY, alpha, d)
                / (sz(0.0, f64::INFINITY, alpha, d).powi(2) * J_MAX)
        }
    } else if alpha == 1 {
        // Case 3: unmodified variances, flicker PM.
        if j <= J_MAX {
            basic_sum(j, big_m, s, mf, 1, d) / (sz(0.0, mf, 1, d).powi(2) * big_m)
        } else if r > df + 1.0 {
            let (a0, a1) = table2(1, d);
            let (b0, b1) = table3(d);
            (a0 - a1 / r) / ((b0 + b1 * mf.ln()).powi(2) * r)
        } else {
            // As in allantools: the scaled problem takes m' as stride and filter factor, the
            // normalisation keeps the large-m form of sz(0) at the true m.
            let m_prime = J_MAX / r;
            let (b0, b1) = table3(d);
            basic_sum(J_MAX, J_MAX, m_prime, m_prime, 1, d) / ((b0 + b1 * mf.ln()).powi(2) * J_MAX)
        }
    } else {
        // Case 4: unmodified variances, white PM (closed form, see module doc).
        white_pm_unmodified(d, big_m, r)
    };
    Ok(1.0 / inv_edf)
}

/// `1/edf` for white PM and an unmodified variance: only lags that are whole multiples of
/// tau correlate, with correlation `C(2d, d-k)/C(2d, d)`.
fn white_pm_unmodified(d: u32, big_m: f64, r: f64) -> f64 {
    let center = binomial(2 * d, d);
    let k_max = (r.ceil() as u32).saturating_sub(1).min(d);
    let mut sum = 1.0;
    for k in 1..=k_max {
        let rho = binomial(2 * d, d - k) / center;
        sum += 2.0 * (1.0 - f64::from(k) / r) * rho * rho;
    }
    sum / big_m
}

fn binomial(n: u32, k: u32) -> f64 {
    (0..k).fold(1.0, |acc, i| acc * f64::from(n - i) / f64::from(i + 1))
}

/// Paper eq. 10: `sz(0)^2 + (1 - J/M) sz(J/S)^2 + 2 sum_{j=1}^{J-1} (1 - j/M) sz(j/S)^2`.
fn basic_sum(j: f64, big_m: f64, s: f64, f: f64, alpha: i32, d: u32) -> f64 {
    let mut sum = sz(0.0, f, alpha, d).powi(2) + (1.0 - j / big_m) * sz(j / s, f, alpha, d).powi(2);
    let j_last = j as u64;
    for jj in 1..j_last {
        let jf = jj as f64;
        sum += 2.0 * (1.0 - jf / big_m) * sz(jf / s, f, alpha, d).powi(2);
    }
    sum
}

/// Paper eq. 9: the `d`-th central difference (unit step) of `sx`.
fn sz(t: f64, f: f64, alpha: i32, d: u32) -> f64 {
    let x = |u: f64| sx(u, f, alpha);
    match d {
        1 => 2.0 * x(t) - x(t - 1.0) - x(t + 1.0),
        2 => 6.0 * x(t) - 4.0 * (x(t - 1.0) + x(t + 1.0)) + x(t - 2.0) + x(t + 2.0),
        _ => {
            20.0 * x(t) - 15.0 * (x(t - 1.0) + x(t + 1.0)) + 6.0 * (x(t - 2.0) + x(t + 2.0))
                - x(t - 3.0)
                - x(t + 3.0)
        }
    }
}

/// Paper eq. 8: the averaging filter's second difference (step `1/F`, scaled by `F^2`);
/// `F = inf` is the limit `sw(t, alpha + 2)`.
fn sx(t: f64, f: f64, alpha: i32) -> f64 {
    if f.is_infinite() {
        return sw(t, alpha + 2);
    }
    let h = 1.0 / f;
    if alpha == 1 && t.abs() > 1000.0 * h {
        // Flicker PM keeps F = m finite, and for large m the difference below cancels (the
        // paper's m < 1e6 caveat). With sw = t^2 ln|t| its Taylor expansion is
        // -(sw'' + h^2 sw''''/12 + ...) = -(2 ln|t| + 3) + h^2 / (6 t^2), with a relative
        // truncation error below 1e-12 here.
        return -(2.0 * t.abs().ln() + 3.0) + h * h / (6.0 * t * t);
    }
    f * f * (2.0 * sw(t, alpha) - sw(t - h, alpha) - sw(t + h, alpha))
}

/// Paper eq. 7: the generalised autocovariance of phase for `S_y ~ f^alpha`. The overall sign
/// of each branch cancels in the EDF (which is a ratio of squares), so the signs used here
/// are the paper's only up to that factor.
fn sw(t: f64, alpha: i32) -> f64 {
    let a = t.abs();
    let t_log = |p: i32| if a == 0.0 { 0.0 } else { a.powi(p) * a.ln() };
    match alpha {
        2 => -a,
        1 => t_log(2),
        0 => a.powi(3),
        -1 => -t_log(4),
        -2 => -a.powi(5),
        -3 => t_log(6),
        // -4; the callers only ever pass -4..=2 (alpha, or alpha + 2 with alpha <= 0).
        _ => a.powi(7),
    }
}

/// Greenhall & Riley 2003 table 1 (modified variances): `(a0, a1)` by alpha and d.
fn table1(alpha: i32, d: u32) -> (f64, f64) {
    const T: [[(f64, f64); 3]; 7] = [
        [
            (2.0 / 3.0, 1.0 / 3.0),
            (7.0 / 9.0, 1.0 / 2.0),
            (22.0 / 25.0, 2.0 / 3.0),
        ],
        [(0.840, 0.345), (0.997, 0.616), (1.141, 0.843)],
        [(1.079, 0.368), (1.033, 0.607), (1.184, 0.848)],
        [(f64::NAN, f64::NAN), (1.048, 0.534), (1.180, 0.816)],
        [(f64::NAN, f64::NAN), (1.302, 0.535), (1.175, 0.777)],
        [(f64::NAN, f64::NAN), (f64::NAN, f64::NAN), (1.194, 0.703)],
        [(f64::NAN, f64::NAN), (f64::NAN, f64::NAN), (1.489, 0.702)],
    ];
    T[(2 - alpha) as usize][(d - 1) as usize]
}

/// Greenhall & Riley 2003 table 2 (unmodified variances): `(a0, a1)` by alpha and d.
fn table2(alpha: i32, d: u32) -> (f64, f64) {
    const T: [[(f64, f64); 3]; 7] = [
        [
            (3.0 / 2.0, 1.0 / 2.0),
            (35.0 / 18.0, 1.0),
            (231.0 / 100.0, 3.0 / 2.0),
        ],
        [(78.6, 25.2), (790.0, 410.0), (9950.0, 6520.0)],
        [
            (2.0 / 3.0, 1.0 / 6.0),
            (2.0 / 3.0, 1.0 / 3.0),
            (7.0 / 9.0, 1.0 / 2.0),
        ],
        [(f64::NAN, f64::NAN), (0.852, 0.375), (0.997, 0.617)],
        [(f64::NAN, f64::NAN), (1.079, 0.368), (1.033, 0.607)],
        [(f64::NAN, f64::NAN), (f64::NAN, f64::NAN), (1.053, 0.553)],
        [(f64::NAN, f64::NAN), (f64::NAN, f64::NAN), (1.302, 0.535)],
    ];
    T[(2 - alpha) as usize][(d - 1) as usize]
}

/// Greenhall & Riley 2003 table 3: `sz(0, m, 1, d) ~ b0 + b1 ln m` for flicker PM.
fn table3(d: u32) -> (f64, f64) {
    match d {
        1 => (6.0, 4.0),
        2 => (15.23, 12.0),
        _ => (47.8, 40.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The flicker-PM expansion of `sx` joins the direct difference where both are accurate.
    #[test]
    fn flicker_pm_sx_expansion_matches_the_difference() {
        for &(t, f) in &[(1.0, 2000.0), (2.5, 1500.0), (-3.0, 4000.0), (0.9, 1200.0)] {
            let h = 1.0 / f;
            let direct = f * f * (2.0 * sw(t, 1) - sw(t - h, 1) - sw(t + h, 1));
            let series = sx(t, f, 1);
            assert!(
                (direct - series).abs() <= 1e-7 * series.abs(),
                "t {t}, F {f}: {direct} vs {series}"
            );
        }
    }

    /// Large averaging factors with few terms stay finite and positive for every alpha.
    #[test]
    fn edf_is_finite_for_large_m() {
        for alpha in -2..=2 {
            for &(m, n) in &[
                (3_000_000usize, 6_000_050usize),
                (2_000_000, 10_000_000),
                (1, 3),
            ] {
                let edf = greenhall_edf(alpha, 2, m, n, true, false).unwrap();
                assert!(
                    edf.is_finite() && edf > 0.0,
                    "alpha {alpha} m {m} n {n}: {edf}"
                );
            }
        }
    }
}
