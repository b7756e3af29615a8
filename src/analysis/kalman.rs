//! The Kalman filter (Kalman 1960; the paper's eq. 14) on a [`StateSpace`], streaming and
//! batch, with a switch to the steady-state gain once the gain has converged.
//!
//! Recursion per sample k (update, then predict, as statsmodels and the paper order it), with
//! the prior `s(k|k-1), P(k|k-1)` (at k = 0 the state space's `initial_state` and
//! `initial_covariance`):
//! ```text
//! predicted  = C s(k|k-1)                 innovation v = y(k) - predicted
//! F          = C P(k|k-1) C' + R          K = P(k|k-1) C' / F
//! s(k|k)     = s(k|k-1) + K v             P(k|k) = P(k|k-1) - K F K'
//! filtered   = C s(k|k)
//! s(k+1|k)   = T s(k|k)                   P(k+1|k) = T P(k|k) T' + Q
//! ln L      += -0.5 (ln(2 pi F) + v^2 / F)
//! ```
//! `K` is the update gain (what [`KalmanFilter::gain`] returns and the reference's
//! `steady_state_gain` is). For a time-invariant model `K` and `F` converge geometrically.
//! Convergence test: with `d_k` the larger of the relative changes of `K` (max-norm) and of
//! `F` from the previous sample and the observed rate `r = d_k / d_{k-1}`, the distance
//! left is about `d_k / (1 - r)`; the gain counts as converged once that is below
//! [`KalmanOptions::convergence_tolerance`] (default [`DEFAULT_CONVERGENCE_TOLERANCE`]) on 3
//! consecutive samples (or `d_k = 0`), or once `d_k`, at the rounding level (16 ulps), has
//! stopped decreasing on 3 samples (rounding can leave the gain cycling between neighbouring
//! values). A bare `d_k < tol` would switch too early when the rate is close to 1 (an MA root
//! near the unit circle). From then on the covariance recursion
//! stops and each sample costs one small matrix-vector product:
//! `s(k+1|k) = A s(k|k-1) + b y(k)` with `A = T (I - K C)`, `b = T K`, and
//! `filtered = predicted + (C K) v`. The loops for m <= 8 use fixed-size arrays
//! (`[f64; M]`, unrolled by the compiler); larger dimensions use a slice loop. For m = 2 in
//! the Harvey and the paper's forms (the paper's candidates but AR(1) and AR(3)) on a CPU
//! with fused multiply-add, the steady state runs as one second-order recursion on the
//! prediction (`TwoState`), about 2.0 instead of 2.7-3.8 ns per sample from cache.
//! Its state between calls includes the last sample's prediction and value, so chunked
//! input still gives the batch output bit for bit.
//!
//! Missing samples: a non-finite y(k) is treated as missing (no update: filtered = predicted,
//! innovation NaN, no log-likelihood term), which takes the filter off its steady state until
//! the gain has converged again. A step with a non-positive innovation variance (only
//! possible for a degenerate state space with R = 0) is treated the same way and flagged.
//!
//! Streaming: [`KalmanFilter::process`] carries the whole state between calls, and the switch
//! to the steady state depends only on the sample index, so any chunking gives exactly the
//! batch output. No allocation per sample.
//! Complexity: O(m^3) per sample during the transient (typically tens of samples), O(m^2)
//! after; memory O(m^2) plus the caller's buffers.

// Matrix code indexes rows and columns explicitly; iterator chains would hide the formulas.
#![allow(clippy::needless_range_loop)]

use serde::{Deserialize, Serialize};

use super::AnalysisError;
use super::state_space::{Form, StateSpace};

const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Default [`KalmanOptions::convergence_tolerance`]: a relative change of 1e-14, a few tens of
/// ulps, so that switching changes the output by far less than 1e-12 relative.
pub const DEFAULT_CONVERGENCE_TOLERANCE: f64 = 1e-14;

/// Number of innovation variances kept in [`FilterRun::innovation_variances_head`].
const HEAD: usize = 50;

/// Options of the Kalman filter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default)]
pub struct KalmanOptions {
    /// Relative change of the gain (and of the innovation variance) below which the gain is
    /// taken as converged and the steady-state gain is used (the test is in the module doc).
    /// Default [`DEFAULT_CONVERGENCE_TOLERANCE`] (1e-14).
    pub convergence_tolerance: f64,
    /// Use the steady-state gain after convergence (default true). With false the full
    /// covariance recursion runs for every sample (convergence is still reported).
    pub steady_state: bool,
}

impl Default for KalmanOptions {
    fn default() -> Self {
        KalmanOptions {
            convergence_tolerance: DEFAULT_CONVERGENCE_TOLERANCE,
            steady_state: true,
        }
    }
}

