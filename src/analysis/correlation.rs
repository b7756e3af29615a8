//! Sample autocovariance, autocorrelation (ACF) and partial autocorrelation (PACF).
//!
//! Reference: Box, Jenkins, Reinsel & Ljung, *Time Series Analysis* (5th ed., 2015), sections
//! 2.1.4-2.1.6 and 3.2; conventions as statsmodels `tsa.stattools.acf(adjusted=False)` and
//! `pacf(method="ywm")`:
//!
//! - biased autocovariance `c_k = (1/N) sum_{t=k}^{N-1} (x_t - xbar)(x_{t-k} - xbar)`
//!   (divide by N, not N - k, so the sequence is positive semi-definite);
//! - `r_k = c_k / c_0`;
//! - PACF `psi(k,k)` = the last coefficient of the order-k Yule-Walker fit, obtained for all k
//!   at once by the Durbin-Levinson recursion on the biased ACF;
//! - the approximate 95 % band for a white series is `+-1.96/sqrt(N)`.
//!
//! Algorithm. For few lags the lag products are summed directly, block by block (O(N L)
//! multiply-adds, partial sums per block for accuracy; the block kernel and its portable twin
//! are in `correlation/kernels.rs`). For many lags a blocked FFT correlation is used: the
//! series is cut into blocks of B samples, each block is transformed once with a real FFT of
//! size 2B, and the spectrum of "block with itself" plus "block with the next block shifted
//! by B" is accumulated in the frequency domain; one inverse FFT at the end gives every lag
//! up to B. Time O(N log B), memory O(B): no buffer of the series' length is allocated. Both
//! paths are sums over disjoint ranges of the series, so series of 2^20 samples or more are
//! split over two threads. `LagSumStream` is the direct path for a series that arrives
//! block by block and is never stored (a candidate model's prediction errors during model
//! selection): the same kernel about a provisional centre, moved exactly to the sample mean
//! at the end; O(N L) time, O(L + block) memory, one thread.
//!
//! Contract: the sums are those of the definition to rounding; on another CPU or with
//! `DRIFTLAB_PORTABLE=1` they may differ in the last bits (the bound is in
//! `correlation/kernels.rs`).

use realfft::RealFftPlanner;
use realfft::num_complex::Complex;
use serde::{Deserialize, Serialize};

use super::AnalysisError;
use super::ar::durbin_levinson;
use super::interrupt::{Interrupt, POLL_STRIDE};

mod kernels;

use kernels::{LAG_GROUP, block_lag_sums};

/// Largest lag for which direct summation is used; above it the FFT path, whose cost does not
/// grow with the number of lags, is the cheaper one (figures in BENCHMARKS.md).
const DIRECT_MAX_LAG: usize = 80;

/// Block length (samples) for the direct lag sums: block plus look-back stays in L1/L2.
const DIRECT_BLOCK: usize = 2048;

/// Minimum block length for the FFT path; the FFT size is twice the block.
const FFT_MIN_BLOCK: usize = 4096;

/// Number of blocks whose spectra are summed before folding into the running total, so that
/// rounding errors grow with the square root of the block count rather than linearly.
const FOLD_EVERY: usize = 32;

/// Biased sample autocovariance `c_0..c_max_lag` (length `max_lag + 1`), dividing by N.
///
/// With `demean` the sample mean is subtracted first (statsmodels `acovf(demean=True)`).
/// Lags at or beyond N have no products and are 0. An empty series gives all NaN.
pub fn autocovariance(x: &[f64], max_lag: usize, demean: bool) -> Vec<f64> {
    let n = x.len();
    if n == 0 {
        return vec![f64::NAN; max_lag + 1];
    }
    let mean = if demean { accurate_mean(x) } else { 0.0 };
    let mut c = lag_product_sums(x, mean, max_lag);
    let inv_n = 1.0 / n as f64;
    for v in &mut c {
        *v *= inv_n;
    }
    c
}

/// Sample autocorrelation `r_0..r_max_lag` of the demeaned series (`r_0 = 1`).
///
/// Errors: empty series (`TooFewSamples`), non-finite values (`InvalidOption`), or a series
/// whose variance is zero to rounding (`ZeroVariance`).
pub fn acf(x: &[f64], max_lag: usize) -> Result<Vec<f64>, AnalysisError> {
    let acov = demeaned_autocovariance_checked(x, max_lag)?;
    Ok(acf_from_autocovariance(&acov))
}

