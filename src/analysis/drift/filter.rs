//! The Kalman filter of the structural drift model: the exact Gaussian log-likelihood and the
//! forward pass the smoother runs on.
//!
//! Reference: Durbin & Koopman, *Time Series Analysis by State Space Methods* (2nd ed.
//! 2012): the filter of sec. 4.3.2, the exact initial (diffuse) filter of sec. 5.2 in its
//! univariate form (Koopman 1997), the diffuse log-likelihood of sec. 7.2.2
//! (`-0.5 (ln 2 pi + ln F_inf)` for a step with `F_inf > 0`, the usual term otherwise), and
//! the steady state of sec. 4.3.4.
//!
//! Per sample, from the prediction `a(t), P(t)`:
//! ```text
//! v = y - Z a      F = Z P Z' + H      K = P Z' / F
//! a(t|t) = a + K v                     P(t|t) = P - K F K'
//! a(t+1) = T a(t|t)                    P(t+1) = T P(t|t) T' + Q
//! ln L  += -0.5 (ln 2 pi + ln F + v^2 / F)
//! ```
//! Two initialisations of the diffuse drift states ([`Initialisation`]): exact diffuse (the
//! filter of sec. 5.2 on `P_inf` and `P_star` until `P_inf` vanishes, one step per drift
//! state here), or approximate diffuse (prior variance 1e6 nm^2 on them, statsmodels'
//! default, with the first `d` terms left out of the sum, `d` the number of drift states, as
//! statsmodels' `loglikelihood_burn`).
//!
//! The covariance recursion of a time-invariant model converges (Harvey 1989, sec. 3.3.4);
//! once `K` and `F` have stopped changing to the relative tolerance 1e-14 (the test of
//! `kalman/filter.rs`: the distance left, estimated from the observed rate of change, below
//! the tolerance on 3 consecutive samples), each sample is `a(t+1) = A a(t) + b y(t)` with
//! `A = T (I - K Z)`, `b = T K`, and the log-likelihood a sum of squared innovations.
//!
//! Contract: the samples must be finite. Complexity: O(m^3) per sample during the
//! transient, O(m^2) after; memory O(m^2), plus `(m^2 + 2m + 1)` values per transient sample
//! and two per sample when recording for the smoother.

// Matrix code indexes rows and columns explicitly; iterator chains would hide the formulas.
#![allow(clippy::needless_range_loop)]

use serde::{Deserialize, Serialize};

use super::model::StructuralStateSpace;
use crate::analysis::AnalysisError;
use crate::analysis::interrupt::{Interrupt, POLL_STRIDE};

/// ln(2 pi).
const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Prior variance of the drift states under [`Initialisation::ApproximateDiffuse`], nm^2.
pub const APPROXIMATE_DIFFUSE_VARIANCE: f64 = 1e6;

/// Relative tolerance of the switch to the steady state.
const CONVERGENCE_TOLERANCE: f64 = 1e-14;

/// How the diffuse drift states enter the likelihood.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Initialisation {
    /// The exact diffuse filter (Durbin & Koopman 2012, sec. 5.2); statsmodels'
    /// `use_exact_diffuse=True`.
    #[default]
    ExactDiffuse,
    /// Prior variance 1e6 nm^2 on the drift states, the first d terms left out; statsmodels'
    /// default.
    ApproximateDiffuse,
}

/// What the smoother needs from the forward pass.
#[derive(Debug, Default)]
pub(crate) struct Recording {
    /// Innovation v(t) for every sample.
    pub innovations: Vec<f64>,
    /// The predicted level `a(t)[0]` for every sample.
    pub level: Vec<f64>,
    /// Per transient sample t (t < `transient`): `a(t)`, `P(t)` (row-major), `K(t)`, `F(t)`.
    pub transient_records: Vec<f64>,
    /// The transient samples recorded.
    pub transient: usize,
    /// The steady state, if reached.
    pub steady: Option<Steady>,
    /// Sum of the predicted states `a(t)` over the steady-state samples.
    pub steady_state_sum: Vec<f64>,
}

/// Record stride of [`Recording::transient_records`] for state dimension m.
pub(crate) fn record_stride(m: usize) -> usize {
    m * m + 2 * m + 1
}

