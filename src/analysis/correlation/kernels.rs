//! The block kernel of the direct lag-product sums and its portable twin, in one place.
//!
//! [`block_lag_sums`] forms `sum_i y_i y_{i-k}` over one block of a demeaned series for the
//! first lags `k` (Box, Jenkins, Reinsel & Ljung 2015, sec. 2.1.4: the biased
//! autocovariance is these sums over N). The vector kernels are chosen through
//! [`cpu::features`] (`DRIFTLAB_PORTABLE=1` selects the twin). They form the same products
//! but fuse each multiply with its add and sum the lanes in another order, so their sums
//! differ from the twin's in the last bits: by less than `(b + 16) eps sum_i |y_i y_{i-k}|`
//! for a block of `b` values (each path is a recursive summation of at most `b/4 + 8`
//! roundings per product), itself at most `(b + 16) eps sum_i y_i^2` (Cauchy-Schwarz). The
//! test below holds every kernel to its twin within that bound. O(b L) per block for `L` lags.

use crate::analysis::cpu;

/// Lags handled together by the kernel: one load of `y_t` serves this many products.
pub(super) const LAG_GROUP: usize = 4;

/// `out[k] = sum_i buf[w + i] * buf[w + i - k]` for `k < out.len() <= w`, over the block
/// `buf[w..]`; `out.len()` is a whole number of [`LAG_GROUP`]s. AVX2 + FMA when
/// [`cpu::features`] allows it, else the portable twin (module doc: the bound between them).
///
/// Panics unless `out.len() <= w <= buf.len()` and `out.len()` is a multiple of
/// [`LAG_GROUP`].
pub(super) fn block_lag_sums(buf: &[f64], w: usize, out: &mut [f64]) {
    assert!(out.len() <= w && w <= buf.len() && out.len().is_multiple_of(LAG_GROUP));
    #[cfg(target_arch = "x86_64")]
    {
        if cpu::features().avx2_fma {
            // SAFETY: `features` reports AVX2 and FMA on this CPU, the only requirement of
            // the `target_feature` function (its loads are checked against `buf` inside).
            unsafe { block_lag_sums_avx2(buf, w, out) };
            return;
        }
    }
    block_lag_sums_portable(buf, w, out);
}

/// [`block_lag_sums_portable`] in AVX2 + FMA intrinsics: eight lanes per lag in two
/// registers, each product fused with its add; the lanes are reduced pairwise, then the
/// remainder is added.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn block_lag_sums_avx2(buf: &[f64], w: usize, out: &mut [f64]) {
    use std::arch::x86_64::{
        __m256d, _mm_add_pd, _mm_cvtsd_f64, _mm_unpackhi_pd, _mm256_add_pd, _mm256_castpd256_pd128,
        _mm256_extractf128_pd, _mm256_fmadd_pd, _mm256_loadu_pd, _mm256_setzero_pd,
    };
    // 8 rows per step in two 4-lane registers per lag: 8 independent FMA chains hide the
    // FMA latency, and each loaded y_t serves LAG_GROUP lags.
    const STEP: usize = 8;
    let b = buf.len() - w;
    let body = b - b % STEP;
    let cur = &buf[w..];
    for (g, out_g) in out.chunks_exact_mut(LAG_GROUP).enumerate() {
        let k0 = g * LAG_GROUP;
        let lagged: [&[f64]; LAG_GROUP] =
            std::array::from_fn(|l| &buf[w - (k0 + l)..w - (k0 + l) + b]);
        let mut acc: [[__m256d; 2]; LAG_GROUP] = [[_mm256_setzero_pd(); 2]; LAG_GROUP];
        let mut i = 0;
        while i < body {
            // SAFETY: i + STEP <= body <= b, and `cur` and every `lagged[l]` hold b values.
            unsafe {
                let c0 = _mm256_loadu_pd(cur.as_ptr().add(i));
                let c1 = _mm256_loadu_pd(cur.as_ptr().add(i + 4));
                for l in 0..LAG_GROUP {
                    let p = lagged[l].as_ptr().add(i);
                    acc[l][0] = _mm256_fmadd_pd(c0, _mm256_loadu_pd(p), acc[l][0]);
                    acc[l][1] = _mm256_fmadd_pd(c1, _mm256_loadu_pd(p.add(4)), acc[l][1]);
                }
            }
            i += STEP;
        }
        for l in 0..LAG_GROUP {
            let v = _mm256_add_pd(acc[l][0], acc[l][1]);
            let h = _mm_add_pd(_mm256_castpd256_pd128(v), _mm256_extractf128_pd::<1>(v));
            let mut t = _mm_cvtsd_f64(_mm_add_pd(h, _mm_unpackhi_pd(h, h)));
            for ii in body..b {
                t += cur[ii] * lagged[l][ii];
            }
            out_g[l] = t;
        }
    }
}

