//! Running overlapping Allan deviation of a live position stream, with bounded memory.
//!
//! Reference: the overlapping Allan variance of "frequency" data (D. W. Allan, Proc. IEEE 54,
//! 1966; IEEE Std 1139-2008; W. J. Riley, NIST SP 1065, 2008, eq. 11), read for a position
//! trace as the Allan variance of tau-averaged positions. With the prefix sums `z_0 = 0,
//! z_j = x_0 + .. + x_{j-1}` of N samples and averaging factor m (tau = m / rate):
//! ```text
//! sigma^2(m) = 1 / (2 m^2 (N - 2m + 1)) * sum_{j = 2m}^{N} (z_j - 2 z_{j-m} + z_{j-2m})^2
//! ```
//! with `N - 2m + 1` terms (the `#` column of Stable32's tables). A factor is reported once
//! `m <= N / 4`, Stable32's limit, which the batch `analysis::allan` uses too. Each new
//! sample adds one prefix sum and one term per averaging factor, so the sums are kept
//! running: the same estimator as the batch `analysis::allan`, term for term.
//!
//! Contract: [`RunningAllan::push`] accepts finite samples in frames of any length; the
//! deviations do not depend on how the stream is cut into frames, and
//! [`RunningAllan::push_pair`] gives bit for bit what two `push`es give.
//!
//! Precision over hours: the first sample is subtracted from every sample, so the prefix
//! sums grow with the residual level, not with the absolute position; each prefix sum is
//! kept as an unevaluated pair `hi + lo`, `lo` collecting the exact rounding error of every
//! addition (Knuth's two-sum), so `hi + lo` is the exact prefix sum up to the rounding of
//! `lo` itself. A term is formed as `(hi_j - hi_{j-m}) - (hi_{j-m} - hi_{j-2m})` plus the same
//! combination of the `lo`s: nearby `hi`s subtract exactly (Sterbenz), so the term keeps full
//! relative precision however large the sums have grown. The squared terms of one block of
//! samples are summed in eight lanes and the block's total is added to the factor's
//! Neumaier-compensated accumulator, so the error does not grow with the number of blocks.
//!
//! Cost: O(K) time per sample for K averaging factors, no allocation after construction;
//! memory one ring of the last `2 m_max + CHUNK` prefix pairs (16 bytes each), shared by all
//! factors, plus one accumulator per factor, independent of the length of the stream.

use serde::{Deserialize, Serialize};

use super::StreamError;

/// The ring's slack beyond `2 m_max` (at least one block).
pub const CHUNK: usize = 4096;

/// Samples folded per pass over the averaging factors: a block's prefix sums are appended,
/// then every factor adds the block's terms, so the newest prefix sums are read while they
/// are still close.
const BLOCK: usize = 512;

/// Default largest averaging factor: 2^17 (1.31 s at 100 kHz, the first octave past the
/// paper's tau = 1 s).
pub const DEFAULT_MAX_M: usize = 1 << 17;

/// Largest averaging factor a stream may ask for: 2^20 (ring of 33.6 MB per series).
pub const MAX_M_LIMIT: usize = 1 << 20;

/// One averaging factor's running value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunningAllanPoint {
    /// Averaging factor m (samples per average).
    pub m: usize,
    /// Averaging time m / rate, s.
    pub tau_s: f64,
    /// Overlapping Allan deviation in the samples' unit (nm).
    pub deviation_nm: f64,
    /// Number of terms `N - 2m + 1` in the average.
    pub terms: u64,
}

/// A Neumaier (improved Kahan-Babuska) accumulator.
#[derive(Debug, Clone, Copy, Default)]
struct Compensated {
    sum: f64,
    comp: f64,
}

impl Compensated {
    fn add(&mut self, v: f64) {
        let t = self.sum + v;
        if self.sum.abs() >= v.abs() {
            self.comp += (self.sum - t) + v;
        } else {
            self.comp += (v - t) + self.sum;
        }
        self.sum = t;
    }

    fn value(&self) -> f64 {
        self.sum + self.comp
    }
}

/// The running overlapping Allan deviation of one series at a fixed set of averaging factors.
#[derive(Debug, Clone)]
pub struct RunningAllan {
    /// Samples per second, to turn m into tau.
    rate_hz: f64,
    /// The averaging factors, ascending.
    ms: Vec<usize>,
    /// Per averaging factor, the compensated sum of squared terms.
    sums: Vec<Compensated>,
    /// Ring of prefix sums (high parts): `z_j` at `j % cap`.
    ring_hi: Vec<f64>,
    /// Ring of prefix sums (low parts, the accumulated rounding errors).
    ring_lo: Vec<f64>,
    /// Current prefix sum `z_n`, as `hi + lo`.
    hi: f64,
    lo: f64,
    /// Samples pushed so far (N).
    n: u64,
    /// The first sample, subtracted from all samples (see the module doc).
    offset: f64,
}