/// The constant quantities of the steady state.
#[derive(Debug, Clone)]
pub(crate) struct Steady {
    /// `A = T (I - K Z)`, row-major.
    pub a: Vec<f64>,
    /// `b = T K`.
    pub b: Vec<f64>,
    /// `P(t)`, row-major.
    pub p: Vec<f64>,
    pub f: f64,
}

/// The result of a forward pass.
#[derive(Debug, Clone, Copy)]
pub struct FilterSummary {
    /// The log-likelihood under the initialisation used.
    pub loglik: f64,
    /// Sample from which the steady-state recursion ran.
    pub converged_at: Option<usize>,
}

/// The exact Gaussian log-likelihood of `y` under `ss`; see the module doc.
pub fn loglik(
    ss: &StructuralStateSpace,
    y: &[f64],
    init: Initialisation,
) -> Result<FilterSummary, AnalysisError> {
    forward(ss, y, init, None, Interrupt::NEVER)
}

/// [`loglik`], stopping with `Cancelled` when `interrupt` is raised (polled every
/// [`POLL_STRIDE`] samples).
pub fn loglik_interruptible(
    ss: &StructuralStateSpace,
    y: &[f64],
    init: Initialisation,
    interrupt: Interrupt,
) -> Result<FilterSummary, AnalysisError> {
    forward(ss, y, init, None, interrupt)
}

/// The forward pass; fills `rec` when given (approximate diffuse initialisation only);
/// polls `interrupt` every [`POLL_STRIDE`] samples.
pub(crate) fn forward(
    ss: &StructuralStateSpace,
    y: &[f64],
    init: Initialisation,
    mut rec: Option<&mut Recording>,
    interrupt: Interrupt,
) -> Result<FilterSummary, AnalysisError> {
    interrupt.check()?;
    if let Some(k) = y.iter().position(|v| !v.is_finite()) {
        return Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: format!("sample {k} is not finite"),
        });
    }
    let m = ss.spec.dim();
    let d = ss.spec.drift.states();
    let flat = |mat: &nalgebra::DMatrix<f64>| -> Vec<f64> {
        (0..m * m).map(|i| mat[(i / m, i % m)]).collect()
    };
    let t = flat(&ss.transition);
    let q = flat(&ss.state_noise_covariance);
    let h = ss.measurement_variance;
    let mut a = vec![0.0; m];
    let mut p = flat(&ss.p_star);
    let mut start = 0;
    let mut ll = 0.0;
    let mut burn = 0;
    match init {
        Initialisation::ExactDiffuse => {
            if rec.is_some() {
                return Err(AnalysisError::InvalidOption {
                    name: "initialisation",
                    reason: "the smoother runs on the approximate diffuse prior".into(),
                });
            }
            let mut p_inf = flat(&ss.p_inf);
            while start < y.len() && p_inf.iter().any(|v| v.abs() > 1e-10) {
                ll += diffuse_step(&t, &q, h, d, &mut a, &mut p, &mut p_inf, y[start]);
                start += 1;
            }
        }
        Initialisation::ApproximateDiffuse => {
            for i in 0..d {
                p[i * m + i] += APPROXIMATE_DIFFUSE_VARIANCE;
            }
            burn = d;
        }
    }
    if let Some(r) = rec.as_deref_mut() {
        r.innovations = vec![0.0; y.len()];
        r.level = vec![0.0; y.len()];
        r.transient_records.clear();
        r.steady_state_sum = vec![0.0; m];
    }

    let mut monitor = Monitor::default();
    let mut k = vec![0.0; m];
    let mut k_prev = vec![0.0; m];
    let mut f_prev = f64::NAN;
    let mut tp = vec![0.0; m * m];
    let mut att = vec![0.0; m];
    let mut converged_at = None;
    let mut i = start;
    if m == 2 && d == 1 && rec.is_none() {
        let phi = t[3];
        let (k0, k1, at) = transient_level_ar1(
            phi, q[0], q[3], h, burn, y, &mut i, &mut a, &mut p, &mut ll, interrupt,
        )?;
        k[0] = k0;
        k[1] = k1;
        converged_at = at;
    }
    while converged_at.is_none() && i < y.len() {
        if i.is_multiple_of(POLL_STRIDE) {
            interrupt.check()?;
        }
        // P Z' = column 0 + column d (Z has ones there).
        for r in 0..m {
            k[r] = p[r * m] + p[r * m + d];
        }
        let f = k[0] + k[d] + h;
        if !(f > 0.0 && f.is_finite()) {
            return Err(degenerate(i));
        }
        let v = y[i] - a[0] - a[d];
        if i >= burn {
            ll -= 0.5 * (LN_2PI + f.ln() + v * v / f);
        }
        if let Some(r) = rec.as_deref_mut() {
            r.innovations[i] = v;
            r.level[i] = a[0];
            r.transient_records.extend_from_slice(&a);
            r.transient_records.extend_from_slice(&p);
        }
        // P(t|t) = P - M M' / F with M = P Z'; then K = M / F.
        for r in 0..m {
            for c in 0..m {
                p[r * m + c] -= k[r] * k[c] / f;
            }
        }
        for r in 0..m {
            k[r] /= f;
            att[r] = a[r] + k[r] * v;
        }
        if let Some(r) = rec.as_deref_mut() {
            r.transient_records.extend_from_slice(&k);
            r.transient_records.push(f);
            r.transient = i + 1;
        }
        predict(&t, &q, m, &att, &mut a, &mut p, &mut tp);
        i += 1;
        if monitor.converged(&k, &k_prev, f, f_prev) {
            converged_at = Some(i);
            break;
        }
        k_prev.copy_from_slice(&k);
        f_prev = f;
    }
    if let Some(at) = converged_at {
        let f = p[0] + p[d] + p[d * m] + p[d * m + d] + h;
        let steady = steady_state(&t, &k, &p, f, m, d);
        ll += steady_loglik(
            &steady,
            &mut a,
            &y[at..],
            m,
            d,
            rec.as_deref_mut(),
            at,
            interrupt,
        )?;
        if let Some(r) = rec {
            r.steady = Some(steady);
        }
    }
    Ok(FilterSummary {
        loglik: ll,
        converged_at,
    })
}