/// `r_k = c_k / c_0` for an autocovariance sequence whose `c_0 > 0` has been checked.
pub(crate) fn acf_from_autocovariance(acov: &[f64]) -> Vec<f64> {
    let c0 = acov[0];
    let mut r: Vec<f64> = acov.iter().map(|c| c / c0).collect();
    r[0] = 1.0;
    r
}

/// Demeaned biased autocovariance with the checks `acf` needs (non-empty, finite, non-zero
/// variance). Used by every estimator that shares one autocovariance pass.
pub(crate) fn demeaned_autocovariance_checked(
    x: &[f64],
    max_lag: usize,
) -> Result<Vec<f64>, AnalysisError> {
    let (_, sums) = demeaned_lag_sums_checked(x, max_lag, Interrupt::NEVER)?;
    Ok(sums_to_autocovariance(&sums, x.len()))
}

/// `c_k = S_k / N`.
pub(crate) fn sums_to_autocovariance(sums: &[f64], n: usize) -> Vec<f64> {
    let inv_n = 1.0 / n as f64;
    sums.iter().map(|s| s * inv_n).collect()
}

/// The sample mean and the raw demeaned lag-product sums `S_0..S_max_lag`, with the checks
/// of [`acf`].
/// Stops with `Cancelled` when `interrupt` is raised (polled between blocks).
pub(crate) fn demeaned_lag_sums_checked(
    x: &[f64],
    max_lag: usize,
    interrupt: Interrupt,
) -> Result<(f64, Vec<f64>), AnalysisError> {
    demeaned_lag_sums_checked_with(x, max_lag, worker_count(x.len()), interrupt)
}

/// [`demeaned_lag_sums_checked`] on at most `workers` threads.
pub(crate) fn demeaned_lag_sums_checked_with(
    x: &[f64],
    max_lag: usize,
    workers: usize,
    interrupt: Interrupt,
) -> Result<(f64, Vec<f64>), AnalysisError> {
    if x.len() < 2 {
        return Err(AnalysisError::TooFewSamples {
            step: "autocorrelation",
            needed: 2,
            got: x.len(),
        });
    }
    let mean = accurate_mean(x);
    if !mean.is_finite() {
        return Err(non_finite());
    }
    interrupt.check()?;
    let sums = lag_product_sums_with(x, mean, max_lag, workers, interrupt);
    // The block loops stop early once interrupted; their partial sums are dropped here.
    interrupt.check()?;
    let c0 = sums[0] / x.len() as f64;
    if !c0.is_finite() {
        return Err(non_finite());
    }
    // Rounding of x_t - xbar alone leaves a relative spread of ~1e-16; a standard deviation
    // below 1e-12 of the signal's magnitude is indistinguishable from a constant.
    if c0 <= 1e-24 * (c0 + mean * mean) || c0 <= f64::MIN_POSITIVE {
        return Err(AnalysisError::ZeroVariance);
    }
    Ok((mean, sums))
}

fn non_finite() -> AnalysisError {
    AnalysisError::InvalidOption {
        name: "samples",
        reason: "the series contains NaN or infinite values".to_string(),
    }
}

/// Partial autocorrelations `psi(0,0) = 1, psi(1,1), ..., psi(K,K)` from an ACF `r_0..r_K`
/// by Durbin-Levinson (statsmodels `pacf(method="ywm")`, identical to `"ldb"`).
///
/// The result has the length of `acf`. If the recursion degenerates (prediction error
/// variance reaching zero, which a biased ACF of a non-constant finite series never does),
/// the remaining entries are NaN.
pub fn pacf(acf: &[f64]) -> Vec<f64> {
    if acf.is_empty() {
        return Vec::new();
    }
    let order = acf.len() - 1;
    let dl = durbin_levinson(acf, order);
    let mut out = Vec::with_capacity(acf.len());
    out.push(1.0);
    out.extend_from_slice(&dl.reflection);
    out.resize(acf.len(), f64::NAN);
    out
}

/// Half-width of the approximate 95 % band for the ACF/PACF of a white series: `1.96/sqrt(n)`.
pub fn confidence_band(n: usize) -> f64 {
    1.96 / (n as f64).sqrt()
}

