//! ARMA(p, q) estimation by the Hannan-Rissanen procedure (the modern form of the paper's
//! "long autoregressive model" method).
//!
//! References: Hannan & Rissanen, "Recursive estimation of mixed autoregressive-moving
//! average order", Biometrika 69(1):81-94 (1982); Brockwell & Davis, *Introduction to Time
//! Series and Forecasting* (3rd ed., 2016), 5.1.4; conventions exactly as statsmodels
//! `tsa.arima.estimators.hannan_rissanen(x, p, q, demean=False)` (0.15):
//!
//! 1. Long AR of order `L` (default `max(floor(ln(N)^2), 2 max(p, q))`, Gomez & Maravall 2001)
//!    by Yule-Walker on the demeaned biased autocovariance; residuals
//!    `e_t = x_t - sum_{i=1}^L pi_i x_{t-i}` for `t = L..N-1` (on `x` as given).
//! 2. Least squares of `x_t` on `x_{t-1..t-p}, e_{t-1..t-q}` over `t = L+q..N-1`
//!    (`n = N - L - q` rows), `sigma2 = SSR/(n - p - q)`.
//! 3. Bias correction, applied iff requested and the step-2 estimate is stationary and
//!    invertible: `Z_t = x_t - sum phi_i x_{t-i} - sum theta_j Z_{t-j}` for `t >= m = max(p,q)`
//!    (`Z_t = 0` before), `V = Z / phi(B)` (IIR), `W_t = Z_t - sum theta_j Z_{t-j}` (FIR, as
//!    statsmodels does), least squares of `Z_t` on `V_{t-1..t-p}, W_{t-1..t-q}` over
//!    `t = m..N-1`, the coefficients added to (phi, theta), and `sigma2 = SSR/n` of the step-2
//!    design at the corrected parameters.
//!
//! For q = 0 the result is statsmodels' conditional least squares: `x_t` on `x_{t-1..t-p}`
//! over `t = p..N-1`, `sigma2 = SSR/(n - p)`; for p = q = 0 the variance about the mean.
//!
//! Complexity and memory (statsmodels builds an N x L lag matrix; this does not): the long-AR
//! residuals are an FIR filter computed by FFT overlap-save (O(N log M), M ~ 64 L). In
//! [`hannan_rissanen`] they are never stored: each block of residuals feeds the step-2 normal
//! equations `X'X`, `X'y`, `y'y` (at most 12 x 12) while it is in cache, so the fit needs
//! O(M) memory. Step 3 is one more streaming pass (Z, V, W generated block by block; for the
//! low orders of the paper's candidates the two all-pole recursions Z and V run interleaved in
//! one loop, so their latency chains overlap). The
//! small systems are solved by nalgebra's Cholesky decomposition in f64. The all-pole filters
//! and the Gram sums round with fused multiply-adds on every CPU; where [`cpu::features`]
//! allows they are compiled with the FMA (and AVX2) instructions, otherwise the same code
//! calls the software `fma` (`DRIFTLAB_PORTABLE=1` forces that twin). Both give the same
//! bits; the unit tests hold each kernel to its twin. [`long_ar_residuals`] and
//! [`hannan_rissanen_from_residuals`] offer the same computation with a stored residual
//! series (N - L values) for callers that want the residuals.

use nalgebra::{DMatrix, DVector};
use realfft::RealFftPlanner;
use realfft::num_complex::Complex;
use serde::{Deserialize, Serialize};

use super::ar::{is_invertible, is_stationary, prediction_errors, yule_walker};
use super::correlation::{accurate_mean, demeaned_autocovariance_checked, worker_count};
use super::cpu;
use super::{AnalysisError, ArmaModel};

/// Largest AR order accepted.
pub const MAX_AR_ORDER: usize = 8;
/// Largest MA order accepted.
pub const MAX_MA_ORDER: usize = 4;

/// Options of the Hannan-Rissanen procedure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default)]
pub struct HannanRissanenOptions {
    /// Order L of the long AR; `None` = `max(floor(ln(N)^2), 2 max(p, q))`.
    pub initial_ar_order: Option<usize>,
    /// Apply the step-3 bias correction when the step-2 estimate is stationary and
    /// invertible (statsmodels' default `unbiased=None`); `false` never applies it.
    pub unbiased: bool,
}

impl Default for HannanRissanenOptions {
    fn default() -> Self {
        Self {
            initial_ar_order: None,
            unbiased: true,
        }
    }
}

/// A Hannan-Rissanen estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HannanRissanenFit {
    /// The estimated model ("+" MA sign); `sigma2` as statsmodels computes it (see module doc).
    pub model: ArmaModel,
    /// Long-AR order L used in step 1.
    pub initial_ar_order: usize,
    /// Whether the step-3 bias correction was applied.
    pub bias_corrected: bool,
}

/// statsmodels' default long-AR order: `max(floor(ln(N)^2), 2 max(p, q))`.
pub fn default_initial_ar_order(n: usize, p: usize, q: usize) -> usize {
    let ln = (n.max(1) as f64).ln();
    ((ln * ln).floor() as usize).max(2 * p.max(q))
}

/// Hannan-Rissanen ARMA(p, q) fit of an already demeaned series `x` (`p <= 8`, `q <= 4`).
pub fn hannan_rissanen(
    x: &[f64],
    p: usize,
    q: usize,
    opts: &HannanRissanenOptions,
) -> Result<HannanRissanenFit, AnalysisError> {
    check_orders(p, q)?;
    let l = opts
        .initial_ar_order
        .unwrap_or_else(|| default_initial_ar_order(x.len(), p, q));
    if q == 0 {
        return conditional_least_squares(x, p, l);
    }
    check_length(x.len(), p, q, l)?;
    let acov = demeaned_autocovariance_checked(x, l)?;
    let long = yule_walker(&acov, l)?;
    let workers = worker_count(x.len());
    let mut fits = hannan_rissanen_streamed(x, &[(p, q)], &long.phi, opts.unbiased, workers, None)?;
    fits.pop().unwrap_or_else(|| Err(singular(p, q, "step 2")))
}

