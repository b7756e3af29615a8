//! Power spectral density by Welch's method, and a compact summary of a residual spectrum for
//! the report (the paper's Fig. 5 whiteness check).
//!
//! Reference: P. D. Welch, "The use of fast Fourier transform for the estimation of power
//! spectra", IEEE Trans. Audio Electroacoust. 15(2):70-73 (1967). Conventions are those of
//! `scipy.signal.welch(x, fs, window='hann', nperseg=L, noverlap=L//2, detrend='constant',
//! scaling='density', return_onesided=True, average='mean')`, or `noverlap=0` with
//! [`Overlap::None`]:
//! - segments of `L` samples start every `step = L - L/2` samples ([`Overlap::Half`], what
//!   [`welch`] uses) or every `L` samples ([`Overlap::None`]); trailing samples that do not
//!   fill a segment are not used;
//! - each segment has its own mean removed, then is multiplied by the periodic Hann window
//!   `w[j] = 0.5 - 0.5 cos(2 pi j / L)`;
//! - with `X_k` the DFT of the windowed segment, the density is
//!   `P_k = c_k |X_k|^2 / (fs sum_j w[j]^2)`, averaged over segments, at `f_k = k fs / L`,
//!   `k = 0..=L/2`; `c_k = 2` (one-sided) except `c_0 = 1` and, for even L, `c_{L/2} = 1`.
//!   Unit nm^2/Hz; white noise of variance s2 has `P_k = 2 s2 / fs` and
//!   `sum_k P_k fs/L ~ s2` (Parseval).
//!
//! Bins 0 and L/2 are treated as edge bins: the per-segment mean removal empties bin 0 (and,
//! through the window's leakage, lowers bin 1), and bin L/2 is not doubled. The summary
//! statistics therefore use the interior bins `1..=(L-1)/2` only.
//!
//! Overlap and precision: with disjoint segments each interior bin of white Gaussian noise is
//! an average of `K = N/L` independent chi-squared(2) periodogram values, `2K` degrees of
//! freedom; half overlap doubles the segments, and the periodograms of Hann segments half a
//! segment apart are correlated (coefficient `(sum_j w[j] w[j + L/2] / sum_j w[j]^2)^2 =
//! 1/36`), so by Welch's variance formula the degrees of freedom are about
//! `2 (2K) / (1 + 2/36) = 3.8 K`, for twice the FFTs.
//!
//! Complexity O(N log L) (one real FFT of length L per segment, N/L or about 2N/L
//! segments), memory O(L): the FFT is planned once and its buffers are reused for every
//! segment. The same average can be fed block by block (`WelchStream`, for residuals that are
//! produced in blocks and never stored): it keeps at most 4L samples and forms exactly the
//! segments of [`welch_with_overlap`].
//! One thread; model selection runs several of these side by side.

use realfft::RealFftPlanner;
use serde::{Deserialize, Serialize};

use super::AnalysisError;
use super::moments::{accurate_sum, check_finite};

/// Segment length unless the caller chooses another (clamped by [`default_segment_len`]).
pub const DEFAULT_SEGMENT_LEN: usize = 4096;
/// Shortest segment accepted.
pub const MIN_SEGMENT_LEN: usize = 4;
/// Points of the report's decimated spectrum.
pub const DEFAULT_SUMMARY_POINTS: usize = 128;

/// How far consecutive segments overlap.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Overlap {
    /// Disjoint segments (a step of L samples): N/L segments, 2 N/L degrees of freedom per
    /// interior bin.
    None,
    /// Half a segment (a step of L - L/2 samples), scipy's default: about 2 N/L segments and
    /// 3.8 N/L degrees of freedom, for twice the FFTs.
    Half,
}

impl Overlap {
    /// Samples between the starts of consecutive segments of `l` samples.
    pub fn step(self, l: usize) -> usize {
        match self {
            Overlap::None => l,
            Overlap::Half => l - l / 2,
        }
    }
}

