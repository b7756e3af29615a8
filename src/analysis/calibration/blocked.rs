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
//! Computation: one decimation-in-time step splits the record into `R` polyphase components
//! (samples `p, p + R, p + 2R, ...`, `R` = 2, or more for a record so long that one
//! component would exceed [`MAX_PHASE_SAMPLES`]), whose real FFTs of length N/R run on two
//! threads; then `X_k = sum_p exp(-2 pi i p k / N) F_p(k mod N/R)` for the kept `k` only, in
//! the same pass as the blocking (each twiddle by a recurrence re-anchored on `sin_cos`
//! every [`TWIDDLE_ANCHOR`] steps, so its error stays at rounding level). The result equals
//! one real FFT of the whole record to rounding (a unit test holds it to 1e-12 of the
//! block's power). Why the split: the two threads, and the cancellation of a job, which is
//! polled before each component's FFT and every [`POLL_STRIDE`] bins of the pass, so no
//! step between two polls is longer than one FFT of [`MAX_PHASE_SAMPLES`] points. Odd N, or
//! N below [`SPLIT_MIN_SAMPLES`], takes the single FFT.
//!
//! Complexity: `R` real FFTs of length N/R (O(N log N), on two threads), then `R`
//! multiply-adds per kept bin; memory 8N bytes for the components' spectra plus 8N/R per
//! thread for the demeaned component being transformed; no per-point arrays.

use realfft::RealFftPlanner;
use realfft::num_complex::Complex;

use crate::analysis::AnalysisError;
use crate::analysis::interrupt::{Interrupt, POLL_STRIDE};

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

/// Below this many samples one FFT is cheaper than a second thread.
pub const SPLIT_MIN_SAMPLES: usize = 1 << 16;

/// Longest polyphase component a record is split into while its length allows (the longest
/// step between two polls for cancellation).
pub const MAX_PHASE_SAMPLES: usize = 1 << 24;

/// Most polyphase components (each costs a twiddle step and a multiply-add per kept bin).
const MAX_PHASES: usize = 16;

/// The number of polyphase components of an even record of `n` samples: 2, doubled while a
/// component would be longer than [`MAX_PHASE_SAMPLES`] and `n` divides evenly.
fn phase_count(n: usize) -> usize {
    let mut r = 2;
    while n / r > MAX_PHASE_SAMPLES && r < MAX_PHASES && n.is_multiple_of(2 * r) {
        r *= 2;
    }
    r
}

/// Steps of the twiddle recurrence between exact `sin_cos` anchors.
const TWIDDLE_ANCHOR: usize = 256;

/// Consecutive runs of `n_b` kept points, averaged: the blocking of the module doc, fed one
/// `(f_k, P_k)` at a time.
struct Blocker<'a> {
    lo: f64,
    hi: f64,
    excluded: &'a [(f64, f64)],
    points_per_block: usize,
    sum_f: f64,
    sum_p: f64,
    count: usize,
    frequency_hz: Vec<f64>,
    power: Vec<f64>,
}

impl Blocker<'_> {
    fn keeps(&self, f: f64) -> bool {
        f >= self.lo && f < self.hi && !self.excluded.iter().any(|&(a, b)| f >= a && f < b)
    }

    fn push(&mut self, f: f64, p: f64) {
        self.sum_f += f;
        self.sum_p += p;
        self.count += 1;
        if self.count == self.points_per_block {
            let n = self.count as f64;
            self.frequency_hz.push(self.sum_f / n);
            self.power.push(self.sum_p / n);
            (self.sum_f, self.sum_p, self.count) = (0.0, 0.0, 0);
        }
    }
}

/// Blocks the periodogram of `samples` over `fit_range` minus `excluded` (module doc),
/// polling `interrupt`.
///
/// Errors: `InvalidOption` when the range is not inside `(0, fs/2]`, `n_b` is 0, or an
/// excluded range is empty or reversed; `Cancelled` when `interrupt` is raised.
pub fn blocked_spectrum(
    samples: &[f64],
    rate_hz: f64,
    fit_range_hz: (f64, f64),
    excluded_hz: &[(f64, f64)],
    points_per_block: usize,
    interrupt: Interrupt,
) -> Result<BlockedSpectrum, AnalysisError> {
    let phases = phase_count(samples.len());
    blocked_in_phases(
        samples,
        rate_hz,
        fit_range_hz,
        excluded_hz,
        points_per_block,
        phases,
        interrupt,
    )
}

