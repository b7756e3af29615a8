//! One-pass sums for the lag-1 noise identification of frequency data: a series, its first
//! and its second differences, from six accumulated sums instead of nine.
//!
//! The lag-1 method (Riley & Greenhall, Proc. 18th EFTF, 2004; see `noise_id.rs`) needs the
//! count, sum, sum of squares and lag-1 sum of a series `v_0..v_{n-1}` and of its
//! differences `w_k = v_k - v_{k-1}` (`k >= 1`) and `u_k = w_k - w_{k-1}` (`k >= 2`).
//! Accumulated here are `sum v`, `sum v^2`, `sum v_k v_{k-1}` and, for the shifted
//! differences `w'_k = w_k - c` with `c = w_1` (so that a steep trend, which makes every `w`
//! large, does not dominate their squares), `S = sum w'^2`, `L1 = sum w'_k w'_{k-1}` and
//! `L2 = sum w'_k w'_{k-2}`, plus `sum k v_k` for the trend of `v`. The shift cancels in
//! `u_k = w'_k - w'_{k-1}`; expanding the products and removing the terms the index ranges
//! leave out gives
//!
//! ```text
//! sum_{k=2}^{n-1} u_k^2         = 2 S - 2 L1 - w'_1^2 - w'_{n-1}^2
//! sum_{k=3}^{n-1} u_k u_{k-1}   = 2 L1 - L2 - S + w'_1^2 + w'_{n-1}^2 - w'_2 w'_1 - w'_{n-1} w'_{n-2}
//! ```
//!
//! and `sum w'`, `sum u` telescope to end values. The seven sums are formed in one pass over
//! each chunk by the lane kernel of `allan/kernels.rs` (bitwise the same on every CPU).
//!
//! Contract: [`Lag1Sums::push`] may be called with chunks of any length; the moments are
//! those of the whole series to rounding. Cost: O(1) per value, O(1) memory.
//!
//! Accuracy: the sums of `u` above cancel when `u` is much smaller than `w'` (a series whose
//! first difference is itself smooth). Each accumulated sum carries a rounding error of at
//! most `gamma = (terms per lane per chunk + chunks + a few) eps` times the sum of its terms'
//! magnitudes (recursive summation), at most `S` for every sum of `w'` (Cauchy-Schwarz), so
//! the error of either `u` sum is below `6 gamma S`. The moments of `u` are given only when
//! `sum u^2` exceeds `1e7 gamma S`, which keeps the lag-1 autocorrelation of `u` within about
//! 1e-6 of exact; otherwise the caller falls back to the exact two-pass computation.

use super::kernels::{self, LAG1_LANES as LANES, add_lag1_terms as add_terms};
use super::levels;
use super::noise_id::Moments;

/// Sums of a series and of its shifted first differences (module doc), fed chunk by chunk.
#[derive(Debug, Clone, Default)]
pub(super) struct Lag1Sums {
    n: usize,
    /// Calls of [`Lag1Sums::push`], for the rounding bound.
    chunks: usize,
    v_sum: f64,
    v_sq: f64,
    v_lag: f64,
    /// `sum k v_k`.
    kv: f64,
    /// The shift `c = v_1 - v_0`.
    shift: f64,
    w_sq: f64,
    w_lag1: f64,
    w_lag2: f64,
    /// `v_0, v_1, v_2`.
    first: [f64; 3],
    /// `v_{n-3}, v_{n-2}, v_{n-1}`.
    last: [f64; 3],
}

impl Lag1Sums {
    /// Appends `values`, the series' values from index `n` (the count so far) on.
    #[inline(always)]
    pub(super) fn push(&mut self, values: &[f64]) {
        self.chunks += 1;
        // Each value's differences reach three values back; the first three of a chunk
        // reach into the previous chunk and go one by one, the rest in one run.
        let head = values.len().min(3);
        for &v in &values[..head] {
            self.push_one(v);
        }
        if values.len() > head {
            self.push_run(values);
        }
    }

