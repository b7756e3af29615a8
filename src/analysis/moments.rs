//! Descriptive moments of a series (mean, variance, skewness, kurtosis) and the Jarque-Bera
//! normality verdict of the paper's section 3.1.
//!
//! Conventions (those of scipy.stats with `bias=True`, as in `tests/data/ref_results.json`):
//! with `m_k = (1/n) sum (x_i - mean)^k`,
//! - population variance `m2`, sample variance `n m2 / (n - 1)`, `std_dev_nm = sqrt(m2)`;
//! - skewness `g1 = m3 / m2^1.5` (0 for a Gaussian);
//! - kurtosis Pearson `b2 = m4 / m2^2` (3 for a Gaussian, not the excess);
//! - Jarque-Bera (Jarque & Bera, Economics Letters 6:255, 1980)
//!   `JB = n/6 (g1^2 + (b2 - 3)^2 / 4)`, asymptotically chi-squared with 2 degrees of freedom,
//!   whose survival function is `p = exp(-JB / 2)`.
//!
//! Accuracy: two passes. The mean comes from a blocked sum (eight independent accumulators
//! inside blocks of 256 values, block sums combined by Neumaier's compensated summation), so a
//! large offset (1e9 nm) on 1e7 samples does not swamp it; the second pass sums the powers of
//! `x - mean` the same way and applies the exact correction for the residual mean of the
//! deviations (the "corrected two-pass" algorithm of Chan, Golub & LeVeque, 1983).
//!
//! Complexity O(n) time (two reads of the data), O(1) memory.

use serde::{Deserialize, Serialize};

use super::AnalysisError;

/// Values summed by plain independent accumulators before a block sum is folded into the
/// compensated total; short enough to bound the plain-sum error, long enough to amortise
/// the compensation.
const BLOCK: usize = 256;
/// Independent accumulators per block, so the compiler can vectorise the inner loop.
const LANES: usize = 8;

/// Neumaier's compensated accumulator (Kahan-Babuska): the running sum and the lost low-order
/// part, which is only added back at the end.
#[derive(Clone, Copy, Default)]
struct Neumaier {
    sum: f64,
    compensation: f64,
}

impl Neumaier {
    fn add(&mut self, value: f64) {
        let t = self.sum + value;
        if self.sum.abs() >= value.abs() {
            self.compensation += (self.sum - t) + value;
        } else {
            self.compensation += (value - t) + self.sum;
        }
        self.sum = t;
    }

    fn total(self) -> f64 {
        self.sum + self.compensation
    }
}

/// Accurate sum of a slice: blocked lane sums folded by compensated summation.
///
/// Error about `(BLOCK / LANES) eps` times the sum of absolute values of one block, plus `eps`
/// of the total, independent of the length. Used by the other numerics of this layer.
pub(crate) fn accurate_sum(x: &[f64]) -> f64 {
    let mut total = Neumaier::default();
    for block in x.chunks(BLOCK) {
        let mut lanes = [0.0f64; LANES];
        let mut chunks = block.chunks_exact(LANES);
        for c in &mut chunks {
            for (acc, &v) in lanes.iter_mut().zip(c) {
                *acc += v;
            }
        }
        let mut block_sum: f64 = lanes.iter().sum();
        for &v in chunks.remainder() {
            block_sum += v;
        }
        total.add(block_sum);
    }
    total.total()
}

/// Sums of `d, d^2, d^3, d^4` with `d = x - centre`, accumulated like [`accurate_sum`].
fn central_power_sums(x: &[f64], centre: f64) -> [f64; 4] {
    let mut totals = [Neumaier::default(); 4];
    for block in x.chunks(BLOCK) {
        let mut s1 = [0.0f64; LANES];
        let mut s2 = [0.0f64; LANES];
        let mut s3 = [0.0f64; LANES];
        let mut s4 = [0.0f64; LANES];
        let mut chunks = block.chunks_exact(LANES);
        for c in &mut chunks {
            for j in 0..LANES {
                let d = c[j] - centre;
                let d2 = d * d;
                s1[j] += d;
                s2[j] += d2;
                s3[j] += d2 * d;
                s4[j] += d2 * d2;
            }
        }
        let mut b = [
            s1.iter().sum::<f64>(),
            s2.iter().sum::<f64>(),
            s3.iter().sum::<f64>(),
            s4.iter().sum::<f64>(),
        ];
        for &v in chunks.remainder() {
            let d = v - centre;
            let d2 = d * d;
            b[0] += d;
            b[1] += d2;
            b[2] += d2 * d;
            b[3] += d2 * d2;
        }
        for (t, v) in totals.iter_mut().zip(b) {
            t.add(v);
        }
    }
    totals.map(Neumaier::total)
}

/// Error for the first non-finite sample of `x`, if there is one.
pub(crate) fn check_finite(x: &[f64], step: &'static str) -> Result<(), AnalysisError> {
    match x.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: format!("{step}: sample {i} is not finite ({})", x[i]),
        }),
        None => Ok(()),
    }
}

