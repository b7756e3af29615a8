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
//! residuals are an FIR filter computed by FFT overlap-save (O(N log M), one output buffer of
//! N - L values, the only series-length allocation); steps 2 and 3 are single streaming passes
//! that accumulate the normal equations `X'X`, `X'y`, `y'y` (at most 12 x 12) without a design
//! matrix; the small systems are solved by Cholesky in f64.

use realfft::RealFftPlanner;
use realfft::num_complex::Complex;
use serde::{Deserialize, Serialize};

use super::ar::{is_invertible, is_stationary, yule_walker};
use super::correlation::{accurate_mean, demeaned_autocovariance_checked};
use super::{AnalysisError, ArmaModel};

/// Largest AR order accepted.
pub const MAX_AR_ORDER: usize = 8;
/// Largest MA order accepted.
pub const MAX_MA_ORDER: usize = 4;

/// Options of the Hannan-Rissanen procedure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    let mut resid = Vec::new();
    long_ar_residuals(x, &long.phi, &mut resid)?;
    hannan_rissanen_from_residuals(x, p, q, l, &resid, opts.unbiased)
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
    // FFT size: about 60 x the filter length keeps the overlap overhead small, and at most
    // the next power of two of the data so short series use a small transform.
    let m = (64 * (l + 1))
        .next_power_of_two()
        .clamp(1024, 1 << 15)
        .min((n + l).next_power_of_two())
        .max((2 * (l + 1)).next_power_of_two());
    let step = m - l; // outputs per block
    let mut planner = RealFftPlanner::<f64>::new();
    let fwd = planner.plan_fft_forward(m);
    let inv = planner.plan_fft_inverse(m);
    let zero = Complex::new(0.0, 0.0);
    let mut scratch = vec![zero; fwd.get_scratch_len().max(inv.get_scratch_len())];
    let mut buf = vec![0.0; m];
    let mut filt = vec![zero; m / 2 + 1];
    let mut spec = vec![zero; m / 2 + 1];
    // Filter h = [1, -phi_1, .., -phi_L], pre-scaled by 1/M for the unnormalised inverse.
    let scale = 1.0 / m as f64;
    buf[0] = scale;
    for (dst, v) in buf[1..=l].iter_mut().zip(phi) {
        *dst = -v * scale;
    }
    fwd.process_with_scratch(&mut buf, &mut filt, &mut scratch)
        .expect("FFT buffers sized by the plan");
    let mut start = l; // first output time of the block
    while start < n {
        let seg_begin = start - l;
        let seg_end = (seg_begin + m).min(n);
        let len = seg_end - seg_begin;
        buf[..len].copy_from_slice(&x[seg_begin..seg_end]);
        buf[len..].fill(0.0);
        fwd.process_with_scratch(&mut buf, &mut spec, &mut scratch)
            .expect("FFT buffers sized by the plan");
        for (s, h) in spec.iter_mut().zip(&filt) {
            *s *= h;
        }
        let last = spec.len() - 1;
        spec[0].im = 0.0;
        spec[last].im = 0.0;
        inv.process_with_scratch(&mut spec, &mut buf, &mut scratch)
            .expect("FFT buffers sized by the plan");
        let count = step.min(n - start);
        out[start - l..start - l + count].copy_from_slice(&buf[l..l + count]);
        start += step;
    }
    if out.iter().any(|v| !v.is_finite()) {
        return Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: "the series contains NaN or infinite values".to_string(),
        });
    }
    Ok(())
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
    let k = p + q;
    // Step 2: x_t on x_{t-1..t-p}, e_{t-1..t-q}, t = L+q..N-1; e_s = resid[s - L].
    let ne2 = dispatch_k(k, &mut Step2 { x, resid, p, q, l });
    let beta = ne2.solve().ok_or_else(|| singular(p, q, "step 2"))?;
    let rows2 = ne2.rows as f64;
    let mut phi = beta[..p].to_vec();
    let mut theta = beta[p..].to_vec();
    let mut sigma2 = ne2.ssr(&beta) / (rows2 - k as f64);
    let mut bias_corrected = false;
    if unbiased && is_stationary(&phi) && is_invertible(&theta) {
        let ne3 = dispatch_k(k, &mut Step3Rows::new(x, &phi, &theta));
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
        let ne = dispatch_k(p, &mut ArLags { x, p });
        let beta = ne.solve().ok_or_else(|| singular(p, 0, "AR least squares"))?;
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

/// Rows folded into the running totals at a time, so rounding grows with sqrt of the blocks.
const FOLD_ROWS: usize = 4096;

/// Accumulated `X'X` (row-major k x k), `X'y`, `y'y` and the row count.
#[derive(Debug, Clone)]
struct NormalEquations {
    k: usize,
    xtx: Vec<f64>,
    xty: Vec<f64>,
    yty: f64,
    rows: usize,
}

impl NormalEquations {
    /// Least-squares coefficients by Cholesky; `None` if `X'X` is not positive definite.
    fn solve(&self) -> Option<Vec<f64>> {
        let k = self.k;
        let mut l = vec![0.0; k * k];
        for i in 0..k {
            for j in 0..=i {
                let mut s = self.xtx[i * k + j];
                for r in 0..j {
                    s -= l[i * k + r] * l[j * k + r];
                }
                if i == j {
                    // Relative pivot test: a pivot lost to rounding means collinear columns.
                    if !(s > 1e-13 * self.xtx[i * k + i]) {
                        return None;
                    }
                    l[i * k + i] = s.sqrt();
                } else {
                    l[i * k + j] = s / l[j * k + j];
                }
            }
        }
        let mut z = vec![0.0; k];
        for i in 0..k {
            let mut s = self.xty[i];
            for r in 0..i {
                s -= l[i * k + r] * z[r];
            }
            z[i] = s / l[i * k + i];
        }
        let mut b = vec![0.0; k];
        for i in (0..k).rev() {
            let mut s = z[i];
            for r in i + 1..k {
                s -= l[r * k + i] * b[r];
            }
            b[i] = s / l[i * k + i];
        }
        Some(b)
    }

    /// Sum of squared residuals `y'y - 2 b'X'y + b'X'X b` at coefficients `b`.
    fn ssr(&self, b: &[f64]) -> f64 {
        let k = self.k;
        let mut quad = 0.0;
        let mut lin = 0.0;
        for i in 0..k {
            lin += b[i] * self.xty[i];
            let mut row = 0.0;
            for j in 0..k {
                row += self.xtx[i * k + j] * b[j];
            }
            quad += b[i] * row;
        }
        (self.yty - 2.0 * lin + quad).max(0.0)
    }
}

/// A source of regression rows visited once, in order.
trait RowSource {
    /// Number of rows.
    fn rows(&self) -> usize;
    /// Writes row `i`'s regressors into `r` (length k) and returns its response. Called with
    /// `i = 0, 1, ..` in order, so implementations may keep recursive state.
    fn row(&mut self, i: usize, r: &mut [f64]) -> f64;
}

/// Calls the accumulator monomorphised for k (fully unrolled inner loops).
fn dispatch_k<S: RowSource>(k: usize, src: &mut S) -> NormalEquations {
    match k {
        1 => accumulate::<1, S>(src),
        2 => accumulate::<2, S>(src),
        3 => accumulate::<3, S>(src),
        4 => accumulate::<4, S>(src),
        5 => accumulate::<5, S>(src),
        6 => accumulate::<6, S>(src),
        7 => accumulate::<7, S>(src),
        8 => accumulate::<8, S>(src),
        9 => accumulate::<9, S>(src),
        10 => accumulate::<10, S>(src),
        11 => accumulate::<11, S>(src),
        _ => accumulate::<12, S>(src),
    }
}

fn accumulate<const K: usize, S: RowSource>(src: &mut S) -> NormalEquations {
    let n = src.rows();
    let mut tot_xx = [[0.0f64; K]; K];
    let mut tot_xy = [0.0f64; K];
    let mut tot_yy = 0.0;
    let mut r = [0.0f64; K];
    let mut start = 0;
    while start < n {
        let end = (start + FOLD_ROWS).min(n);
        let mut xx = [[0.0f64; K]; K];
        let mut xy = [0.0f64; K];
        let mut yy = 0.0;
        for i in start..end {
            let y = src.row(i, &mut r);
            for a in 0..K {
                xy[a] += r[a] * y;
                for b in a..K {
                    xx[a][b] += r[a] * r[b];
                }
            }
            yy += y * y;
        }
        for a in 0..K {
            tot_xy[a] += xy[a];
            for b in a..K {
                tot_xx[a][b] += xx[a][b];
            }
        }
        tot_yy += yy;
        start = end;
    }
    let mut xtx = vec![0.0; K * K];
    for a in 0..K {
        for b in a..K {
            xtx[a * K + b] = tot_xx[a][b];
            xtx[b * K + a] = tot_xx[a][b];
        }
    }
    NormalEquations {
        k: K,
        xtx,
        xty: tot_xy.to_vec(),
        yty: tot_yy,
        rows: n,
    }
}

/// Rows of `x_t` on `x_{t-1..t-p}`, `t = p..N-1`.
struct ArLags<'a> {
    x: &'a [f64],
    p: usize,
}

