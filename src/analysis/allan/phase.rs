//! The phase of a trace as exact integers, the input of every Allan sum.
//!
//! For frequency data `y_0..y_{N-1}` (a tweezer position trace) the phase is the running sum
//! `P_k = sum_{j<k} q_j`, `k = 0..=N`, of the quantised samples `q_j` (in sample units; the
//! caller divides by `m`); for phase data `x_0..x_{N-1}` it is `P_k = q_k`. The overlapping
//! Allan sums then need `D_i(m) = P_{i+2m} - 2 P_{i+m} + P_i`, which for frequency data is
//! `m` times the difference of adjacent `m`-averages, `m (ybar_{i+m} - ybar_i)`.
//!
//! Quantisation: the samples are scaled by an exact power of two `s` (so their range is in
//! [1/2, 1)), the scaled mid-range `r` is removed and the result is rounded to a multiple of
//! `2^-F`: `q_j = round((y_j s - r) 2^F)`, `|q_j| <= 2^(F-1)`. For frequency data `F` is the
//! largest exponent (at most [`MAX_FRACTION_BITS`] = 52) for which `Np 2^(F-1) < 2^63`, `Np`
//! the number of phase points, so that every `D_i` and every phase difference the noise
//! identification takes is an exact `i64` (the running sum itself may wrap; differences of
//! wrapped values are still exact). `F = 40` for 1e7 samples: the quantum is 2^-40 of the
//! scaled unit, at most 2^-39 (1.8e-12) of the data's range. Phase data are not summed
//! (`|D_i| <= 4 max |q|`), so they keep `F = 52`: a quantum of 2^-52 of the scaled unit, the
//! resolution of the f64 samples themselves, which matters for clock data whose phase is a
//! steep ramp with tiny second differences. From there on there is no rounding at all
//! until `D_i` is converted to f64 (relative 2^-53) and squared into the sums.
//!
//! What the quantisation costs for frequency data: each sample moves by at most half a
//! quantum, 9e-13 of the range for 1e7 samples (a 24-bit converter resolves 6e-8 of its
//! range). The errors are those of rounding, independent of the signal, so the relative
//! error of an Allan variance is about `2^-F / (sqrt(6) sigma_s)` divided by the square root
//! of the number of independent terms, `sigma_s` the noise in scaled units: ~1e-14 at one
//! sample's tau for 1e7 samples whose noise is a hundredth of their range, up to ~1e-11 at
//! the longest taus, where only a few independent terms remain. A plain f64 running sum
//! instead loses most digits of `D` to cancellation against `|P|` (on 1e7 samples with a
//! large offset and a slow drift it is off by ~5e-9; `tests/engine/allan_precision.rs` shows both).
//!
//! Contract: [`Prepared::new`] rejects a non-finite sample; the store is the same however it
//! is built (integer sums are exact, so the chunking of the running sum changes no value).
//! Cost: two passes over the input (range and mean, [`Prepared`], then the running sum,
//! [`PhaseStore::build`]), O(N) time; [`PhaseStore::build_visiting`] hands the part built
//! so far to a callback at fixed intervals, so that other passes can run on the newest
//! points. Memory: 8 bytes per phase point (on Linux advised onto transparent huge pages).

use crate::analysis::AnalysisError;

use super::DataKind;

/// The phase `P_k` of the quantised samples as exact integers (module doc).
#[derive(Debug, Clone)]
pub(crate) struct PhaseStore {
    points: Aligned<i64>,
    /// The exact power of two `s` the data were multiplied by before rounding.
    scale: f64,
    /// `2^F`, the integers per scaled unit.
    to_integer: f64,
}

/// A zero-initialised buffer whose first element sits on a 64-byte boundary (a cache line),
/// so that the Allan kernels' vector loads at offsets that are multiples of 8 points never
/// straddle two lines (a large `Vec` from the allocator starts 16 bytes past a page).
#[derive(Debug, Clone)]
struct Aligned<T> {
    buf: Vec<T>,
    start: usize,
    len: usize,
}

impl<T: Copy + Default> Aligned<T> {
    fn zeroed(len: usize) -> Self {
        const LINE: usize = 64;
        let size = std::mem::size_of::<T>();
        let mut buf = vec![T::default(); len + LINE / size];
        super::kernels::prefer_huge_pages(&mut buf);
        // The allocation is aligned to `T`, so the distance to the next line is a whole
        // number of elements.
        let start = (buf.as_ptr() as usize).next_multiple_of(LINE) - buf.as_ptr() as usize;
        Self {
            buf,
            start: start / size,
            len,
        }
    }