impl RunningAllan {
    /// Octave averaging factors `1, 2, 4, .., max_m` (`max_m` a power of two in
    /// `1..=MAX_M_LIMIT`).
    pub fn octave(rate_hz: f64, max_m: usize) -> Result<RunningAllan, StreamError> {
        if !max_m.is_power_of_two() || max_m > MAX_M_LIMIT {
            return Err(StreamError::invalid(
                "allan_max_m",
                format!("must be a power of two between 1 and {MAX_M_LIMIT}, got {max_m}"),
            ));
        }
        let ms: Vec<usize> = (0..=max_m.trailing_zeros()).map(|k| 1usize << k).collect();
        RunningAllan::with_factors(rate_hz, &ms)
    }

    /// Bytes the ring of a curve up to factor `max_m` holds (what a stream reserves from the
    /// server's memory budget before it allocates one).
    pub fn ring_bytes(max_m: usize) -> usize {
        (2 * max_m + CHUNK).saturating_mul(2 * std::mem::size_of::<f64>())
    }

    /// Arbitrary averaging factors (each in `1..=MAX_M_LIMIT`; sorted and deduplicated).
    pub fn with_factors(rate_hz: f64, factors: &[usize]) -> Result<RunningAllan, StreamError> {
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(StreamError::invalid(
                "rate_hz",
                format!("must be finite and > 0, got {rate_hz}"),
            ));
        }
        let mut ms = factors.to_vec();
        ms.sort_unstable();
        ms.dedup();
        let max_m = match (ms.first(), ms.last()) {
            (Some(&lo), Some(&hi)) if lo >= 1 && hi <= MAX_M_LIMIT => hi,
            _ => {
                return Err(StreamError::invalid(
                    "allan factors",
                    format!("need at least one factor, each in 1..={MAX_M_LIMIT}"),
                ));
            }
        };
        let cap = 2 * max_m + CHUNK;
        Ok(RunningAllan {
            rate_hz,
            sums: vec![Compensated::default(); ms.len()],
            ms,
            ring_hi: vec![0.0; cap],
            ring_lo: vec![0.0; cap],
            hi: 0.0,
            lo: 0.0,
            n: 0,
            offset: 0.0,
        })
    }

    /// Number of samples seen.
    pub fn samples(&self) -> u64 {
        self.n
    }

    /// The averaging factors, ascending.
    pub fn factors(&self) -> &[usize] {
        &self.ms
    }

    /// Heap memory held, bytes (the ring dominates: `16 (2 m_max + 4096)`).
    pub fn memory_bytes(&self) -> usize {
        (self.ring_hi.capacity() + self.ring_lo.capacity()) * 8
            + self.sums.capacity() * std::mem::size_of::<Compensated>()
            + self.ms.capacity() * std::mem::size_of::<usize>()
    }

    /// Adds samples (finite values expected; the caller validates them).
    pub fn push(&mut self, x: &[f64]) {
        for chunk in x.chunks(BLOCK) {
            self.push_chunk(chunk);
        }
    }

    /// The current deviations at the factors with `m <= N / 4`, the limit at which the
    /// batch `analysis::allan` (and Stable32) stop, so both list the same taus.
    pub fn points(&self) -> Vec<RunningAllanPoint> {
        let n = self.n;
        self.ms
            .iter()
            .zip(&self.sums)
            .filter(|&(&m, _)| 4 * m as u64 <= n)
            .map(|(&m, s)| {
                let terms = n - 2 * m as u64 + 1;
                let mf = m as f64;
                let var = s.value().max(0.0) / (2.0 * mf * mf * terms as f64);
                RunningAllanPoint {
                    m,
                    tau_s: mf / self.rate_hz,
                    deviation_nm: var.sqrt(),
                    terms,
                }
            })
            .collect()
    }

    /// Adds one frame to each of two series: `a`'s samples `xa` and `b`'s `xb` (the
    /// corrector's input and output). When both have the same factors, count and frame length,
    /// their two prefix-sum recursions, each a chain of dependent additions, run interleaved in
    /// one loop; otherwise this is two `push`es. Either way the results are bit for bit those
    /// of `a.push(xa); b.push(xb)`.
    pub fn push_pair(a: &mut RunningAllan, xa: &[f64], b: &mut RunningAllan, xb: &[f64]) {
        let aligned = a.n == b.n
            && a.ms == b.ms
            && a.ring_hi.len() == b.ring_hi.len()
            && xa.len() == xb.len();
        if !aligned {
            a.push(xa);
            b.push(xb);
            return;
        }
        for (ca, cb) in xa.chunks(BLOCK).zip(xb.chunks(BLOCK)) {
            if a.n == 0 {
                a.offset = ca[0];
                b.offset = cb[0];
            }
            let (first, last) = (a.n + 1, a.n + ca.len() as u64);
            let cap = a.ring_hi.len();
            let start = (first % cap as u64) as usize;
            let split = (cap - start).min(ca.len());
            let (mut sa, mut sb) = (a.state(), b.state());
            for (ring_start, from, to) in [(start, 0, split), (0, split, ca.len())] {
                let r = ring_start..ring_start + (to - from);
                let ha = &mut a.ring_hi[r.clone()];
                let la = &mut a.ring_lo[r.clone()];
                let hb = &mut b.ring_hi[r.clone()];
                let lb = &mut b.ring_lo[r];
                let xs = ca[from..to].iter().zip(&cb[from..to]);
                let ring_a = ha.iter_mut().zip(la.iter_mut());
                let ring_b = hb.iter_mut().zip(lb.iter_mut());
                for (((&va, &vb), (ah, al)), (bh, bl)) in xs.zip(ring_a).zip(ring_b) {
                    sa.add(va);
                    sb.add(vb);
                    *ah = sa.hi;
                    *al = sa.lo;
                    *bh = sb.hi;
                    *bl = sb.lo;
                }
            }
            (a.hi, a.lo) = (sa.hi, sa.lo);
            (b.hi, b.lo) = (sb.hi, sb.lo);
            a.fold_terms(first, last);
            b.fold_terms(first, last);
        }
    }

    fn state(&self) -> PrefixState {
        PrefixState {
            hi: self.hi,
            lo: self.lo,
            offset: self.offset,
        }
    }

    fn push_chunk(&mut self, x: &[f64]) {
        let len = x.len();
        if len == 0 {
            return;
        }
        if self.n == 0 {
            self.offset = x[0];
        }
        let cap = self.ring_hi.len();
        let first = self.n + 1; // prefix index of the first new sum
        let last = self.n + len as u64; // prefix index of the last new sum
        // Append z_{first} .. z_{last}; at most one wrap of the ring.
        let start = (first % cap as u64) as usize;
        let split = (cap - start).min(len);
        let mut st = self.state();
        for (ring_start, xs) in [(start, &x[..split]), (0, &x[split..])] {
            let hs = &mut self.ring_hi[ring_start..ring_start + xs.len()];
            let ls = &mut self.ring_lo[ring_start..ring_start + xs.len()];
            for ((&v, h), l) in xs.iter().zip(hs).zip(ls) {
                st.add(v);
                *h = st.hi;
                *l = st.lo;
            }
        }
        self.hi = st.hi;
        self.lo = st.lo;
        self.fold_terms(first, last);
    }

    /// Adds the terms of prefix indices `first..=last` (already in the ring) to every
    /// factor's sum and advances the count to `last`.
    fn fold_terms(&mut self, first: u64, last: u64) {
        for (k, &m) in self.ms.iter().enumerate() {
            let m2 = 2 * m as u64;
            let j0 = first.max(m2);
            if j0 > last {
                continue;
            }
            let s = second_difference_sq(&self.ring_hi, &self.ring_lo, m as u64, j0, last + 1);
            self.sums[k].add(s);
        }
        self.n = last;
    }
}