impl RowSource for ArLags<'_> {
    fn rows(&self) -> usize {
        self.x.len() - self.p
    }
    #[inline]
    fn row(&mut self, i: usize, r: &mut [f64]) -> f64 {
        let t = i + self.p;
        for (j, v) in r.iter_mut().enumerate() {
            *v = self.x[t - 1 - j];
        }
        self.x[t]
    }
}

/// Step-2 rows: `x_t` on `x_{t-1..t-p}, e_{t-1..t-q}`, `t = L+q..N-1`.
struct Step2<'a> {
    x: &'a [f64],
    resid: &'a [f64],
    p: usize,
    q: usize,
    l: usize,
}

impl RowSource for Step2<'_> {
    fn rows(&self) -> usize {
        self.x.len() - self.l - self.q
    }
    #[inline]
    fn row(&mut self, i: usize, r: &mut [f64]) -> f64 {
        let t = i + self.l + self.q;
        let (ar, ma) = r.split_at_mut(self.p);
        for (j, v) in ar.iter_mut().enumerate() {
            *v = self.x[t - 1 - j];
        }
        // e_{t-1-j} = resid[t - 1 - j - L] = resid[i + q - 1 - j]
        for (j, v) in ma.iter_mut().enumerate() {
            *v = self.resid[i + self.q - 1 - j];
        }
        self.x[t]
    }
}