/// What one filter step produced, in nm (variances in nm^2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Step {
    /// `C s(k|k)`, the filtered (compensated) value.
    pub filtered: f64,
    /// `C s(k|k-1)`, the prediction of y(k) before seeing it.
    pub predicted: f64,
    /// `y(k) - predicted` (NaN for a missing sample).
    pub innovation: f64,
    /// `F = C P(k|k-1) C' + R`.
    pub innovation_variance: f64,
}

/// The result of [`filter`] over a whole series.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FilterRun {
    /// Which state-space form ran.
    pub form: Form,
    /// `C s(k|k)` for every sample, nm.
    pub filtered: Vec<f64>,
    /// Gaussian log-likelihood of the series under the state space (missing samples skipped).
    pub loglik: f64,
    /// Index of the first sample filtered with the steady-state gain (or, with
    /// `steady_state: false`, at which the gain was found converged).
    pub converged_at: Option<usize>,
    /// The update gain K of the last sample: the steady-state gain once converged.
    pub steady_state_gain: Vec<f64>,
    /// The innovation variance F of the last sample (the steady-state one once converged),
    /// nm^2.
    pub steady_state_innovation_variance: f64,
    /// F for the first up to 50 samples, nm^2.
    pub innovation_variances_head: Vec<f64>,
}

/// Coefficients of the steady-state recursion.
#[derive(Debug, Clone)]
struct SteadyState {
    /// `A = T (I - K C)`, row-major m x m.
    a: Vec<f64>,
    /// `b = T K`.
    b: Vec<f64>,
    /// `C K`.
    ck: f64,
    structure: Structure,
}

/// The sparsity of the steady-state recursion, found by exact comparison when it is built.
/// With `C = e_1` only the first column of `A` differs from `T`, so the two ARMA forms keep
/// their pattern. Skipping the structural zeros and ones matters because the loop is bound
/// by the latency of the dependency chain from one sample to the next, not by arithmetic: a
/// term `0 * s_j` still puts a multiply and an add on that chain.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Structure {
    /// `C = e_1`, `A[i][j] = [j == i + 1]` for `j >= 1` (the Harvey form):
    /// `s_i' = (b_i y + s_{i+1}) + A[i][0] s_0`.
    Observer,
    /// `C = e_1`, `A[i][j] = [j == i - 1]` for `i, j >= 1` (the paper's companion form):
    /// `s_0' = (b_0 y + sum_{j>=1} A[0][j] s_j) + A[0][0] s_0`, `s_1' = b_1 y + A[1][0] s_0`,
    /// `s_i' = (b_i y + s_{i-1}) + A[i][0] s_0`.
    Companion,
    /// No known pattern: `s' = A s + b y`, `predicted = C s`.
    Dense,
}

impl Structure {
    fn detect(a: &[f64], c: &[f64], m: usize) -> Structure {
        let c_is_e1 = c[0] == 1.0 && c[1..].iter().all(|&v| v == 0.0);
        let pattern = |f: &dyn Fn(usize, usize) -> Option<f64>| {
            (0..m).all(|i| (1..m).all(|j| f(i, j).is_none_or(|want| a[i * m + j] == want)))
        };
        let one = |b: bool| if b { 1.0 } else { 0.0 };
        if c_is_e1 && pattern(&|i, j| Some(one(j == i + 1))) {
            Structure::Observer
        } else if c_is_e1 && pattern(&|i, j| (i >= 1).then(|| one(j + 1 == i))) {
            Structure::Companion
        } else {
            Structure::Dense
        }
    }
}

/// One steady-state step of a fixed dimension M, split so that the loop can keep the
/// component s_0 (the one the prediction depends on, and the only short feedback loop) apart
/// from the others; see [`steady_loop`].
trait Recurrence<const M: usize> {
    /// `C s`.
    fn predicted(&self, s: &[f64; M]) -> f64;
    /// Component 0 of the next state.
    fn head(&self, s: &[f64; M], y: f64) -> f64;
    /// Components 1.. of the next state (component 0 is left 0).
    fn rest(&self, s: &[f64; M], y: f64) -> [f64; M];
}

struct ObserverStep<const M: usize> {
    a0: [f64; M],
    b: [f64; M],
}

impl<const M: usize> Recurrence<M> for ObserverStep<M> {
    #[inline(always)]
    fn predicted(&self, s: &[f64; M]) -> f64 {
        s[0]
    }
    #[inline(always)]
    fn head(&self, s: &[f64; M], y: f64) -> f64 {
        // The product with s_0 joins last: s_1 is ready one add earlier.
        let shifted = if M > 1 {
            self.b[0] * y + s[1]
        } else {
            self.b[0] * y
        };
        shifted + self.a0[0] * s[0]
    }
    #[inline(always)]
    fn rest(&self, s: &[f64; M], y: f64) -> [f64; M] {
        let mut n = [0.0; M];
        for i in 1..M {
            let shifted = if i + 1 < M {
                self.b[i] * y + s[i + 1]
            } else {
                self.b[i] * y
            };
            n[i] = shifted + self.a0[i] * s[0];
        }
        n
    }
}