/// ACF and PACF with their confidence band, as plotted for model identification.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Correlogram {
    /// Largest lag computed.
    pub max_lag: usize,
    /// `r_0..r_max_lag` (`r_0 = 1`).
    pub acf: Vec<f64>,
    /// `psi(0,0) = 1, psi(1,1)..psi(max_lag,max_lag)`.
    pub pacf: Vec<f64>,
    /// Half-width of the 95 % white-noise band, `1.96/sqrt(N)`.
    pub band: f64,
}

/// ACF, PACF and band of the demeaned series up to `max_lag`.
pub fn correlogram(x: &[f64], max_lag: usize) -> Result<Correlogram, AnalysisError> {
    let acov = demeaned_autocovariance_checked(x, max_lag)?;
    Ok(correlogram_from_autocovariance(&acov, x.len(), max_lag))
}

/// The correlogram from a demeaned biased autocovariance computed to at least `max_lag`
/// (with `c_0 > 0`), for callers that share one autocovariance pass.
pub(crate) fn correlogram_from_autocovariance(
    acov: &[f64],
    n: usize,
    max_lag: usize,
) -> Correlogram {
    let acf = acf_from_autocovariance(&acov[..=max_lag.min(acov.len() - 1)]);
    let pacf = pacf(&acf);
    Correlogram {
        max_lag,
        acf,
        pacf,
        band: confidence_band(n),
    }
}

/// Mean by blocked summation: sums of 1024 samples folded into a running total, so the
/// rounding error is ~1e-16 relative even for 1e7 samples.
pub(crate) fn accurate_mean(x: &[f64]) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    let total: f64 = x.chunks(1024).map(sum_lanes).sum();
    total / x.len() as f64
}

fn sum_lanes(x: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let chunks = x.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for j in 0..8 {
            acc[j] += c[j];
        }
    }
    let mut s = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for v in rest {
        s += v;
    }
    s
}

/// Raw lag-product sums `S_k = sum_{t=k}^{N-1} (x_t - mean)(x_{t-k} - mean)`, k = 0..max_lag.
/// Lags at or beyond N give 0.
pub(crate) fn lag_product_sums(x: &[f64], mean: f64, max_lag: usize) -> Vec<f64> {
    lag_product_sums_with(x, mean, max_lag, worker_count(x.len()), Interrupt::NEVER)
}

/// [`lag_product_sums`] on at most `workers` threads; once `interrupt` is raised the block
/// loops stop and the sums are partial (the caller checks it).
pub(crate) fn lag_product_sums_with(
    x: &[f64],
    mean: f64,
    max_lag: usize,
    workers: usize,
    interrupt: Interrupt,
) -> Vec<f64> {
    let n = x.len();
    let mut out = vec![0.0; max_lag + 1];
    if n == 0 {
        return out;
    }
    let eff = max_lag.min(n - 1);
    let sums = if eff <= DIRECT_MAX_LAG {
        direct_lag_sums_with(x, mean, eff, workers, interrupt)
    } else {
        fft_lag_sums_with(x, mean, eff, workers, interrupt)
    };
    out[..=eff].copy_from_slice(&sums);
    out
}

/// Direct O(N L) lag sums, block by block (two threads for long series).
pub fn direct_lag_sums(x: &[f64], mean: f64, max_lag: usize) -> Vec<f64> {
    direct_lag_sums_with(x, mean, max_lag, worker_count(x.len()), Interrupt::NEVER)
}

fn direct_lag_sums_with(
    x: &[f64],
    mean: f64,
    max_lag: usize,
    workers: usize,
    interrupt: Interrupt,
) -> Vec<f64> {
    let n = x.len();
    let parts = split_work(workers, n, |r| {
        direct_lag_sums_range(x, mean, max_lag, r, interrupt)
    });
    let mut totals = vec![0.0; max_lag + 1];
    for part in parts {
        for (t, p) in totals.iter_mut().zip(&part) {
            *t += p;
        }
    }
    totals
}