/// The running prefix sum `hi + lo` of the offset-free samples.
#[derive(Debug, Clone, Copy)]
struct PrefixState {
    hi: f64,
    lo: f64,
    offset: f64,
}

impl PrefixState {
    #[inline(always)]
    fn add(&mut self, x: f64) {
        let v = x - self.offset;
        // Two-sum: hi + v = s + err exactly.
        let s = self.hi + v;
        let bv = s - self.hi;
        let err = (self.hi - (s - bv)) + (v - bv);
        self.hi = s;
        self.lo += err;
    }
}

/// Sum over prefix indices `j` in `[a, b)` of `(z_j - 2 z_{j-m} + z_{j-2m})^2`, with the ring
/// split into stretches where none of the three positions wraps.
fn second_difference_sq(hi: &[f64], lo: &[f64], m: u64, a: u64, b: u64) -> f64 {
    let cap = hi.len() as u64;
    // Where each of the three index sequences j, j - m, j - 2m wraps inside (a, b).
    let mut cuts = [b; 3];
    for (c, back) in cuts.iter_mut().zip([0, m, 2 * m]) {
        let r = (a - back) % cap;
        if r != 0 {
            let wrap = a + (cap - r);
            if wrap < b {
                *c = wrap;
            }
        }
    }
    cuts.sort_unstable();
    let mut total = 0.0;
    let mut from = a;
    for &to in cuts.iter().chain(std::iter::once(&b)) {
        if to <= from {
            continue;
        }
        let len = (to - from) as usize;
        let p0 = (from % cap) as usize;
        let p1 = ((from - m) % cap) as usize;
        let p2 = ((from - 2 * m) % cap) as usize;
        total += kernel(
            &hi[p0..p0 + len],
            &hi[p1..p1 + len],
            &hi[p2..p2 + len],
            &lo[p0..p0 + len],
            &lo[p1..p1 + len],
            &lo[p2..p2 + len],
        );
        from = to;
    }
    total
}