/// A one-sided power spectral density.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Psd {
    /// Bin frequencies `k fs / L`, `k = 0..=L/2`, Hz.
    pub frequency_hz: Vec<f64>,
    /// One-sided density at each frequency, nm^2/Hz.
    pub density_nm2_per_hz: Vec<f64>,
    /// Samples per segment, L.
    pub segment_len: usize,
    /// Number of segments averaged.
    pub segments: usize,
    /// Overlap of consecutive segments.
    pub overlap: Overlap,
}

/// The default segment length for `n` samples: [`DEFAULT_SEGMENT_LEN`], or the largest power
/// of two not above `n` when the series is shorter (0 for an empty series).
pub fn default_segment_len(n: usize) -> usize {
    if n >= DEFAULT_SEGMENT_LEN {
        DEFAULT_SEGMENT_LEN
    } else if n == 0 {
        0
    } else {
        1 << n.ilog2()
    }
}

/// Welch PSD of `x` sampled at `rate_hz` with segments of `segment_len` samples, Hann
/// window, 50 % overlap (see the module doc for the exact scaling). Any length works; powers
/// of two are fastest.
///
/// Errors: `rate_hz` not positive and finite, `segment_len < MIN_SEGMENT_LEN`, fewer samples
/// than `segment_len`, a non-finite sample.
pub fn welch(x: &[f64], rate_hz: f64, segment_len: usize) -> Result<Psd, AnalysisError> {
    welch_with_overlap(x, rate_hz, segment_len, Overlap::Half)
}

/// [`welch`] with the given segment overlap.
pub fn welch_with_overlap(
    x: &[f64],
    rate_hz: f64,
    segment_len: usize,
    overlap: Overlap,
) -> Result<Psd, AnalysisError> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(AnalysisError::InvalidOption {
            name: "rate_hz",
            reason: format!("the sampling rate must be positive and finite, got {rate_hz}"),
        });
    }
    if segment_len < MIN_SEGMENT_LEN {
        return Err(AnalysisError::InvalidOption {
            name: "segment_len",
            reason: format!(
                "the Welch segment length must be at least {MIN_SEGMENT_LEN}, got {segment_len}"
            ),
        });
    }
    if x.len() < segment_len {
        return Err(AnalysisError::TooFewSamples {
            step: "Welch PSD (one segment)",
            needed: segment_len,
            got: x.len(),
        });
    }
    let mut acc = WelchAccumulator::new(segment_len, overlap);
    let step = acc.step();
    let segments = (x.len() - segment_len) / step + 1;
    for s in 0..segments {
        acc.add_segment(&x[s * step..s * step + segment_len])?;
    }
    if !acc.is_finite() {
        check_finite(&x[..(segments - 1) * step + segment_len], "Welch PSD")?;
    }
    acc.finish(rate_hz)
}

/// Welch's average built one segment at a time: the window, the FFT plan and its buffers are
/// made once and reused for every segment, so [`welch`] and a streaming caller (residuals
/// produced block by block, never stored) do exactly the same arithmetic.
pub(crate) struct WelchAccumulator {
    window: Vec<f64>,
    window_power: f64,
    fft: std::sync::Arc<dyn realfft::RealToComplex<f64>>,
    input: Vec<f64>,
    output: Vec<realfft::num_complex::Complex<f64>>,
    scratch: Vec<realfft::num_complex::Complex<f64>>,
    power: Vec<f64>,
    segments: usize,
    overlap: Overlap,
}

