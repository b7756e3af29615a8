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
//! [`logliks`] evaluates several models of one record (the points of a numerical derivative
//! or a line search) side by side: the steady-state recursion of one model waits on its own
//! previous state, so interleaving independent models keeps the arithmetic units busy, and
//! two threads take half the models each. The drift-free model (drift variances 0, whose
//! gain never converges) goes to the augmented filter of `fixed_drift.rs` under the exact
//! diffuse initialisation.
//!
//! Contract: the samples must be finite. Complexity: O(m^3) per sample during the
//! transient, O(m^2) after; memory O(m^2), plus `(m^2 + 2m + 1)` values per transient sample
//! and two per sample when recording for the smoother.

// Matrix code indexes rows and columns explicitly; iterator chains would hide the formulas.
#![allow(clippy::needless_range_loop)]

use serde::{Deserialize, Serialize};

use super::fixed_drift;
use super::model::StructuralStateSpace;
use crate::analysis::AnalysisError;
use crate::analysis::interrupt::{Interrupt, POLL_STRIDE};

/// ln(2 pi).
pub(super) const LN_2PI: f64 = 1.837_877_066_409_345_5;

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
    /// The gain `K = P Z' / F`.
    pub k: Vec<f64>,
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
    rec: Option<&mut Recording>,
    interrupt: Interrupt,
) -> Result<FilterSummary, AnalysisError> {
    check_finite(y)?;
    forward_finite(ss, y, init, rec, interrupt)
}

/// [`forward`] of samples the caller has checked to be finite (the fit checks its record once,
/// not at every evaluation).
pub(crate) fn forward_finite(
    ss: &StructuralStateSpace,
    y: &[f64],
    init: Initialisation,
    mut rec: Option<&mut Recording>,
    interrupt: Interrupt,
) -> Result<FilterSummary, AnalysisError> {
    if rec.is_none() && init == Initialisation::ExactDiffuse && fixed_drift::applies(ss) {
        let (loglik, converged_at) = fixed_drift::loglik(ss, y, interrupt)?;
        return Ok(FilterSummary {
            loglik,
            converged_at,
        });
    }
    let m = ss.spec.dim();
    let d = ss.spec.drift.states();
    let mut tr = transient(ss, y, init, rec.as_deref_mut(), interrupt)?;
    if let (Some(at), Some(steady)) = (tr.converged_at, tr.steady.take()) {
        tr.loglik += steady_loglik(
            &steady,
            &mut tr.a,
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
        loglik: tr.loglik,
        converged_at: tr.converged_at,
    })
}

/// The filtered drift of every sample, from the batch forward pass.
#[derive(Debug, Clone)]
pub struct FilteredDrift {
    /// `E[level(t) | y(0..=t)]`, nm.
    pub drift: Vec<f64>,
    /// Its variance `P(t|t)[0][0]`, nm^2.
    pub variance: Vec<f64>,
    /// Sample from which the steady-state recursion ran.
    pub converged_at: Option<usize>,
}

/// The filtered drift `a(t|t)[0] = a(t)[0] + K(t)[0] v(t)` of every sample of `y` under `ss`
/// with the approximate diffuse prior (the smoother's forward pass, from its recording), and
/// its variance. Memory: four values per sample. Polls `interrupt` every [`POLL_STRIDE`]
/// samples.
pub fn filtered_drift(
    ss: &StructuralStateSpace,
    y: &[f64],
    interrupt: Interrupt,
) -> Result<FilteredDrift, AnalysisError> {
    let mut rec = Recording::default();
    let summary = forward(
        ss,
        y,
        Initialisation::ApproximateDiffuse,
        Some(&mut rec),
        interrupt,
    )?;
    let m = ss.spec.dim();
    let d = ss.spec.drift.states();
    let stride = record_stride(m);
    let mut drift = std::mem::take(&mut rec.level);
    let mut variance = vec![0.0; y.len()];
    let steady = rec
        .steady
        .as_ref()
        .map(|s| (s.k[0], steady_level_variance(s, d)));
    for (t, (level, var)) in drift.iter_mut().zip(variance.iter_mut()).enumerate() {
        let (k0, v0) = if t < rec.transient {
            let r = &rec.transient_records[t * stride..(t + 1) * stride];
            let p = &r[m..m + m * m];
            let f = r[stride - 1];
            let m0 = p[0] + p[d];
            (r[m + m * m], p[0] - m0 * m0 / f)
        } else {
            steady.unwrap_or((f64::NAN, f64::NAN))
        };
        *level += k0 * rec.innovations[t];
        *var = v0;
    }
    Ok(FilteredDrift {
        drift,
        variance,
        converged_at: summary.converged_at,
    })
}