/// Lag sums of the products whose later factor lies in `range` (partners before the range
/// are read from `x`; before the series start they are zero).
fn direct_lag_sums_range(
    x: &[f64],
    mean: f64,
    max_lag: usize,
    range: std::ops::Range<usize>,
    interrupt: Interrupt,
) -> Vec<f64> {
    // Lags are summed in groups of LAG_GROUP, so pad the count up to a whole group.
    let groups = (max_lag + 1).div_ceil(LAG_GROUP);
    let width = groups * LAG_GROUP;
    let mut totals = vec![0.0; width];
    let mut block_sums = vec![0.0; width];
    // buf = [look-back of `width` demeaned samples (zeros before the series start) | block]
    let mut buf = vec![0.0; width + DIRECT_BLOCK];
    let back = range.start.min(width);
    for (dst, &v) in buf[width - back..width]
        .iter_mut()
        .zip(&x[range.start - back..range.start])
    {
        *dst = v - mean;
    }
    for (i, block) in x[range].chunks(DIRECT_BLOCK).enumerate() {
        if (i * DIRECT_BLOCK).is_multiple_of(POLL_STRIDE) && interrupt.is_raised() {
            break;
        }
        let b = block.len();
        for (dst, &v) in buf[width..width + b].iter_mut().zip(block) {
            *dst = v - mean;
        }
        block_lag_sums(&buf[..width + b], width, &mut block_sums);
        for (t, s) in totals.iter_mut().zip(&block_sums) {
            *t += s;
        }
        // The last `width` samples become the look-back (for a block shorter than the
        // look-back this keeps the older look-back tail, as it should).
        buf.copy_within(b..b + width, 0);
    }
    totals.truncate(max_lag + 1);
    totals
}

/// Demeaned lag-product sums of a series that arrives block by block and is never stored
/// (the one-step prediction errors of a candidate model, produced in cache-sized blocks).
///
/// The mean is not known until the end, so the products are formed about a provisional
/// centre `c` (the mean of the first block) with the same blocked kernel as
/// [`direct_lag_sums`], and then moved exactly to the sample mean: with `d_t = x_t - c` and
/// `m = mean(d)`, `sum_{t>=k} (d_t - m)(d_{t-k} - m) = S_k - m (A_k + B_k) + (N - k) m^2`,
/// where `A_k` is the sum of `d` without its first k values and `B_k` without its last k.
/// Because `c` is close to the mean, the correction is small and adds no cancellation.
/// Memory O(L + block), time O(N L) like the direct sums.
pub(crate) struct LagSumStream {
    max_lag: usize,
    width: usize,
    centre: Option<f64>,
    /// `[look-back of width values of d (zeros before the start) | block]`
    buf: Vec<f64>,
    totals: Vec<f64>,
    block_sums: Vec<f64>,
    /// The first `max_lag` values of d.
    head: Vec<f64>,
    sum: f64,
    n: usize,
    finite: bool,
}

impl LagSumStream {
    /// An empty stream for lags `0..=max_lag`.
    pub(crate) fn new(max_lag: usize) -> Self {
        let width = (max_lag + 1).div_ceil(LAG_GROUP) * LAG_GROUP;
        Self {
            max_lag,
            width,
            centre: None,
            buf: vec![0.0; width + DIRECT_BLOCK],
            totals: vec![0.0; width],
            block_sums: vec![0.0; width],
            head: Vec::with_capacity(max_lag),
            sum: 0.0,
            n: 0,
            finite: true,
        }
    }

    /// Appends the next samples of the series.
    pub(crate) fn push(&mut self, block: &[f64]) {
        let w = self.width;
        for chunk in block.chunks(DIRECT_BLOCK) {
            let c = *self
                .centre
                .get_or_insert_with(|| sum_lanes(chunk) / chunk.len() as f64);
            let b = chunk.len();
            for (dst, &v) in self.buf[w..w + b].iter_mut().zip(chunk) {
                *dst = v - c;
            }
            let d = &self.buf[w..w + b];
            if self.head.len() < self.max_lag {
                let take = (self.max_lag - self.head.len()).min(b);
                self.head.extend_from_slice(&d[..take]);
            }
            let s = sum_lanes(d);
            self.finite &= s.is_finite();
            self.sum += s;
            block_lag_sums(&self.buf[..w + b], w, &mut self.block_sums);
            for (t, s) in self.totals.iter_mut().zip(&self.block_sums) {
                *t += s;
            }
            self.buf.copy_within(b..b + w, 0);
            self.n += b;
        }
    }