struct CompanionStep<const M: usize> {
    a0: [f64; M],
    row0: [f64; M],
    b: [f64; M],
}

impl<const M: usize> Recurrence<M> for CompanionStep<M> {
    #[inline(always)]
    fn predicted(&self, s: &[f64; M]) -> f64 {
        s[0]
    }
    #[inline(always)]
    fn head(&self, s: &[f64; M], y: f64) -> f64 {
        let mut acc = self.b[0] * y;
        for j in 1..M {
            acc += self.row0[j] * s[j];
        }
        acc + self.a0[0] * s[0]
    }
    #[inline(always)]
    fn rest(&self, s: &[f64; M], y: f64) -> [f64; M] {
        let mut n = [0.0; M];
        for i in 1..M {
            let shifted = if i >= 2 {
                self.b[i] * y + s[i - 1]
            } else {
                self.b[i] * y
            };
            n[i] = shifted + self.a0[i] * s[0];
        }
        n
    }
}

struct DenseStep<const M: usize> {
    a: [[f64; M]; M],
    b: [f64; M],
    c: [f64; M],
}

impl<const M: usize> DenseStep<M> {
    #[inline(always)]
    fn row(&self, i: usize, s: &[f64; M], y: f64) -> f64 {
        // The diagonal term joins last, so each component's own loop is one multiply and
        // one add long.
        let mut acc = self.b[i] * y;
        for j in 0..M {
            if j != i {
                acc += self.a[i][j] * s[j];
            }
        }
        acc + self.a[i][i] * s[i]
    }
}

impl<const M: usize> Recurrence<M> for DenseStep<M> {
    #[inline(always)]
    fn predicted(&self, s: &[f64; M]) -> f64 {
        dot_fixed(&self.c, s)
    }
    #[inline(always)]
    fn head(&self, s: &[f64; M], y: f64) -> f64 {
        self.row(0, s, y)
    }
    #[inline(always)]
    fn rest(&self, s: &[f64; M], y: f64) -> [f64; M] {
        let mut n = [0.0; M];
        for i in 1..M {
            n[i] = self.row(i, s, y);
        }
        n
    }
}

/// The steady-state loop with the state in registers. Writes the filtered values (if `WF`)
/// and innovations (if `WV`), adds the squared innovations to `ssq`, stops before a
/// non-finite sample and returns how many samples it filtered.
///
/// The loop is bound by the latency from one sample's state to the next, not by arithmetic.
/// Computing all components of the next state side by side invites the compiler to pack
/// them into vector registers, and the shuffles that needs lengthen the s_0 feedback loop
/// (measured 4.3 vs 3.2 ns per sample for m = 2). So components 1.. of state k are computed
/// at the start of step k, from state k-1 and y(k-1), and only s_0 is carried ahead: the
/// same operations in the same order, hence the same numbers, with nothing to pack.
/// Kept out of line so that each instantiation is register-allocated on its own.
#[inline(never)]
fn steady_loop<const M: usize, const WF: bool, const WV: bool, R: Recurrence<M>>(
    rec: &R,
    ck: f64,
    s: &mut [f64; M],
    ssq: &mut f64,
    y: &[f64],
    out_f: &mut [f64],
    out_v: &mut [f64],
) -> usize {
    let n = y.len();
    // Length checks once here, so the loop carries none.
    let out_f = if WF { &mut out_f[..n] } else { out_f };
    let out_v = if WV { &mut out_v[..n] } else { out_v };
    let mut sum = *ssq;
    let mut cur = *s;
    let mut prev = cur;
    let mut y_prev = 0.0;
    let mut done = 0;
    for k in 0..n {
        let yk = y[k];
        if !yk.is_finite() {
            break;
        }
        if k > 0 {
            let r = rec.rest(&prev, y_prev);
            cur[1..].copy_from_slice(&r[1..]);
        }
        let pred = rec.predicted(&cur);
        let v = yk - pred;
        if WF {
            out_f[k] = pred + ck * v;
        }
        if WV {
            out_v[k] = v;
        }
        sum += v * v;
        let head = rec.head(&cur, yk);
        prev = cur;
        y_prev = yk;
        cur[0] = head;
        done = k + 1;
    }
    if done > 0 {
        let r = rec.rest(&prev, y_prev);
        cur[1..].copy_from_slice(&r[1..]);
        *s = cur;
    }
    *ssq = sum;
    done
}