/// The first four moments of a series and the Jarque-Bera statistic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Moments {
    /// Number of samples.
    pub n: usize,
    /// Arithmetic mean, nm.
    pub mean_nm: f64,
    /// Population variance `m2 = (1/n) sum (x - mean)^2`, nm^2.
    pub variance_population_nm2: f64,
    /// Sample variance `n m2 / (n - 1)`, nm^2.
    pub variance_sample_nm2: f64,
    /// `sqrt(m2)`, the population standard deviation, nm.
    pub std_dev_nm: f64,
    /// Skewness `g1 = m3 / m2^1.5` (biased, scipy `bias=True`); 0 for a Gaussian.
    pub skewness: f64,
    /// Kurtosis, Pearson `b2 = m4 / m2^2` (biased); 3 for a Gaussian.
    pub kurtosis: f64,
    /// Jarque-Bera statistic `n/6 (g1^2 + (b2 - 3)^2 / 4)`.
    pub jarque_bera: f64,
    /// Asymptotic p-value of the Jarque-Bera statistic, chi-squared(2) survival `exp(-JB/2)`.
    pub jarque_bera_p: f64,
}

/// Moments of `x` (see the module doc for the conventions).
///
/// Errors: fewer than 2 samples; a non-finite sample; [`AnalysisError::ZeroVariance`] when
/// the series is constant, i.e. `m2` is zero or below the rounding level of the mean
/// (`m2 <= (4 eps |mean|)^2`), because skewness and kurtosis are then undefined (0/0) and a
/// report should say "constant" rather than carry NaN.
pub fn moments(x: &[f64]) -> Result<Moments, AnalysisError> {
    let n = x.len();
    if n < 2 {
        return Err(AnalysisError::TooFewSamples {
            step: "moments",
            needed: 2,
            got: n,
        });
    }
    let nf = n as f64;
    let first_mean = accurate_sum(x) / nf;
    if !first_mean.is_finite() {
        check_finite(x, "moments")?;
        // All samples finite but their sum overflowed.
        return Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: "moments: the sum of the samples overflows f64".into(),
        });
    }
    let [s1, s2, s3, s4] = central_power_sums(x, first_mean);
    if ![s2, s3, s4].iter().all(|v| v.is_finite()) {
        return Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: "moments: the fourth powers of the deviations overflow f64".into(),
        });
    }
    // Shift the raw power sums from `first_mean` to the exact mean `first_mean + delta`.
    let delta = s1 / nf;
    let (a2, a3, a4) = (s2 / nf, s3 / nf, s4 / nf);
    let d2 = delta * delta;
    let m2 = (a2 - d2).max(0.0);
    let m3 = a3 - 3.0 * delta * a2 + 2.0 * d2 * delta;
    let m4 = a4 - 4.0 * delta * a3 + 6.0 * d2 * a2 - 3.0 * d2 * d2;
    let mean = first_mean + delta;

    let rounding_level = 4.0 * f64::EPSILON * mean.abs();
    if m2 == 0.0 || m2 <= rounding_level * rounding_level {
        return Err(AnalysisError::ZeroVariance);
    }
    let skewness = m3 / (m2 * m2.sqrt());
    let kurtosis = m4 / (m2 * m2);
    let excess = kurtosis - 3.0;
    let jarque_bera = nf / 6.0 * (skewness * skewness + excess * excess / 4.0);
    Ok(Moments {
        n,
        mean_nm: mean,
        variance_population_nm2: m2,
        variance_sample_nm2: m2 * nf / (nf - 1.0),
        std_dev_nm: m2.sqrt(),
        skewness,
        kurtosis,
        jarque_bera,
        jarque_bera_p: (-jarque_bera / 2.0).exp(),
    })
}

/// Significance level of the normality verdict unless the caller chooses another.
pub const DEFAULT_NORMALITY_ALPHA: f64 = 0.05;

/// The normality verdict for the report, with the numbers and the rule behind it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normality {
    /// Skewness g1 (0 for a Gaussian).
    pub skewness: f64,
    /// Pearson kurtosis b2 (3 for a Gaussian).
    pub kurtosis: f64,
    /// Jarque-Bera p-value.
    pub jarque_bera_p: f64,
    /// Significance level the p-value was compared with.
    pub alpha: f64,
    /// `jarque_bera_p >= alpha`.
    pub normal: bool,
    /// The rule that made the verdict, in words, with the numbers.
    pub rule: String,
}

/// Normality verdict by the Jarque-Bera test: normal when `p >= alpha`.
///
/// The paper judges normality by eye from skewness near 0 and kurtosis near 3. The
/// Jarque-Bera test turns exactly those two numbers into a p-value, so it is the same
/// criterion made explicit. Its power grows with n: on 1e7 samples it already rejects
/// |g1| ~ 0.002, so the paper's own values (g1 = -0.0353, b2 = 2.9365, JB ~ 3.8e3) would be
/// judged non-normal by it; the report therefore carries g1 and b2 alongside the verdict.
///
/// Errors: `alpha` outside (0, 1).
pub fn normality(m: &Moments, alpha: f64) -> Result<Normality, AnalysisError> {
    if !(alpha > 0.0 && alpha < 1.0) {
        return Err(AnalysisError::InvalidOption {
            name: "alpha",
            reason: format!("the normality significance level must be in (0, 1), got {alpha}"),
        });
    }
    let normal = m.jarque_bera_p >= alpha;
    let rule = format!(
        "Jarque-Bera: JB = n/6 (g1^2 + (b2 - 3)^2/4) = {:.6} with n = {}, g1 = {:.6}, \
         b2 = {:.6}; p = exp(-JB/2) = {:.6} {} alpha = {} -> {}",
        m.jarque_bera,
        m.n,
        m.skewness,
        m.kurtosis,
        m.jarque_bera_p,
        if normal { ">=" } else { "<" },
        alpha,
        if normal { "normal" } else { "not normal" },
    );
    Ok(Normality {
        skewness: m.skewness,
        kurtosis: m.kurtosis,
        jarque_bera_p: m.jarque_bera_p,
        alpha,
        normal,
        rule,
    })
}