/// The transient of the level + AR(1) model on scalars (the covariance recursion of the
/// general loop with `T = diag(1, phi)`, `Q = diag(q_level, q_ar)`, `Z = [1, 1]`), from sample
/// `*i`; the logarithms of F are summed as logarithms of running products. Returns the last
/// update gain and the sample where the gain converged, if it did.
#[allow(clippy::too_many_arguments)]
fn transient_level_ar1(
    phi: f64,
    q_level: f64,
    q_ar: f64,
    h: f64,
    burn: usize,
    y: &[f64],
    i: &mut usize,
    a: &mut [f64],
    p: &mut [f64],
    ll: &mut f64,
    interrupt: Interrupt,
) -> Result<(f64, f64, Option<usize>), AnalysisError> {
    let (mut a0, mut a1) = (a[0], a[1]);
    let (mut p00, mut p01, mut p11) = (p[0], p[1], p[3]);
    let mut monitor = Monitor::default();
    let (mut k_prev, mut f_prev) = ([0.0; 2], f64::NAN);
    let (mut k0, mut k1) = (0.0, 0.0);
    let (mut log_f, mut product, mut ssq, mut counted) = (0.0, 1.0_f64, 0.0, 0usize);
    let mut converged = None;
    while *i < y.len() {
        if (*i).is_multiple_of(POLL_STRIDE) {
            interrupt.check()?;
        }
        let m0 = p00 + p01;
        let m1 = p01 + p11;
        let f = m0 + m1 + h;
        if !(f > 0.0 && f.is_finite()) {
            return Err(degenerate(*i));
        }
        let v = y[*i] - a0 - a1;
        if *i >= burn {
            product *= f;
            if !(1e-200..=1e200).contains(&product) {
                log_f += product.ln();
                product = 1.0;
            }
            ssq += v * v / f;
            counted += 1;
        }
        k0 = m0 / f;
        k1 = m1 / f;
        a0 += k0 * v;
        a1 = phi * (a1 + k1 * v);
        p00 = p00 - m0 * k0 + q_level;
        p01 = phi * (p01 - m0 * k1);
        p11 = phi * phi * (p11 - m1 * k1) + q_ar;
        *i += 1;
        if monitor.converged(&[k0, k1], &k_prev, f, f_prev) {
            converged = Some(*i);
            break;
        }
        k_prev = [k0, k1];
        f_prev = f;
    }
    log_f += product.ln();
    *ll -= 0.5 * (counted as f64 * LN_2PI + log_f + ssq);
    a[0] = a0;
    a[1] = a1;
    p.copy_from_slice(&[p00, p01, p01, p11]);
    Ok((k0, k1, converged))
}

