//! The blocked power spectrum of a calibration trace: the one-sided periodogram of the whole
//! record, restricted to a fit range minus excluded ranges, averaged in blocks of `n_b`
//! neighbouring points.
//!
//! Reference: K. Berg-Sorensen, H. Flyvbjerg, "Power spectrum analysis for optical tweezers",
//! Rev. Sci. Instrum. 75, 594 (2004), sec. V ("blocking"): each blocked value is the mean of
//! `n_b` periodogram values, so for `n_b` large it is Gaussian with standard deviation
//! `P / sqrt(n_b)`. Conventions are those of pylake 1.8.0 (`calculate_power_spectrum` with
//! `num_points_per_block`), so that its calibration can be reproduced:
//! - the record's mean is removed; `P_k = 2 |X_k|^2 / (fs N)` at `f_k = k fs / N`,
//!   `k = 0..=N/2` (`X_k` the DFT of the whole record, no window, no segments);
//! - a point is kept when `lo <= f_k < hi` and it lies in no excluded range `[a, b)`;
//! - kept points are grouped in consecutive runs of `n_b` (in order of frequency, across the
//!   gaps left by exclusions); a trailing run shorter than `n_b` is dropped; each block's
//!   frequency and power are the means of its points.
//!
//! Complexity: one real FFT of length N (O(N log N)), memory O(N) for its buffers.

use realfft::RealFftPlanner;

use crate::analysis::AnalysisError;

/// A blocked one-sided power spectrum.
#[derive(Debug, Clone, PartialEq)]
pub struct BlockedSpectrum {
    /// Mean frequency of each block, Hz.
    pub frequency_hz: Vec<f64>,
    /// Mean power of each block, unit^2/Hz.
    pub power: Vec<f64>,
    /// Periodogram points per block, `n_b`.
    pub points_per_block: usize,
}

/// The one-sided periodogram `(f_k, P_k)`, `k = 0..=N/2`, of the demeaned record.
pub fn periodogram(samples: &[f64], rate_hz: f64) -> (Vec<f64>, Vec<f64>) {
    let n = samples.len();
    let mean = samples.iter().sum::<f64>() / n as f64;
    let mut planner = RealFftPlanner::<f64>::new();
    let fft = planner.plan_fft_forward(n);
    let mut input: Vec<f64> = samples.iter().map(|x| x - mean).collect();
    let mut output = fft.make_output_vec();
    // Lengths always match the plan, so the FFT cannot fail.
    fft.process(&mut input, &mut output)
        .expect("buffers made by the plan");
    let scale = 2.0 / (rate_hz * n as f64);
    let df = rate_hz / n as f64;
    let freq = (0..output.len()).map(|k| k as f64 * df).collect();
    let power = output.iter().map(|c| c.norm_sqr() * scale).collect();
    (freq, power)
}

/// Blocks the periodogram of `samples` over `fit_range` minus `excluded` (module doc).
///
/// Errors: `InvalidOption` when the range is not inside `(0, fs/2]`, `n_b` is 0, or an
/// excluded range is empty or reversed.
pub fn blocked_spectrum(
    samples: &[f64],
    rate_hz: f64,
    fit_range_hz: (f64, f64),
    excluded_hz: &[(f64, f64)],
    points_per_block: usize,
) -> Result<BlockedSpectrum, AnalysisError> {
    check_range(rate_hz, fit_range_hz, excluded_hz, points_per_block)?;
    let (freq, power) = periodogram(samples, rate_hz);
    let (lo, hi) = fit_range_hz;
    let keep = |f: f64| f >= lo && f < hi && !excluded_hz.iter().any(|&(a, b)| f >= a && f < b);
    let mut out_f = Vec::new();
    let mut out_p = Vec::new();
    let (mut sum_f, mut sum_p, mut count) = (0.0, 0.0, 0usize);
    for (&f, &p) in freq.iter().zip(&power) {
        if !keep(f) {
            continue;
        }
        sum_f += f;
        sum_p += p;
        count += 1;
        if count == points_per_block {
            out_f.push(sum_f / count as f64);
            out_p.push(sum_p / count as f64);
            (sum_f, sum_p, count) = (0.0, 0.0, 0);
        }
    }
    Ok(BlockedSpectrum {
        frequency_hz: out_f,
        power: out_p,
        points_per_block,
    })
}

/// The checks of [`blocked_spectrum`]'s arguments, usable before any data is read.
pub fn check_range(
    rate_hz: f64,
    fit_range_hz: (f64, f64),
    excluded_hz: &[(f64, f64)],
    points_per_block: usize,
) -> Result<(), AnalysisError> {
    let nyquist = rate_hz / 2.0;
    let (lo, hi) = fit_range_hz;
    if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && hi > lo && hi <= nyquist) {
        return Err(AnalysisError::InvalidOption {
            name: "calibration.fit_range_hz",
            reason: format!(
                "the fit range [{lo}, {hi}] Hz must satisfy 0 < low < high <= fs/2 = {nyquist} Hz"
            ),
        });
    }
    if points_per_block == 0 {
        return Err(AnalysisError::InvalidOption {
            name: "calibration.points_per_block",
            reason: "must be at least 1".into(),
        });
    }
    for &(a, b) in excluded_hz {
        if !(a.is_finite() && b.is_finite() && b > a) {
            return Err(AnalysisError::InvalidOption {
                name: "calibration.excluded_ranges_hz",
                reason: format!("the excluded range [{a}, {b}] Hz is empty or reversed"),
            });
        }
    }
    Ok(())
}