/// Hannan-Rissanen fits of several ARMA(p, q > 0) candidates sharing one long AR
/// (`long_phi`, L = its length) without storing the residual series: the long-AR residuals
/// are produced block by block (FFT overlap-save) and every candidate's step-2 normal
/// equations are accumulated from each block while it is in cache; step 3 streams too.
/// Memory O(M) per worker. `cancel`, when set, stops the pass with `Cancelled`.
///
/// The outer error is for the shared pass (cancellation); each candidate has its own result.
pub(crate) fn hannan_rissanen_streamed(
    x: &[f64],
    specs: &[(usize, usize)],
    long_phi: &[f64],
    unbiased: bool,
    workers: usize,
    cancel: Option<&std::sync::atomic::AtomicBool>,
) -> Result<Vec<Result<HannanRissanenFit, AnalysisError>>, AnalysisError> {
    Ok(streamed_step2_fits(x, specs, long_phi, workers, cancel)?
        .into_iter()
        .map(|step2| step2?.finish(x, unbiased))
        .collect())
}

/// A candidate's Hannan-Rissanen fit after the shared step-2 pass: its normal equations,
/// ready for [`Step2Fit::finish`] (the solve and the step-3 pass, one candidate at a time,
/// so that candidates of one long AR can finish on different threads).
pub(crate) struct Step2Fit {
    p: usize,
    q: usize,
    l: usize,
    equations: NormalEquations,
}

impl Step2Fit {
    /// Solves step 2 and, when `unbiased` and allowed, runs step 3 (one pass over `x`).
    pub(crate) fn finish(
        &self,
        x: &[f64],
        unbiased: bool,
    ) -> Result<HannanRissanenFit, AnalysisError> {
        finish_fit(x, self.p, self.q, self.l, &self.equations, unbiased)
    }
}

/// The shared pass of [`hannan_rissanen_streamed`]: every candidate's step-2 normal
/// equations from one streamed long-AR residual pass, or why the candidate cannot be fitted.
pub(crate) fn streamed_step2_fits(
    x: &[f64],
    specs: &[(usize, usize)],
    long_phi: &[f64],
    workers: usize,
    cancel: Option<&std::sync::atomic::AtomicBool>,
) -> Result<Vec<Result<Step2Fit, AnalysisError>>, AnalysisError> {
    let l = long_phi.len();
    let n = x.len();
    let checks: Vec<Result<(), AnalysisError>> = specs
        .iter()
        .map(|&(p, q)| {
            check_orders(p, q)?;
            if q == 0 {
                return Err(AnalysisError::InvalidOption {
                    name: "q",
                    reason: "the streamed Hannan-Rissanen steps need q >= 1".to_string(),
                });
            }
            check_length(n, p, q, l)
        })
        .collect();
    let valid: Vec<(usize, usize)> = specs
        .iter()
        .zip(&checks)
        .filter(|(_, c)| c.is_ok())
        .map(|(s, _)| *s)
        .collect();
    let mut step2 = if valid.is_empty() {
        Vec::new()
    } else {
        streamed_step2(x, long_phi, &valid, workers, cancel)?
    }
    .into_iter();
    Ok(specs
        .iter()
        .zip(checks)
        .map(|(&(p, q), check)| {
            check?;
            let equations = step2.next().ok_or_else(|| singular(p, q, "step 2"))?;
            Ok(Step2Fit { p, q, l, equations })
        })
        .collect())
}

fn check_orders(p: usize, q: usize) -> Result<(), AnalysisError> {
    if p > MAX_AR_ORDER {
        return Err(AnalysisError::InvalidOption {
            name: "p",
            reason: format!("AR order {p} exceeds the supported maximum {MAX_AR_ORDER}"),
        });
    }
    if q > MAX_MA_ORDER {
        return Err(AnalysisError::InvalidOption {
            name: "q",
            reason: format!("MA order {q} exceeds the supported maximum {MAX_MA_ORDER}"),
        });
    }
    Ok(())
}

/// Step 2 needs `N - L - q` rows and more rows than its `p + q` coefficients.
fn check_length(n: usize, p: usize, q: usize, l: usize) -> Result<(), AnalysisError> {
    if l == 0 {
        return Err(AnalysisError::InvalidOption {
            name: "initial_ar_order",
            reason: "the long AR order must be at least 1".to_string(),
        });
    }
    let needed = l + q + p + q + 1;
    if n < needed {
        return Err(AnalysisError::TooFewSamples {
            step: "Hannan-Rissanen",
            needed,
            got: n,
        });
    }
    Ok(())
}

/// Residuals of a long AR, `out[i] = e_{L+i} = x_{L+i} - sum_{j=1}^L phi_j x_{L+i-j}` for
/// `i = 0..N-L` (`L = phi.len() >= 1`), by FFT overlap-save. `out` is resized to `N - L`
/// (its allocation is reused).
pub fn long_ar_residuals(x: &[f64], phi: &[f64], out: &mut Vec<f64>) -> Result<(), AnalysisError> {
    let l = phi.len();
    let n = x.len();
    if l == 0 || n <= l {
        return Err(AnalysisError::TooFewSamples {
            step: "long-AR residuals",
            needed: l + 1,
            got: n,
        });
    }
    out.clear();
    out.resize(n - l, 0.0);
    let m = overlap_save_size(l, n);
    let step = m - l; // outputs per block
    let mut planner = RealFftPlanner::<f64>::new();
    let fwd = planner.plan_fft_forward(m);
    let inv = planner.plan_fft_inverse(m);
    let filt = filter_spectrum(phi, m, fwd.as_ref());
    // Blocks are independent: split them over the workers, each writing its own part of out.
    let n_blocks = (n - l).div_ceil(step);
    let workers = worker_count(n).min(n_blocks);
    let per = n_blocks.div_ceil(workers);
    let filt = &filt;
    let (fwd, inv) = (fwd.as_ref(), inv.as_ref());
    let finite = std::thread::scope(|s| {
        let mut rest: &mut [f64] = out;
        let mut handles = Vec::with_capacity(workers);
        for w in 0..workers {
            let first = w * per;
            let end_block = ((w + 1) * per).min(n_blocks);
            let len = (end_block * step).min(n - l) - (first * step).min(n - l);
            let (mine, tail) = std::mem::take(&mut rest).split_at_mut(len);
            rest = tail;
            let mut job = move || fir_blocks(x, l, m, first * step, mine, filt, fwd, inv);
            if w + 1 == workers {
                handles.push(Ok(job()));
            } else {
                handles.push(Err(s.spawn(job)));
            }
        }
        handles.into_iter().all(|h| match h {
            Ok(ok) => ok,
            Err(handle) => handle
                .join()
                .unwrap_or_else(|e| std::panic::resume_unwind(e)),
        })
    });
    if !finite {
        return Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: "the series contains NaN or infinite values".to_string(),
        });
    }
    Ok(())
}

