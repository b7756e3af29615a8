//! The smoothed drift `d(t|N) = E[level(t) | y(0..N)]` of the structural model, with its
//! variance on request: what the compensation subtracts.
//!
//! Reference: Durbin & Koopman, *Time Series Analysis by State Space Methods* (2nd ed.
//! 2012), sec. 4.4.4 (state smoothing) and 4.4.3 (its variance), in the backward form of
//! de Jong (1989), which needs no inverse of `P(t)`:
//! ```text
//! r(N-1) = 0,  L(t) = T (I - K(t) Z),  r(t-1) = Z' v(t) / F(t) + L(t)' r(t)
//! alpha(t|N) = a(t) + P(t) r(t-1)
//! N(N-1) = 0,  N(t-1) = Z' Z / F(t) + L(t)' N(t) L(t),  V(t) = P(t) - P(t) N(t-1) P(t)
//! ```
//! The forward pass is [`super::filter`] with the approximate diffuse prior (variance 1e6 nm^2
//! on the drift states, statsmodels' default); the smoothed drift differs from the exact
//! diffuse one by terms of order (data variance) / 1e6.
//!
//! Contract: the samples must be finite. Complexity: O(N m^2) time (O(N m^3) with the
//! variance); memory two values per sample (the innovations, and the predicted level, which
//! becomes the smoothed one) plus `(m^2 + 2m + 1)` values per transient sample.

#![allow(clippy::needless_range_loop)]

use super::filter::{self, Initialisation, Recording, record_stride};
use super::model::StructuralStateSpace;
use crate::analysis::AnalysisError;
use crate::analysis::interrupt::{Interrupt, POLL_STRIDE};

/// The smoother's output.
#[derive(Debug, Clone)]
pub struct Smoothed {
    /// The smoothed drift `level(t|N)` per sample, nm.
    pub drift: Vec<f64>,
    /// Its variance per sample, nm^2, when asked for.
    pub drift_variance: Option<Vec<f64>>,
    /// The mean over the record of every smoothed state (level, (slope), AR states).
    pub mean_state: Vec<f64>,
    /// The log-likelihood of the forward pass (approximate diffuse initialisation).
    pub loglik: f64,
    /// Sample from which the steady-state recursion ran.
    pub converged_at: Option<usize>,
}

/// Smooths `y` under `ss`; see the module doc. Stops with `Cancelled` when `interrupt` is
/// raised (polled every [`POLL_STRIDE`] samples of each pass).
pub fn smooth(
    ss: &StructuralStateSpace,
    y: &[f64],
    with_variance: bool,
    interrupt: Interrupt,
) -> Result<Smoothed, AnalysisError> {
    let mut rec = Recording::default();
    let summary = filter::forward(
        ss,
        y,
        Initialisation::ApproximateDiffuse,
        Some(&mut rec),
        interrupt,
    )?;
    let m = ss.spec.dim();
    let d = ss.spec.drift.states();
    let n = y.len();
    let t: Vec<f64> = (0..m * m).map(|i| ss.transition[(i / m, i % m)]).collect();
    let stride = record_stride(m);
    let mut r = vec![0.0; m];
    let mut u = vec![0.0; m];
    let mut big_n = vec![0.0; m * m];
    let mut scratch = vec![0.0; m * m];
    let mut l = vec![0.0; m * m];
    let mut variance = with_variance.then(|| vec![0.0; n]);
    let mut state_sum = vec![0.0; m];
    let mut drift = std::mem::take(&mut rec.level);
    let v_all = std::mem::take(&mut rec.innovations);

    if let Some(st) = rec.steady.as_ref() {
        let mut r_sum = vec![0.0; m];
        for k in (rec.transient..n).rev() {
            if k.is_multiple_of(POLL_STRIDE) {
                interrupt.check()?;
            }
            // r(t-1) = Z' v / F + A' r(t); A = L in the steady state.
            for c in 0..m {
                u[c] = (0..m).map(|j| st.a[j * m + c] * r[j]).sum();
            }
            u[0] += v_all[k] / st.f;
            u[d] += v_all[k] / st.f;
            std::mem::swap(&mut r, &mut u);
            drift[k] += (0..m).map(|j| st.p[j] * r[j]).sum::<f64>();
            for j in 0..m {
                r_sum[j] += r[j];
            }
            if let Some(var) = variance.as_mut() {
                backward_n(&st.a, st.f, m, d, &mut big_n, &mut scratch);
                var[k] = level_variance(&st.p, &big_n, m);
            }
        }
        for i in 0..m {
            state_sum[i] += (0..m).map(|j| st.p[i * m + j] * r_sum[j]).sum::<f64>();
        }
        for i in 0..m {
            state_sum[i] += rec.steady_state_sum[i];
        }
    }
    for k in (0..rec.transient).rev() {
        if k.is_multiple_of(POLL_STRIDE) {
            interrupt.check()?;
        }
        let base = &rec.transient_records[k * stride..(k + 1) * stride];
        let (a, rest) = base.split_at(m);
        let (p, rest) = rest.split_at(m * m);
        let (gain, rest) = rest.split_at(m);
        let f = rest[0];
        // L = T (I - K Z): column c of (I - K Z) is e_c - K z_c.
        for i in 0..m {
            for c in 0..m {
                let z = if c == 0 || c == d { 1.0 } else { 0.0 };
                l[i * m + c] =
                    t[i * m + c] - (0..m).map(|j| t[i * m + j] * gain[j]).sum::<f64>() * z;
            }
        }
        for c in 0..m {
            u[c] = (0..m).map(|j| l[j * m + c] * r[j]).sum();
        }
        u[0] += v_all[k] / f;
        u[d] += v_all[k] / f;
        std::mem::swap(&mut r, &mut u);
        for i in 0..m {
            state_sum[i] += a[i] + (0..m).map(|j| p[i * m + j] * r[j]).sum::<f64>();
        }
        drift[k] = a[0] + (0..m).map(|j| p[j] * r[j]).sum::<f64>();
        if let Some(var) = variance.as_mut() {
            backward_n(&l, f, m, d, &mut big_n, &mut scratch);
            var[k] = level_variance(p, &big_n, m);
        }
    }
    let mean_state = state_sum.iter().map(|s| s / n as f64).collect();
    Ok(Smoothed {
        drift,
        drift_variance: variance,
        mean_state,
        loglik: summary.loglik,
        converged_at: summary.converged_at,
    })
}

/// `N <- Z' Z / F + L' N L`.
fn backward_n(l: &[f64], f: f64, m: usize, d: usize, big_n: &mut [f64], nl: &mut [f64]) {
    for i in 0..m {
        for c in 0..m {
            nl[i * m + c] = (0..m).map(|j| big_n[i * m + j] * l[j * m + c]).sum();
        }
    }
    for i in 0..m {
        for c in 0..m {
            let zz = if (i == 0 || i == d) && (c == 0 || c == d) {
                1.0 / f
            } else {
                0.0
            };
            big_n[i * m + c] = zz + (0..m).map(|j| l[j * m + i] * nl[j * m + c]).sum::<f64>();
        }
    }
}

/// `V[0,0] = P[0,0] - (P N P)[0,0]`.
fn level_variance(p: &[f64], big_n: &[f64], m: usize) -> f64 {
    let pn: f64 = (0..m)
        .map(|i| p[i] * (0..m).map(|j| big_n[i * m + j] * p[j]).sum::<f64>())
        .sum();
    p[0] - pn
}
