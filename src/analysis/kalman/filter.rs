//! The Kalman filter itself: its state, the full (transient) recursion on nalgebra, the
//! streaming entry points, the batch [`filter`], and the test that decides when the gain has
//! converged.
//!
//! Reference: Durbin & Koopman (2012), sec. 4.3 (the recursion in the module doc of
//! [`super`]); Harvey (1989), sec. 3.3.4 (convergence to the steady state of a time-invariant
//! model).
//!
//! Convergence test: with `d_k` the larger of the relative changes of `K` (max-norm) and of
//! `F` from the previous sample and the observed rate `r = d_k / d_{k-1}`, the distance left
//! is about `d_k / (1 - r)`; the gain counts as converged once that is below
//! [`KalmanOptions::convergence_tolerance`] on 3 consecutive samples (or `d_k = 0`), or once
//! `d_k`, at the rounding level (16 ulps), has stopped decreasing on 3 samples (rounding can
//! leave the gain cycling between neighbouring values). A bare `d_k < tol` would switch too
//! early when the rate is close to 1 (an MA root near the unit circle). From then on the
//! steady-state loop of [`super::steady`] filters the samples.
//!
//! Contract: the products of the covariance recursion are formed column by column
//! (`gemv`), so each entry is summed in index order whatever the dimension and the CPU.
//! Complexity: O(m^3) per transient sample, O(m^2) memory; no allocation per sample.

use nalgebra::{DMatrix, DVector};

use super::steady::SteadyState;
use super::{FilterRun, KalmanOptions, LN_2PI, Step};
use crate::analysis::AnalysisError;
use crate::analysis::state_space::{Form, StateSpace};

/// Number of innovation variances kept in [`FilterRun::innovation_variances_head`].
const HEAD: usize = 50;

/// A streaming Kalman filter over a time-invariant [`StateSpace`].
#[derive(Debug, Clone)]
pub struct KalmanFilter {
    form: Form,
    pub(super) t: DMatrix<f64>,
    /// T', for the second product of `T P T'`.
    t_tr: DMatrix<f64>,
    /// The state noise covariance, symmetrised: `(Q + Q') / 2`.
    q: DMatrix<f64>,
    pub(super) c: DVector<f64>,
    r: f64,
    /// s(k|k-1) for the next sample.
    s: DVector<f64>,
    /// P(k|k-1) for the next sample; frozen while in the steady state.
    p: DMatrix<f64>,
    /// The update gain K of the last step.
    gain: DVector<f64>,
    /// The innovation variance F of the last step.
    f: f64,
    // Scratch for the covariance recursion, so a step allocates nothing.
    pc: DVector<f64>,
    s_next: DVector<f64>,
    tp: DMatrix<f64>,
    steady: Option<SteadyState>,
    use_steady: bool,
    monitor: ConvergenceMonitor,
    converged_at: Option<usize>,
    samples: usize,
    /// Sum of ln(2 pi F) + v^2/F over the samples not yet folded in.
    loglik_sum: f64,
    /// Sum of v^2 and count over the current steady-state stretch (F constant there).
    steady_ssq: f64,
    steady_n: usize,
    degenerate_at: Option<usize>,
    missing: usize,
    /// What the smoother needs from the forward pass; None unless smoothing.
    pub(super) log: Option<TransientLog>,
}

/// The per-sample quantities of the samples filtered by the full recursion (the transient
/// and missing samples), and the constant ones of the steady state, for the smoother.
#[derive(Debug, Clone, Default)]
pub(super) struct TransientLog {
    /// Sample indices of the records, increasing.
    pub(super) index: Vec<usize>,
    /// Per record: predicted, F, v (NaN: no update), `P(k|k-1) C'` and `K`.
    pub(super) records: Vec<Record>,
    /// The steady state's `A`, `P C' = K F` and F, from the last time it was entered (a
    /// re-converged gain equals the earlier one to the convergence tolerance).
    pub(super) steady: Option<(DMatrix<f64>, DVector<f64>, f64)>,
}

/// One transient sample of the forward pass, as the smoother reads it.
#[derive(Debug, Clone)]
pub(super) struct Record {
    pub(super) predicted: f64,
    pub(super) f: f64,
    /// The innovation; NaN when the sample was not used for an update.
    pub(super) v: f64,
    pub(super) pc: DVector<f64>,
    pub(super) gain: DVector<f64>,
}