/// The steady state of a two-dimensional state with `C = e_1` and `A[1][1] = 0` (the
/// Observer and Companion structures at m = 2: ARMA(1,1), ARMA(2,1), AR(2) in the Harvey
/// form and every model in the paper's form), as one recursion on the predicted
/// observation `s_0`:
/// `s_1(k+1) = b_1 y(k) + A_10 s_0(k)` and `s_0(k+1) = b_0 y(k) + A_01 s_1(k) + A_00 s_0(k)`
/// give `s_0(k+1) = A_00 s_0(k) + w(k)` with
/// `w(k) = A_01 A_10 s_0(k-1) + (b_0 y(k) + A_01 b_1 y(k-1))`.
///
/// Why: the loop is bound by the chain from one `s_0` to the next. Through the two-state
/// form that chain is a multiply and an add per sample plus, every second sample, the path
/// through `s_1`; here it is one fused multiply-add per sample, as `w(k)` depends only on
/// `s_0(k-1)` and the inputs. Measured (`cargo bench --bench kalman`, 4096-sample blocks
/// from cache, ARMA(2,1)): 0.020 s instead of 0.033-0.038 s (paper form) and 0.027-0.029 s
/// (Harvey form) per 1e7 samples. The products `A_01 A_10` and `A_01 b_1` are rounded
/// once, so the values differ from the two-state loop's in the last bits only.
#[derive(Debug, Clone, Copy)]
struct TwoState {
    a00: f64,
    a01: f64,
    a10: f64,
    b0: f64,
    b1: f64,
    /// `A_01 A_10` and `A_01 b_1`.
    a01_a10: f64,
    a01_b1: f64,
    ck: f64,
}

impl TwoState {
    fn new(st: &SteadyState) -> Option<Self> {
        let two = st.a.len() == 4 && st.a[3] == 0.0 && st.structure != Structure::Dense;
        two.then(|| Self {
            a00: st.a[0],
            a01: st.a[1],
            a10: st.a[2],
            b0: st.b[0],
            b1: st.b[1],
            a01_a10: st.a[1] * st.a[2],
            a01_b1: st.a[1] * st.b[1],
            ck: st.ck,
        })
    }
}

/// Whether [`KalmanFilter::steady_two`] can run: `f64::mul_add` is then one instruction.
fn fma_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(target_arch = "aarch64")]
    {
        true
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    {
        false
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "fma")]
fn steady_loop_two_fma<const WF: bool, const WV: bool>(
    two: &TwoState,
    s: &mut [f64; 2],
    carry: &mut Option<(f64, f64)>,
    ssq: &mut f64,
    y: &[f64],
    out_f: &mut [f64],
    out_v: &mut [f64],
) -> usize {
    steady_loop_two::<WF, WV>(two, s, carry, ssq, y, out_f, out_v)
}

/// [`steady_loop`] for a [`TwoState`] recursion: writes the filtered values (if `WF`) and
/// innovations (if `WV`), adds the squared innovations to `ssq`, stops before a non-finite
/// sample and returns how many samples it filtered; `s` is the state before the first
/// sample and after the last. `carry`, the last `(s_0, y)` of the previous call of the same
/// stretch, makes `w` of the first sample the one a single call would have formed, so
/// chunked input gives the batch output bit for bit.
#[inline(always)]
fn steady_loop_two<const WF: bool, const WV: bool>(
    two: &TwoState,
    s: &mut [f64; 2],
    carry: &mut Option<(f64, f64)>,
    ssq: &mut f64,
    y: &[f64],
    out_f: &mut [f64],
    out_v: &mut [f64],
) -> usize {
    let n = y.len();
    if n == 0 || !y[0].is_finite() {
        return 0;
    }
    let out_f = if WF { &mut out_f[..n] } else { out_f };
    let out_v = if WV { &mut out_v[..n] } else { out_v };
    let mut sum = *ssq;
    let mut s0 = s[0];
    let mut w = match *carry {
        Some((s0_prev, y_prev)) => two
            .a01_a10
            .mul_add(s0_prev, two.b0.mul_add(y[0], two.a01_b1 * y_prev)),
        // The stretch's first sample: from the state's own s_1.
        None => two.a01.mul_add(s[1], two.b0 * y[0]),
    };
    let (mut last_y, mut last_s0) = (0.0, 0.0);
    let mut done = 0;
    for k in 0..n {
        let yk = y[k];
        if !yk.is_finite() {
            break;
        }
        let v = yk - s0;
        if WF {
            out_f[k] = two.ck.mul_add(v, s0);
        }
        if WV {
            out_v[k] = v;
        }
        sum = v.mul_add(v, sum);
        let next = two.a00.mul_add(s0, w);
        // A non-finite y(k+1) only reaches w(k+1), which is not used: the loop stops there.
        let y_next = if k + 1 < n { y[k + 1] } else { 0.0 };
        w = two
            .a01_a10
            .mul_add(s0, two.b0.mul_add(y_next, two.a01_b1 * yk));
        (last_y, last_s0) = (yk, s0);
        s0 = next;
        done = k + 1;
    }
    s[0] = s0;
    s[1] = two.b1.mul_add(last_y, two.a10 * last_s0);
    *carry = Some((last_s0, last_y));
    *ssq = sum;
    done
}