    /// A buffer of `len` elements in `spare`'s allocation when that is large enough (its
    /// contents are stale: the caller overwrites every element), else a fresh zeroed one.
    fn reuse_or_zeroed(spare: Option<Self>, len: usize) -> Self {
        match spare {
            Some(mut b) if b.buf.len() - b.start >= len => {
                b.len = len;
                b
            }
            _ => Self::zeroed(len),
        }
    }

    fn as_slice(&self) -> &[T] {
        &self.buf[self.start..self.start + self.len]
    }

    fn as_mut_slice(&mut self) -> &mut [T] {
        &mut self.buf[self.start..self.start + self.len]
    }
}

/// Largest number of fractional bits of the quantised samples: `2^F` times a scaled sample
/// (`|v| <= 1/2`) must stay within `2^51` for the rounding in [`round_to_i64`].
pub(crate) const MAX_FRACTION_BITS: i32 = 52;

/// What the first pass over the samples finds: everything the phase and the noise
/// identification need before the running sum is formed.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Prepared {
    /// The exact power of two the data are multiplied by.
    pub(crate) scale: f64,
    /// The scaled mid-range, subtracted before rounding.
    reference: f64,
    /// The mean of the scaled samples (a centring offset for other sums over them).
    pub(crate) mean: f64,
    /// `F`, the fractional bits kept of each scaled sample.
    bits: i32,
}

impl Prepared {
    /// Checks that every sample of `x` (at least one) is finite and fixes the scaling.
    pub(crate) fn new(x: &[f64], kind: DataKind) -> Result<Self, AnalysisError> {
        let (lo_val, hi_val, sum) = finite_range(x)?;
        let range = hi_val - lo_val;
        let scale = power_of_two_scale(range);
        // Mid-range in scaled units: |x * scale - reference| <= 1/2 (up to one rounding).
        let reference = 0.5 * (lo_val * scale + hi_val * scale);
        let bits = match kind {
            DataKind::Frequency => fraction_bits(kind.phase_points(x.len())),
            // No running sum: `|D| <= 4 * 2^(F-1)` and every phase difference fit an i64
            // for any length.
            DataKind::Phase => MAX_FRACTION_BITS,
        };
        Ok(Self {
            scale,
            reference,
            mean: sum * scale / x.len() as f64,
            bits,
        })
    }
}

/// The largest `F <= MAX_FRACTION_BITS` with `n_phase 2^(F-1) < 2^63`: any difference of
/// two phase points, and any `D_i`, is then at most `n_phase` samples of magnitude
/// `<= 2^(F-1)` and fits an `i64` (module doc).
fn fraction_bits(n_phase: usize) -> i32 {
    let n = (n_phase as u128).max(1);
    let mut bits = MAX_FRACTION_BITS;
    while bits > 1 && n << (bits - 1) >= 1u128 << 63 {
        bits -= 1;
    }
    bits
}

impl PhaseStore {
    /// The second pass: the phase of `x` read as `kind`, with the scaling `prep` found for
    /// these samples. The buffer of `spare` (a store that is no longer needed) is reused
    /// when it is large enough: a fresh 80 MB store costs its page faults and the kernel's
    /// zeroing on top of the pass itself.
    pub(crate) fn build(
        x: &[f64],
        kind: DataKind,
        prep: &Prepared,
        spare: Option<PhaseStore>,
    ) -> Self {
        Self::build_visiting(x, kind, prep, spare, &mut |_| {})
    }

    /// [`PhaseStore::build`], calling `visit` with the points built so far (the first `k`)
    /// every [`VISIT_EVERY`] points and once at the end, so that work on the newest points
    /// can run while they are still in cache. The store is the same whatever `visit` does.
    pub(crate) fn build_visiting(
        x: &[f64],
        kind: DataKind,
        prep: &Prepared,
        spare: Option<PhaseStore>,
        visit: &mut dyn FnMut(&[i64]),
    ) -> Self {
        let n_phase = kind.phase_points(x.len());
        let mut buf = Aligned::reuse_or_zeroed(spare.map(|s| s.points), n_phase);
        let points = buf.as_mut_slice();
        let step = Step {
            scale: prep.scale,
            reference: prep.reference,
            to_integer: 2.0_f64.powi(prep.bits),
        };
        match kind {
            DataKind::Frequency => {
                points[0] = 0;
                running_sum(x, step, points, visit);
            }
            DataKind::Phase => offsets(x, step, points, visit),
        }
        Self {
            points: buf,
            scale: prep.scale,
            to_integer: step.to_integer,
        }
    }