impl KalmanFilter {
    /// A filter at k = 0 with the state space's prior. Errors if the state space is
    /// inconsistent (dimensions, non-finite entries, negative R) or the options are invalid.
    pub fn new(ss: &StateSpace, opts: &KalmanOptions) -> Result<KalmanFilter, AnalysisError> {
        let m = ss.dim;
        validate(ss)?;
        if !(opts.convergence_tolerance.is_finite() && opts.convergence_tolerance >= 0.0) {
            return Err(AnalysisError::InvalidOption {
                name: "convergence_tolerance",
                reason: format!(
                    "must be finite and >= 0, got {}",
                    opts.convergence_tolerance
                ),
            });
        }
        let q = &ss.state_noise_covariance;
        Ok(KalmanFilter {
            form: ss.form,
            t: ss.transition.clone(),
            t_tr: ss.transition.transpose(),
            q: (q + q.transpose()).map(|v| 0.5 * v),
            c: ss.observation.clone(),
            r: ss.measurement_variance,
            s: ss.initial_state.clone(),
            p: ss.initial_covariance.clone(),
            gain: DVector::zeros(m),
            f: f64::NAN,
            pc: DVector::zeros(m),
            s_next: DVector::zeros(m),
            tp: DMatrix::zeros(m, m),
            steady: None,
            use_steady: opts.steady_state,
            monitor: ConvergenceMonitor::new(opts.convergence_tolerance, m),
            converged_at: None,
            samples: 0,
            loglik_sum: 0.0,
            steady_ssq: 0.0,
            steady_n: 0,
            degenerate_at: None,
            missing: 0,
            log: None,
        })
    }

    /// Filters one sample.
    pub fn step(&mut self, y: f64) -> Step {
        let predicted = self.c.dot(&self.s);
        let mut filtered = [0.0];
        let mut innovation = [0.0];
        self.run::<true, true>(&[y], &mut filtered, &mut innovation);
        Step {
            filtered: filtered[0],
            predicted,
            innovation: innovation[0],
            innovation_variance: self.f,
        }
    }

    /// Filters `input` into `filtered_out` (same length), continuing from the previous call.
    pub fn process(
        &mut self,
        input: &[f64],
        filtered_out: &mut [f64],
    ) -> Result<(), AnalysisError> {
        if input.len() != filtered_out.len() {
            return Err(AnalysisError::InvalidOption {
                name: "filtered_out",
                reason: format!(
                    "output has {} samples, input has {}",
                    filtered_out.len(),
                    input.len()
                ),
            });
        }
        self.run::<true, false>(input, filtered_out, &mut []);
        Ok(())
    }

    /// Like [`KalmanFilter::process`], also writing the innovations.
    pub fn process_with_innovations(
        &mut self,
        input: &[f64],
        filtered_out: &mut [f64],
        innovations_out: &mut [f64],
    ) -> Result<(), AnalysisError> {
        if input.len() != filtered_out.len() || input.len() != innovations_out.len() {
            return Err(AnalysisError::InvalidOption {
                name: "innovations_out",
                reason: format!(
                    "outputs have {} and {} samples, input has {}",
                    filtered_out.len(),
                    innovations_out.len(),
                    input.len()
                ),
            });
        }
        self.run::<true, true>(input, filtered_out, innovations_out);
        Ok(())
    }

    /// Index of the first sample filtered with the steady-state gain (with
    /// `steady_state: false`: of the first sample after the gain was found converged).
    pub fn converged_at(&self) -> Option<usize> {
        self.converged_at
    }

    /// The update gain K = P(k|k-1) C' / F of the last step (the steady-state gain once
    /// converged).
    pub fn gain(&self) -> &[f64] {
        self.gain.as_slice()
    }

    /// The innovation variance F of the last step, nm^2 (NaN before the first step).
    pub fn innovation_variance(&self) -> f64 {
        self.f
    }

    /// The predicted state s(k|k-1) for the next sample.
    pub fn predicted_state(&self) -> &[f64] {
        self.s.as_slice()
    }

    /// Which state-space form the filter runs on.
    pub fn form(&self) -> Form {
        self.form
    }

    /// Number of samples filtered so far.
    pub fn samples_seen(&self) -> usize {
        self.samples
    }