/// The filtered variance of the level in the steady state, `P[0][0] - (P Z')[0]^2 / F`.
pub(super) fn steady_level_variance(s: &Steady, d: usize) -> f64 {
    let m0 = s.p[0] + s.p[d];
    s.p[0] - m0 * m0 / s.f
}

/// The log-likelihoods of several models of one record, each equal to [`loglik`] of that
/// model: every model's transient on its own, then the steady states of the level + AR(1)
/// models side by side in one pass over the record ([`LANES`] at a time), on up to two
/// threads. Polls `interrupt` every [`POLL_STRIDE`] samples.
pub fn logliks(
    models: &[StructuralStateSpace],
    y: &[f64],
    init: Initialisation,
    interrupt: Interrupt,
) -> Vec<Result<f64, AnalysisError>> {
    if let Err(e) = check_finite(y) {
        return models.iter().map(|_| Err(e.clone())).collect();
    }
    logliks_finite(models, y, init, interrupt)
}

/// [`logliks`] of samples the caller has checked to be finite.
pub(crate) fn logliks_finite(
    models: &[StructuralStateSpace],
    y: &[f64],
    init: Initialisation,
    interrupt: Interrupt,
) -> Vec<Result<f64, AnalysisError>> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get().min(2));
    let groups = models.len().div_ceil(LANES);
    if threads < 2 || groups < 2 || y.len() < PARALLEL_MIN_SAMPLES {
        return logliks_serial(models, y, init, interrupt);
    }
    let (first, second) = models.split_at(groups.div_ceil(2) * LANES);
    std::thread::scope(|scope| {
        let other = scope.spawn(|| logliks_serial(second, y, init, interrupt));
        let mut out = logliks_serial(first, y, init, interrupt);
        // The worker runs only this module's code; a panic there is a bug, so re-raise it.
        out.extend(
            other
                .join()
                .unwrap_or_else(|p| std::panic::resume_unwind(p)),
        );
        out
    })
}

/// Records shorter than this are filtered on the calling thread alone.
const PARALLEL_MIN_SAMPLES: usize = 1 << 16;

/// [`logliks`] on the calling thread.
fn logliks_serial(
    models: &[StructuralStateSpace],
    y: &[f64],
    init: Initialisation,
    interrupt: Interrupt,
) -> Vec<Result<f64, AnalysisError>> {
    let mut out: Vec<Result<f64, AnalysisError>> = Vec::with_capacity(models.len());
    // Level + AR(1) models in their steady state: (index in `out`, start, state, steady).
    let mut joint: Vec<(usize, usize, [f64; 2], Steady)> = Vec::new();
    // Drift-free AR(1) models in their steady state: (index in `out`, pass).
    let mut constant: Vec<(usize, fixed_drift::Pass)> = Vec::new();
    for ss in models {
        if init == Initialisation::ExactDiffuse && fixed_drift::applies(ss) {
            match fixed_drift::Pass::start(ss, y, interrupt) {
                Ok(pass) if pass.is_constant_ar1() => {
                    constant.push((out.len(), pass));
                    out.push(Ok(0.0));
                }
                Ok(mut pass) => out.push(
                    pass.run_to(y, y.len(), interrupt)
                        .and_then(|()| pass.finish()),
                ),
                Err(e) => out.push(Err(e)),
            }
            continue;
        }
        let (m, d) = (ss.spec.dim(), ss.spec.drift.states());
        let result = transient(ss, y, init, None, interrupt).and_then(|mut tr| {
            match (tr.converged_at, tr.steady.take()) {
                (Some(at), Some(steady)) if m == 2 && d == 1 => {
                    joint.push((out.len(), at, [tr.a[0], tr.a[1]], steady));
                    Ok(tr.loglik)
                }
                (Some(at), Some(steady)) => Ok(tr.loglik
                    + steady_loglik(&steady, &mut tr.a, &y[at..], m, d, None, at, interrupt)?),
                _ => Ok(tr.loglik),
            }
        });
        out.push(result);
    }
    for group in constant.chunks_mut(LANES) {
        let joint_start = group.iter().map(|(_, p)| p.next).max().unwrap_or(y.len());
        let result = group
            .iter_mut()
            .try_for_each(|(_, pass)| pass.run_to(y, joint_start, interrupt))
            .and_then(|()| {
                let mut passes: Vec<&mut fixed_drift::Pass> =
                    group.iter_mut().map(|(_, pass)| pass).collect();
                fixed_drift::run_constant_ar1_lanes(&mut passes, y, joint_start, interrupt)
            });
        for (index, pass) in group.iter() {
            out[*index] = result.clone().and_then(|()| pass.finish());
        }
    }
    for group in joint.chunks(LANES) {
        match steady_level_ar1_group(group, y, interrupt) {
            Ok(terms) => {
                for ((index, ..), term) in group.iter().zip(terms) {
                    if let Ok(ll) = &mut out[*index] {
                        *ll += term;
                    }
                }
            }
            Err(e) => {
                for (index, ..) in group {
                    out[*index] = Err(e.clone());
                }
            }
        }
    }
    out
}