/// `a = T att`, `P = T P T' + Q`.
fn predict(
    t: &[f64],
    q: &[f64],
    m: usize,
    att: &[f64],
    a: &mut [f64],
    p: &mut [f64],
    tp: &mut [f64],
) {
    for r in 0..m {
        a[r] = (0..m).map(|c| t[r * m + c] * att[c]).sum();
    }
    for r in 0..m {
        for c in 0..m {
            tp[r * m + c] = (0..m).map(|j| t[r * m + j] * p[j * m + c]).sum();
        }
    }
    for r in 0..m {
        for c in 0..m {
            p[r * m + c] = (0..m).map(|j| tp[r * m + j] * t[c * m + j]).sum::<f64>() + q[r * m + c];
        }
    }
    // Keep P exactly symmetric.
    for r in 0..m {
        for c in 0..r {
            let s = 0.5 * (p[r * m + c] + p[c * m + r]);
            p[r * m + c] = s;
            p[c * m + r] = s;
        }
    }
}

/// One step of the exact diffuse filter (Durbin & Koopman 2012, sec. 5.2.1, univariate);
/// returns its log-likelihood term.
#[allow(clippy::too_many_arguments)]
fn diffuse_step(
    t: &[f64],
    q: &[f64],
    h: f64,
    d: usize,
    a: &mut [f64],
    p_star: &mut [f64],
    p_inf: &mut [f64],
    y: f64,
) -> f64 {
    let m = a.len();
    let m_inf: Vec<f64> = (0..m).map(|r| p_inf[r * m] + p_inf[r * m + d]).collect();
    let m_star: Vec<f64> = (0..m).map(|r| p_star[r * m] + p_star[r * m + d]).collect();
    let f_inf = m_inf[0] + m_inf[d];
    let f_star = m_star[0] + m_star[d] + h;
    let v = y - a[0] - a[d];
    let mut att = a.to_vec();
    let term = if f_inf > 1e-10 {
        for r in 0..m {
            att[r] += m_inf[r] * v / f_inf;
        }
        for r in 0..m {
            for c in 0..m {
                let (i, j) = (m_inf[r], m_inf[c]);
                p_star[r * m + c] +=
                    i * j * f_star / (f_inf * f_inf) - (m_star[r] * j + i * m_star[c]) / f_inf;
                p_inf[r * m + c] -= i * j / f_inf;
            }
        }
        -0.5 * (LN_2PI + f_inf.ln())
    } else {
        for r in 0..m {
            att[r] += m_star[r] * v / f_star;
        }
        for r in 0..m {
            for c in 0..m {
                p_star[r * m + c] -= m_star[r] * m_star[c] / f_star;
            }
        }
        -0.5 * (LN_2PI + f_star.ln() + v * v / f_star)
    };
    let mut tp = vec![0.0; m * m];
    let zero = vec![0.0; m * m];
    let mut scratch = vec![0.0; m];
    predict(t, &zero, m, &att, &mut scratch, p_inf, &mut tp);
    predict(t, q, m, &att, a, p_star, &mut tp);
    term
}

/// The steady state's `A = T (I - K Z)` and `b = T K`.
fn steady_state(t: &[f64], k: &[f64], p: &[f64], f: f64, m: usize, d: usize) -> Steady {
    let mut a = vec![0.0; m * m];
    let mut b = vec![0.0; m];
    for r in 0..m {
        b[r] = (0..m).map(|j| t[r * m + j] * k[j]).sum();
        for c in 0..m {
            let z = if c == 0 || c == d { 1.0 } else { 0.0 };
            a[r * m + c] = t[r * m + c] - b[r] * z;
        }
    }
    Steady {
        a,
        b,
        p: p.to_vec(),
        f,
    }
}

