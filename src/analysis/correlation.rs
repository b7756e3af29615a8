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
//! multiply-adds, cache-resident blocks, partial sums per block for accuracy). For many lags a
//! blocked FFT correlation is used: the series is cut into blocks of B samples, each block is
//! transformed once with a real FFT of size 2B, and the spectrum of "block with itself" plus
//! "block with the next block shifted by B" is accumulated in the frequency domain; one inverse
//! FFT at the end gives every lag up to B. Time O(N log B), memory O(B): no buffer of the
//! series' length is allocated. The crossover between the two was measured on 1e7 samples
//! (see `DIRECT_MAX_LAG`).

use realfft::RealFftPlanner;
use realfft::num_complex::Complex;
use serde::{Deserialize, Serialize};

use super::AnalysisError;
use super::ar::durbin_levinson;

/// Largest lag for which direct summation is used; above it the FFT path is faster
/// (measured on 1e7 samples: see `benches/identification.rs`).
const DIRECT_MAX_LAG: usize = 40;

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
    let (_, sums) = demeaned_lag_sums_checked(x, max_lag)?;
    Ok(sums_to_autocovariance(&sums, x.len()))
}

/// `c_k = S_k / N`.
pub(crate) fn sums_to_autocovariance(sums: &[f64], n: usize) -> Vec<f64> {
    let inv_n = 1.0 / n as f64;
    sums.iter().map(|s| s * inv_n).collect()
}

/// The sample mean and the raw demeaned lag-product sums `S_0..S_max_lag`, with the checks
/// of [`acf`].
pub(crate) fn demeaned_lag_sums_checked(
    x: &[f64],
    max_lag: usize,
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
    let sums = lag_product_sums(x, mean, max_lag);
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    let n = x.len();
    let mut out = vec![0.0; max_lag + 1];
    if n == 0 {
        return out;
    }
    let eff = max_lag.min(n - 1);
    let sums = if eff <= DIRECT_MAX_LAG {
        direct_lag_sums(x, mean, eff)
    } else {
        fft_lag_sums(x, mean, eff)
    };
    out[..=eff].copy_from_slice(&sums);
    out
}