    #[inline(always)]
    fn push_one(&mut self, v: f64) {
        let k = self.n;
        let [p3, p2, p1] = self.last;
        self.v_sum += v;
        self.v_sq = v.mul_add(v, self.v_sq);
        self.kv = (k as f64).mul_add(v, self.kv);
        if k >= 1 {
            self.v_lag = p1.mul_add(v, self.v_lag);
            if k == 1 {
                self.shift = v - p1;
            }
            let w = (v - p1) - self.shift;
            self.w_sq = w.mul_add(w, self.w_sq);
            if k >= 2 {
                self.w_lag1 = ((p1 - p2) - self.shift).mul_add(w, self.w_lag1);
            }
            if k >= 3 {
                self.w_lag2 = ((p2 - p3) - self.shift).mul_add(w, self.w_lag2);
            }
        }
        if k < 3 {
            self.first[k] = v;
        }
        self.last = [p2, p1, v];
        self.n += 1;
    }

    /// Values `3..` of `a` (the first three were pushed one by one, so the three values
    /// before each of the rest lie inside `a`).
    #[inline(always)]
    fn push_run(&mut self, a: &[f64]) {
        let n = a.len();
        let count = n - 3;
        let full = count / LANES * LANES;
        // Index of `a[0]` in the series.
        let base = (self.n - 3) as f64;
        let lanes = kernels::lag1_lanes(a, full, self.shift, base);
        let mut total = lanes.map(|l| l.iter().sum::<f64>());
        let mut tail = [0.0_f64; 7];
        for j in 3 + full..n {
            add_terms(&mut tail, a, j, self.shift, base);
        }
        for (t, r) in total.iter_mut().zip(tail) {
            *t += r;
        }
        self.v_sum += total[0];
        self.v_sq += total[1];
        self.v_lag += total[2];
        self.w_sq += total[3];
        self.w_lag1 += total[4];
        self.w_lag2 += total[5];
        self.kv += total[6];
        self.n += count;
        self.last = [a[n - 3], a[n - 2], a[n - 1]];
    }

    /// `sum k v_k`.
    pub(super) fn kv(&self) -> f64 {
        self.kv
    }

    /// The moments of the series itself.
    pub(super) fn v(&self) -> Moments {
        Moments {
            n: self.n,
            sum: self.v_sum,
            sq: self.v_sq,
            lag: self.v_lag,
            first: self.first[0],
            last: self.last[2],
        }
    }

    /// `w'_1, w'_2` and `w'_{n-2}, w'_{n-1}` (defined for `n >= 3`).
    fn w_ends(&self) -> ([f64; 2], [f64; 2]) {
        let d = |a: f64, b: f64| (b - a) - self.shift;
        let [f0, f1, f2] = self.first;
        let [l0, l1, l2] = self.last;
        ([d(f0, f1), d(f1, f2)], [d(l0, l1), d(l1, l2)])
    }

    /// The moments of the shifted first differences `w'` (the lag-1 autocorrelation does not
    /// see the shift).
    pub(super) fn w(&self) -> Moments {
        if self.n < 3 {
            return Moments::default();
        }
        let ([w1, _], [_, wl]) = self.w_ends();
        Moments {
            n: self.n - 1,
            sum: (self.last[2] - self.first[0]) - (self.n - 1) as f64 * self.shift,
            sq: self.w_sq,
            lag: self.w_lag1,
            first: w1,
            last: wl,
        }
    }