/// The portable twin: four lanes per lag, reduced pairwise, then the remainder.
fn block_lag_sums_portable(buf: &[f64], w: usize, out: &mut [f64]) {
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
                    acc[l][j] += c[j] * s[j];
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

#[cfg(test)]
mod tests {
    use super::*;

    fn series(n: usize) -> Vec<f64> {
        // A deterministic, non-periodic test signal.
        (0..n)
            .map(|t| ((t as f64) * 0.37).sin() * 3.0 + ((t * t % 97) as f64) * 0.01 + 1.2)
            .collect()
    }

    /// Blocks with and without a tail of fewer than 8 values, lag counts (whole groups of
    /// LAG_GROUP, as the callers ask) below, at and above a tile of offsets, look-backs wider
    /// than the lags.
    const SHAPES: [(usize, usize, usize); 6] = [
        (2048, 24, 24),
        (2048, 24, 20),
        (1001, 8, 8),
        (13, 4, 4),
        (7, 12, 12),
        (64, 40, 36),
    ];

    #[test]
    fn the_portable_lag_sums_are_the_straight_sums_to_rounding() {
        for (b, w, lags) in SHAPES {
            let buf = series(w + b);
            let mut out = vec![f64::NAN; lags];
            block_lag_sums_portable(&buf, w, &mut out);
            for (k, got) in out.iter().enumerate() {
                let want: f64 = (0..b).map(|i| buf[w + i] * buf[w + i - k]).sum();
                let size: f64 = (0..b).map(|i| (buf[w + i] * buf[w + i - k]).abs()).sum();
                let bound = 2.0 * (b + 16) as f64 * f64::EPSILON * size;
                assert!(
                    (got - want).abs() <= bound,
                    "b={b} w={w} lag {k}: {got} vs {want}"
                );
            }
        }
    }

    /// Each vector kernel against the portable twin, within the module doc's bound.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_vector_lag_sums_are_the_portable_twin_within_the_stated_bound() {
        let f = cpu::detected();
        if !f.avx2_fma {
            eprintln!("no AVX2 + FMA on this CPU: nothing to compare");
        }
        for (b, w, lags) in SHAPES {
            let buf = series(w + b);
            let mut twin = vec![f64::NAN; lags];
            block_lag_sums_portable(&buf, w, &mut twin);
            let mut kernels: Vec<(&str, Vec<f64>)> = Vec::new();
            let mut out = vec![f64::NAN; lags];
            if f.avx2_fma {
                // SAFETY: the CPU has AVX2 and FMA.
                unsafe { block_lag_sums_avx2(&buf, w, &mut out) };
                kernels.push(("avx2", out.clone()));
            }
            block_lag_sums(&buf, w, &mut out);
            kernels.push(("dispatched", out.clone()));
            for (name, got) in &kernels {
                for (k, (g, t)) in got.iter().zip(&twin).enumerate() {
                    let size: f64 = (0..b).map(|i| (buf[w + i] * buf[w + i - k]).abs()).sum();
                    let bound = (b + 16) as f64 * f64::EPSILON * size;
                    assert!(
                        (g - t).abs() <= bound,
                        "{name} b={b} w={w} lag {k}: {g} vs {t}"
                    );
                }
            }
        }
    }
}