/// Direct O(N L) lag sums, block by block.
pub fn direct_lag_sums(x: &[f64], mean: f64, max_lag: usize) -> Vec<f64> {
    let k_max = max_lag;
    // Lags are summed in groups of LAG_GROUP, so pad the count up to a whole group.
    let groups = (k_max + 1).div_ceil(LAG_GROUP);
    let width = groups * LAG_GROUP;
    let mut totals = vec![0.0; width];
    let mut block_sums = vec![0.0; width];
    // buf = [look-back of `width` demeaned samples (zeros before the series start) | block]
    let mut buf = vec![0.0; width + DIRECT_BLOCK];
    for block in x.chunks(DIRECT_BLOCK) {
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
    totals.truncate(k_max + 1);
    totals
}

/// Lags handled together by the kernel: one load of `y_t` serves this many products.
const LAG_GROUP: usize = 4;

/// `out[k] = sum_i buf[w + i] * buf[w + i - k]` for `k < out.len() <= w`, over the block
/// `buf[w..]`. Uses AVX2+FMA when the CPU has it (same arithmetic, fused multiply-adds).
fn block_lag_sums(buf: &[f64], w: usize, out: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports the enabled target features (checked just above).
            unsafe { block_lag_sums_avx2(buf, w, out) };
            return;
        }
    }
    block_lag_sums_kernel::<false>(buf, w, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn block_lag_sums_avx2(buf: &[f64], w: usize, out: &mut [f64]) {
    block_lag_sums_kernel::<true>(buf, w, out);
}

#[inline(always)]
fn block_lag_sums_kernel<const FMA: bool>(buf: &[f64], w: usize, out: &mut [f64]) {
    const LANES: usize = 4;
    let b = buf.len() - w;
    let cur = &buf[w..];
    let body = b - b % LANES;
    for (g, out_g) in out.chunks_exact_mut(LAG_GROUP).enumerate() {
        let k0 = g * LAG_GROUP;
        let lagged: [&[f64]; LAG_GROUP] =
            std::array::from_fn(|l| &buf[w - (k0 + l)..w - (k0 + l) + b]);
        let mut acc = [[0.0f64; LANES]; LAG_GROUP];
        let mut i = 0;
        while i < body {
            let c: &[f64; LANES] = cur[i..i + LANES].try_into().expect("chunk of LANES");
            for l in 0..LAG_GROUP {
                let s: &[f64; LANES] = lagged[l][i..i + LANES].try_into().expect("chunk");
                for j in 0..LANES {
                    acc[l][j] = if FMA {
                        c[j].mul_add(s[j], acc[l][j])
                    } else {
                        acc[l][j] + c[j] * s[j]
                    };
                }
            }
            i += LANES;
        }
        for l in 0..LAG_GROUP {
            let mut t = (acc[l][0] + acc[l][2]) + (acc[l][1] + acc[l][3]);
            for ii in body..b {
                t += cur[ii] * lagged[l][ii];
            }
            out_g[l] = t;
        }
    }
}

/// Blocked FFT lag sums for lags 0..=max_lag (requires max_lag < N).
pub fn fft_lag_sums(x: &[f64], mean: f64, max_lag: usize) -> Vec<f64> {
    let n = x.len();
    let block = FFT_MIN_BLOCK
        .min(n.next_power_of_two())
        .max((max_lag + 1).next_power_of_two());
    let m = 2 * block;
    let bins = m / 2 + 1;
    let mut planner = RealFftPlanner::<f64>::new();
    let fwd = planner.plan_fft_forward(m);
    let inv = planner.plan_fft_inverse(m);
    let mut input = vec![0.0; m];
    let zero = Complex::new(0.0, 0.0);
    let mut cur = vec![zero; bins];
    let mut prev = vec![zero; bins];
    let mut partial = vec![zero; bins];
    let mut total = vec![zero; bins];
    let mut scratch = vec![zero; fwd.get_scratch_len().max(inv.get_scratch_len())];
    let mut have_prev = false;
    for (i, chunk) in x.chunks(block).enumerate() {
        for (dst, &v) in input.iter_mut().zip(chunk) {
            *dst = v - mean;
        }
        input[chunk.len()..].fill(0.0);
        // Lengths are fixed by construction, so the FFT cannot fail.
        fwd.process_with_scratch(&mut input, &mut cur, &mut scratch)
            .expect("FFT buffers sized by the plan");
        if have_prev {
            // |A_{i+1}|^2 + conj(A_i) A_{i+1} e^{-i pi f}: the second term correlates block i
            // with block i+1 placed B samples later.
            for (f, ((acc, c), p)) in partial.iter_mut().zip(&cur).zip(&prev).enumerate() {
                let cross = p.conj() * c;
                let cross = if f % 2 == 0 { cross } else { -cross };
                acc.re += c.norm_sqr() + cross.re;
                acc.im += cross.im;
            }
        } else {
            for (acc, c) in partial.iter_mut().zip(&cur) {
                acc.re += c.norm_sqr();
            }
        }
        std::mem::swap(&mut prev, &mut cur);
        have_prev = true;
        if (i + 1) % FOLD_EVERY == 0 {
            for (t, p) in total.iter_mut().zip(partial.iter_mut()) {
                *t += *p;
                *p = zero;
            }
        }
    }
    for (t, p) in total.iter_mut().zip(&partial) {
        *t += *p;
    }
    // The correlation is real: its DC and Nyquist bins are real (rounding aside).
    total[0].im = 0.0;
    total[bins - 1].im = 0.0;
    let mut out = vec![0.0; m];
    inv.process_with_scratch(&mut total, &mut out, &mut scratch)
        .expect("FFT buffers sized by the plan");
    let scale = 1.0 / m as f64;
    out[..=max_lag].iter().map(|v| v * scale).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(x: &[f64], mean: f64, l: usize) -> Vec<f64> {
        (0..=l)
            .map(|k| (k..x.len()).map(|t| (x[t] - mean) * (x[t - k] - mean)).sum())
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
                    assert!((d[k] - want[k]).abs() <= 1e-12 * scale, "direct n={n} l={l} k={k}");
                    assert!((f[k] - want[k]).abs() <= 1e-12 * scale, "fft n={n} l={l} k={k}");
                }
            }
        }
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