/// Sum of squared second differences over contiguous slices, in eight independent lanes
/// (which the compiler vectorises) added pairwise at the end, then the remainder.
#[inline]
fn kernel(h0: &[f64], h1: &[f64], h2: &[f64], l0: &[f64], l1: &[f64], l2: &[f64]) -> f64 {
    const LANES: usize = 8;
    let term = |a: f64, b: f64, c: f64, d: f64, e: f64, f: f64| {
        let v = ((a - b) - (b - c)) + ((d - e) - (e - f));
        v * v
    };
    // Fixed-size blocks: the compiler sees the lane count and needs no bounds checks.
    let (a, ta) = h0.as_chunks::<LANES>();
    let (b, tb) = h1.as_chunks::<LANES>();
    let (c, tc) = h2.as_chunks::<LANES>();
    let (d, td) = l0.as_chunks::<LANES>();
    let (e, te) = l1.as_chunks::<LANES>();
    let (f, tf) = l2.as_chunks::<LANES>();
    let mut acc = [0.0f64; LANES];
    let blocks = a.iter().zip(b).zip(c).zip(d).zip(e).zip(f);
    for (((((a, b), c), d), e), f) in blocks {
        for k in 0..LANES {
            acc[k] += term(a[k], b[k], c[k], d[k], e[k], f[k]);
        }
    }
    let mut tail = 0.0;
    for (((((a, b), c), d), e), f) in ta.iter().zip(tb).zip(tc).zip(td).zip(te).zip(tf) {
        tail += term(*a, *b, *c, *d, *e, *f);
    }
    let half = [
        acc[0] + acc[4],
        acc[1] + acc[5],
        acc[2] + acc[6],
        acc[3] + acc[7],
    ];
    ((half[0] + half[1]) + (half[2] + half[3])) + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Direct definition from tau-averages, O(N m), for small cases.
    fn direct(x: &[f64], m: usize) -> f64 {
        let n = x.len();
        let avg = |i: usize| x[i..i + m].iter().sum::<f64>() / m as f64;
        let terms = n - 2 * m + 1;
        let s: f64 = (0..terms).map(|i| (avg(i + m) - avg(i)).powi(2)).sum();
        (s / (2.0 * terms as f64)).sqrt()
    }

    #[test]
    fn matches_the_definition_across_ring_wraps() {
        // max_m = 8 gives a ring of 16 + 4096; 20,000 samples wrap it several times.
        let mut state = 12345u64;
        let x: Vec<f64> = (0..20_000)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (state >> 11) as f64 / (1u64 << 53) as f64 + 100.0
            })
            .collect();
        let mut ra = RunningAllan::octave(1.0, 8).expect("valid");
        for piece in x.chunks(777) {
            ra.push(piece);
        }
        let pts = ra.points();
        assert_eq!(pts.len(), 4);
        for p in pts {
            let want = direct(&x, p.m);
            assert_eq!(p.terms, (x.len() - 2 * p.m + 1) as u64);
            assert!(
                ((p.deviation_nm - want) / want).abs() < 1e-12,
                "m = {}: {} vs {}",
                p.m,
                p.deviation_nm,
                want
            );
        }
    }

    #[test]
    fn rejects_bad_factors() {
        assert!(RunningAllan::octave(1.0, 3).is_err());
        assert!(RunningAllan::octave(1.0, MAX_M_LIMIT * 2).is_err());
        assert!(RunningAllan::octave(0.0, 4).is_err());
        assert!(RunningAllan::with_factors(1.0, &[]).is_err());
        assert!(RunningAllan::with_factors(1.0, &[0]).is_err());
    }

    #[test]
    fn factors_without_terms_are_not_reported() {
        let mut ra = RunningAllan::octave(10.0, 4).expect("valid");
        ra.push(&[1.0, 2.0, 3.0]);
        assert!(ra.points().is_empty());
        ra.push(&[4.0, 5.0, 6.0, 7.0]);
        let pts = ra.points();
        assert_eq!(pts.iter().map(|p| p.m).collect::<Vec<_>>(), vec![1]);
        assert_eq!(pts[0].terms, 6);
        assert!((pts[0].tau_s - 0.1).abs() < 1e-15);
    }
}
