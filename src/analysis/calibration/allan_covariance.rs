//! The covariance matrix of overlapping Allan variances at several averaging factors, for a
//! stationary Gaussian series whose autocovariance is `R(k) = a c^|k| + b [k = 0]`.
//!
//! Why: the Allan-variance fit ([`super::allan_fit`]) weighs each octave point by its
//! equivalent degrees of freedom as if the points were independent; neighbouring octaves of
//! one record share most of their data, so errors taken from that likelihood alone are too
//! narrow. This is the points' joint covariance under the fitted model, from which the fit's
//! errors follow by the sandwich rule.
//!
//! Definitions: with `N` samples, the overlapping Allan variance at factor `m` is
//! `A_m = (1 / (2 M_m)) sum_k D_k^2`, `M_m = N - 2m + 1`, `D_k` the difference of the means of
//! samples `[k + m, k + 2m)` and `[k, k + m)`. For jointly Gaussian zero-mean variables
//! `Cov(X^2, Y^2) = 2 Cov(X, Y)^2` (Isserlis), so
//! `Cov(A_m, A_n) = sum_d count(d) g(d)^2 / (2 M_m M_n)`, where `g(d) = Cov(D^m_k, D^n_{k+d})`
//! and `count(d)` is the number of index pairs at lag `d`. `g` is a signed sum of covariances of
//! window sums, each of which is a four-term second difference of the closed-form double
//! cumulative sum of `R` (for `c^|t|`: `c^(2-x) / (1-c)^2` for `x <= 1`, and linear plus
//! `c^x` beyond; for the impulse: `max(0, x - 1)`).
//!
//! The point-sampled Ornstein-Uhlenbeck bead is `a = s2, c = exp(-dt/tc), b = 0`; the same
//! bead averaged over each sampling interval (a camera) has
//! `R(0) = s2 2 (u - 1 + e^-u) / u^2` and `R(k >= 1) = s2 (2 sinh(u/2) / u)^2 e^(-k u)`,
//! `u = dt / tc` ([`Autocovariance::ornstein_uhlenbeck`]).
//!
//! Complexity: `g` is exactly piecewise linear in `d` except within the correlation length
//! `K` (where `c^K` is negligible) of the nine lags at which an edge of one difference filter
//! meets an edge of the other, so each pair sums `g^2` directly near those lags and in closed
//! form (power sums of a linear times a squared linear function) between them:
//! O(factors^2 x K) time, O(factors^2) memory, independent of `N`. [`allan_covariance`] refuses
//! (returns `None`) when `K` makes that more than [`MAX_TERMS`] evaluations.

use nalgebra::DMatrix;

use super::allan_fit::AllanDetector;

/// Largest number of lag evaluations [`allan_covariance`] spends (a bead whose relaxation
/// time is many thousands of samples).
pub const MAX_TERMS: usize = 50_000_000;

/// `c^K` below this counts as zero when choosing the correlation length.
const NEGLIGIBLE: f64 = 1e-12;

/// `R(k) = a c^|k| + b [k = 0]` with `c = exp(-u)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Autocovariance {
    pub a: f64,
    /// Decay per lag, `-ln c` (> 0).
    pub u: f64,
    pub b: f64,
}

impl Autocovariance {
    /// A bead of position variance `s2` and relaxation time `u` samples^-1 (`u = dt / tc`)
    /// as `detector` records it.
    pub fn ornstein_uhlenbeck(detector: AllanDetector, s2: f64, u: f64) -> Autocovariance {
        match detector {
            AllanDetector::Point => Autocovariance { a: s2, u, b: 0.0 },
            AllanDetector::Integrating => {
                let ratio = 2.0 * (u / 2.0).sinh() / u;
                let a = s2 * ratio * ratio;
                let r0 = s2 * 2.0 * (u + (-u).exp_m1()) / (u * u);
                Autocovariance { a, u, b: r0 - a }
            }
        }
    }

    /// `R(k)`.
    pub fn at(&self, k: i64) -> f64 {
        let white = if k == 0 { self.b } else { 0.0 };
        self.a * (-self.u * k.unsigned_abs() as f64).exp() + white
    }

    /// Lags beyond which `c^k` is negligible.
    fn correlation_length(&self) -> i64 {
        (-NEGLIGIBLE.ln() / self.u).ceil() as i64 + 2
    }

    /// `G(x) = sum_{s < x} sum_{t < s} c^|t|`.
    fn double_cumsum_geometric(&self, x: i64) -> f64 {
        let one_minus_c = -(-self.u).exp_m1();
        let c = 1.0 - one_minus_c;
        let cx = |p: i64| (-self.u * p as f64).exp();
        if x <= 1 {
            cx(2 - x) / (one_minus_c * one_minus_c)
        } else {
            let xm1 = (x - 1) as f64;
            c / (one_minus_c * one_minus_c)
                + (xm1 * (1.0 + c) - (c - cx(x)) / one_minus_c) / one_minus_c
        }
    }