/// FFT size of the long-AR overlap-save filter of order `l` for `n` samples: about 60 times
/// the filter length keeps the overlap overhead small; short series use a small transform.
fn overlap_save_size(l: usize, n: usize) -> usize {
    (64 * (l + 1))
        .next_power_of_two()
        .clamp(1024, 1 << 15)
        .min((n + l).next_power_of_two())
        .max((2 * (l + 1)).next_power_of_two())
}

/// Spectrum of the long-AR filter `[1, -phi]`, pre-scaled by 1/M for the unnormalised
/// inverse FFT.
fn filter_spectrum(
    phi: &[f64],
    m: usize,
    fwd: &dyn realfft::RealToComplex<f64>,
) -> Vec<Complex<f64>> {
    let zero = Complex::new(0.0, 0.0);
    let mut scratch = vec![zero; fwd.get_scratch_len()];
    let mut buf = vec![0.0; m];
    let mut filt = vec![zero; m / 2 + 1];
    let scale = 1.0 / m as f64;
    buf[0] = scale;
    for (dst, v) in buf[1..=phi.len()].iter_mut().zip(phi) {
        *dst = -v * scale;
    }
    fwd.process_with_scratch(&mut buf, &mut filt, &mut scratch)
        .expect("FFT buffers sized by the plan");
    filt
}

/// Step-2 normal equations of every `(p, q)` in `specs` from one streamed pass of long-AR
/// residual blocks, split over `workers` threads by block ranges.
fn streamed_step2(
    x: &[f64],
    long_phi: &[f64],
    specs: &[(usize, usize)],
    workers: usize,
    cancel: Option<&std::sync::atomic::AtomicBool>,
) -> Result<Vec<NormalEquations>, AnalysisError> {
    let l = long_phi.len();
    let n = x.len();
    let m = overlap_save_size(l, n);
    let step = m - l;
    let mut planner = RealFftPlanner::<f64>::new();
    let fwd = planner.plan_fft_forward(m);
    let inv = planner.plan_fft_inverse(m);
    let filt = filter_spectrum(long_phi, m, fwd.as_ref());
    let n_blocks = (n - l).div_ceil(step);
    let workers = workers.clamp(1, n_blocks.max(1));
    let per = n_blocks.div_ceil(workers);
    let ctx = Step2Stream {
        x,
        long_phi,
        m,
        specs,
        filt: &filt,
        fwd: fwd.as_ref(),
        inv: inv.as_ref(),
        cancel,
    };
    let parts: Vec<Result<Vec<GramAccumulator>, AnalysisError>> = if workers == 1 {
        vec![ctx.run(0..n_blocks)]
    } else {
        std::thread::scope(|s| {
            let ctx = &ctx;
            let handles: Vec<_> = (1..workers)
                .map(|w| s.spawn(move || ctx.run(w * per..((w + 1) * per).min(n_blocks))))
                .collect();
            let mut out = vec![ctx.run(0..per.min(n_blocks))];
            for h in handles {
                out.push(h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)));
            }
            out
        })
    };
    let mut total: Option<Vec<GramAccumulator>> = None;
    for part in parts {
        let part = part?;
        match &mut total {
            None => total = Some(part),
            Some(t) => {
                for (a, b) in t.iter_mut().zip(part) {
                    a.merge(b);
                }
            }
        }
    }
    Ok(total
        .unwrap_or_default()
        .into_iter()
        .map(GramAccumulator::finish)
        .collect())
}

/// Shared read-only state of a streamed step-2 pass.
struct Step2Stream<'a> {
    x: &'a [f64],
    long_phi: &'a [f64],
    m: usize,
    specs: &'a [(usize, usize)],
    filt: &'a [Complex<f64>],
    fwd: &'a dyn realfft::RealToComplex<f64>,
    inv: &'a dyn realfft::ComplexToReal<f64>,
    cancel: Option<&'a std::sync::atomic::AtomicBool>,
}

