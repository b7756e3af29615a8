//! Lag sums of a pure AR model's one-step prediction errors, from the series' own lag sums:
//! the Ljung-Box statistics of the AR candidates without a pass over their residuals.
//!
//! References: G. M. Ljung and G. E. P. Box, Biometrika 65:297 (1978) (the statistic these
//! sums feed); A. C. Harvey, *Forecasting, Structural Time Series Models and the Kalman
//! Filter* (1989), sec. 3.4 (the exact prediction errors of an AR model).
//!
//! From sample p on, the exact-likelihood prediction error of an AR(p) model is the FIR
//! `e_t = sum_{i=0}^p a_i x_{t-i}` (`a_0 = 1`, `a_i = -phi_i`; Harvey 1989, sec. 3.4: the
//! state is known exactly once p samples are seen). Hence, for the pairs with `t - k >= p`,
//!
//! `sum_{t=p+k}^{N-1} e_t e_{t-k} = sum_{i,j=0}^p a_i a_j sum_{t=p+k}^{N-1} x_{t-i} x_{t-k-j}`,
//!
//! and each inner sum is the lag-`|k + j - i|` product sum of x over a range that differs
//! from the whole series by at most p samples at either end: the series' lag sums (already
//! computed for the long AR and the correlogram) minus a few end products. The pairs with
//! `t - k < p` involve the filter's first p prediction errors and are added directly, and
//! the sums are then taken about the residuals' mean as [`LagSumStream`] does. The result is
//! the stream's, to rounding.
//!
//! Contract: the same sums as [`LagSumStream`] over the residuals, or `None` when the
//! identity does not apply or would lose precision. Cost: O(p^3 h + (p + h)^2), independent
//! of N (each of the `(p + 1)^2 (h + 1)` range sums trims at most p end products at either
//! end); O(p + h) memory.
//!
//! Rounding: the identity forms small residual sums from the series' large ones, so the
//! series' sums' rounding is amplified by about `(sum_i |a_i|)^2 S_0(x) / S_0(e)`. On the
//! paper's model the tests measure errors of at most 4.4e-15 of `S_0(e)` against exact
//! integer sums on 1e6 samples. Above [`MAX_AMPLIFICATION`] (a
//! near-unit-root model on a drifting series) [`ArResidualSums::new`] declines and the caller
//! streams the residuals.
//!
//! [`LagSumStream`]: super::correlation::LagSumStream

/// Largest rounding amplification accepted (see the module doc).
pub(crate) const MAX_AMPLIFICATION: f64 = 1e3;

/// The part of an AR model's residual lag sums that needs no prediction error of the filter:
/// the pairs with both samples at `t >= p`, and the sum of those residuals.
pub(crate) struct ArResidualSums<'a> {
    x: &'a [f64],
    /// `a_0 = 1, a_i = -phi_i`.
    a: Vec<f64>,
    /// `sum_{t=p+k}^{N-1} e_t e_{t-k}` for `k = 0..=max_lag`.
    fir_sums: Vec<f64>,
    /// `sum_{t=p}^{N-1} e_t`.
    fir_total: f64,
}

impl<'a> ArResidualSums<'a> {
    /// From the series `x`, its mean and its lag sums about that mean (`S_0..S_D` with
    /// `D >= p + max_lag`) for the AR coefficients `phi`. `None` when the identity does not
    /// apply or would lose precision (see the module doc): the caller then streams.
    pub(crate) fn new(
        x: &'a [f64],
        mean: f64,
        data_sums: &[f64],
        phi: &[f64],
        max_lag: usize,
    ) -> Option<Self> {
        let (n, p, h) = (x.len(), phi.len(), max_lag);
        // The end corrections must not overlap, and every lag sum used must be at hand.
        if p == 0 || n <= 2 * (p + h) + 1 || data_sums.len() <= p + h {
            return None;
        }
        let a: Vec<f64> = std::iter::once(1.0).chain(phi.iter().map(|f| -f)).collect();
        let raw = RawLagSums::new(x, mean, &data_sums[..=p + h]);
        let fir_sums: Vec<f64> = (0..=h)
            .map(|k| {
                let mut s = 0.0;
                for (i, ai) in a.iter().enumerate() {
                    for (j, aj) in a.iter().enumerate() {
                        // The later of the two indices t - i and t - k - j, over t = p+k..N-1.
                        let q = if i <= k + j {
                            raw.over(k + j - i, p + k - i, n - 1 - i)
                        } else {
                            raw.over(i - k - j, p - j, n - 1 - k - j)
                        };
                        s += ai * aj * q;
                    }
                }
                s
            })
            .collect();
        let gain: f64 = a.iter().map(|v| v.abs()).sum();
        let e0 = fir_sums[0];
        if !(e0 > 0.0 && e0.is_finite()) || gain * gain * raw.at(0) > MAX_AMPLIFICATION * e0 {
            return None;
        }
        let fir_total = a
            .iter()
            .enumerate()
            .map(|(i, ai)| {
                // sum_{t=p}^{N-1} x_{t-i} = sum_{u=p-i}^{N-1-i} x_u
                ai * (raw.total - x[..p - i].iter().sum::<f64>() - x[n - i..].iter().sum::<f64>())
            })
            .sum();
        Some(Self {
            x,
            a,
            fir_sums,
            fir_total,
        })
    }