    /// `v` (a value of the phase's integer units, such as a square root of an Allan sum)
    /// in the samples' units: divided by `2^F`, then by the scale, so that neither a huge
    /// nor a tiny scale leaves the f64 range on the way.
    pub(crate) fn to_sample_units(&self, v: f64) -> f64 {
        v / self.to_integer / self.scale
    }

    /// A bound on `|P_{i+k} - P_i|` for every `i`: `k 2^(F-1)` for frequency data (a sum of
    /// `k` quantised samples, each at most `2^(F-1)`), `2^F` for phase data.
    pub(crate) fn span_bound(&self, kind: DataKind, k: usize) -> u128 {
        let half = self.to_integer as u128 / 2;
        match kind {
            DataKind::Frequency => k as u128 * half,
            DataKind::Phase => 2 * half,
        }
    }

    /// Number of phase points.
    pub(crate) fn len(&self) -> usize {
        self.points.len
    }

    /// The phase points, starting on a cache line.
    #[inline]
    pub(crate) fn points(&self) -> &[i64] {
        self.points.as_slice()
    }

    /// `P_b - P_a`, exact (module doc), as f64.
    #[inline]
    pub(crate) fn diff(&self, a: usize, b: usize) -> f64 {
        let p = self.points();
        p[b].wrapping_sub(p[a]) as f64
    }
}

/// Samples per chunk of the running sum (its buffer stays in L1).
const CHUNK: usize = 1024;

/// Phase points between two calls of a build's visitor: four chunks, 32 KiB.
const VISIT_EVERY: usize = 4 * CHUNK;

/// The scaling of the samples onto the integers (from [`Prepared`]).
#[derive(Debug, Clone, Copy)]
struct Step {
    scale: f64,
    reference: f64,
    /// `2^F`.
    to_integer: f64,
}

impl Step {
    /// `round((v * scale - reference) 2^F)`: both products are exact (powers of two), the
    /// difference is within half an ulp of exact and below `2^51` in magnitude.
    #[inline(always)]
    fn quantise(self, v: f64) -> i64 {
        round_to_i64((v * self.scale - self.reference) * self.to_integer)
    }
}

/// `points[1..]` = the running sum of the quantised `x`; `points[0]` is left as it is. In
/// chunks, so that the quantisation vectorises and only the integer add per sample is on
/// the loop-carried chain; integer addition is exact, so no value depends on the chunking.
fn running_sum(x: &[f64], step: Step, points: &mut [i64], visit: &mut dyn FnMut(&[i64])) {
    let mut q = [0_i64; CHUNK];
    let mut acc = 0_i64;
    // Phase point `k + 1` is the sum of samples `0..=k`.
    for (c, xs) in x.chunks(CHUNK).enumerate() {
        let n = xs.len();
        for (v, out) in xs.iter().zip(&mut q[..n]) {
            *out = step.quantise(*v);
        }
        let first = 1 + c * CHUNK;
        for (&d, p) in q[..n].iter().zip(&mut points[first..first + n]) {
            // Wraps only where the module doc allows it: differences stay exact.
            acc = acc.wrapping_add(d);
            *p = acc;
        }
        let built = first + n;
        if built % VISIT_EVERY == 1 || built == points.len() {
            visit(&points[..built]);
        }
    }
    if x.is_empty() {
        visit(&points[..1]);
    }
}

/// Phase data: `points` = the quantised `x`.
fn offsets(x: &[f64], step: Step, points: &mut [i64], visit: &mut dyn FnMut(&[i64])) {
    for (c, xs) in x.chunks(CHUNK).enumerate() {
        let first = c * CHUNK;
        let n = xs.len();
        for (v, p) in xs.iter().zip(&mut points[first..first + n]) {
            *p = step.quantise(*v);
        }
        let built = first + n;
        if built.is_multiple_of(VISIT_EVERY) || built == points.len() {
            visit(&points[..built]);
        }
    }
}