impl Step2Stream<'_> {
    /// Accumulates the step-2 rows whose time falls in the given overlap-save blocks.
    fn run(&self, blocks: std::ops::Range<usize>) -> Result<Vec<GramAccumulator>, AnalysisError> {
        const H: usize = MAX_MA_ORDER;
        let (x, l, m) = (self.x, self.long_phi.len(), self.m);
        let n = x.len();
        let step = m - l;
        let mut accs: Vec<GramAccumulator> = self
            .specs
            .iter()
            .map(|&(p, q)| GramAccumulator::new(p + q))
            .collect();
        let zero = Complex::new(0.0, 0.0);
        let mut scratch = vec![zero; self.fwd.get_scratch_len().max(self.inv.get_scratch_len())];
        let mut buf = vec![0.0; m];
        let mut spec = vec![zero; m / 2 + 1];
        // eb = [e_{s-H}..e_{s-1} | block of e from time s]; look-back before L is never read.
        let mut eb = vec![0.0; H + step];
        let first = l + blocks.start * step;
        for (j, slot) in eb[..H].iter_mut().enumerate() {
            let t = first + j;
            if t >= H && t - H >= l && t - H < n {
                let t = t - H;
                *slot = x[t]
                    - self
                        .long_phi
                        .iter()
                        .enumerate()
                        .map(|(i, f)| f * x[t - 1 - i])
                        .sum::<f64>();
            }
        }
        for b in blocks {
            if self
                .cancel
                .is_some_and(|c| c.load(std::sync::atomic::Ordering::Relaxed))
            {
                return Err(AnalysisError::Cancelled);
            }
            let start = l + b * step; // first residual time of the block
            let count = step.min(n - start);
            let seg_end = (start - l + m).min(n);
            let len = seg_end - (start - l);
            buf[..len].copy_from_slice(&x[start - l..seg_end]);
            buf[len..].fill(0.0);
            self.fwd
                .process_with_scratch(&mut buf, &mut spec, &mut scratch)
                .expect("FFT buffers sized by the plan");
            for (s, h) in spec.iter_mut().zip(self.filt) {
                *s *= h;
            }
            let last = spec.len() - 1;
            spec[0].im = 0.0;
            spec[last].im = 0.0;
            self.inv
                .process_with_scratch(&mut spec, &mut buf, &mut scratch)
                .expect("FFT buffers sized by the plan");
            eb[H..H + count].copy_from_slice(&buf[l..l + count]);
            if !eb[H..H + count].iter().all(|v| v.is_finite()) {
                return Err(AnalysisError::InvalidOption {
                    name: "samples",
                    reason: "the series contains NaN or infinite values".to_string(),
                });
            }
            for (acc, &(p, q)) in accs.iter_mut().zip(self.specs) {
                let mut t0 = start.max(l + q);
                let end = start + count;
                while t0 < end {
                    let t1 = (t0 + FOLD_ROWS).min(end);
                    let mut cols: [&[f64]; MAX_AR_ORDER + MAX_MA_ORDER] =
                        [&[]; MAX_AR_ORDER + MAX_MA_ORDER];
                    for j in 1..=p {
                        cols[j - 1] = &x[t0 - j..t1 - j];
                    }
                    // e_{t-j} sits at eb[H + (t - start) - j]
                    for j in 1..=q {
                        cols[p + j - 1] = &eb[H + t0 - start - j..H + t1 - start - j];
                    }
                    acc.add_block(&cols[..p + q], &x[t0..t1]);
                    t0 = t1;
                }
            }
            eb.copy_within(count..count + H, 0);
        }
        Ok(accs)
    }
}

/// Overlap-save blocks of the long-AR filter: `out[i] = e_{L + first + i}`. Returns whether
/// every output is finite.
#[allow(clippy::too_many_arguments)]
fn fir_blocks(
    x: &[f64],
    l: usize,
    m: usize,
    first: usize,
    out: &mut [f64],
    filt: &[Complex<f64>],
    fwd: &dyn realfft::RealToComplex<f64>,
    inv: &dyn realfft::ComplexToReal<f64>,
) -> bool {
    let n = x.len();
    let step = m - l;
    let zero = Complex::new(0.0, 0.0);
    let mut scratch = vec![zero; fwd.get_scratch_len().max(inv.get_scratch_len())];
    let mut buf = vec![0.0; m];
    let mut spec = vec![zero; m / 2 + 1];
    let mut finite = true;
    for (bi, dst) in out.chunks_mut(step).enumerate() {
        let start = l + first + bi * step; // first output time of the block
        let seg_begin = start - l;
        let seg_end = (seg_begin + m).min(n);
        let len = seg_end - seg_begin;
        buf[..len].copy_from_slice(&x[seg_begin..seg_end]);
        buf[len..].fill(0.0);
        // Lengths are fixed by construction, so the FFTs cannot fail.
        fwd.process_with_scratch(&mut buf, &mut spec, &mut scratch)
            .expect("FFT buffers sized by the plan");
        for (s, h) in spec.iter_mut().zip(filt) {
            *s *= h;
        }
        let last = spec.len() - 1;
        spec[0].im = 0.0;
        spec[last].im = 0.0;
        inv.process_with_scratch(&mut spec, &mut buf, &mut scratch)
            .expect("FFT buffers sized by the plan");
        let count = dst.len();
        dst.copy_from_slice(&buf[l..l + count]);
        finite &= dst.iter().all(|v| v.is_finite());
    }
    finite
}

/// Steps 2 and 3 of Hannan-Rissanen given the long-AR residuals `resid[i] = e_{L+i}` (as from
/// [`long_ar_residuals`]), for `q >= 1`. Lets several candidates share one long-AR pass.
pub fn hannan_rissanen_from_residuals(
    x: &[f64],
    p: usize,
    q: usize,
    initial_ar_order: usize,
    resid: &[f64],
    unbiased: bool,
) -> Result<HannanRissanenFit, AnalysisError> {
    check_orders(p, q)?;
    let l = initial_ar_order;
    let n = x.len();
    if q == 0 {
        return Err(AnalysisError::InvalidOption {
            name: "q",
            reason: "the residual-based Hannan-Rissanen steps need an MA order of at least 1"
                .to_string(),
        });
    }
    check_length(n, p, q, l)?;
    if resid.len() != n - l {
        return Err(AnalysisError::InvalidOption {
            name: "resid",
            reason: format!(
                "expected {} long-AR residuals for N = {n} and L = {l}, got {}",
                n - l,
                resid.len()
            ),
        });
    }
    // Step 2: x_t on x_{t-1..t-p}, e_{t-1..t-q}, t = L+q..N-1; e_s = resid[s - L].
    let ne2 = lagged_regression(x, p, resid, l, q, l + q);
    finish_fit(x, p, q, l, &ne2, unbiased)
}