impl WelchAccumulator {
    /// An empty average for segments of `l >= MIN_SEGMENT_LEN` samples (checked by callers)
    /// that start `overlap.step(l)` samples apart.
    pub(crate) fn new(l: usize, overlap: Overlap) -> Self {
        let window: Vec<f64> = (0..l)
            .map(|j| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * j as f64 / l as f64).cos())
            .collect();
        let window_power: f64 = window.iter().map(|w| w * w).sum();
        let fft = RealFftPlanner::<f64>::new().plan_fft_forward(l);
        let input = fft.make_input_vec();
        let output = fft.make_output_vec();
        let scratch = fft.make_scratch_vec();
        let power = vec![0.0f64; output.len()];
        Self {
            window,
            window_power,
            fft,
            input,
            output,
            scratch,
            power,
            segments: 0,
            overlap,
        }
    }

    /// Samples between segment starts.
    pub(crate) fn step(&self) -> usize {
        self.overlap.step(self.window.len())
    }

    /// Segment length L.
    pub(crate) fn len(&self) -> usize {
        self.window.len()
    }

    /// Adds the periodogram of one segment of exactly L samples.
    pub(crate) fn add_segment(&mut self, seg: &[f64]) -> Result<(), AnalysisError> {
        let l = self.window.len();
        let mean = accurate_sum(seg) / l as f64;
        for ((dst, &v), &w) in self.input.iter_mut().zip(seg).zip(&self.window) {
            *dst = (v - mean) * w;
        }
        self.fft
            .process_with_scratch(&mut self.input, &mut self.output, &mut self.scratch)
            .map_err(|e| AnalysisError::InvalidOption {
                name: "segment_len",
                reason: format!("FFT of length {l} failed: {e}"),
            })?;
        for (p, c) in self.power.iter_mut().zip(&self.output) {
            *p += c.norm_sqr();
        }
        self.segments += 1;
        Ok(())
    }

    /// Segments added so far.
    pub(crate) fn segments(&self) -> usize {
        self.segments
    }

    fn is_finite(&self) -> bool {
        self.power.iter().all(|p| p.is_finite())
    }

    /// The averaged one-sided density. Errors: no segment, or a non-finite power (a
    /// non-finite sample, or an overflow).
    pub(crate) fn finish(self, rate_hz: f64) -> Result<Psd, AnalysisError> {
        let l = self.window.len();
        let segments = self.segments;
        if segments == 0 {
            return Err(AnalysisError::TooFewSamples {
                step: "Welch PSD (one segment)",
                needed: l,
                got: 0,
            });
        }
        if !self.is_finite() {
            return Err(AnalysisError::InvalidOption {
                name: "samples",
                reason: "Welch PSD: the segment power overflows f64 or a sample is not finite"
                    .into(),
            });
        }
        let scale = 1.0 / (rate_hz * self.window_power * segments as f64);
        let last_doubled = (l - 1) / 2;
        let density_nm2_per_hz = self
            .power
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let one_sided = if (1..=last_doubled).contains(&k) {
                    2.0
                } else {
                    1.0
                };
                p * scale * one_sided
            })
            .collect();
        let frequency_hz = (0..self.power.len())
            .map(|k| k as f64 * rate_hz / l as f64)
            .collect();
        Ok(Psd {
            frequency_hz,
            density_nm2_per_hz,
            segment_len: l,
            segments,
            overlap: self.overlap,
        })
    }
}

/// Welch PSD of a series that arrives block by block (any block sizes): keeps the last L
/// samples and adds a segment each time a segment start plus L samples have arrived, so the
/// segments are those of [`welch_with_overlap`] on the concatenated series. Memory O(L).
pub(crate) struct WelchStream {
    acc: WelchAccumulator,
    /// Half overlap: the most recent samples, oldest first, at most 4L. Disjoint segments:
    /// the samples so far of a segment that straddles blocks.
    tail: Vec<f64>,
    /// Series index of `tail[0]` (half overlap).
    tail_start: usize,
    /// Series index of the next segment's first sample (half overlap).
    next_start: usize,
}

impl WelchStream {
    /// A stream with segments of `l >= MIN_SEGMENT_LEN` samples, `overlap.step(l)` apart.
    pub(crate) fn new(l: usize, overlap: Overlap) -> Self {
        Self {
            acc: WelchAccumulator::new(l, overlap),
            tail: Vec::with_capacity(4 * l),
            tail_start: 0,
            next_start: 0,
        }
    }