    /// The sample mean and the demeaned sums `S_0..S_max_lag`, with the checks of
    /// `demeaned_lag_sums_checked` (at least two samples, finite, non-zero variance).
    pub(crate) fn finish(self) -> Result<(f64, Vec<f64>), AnalysisError> {
        let n = self.n;
        if n < 2 {
            return Err(AnalysisError::TooFewSamples {
                step: "autocorrelation",
                needed: 2,
                got: n,
            });
        }
        let c = self.centre.unwrap_or(0.0);
        let m = self.sum / n as f64;
        let mean = c + m;
        if !self.finite || !mean.is_finite() {
            return Err(non_finite());
        }
        // After the last block buf[..width] holds the last `width` values of d, newest last.
        let w = self.width;
        let eff = self.max_lag.min(n - 1);
        let mut sums = vec![0.0; self.max_lag + 1];
        let (mut head_sum, mut tail_sum) = (0.0, 0.0);
        for (k, (out, total)) in sums.iter_mut().zip(&self.totals).take(eff + 1).enumerate() {
            if k > 0 {
                head_sum += self.head[k - 1];
                tail_sum += self.buf[w - k];
            }
            let a = self.sum - head_sum;
            let b = self.sum - tail_sum;
            *out = total - m * (a + b) + (n - k) as f64 * m * m;
        }
        let c0 = sums[0] / n as f64;
        if !c0.is_finite() {
            return Err(non_finite());
        }
        if c0 <= 1e-24 * (c0 + mean * mean) || c0 <= f64::MIN_POSITIVE {
            return Err(AnalysisError::ZeroVariance);
        }
        Ok((mean, sums))
    }
}

/// Blocked FFT lag sums for lags 0..=max_lag (requires max_lag < N).
pub fn fft_lag_sums(x: &[f64], mean: f64, max_lag: usize) -> Vec<f64> {
    fft_lag_sums_with(x, mean, max_lag, worker_count(x.len()), Interrupt::NEVER)
}

fn fft_lag_sums_with(
    x: &[f64],
    mean: f64,
    max_lag: usize,
    workers: usize,
    interrupt: Interrupt,
) -> Vec<f64> {
    let n = x.len();
    let block = FFT_MIN_BLOCK
        .min(n.next_power_of_two())
        .max((max_lag + 1).next_power_of_two());
    let m = 2 * block;
    let bins = m / 2 + 1;
    let n_blocks = n.div_ceil(block);
    let mut planner = RealFftPlanner::<f64>::new();
    let fwd = planner.plan_fft_forward(m);
    let inv = planner.plan_fft_inverse(m);
    // Power and cross spectra are sums over blocks, so block ranges can run in parallel.
    let parts = split_work(workers, n_blocks, |blocks| {
        block_spectra(x, mean, block, blocks, fwd.as_ref(), interrupt)
    });
    let zero = Complex::new(0.0, 0.0);
    let mut total = vec![zero; bins];
    for (power, cross) in parts {
        for (f, (t, (pw, cr))) in total.iter_mut().zip(power.iter().zip(&cross)).enumerate() {
            // conj(A_i) A_{i+1} carries the shift of block i+1 by B = M/2: e^{-i pi f}.
            let sign = if f % 2 == 0 { 1.0 } else { -1.0 };
            t.re += pw + sign * cr.re;
            t.im += sign * cr.im;
        }
    }
    // The correlation is real: its DC and Nyquist bins are real (rounding aside).
    total[0].im = 0.0;
    total[bins - 1].im = 0.0;
    let mut out = vec![0.0; m];
    let mut scratch = vec![zero; inv.get_scratch_len()];
    inv.process_with_scratch(&mut total, &mut out, &mut scratch)
        .expect("FFT buffers sized by the plan");
    let scale = 1.0 / m as f64;
    out[..=max_lag].iter().map(|v| v * scale).collect()
}