/// Solves step 2 from its normal equations and applies step 3 when asked and allowed.
fn finish_fit(
    x: &[f64],
    p: usize,
    q: usize,
    l: usize,
    ne2: &NormalEquations,
    unbiased: bool,
) -> Result<HannanRissanenFit, AnalysisError> {
    let k = p + q;
    let beta = ne2.solve().ok_or_else(|| singular(p, q, "step 2"))?;
    let rows2 = ne2.rows as f64;
    let mut phi = beta[..p].to_vec();
    let mut theta = beta[p..].to_vec();
    let mut sigma2 = ne2.ssr(&beta) / (rows2 - k as f64);
    let mut bias_corrected = false;
    if unbiased && is_stationary(&phi) && is_invertible(&theta) {
        let ne3 = bias_correction_regression(x, &phi, &theta);
        let delta = ne3.solve().ok_or_else(|| singular(p, q, "step 3"))?;
        for (v, d) in phi.iter_mut().zip(&delta[..p]) {
            *v += d;
        }
        for (v, d) in theta.iter_mut().zip(&delta[p..]) {
            *v += d;
        }
        let corrected: Vec<f64> = phi.iter().chain(&theta).copied().collect();
        sigma2 = ne2.ssr(&corrected) / rows2;
        bias_corrected = true;
    }
    if !sigma2.is_finite() || phi.iter().chain(&theta).any(|v| !v.is_finite()) {
        return Err(singular(p, q, "the estimate"));
    }
    Ok(HannanRissanenFit {
        model: ArmaModel { phi, theta, sigma2 },
        initial_ar_order: l,
        bias_corrected,
    })
}

fn singular(p: usize, q: usize, what: &str) -> AnalysisError {
    AnalysisError::UnusableModel {
        model: if q == 0 {
            format!("AR({p})")
        } else {
            format!("ARMA({p},{q})")
        },
        reason: format!("the least-squares system of {what} is singular"),
    }
}

/// q = 0: statsmodels' conditional least squares (or the variance for p = 0).
fn conditional_least_squares(
    x: &[f64],
    p: usize,
    l: usize,
) -> Result<HannanRissanenFit, AnalysisError> {
    let n = x.len();
    if n < 2 * p + 1 || n < 2 {
        return Err(AnalysisError::TooFewSamples {
            step: "AR least squares",
            needed: (2 * p + 1).max(2),
            got: n,
        });
    }
    let (phi, sigma2) = if p == 0 {
        let mean = accurate_mean(x);
        let ss: f64 = x.iter().map(|v| (v - mean) * (v - mean)).sum();
        (Vec::new(), ss / n as f64)
    } else {
        let ne = lagged_regression(x, p, &[], 0, 0, p);
        let beta = ne
            .solve()
            .ok_or_else(|| singular(p, 0, "AR least squares"))?;
        let s2 = ne.ssr(&beta) / (ne.rows - p) as f64;
        (beta, s2)
    };
    if !sigma2.is_finite() {
        return Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: "the series contains NaN or infinite values".to_string(),
        });
    }
    Ok(HannanRissanenFit {
        model: ArmaModel {
            phi,
            theta: Vec::new(),
            sigma2,
        },
        initial_ar_order: l,
        bias_corrected: false,
    })
}

// ---------------------------------------------------------------------------------------
// Streaming normal equations.

/// Rows per block: the block's columns stay in cache while all their products are summed.
const FOLD_ROWS: usize = 4096;

/// Accumulated `X'X`, `X'y`, `y'y` and the row count.
#[derive(Debug, Clone)]
struct NormalEquations {
    xtx: DMatrix<f64>,
    xty: DVector<f64>,
    yty: f64,
    rows: usize,
}

impl NormalEquations {
    /// Least-squares coefficients by Cholesky; `None` if `X'X` is not positive definite to
    /// working precision.
    fn solve(&self) -> Option<Vec<f64>> {
        let chol = self.xtx.clone().cholesky()?;
        // Relative pivot test: a pivot lost to rounding means collinear columns.
        let l = chol.l_dirty();
        let collinear = (0..self.xtx.nrows()).any(|i| {
            let pivot = l[(i, i)] * l[(i, i)];
            pivot.is_nan() || pivot <= 1e-13 * self.xtx[(i, i)]
        });
        if collinear {
            return None;
        }
        Some(chol.solve(&self.xty).as_slice().to_vec())
    }

    /// Sum of squared residuals `y'y - 2 b'X'y + b'X'X b` at coefficients `b`.
    fn ssr(&self, b: &[f64]) -> f64 {
        let b = DVector::from_column_slice(b);
        let quad = b.dot(&(&self.xtx * &b));
        let lin = b.dot(&self.xty);
        (self.yty - 2.0 * lin + quad).max(0.0)
    }
}

/// Normal equations accumulated block by block from column slices (no design matrix).
struct GramAccumulator {
    k: usize,
    xtx: Vec<f64>,
    xty: Vec<f64>,
    yty: f64,
    rows: usize,
}

impl GramAccumulator {
    fn new(k: usize) -> Self {
        Self {
            k,
            xtx: vec![0.0; k * k],
            xty: vec![0.0; k],
            yty: 0.0,
            rows: 0,
        }
    }

    /// Adds the rows of one block: `cols[a][i]` is regressor a of row i, `y[i]` its response.
    /// Each block's sums are formed with independent lanes and then added to the totals, so
    /// rounding grows with the square root of the number of blocks.
    fn add_block(&mut self, cols: &[&[f64]], y: &[f64]) {
        let k = self.k;
        debug_assert_eq!(cols.len(), k);
        let c = k + 1;
        let mut all: [&[f64]; MAX_AR_ORDER + MAX_MA_ORDER + 1] =
            [&[]; MAX_AR_ORDER + MAX_MA_ORDER + 1];
        all[..k].copy_from_slice(cols);
        all[k] = y;
        let mut sums = [0.0; (MAX_AR_ORDER + MAX_MA_ORDER + 1) * (MAX_AR_ORDER + MAX_MA_ORDER + 1)];
        gram_block(&all[..c], &mut sums[..c * c]);
        for a in 0..k {
            self.xty[a] += sums[a * c + k];
            for b in a..k {
                self.xtx[a * k + b] += sums[a * c + b];
            }
        }
        self.yty += sums[k * c + k];
        self.rows += y.len();
    }