    /// The moments of the second differences, or `None` where the rounding of the sums
    /// could reach 1e-6 of their lag-1 autocorrelation (module doc).
    pub(super) fn u(&self) -> Option<Moments> {
        if self.n < 3 {
            return Some(Moments::default());
        }
        let ([w1, w2], [wl1, wl]) = self.w_ends();
        let (s, l1, l2) = (self.w_sq, self.w_lag1, self.w_lag2);
        let ends = w1 * w1 + wl * wl;
        let sq = 2.0 * s - 2.0 * l1 - ends;
        let lag = 2.0 * l1 - l2 - s + ends - w2 * w1 - wl * wl1;
        let per_lane = levels::CHUNK.div_ceil(LANES);
        let gamma = (per_lane + self.chunks + 8) as f64 * f64::EPSILON;
        // Also false for NaN.
        let well_conditioned = sq > 1e7 * gamma * s;
        well_conditioned.then_some(Moments {
            n: self.n - 2,
            sum: wl - w1,
            sq,
            lag,
            first: w2 - w1,
            last: wl - wl1,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The nine sums of `v`, `w` and `u` formed directly, in plain f64 (unshifted `w`).
    fn direct(v: &[f64]) -> [Moments; 3] {
        let w: Vec<f64> = v.windows(2).map(|p| p[1] - p[0]).collect();
        let u: Vec<f64> = w.windows(2).map(|p| p[1] - p[0]).collect();
        [v, &w[..], &u[..]].map(|s| Moments {
            n: s.len(),
            sum: s.iter().sum(),
            sq: s.iter().map(|a| a * a).sum(),
            lag: s.windows(2).map(|p| p[0] * p[1]).sum(),
            first: s.first().copied().unwrap_or(0.0),
            last: s.last().copied().unwrap_or(0.0),
        })
    }

    fn series(n: usize, seed: u64) -> Vec<f64> {
        let mut state = seed;
        let mut ar = 0.0;
        (0..n)
            .map(|k| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let e = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
                ar = 0.6 * ar + e;
                ar + 0.01 * k as f64
            })
            .collect()
    }

    #[test]
    fn derived_moments_match_the_direct_sums_for_any_chunking() {
        let v = series(10_007, 7);
        let want = direct(&v);
        let want_kv: f64 = v.iter().enumerate().map(|(k, x)| k as f64 * x).sum();
        for chunk in [1, 2, 3, 4, 5, 7, 64, 1000, 10_007] {
            let mut sums = Lag1Sums::default();
            for c in v.chunks(chunk) {
                sums.push(c);
            }
            let got = [sums.v(), sums.w(), sums.u().expect("well conditioned")];
            for (d, (g, w)) in got.iter().zip(&want).enumerate() {
                assert_eq!(g.n, w.n, "chunk {chunk} level {d}");
                let (rg, rw) = (g.r1(), w.r1());
                assert!(
                    (rg - rw).abs() < 1e-12,
                    "chunk {chunk} level {d}: {rg} vs {rw}"
                );
            }
            let v0 = sums.v();
            assert!((v0.sum - want[0].sum).abs() < 1e-9 * want[0].sq.sqrt());
            assert!((v0.sq - want[0].sq).abs() < 1e-12 * want[0].sq);
            assert!((sums.kv() - want_kv).abs() < 1e-12 * want_kv.abs());
        }
    }

    #[test]
    fn short_series_give_the_direct_moments() {
        let v = series(9, 3);
        for n in 3..=9 {
            let want = direct(&v[..n]);
            let mut sums = Lag1Sums::default();
            sums.push(&v[..n]);
            let u = sums.u().expect("well conditioned");
            assert_eq!(u.n, want[2].n);
            assert!((u.sq - want[2].sq).abs() < 1e-12, "{n}");
            assert!((u.lag - want[2].lag).abs() < 1e-12, "{n}");
            assert!((u.sum - want[2].sum).abs() < 1e-12, "{n}");
            assert!((sums.w().r1() - want[1].r1()).abs() < 1e-12, "{n}");
        }
    }

    #[test]
    fn a_series_with_smooth_differences_declines_the_second_difference() {
        // A cubic: its second difference is a ramp, tiny next to the first difference.
        let v: Vec<f64> = (0..100_000).map(|k| (k as f64 * 1e-3).powi(3)).collect();
        let mut sums = Lag1Sums::default();
        for c in v.chunks(8192) {
            sums.push(c);
        }
        assert!(sums.u().is_none());
    }
}