    /// Gaussian log-likelihood of the samples filtered so far (missing ones skipped).
    pub fn loglik(&self) -> f64 {
        let mut sum = self.loglik_sum;
        if self.steady_n > 0 {
            sum += self.steady_n as f64 * (LN_2PI + self.f.ln()) + self.steady_ssq / self.f;
        }
        -0.5 * sum
    }

    /// Number of non-finite (missing) samples seen so far.
    pub fn missing_samples(&self) -> usize {
        self.missing
    }

    /// Filters `input` writing only the innovations (for the likelihood).
    pub(crate) fn innovations(&mut self, input: &[f64], innovations_out: &mut [f64]) {
        let n = input.len().min(innovations_out.len());
        self.run::<false, true>(&input[..n], &mut [], &mut innovations_out[..n]);
    }

    /// The first sample at which the innovation variance was not positive (a degenerate state
    /// space); that update was skipped.
    pub fn degenerate_at(&self) -> Option<usize> {
        self.degenerate_at
    }

    /// Filters `input`, writing filtered values if `WF` and innovations if `WV` (unused
    /// outputs may be empty).
    fn run<const WF: bool, const WV: bool>(
        &mut self,
        input: &[f64],
        filtered: &mut [f64],
        innov: &mut [f64],
    ) {
        let mut i = 0;
        while i < input.len() {
            if let Some(st) = self.steady.as_mut() {
                let f: &mut [f64] = if WF { &mut filtered[i..] } else { &mut [] };
                let v: &mut [f64] = if WV { &mut innov[i..] } else { &mut [] };
                let done = st.run::<WF, WV>(
                    self.s.as_mut_slice(),
                    &mut self.steady_ssq,
                    &input[i..],
                    f,
                    v,
                );
                self.steady_n += done;
                i += done;
                self.samples += done;
                if i < input.len() {
                    // Stopped at a missing sample.
                    self.leave_steady();
                }
            } else {
                let (fv, v) = self.full_step(input[i]);
                if WF {
                    filtered[i] = fv;
                }
                if WV {
                    innov[i] = v;
                }
                i += 1;
                self.samples += 1;
            }
        }
    }

    /// One step of the full recursion; returns (filtered, innovation).
    fn full_step(&mut self, y: f64) -> (f64, f64) {
        let k_index = self.samples;
        let pred = self.c.dot(&self.s);
        self.pc.gemv(1.0, &self.p, &self.c, 0.0);
        let f = self.c.dot(&self.pc) + self.r;
        self.f = f;
        let usable = f > 0.0 && f.is_finite();
        if !usable && self.degenerate_at.is_none() {
            self.degenerate_at = Some(k_index);
        }
        let updates = y.is_finite() && usable;
        if updates {
            self.gain.zip_apply(&self.pc, |g, pc| *g = pc / f);
        }
        if let Some(log) = self.log.as_mut() {
            log.index.push(k_index);
            log.records.push(Record {
                predicted: pred,
                f,
                v: if updates { y - pred } else { f64::NAN },
                pc: self.pc.clone(),
                gain: self.gain.clone(),
            });
        }
        let (filtered, innovation) = if updates {
            let v = y - pred;
            self.loglik_sum += (LN_2PI + f.ln()) + v * v / f;
            self.s.axpy(v, &self.gain, 1.0);
            // P(k|k) = P(k|k-1) - K (P C')'.
            self.p.ger(-1.0, &self.gain, &self.pc, 1.0);
            (self.c.dot(&self.s), v)
        } else {
            // Missing sample: no update, and the convergence history no longer applies.
            if !y.is_finite() {
                self.missing += 1;
            }
            self.monitor.reset();
            (pred, f64::NAN)
        };
        let converged = updates && self.monitor.observe(self.gain.as_slice(), f);
        if converged && self.converged_at.is_none() {
            self.converged_at = Some(k_index + 1);
        }
        if converged && self.use_steady {
            self.enter_steady();
        }
        // Predict: s <- T s, P <- T P T' + Q.
        self.s_next.gemv(1.0, &self.t, &self.s, 0.0);
        std::mem::swap(&mut self.s, &mut self.s_next);
        mul_into(&mut self.tp, &self.t, &self.p);
        mul_into(&mut self.p, &self.tp, &self.t_tr);
        // The lower triangle mirrored, so P stays exactly symmetric.
        let m = self.p.nrows();
        for j in 0..m {
            for i in j..m {
                let v = self.p[(i, j)] + self.q[(i, j)];
                self.p[(i, j)] = v;
                self.p[(j, i)] = v;
            }
        }
        (filtered, innovation)
    }

