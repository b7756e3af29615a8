//! The phase of a trace in a compensated two-part form, the input of every Allan sum.
//!
//! For frequency data `y_0..y_{N-1}` (a tweezer position trace) the phase is the running sum
//! `P_k = sum_{j<k} (y_j - ref)`, `k = 0..=N` (in sample units; the caller divides by `m`);
//! for phase data `x_0..x_{N-1}` it is `P_k = x_k - ref`. Then the overlapping Allan sums
//! need `D_i(m) = P_{i+2m} - 2 P_{i+m} + P_i`, which for frequency data is `m` times the
//! difference of adjacent `m`-averages, `m (ybar_{i+m} - ybar_i)`.
//!
//! Why two parts: on 1e7 samples with a large offset and a slow drift, `|P|` is many orders
//! of magnitude above `D`, and a plain f64 prefix sum loses most of the digits of `D` to
//! cancellation. Here the data are first scaled by an exact power of two (so the range is
//! O(1)), `ref` (the mid-range) is removed with an exact two-sum, and the running sum is kept
//! in double-double. Each `P_k` is then stored as `hi_k + lo_k` where `hi_k` is rounded to a
//! power-of-two grid `q` chosen so that `4 max|P| < 2^52 q`: every sum or difference of up to
//! four `hi` values is then an exact f64 operation (all are integer multiples of `q` below
//! `2^53 q`), and `D` is `hi`-part (exact) plus `lo`-part (`|lo| <= q/2`, stored as f32, so
//! its error is ~`2^-24 q`). The absolute error of `D` is thus ~`N range 2^-74`, about
//! 5e-16 of the data range for N = 1e7, independent of offset and drift.
//!
//! Cost: two passes over the input (range, then the running sum), O(N); memory 12 bytes per
//! phase point (an f64 and an f32).

use crate::analysis::AnalysisError;

use super::DataKind;

/// Compensated phase `P_k = (hi_k + lo_k) / scale`, see the module doc.
#[derive(Debug, Clone)]
pub(crate) struct PhaseStore {
    /// Grid-rounded leading parts (exact multiples of a power of two).
    pub(crate) hi: Vec<f64>,
    /// Remainders, `|lo| <= grid/2`.
    pub(crate) lo: Vec<f32>,
    /// The exact power of two the data were multiplied by before summing.
    pub(crate) scale: f64,
}

impl PhaseStore {
    /// Builds the phase of `x` read as `kind`. `x` must have at least one sample; every
    /// sample must be finite.
    pub(crate) fn new(x: &[f64], kind: DataKind) -> Result<Self, AnalysisError> {
        let (lo_val, hi_val) = finite_range(x)?;
        let range = hi_val - lo_val;
        let scale = power_of_two_scale(range);
        // Mid-range in scaled units: |x * scale - reference| <= 1/2 (up to one rounding).
        let reference = 0.5 * (lo_val * scale + hi_val * scale);
        let n = x.len();
        let n_phase = match kind {
            DataKind::Frequency => n + 1,
            DataKind::Phase => n,
        };
        // Bound on |P|: N half-ranges for a running sum, one half-range for phase. The
        // factor 2 covers the rounding of `reference`.
        let p_bound = match kind {
            DataKind::Frequency => n as f64,
            DataKind::Phase => 1.0,
        };
        let grid = grid_for(p_bound);
        let inv_grid = 1.0 / grid;
        let mut hi = Vec::with_capacity(n_phase);
        let mut lo = Vec::with_capacity(n_phase);
        // Stores the double-double value `acc + err`: `hi` is its nearest grid point, `lo`
        // the rest. `acc - h` is exact (both are multiples of ulp(acc) and close).
        let mut push = |acc: f64, err: f64| {
            let h = round_to_integer((acc + err) * inv_grid) * grid;
            hi.push(h);
            lo.push(((acc - h) + err) as f32);
        };
        match kind {
            DataKind::Frequency => {
                // Running sum of (x_j * scale - reference) with the rounding errors collected
                // in `err` (Kahan-Babuska): the loop-carried chain is one add per sample.
                let (mut acc, mut err) = (0.0_f64, 0.0_f64);
                push(acc, err);
                for &v in x {
                    let (d_hi, d_lo) = two_sum(v * scale, -reference);
                    let (s, e) = two_sum(acc, d_hi);
                    acc = s;
                    err += e + d_lo;
                    push(acc, err);
                }
            }
            DataKind::Phase => {
                for &v in x {
                    let (d_hi, d_lo) = two_sum(v * scale, -reference);
                    push(d_hi, d_lo);
                }
            }
        }
        Ok(Self { hi, lo, scale })
    }

    /// Number of phase points.
    pub(crate) fn len(&self) -> usize {
        self.hi.len()
    }

    /// `P_b - P_a` in scaled units (exact `hi` difference plus `lo` difference).
    #[inline]
    pub(crate) fn diff(&self, a: usize, b: usize) -> f64 {
        (self.hi[b] - self.hi[a]) + (f64::from(self.lo[b]) - f64::from(self.lo[a]))
    }

    /// `P_k - P_0` in scaled units.
    #[inline]
    pub(crate) fn at(&self, k: usize) -> f64 {
        self.diff(0, k)
    }
}

/// Smallest and largest sample; an error names the first non-finite sample.
fn finite_range(x: &[f64]) -> Result<(f64, f64), AnalysisError> {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for &v in x {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !(lo.is_finite() && hi.is_finite()) {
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
    Ok((lo, hi))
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

/// The power-of-two grid for values bounded by `bound` (see the module doc).
fn grid_for(bound: f64) -> f64 {
    // 4 * (bound + 1) < 2^52 * grid, with one more factor 2 of margin.
    let need = 8.0 * (bound + 1.0) / 2.0_f64.powi(52);
    2.0_f64.powi(need.log2().ceil() as i32)
}

/// Knuth's two-sum: `a + b = s + e` exactly.
#[inline]
fn two_sum(a: f64, b: f64) -> (f64, f64) {
    let s = a + b;
    let bb = s - a;
    let e = (a - (s - bb)) + (b - bb);
    (s, e)
}

/// Round to the nearest integer (ties to even) for `|t| < 2^51`, without a libm call: adding
/// and removing 1.5 * 2^52 leaves no fractional bits.
#[inline]
fn round_to_integer(t: f64) -> f64 {
    const MAGIC: f64 = 6_755_399_441_055_744.0; // 1.5 * 2^52
    (t + MAGIC) - MAGIC
}
