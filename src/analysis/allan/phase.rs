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
//! Cost: two passes over the input (range and mean, [`Prepared`], then the running sum,
//! [`PhaseStore::build`], chunked so that all but one add per sample vectorises; the
//! carried double-double sees every sample in order, so the chunking changes no value), O(N).
//! [`PhaseStore::build_visiting`] hands the part built so far to a callback every few
//! thousand points, so that other passes (the near Allan sums, the lag-1 noise
//! identification) can run on the newest points and samples while they are in cache.
//! Memory: 12 bytes per phase point (an f64 and an f32; the page zeroing of a fresh 120 MB
//! store for 1e7 samples is a sizeable part of building it), on Linux advised onto
//! transparent huge pages, and both parts start on a 64-byte cache line so that the Allan
//! kernels' vector loads at multiples of 8 points never straddle two lines.

use crate::analysis::AnalysisError;

use super::DataKind;

/// Compensated phase: `hi_k + lo_k` is `P_k` of the samples scaled by `scale` (module doc).
#[derive(Debug, Clone)]
pub(crate) struct PhaseStore {
    /// Grid-rounded leading parts (exact multiples of a power of two).
    hi: Aligned<f64>,
    /// Remainders, `|lo| <= grid/2`.
    lo: Aligned<f32>,
    /// The exact power of two the data were multiplied by before summing.
    pub(crate) scale: f64,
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
        prefer_huge_pages(&mut buf);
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

/// What the first pass over the samples finds: everything the phase and the noise
/// identification need before the running sum is formed.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Prepared {
    /// The exact power of two the data are multiplied by.
    pub(crate) scale: f64,
    /// The scaled mid-range, subtracted before summing.
    reference: f64,
    /// The mean of the scaled samples (a centring offset for other sums over them).
    pub(crate) mean: f64,
    /// The power-of-two grid of the `hi` parts.
    grid: f64,
}

impl Prepared {
    /// Checks that every sample of `x` (at least one) is finite and fixes the scaling.
    pub(crate) fn new(x: &[f64], kind: DataKind) -> Result<Self, AnalysisError> {
        let (lo_val, hi_val, sum) = finite_range(x)?;
        let range = hi_val - lo_val;
        let scale = power_of_two_scale(range);
        // Mid-range in scaled units: |x * scale - reference| <= 1/2 (up to one rounding).
        let reference = 0.5 * (lo_val * scale + hi_val * scale);
        // Bound on |P|: N half-ranges for a running sum, one half-range for phase. The
        // factor 2 covers the rounding of `reference`.
        let p_bound = match kind {
            DataKind::Frequency => x.len() as f64,
            DataKind::Phase => 1.0,
        };
        Ok(Self {
            scale,
            reference,
            mean: sum * scale / x.len() as f64,
            grid: grid_for(p_bound),
        })
    }
}

impl PhaseStore {
    /// The second pass: the phase of `x` read as `kind`, with the scaling `prep` found for
    /// these samples. The buffers of `spare` (a store that is no longer needed) are reused
    /// when they are large enough: a fresh 120 MB store costs its page faults and the
    /// kernel's zeroing on top of the pass itself.
    pub(crate) fn build(
        x: &[f64],
        kind: DataKind,
        prep: &Prepared,
        spare: Option<PhaseStore>,
    ) -> Self {
        Self::build_visiting(x, kind, prep, spare, &mut |_, _| {})
    }

    /// [`PhaseStore::build`], calling `visit` with the parts built so far (the first `k`
    /// points of `hi` and `lo`) every [`VISIT_EVERY`] points and once at the end, so that
    /// work on the newest points can run while they are still in cache. The store is the
    /// same whatever `visit` does.
    pub(crate) fn build_visiting(
        x: &[f64],
        kind: DataKind,
        prep: &Prepared,
        spare: Option<PhaseStore>,
        visit: &mut dyn FnMut(&[f64], &[f32]),
    ) -> Self {
        let n_phase = match kind {
            DataKind::Frequency => x.len() + 1,
            DataKind::Phase => x.len(),
        };
        let (scale, reference, grid) = (prep.scale, prep.reference, prep.grid);
        let (spare_hi, spare_lo) = spare.map(|s| (s.hi, s.lo)).unzip();
        let mut hi_buf = Aligned::reuse_or_zeroed(spare_hi, n_phase);
        let mut lo_buf = Aligned::reuse_or_zeroed(spare_lo, n_phase);
        let (hi, lo) = (hi_buf.as_mut_slice(), lo_buf.as_mut_slice());
        let step = Step {
            scale,
            reference,
            grid,
        };
        match kind {
            DataKind::Frequency => {
                (hi[0], lo[0]) = (0.0, 0.0);
                running_sum(x, step, hi, lo, visit);
            }
            DataKind::Phase => offsets(x, step, hi, lo, visit),
        }
        Self {
            hi: hi_buf,
            lo: lo_buf,
            scale,
        }
    }