    /// The residuals' lag sums about their mean, `D_0..D_max_lag`, as
    /// [`LagSumStream::finish`](super::correlation::LagSumStream::finish) gives them, with
    /// the filter's first p prediction errors `head`. `None` if the residuals have no
    /// variance.
    pub(crate) fn finish(&self, head: &[f64]) -> Option<Vec<f64>> {
        let (x, n, p) = (self.x, self.x.len(), self.a.len() - 1);
        if head.len() != p {
            return None;
        }
        let h = self.fir_sums.len() - 1;
        let fir = |t: usize| -> f64 { self.a.iter().enumerate().map(|(i, a)| a * x[t - i]).sum() };
        let r = |t: usize| if t < p { head[t] } else { fir(t) };
        let total = head.iter().sum::<f64>() + self.fir_total;
        let m = total / n as f64;
        let (mut first, mut last) = (0.0, 0.0);
        let mut out = Vec::with_capacity(h + 1);
        for (k, fir_sum) in self.fir_sums.iter().enumerate() {
            if k > 0 {
                first += r(k - 1);
                last += r(n - k);
            }
            // The pairs (t, t - k) with t - k < p.
            let head_pairs: f64 = (k..p + k).map(|t| r(t) * head[t - k]).sum();
            let sum = fir_sum + head_pairs;
            out.push(sum - m * ((total - first) + (total - last)) + (n - k) as f64 * m * m);
        }
        (out[0] > 0.0 && out[0].is_finite()).then_some(out)
    }
}

/// Raw lag-product sums `sum_u x_u x_{u-d}` of a series over whole or trimmed ranges.
struct RawLagSums<'a> {
    x: &'a [f64],
    /// `sum_{u=d}^{N-1} x_u x_{u-d}` for each d.
    full: Vec<f64>,
    total: f64,
}

impl<'a> RawLagSums<'a> {
    /// From the lag sums about `mean`: `sum x_u x_{u-d} = S_d + mean (sum_{u>=d} x_u +
    /// sum_{u<N-d} x_u) - (N - d) mean^2`.
    fn new(x: &'a [f64], mean: f64, demeaned: &[f64]) -> Self {
        let n = x.len();
        let total = mean * n as f64;
        let full = demeaned
            .iter()
            .enumerate()
            .map(|(d, s)| {
                let later = total - x[..d].iter().sum::<f64>();
                let earlier = total - x[n - d..].iter().sum::<f64>();
                s + mean * (later + earlier) - (n - d) as f64 * mean * mean
            })
            .collect();
        Self { x, full, total }
    }

    fn at(&self, d: usize) -> f64 {
        self.full[d]
    }