    fn enter_steady(&mut self) {
        // A = T (I - K C) = T - (T K) C', b = T K.
        let mut tk = DVector::zeros(self.c.len());
        tk.gemv(1.0, &self.t, &self.gain, 0.0);
        let mut a = self.t.clone();
        a.ger(-1.0, &tk, &self.c, 1.0);
        if let Some(log) = self.log.as_mut() {
            log.steady = Some((a.clone(), &self.gain * self.f, self.f));
        }
        self.steady = Some(SteadyState::new(&a, &tk, &self.c, self.c.dot(&self.gain)));
        self.steady_ssq = 0.0;
        self.steady_n = 0;
    }

    fn leave_steady(&mut self) {
        if self.steady_n > 0 {
            self.loglik_sum +=
                self.steady_n as f64 * (LN_2PI + self.f.ln()) + self.steady_ssq / self.f;
        }
        self.steady_ssq = 0.0;
        self.steady_n = 0;
        self.steady = None;
        self.monitor.reset();
    }
}

/// `out = a b`, column by column, so that every entry is summed in index order (see the
/// module doc).
fn mul_into(out: &mut DMatrix<f64>, a: &DMatrix<f64>, b: &DMatrix<f64>) {
    for j in 0..b.ncols() {
        out.column_mut(j).gemv(1.0, a, &b.column(j), 0.0);
    }
}

/// Runs the filter over a whole series. `innovations_out`, when given, is cleared and filled
/// with the N innovations (its capacity reused). Errors for an invalid state space or
/// options, or when the state space is degenerate (non-positive innovation variance).
pub fn filter(
    ss: &StateSpace,
    y: &[f64],
    opts: &KalmanOptions,
    innovations_out: Option<&mut Vec<f64>>,
) -> Result<FilterRun, AnalysisError> {
    let mut kf = KalmanFilter::new(ss, opts)?;
    let n = y.len();
    let mut filtered = vec![0.0; n];
    let head_n = n.min(HEAD);
    let mut head = Vec::with_capacity(head_n);
    match innovations_out {
        Some(innov) => {
            innov.clear();
            innov.resize(n, 0.0);
            for k in 0..head_n {
                let st = kf.step(y[k]);
                filtered[k] = st.filtered;
                innov[k] = st.innovation;
                head.push(st.innovation_variance);
            }
            kf.process_with_innovations(
                &y[head_n..],
                &mut filtered[head_n..],
                &mut innov[head_n..],
            )?;
        }
        None => {
            for k in 0..head_n {
                let st = kf.step(y[k]);
                filtered[k] = st.filtered;
                head.push(st.innovation_variance);
            }
            kf.process(&y[head_n..], &mut filtered[head_n..])?;
        }
    }
    if let Some(k) = kf.degenerate_at() {
        return Err(degenerate(ss, k));
    }
    Ok(FilterRun {
        form: ss.form,
        filtered,
        loglik: kf.loglik(),
        converged_at: kf.converged_at(),
        steady_state_gain: kf.gain.as_slice().to_vec(),
        steady_state_innovation_variance: kf.f,
        innovation_variances_head: head,
    })
}

/// The error for a state space whose innovation variance is not positive at sample `k`.
pub(super) fn degenerate(ss: &StateSpace, k: usize) -> AnalysisError {
    AnalysisError::UnusableModel {
        model: format!("{:?} state space", ss.form),
        reason: format!("innovation variance is not positive at sample {k}"),
    }
}

fn validate(ss: &StateSpace) -> Result<(), AnalysisError> {
    let m = ss.dim;
    let bad = |reason: String| AnalysisError::InvalidOption {
        name: "state_space",
        reason,
    };
    if m == 0 {
        return Err(bad("dimension 0".into()));
    }
    let square = |a: &DMatrix<f64>| a.shape() == (m, m);
    if !square(&ss.transition)
        || !square(&ss.state_noise_covariance)
        || !square(&ss.initial_covariance)
    {
        return Err(bad(format!("matrices must be {m} x {m}")));
    }
    if ss.observation.len() != m || ss.initial_state.len() != m {
        return Err(bad(format!(
            "observation and initial state must have length {m}"
        )));
    }
    let all = ss
        .transition
        .iter()
        .chain(&ss.state_noise_covariance)
        .chain(&ss.initial_covariance)
        .chain(&ss.observation)
        .chain(&ss.initial_state);
    if all.into_iter().any(|v| !v.is_finite()) {
        return Err(bad("non-finite entry".into()));
    }
    if !(ss.measurement_variance.is_finite() && ss.measurement_variance >= 0.0) {
        return Err(bad(format!(
            "measurement variance must be finite and >= 0, got {}",
            ss.measurement_variance
        )));
    }
    Ok(())
}