/// Step-3 rows: `Z_t` on `V_{t-1..t-p}, W_{t-1..t-q}`, `t = m..N-1`, generated recursively.
/// The recursive state holds the last q values of Z and W and the last p of V, newest first.
struct Step3Rows<'a> {
    x: &'a [f64],
    m: usize,
    p: usize,
    q: usize,
    phi: [f64; MAX_AR_ORDER],
    theta: [f64; MAX_MA_ORDER],
    z: [f64; MAX_MA_ORDER],
    v: [f64; MAX_AR_ORDER],
    w: [f64; MAX_MA_ORDER],
}

impl<'a> Step3Rows<'a> {
    fn new(x: &'a [f64], phi_in: &[f64], theta_in: &[f64]) -> Self {
        let (p, q) = (phi_in.len(), theta_in.len());
        let mut phi = [0.0; MAX_AR_ORDER];
        phi[..p].copy_from_slice(phi_in);
        let mut theta = [0.0; MAX_MA_ORDER];
        theta[..q].copy_from_slice(theta_in);
        // Z, V, W are zero before t = m.
        Self {
            x,
            m: p.max(q),
            p,
            q,
            phi,
            theta,
            z: [0.0; MAX_MA_ORDER],
            v: [0.0; MAX_AR_ORDER],
            w: [0.0; MAX_MA_ORDER],
        }
    }
}

impl RowSource for Step3Rows<'_> {
    fn rows(&self) -> usize {
        self.x.len() - self.m
    }
    #[inline]
    fn row(&mut self, i: usize, r: &mut [f64]) -> f64 {
        let t = i + self.m;
        let (p, q) = (self.p, self.q);
        let st = self;
        r[..p].copy_from_slice(&st.v[..p]);
        r[p..p + q].copy_from_slice(&st.w[..q]);
        let mut ar = 0.0;
        for j in 0..p {
            ar += st.phi[j] * st.x[t - 1 - j];
        }
        let mut ma = 0.0;
        for j in 0..q {
            ma += st.theta[j] * st.z[j];
        }
        let z = st.x[t] - ar - ma;
        let mut v = z;
        for j in 0..p {
            v += st.phi[j] * st.v[j];
        }
        let w = z - ma;
        st.z.copy_within(0..MAX_MA_ORDER - 1, 1);
        st.z[0] = z;
        st.v.copy_within(0..MAX_AR_ORDER - 1, 1);
        st.v[0] = v;
        st.w.copy_within(0..MAX_MA_ORDER - 1, 1);
        st.w[0] = w;
        z
    }
}