/// A streaming Kalman filter over a time-invariant [`StateSpace`].
#[derive(Debug, Clone)]
pub struct KalmanFilter {
    form: Form,
    m: usize,
    /// T, row-major.
    t: Vec<f64>,
    /// State noise covariance Q (= B Q B'), row-major.
    q: Vec<f64>,
    c: Vec<f64>,
    r: f64,
    /// s(k|k-1) for the next sample.
    s: Vec<f64>,
    /// P(k|k-1) for the next sample; frozen while in the steady state.
    p: Vec<f64>,
    /// The update gain K of the last step.
    gain: Vec<f64>,
    /// The innovation variance F of the last step.
    f: f64,
    // Scratch for the covariance recursion, so a step allocates nothing.
    pc: Vec<f64>,
    tmp: Vec<f64>,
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
    /// `(s_0, y)` of the last sample of a [`TwoState`] stretch, from which the next chunk
    /// continues it exactly as one call would; `None` outside such a stretch.
    two_carry: Option<(f64, f64)>,
    degenerate_at: Option<usize>,
    missing: usize,
    /// What the smoother needs from the forward pass; None unless smoothing.
    log: Option<TransientLog>,
}

/// The per-sample quantities of the samples filtered by the full recursion (the transient
/// and missing samples), and the constant ones of the steady state, for [`smooth`].
#[derive(Debug, Clone, Default)]
struct TransientLog {
    /// Sample indices of the records, increasing.
    index: Vec<usize>,
    /// Per record, `RECORD_HEAD + 2 m` values: predicted, F, v (NaN: no update), then
    /// `P(k|k-1) C'` and `K`.
    data: Vec<f64>,
    /// The steady state's `A` (row-major), `P C' = K F` and F, from the last time it was
    /// entered (a re-converged gain equals the earlier one to the convergence tolerance).
    steady: Option<(Vec<f64>, Vec<f64>, f64)>,
}