    /// Appends the next samples of the series.
    pub(crate) fn push(&mut self, block: &[f64]) -> Result<(), AnalysisError> {
        if self.acc.overlap == Overlap::None {
            return self.push_disjoint(block);
        }
        let l = self.acc.len();
        let step = self.acc.step();
        let mut rest = block;
        while !rest.is_empty() {
            let room = (self.tail.capacity() - self.tail.len()).max(1);
            let take = room.min(rest.len());
            self.tail.extend_from_slice(&rest[..take]);
            rest = &rest[take..];
            let end = self.tail_start + self.tail.len();
            while self.next_start + l <= end {
                let off = self.next_start - self.tail_start;
                let (acc, tail) = (&mut self.acc, &self.tail);
                acc.add_segment(&tail[off..off + l])?;
                self.next_start += step;
            }
            // Keep only what the next segment still needs.
            let keep_from = self.next_start.min(end) - self.tail_start;
            if keep_from > 0 && self.tail.len() == self.tail.capacity() {
                self.tail.drain(..keep_from);
                self.tail_start += keep_from;
            }
        }
        Ok(())
    }

    /// [`push`](Self::push) for disjoint segments: a segment that lies whole in `block` is
    /// read where it is, and only the pieces that straddle blocks are gathered in `tail`.
    fn push_disjoint(&mut self, block: &[f64]) -> Result<(), AnalysisError> {
        let l = self.acc.len();
        let mut rest = block;
        while !rest.is_empty() {
            if self.tail.is_empty() && rest.len() >= l {
                self.acc.add_segment(&rest[..l])?;
                rest = &rest[l..];
                continue;
            }
            let take = (l - self.tail.len()).min(rest.len());
            self.tail.extend_from_slice(&rest[..take]);
            rest = &rest[take..];
            if self.tail.len() == l {
                self.acc.add_segment(&self.tail)?;
                self.tail.clear();
            }
        }
        Ok(())
    }

    /// Segments added so far.
    pub(crate) fn segments(&self) -> usize {
        self.acc.segments()
    }

    /// The averaged density (errors as [`WelchAccumulator::finish`]).
    pub(crate) fn finish(self, rate_hz: f64) -> Result<Psd, AnalysisError> {
        self.acc.finish(rate_hz)
    }
}

/// A compact residual spectrum for the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct PsdSummary {
    /// Band centres (mean frequency of the bins in each band), Hz, increasing.
    pub frequency_hz: Vec<f64>,
    /// Mean density over each band, nm^2/Hz. Bands are log-spaced over the interior bins,
    /// one bin wide at the low end where log spacing is finer than the bin spacing.
    pub density_nm2_per_hz: Vec<f64>,
    /// Spectral flatness of the interior bins: geometric over arithmetic mean of the density
    /// (1 for a flat spectrum; about `1 - phi^2` for an AR(1) by Kolmogorov's formula). The
    /// estimation noise lowers it by about `1/dof`: dof = 2 x segments for disjoint Hann
    /// segments, about 1.9 x segments at 50 % overlap. 0 if a bin is 0; NaN when there are no
    /// interior bins or all are 0.
    #[schema(nullable)]
    pub flatness: f64,
    /// Mean density of the lowest tenth of the interior bins over that of the highest tenth
    /// (tenths by bin count on the linear frequency axis, at least one bin each): about 1 for
    /// white residuals, large when low-frequency structure is left. NaN without interior bins.
    #[schema(nullable)]
    pub low_high_ratio: f64,
    /// Samples per Welch segment, L.
    pub segment_len: usize,
    /// Segments averaged.
    pub segments: usize,
    /// Overlap of consecutive segments.
    pub overlap: Overlap,
}