/// How many consecutive steps the convergence test must pass before the steady state is
/// used; guards against a momentary stall of an oscillating (complex-rate) transient.
const CONSECUTIVE_PASSES: u32 = 3;

/// Relative change at which the recursion has reached its fixed point to working precision:
/// rounding alone moves the gain by an ulp or two per step (it can even cycle between two
/// neighbouring values), so the rate `r` is no longer measurable there.
const ROUNDING_FLOOR: f64 = 16.0 * f64::EPSILON;

/// How many stalled steps (no decrease of the change while at the rounding floor) count as
/// converged.
const STALLS: u32 = 3;

/// Decides when the Kalman gain has converged.
///
/// Per step it takes `d = max(max_i |K_i - K_i'| / max_i |K_i|, |F - F'| / F)`, the relative
/// change of the gain K and of the innovation variance F since the previous step. The gain
/// approaches its limit geometrically, so with the observed rate `r = d_k / d_{k-1} < 1` the
/// remaining distance is about `d_k / (1 - r)`; convergence is declared once that bound (or
/// `d` itself when it is exactly 0) is below the tolerance on [`CONSECUTIVE_PASSES`]
/// consecutive steps. Testing only `d` would switch early for slowly converging filters (a
/// rate near 1, e.g. an MA root near the unit circle), where a small step does not mean a
/// small distance. Near the fixed point rounding takes over (`d` of an ulp or two, not
/// decreasing, sometimes a 2-cycle), so [`STALLS`] steps with `d <= ROUNDING_FLOOR` that do
/// not decrease `d` also count as converged: a geometric approach, however slow, decreases
/// `d` on every step and never stalls.
#[derive(Debug, Clone)]
pub(crate) struct ConvergenceMonitor {
    tolerance: f64,
    prev_gain: Vec<f64>,
    prev_variance: f64,
    prev_change: f64,
    passes: u32,
    stalls: u32,
    started: bool,
}

impl ConvergenceMonitor {
    pub(crate) fn new(tolerance: f64, dim: usize) -> Self {
        ConvergenceMonitor {
            tolerance,
            prev_gain: vec![0.0; dim],
            prev_variance: 0.0,
            prev_change: f64::INFINITY,
            passes: 0,
            stalls: 0,
            started: false,
        }
    }

    /// Feeds this step's gain and innovation variance; true once converged.
    pub(crate) fn observe(&mut self, gain: &[f64], variance: f64) -> bool {
        if !self.started {
            self.started = true;
            self.prev_gain.copy_from_slice(gain);
            self.prev_variance = variance;
            return false;
        }
        let scale = gain.iter().fold(0.0f64, |a, g| a.max(g.abs()));
        let dk = gain
            .iter()
            .zip(&self.prev_gain)
            .fold(0.0f64, |a, (g, p)| a.max((g - p).abs()));
        let dk = if scale > 0.0 { dk / scale } else { dk };
        let df = (variance - self.prev_variance).abs() / variance.abs();
        let d = dk.max(df);
        self.prev_gain.copy_from_slice(gain);
        self.prev_variance = variance;
        let pass = if d == 0.0 {
            true
        } else if !d.is_finite() {
            false
        } else {
            let r = d / self.prev_change;
            r < 1.0 && d / (1.0 - r) < self.tolerance
        };
        if d > ROUNDING_FLOOR || !d.is_finite() {
            self.stalls = 0;
        } else if d >= self.prev_change {
            self.stalls += 1;
        }
        self.prev_change = d;
        self.passes = if pass { self.passes + 1 } else { 0 };
        self.passes >= CONSECUTIVE_PASSES || self.stalls >= STALLS
    }

    /// Forgets the history (after a missing sample moved the filter off its steady state).
    pub(crate) fn reset(&mut self) {
        self.started = false;
        self.prev_change = f64::INFINITY;
        self.passes = 0;
        self.stalls = 0;
    }
}