/// [`blocked_spectrum`] with `phases` polyphase components for an even record.
fn blocked_in_phases(
    samples: &[f64],
    rate_hz: f64,
    fit_range_hz: (f64, f64),
    excluded_hz: &[(f64, f64)],
    points_per_block: usize,
    phases: usize,
    interrupt: Interrupt,
) -> Result<BlockedSpectrum, AnalysisError> {
    check_range(rate_hz, fit_range_hz, excluded_hz, points_per_block)?;
    let n = samples.len();
    let mut blocker = Blocker {
        lo: fit_range_hz.0,
        hi: fit_range_hz.1,
        excluded: excluded_hz,
        points_per_block,
        sum_f: 0.0,
        sum_p: 0.0,
        count: 0,
        frequency_hz: Vec::new(),
        power: Vec::new(),
    };
    let scale = 2.0 / (rate_hz * n as f64);
    let df = rate_hz / n as f64;
    // The kept bins lie in [lo, hi): only those are formed.
    let k_lo = ((fit_range_hz.0 / df).floor() as usize).min(n / 2 + 1);
    let k_hi = ((fit_range_hz.1 / df).ceil() as usize + 1).min(n / 2 + 1);
    if n % 2 == 1 || n < SPLIT_MIN_SAMPLES {
        let (_, power) = periodogram(samples, rate_hz);
        for (k, p) in power.iter().enumerate().take(k_hi).skip(k_lo) {
            let f = k as f64 * df;
            if blocker.keeps(f) {
                blocker.push(f, *p);
            }
        }
    } else {
        let spectra = phase_spectra(samples, phases, interrupt)?;
        let period = n / phases;
        // F_p has period N/R; beyond N/(2R) it is the conjugate of the mirrored bin.
        let at = |s: &[Complex<f64>], k: usize| {
            let k = k % period;
            if k < s.len() {
                s[k]
            } else {
                s[period - k].conj()
            }
        };
        let step = -std::f64::consts::TAU / n as f64;
        let mut w = vec![Complex::new(1.0, 0.0); phases];
        let mut w1 = vec![Complex::new(1.0, 0.0); phases];
        for k in k_lo..k_hi {
            if (k - k_lo).is_multiple_of(POLL_STRIDE) {
                interrupt.check()?;
            }
            if (k - k_lo).is_multiple_of(TWIDDLE_ANCHOR) {
                for p in 0..phases {
                    let (sin, cos) = (step * (p * k) as f64).sin_cos();
                    w[p] = Complex::new(cos, sin);
                    let (sin1, cos1) = (step * p as f64).sin_cos();
                    w1[p] = Complex::new(cos1, sin1);
                }
            }
            let f = k as f64 * df;
            if blocker.keeps(f) {
                let mut x = at(&spectra[0], k);
                for p in 1..phases {
                    x += w[p] * at(&spectra[p], k);
                }
                blocker.push(f, x.norm_sqr() * scale);
            }
            for p in 1..phases {
                w[p] *= w1[p];
            }
        }
    }
    Ok(BlockedSpectrum {
        frequency_hz: blocker.frequency_hz,
        power: blocker.power,
        points_per_block,
    })
}