/// Summarises a PSD: band-averaged log-spaced decimation to at most `points` bands (at least
/// one), spectral flatness and low/high ratio, all over the interior bins `1..=(L-1)/2`.
pub fn summarize(psd: &Psd, points: usize) -> PsdSummary {
    let available = psd.frequency_hz.len().min(psd.density_nm2_per_hz.len());
    let last = ((psd.segment_len.max(1) - 1) / 2).min(available.saturating_sub(1));
    if last < 1 {
        return PsdSummary {
            frequency_hz: Vec::new(),
            density_nm2_per_hz: Vec::new(),
            flatness: f64::NAN,
            low_high_ratio: f64::NAN,
            segment_len: psd.segment_len,
            segments: psd.segments,
            overlap: psd.overlap,
        };
    }
    let freq = &psd.frequency_hz[1..=last];
    let dens = &psd.density_nm2_per_hz[1..=last];
    let m = dens.len();

    let mean = |d: &[f64]| d.iter().sum::<f64>() / d.len() as f64;
    let arithmetic = mean(dens);
    let flatness = if arithmetic > 0.0 {
        if dens.iter().all(|&d| d > 0.0) {
            (dens.iter().map(|d| d.ln()).sum::<f64>() / m as f64).exp() / arithmetic
        } else {
            0.0
        }
    } else {
        f64::NAN
    };
    let tenth = (m / 10).max(1);
    let low_high_ratio = mean(&dens[..tenth]) / mean(&dens[m - tenth..]);

    // Log-spaced bands over bin offsets [0, m) of the interior: each band's end is chosen
    // so that the remaining bands share the remaining log range equally, which turns the
    // width-one bands forced at the low end into extra resolution higher up.
    let bands = points.clamp(1, m);
    let mut frequency_hz = Vec::with_capacity(bands);
    let mut density_nm2_per_hz = Vec::with_capacity(bands);
    let mut start = 0usize;
    for left in (1..=bands).rev() {
        let ratio = ((m + 1) as f64 / (start + 1) as f64).powf(1.0 / left as f64);
        let target = ((start + 1) as f64 * ratio).round() as usize - 1;
        let end = target.clamp(start + 1, m + 1 - left);
        frequency_hz.push(mean(&freq[start..end]));
        density_nm2_per_hz.push(mean(&dens[start..end]));
        start = end;
    }
    PsdSummary {
        frequency_hz,
        density_nm2_per_hz,
        flatness,
        low_high_ratio,
        segment_len: psd.segment_len,
        segments: psd.segments,
        overlap: psd.overlap,
    }
}

/// Welch PSD of residuals summarised for the report ([`DEFAULT_SUMMARY_POINTS`] bands).
///
/// Errors: those of [`welch`], and [`AnalysisError::ZeroVariance`] when the spectrum is zero
/// everywhere (constant segments), where flatness is undefined.
pub fn residual_psd_summary(
    x: &[f64],
    rate_hz: f64,
    segment_len: usize,
    overlap: Overlap,
) -> Result<PsdSummary, AnalysisError> {
    summarize_residual_psd(welch_with_overlap(x, rate_hz, segment_len, overlap)?)
}

/// [`residual_psd_summary`] of an already computed PSD.
pub(crate) fn summarize_residual_psd(psd: Psd) -> Result<PsdSummary, AnalysisError> {
    if psd.density_nm2_per_hz.iter().all(|&d| d == 0.0) {
        return Err(AnalysisError::ZeroVariance);
    }
    Ok(summarize(&psd, DEFAULT_SUMMARY_POINTS))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streamed_segments_are_those_of_welch() {
        // Whatever the block sizes, the stream must see exactly welch's segments.
        let x: Vec<f64> = (0..50_003)
            .map(|t| ((t as f64) * 0.013).sin() + ((t * 7 % 31) as f64) * 0.1)
            .collect();
        for (&l, overlap) in [4usize, 255, 256, 4096]
            .iter()
            .flat_map(|l| [(l, Overlap::Half), (l, Overlap::None)])
        {
            let want = welch_with_overlap(&x, 1e3, l, overlap).unwrap();
            for &first in &[1usize, 100, 4096, 9999] {
                let mut s = WelchStream::new(l, overlap);
                let mut rest = &x[..];
                let mut size = first;
                while !rest.is_empty() {
                    let take = size.min(rest.len());
                    s.push(&rest[..take]).unwrap();
                    rest = &rest[take..];
                    size = size % 5000 + 333;
                }
                let got = s.finish(1e3).unwrap();
                assert_eq!(got.segments, want.segments, "l={l}");
                assert_eq!(got.density_nm2_per_hz, want.density_nm2_per_hz, "l={l}");
            }
        }
    }
}