    /// `Cov(sum of x[0..l1), sum of x[off..off + l2))`.
    fn window_cov(&self, l1: i64, l2: i64, off: i64) -> f64 {
        let second_difference = |g: &dyn Fn(i64) -> f64| {
            g(off + l2 + 1) - g(off + l2 - l1 + 1) - g(off + 1) + g(off - l1 + 1)
        };
        let impulse = |x: i64| (x - 1).max(0) as f64;
        self.a * second_difference(&|x| self.double_cumsum_geometric(x))
            + self.b * second_difference(&impulse)
    }

    /// `Cov(D^m_0, D^n_d)`: differences of adjacent means of `m` and of `n` samples, the
    /// second starting `d` samples after the first.
    pub fn difference_cov(&self, m: i64, n: i64, d: i64) -> f64 {
        (self.window_cov(m, n, d + n - m)
            - self.window_cov(m, n, d - m)
            - self.window_cov(m, n, d + n)
            + self.window_cov(m, n, d))
            / (m * n) as f64
    }
}

/// Index pairs `(k, k + d)` with `0 <= k < mm` and `0 <= k + d < mn`.
fn pair_count(mm: i64, mn: i64, d: i64) -> f64 {
    (mm.min(mn - d) - 0.max(-d)).max(0) as f64
}

/// `sum_{t=0}^{len} (c0 + gc t) (g0 + gg t)^2`.
fn linear_times_square_sum(len: i64, c0: f64, gc: f64, g0: f64, gg: f64) -> f64 {
    let l = len as f64;
    let s0 = l + 1.0;
    let s1 = l * (l + 1.0) / 2.0;
    let s2 = l * (l + 1.0) * (2.0 * l + 1.0) / 6.0;
    let s3 = s1 * s1;
    c0 * g0 * g0 * s0
        + (2.0 * c0 * g0 * gg + gc * g0 * g0) * s1
        + (c0 * gg * gg + 2.0 * gc * g0 * gg) * s2
        + gc * gg * gg * s3
}

/// `sum_d count(d) g(d)^2` for factors `m`, `n` of a record of `samples`, and the number of
/// lags evaluated directly.
fn pair_sum(acv: &Autocovariance, samples: i64, m: i64, n: i64) -> (f64, usize) {
    let k = acv.correlation_length();
    let (mm, mn) = (samples - 2 * m + 1, samples - 2 * n + 1);
    let lo = (-(mm - 1)).max(-2 * n - k);
    let hi = (mn - 1).min(2 * m + k);
    if lo > hi {
        return (0.0, 0);
    }
    // Lags near which g bends: an edge {0, m, 2m} of the first filter meets one {0, n, 2n}
    // of the second.
    let mut dense: Vec<(i64, i64)> = Vec::with_capacity(9);
    for e in [0, m, 2 * m] {
        for f in [0, n, 2 * n] {
            let (a, b) = ((e - f - k).max(lo), (e - f + k).min(hi));
            if a <= b {
                dense.push((a, b));
            }
        }
    }
    dense.sort_unstable();
    let mut merged: Vec<(i64, i64)> = Vec::with_capacity(dense.len());
    for (a, b) in dense {
        match merged.last_mut() {
            Some(last) if a <= last.1 + 1 => last.1 = last.1.max(b),
            _ => merged.push((a, b)),
        }
    }
    let g = |d: i64| acv.difference_cov(m, n, d);
    let term = |d: i64| pair_count(mm, mn, d) * g(d).powi(2);
    let mut total = 0.0;
    let mut evaluated = 0;
    let mut next = lo;
    for (a, b) in merged {
        if next < a {
            total += linear_gap(next, a - 1, mm, mn, &g);
        }
        total += (a..=b).map(term).sum::<f64>();
        evaluated += (b - a + 1) as usize;
        next = b + 1;
    }
    if next <= hi {
        total += linear_gap(next, hi, mm, mn, &g);
    }
    (total, evaluated)
}

/// The sum over `[p, q]`, where `g` is linear: split at the kinks of the pair count (lags 0
/// and `mn - mm`) and summed in closed form.
fn linear_gap(p: i64, q: i64, mm: i64, mn: i64, g: &dyn Fn(i64) -> f64) -> f64 {
    let mut cuts = vec![p];
    for kink in [0, mn - mm] {
        if kink > p && kink < q {
            cuts.push(kink);
        }
    }
    cuts.sort_unstable();
    cuts.dedup();
    let mut total = 0.0;
    for (i, &start) in cuts.iter().enumerate() {
        let end = cuts.get(i + 1).map_or(q, |&next| next - 1);
        let len = end - start;
        let (g0, g1) = (g(start), g(end));
        let (c0, c1) = (pair_count(mm, mn, start), pair_count(mm, mn, end));
        total += if len == 0 {
            c0 * g0 * g0
        } else {
            let span = len as f64;
            linear_times_square_sum(len, c0, (c1 - c0) / span, g0, (g1 - g0) / span)
        };
    }
    total
}