/// The log-likelihood of the samples filtered in the steady state, from the prediction `a`.
#[allow(clippy::too_many_arguments)]
fn steady_loglik(
    s: &Steady,
    a: &mut [f64],
    y: &[f64],
    m: usize,
    d: usize,
    rec: Option<&mut Recording>,
    offset: usize,
    interrupt: Interrupt,
) -> Result<f64, AnalysisError> {
    let ssq = match (m, rec) {
        (2, None) if d == 1 => {
            // Chunks of a multiple of four samples carry the four partial sums across, so
            // the sum is the one a single call would give.
            let mut acc = [0.0_f64; 4];
            for chunk in y.chunks(POLL_STRIDE) {
                interrupt.check()?;
                steady_ssq_level_ar1(s, a, chunk, &mut acc);
            }
            acc.iter().sum()
        }
        (_, rec) => {
            let mut ssq = 0.0;
            let mut next = vec![0.0; m];
            let mut rec = rec;
            for (i, &yi) in y.iter().enumerate() {
                if i.is_multiple_of(POLL_STRIDE) {
                    interrupt.check()?;
                }
                let v = yi - a[0] - a[d];
                ssq += v * v;
                if let Some(r) = rec.as_deref_mut() {
                    r.innovations[offset + i] = v;
                    r.level[offset + i] = a[0];
                    for (sum, &state) in r.steady_state_sum.iter_mut().zip(a.iter()) {
                        *sum += state;
                    }
                }
                for r in 0..m {
                    next[r] = (0..m).map(|c| s.a[r * m + c] * a[c]).sum::<f64>() + s.b[r] * yi;
                }
                a.copy_from_slice(&next);
            }
            ssq
        }
    };
    Ok(-0.5 * (y.len() as f64 * (LN_2PI + s.f.ln()) + ssq / s.f))
}

/// The steady-state sum of squared innovations of the level + AR(1) model, the common case,
/// on scalars, added to `acc`; four partial sums keep the additions off the recursion's
/// critical path. Only the last chunk of a record may have a length not a multiple of four.
fn steady_ssq_level_ar1(s: &Steady, a: &mut [f64], y: &[f64], acc: &mut [f64; 4]) {
    let (a00, a01, a10, a11) = (s.a[0], s.a[1], s.a[2], s.a[3]);
    let (b0, b1) = (s.b[0], s.b[1]);
    let (mut s0, mut s1) = (a[0], a[1]);
    let mut chunks = y.chunks_exact(4);
    for c in &mut chunks {
        for (lane, &yi) in c.iter().enumerate() {
            let v = yi - s0 - s1;
            acc[lane] += v * v;
            let n0 = a00 * s0 + a01 * s1 + b0 * yi;
            let n1 = a10 * s0 + a11 * s1 + b1 * yi;
            s0 = n0;
            s1 = n1;
        }
    }
    for &yi in chunks.remainder() {
        let v = yi - s0 - s1;
        acc[0] += v * v;
        let n0 = a00 * s0 + a01 * s1 + b0 * yi;
        let n1 = a10 * s0 + a11 * s1 + b1 * yi;
        s0 = n0;
        s1 = n1;
    }
    a[0] = s0;
    a[1] = s1;
}

fn degenerate(i: usize) -> AnalysisError {
    AnalysisError::UnusableModel {
        model: "structural drift model".into(),
        reason: format!("the innovation variance is not positive at sample {i}"),
    }
}

/// The convergence test of the gain (see the module doc).
#[derive(Debug, Default)]
struct Monitor {
    prev_change: f64,
    passes: usize,
}

impl Monitor {
    fn converged(&mut self, k: &[f64], k_prev: &[f64], f: f64, f_prev: f64) -> bool {
        if !f_prev.is_finite() {
            return false;
        }
        let scale = k.iter().fold(0.0_f64, |s, v| s.max(v.abs()));
        let dk = k
            .iter()
            .zip(k_prev)
            .fold(0.0_f64, |s, (a, b)| s.max((a - b).abs()));
        let change = (dk / scale.max(f64::MIN_POSITIVE)).max(((f - f_prev) / f).abs());
        let rate = change / self.prev_change;
        let left = if change == 0.0 {
            0.0
        } else if rate < 1.0 {
            change / (1.0 - rate)
        } else {
            f64::INFINITY
        };
        self.prev_change = change;
        if left < CONVERGENCE_TOLERANCE {
            self.passes += 1;
        } else {
            self.passes = 0;
        }
        self.passes >= 3
    }
}
