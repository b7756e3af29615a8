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
//! Accuracy with one read of the data: the series is cut into blocks of 256 samples. In each
//! block the sums of powers of the deviations from a provisional centre (the previous block's
//! mean; the first sample for the first block) are shifted exactly to the block mean, as in
//! the corrected two-pass scheme of Chan, Golub & LeVeque (Amer. Statistician 37:242, 1983).
//! Blocks are merged with Pebay's update formulas for central sums (Sandia report
//! SAND2008-6212, 2008), which never form raw power sums, and means are carried relative to
//! the first sample, so their rounding scales with the spread of the data, not with a common
//! offset: 1e9 nm of offset on 1e7 samples costs no accuracy. A poor provisional centre (a
//! jump, an outlier) costs about `eps n_b |mean_b - centre|^p` in `M_p`, the order of the
//! rounding of the between-block term that the merge adds anyway.
//!
//! Complexity O(n) time, one read of the data; O(1) memory. `accurate_sum`, the blocked
//! compensated sum shared with the other modules of this layer, lives here too.

use serde::{Deserialize, Serialize};

use super::AnalysisError;

/// Samples per block: summed by plain independent accumulators before the block is folded
/// into the compensated total (or merged into the moments); short enough to bound the
/// plain-sum error and stay in L1 cache, long enough to amortise the folding.
pub(crate) const BLOCK: usize = 256;
/// Independent accumulators per block, so the compiler can vectorise the inner loop.
const LANES: usize = 8;
/// Samples per step of the power-sum loop (four sums each).
const POWER_LANES: usize = 4;

/// Neumaier's compensated accumulator (Kahan-Babuska): the running sum and the lost low-order
/// part, which is only added back at the end.
#[derive(Clone, Copy, Default)]
pub(crate) struct Neumaier {
    sum: f64,
    compensation: f64,
}

impl Neumaier {
    pub(crate) fn add(&mut self, value: f64) {
        let t = self.sum + value;
        if self.sum.abs() >= value.abs() {
            self.compensation += (self.sum - t) + value;
        } else {
            self.compensation += (value - t) + self.sum;
        }
        self.sum = t;
    }

    pub(crate) fn total(self) -> f64 {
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
        total.add(lane_sum(block));
    }
    total.total()
}

/// Central sums of one set of samples: count, mean and `M_p = sum (x - mean)^p`, p = 2, 3, 4.
/// The mean is stored relative to a reference value (the first sample), so that its
/// rounding is relative to the spread of the data, not to a large common offset.
#[derive(Clone, Copy)]
struct Central {
    n: f64,
    mean_rel: f64,
    m2: f64,
    m3: f64,
    m4: f64,
}

impl Central {
    /// Central sums of one block from a single read: the sums of powers of `x - centre`
    /// (`centre` is a provisional centre, the previous block's mean) shifted exactly to the
    /// block mean. The mean is returned relative to `reference`.
    fn of_block(block: &[f64], centre: f64, reference: f64) -> Central {
        let n = block.len() as f64;
        // Per lane the four sums side by side: this layout vectorises best (measured ~3x
        // faster than four separate lane arrays).
        let mut lanes = [[0.0f64; 4]; POWER_LANES];
        let mut chunks = block.chunks_exact(POWER_LANES);
        for c in &mut chunks {
            for j in 0..POWER_LANES {
                let d = c[j] - centre;
                let d2 = d * d;
                lanes[j][0] += d;
                lanes[j][1] += d2;
                lanes[j][2] += d2 * d;
                lanes[j][3] += d2 * d2;
            }
        }
        let mut b = [0.0f64; 4];
        for acc in &lanes {
            for (t, v) in b.iter_mut().zip(acc) {
                *t += v;
            }
        }
        for &v in chunks.remainder() {
            let d = v - centre;
            let d2 = d * d;
            b[0] += d;
            b[1] += d2;
            b[2] += d2 * d;
            b[3] += d2 * d2;
        }
        // The deviations from `centre` have mean `delta`: move the sums to the block mean.
        let [t1, t2, t3, t4] = b;
        let delta = t1 / n;
        let d2 = delta * delta;
        Central {
            n,
            // `centre - reference` is exact when both are close (Sterbenz).
            mean_rel: (centre - reference) + delta,
            m2: t2 - n * d2,
            m3: t3 - 3.0 * delta * t2 + 2.0 * n * d2 * delta,
            m4: t4 - 4.0 * delta * t3 + 6.0 * d2 * t2 - 3.0 * n * d2 * d2,
        }
    }

    /// Central sums of the union of two sets (Pebay, Sandia report SAND2008-6212, eq. 3.1):
    /// exact in exact arithmetic, and free of the cancellation of raw power sums.
    fn merge(self, b: Central) -> Central {
        let a = self;
        let n = a.n + b.n;
        let delta = b.mean_rel - a.mean_rel;
        let d_n = delta / n;
        let d2 = delta * delta;
        let ab = a.n * b.n;
        Central {
            n,
            mean_rel: a.mean_rel + b.n * d_n,
            m2: a.m2 + b.m2 + d2 * ab / n,
            m3: a.m3
                + b.m3
                + d2 * delta * ab * (a.n - b.n) / (n * n)
                + 3.0 * d_n * (a.n * b.m2 - b.n * a.m2),
            m4: a.m4
                + b.m4
                + d2 * d2 * ab * (a.n * a.n - ab + b.n * b.n) / (n * n * n)
                + 6.0 * d2 * (a.n * a.n * b.m2 + b.n * b.n * a.m2) / (n * n)
                + 4.0 * d_n * (a.n * b.m3 - b.n * a.m3),
        }
    }
}

/// Plain sum with independent lane accumulators (vectorisable), for short slices.
pub(crate) fn lane_sum(x: &[f64]) -> f64 {
    let mut lanes = [0.0f64; LANES];
    let mut chunks = x.chunks_exact(LANES);
    for c in &mut chunks {
        for (acc, &v) in lanes.iter_mut().zip(c) {
            *acc += v;
        }
    }
    lanes.iter().sum::<f64>() + chunks.remainder().iter().sum::<f64>()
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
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
    // The first sample is the reference of all means and the first block's provisional
    // centre; each later block starts from the previous block's mean.
    let reference = x[0];
    let mut blocks = x.chunks(BLOCK);
    let mut c = Central::of_block(blocks.next().unwrap_or_default(), reference, reference);
    let mut guess = reference + c.mean_rel;
    for block in blocks {
        let b = Central::of_block(block, guess, reference);
        guess = reference + b.mean_rel;
        c = c.merge(b);
    }
    let mean = reference + c.mean_rel;
    if ![mean, c.m2, c.m3, c.m4].iter().all(|v| v.is_finite()) {
        check_finite(x, "moments")?;
        return Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: "moments: the fourth powers of the deviations overflow f64".into(),
        });
    }
    let m2 = (c.m2 / nf).max(0.0);
    let m3 = c.m3 / nf;
    let m4 = c.m4 / nf;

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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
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