/// The real FFTs (`k = 0..=N/(2R)`) of the `phases` demeaned polyphase components, on two
/// threads, each polling `interrupt` before every component.
fn phase_spectra(
    samples: &[f64],
    phases: usize,
    interrupt: Interrupt,
) -> Result<Vec<Vec<Complex<f64>>>, AnalysisError> {
    let n = samples.len();
    let mean = samples.iter().sum::<f64>() / n as f64;
    let mut planner = RealFftPlanner::<f64>::new();
    let fft = planner.plan_fft_forward(n / phases);
    let transform = |offset: usize| -> Result<Vec<Complex<f64>>, AnalysisError> {
        interrupt.check()?;
        let mut input: Vec<f64> = samples[offset..]
            .iter()
            .step_by(phases)
            .map(|x| x - mean)
            .collect();
        let mut output = fft.make_output_vec();
        // Lengths always match the plan, so the FFT cannot fail.
        fft.process(&mut input, &mut output)
            .expect("buffers made by the plan");
        Ok(output)
    };
    let share = |first: usize| -> Result<Vec<Vec<Complex<f64>>>, AnalysisError> {
        (first..phases).step_by(2).map(transform).collect()
    };
    let (even, odd) = std::thread::scope(|scope| {
        let odd = scope.spawn(|| share(1));
        let even = share(0);
        // The worker only runs FFTs; a panic there is a bug, so re-raise it.
        (
            even,
            odd.join().unwrap_or_else(|p| std::panic::resume_unwind(p)),
        )
    });
    let (mut even, mut odd) = (even?.into_iter(), odd?.into_iter());
    // Interleave back into component order 0, 1, 2, ...
    Ok((0..phases)
        .map(|p| {
            if p % 2 == 0 { even.next() } else { odd.next() }.expect("one spectrum per component")
        })
        .collect())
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The blocking of the single FFT's periodogram, as the module doc states it.
    fn blocked_by_one_fft(
        samples: &[f64],
        rate_hz: f64,
        range: (f64, f64),
        excluded: &[(f64, f64)],
        nb: usize,
    ) -> (Vec<f64>, Vec<f64>) {
        let (freq, power) = periodogram(samples, rate_hz);
        let (mut bf, mut bp) = (Vec::new(), Vec::new());
        let (mut sf, mut sp, mut c) = (0.0, 0.0, 0);
        for (&f, &p) in freq.iter().zip(&power) {
            if f < range.0 || f >= range.1 || excluded.iter().any(|&(a, b)| f >= a && f < b) {
                continue;
            }
            sf += f;
            sp += p;
            c += 1;
            if c == nb {
                bf.push(sf / nb as f64);
                bp.push(sp / nb as f64);
                (sf, sp, c) = (0.0, 0.0, 0);
            }
        }
        (bf, bp)
    }

    #[test]
    fn the_split_transform_is_the_single_fft() {
        // A correlated series with an offset, long enough for the split, divisible by 8.
        let n = SPLIT_MIN_SAMPLES * 3 + 8;
        let mut x = 0.0;
        let mut state = 12345u64;
        let samples: Vec<f64> = (0..n)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let u = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
                x = 0.95 * x + u;
                x + 3.0
            })
            .collect();
        let rate = 50_000.0;
        let excluded = [(1000.0, 1200.0)];
        for (range, nb) in [
            ((10.0, 25_000.0), 7),
            ((300.0, 9000.0), 50),
            ((0.5, 40.0), 1),
        ] {
            let (f, p) = blocked_by_one_fft(&samples, rate, range, &excluded, nb);
            for phases in [2, 4, 8] {
                let got = blocked_in_phases(
                    &samples,
                    rate,
                    range,
                    &excluded,
                    nb,
                    phases,
                    Interrupt::NEVER,
                )
                .unwrap();
                assert_eq!(got.frequency_hz, f);
                assert_eq!(got.power.len(), p.len());
                for (a, b) in got.power.iter().zip(&p) {
                    assert!((a - b).abs() <= 1e-12 * b, "{phases} phases: {a} vs {b}");
                }
            }
        }
    }

    #[test]
    fn a_raised_interrupt_stops_it() {
        let samples: Vec<f64> = (0..SPLIT_MIN_SAMPLES * 4).map(|i| (i % 7) as f64).collect();
        let raised = || true;
        for phases in [2, 4] {
            let got = blocked_in_phases(
                &samples,
                10_000.0,
                (10.0, 4000.0),
                &[],
                10,
                phases,
                Interrupt::new(&raised),
            );
            assert!(matches!(got, Err(AnalysisError::Cancelled)), "{got:?}");
        }
    }

    #[test]
    fn long_records_split_into_more_components() {
        assert_eq!(phase_count(1 << 20), 2);
        assert_eq!(phase_count(2 * MAX_PHASE_SAMPLES), 2);
        assert_eq!(phase_count(100_000_000), 8);
        // Only while the length divides evenly.
        assert_eq!(phase_count(4 * MAX_PHASE_SAMPLES + 2), 2);
        assert_eq!(phase_count(1 << 40), MAX_PHASES);
    }
}