/// `Cov(A_m, A_n)` for every pair of `factors` (each at most `samples / 2`), or `None` when
/// the correlation length would make it more than [`MAX_TERMS`] evaluations.
pub fn allan_covariance(
    acv: &Autocovariance,
    samples: usize,
    factors: &[usize],
) -> Option<DMatrix<f64>> {
    let k = acv.correlation_length();
    let estimate = factors.len() * factors.len() * 9 * (2 * k.max(0) as usize + 1);
    if estimate > MAX_TERMS || factors.iter().any(|&m| 2 * m > samples || m == 0) {
        return None;
    }
    let n = factors.len();
    let total = samples as i64;
    let mut cov = DMatrix::zeros(n, n);
    for i in 0..n {
        for j in i..n {
            let (m, q) = (factors[i] as i64, factors[j] as i64);
            let (sum, _) = pair_sum(acv, total, m, q);
            let value = sum / (2.0 * (total - 2 * m + 1) as f64 * (total - 2 * q + 1) as f64);
            cov[(i, j)] = value;
            cov[(j, i)] = value;
        }
    }
    Some(cov)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `Cov(D^m_0, D^n_d)` by the explicit double sum over the two filters' taps.
    fn direct_difference_cov(acv: &Autocovariance, m: i64, n: i64, d: i64) -> f64 {
        let tap = |len: i64, i: i64| if i < len { -1.0 } else { 1.0 } / len as f64;
        let mut s = 0.0;
        for i in 0..2 * m {
            for j in 0..2 * n {
                s += tap(m, i) * tap(n, j) * acv.at(d + j - i);
            }
        }
        s
    }

    #[test]
    fn the_difference_covariance_is_the_double_sum_over_the_taps() {
        for acv in [
            Autocovariance {
                a: 2.0,
                u: 0.05,
                b: 0.0,
            },
            Autocovariance {
                a: 1.0,
                u: 1.3,
                b: 0.4,
            },
        ] {
            for (m, n) in [(1, 1), (1, 4), (3, 3), (8, 2), (16, 16)] {
                for d in -40..=40 {
                    let fast = acv.difference_cov(m, n, d);
                    let slow = direct_difference_cov(&acv, m, n, d);
                    assert!(
                        (fast - slow).abs() <= 1e-10 * (1.0 + slow.abs()),
                        "{acv:?} m {m} n {n} d {d}: {fast} vs {slow}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_pair_sum_equals_the_sum_over_every_lag() {
        // Long enough that the closed-form gaps carry most of the sum.
        let acv = Autocovariance {
            a: 1.0,
            u: 0.9,
            b: 0.2,
        };
        let samples = 700i64;
        for (m, n) in [(1, 1), (2, 64), (64, 64), (128, 32), (100, 170)] {
            let (mm, mn) = (samples - 2 * m + 1, samples - 2 * n + 1);
            let direct: f64 = (-(mm - 1)..mn)
                .map(|d| pair_count(mm, mn, d) * direct_difference_cov(&acv, m, n, d).powi(2))
                .sum();
            let (fast, evaluated) = pair_sum(&acv, samples, m, n);
            assert!(
                (fast - direct).abs() <= 1e-9 * direct,
                "m {m} n {n}: {fast} vs {direct}"
            );
            assert!(evaluated < (mm + mn) as usize);
        }
    }

    #[test]
    fn the_matrix_is_the_trace_formula_of_the_quadratic_forms() {
        // Each A_m is x' Q_m x; for Gaussian x with covariance S,
        // Cov(x' P x, x' Q x) = 2 tr(P S Q S).
        let samples = 30usize;
        let factors = [1usize, 2, 4, 7];
        for acv in [
            Autocovariance::ornstein_uhlenbeck(AllanDetector::Point, 3.0, 0.3),
            Autocovariance::ornstein_uhlenbeck(AllanDetector::Integrating, 3.0, 0.3),
        ] {
            let s = DMatrix::from_fn(samples, samples, |i, j| acv.at(i as i64 - j as i64));
            let q: Vec<DMatrix<f64>> = factors
                .iter()
                .map(|&m| {
                    let count = samples - 2 * m + 1;
                    let mut q = DMatrix::zeros(samples, samples);
                    for k in 0..count {
                        let mut f = nalgebra::DVector::zeros(samples);
                        for i in 0..m {
                            f[k + i] = -1.0 / m as f64;
                            f[k + m + i] = 1.0 / m as f64;
                        }
                        q += &f * f.transpose() / (2.0 * count as f64);
                    }
                    q
                })
                .collect();
            let fast = allan_covariance(&acv, samples, &factors).unwrap();
            for i in 0..factors.len() {
                for j in 0..factors.len() {
                    let exact = 2.0 * (&q[i] * &s * &q[j] * &s).trace();
                    assert!(
                        (fast[(i, j)] - exact).abs() <= 1e-10 * exact.abs(),
                        "{acv:?} ({i}, {j}): {} vs {exact}",
                        fast[(i, j)]
                    );
                }
            }
        }
    }
}