/// Smallest and largest sample and the sum of all; an error names the first non-finite
/// sample.
fn finite_range(x: &[f64]) -> Result<(f64, f64, f64), AnalysisError> {
    // Four lanes of plain comparisons (f64::min/max's NaN rules block vectorisation);
    // `0 * v` is 0 for finite `v` and NaN otherwise, so a NaN `bad` flags any NaN or inf.
    let mut lo = [f64::INFINITY; 4];
    let mut hi = [f64::NEG_INFINITY; 4];
    let mut bad = [0.0_f64; 4];
    let mut sum = [0.0_f64; 4];
    let chunks = x.chunks_exact(4);
    let tail = chunks.remainder();
    for c in chunks {
        for j in 0..4 {
            lo[j] = if c[j] < lo[j] { c[j] } else { lo[j] };
            hi[j] = if c[j] > hi[j] { c[j] } else { hi[j] };
            bad[j] += 0.0 * c[j];
            sum[j] += c[j];
        }
    }
    let mut sum = sum.iter().sum::<f64>();
    let mut lo = lo
        .iter()
        .fold(f64::INFINITY, |a, &b| if b < a { b } else { a });
    let mut hi = hi
        .iter()
        .fold(f64::NEG_INFINITY, |a, &b| if b > a { b } else { a });
    let mut all_finite = bad.iter().all(|b| *b == 0.0);
    for &v in tail {
        lo = if v < lo { v } else { lo };
        hi = if v > hi { v } else { hi };
        all_finite &= v.is_finite();
        sum += v;
    }
    if !all_finite {
        let (index, value) = x
            .iter()
            .enumerate()
            .find(|(_, v)| !v.is_finite())
            .map_or((0, f64::NAN), |(i, v)| (i, *v));
        return Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: format!("sample {index} is {value}; every sample must be finite"),
        });
    }
    Ok((lo, hi, sum))
}

/// A power of two `s` with `range * s` in [0.5, 1) (1 for a constant trace); exact scaling.
fn power_of_two_scale(range: f64) -> f64 {
    if range == 0.0 || !range.is_finite() {
        return 1.0;
    }
    // Clamp the exponent so that neither the scale nor the scaled data leave the normal range.
    let e = range.log2().floor().clamp(-1000.0, 1000.0) as i32 + 1;
    2.0_f64.powi(-e)
}

/// `t` rounded to the nearest integer (ties to even) for `|t| <= 2^51`, without a libm
/// call: adding 1.5 * 2^52 leaves no fractional bits, and the sum's bit pattern minus that
/// of 1.5 * 2^52 is the integer (the sum lies in [2^52, 2^53], where the pattern is
/// linear in the value; 2^53 itself continues the line).
#[inline(always)]
fn round_to_i64(t: f64) -> i64 {
    const MAGIC: f64 = 6_755_399_441_055_744.0; // 1.5 * 2^52
    ((t + MAGIC).to_bits() as i64).wrapping_sub(MAGIC.to_bits() as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_is_to_the_nearest_integer_ties_to_even() {
        for (t, want) in [
            (0.0, 0),
            (0.4, 0),
            (0.5, 0),
            (1.5, 2),
            (2.5, 2),
            (-0.5, 0),
            (-1.5, -2),
            (-2.6, -3),
            (1e15 + 0.75, 1_000_000_000_000_001),
            (-(2.0_f64.powi(50)), -(1_i64 << 50)),
            (2.0_f64.powi(51), 1_i64 << 51),
            (-(2.0_f64.powi(51)), -(1_i64 << 51)),
            (2.0_f64.powi(51) - 1.5, (1_i64 << 51) - 2),
        ] {
            assert_eq!(round_to_i64(t), want, "{t}");
        }
    }

    #[test]
    fn fraction_bits_keep_every_difference_inside_i64() {
        assert_eq!(fraction_bits(10_000_001), 40);
        assert_eq!(fraction_bits(2), MAX_FRACTION_BITS);
        for n in [1usize << 20, (1 << 24) + 1, 1 << 40] {
            let f = fraction_bits(n);
            assert!((n as u128) << (f - 1) < 1u128 << 63);
            assert!(
                (n as u128) << f >= 1u128 << 63,
                "{n}: {f} is not the largest"
            );
        }
    }

    #[test]
    fn a_running_sum_of_quantised_samples_is_exact() {
        // Integers from -500 to 500: the mid-range is 0 and every scaled sample lies on the
        // quantum grid, so the phase must be the samples' exact running sum.
        let x: Vec<f64> = (0..5000)
            .map(|k| ((k * 7919) % 1001) as f64 - 500.0)
            .collect();
        let prep = Prepared::new(&x, DataKind::Frequency).unwrap();
        let store = PhaseStore::build(&x, DataKind::Frequency, &prep, None);
        let mut exact = 0.0;
        for (k, v) in x.iter().enumerate() {
            exact += v;
            let point = store.to_sample_units(store.points()[k + 1] as f64);
            assert_eq!(point, exact, "point {}", k + 1);
        }
    }
}