    /// Adds another accumulator's sums (same k).
    fn merge(&mut self, other: GramAccumulator) {
        for (a, b) in self.xtx.iter_mut().zip(&other.xtx) {
            *a += b;
        }
        for (a, b) in self.xty.iter_mut().zip(&other.xty) {
            *a += b;
        }
        self.yty += other.yty;
        self.rows += other.rows;
    }

    fn finish(self) -> NormalEquations {
        let k = self.k;
        // The upper triangle holds the sums; the lower is its mirror.
        let xtx = DMatrix::from_fn(k, k, |a, b| self.xtx[a.min(b) * k + a.max(b)]);
        NormalEquations {
            xtx,
            xty: DVector::from_vec(self.xty),
            yty: self.yty,
            rows: self.rows,
        }
    }
}

/// Least squares of `x_t` on `x_{t-1..t-p}` and `e_{t-1..t-q}` over `t = t_begin..N-1`, where
/// `e_s = resid[s - resid_offset]` (step 2 of Hannan-Rissanen; with q = 0, plain AR least
/// squares). The columns are slices of `x` and `resid` themselves.
fn lagged_regression(
    x: &[f64],
    p: usize,
    resid: &[f64],
    resid_offset: usize,
    q: usize,
    t_begin: usize,
) -> NormalEquations {
    let n = x.len();
    let mut acc = GramAccumulator::new(p + q);
    let mut cols: Vec<&[f64]> = Vec::with_capacity(p + q);
    let mut t0 = t_begin;
    while t0 < n {
        let t1 = (t0 + FOLD_ROWS).min(n);
        cols.clear();
        for j in 1..=p {
            cols.push(&x[t0 - j..t1 - j]);
        }
        for j in 1..=q {
            cols.push(&resid[t0 - j - resid_offset..t1 - j - resid_offset]);
        }
        acc.add_block(&cols, &x[t0..t1]);
        t0 = t1;
    }
    acc.finish()
}

/// Step 3 of Hannan-Rissanen: generates Z, V, W block by block (statsmodels' recursions,
/// see the module doc) and regresses `Z_t` on `V_{t-1..t-p}`, `W_{t-1..t-q}`, `t = m..N-1`.
/// Memory: three block buffers with a look-back of `H` samples.
fn bias_correction_regression(x: &[f64], phi: &[f64], theta: &[f64]) -> NormalEquations {
    const H: usize = if MAX_AR_ORDER > MAX_MA_ORDER {
        MAX_AR_ORDER
    } else {
        MAX_MA_ORDER
    };
    let (p, q) = (phi.len(), theta.len());
    let m = p.max(q);
    let n = x.len();
    // Buffers hold [look-back H | block]; Z, V, W are zero before t = m.
    let mut zb = vec![0.0; H + FOLD_ROWS];
    let mut vb = vec![0.0; H + FOLD_ROWS];
    let mut wb = vec![0.0; H + FOLD_ROWS];
    let mut ub = vec![0.0; FOLD_ROWS];
    let neg_theta: Vec<f64> = theta.iter().map(|v| -v).collect();
    let mut acc = GramAccumulator::new(p + q);
    let mut t0 = m;
    while t0 < n {
        let b = (n - t0).min(FOLD_ROWS);
        let t1 = t0 + b;
        // u_t = x_t - sum phi_j x_{t-j} (FIR, vectorised); Z = u / theta(B) (IIR);
        // W_t = Z_t - sum theta_j Z_{t-j} = 2 Z_t - u_t; V = Z / phi(B) (IIR).
        let u = &mut ub[..b];
        prediction_errors(phi, &x[t0 - p..t1], u);
        iir_pair(&neg_theta, phi, u, &mut zb, &mut vb, H);
        for ((w, z), ui) in wb[H..H + b].iter_mut().zip(&zb[H..H + b]).zip(u.iter()) {
            *w = 2.0 * z - ui;
        }
        let mut cols: [&[f64]; MAX_AR_ORDER + MAX_MA_ORDER] = [&[]; MAX_AR_ORDER + MAX_MA_ORDER];
        for j in 1..=p {
            cols[j - 1] = &vb[H - j..H - j + b];
        }
        for j in 1..=q {
            cols[p + j - 1] = &wb[H - j..H - j + b];
        }
        acc.add_block(&cols[..p + q], &zb[H..H + b]);
        for buf in [&mut zb, &mut vb, &mut wb] {
            buf.copy_within(b..b + H, 0);
        }
        t0 = t1;
    }
    acc.finish()
}

/// All-pole filter `out[h + i] = input[i] + sum_j c_j out[h + i - 1 - j]` over the block,
/// with the previous outputs in `out[..h]` (newest last). Monomorphised per order so the
/// state stays in registers along the serial dependency.
fn iir(c: &[f64], input: &[f64], out: &mut [f64], h: usize) {
    match c.len() {
        0 => out[h..h + input.len()].copy_from_slice(input),
        1 => iir_n::<1>(c, input, out, h),
        2 => iir_n::<2>(c, input, out, h),
        3 => iir_n::<3>(c, input, out, h),
        4 => iir_n::<4>(c, input, out, h),
        5 => iir_n::<5>(c, input, out, h),
        6 => iir_n::<6>(c, input, out, h),
        7 => iir_n::<7>(c, input, out, h),
        _ => iir_n::<8>(c, input, out, h),
    }
}