const RECORD_HEAD: usize = 3;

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
        let flat = |a: &[Vec<f64>]| a.iter().flatten().copied().collect::<Vec<f64>>();
        Ok(KalmanFilter {
            form: ss.form,
            m,
            t: flat(&ss.transition),
            q: flat(&ss.state_noise_covariance),
            c: ss.observation.clone(),
            r: ss.measurement_variance,
            s: ss.initial_state.clone(),
            p: flat(&ss.initial_covariance),
            gain: vec![0.0; m],
            f: f64::NAN,
            pc: vec![0.0; m],
            tmp: vec![0.0; m * m],
            steady: None,
            use_steady: opts.steady_state,
            monitor: ConvergenceMonitor::new(opts.convergence_tolerance, m),
            converged_at: None,
            samples: 0,
            loglik_sum: 0.0,
            steady_ssq: 0.0,
            steady_n: 0,
            two_carry: None,
            degenerate_at: None,
            missing: 0,
            log: None,
        })
    }

    /// Filters one sample.
    pub fn step(&mut self, y: f64) -> Step {
        let predicted = dot(&self.c, &self.s);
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
        &self.gain
    }

    /// The innovation variance F of the last step, nm^2 (NaN before the first step).
    pub fn innovation_variance(&self) -> f64 {
        self.f
    }

    /// The predicted state s(k|k-1) for the next sample.
    pub fn predicted_state(&self) -> &[f64] {
        &self.s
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
            if self.steady.is_some() {
                let f: &mut [f64] = if WF { &mut filtered[i..] } else { &mut [] };
                let v: &mut [f64] = if WV { &mut innov[i..] } else { &mut [] };
                let done = self.steady_dispatch::<WF, WV>(&input[i..], f, v);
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

    fn steady_dispatch<const WF: bool, const WV: bool>(
        &mut self,
        y: &[f64],
        f: &mut [f64],
        v: &mut [f64],
    ) -> usize {
        match self.m {
            1 => self.steady_fixed::<1, WF, WV>(y, f, v),
            2 => match self.steady.as_ref().and_then(TwoState::new) {
                Some(two) if fma_available() => self.steady_two::<WF, WV>(&two, y, f, v),
                _ => self.steady_fixed::<2, WF, WV>(y, f, v),
            },
            3 => self.steady_fixed::<3, WF, WV>(y, f, v),
            4 => self.steady_fixed::<4, WF, WV>(y, f, v),
            5 => self.steady_fixed::<5, WF, WV>(y, f, v),
            6 => self.steady_fixed::<6, WF, WV>(y, f, v),
            7 => self.steady_fixed::<7, WF, WV>(y, f, v),
            8 => self.steady_fixed::<8, WF, WV>(y, f, v),
            _ => self.steady_dyn::<WF, WV>(y, f, v),
        }
    }

    /// The steady-state loop of a two-dimensional [`TwoState`] recursion with fused
    /// multiply-adds (the caller has checked [`fma_available`]).
    fn steady_two<const WF: bool, const WV: bool>(
        &mut self,
        two: &TwoState,
        y: &[f64],
        out_f: &mut [f64],
        out_v: &mut [f64],
    ) -> usize {
        let mut s = [self.s[0], self.s[1]];
        let (ssq, carry) = (&mut self.steady_ssq, &mut self.two_carry);
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `steady_dispatch` calls this only when the CPU has FMA, the function's
        // only requirement.
        let n = unsafe { steady_loop_two_fma::<WF, WV>(two, &mut s, carry, ssq, y, out_f, out_v) };
        #[cfg(not(target_arch = "x86_64"))]
        let n = steady_loop_two::<WF, WV>(two, &mut s, carry, ssq, y, out_f, out_v);
        self.s.copy_from_slice(&s);
        self.steady_n += n;
        n
    }

    /// The steady-state loop for a fixed dimension M, specialised to the structure.
    fn steady_fixed<const M: usize, const WF: bool, const WV: bool>(
        &mut self,
        y: &[f64],
        out_f: &mut [f64],
        out_v: &mut [f64],
    ) -> usize {
        let Some(st) = self.steady.as_ref() else {
            return 0;
        };
        let mut s = [0.0; M];
        s.copy_from_slice(&self.s);
        let mut b = [0.0; M];
        b.copy_from_slice(&st.b);
        let column0 = || {
            let mut a0 = [0.0; M];
            for i in 0..M {
                a0[i] = st.a[i * M];
            }
            a0
        };
        let ssq = &mut self.steady_ssq;
        let n = match st.structure {
            Structure::Observer => {
                let rec = ObserverStep { a0: column0(), b };
                steady_loop::<M, WF, WV, _>(&rec, st.ck, &mut s, ssq, y, out_f, out_v)
            }
            Structure::Companion => {
                let mut row0 = [0.0; M];
                row0.copy_from_slice(&st.a[..M]);
                let rec = CompanionStep {
                    a0: column0(),
                    row0,
                    b,
                };
                steady_loop::<M, WF, WV, _>(&rec, st.ck, &mut s, ssq, y, out_f, out_v)
            }
            Structure::Dense => {
                let mut a = [[0.0; M]; M];
                for (i, row) in a.iter_mut().enumerate() {
                    row.copy_from_slice(&st.a[i * M..(i + 1) * M]);
                }
                let mut c = [0.0; M];
                c.copy_from_slice(&self.c);
                let rec = DenseStep { a, b, c };
                steady_loop::<M, WF, WV, _>(&rec, st.ck, &mut s, ssq, y, out_f, out_v)
            }
        };
        self.s.copy_from_slice(&s);
        self.steady_n += n;
        n
    }

    /// The steady-state loop for dimensions above 8: dense, over slices.
    fn steady_dyn<const WF: bool, const WV: bool>(
        &mut self,
        y: &[f64],
        out_f: &mut [f64],
        out_v: &mut [f64],
    ) -> usize {
        let Some(st) = self.steady.as_ref() else {
            return 0;
        };
        let m = self.m;
        let next = &mut self.pc;
        let mut ssq = self.steady_ssq;
        let mut n = 0;
        for (k, &yk) in y.iter().enumerate() {
            if !yk.is_finite() {
                break;
            }
            let pred = dot(&self.c, &self.s);
            let v = yk - pred;
            if WF {
                out_f[k] = pred + st.ck * v;
            }
            if WV {
                out_v[k] = v;
            }
            ssq += v * v;
            for i in 0..m {
                let mut acc = st.b[i] * yk;
                for j in 0..m {
                    acc += st.a[i * m + j] * self.s[j];
                }
                next[i] = acc;
            }
            self.s.copy_from_slice(next);
            n = k + 1;
        }
        self.steady_ssq = ssq;
        self.steady_n += n;
        n
    }

    /// One step of the full recursion; returns (filtered, innovation).
    fn full_step(&mut self, y: f64) -> (f64, f64) {
        let m = self.m;
        let k_index = self.samples;
        let pred = dot(&self.c, &self.s);
        for i in 0..m {
            self.pc[i] = dot(&self.p[i * m..(i + 1) * m], &self.c);
        }
        let f = dot(&self.c, &self.pc) + self.r;
        self.f = f;
        let usable = f > 0.0 && f.is_finite();
        if !usable && self.degenerate_at.is_none() {
            self.degenerate_at = Some(k_index);
        }
        let updates = y.is_finite() && usable;
        if updates {
            for i in 0..m {
                self.gain[i] = self.pc[i] / f;
            }
        }
        if let Some(log) = self.log.as_mut() {
            log.index.push(k_index);
            let v = if updates { y - pred } else { f64::NAN };
            log.data.extend_from_slice(&[pred, f, v]);
            log.data.extend_from_slice(&self.pc);
            log.data.extend_from_slice(&self.gain);
        }
        let (filtered, innovation) = if updates {
            let v = y - pred;
            self.loglik_sum += (LN_2PI + f.ln()) + v * v / f;
            for i in 0..m {
                self.s[i] += self.gain[i] * v;
            }
            for i in 0..m {
                for j in 0..m {
                    self.p[i * m + j] -= self.gain[i] * self.pc[j];
                }
            }
            (dot(&self.c, &self.s), v)
        } else {
            // Missing sample: no update, and the convergence history no longer applies.
            if !y.is_finite() {
                self.missing += 1;
            }
            self.monitor.reset();
            (pred, f64::NAN)
        };
        let converged = updates && self.monitor.observe(&self.gain, f);
        if converged && self.converged_at.is_none() {
            self.converged_at = Some(k_index + 1);
        }
        if converged && self.use_steady {
            self.enter_steady();
        }
        // Predict: s <- T s, P <- T P T' + Q (symmetrised against rounding drift).
        for i in 0..m {
            self.pc[i] = dot(&self.t[i * m..(i + 1) * m], &self.s);
        }
        self.s.copy_from_slice(&self.pc);
        for i in 0..m {
            for j in 0..m {
                self.tmp[i * m + j] = (0..m).map(|l| self.t[i * m + l] * self.p[l * m + j]).sum();
            }
        }
        for i in 0..m {
            for j in 0..=i {
                let v: f64 = (0..m)
                    .map(|l| self.tmp[i * m + l] * self.t[j * m + l])
                    .sum();
                let qv = 0.5 * (self.q[i * m + j] + self.q[j * m + i]);
                self.p[i * m + j] = v + qv;
                self.p[j * m + i] = v + qv;
            }
        }
        (filtered, innovation)
    }

    fn enter_steady(&mut self) {
        let m = self.m;
        let tk: Vec<f64> = (0..m)
            .map(|i| dot(&self.t[i * m..(i + 1) * m], &self.gain))
            .collect();
        let mut a = self.t.clone();
        for i in 0..m {
            for j in 0..m {
                a[i * m + j] -= tk[i] * self.c[j];
            }
        }
        let structure = Structure::detect(&a, &self.c, m);
        if let Some(log) = self.log.as_mut() {
            let pc = self.gain.iter().map(|k| k * self.f).collect();
            log.steady = Some((a.clone(), pc, self.f));
        }
        self.steady = Some(SteadyState {
            a,
            b: tk,
            ck: dot(&self.c, &self.gain),
            structure,
        });
        self.steady_ssq = 0.0;
        self.steady_n = 0;
        self.two_carry = None;
    }

    fn leave_steady(&mut self) {
        if self.steady_n > 0 {
            self.loglik_sum +=
                self.steady_n as f64 * (LN_2PI + self.f.ln()) + self.steady_ssq / self.f;
        }
        self.steady_ssq = 0.0;
        self.steady_n = 0;
        self.steady = None;
        self.two_carry = None;
        self.monitor.reset();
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
        return Err(AnalysisError::UnusableModel {
            model: format!("{:?} state space", ss.form),
            reason: format!("innovation variance is not positive at sample {k}"),
        });
    }
    Ok(FilterRun {
        form: ss.form,
        filtered,
        loglik: kf.loglik(),
        converged_at: kf.converged_at(),
        steady_state_gain: kf.gain.clone(),
        steady_state_innovation_variance: kf.f,
        innovation_variances_head: head,
    })
}

/// Fixed-interval smoother: `C s(k|N)`, the estimate of the signal at each sample from the
/// whole record (Rauch, Tung & Striebel 1965, in the backward form of de Jong 1989 / Durbin &
/// Koopman 2012, sec. 4.4.4, which needs no inverse of `P(k+1|k)`, singular for the ARMA
/// forms without measurement noise):
/// ```text
/// r(N-1) = 0,   r(k-1) = C' v(k) / F(k) + L(k)' r(k),   L(k) = T (I - K(k) C)
/// C s(k|N) = predicted(k) + (P(k|k-1) C') . r(k-1)
/// ```
/// (a missing sample has `r(k-1) = T' r(k)`). The forward pass is [`KalmanFilter`] with the
/// same options, so the steady state is used in both directions; the backward pass keeps
/// only the innovations (in the output buffer) and the transient's few records, so memory is
/// the N outputs plus O(m) per sample of the transient (with `steady_state: false` that is
/// every sample: about (3 + 2m) x 8 bytes each). Time O(N m^2).
pub fn smooth(ss: &StateSpace, y: &[f64], opts: &KalmanOptions) -> Result<Vec<f64>, AnalysisError> {
    let mut kf = KalmanFilter::new(ss, opts)?;
    kf.log = Some(TransientLog::default());
    let n = y.len();
    let mut out = vec![0.0; n];
    kf.innovations(y, &mut out);
    if let Some(k) = kf.degenerate_at() {
        return Err(AnalysisError::UnusableModel {
            model: format!("{:?} state space", ss.form),
            reason: format!("innovation variance is not positive at sample {k}"),
        });
    }
    let log = kf.log.take().unwrap_or_default();
    let m = kf.m;
    let (t, c) = (&kf.t, &kf.c);
    let stride = RECORD_HEAD + 2 * m;
    let mut r = vec![0.0; m];
    let mut u = vec![0.0; m];
    let mut end = n;
    for next in (0..=log.index.len()).rev() {
        // Samples after the previous record and before `end` were filtered in the steady
        // state; the record (if any) is the sample just before them.
        let rec_k = if next > 0 {
            Some(log.index[next - 1])
        } else {
            None
        };
        let start = rec_k.map_or(0, |k| k + 1);
        if start < end {
            let Some((a, pc, f)) = log.steady.as_ref() else {
                return Err(AnalysisError::InvalidOption {
                    name: "smoother",
                    reason: format!("no filter record for samples {start}..{end}"),
                });
            };
            let seg = (&y[start..end], &mut out[start..end]);
            match m {
                1 => smooth_steady::<1>(a, pc, c, *f, seg.0, seg.1, &mut r),
                2 => smooth_steady::<2>(a, pc, c, *f, seg.0, seg.1, &mut r),
                3 => smooth_steady::<3>(a, pc, c, *f, seg.0, seg.1, &mut r),
                4 => smooth_steady::<4>(a, pc, c, *f, seg.0, seg.1, &mut r),
                5 => smooth_steady::<5>(a, pc, c, *f, seg.0, seg.1, &mut r),
                6 => smooth_steady::<6>(a, pc, c, *f, seg.0, seg.1, &mut r),
                7 => smooth_steady::<7>(a, pc, c, *f, seg.0, seg.1, &mut r),
                8 => smooth_steady::<8>(a, pc, c, *f, seg.0, seg.1, &mut r),
                _ => {
                    for k in (start..end).rev() {
                        let v = out[k];
                        for j in 0..m {
                            u[j] = (0..m).map(|i| a[i * m + j] * r[i]).sum::<f64>() + c[j] * v / f;
                        }
                        r.copy_from_slice(&u);
                        out[k] = (y[k] - v) + dot(pc, &r);
                    }
                }
            }
        }
        let Some(k) = rec_k else {
            break;
        };
        let rec = &log.data[(next - 1) * stride..next * stride];
        let (pred, f, v) = (rec[0], rec[1], rec[2]);
        let (pc, gain) = rec[RECORD_HEAD..].split_at(m);
        // u = T' r; then L' r = u - C' (K . u), plus C' v / F when updated.
        for j in 0..m {
            u[j] = (0..m).map(|i| t[i * m + j] * r[i]).sum();
        }
        if v.is_nan() {
            r.copy_from_slice(&u);
        } else {
            let ku = dot(gain, &u);
            for j in 0..m {
                r[j] = u[j] - c[j] * ku + c[j] * v / f;
            }
        }
        out[k] = pred + dot(pc, &r);
        end = k;
    }
    Ok(out)
}

/// The smoother's backward steady-state loop over `y`/`out` (which holds the innovations on
/// entry): `r <- A' r + C' v / F`, `out = (y - v) + (P C') . r`.
fn smooth_steady<const M: usize>(
    a: &[f64],
    pc: &[f64],
    c: &[f64],
    f: f64,
    y: &[f64],
    out: &mut [f64],
    r: &mut [f64],
) {
    let mut at = [[0.0; M]; M];
    for i in 0..M {
        for j in 0..M {
            at[j][i] = a[i * M + j];
        }
    }
    let mut cf = [0.0; M];
    let mut p = [0.0; M];
    for j in 0..M {
        cf[j] = c[j] / f;
        p[j] = pc[j];
    }
    let mut rr = [0.0; M];
    rr.copy_from_slice(r);
    for (&yk, o) in y.iter().zip(out.iter_mut()).rev() {
        let v = *o;
        let mut next = [0.0; M];
        for j in 0..M {
            let mut acc = cf[j] * v;
            for i in 0..M {
                acc += at[j][i] * rr[i];
            }
            next[j] = acc;
        }
        rr = next;
        *o = (yk - v) + dot_fixed(&p, &rr);
    }
    r.copy_from_slice(&rr);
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
    let square = |a: &[Vec<f64>]| a.len() == m && a.iter().all(|r| r.len() == m);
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
        .flatten()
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

fn dot(a: &[f64], b: &[f64]) -> f64 {
    // Same order and start value as `dot_fixed`, so both loops round alike.
    a.iter().zip(b).fold(0.0, |acc, (x, y)| acc + x * y)
}

#[inline(always)]
fn dot_fixed<const M: usize>(a: &[f64; M], b: &[f64; M]) -> f64 {
    let mut acc = 0.0;
    for i in 0..M {
        acc += a[i] * b[i];
    }
    acc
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