    /// Number of phase points.
    pub(crate) fn len(&self) -> usize {
        self.hi.len
    }

    /// The grid parts `hi_k`, starting on a cache line.
    #[inline]
    pub(crate) fn hi(&self) -> &[f64] {
        self.hi.as_slice()
    }

    /// The remainders `lo_k`, starting on a cache line.
    #[inline]
    pub(crate) fn lo(&self) -> &[f32] {
        self.lo.as_slice()
    }

    /// Hints the CPU to fetch phase points `start..start + len` (clipped to the store) into
    /// cache; no effect on any value.
    #[inline]
    pub(crate) fn prefetch(&self, start: usize, len: usize) {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
            let (hi, lo) = (self.hi(), self.lo());
            let end = (start + len).min(hi.len());
            // One hint per 64-byte line of each part (both start on a line).
            for i in (start..end).step_by(8) {
                // SAFETY: `i < hi.len()`, so the pointer is inside the buffer; a prefetch
                // reads nothing the program sees and cannot fault.
                unsafe { _mm_prefetch::<_MM_HINT_T0>(hi.as_ptr().add(i).cast()) };
            }
            for i in (start..end).step_by(16) {
                // SAFETY: as above, `i < lo.len() == hi.len()`.
                unsafe { _mm_prefetch::<_MM_HINT_T0>(lo.as_ptr().add(i).cast()) };
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = (start, len);
    }

    /// `P_b - P_a` in scaled units (exact `hi` difference plus `lo` difference).
    #[inline]
    pub(crate) fn diff(&self, a: usize, b: usize) -> f64 {
        let (hi, lo) = (self.hi(), self.lo());
        (hi[b] - hi[a]) + (f64::from(lo[b]) - f64::from(lo[a]))
    }
}

/// Asks the kernel to back a large, not yet touched buffer with transparent huge pages
/// (Linux `madvise(MADV_HUGEPAGE)`): a 1e7-sample store is 120 MB, and faulting it in 4 KiB
/// pages costs more than building it. Only advice: the contents are unchanged, failure is
/// harmless and ignored; elsewhere this is a no-op.
fn prefer_huge_pages<T>(buf: &mut [T]) {
    #[cfg(target_os = "linux")]
    {
        const HUGE: usize = 2 << 20;
        const MADV_HUGEPAGE: i32 = 14;
        unsafe extern "C" {
            fn madvise(addr: *mut std::ffi::c_void, len: usize, advice: i32) -> i32;
        }
        let start = buf.as_mut_ptr() as usize;
        let end = start + std::mem::size_of_val(buf);
        let aligned = start.next_multiple_of(HUGE);
        if end > aligned + HUGE {
            let len = (end - aligned) / HUGE * HUGE;
            // SAFETY: [aligned, aligned + len) lies inside `buf`, memory this process owns
            // for the duration of the call; MADV_HUGEPAGE only changes how the kernel backs
            // the pages, never their contents or validity, so no Rust invariant is affected.
            let _ = unsafe { madvise(aligned as *mut std::ffi::c_void, len, MADV_HUGEPAGE) };
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = buf;
}

/// Samples per chunk of the running sum (its buffers stay in L1).
const CHUNK: usize = 1024;

/// Phase points between two calls of a build's visitor: four chunks, a few tens of KiB.
const VISIT_EVERY: usize = 4 * CHUNK;

/// The scaling of the samples onto the store's grid (from [`Prepared`]).
#[derive(Debug, Clone, Copy)]
struct Step {
    scale: f64,
    reference: f64,
    grid: f64,
}

/// `hi[1..] + lo[1..]` = the running sum of `x_j * scale - reference` (Kahan-Babuska: the
/// rounding errors are collected in a second accumulator); `hi[0]`, `lo[0]` are left as they
/// are. Done in chunks so the elementwise work (the exact input differences, the split onto
/// the grid) vectorises and only one add per sample stays on the loop-carried chain. The
/// chunks only group elementwise work: the carried `(acc, err)` sees every sample in order,
/// so neither the chunk length nor the visits change a value.
fn running_sum(
    x: &[f64],
    step: Step,
    hi: &mut [f64],
    lo: &mut [f32],
    visit: &mut dyn FnMut(&[f64], &[f32]),
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX2 and FMA (checked just above), the only
            // requirement of a `target_feature` function; its body is safe code.
            return unsafe { running_sum_avx2(x, step, hi, lo, visit) };
        }
    }
    running_sum_body(x, step, hi, lo, visit);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn running_sum_avx2(
    x: &[f64],
    step: Step,
    hi: &mut [f64],
    lo: &mut [f32],
    visit: &mut dyn FnMut(&[f64], &[f32]),
) {
    running_sum_body(x, step, hi, lo, visit);
}

#[inline(always)]
fn running_sum_body(
    x: &[f64],
    step: Step,
    hi: &mut [f64],
    lo: &mut [f32],
    visit: &mut dyn FnMut(&[f64], &[f32]),
) {
    let Step {
        scale,
        reference,
        grid,
    } = step;
    let mut d_hi = [0.0_f64; CHUNK];
    let mut d_lo = [0.0_f64; CHUNK];
    let mut err_buf = [0.0_f64; CHUNK];
    let (mut acc, mut err) = (0.0_f64, 0.0_f64);
    // Phase point `k + 1` is the sum of samples `0..=k`.
    for (c, xs) in x.chunks(CHUNK).enumerate() {
        let n = xs.len();
        let first = 1 + c * CHUNK;
        let (hs, ls) = (&mut hi[first..first + n], &mut lo[first..first + n]);
        for ((v, a), b) in xs.iter().zip(&mut d_hi[..n]).zip(&mut d_lo[..n]) {
            (*a, *b) = two_sum(v * scale, -reference);
        }
        // The serial part: acc += d_hi exactly as (acc, e), err += e + d_lo.
        for (((&a, &b), h), e_out) in d_hi[..n]
            .iter()
            .zip(&d_lo[..n])
            .zip(hs.iter_mut())
            .zip(&mut err_buf[..n])
        {
            let (s, e) = two_sum(acc, a);
            acc = s;
            err += e + b;
            *h = acc;
            *e_out = err;
        }
        split_onto_grid(hs, &err_buf[..n], ls, grid);
        let built = first + n;
        if built % VISIT_EVERY == 1 || built == hi.len() {
            visit(&hi[..built], &lo[..built]);
        }
    }
    if x.is_empty() {
        visit(&hi[..1], &lo[..1]);
    }
}

/// Phase data: `hi + lo` = `x * scale - reference`, exactly.
fn offsets(
    x: &[f64],
    step: Step,
    hi: &mut [f64],
    lo: &mut [f32],
    visit: &mut dyn FnMut(&[f64], &[f32]),
) {
    let Step {
        scale,
        reference,
        grid,
    } = step;
    let mut err_buf = [0.0_f64; CHUNK];
    for (c, xs) in x.chunks(CHUNK).enumerate() {
        let n = xs.len();
        let first = c * CHUNK;
        let (hs, ls) = (&mut hi[first..first + n], &mut lo[first..first + n]);
        for ((v, h), e) in xs.iter().zip(hs.iter_mut()).zip(&mut err_buf[..n]) {
            (*h, *e) = two_sum(v * scale, -reference);
        }
        split_onto_grid(hs, &err_buf[..n], ls, grid);
        let built = first + n;
        if built.is_multiple_of(VISIT_EVERY) || built == hi.len() {
            visit(&hi[..built], &lo[..built]);
        }
    }
}

/// Replaces each double-double `hs[k] + errs[k]` by its nearest grid point in `hs` and the
/// rest in `ls`. `acc - h` is exact (both are multiples of ulp(acc) and close).
#[inline(always)]
fn split_onto_grid(hs: &mut [f64], errs: &[f64], ls: &mut [f32], grid: f64) {
    let inv_grid = 1.0 / grid;
    for ((h, &err), l) in hs.iter_mut().zip(errs).zip(ls.iter_mut()) {
        let acc = *h;
        let g = round_to_integer((acc + err) * inv_grid) * grid;
        *h = g;
        *l = ((acc - g) + err) as f32;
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