fn iir_n<const ORD: usize>(c: &[f64], input: &[f64], out: &mut [f64], h: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        if cpu::features().fma {
            // SAFETY: the CPU supports FMA (checked just above).
            unsafe { iir_fma::<ORD>(c, input, out, h) };
            return;
        }
    }
    iir_kernel::<ORD>(c, input, out, h);
}

/// [`iir_kernel`] compiled with the FMA instruction: the same operations, so the same bits,
/// but `f64::mul_add` is one instruction instead of a call.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "fma")]
fn iir_fma<const ORD: usize>(c: &[f64], input: &[f64], out: &mut [f64], h: usize) {
    iir_kernel::<ORD>(c, input, out, h);
}

#[inline(always)]
fn iir_kernel<const ORD: usize>(c: &[f64], input: &[f64], out: &mut [f64], h: usize) {
    let coef: [f64; ORD] = std::array::from_fn(|j| c[j]);
    // state[j] = the output j + 1 steps back
    let mut state: [f64; ORD] = std::array::from_fn(|j| out[h - 1 - j]);
    for (o, &v) in out[h..h + input.len()].iter_mut().zip(input) {
        *o = all_pole_step::<ORD>(&coef, &mut state, v);
    }
}

/// `zb = u / (1 - sum cz_j B^(j+1))` and then `vb = zb / (1 - sum cv_j B^(j+1))` over the
/// block, both with their previous outputs in `[..h]`: exactly two [`iir`] calls, but for the
/// low orders of the paper's ARMA candidates in one loop. The two recursions are separate
/// dependency chains, so interleaved their latencies overlap; every output is formed by the
/// same operations in the same order as by [`iir`], so the numbers are identical.
fn iir_pair(cz: &[f64], cv: &[f64], u: &[f64], zb: &mut [f64], vb: &mut [f64], h: usize) {
    match (cz.len(), cv.len()) {
        (1, 1) => iir_pair_n::<1, 1>(cz, cv, u, zb, vb, h),
        (1, 2) => iir_pair_n::<1, 2>(cz, cv, u, zb, vb, h),
        (1, 3) => iir_pair_n::<1, 3>(cz, cv, u, zb, vb, h),
        (2, 1) => iir_pair_n::<2, 1>(cz, cv, u, zb, vb, h),
        (2, 2) => iir_pair_n::<2, 2>(cz, cv, u, zb, vb, h),
        _ => {
            iir(cz, u, zb, h);
            let b = u.len();
            iir(cv, &zb[h..h + b], vb, h);
        }
    }
}

fn iir_pair_n<const Q: usize, const P: usize>(
    cz: &[f64],
    cv: &[f64],
    u: &[f64],
    zb: &mut [f64],
    vb: &mut [f64],
    h: usize,
) {
    #[cfg(target_arch = "x86_64")]
    {
        if cpu::features().fma {
            // SAFETY: the CPU supports FMA (checked just above).
            unsafe { iir_pair_fma::<Q, P>(cz, cv, u, zb, vb, h) };
            return;
        }
    }
    iir_pair_kernel::<Q, P>(cz, cv, u, zb, vb, h);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "fma")]
fn iir_pair_fma<const Q: usize, const P: usize>(
    cz: &[f64],
    cv: &[f64],
    u: &[f64],
    zb: &mut [f64],
    vb: &mut [f64],
    h: usize,
) {
    iir_pair_kernel::<Q, P>(cz, cv, u, zb, vb, h);
}

/// One all-pole step, as [`iir_kernel`] forms it: `y = v + sum_j coef_j state_j`, summed from
/// the oldest term with fused multiply-adds (in software where the CPU has no FMA, so every
/// CPU gives the same bits), then the state shifted.
#[inline(always)]
fn all_pole_step<const ORD: usize>(coef: &[f64; ORD], state: &mut [f64; ORD], v: f64) -> f64 {
    let mut y = v;
    for j in (0..ORD).rev() {
        y = coef[j].mul_add(state[j], y);
    }
    for j in (1..ORD).rev() {
        state[j] = state[j - 1];
    }
    if ORD > 0 {
        state[0] = y;
    }
    y
}

#[inline(always)]
fn iir_pair_kernel<const Q: usize, const P: usize>(
    cz: &[f64],
    cv: &[f64],
    u: &[f64],
    zb: &mut [f64],
    vb: &mut [f64],
    h: usize,
) {
    let b = u.len();
    let coef_z: [f64; Q] = std::array::from_fn(|j| cz[j]);
    let coef_v: [f64; P] = std::array::from_fn(|j| cv[j]);
    let mut state_z: [f64; Q] = std::array::from_fn(|j| zb[h - 1 - j]);
    let mut state_v: [f64; P] = std::array::from_fn(|j| vb[h - 1 - j]);
    for ((&ui, zo), vo) in u.iter().zip(&mut zb[h..h + b]).zip(&mut vb[h..h + b]) {
        let z = all_pole_step::<Q>(&coef_z, &mut state_z, ui);
        *zo = z;
        *vo = all_pole_step::<P>(&coef_v, &mut state_v, z);
    }
}

/// Upper triangle of the Gram matrix of `cols` (equal lengths, at most 13 columns):
/// `out[a * C + b] = sum_i cols[a][i] cols[b][i]` for `a <= b`. One sweep loads every column
/// once per row and forms all products (fewer loads than separate dot products);
/// AVX2+FMA when the CPU has it.
fn gram_block(cols: &[&[f64]], out: &mut [f64]) {
    match cols.len() {
        1 => gram_c::<1>(cols, out),
        2 => gram_c::<2>(cols, out),
        3 => gram_c::<3>(cols, out),
        4 => gram_c::<4>(cols, out),
        5 => gram_c::<5>(cols, out),
        6 => gram_c::<6>(cols, out),
        7 => gram_c::<7>(cols, out),
        8 => gram_c::<8>(cols, out),
        9 => gram_c::<9>(cols, out),
        10 => gram_c::<10>(cols, out),
        11 => gram_c::<11>(cols, out),
        12 => gram_c::<12>(cols, out),
        _ => gram_c::<13>(cols, out),
    }
}