    /// `sum_{u=lo}^{hi} x_u x_{u-d}` for `d <= lo <= hi < N`: the whole sum less its ends.
    fn over(&self, d: usize, lo: usize, hi: usize) -> f64 {
        let x = self.x;
        let before: f64 = (d..lo).map(|u| x[u] * x[u - d]).sum();
        let after: f64 = (hi + 1..x.len()).map(|u| x[u] * x[u - d]).sum();
        self.full[d] - before - after
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::ArmaModel;
    use crate::analysis::correlation::demeaned_lag_sums_checked;
    use crate::analysis::interrupt::Interrupt;
    use crate::analysis::simulate::simulate_arma;

    /// `sum_{t>=k} (r_t - m)(r_{t-k} - m)` in i128 fixed point: each product exact, one
    /// rounding at the end, independent of the code under test.
    fn exact_demeaned_sums(r: &[f64], max_lag: usize) -> Vec<f64> {
        const SCALE: f64 = (1u64 << 40) as f64;
        let m = r.iter().sum::<f64>() / r.len() as f64;
        let q: Vec<i128> = r
            .iter()
            .map(|v| ((v - m) * SCALE).round() as i128)
            .collect();
        (0..=max_lag)
            .map(|k| {
                let s: i128 = (k..q.len()).map(|t| q[t] * q[t - k]).sum();
                s as f64 / (SCALE * SCALE)
            })
            .collect()
    }

    /// The residual series the identity stands for: `head`, then the FIR from sample p.
    fn residuals(x: &[f64], phi: &[f64], head: &[f64]) -> Vec<f64> {
        let p = phi.len();
        (0..x.len())
            .map(|t| {
                if t < p {
                    head[t]
                } else {
                    x[t] - phi
                        .iter()
                        .enumerate()
                        .map(|(i, f)| f * x[t - 1 - i])
                        .sum::<f64>()
                }
            })
            .collect()
    }

    fn series(n: usize, phi: &[f64], theta: &[f64], offset: f64) -> Vec<f64> {
        let model = ArmaModel {
            phi: phi.to_vec(),
            theta: theta.to_vec(),
            sigma2: 66.5,
        };
        let mut x = simulate_arma(&model, n, 11, 1000).unwrap();
        for v in &mut x {
            *v += offset;
        }
        x
    }

    #[test]
    fn residual_sums_match_the_exact_sums_of_the_residuals() {
        // The paper's ARMA(2,1) seen through AR(1), AR(2), AR(3) fits, with and without a
        // mean left in the series, and lags 0..=20 as the Ljung-Box defaults ask.
        let h = 20;
        for offset in [0.0, 3.7] {
            let x = series(1_000_000, &[0.7358, 0.01263], &[0.1592], offset);
            let (mean, sums) = demeaned_lag_sums_checked(&x, 30, Interrupt::NEVER).unwrap();
            for phi in [vec![0.85], vec![0.87, -0.12], vec![0.89, -0.14, 0.02]] {
                let head: Vec<f64> = (0..phi.len()).map(|t| 1.5 - t as f64).collect();
                let want = exact_demeaned_sums(&residuals(&x, &phi, &head), h);
                let got = ArResidualSums::new(&x, mean, &sums, &phi, h)
                    .expect("well conditioned")
                    .finish(&head)
                    .expect("positive variance");
                assert_eq!(got.len(), h + 1);
                for (k, (g, w)) in got.iter().zip(&want).enumerate() {
                    // Relative to S_0: the error of each autocorrelation r_k = S_k / S_0.
                    let err = (g - w).abs() / want[0];
                    assert!(err <= 1e-13, "phi {phi:?} offset {offset} lag {k}: {err:e}");
                }
            }
        }
    }

    #[test]
    fn declines_when_the_identity_would_lose_precision_or_does_not_apply() {
        // A random walk fitted by AR(1) with phi near 1: residuals far smaller than the series.
        let x = series(100_000, &[0.99999], &[], 0.0);
        let (mean, sums) = demeaned_lag_sums_checked(&x, 30, Interrupt::NEVER).unwrap();
        assert!(ArResidualSums::new(&x, mean, &sums, &[0.99999], 20).is_none());
        // Lag sums too short for p + max_lag, no AR part, a series too short.
        assert!(ArResidualSums::new(&x, mean, &sums[..22], &[0.5, 0.1], 20).is_none());
        assert!(ArResidualSums::new(&x, mean, &sums, &[], 20).is_none());
        let short = &x[..40];
        let (m, s) = demeaned_lag_sums_checked(short, 30, Interrupt::NEVER).unwrap();
        assert!(ArResidualSums::new(short, m, &s, &[0.5], 20).is_none());
        // A head of the wrong length.
        let y = series(10_000, &[0.5], &[], 0.0);
        let (m, s) = demeaned_lag_sums_checked(&y, 30, Interrupt::NEVER).unwrap();
        let sums = ArResidualSums::new(&y, m, &s, &[0.5], 20).unwrap();
        assert!(sums.finish(&[]).is_none());
    }
}