/// For blocks `b` in `blocks`: the power spectra `sum |A_b|^2` and the cross spectra
/// `sum conj(A_b) A_{b+1}` (the next block may lie past the range; it is transformed too).
fn block_spectra(
    x: &[f64],
    mean: f64,
    block: usize,
    blocks: std::ops::Range<usize>,
    fwd: &dyn realfft::RealToComplex<f64>,
    interrupt: Interrupt,
) -> (Vec<f64>, Vec<Complex<f64>>) {
    let m = 2 * block;
    let bins = m / 2 + 1;
    let n_blocks = x.len().div_ceil(block);
    let zero = Complex::new(0.0, 0.0);
    let mut input = vec![0.0; m];
    let mut cur = vec![zero; bins];
    let mut prev = vec![zero; bins];
    let mut scratch = vec![zero; fwd.get_scratch_len()];
    let (mut power, mut cross) = (vec![0.0; bins], vec![zero; bins]);
    let (mut power_tot, mut cross_tot) = (vec![0.0; bins], vec![zero; bins]);
    let last = (blocks.end + 1).min(n_blocks); // one past the last block transformed
    for b in blocks.start..last {
        if interrupt.is_raised() {
            break;
        }
        let chunk = &x[b * block..((b + 1) * block).min(x.len())];
        for (dst, &v) in input.iter_mut().zip(chunk) {
            *dst = v - mean;
        }
        input[chunk.len()..].fill(0.0);
        // Lengths are fixed by construction, so the FFT cannot fail.
        fwd.process_with_scratch(&mut input, &mut cur, &mut scratch)
            .expect("FFT buffers sized by the plan");
        if b > blocks.start {
            for ((acc, p), c) in cross.iter_mut().zip(&prev).zip(&cur) {
                acc.re += p.re * c.re + p.im * c.im;
                acc.im += p.re * c.im - p.im * c.re;
            }
        }
        if b < blocks.end {
            for (acc, c) in power.iter_mut().zip(&cur) {
                *acc += c.re * c.re + c.im * c.im;
            }
        }
        std::mem::swap(&mut prev, &mut cur);
        if (b + 1 - blocks.start).is_multiple_of(FOLD_EVERY) {
            for (t, p) in power_tot.iter_mut().zip(power.iter_mut()) {
                *t += *p;
                *p = 0.0;
            }
            for (t, p) in cross_tot.iter_mut().zip(cross.iter_mut()) {
                *t += *p;
                *p = zero;
            }
        }
    }
    for (t, p) in power_tot.iter_mut().zip(&power) {
        *t += p;
    }
    for (t, p) in cross_tot.iter_mut().zip(&cross) {
        *t += p;
    }
    (power_tot, cross_tot)
}

/// Series at least this long are processed on two threads where the work splits exactly.
pub(crate) const PARALLEL_MIN_SAMPLES: usize = 1 << 20;

/// Number of worker threads for a series of `n` samples: 2 when it is long and the machine
/// has two cores, else 1 (more would not fit the pipeline's two-core budget).
pub(crate) fn worker_count(n: usize) -> usize {
    if n < PARALLEL_MIN_SAMPLES {
        return 1;
    }
    std::thread::available_parallelism()
        .map(|c| c.get().min(2))
        .unwrap_or(1)
}

