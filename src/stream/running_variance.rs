//! Running mean and variance of a stream, updated a frame at a time.
//!
//! Reference: Welford (1962) for the running update; Chan, Golub & LeVeque, "Algorithms for
//! computing the sample variance" (1983), eq. 2.1, for merging two partial results:
//! with counts `n_a, n_b`, means and sums of squared deviations `M2`,
//! `delta = mean_b - mean_a`, `mean = mean_a + delta n_b / n`,
//! `M2 = M2_a + M2_b + delta^2 n_a n_b / n`.
//! Each frame is summarised by an exact-enough two-pass mean and `M2` (its samples are in
//! hand), then merged: one division per frame instead of one per sample, and the same
//! stability as Welford's per-sample update.
//! The variance reported is the population one, `M2 / N` (the biased convention of the batch
//! report's moments and autocovariances).
//! Time O(1) per sample, memory O(1).

/// Running count, mean and sum of squared deviations.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RunningVariance {
    n: u64,
    mean: f64,
    m2: f64,
}

impl RunningVariance {
    /// An empty accumulator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds the samples of one frame.
    pub fn push(&mut self, x: &[f64]) {
        if x.is_empty() {
            return;
        }
        let nb = x.len() as f64;
        let mean_b = x.iter().sum::<f64>() / nb;
        let m2_b: f64 = x.iter().map(|&v| (v - mean_b) * (v - mean_b)).sum();
        if self.n == 0 {
            self.n = x.len() as u64;
            self.mean = mean_b;
            self.m2 = m2_b;
            return;
        }
        let na = self.n as f64;
        let n = na + nb;
        let delta = mean_b - self.mean;
        self.mean += delta * (nb / n);
        self.m2 += m2_b + delta * delta * (na * nb / n);
        self.n += x.len() as u64;
    }

    /// Number of samples seen.
    pub fn count(&self) -> u64 {
        self.n
    }

    /// Mean of the samples seen (NaN when empty).
    pub fn mean(&self) -> f64 {
        if self.n == 0 { f64::NAN } else { self.mean }
    }

    /// Population variance `M2 / N` (NaN when empty).
    pub fn variance(&self) -> f64 {
        if self.n == 0 {
            f64::NAN
        } else {
            self.m2 / self.n as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merging_frames_gives_the_two_pass_variance() {
        // A large offset and a small spread, where the naive E[x^2] - mean^2 loses about 1e-3
        // relative. (i * 7919) % 1000 takes each of 0..999 exactly ten times, so the variance
        // is that of a uniform grid: (1000^2 - 1) / 12 * 1e-6 (up to the rounding of the
        // stored samples, ~1e-10 relative).
        let x: Vec<f64> = (0..10_000)
            .map(|i| 1e6 + ((i * 7919) % 1000) as f64 * 1e-3)
            .collect();
        let var = (1000.0f64 * 1000.0 - 1.0) / 12.0 * 1e-6;
        let mean = 1e6 + 0.4995;
        let mut rv = RunningVariance::new();
        let mut i = 0;
        let mut len = 1;
        while i < x.len() {
            let j = (i + len).min(x.len());
            rv.push(&x[i..j]);
            i = j;
            len = len * 3 % 997 + 1;
        }
        assert_eq!(rv.count(), 10_000);
        assert!(
            ((rv.variance() - var) / var).abs() < 1e-8,
            "{} vs {var}",
            rv.variance()
        );
        assert!(((rv.mean() - mean) / mean).abs() < 1e-15);
    }

    #[test]
    fn empty_is_nan() {
        assert!(RunningVariance::new().variance().is_nan());
    }
}