fn gram_c<const C: usize>(cols: &[&[f64]], out: &mut [f64]) {
    let cols: &[&[f64]; C] = cols.try_into().expect("column count matches C");
    #[cfg(target_arch = "x86_64")]
    {
        if cpu::features().avx2_fma {
            // SAFETY: the CPU supports the enabled target features (checked just above).
            unsafe { gram_avx2::<C>(cols, out) };
            return;
        }
    }
    gram_kernel::<C>(cols, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn gram_avx2<const C: usize>(cols: &[&[f64]; C], out: &mut [f64]) {
    gram_kernel::<C>(cols, out);
}

#[inline(always)]
fn gram_kernel<const C: usize>(cols: &[&[f64]; C], out: &mut [f64]) {
    const LANES: usize = 4;
    let n = cols.iter().map(|c| c.len()).min().unwrap_or(0);
    let body = n - n % LANES;
    let mut acc = [[[0.0f64; LANES]; C]; C];
    let mut i = 0;
    while i < body {
        let v: [[f64; LANES]; C] = std::array::from_fn(|a| {
            cols[a][i..i + LANES]
                .try_into()
                .expect("slice of LANES elements")
        });
        for a in 0..C {
            for b in a..C {
                for l in 0..LANES {
                    acc[a][b][l] = v[a][l].mul_add(v[b][l], acc[a][b][l]);
                }
            }
        }
        i += LANES;
    }
    for a in 0..C {
        for b in a..C {
            let l = &acc[a][b];
            let mut s = (l[0] + l[2]) + (l[1] + l[3]);
            for (u, v) in cols[a][body..n].iter().zip(&cols[b][body..n]) {
                s += u * v;
            }
            out[a * C + b] = s;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic, non-trivial input.
    fn signal(n: usize) -> Vec<f64> {
        (0..n)
            .map(|t| ((t as f64) * 0.37).sin() * 40.0 + ((t * 7 % 13) as f64) - 6.0)
            .collect()
    }

    fn max_abs(v: &[f64]) -> f64 {
        v.iter().fold(0.0f64, |a, x| a.max(x.abs()))
    }

    // Twin test: the dispatched all-pole filters (the FMA build where the CPU has FMA and
    // DRIFTLAB_PORTABLE is unset) against the portable kernel, bit for bit.
    #[test]
    fn all_pole_filters_match_their_portable_twin() {
        const H: usize = 8;
        let u = signal(3000);
        let (cz, cv) = ([-0.1592, 0.05, -0.02], [0.7358, 0.01263, -0.05]);
        for (q, p) in [(1, 1), (1, 2), (1, 3), (2, 1), (2, 2), (3, 3)] {
            let (mut zb, mut vb) = (vec![0.0; H + u.len()], vec![0.0; H + u.len()]);
            iir_pair(&cz[..q], &cv[..p], &u, &mut zb, &mut vb, H);
            let mut z_ref = vec![0.0; H + u.len()];
            let mut v_ref = vec![0.0; H + u.len()];
            portable_iir(&cz[..q], &u, &mut z_ref, H);
            let z_in = z_ref[H..].to_vec();
            portable_iir(&cv[..p], &z_in, &mut v_ref, H);
            assert!(max_abs(&vb) > 1.0, "the test signal passes the filters");
            assert_eq!(zb, z_ref, "q {q} p {p}");
            assert_eq!(vb, v_ref, "q {q} p {p}");
        }
    }

    fn portable_iir(c: &[f64], input: &[f64], out: &mut [f64], h: usize) {
        match c.len() {
            1 => iir_kernel::<1>(c, input, out, h),
            2 => iir_kernel::<2>(c, input, out, h),
            3 => iir_kernel::<3>(c, input, out, h),
            _ => unreachable!("orders 1..=3 in this test"),
        }
    }

    // Twin test: the dispatched Gram sums (the AVX2 + FMA build where available) against the
    // portable kernel, bit for bit.
    #[test]
    fn gram_sums_match_their_portable_twin() {
        let x = signal(4096 + 11);
        let cols: Vec<&[f64]> = (0..5).map(|j| &x[j..j + 4096]).collect();
        let mut got = [0.0; 25];
        gram_block(&cols, &mut got);
        let cols5: &[&[f64]; 5] = cols.as_slice().try_into().expect("five columns");
        let mut want = [0.0; 25];
        gram_kernel::<5>(cols5, &mut want);
        for a in 0..5 {
            for b in a..5 {
                let (g, w) = (got[a * 5 + b], want[a * 5 + b]);
                assert!(w.abs() > 0.0, "({a},{b}) is a real sum");
                assert_eq!(g.to_bits(), w.to_bits(), "({a},{b}): {g} vs {w}");
            }
        }
    }

    #[test]
    fn least_squares_by_cholesky_recovers_exact_coefficients_and_rejects_collinear_columns() {
        // y = 2 a - 0.5 b exactly: the solve returns the coefficients and a zero SSR.
        let a: Vec<f64> = signal(500);
        let b: Vec<f64> = (0..500).map(|t| ((t as f64) * 0.11).cos() * 3.0).collect();
        let y: Vec<f64> = a.iter().zip(&b).map(|(u, v)| 2.0 * u - 0.5 * v).collect();
        let mut acc = GramAccumulator::new(2);
        acc.add_block(&[&a, &b], &y);
        let ne = acc.finish();
        let beta = ne.solve().expect("full rank");
        assert!((beta[0] - 2.0).abs() < 1e-12 && (beta[1] + 0.5).abs() < 1e-12);
        assert!(ne.ssr(&beta) <= 1e-9 * ne.yty);
        let mut acc = GramAccumulator::new(2);
        acc.add_block(&[&a, &a], &y);
        assert!(acc.finish().solve().is_none());
    }
}