/// Splits `0..units` into contiguous ranges, one per worker (at most `workers`), runs `f` on
/// each (in scoped threads when more than one) and returns the results in order.
pub(crate) fn split_work<T: Send>(
    workers: usize,
    units: usize,
    f: impl Fn(std::ops::Range<usize>) -> T + Sync,
) -> Vec<T> {
    let workers = workers.min(units.max(1));
    if workers <= 1 {
        return vec![f(0..units)];
    }
    let per = units.div_ceil(workers);
    let ranges: Vec<std::ops::Range<usize>> = (0..workers)
        .map(|w| (w * per).min(units)..((w + 1) * per).min(units))
        .collect();
    std::thread::scope(|s| {
        let f = &f;
        let handles: Vec<_> = ranges[1..]
            .iter()
            .cloned()
            .map(|r| s.spawn(move || f(r)))
            .collect();
        let mut out = vec![f(ranges[0].clone())];
        for h in handles {
            // A panic in a worker is a bug; re-raise it on the calling thread.
            out.push(h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)));
        }
        out
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(x: &[f64], mean: f64, l: usize) -> Vec<f64> {
        (0..=l)
            .map(|k| {
                (k..x.len())
                    .map(|t| (x[t] - mean) * (x[t - k] - mean))
                    .sum()
            })
            .collect()
    }

    fn series(n: usize) -> Vec<f64> {
        // A deterministic, non-periodic test signal.
        (0..n)
            .map(|t| ((t as f64) * 0.37).sin() * 3.0 + ((t * t % 97) as f64) * 0.01 + 1.5)
            .collect()
    }

    #[test]
    fn direct_and_fft_agree_with_naive_sums() {
        for &n in &[1usize, 2, 3, 17, 2047, 2048, 2049, 5000, 9000, 20000] {
            let x = series(n);
            let mean = accurate_mean(&x);
            for &l in &[0usize, 1, 5, 24, 60, 300] {
                let l = l.min(n - 1);
                let want = naive(&x, mean, l);
                let d = direct_lag_sums(&x, mean, l);
                let f = fft_lag_sums(&x, mean, l);
                let scale = want[0].abs().max(1e-300);
                for k in 0..=l {
                    assert!(
                        (d[k] - want[k]).abs() <= 1e-12 * scale,
                        "direct n={n} l={l} k={k}"
                    );
                    assert!(
                        (f[k] - want[k]).abs() <= 1e-12 * scale,
                        "fft n={n} l={l} k={k}"
                    );
                }
            }
        }
    }

    #[test]
    fn parallel_split_matches_single_pass() {
        // Long enough for two workers: the split must not drop or double any product.
        let n = PARALLEL_MIN_SAMPLES + 12_345;
        let x = series(n);
        let mean = accurate_mean(&x);
        let d = direct_lag_sums(&x, mean, 30);
        let f = fft_lag_sums(&x, mean, 300);
        let single = direct_lag_sums_range(&x, mean, 30, 0..n, Interrupt::NEVER);
        for k in [0usize, 1, 7, 29, 30] {
            let want: f64 = (k..n).map(|t| (x[t] - mean) * (x[t - k] - mean)).sum();
            assert!(
                (d[k] - want).abs() <= 1e-11 * want.abs().max(d[0] * 1e-3),
                "direct {k}"
            );
            assert!((single[k] - want).abs() <= 1e-11 * want.abs().max(d[0] * 1e-3));
        }
        for k in [0usize, 1, 150, 299, 300] {
            let want: f64 = (k..n).map(|t| (x[t] - mean) * (x[t - k] - mean)).sum();
            assert!((f[k] - want).abs() <= 1e-11 * d[0], "fft {k}");
        }
    }

    #[test]
    fn streamed_sums_match_naive_demeaned_sums() {
        // Uneven block sizes, a large offset (the centre then matters), and series shorter
        // than the lags.
        for &n in &[2usize, 3, 17, 2047, 2049, 9000, 20000] {
            let x: Vec<f64> = series(n).iter().map(|v| v + 1e4).collect();
            let mean = accurate_mean(&x);
            for &l in &[0usize, 1, 5, 20, 33] {
                let want = naive(&x, mean, l.min(n - 1));
                let mut s = LagSumStream::new(l);
                let mut rest = &x[..];
                let mut size = 1;
                while !rest.is_empty() {
                    let take = size.min(rest.len());
                    s.push(&rest[..take]);
                    rest = &rest[take..];
                    size = size * 3 + 7;
                }
                let (m, got) = s.finish().unwrap();
                assert!((m - mean).abs() <= 1e-12 * mean.abs(), "mean n={n}");
                assert_eq!(got.len(), l + 1);
                for (k, g) in got.iter().enumerate() {
                    let w = want.get(k).copied().unwrap_or(0.0);
                    assert!(
                        (g - w).abs() <= 1e-11 * want[0],
                        "n={n} l={l} k={k}: {g} vs {w}"
                    );
                }
            }
        }
        let mut s = LagSumStream::new(3);
        s.push(&[2.5; 50]);
        assert_eq!(s.finish(), Err(AnalysisError::ZeroVariance));
        let mut s = LagSumStream::new(3);
        s.push(&[1.0, f64::NAN, 2.0]);
        assert!(s.finish().is_err());
    }

    #[test]
    fn lags_beyond_length_are_zero() {
        let c = autocovariance(&[1.0, 2.0, 4.0], 5, true);
        assert_eq!(c.len(), 6);
        assert!(c[3..].iter().all(|&v| v == 0.0));
    }

    #[test]
    fn constant_series_is_rejected() {
        assert_eq!(acf(&[0.1; 100], 3), Err(AnalysisError::ZeroVariance));
        assert!(acf(&[f64::NAN, 1.0, 2.0], 1).is_err());
        assert!(acf(&[1.0], 1).is_err());
    }
}