fn check_finite(y: &[f64]) -> Result<(), AnalysisError> {
    match y.iter().position(|v| !v.is_finite()) {
        Some(k) => Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: format!("sample {k} is not finite"),
        }),
        None => Ok(()),
    }
}

/// Where the forward pass stands once the gain has converged, or at the record's end.
struct Transient {
    /// The log-likelihood of the samples before `converged_at` (all of them without it).
    loglik: f64,
    /// The prediction `a(t)` at `converged_at`.
    a: Vec<f64>,
    converged_at: Option<usize>,
    steady: Option<Steady>,
}

/// The forward pass up to the steady state (see [`forward`]).
fn transient(
    ss: &StructuralStateSpace,
    y: &[f64],
    init: Initialisation,
    mut rec: Option<&mut Recording>,
    interrupt: Interrupt,
) -> Result<Transient, AnalysisError> {
    interrupt.check()?;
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
        if let Some(r) = rec.as_deref_mut() {
            r.level[i] = a[0];
            r.transient_records.extend_from_slice(&a);
            r.transient_records.extend_from_slice(&p);
        }
        let Update { v, f, .. } = transient_step(
            &t, &q, h, d, y[i], i, &mut a, &mut p, &mut k, &mut att, &mut tp,
        )?;
        if i >= burn {
            ll -= 0.5 * (LN_2PI + f.ln() + v * v / f);
        }
        if let Some(r) = rec.as_deref_mut() {
            r.innovations[i] = v;
            r.transient_records.extend_from_slice(&k);
            r.transient_records.push(f);
            r.transient = i + 1;
        }
        i += 1;
        if monitor.converged(&k, &k_prev, f, f_prev) {
            converged_at = Some(i);
            break;
        }
        k_prev.copy_from_slice(&k);
        f_prev = f;
    }
    let steady = converged_at.map(|_| {
        let f = p[0] + p[d] + p[d * m] + p[d * m + d] + h;
        steady_state(&t, &k, &p, f, m, d)
    });
    Ok(Transient {
        loglik: ll,
        a,
        converged_at,
        steady,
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

/// What one step of the transient filter leaves besides the next prediction.
pub(super) struct Update {
    /// The innovation `v = y - Z a`.
    pub v: f64,
    /// Its variance `F`.
    pub f: f64,
    /// The filtered variance of the level, `P(t|t)[0][0]`.
    pub level_variance: f64,
}

/// One step of the filter of the module doc from the prediction `a, p` of sample `i`: leaves
/// the gain `K` in `k`, the update `a(t|t)` in `att` and the next prediction in `a, p`. The
/// batch pass and the online filter (`online.rs`) both run it, so they do the same
/// arithmetic.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn transient_step(
    t: &[f64],
    q: &[f64],
    h: f64,
    d: usize,
    y: f64,
    i: usize,
    a: &mut [f64],
    p: &mut [f64],
    k: &mut [f64],
    att: &mut [f64],
    tp: &mut [f64],
) -> Result<Update, AnalysisError> {
    let m = a.len();
    // P Z' = column 0 + column d (Z has ones there).
    for r in 0..m {
        k[r] = p[r * m] + p[r * m + d];
    }
    let f = k[0] + k[d] + h;
    if !(f > 0.0 && f.is_finite()) {
        return Err(degenerate(i));
    }
    let v = y - a[0] - a[d];
    // P(t|t) = P - M M' / F with M = P Z'; then K = M / F.
    for r in 0..m {
        for c in 0..m {
            p[r * m + c] -= k[r] * k[c] / f;
        }
    }
    let level_variance = p[0];
    for r in 0..m {
        k[r] /= f;
        att[r] = a[r] + k[r] * v;
    }
    predict(t, q, m, att, a, p, tp);
    Ok(Update {
        v,
        f,
        level_variance,
    })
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
pub(super) fn steady_state(t: &[f64], k: &[f64], p: &[f64], f: f64, m: usize, d: usize) -> Steady {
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
        k: k.to_vec(),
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
            let mut lanes = LevelAr1Lanes::<1>::new(std::slice::from_ref(&(s, [a[0], a[1]])));
            for chunk in y.chunks(POLL_STRIDE) {
                interrupt.check()?;
                lanes.run(chunk);
            }
            a.copy_from_slice(&lanes.state(0));
            lanes.ssq[0]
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

/// Models filtered side by side in the steady-state pass of the level + AR(1) model.
pub(crate) const LANES: usize = 4;

/// The steady-state log-likelihood terms of `group` (at most [`LANES`] level + AR(1) models,
/// each with the sample its steady state starts at, its prediction there and its steady
/// state): each model alone up to the group's latest start, then all together. Each model's
/// arithmetic is the same as in [`steady_loglik`], so the terms equal its.
fn steady_level_ar1_group(
    group: &[(usize, usize, [f64; 2], Steady)],
    y: &[f64],
    interrupt: Interrupt,
) -> Result<Vec<f64>, AnalysisError> {
    let joint_start = group.iter().map(|g| g.1).max().unwrap_or(y.len());
    let mut entries: Vec<(&Steady, [f64; 2])> = Vec::with_capacity(group.len());
    let mut ssq_before = Vec::with_capacity(group.len());
    for (_, at, a, steady) in group {
        let mut one = LevelAr1Lanes::<1>::new(&[(steady, *a)]);
        for chunk in y[*at..joint_start].chunks(POLL_STRIDE) {
            interrupt.check()?;
            one.run(chunk);
        }
        entries.push((steady, one.state(0)));
        ssq_before.push(one.ssq[0]);
    }
    let mut lanes = LevelAr1Lanes::<LANES>::new(&entries);
    lanes.ssq[..group.len()].copy_from_slice(&ssq_before);
    for chunk in y[joint_start..].chunks(POLL_STRIDE) {
        interrupt.check()?;
        lanes.run(chunk);
    }
    Ok(group
        .iter()
        .enumerate()
        .map(|(l, (_, at, _, steady))| {
            let n = (y.len() - at) as f64;
            -0.5 * (n * (LN_2PI + steady.f.ln()) + lanes.ssq[l] / steady.f)
        })
        .collect())
}

/// The steady-state recursion `a(t+1) = A a(t) + b y(t)` of `L` level + AR(1) models on
/// scalars, with each model's sum of squared innovations `(y - a_0 - a_1)^2`. The models are
/// independent, so the lanes of one sample do not wait on one another; lanes beyond the
/// models given run a zero model whose results are never read.
struct LevelAr1Lanes<const L: usize> {
    a: [[f64; L]; 4],
    b: [[f64; L]; 2],
    s: [[f64; L]; 2],
    ssq: [f64; L],
}

impl<const L: usize> LevelAr1Lanes<L> {
    fn new(models: &[(&Steady, [f64; 2])]) -> Self {
        let mut lanes = Self {
            a: [[0.0; L]; 4],
            b: [[0.0; L]; 2],
            s: [[0.0; L]; 2],
            ssq: [0.0; L],
        };
        for (l, (steady, state)) in models.iter().enumerate().take(L) {
            for (row, &v) in lanes.a.iter_mut().zip(&steady.a) {
                row[l] = v;
            }
            lanes.b[0][l] = steady.b[0];
            lanes.b[1][l] = steady.b[1];
            lanes.s[0][l] = state[0];
            lanes.s[1][l] = state[1];
        }
        lanes
    }

    fn state(&self, l: usize) -> [f64; 2] {
        [self.s[0][l], self.s[1][l]]
    }

    #[inline(never)]
    fn run(&mut self, y: &[f64]) {
        let [a00, a01, a10, a11] = self.a;
        let [b0, b1] = self.b;
        let [mut s0, mut s1] = self.s;
        let mut ssq = self.ssq;
        for &yi in y {
            for l in 0..L {
                let v = yi - s0[l] - s1[l];
                ssq[l] += v * v;
                let n0 = a00[l] * s0[l] + a01[l] * s1[l] + b0[l] * yi;
                let n1 = a10[l] * s0[l] + a11[l] * s1[l] + b1[l] * yi;
                s0[l] = n0;
                s1[l] = n1;
            }
        }
        self.s = [s0, s1];
        self.ssq = ssq;
    }
}

pub(super) fn degenerate(i: usize) -> AnalysisError {
    AnalysisError::UnusableModel {
        model: "structural drift model".into(),
        reason: format!("the innovation variance is not positive at sample {i}"),
    }
}

/// The convergence test of the gain (see the module doc).
#[derive(Debug, Clone, Default)]
pub(super) struct Monitor {
    prev_change: f64,
    passes: usize,
}

impl Monitor {
    pub(super) fn converged(&mut self, k: &[f64], k_prev: &[f64], f: f64, f_prev: f64) -> bool {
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
