//! Stationarity check by the runs test of the paper's section 3.1, and the two transformations
//! the preprocessing applies (differencing, mean removal).
//!
//! Reference: J. S. Bendat & A. G. Piersol, *Random Data: Analysis and Measurement
//! Procedures* (Wiley), sections 4.5.2 (run test) and 10.4 (test for stationarity), and its
//! Table A.6 of the run distribution. The record is split into `segments` equal segments
//! (default 20); leftover samples at the end (`len % segments`) are dropped. Each segment
//! gives one statistic, its mean or its mean square (the mean of `x^2`, not demeaned: remove
//! the mean first when the question is a change of variance). A statistic counts as "above"
//! when it is `>=` the median of the statistics, otherwise "below" (the rule of statsmodels'
//! `runstest_1samp(cutoff='median')`; with an even count and distinct values this splits
//! them half and half, with an odd count the median value itself is "above"). A run is a
//! maximal stretch of consecutive segments on the same side.
//!
//! For `n1` above and `n2` below, `n = n1 + n2`, a random order gives
//! `E[r] = 2 n1 n2 / n + 1`, `Var[r] = 2 n1 n2 (2 n1 n2 - n) / (n^2 (n - 1))`,
//! `z = (r - E[r]) / sqrt(Var[r])` (no continuity correction), and the exact distribution
//! (`C(a, b)` binomial coefficients)
//! `P(r = 2k) = 2 C(n1-1, k-1) C(n2-1, k-1) / C(n, n1)`,
//! `P(r = 2k+1) = [C(n1-1, k) C(n2-1, k-1) + C(n1-1, k-1) C(n2-1, k)] / C(n, n1)`.
//! The verdict uses the exact distribution, as the table does: with Bendat-Piersol's
//! `P(r > r_{n;a}) = a`, the two-sided region at level `alpha` is `lower < r <= upper` with
//! `lower` the largest r such that `P(R <= r) <= alpha/2` and `upper` the smallest r such that
//! `P(R > r) <= alpha/2`; `exact_size = P(R <= lower) + P(R > upper) <= alpha` is the
//! attainable size. For 20 segments at 5 % this is `6 < r <= 15`, size 0.0370434519.
//!
//! Complexity: one pass over the samples (segment sums), O(segments log segments) for the
//! median and O(segments) for the exact distribution; memory O(segments).
//!
//! [`prepare`] is the whole preprocessing of a raw record (moments, mean, demeaned copy,
//! both runs tests) with the same numbers as those steps called one by one, in two passes
//! over the record instead of six, each split over two threads for records of 2^20 samples
//! or more: on 1e7 samples about 0.045 s of wall time on two cores instead of 0.09-0.11 s
//! on one. Memory: the copy (N values).

use serde::{Deserialize, Serialize};
use statrs::function::factorial::ln_binomial;

use super::AnalysisError;
use super::correlation::worker_count;
use super::interrupt::{Interrupt, POLL_STRIDE};
use super::moments::{self, BLOCK, Moments, Neumaier, accurate_sum, check_finite, lane_sum};

/// Number of segments of the paper's (and the reference's) runs test.
pub const DEFAULT_SEGMENTS: usize = 20;
/// Fewest segments accepted: below this the median split leaves at most one segment per side.
/// Note that at `alpha = 0.05` fewer than 9 segments can never reject (`exact_size` is 0:
/// even the two-run arrangement is more likely than 2.5 %).
pub const MIN_SEGMENTS: usize = 4;
/// Significance level of the runs test unless the caller chooses another.
pub const DEFAULT_ALPHA: f64 = 0.05;

/// Relative slack when comparing a cumulative probability with `alpha/2`, so that a tail that
/// equals `alpha/2` exactly (in exact arithmetic) is not lost to rounding.
const TAIL_TOLERANCE: f64 = 1e-12;

/// The per-segment statistic the runs test orders.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SegmentStatistic {
    /// Segment mean: detects a drifting level.
    Mean,
    /// Segment mean square (mean of `x^2`): detects a changing power.
    MeanSquare,
}

/// Result of the runs test, with its counts, the expected range and the verdict.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct RunsTest {
    /// The per-segment statistic used.
    pub statistic: SegmentStatistic,
    /// Number of segments.
    pub segments: usize,
    /// Samples per segment.
    pub segment_len: usize,
    /// Samples left over at the end of the record and not used.
    pub samples_dropped: usize,
    /// Median of the segment statistics (nm for the mean, nm^2 for the mean square).
    pub median: f64,
    /// Segments whose statistic is `>=` the median.
    pub n_above: usize,
    /// Segments whose statistic is `<` the median.
    pub n_below: usize,
    /// Number of runs observed.
    pub runs: usize,
    /// Expected number of runs for a random order, `2 n1 n2 / n + 1`.
    pub expected_runs: f64,
    /// Variance of the number of runs for a random order.
    pub variance: f64,
    /// `(runs - expected_runs) / sqrt(variance)`, no continuity correction.
    pub z: f64,
    /// Two-sided significance level.
    pub alpha: f64,
    /// Lower bound of the acceptance region, exclusive: accept when `runs > accept_lower`.
    pub accept_lower: usize,
    /// Upper bound of the acceptance region, inclusive: accept when `runs <= accept_upper`.
    pub accept_upper: usize,
    /// Exact probability of rejecting a random order, `P(R <= lower) + P(R > upper)`.
    pub exact_size: f64,
    /// `accept_lower < runs <= accept_upper`: no evidence against stationarity.
    pub stationary: bool,
}

/// Runs test for stationarity (see the module doc).
///
/// Errors: `segments < MIN_SEGMENTS` or more segments than samples, `alpha` outside (0, 1),
/// a non-finite sample, [`AnalysisError::ZeroVariance`] when all segment statistics are
/// equal, and `InvalidOption` when ties at the median leave no segment below it.
pub fn runs_test(
    x: &[f64],
    segments: usize,
    statistic: SegmentStatistic,
    alpha: f64,
) -> Result<RunsTest, AnalysisError> {
    check_runs_options(x.len(), segments, alpha)?;
    let segment_len = x.len() / segments;
    let used = segment_len * segments;
    let stats: Vec<f64> = x[..used]
        .chunks_exact(segment_len)
        .map(|seg| match statistic {
            SegmentStatistic::Mean => accurate_sum(seg) / segment_len as f64,
            SegmentStatistic::MeanSquare => mean_square(seg),
        })
        .collect();
    runs_test_from_stats(x, stats, statistic, alpha)
}

/// Checks of [`runs_test`] that come before any statistic is computed.
fn check_runs_options(n: usize, segments: usize, alpha: f64) -> Result<(), AnalysisError> {
    if segments < MIN_SEGMENTS {
        return Err(AnalysisError::InvalidOption {
            name: "segments",
            reason: format!("the runs test needs at least {MIN_SEGMENTS} segments, got {segments}"),
        });
    }
    if n < segments {
        return Err(AnalysisError::TooFewSamples {
            step: "runs test (one sample per segment)",
            needed: segments,
            got: n,
        });
    }
    check_alpha(alpha)
}

/// The runs test of `x` from its segment statistics (one per segment, in order).
fn runs_test_from_stats(
    x: &[f64],
    mut stats: Vec<f64>,
    statistic: SegmentStatistic,
    alpha: f64,
) -> Result<RunsTest, AnalysisError> {
    let segments = stats.len();
    let segment_len = x.len() / segments;
    let used = segment_len * segments;
    if let Some(i) = stats.iter().position(|s| !s.is_finite()) {
        // The first non-finite sample lies in the first segment whose statistic is not finite.
        check_finite(&x[..(i + 1) * segment_len], "runs test")?;
        return Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: format!("runs test: the statistic of segment {i} overflows f64"),
        });
    }

    let median = median_of(&stats);
    let n_above = stats.iter().filter(|&&s| s >= median).count();
    let n_below = segments - n_above;
    if n_below == 0 {
        if stats.iter().all(|&s| s == stats[0]) {
            return Err(AnalysisError::ZeroVariance);
        }
        return Err(AnalysisError::InvalidOption {
            name: "segments",
            reason: format!(
                "runs test: every segment statistic is >= the median {median} (ties), so \
                 there is nothing below it; try another segment count"
            ),
        });
    }
    let mut runs = 1;
    for w in stats.windows(2) {
        if (w[0] >= median) != (w[1] >= median) {
            runs += 1;
        }
    }
    stats.clear();

    let (n1, n2, n) = (n_above as f64, n_below as f64, segments as f64);
    let expected_runs = 2.0 * n1 * n2 / n + 1.0;
    let variance = 2.0 * n1 * n2 * (2.0 * n1 * n2 - n) / (n * n * (n - 1.0));
    let z = (runs as f64 - expected_runs) / variance.sqrt();
    let (accept_lower, accept_upper, exact_size) = runs_acceptance_range(n_above, n_below, alpha);
    Ok(RunsTest {
        statistic,
        segments,
        segment_len,
        samples_dropped: x.len() - used,
        median,
        n_above,
        n_below,
        runs,
        expected_runs,
        variance,
        z,
        alpha,
        accept_lower,
        accept_upper,
        exact_size,
        stationary: accept_lower < runs && runs <= accept_upper,
    })
}

fn check_alpha(alpha: f64) -> Result<(), AnalysisError> {
    if alpha > 0.0 && alpha < 1.0 {
        Ok(())
    } else {
        Err(AnalysisError::InvalidOption {
            name: "alpha",
            reason: format!("the runs-test significance level must be in (0, 1), got {alpha}"),
        })
    }
}

fn mean_square(seg: &[f64]) -> f64 {
    let mut lanes = [0.0f64; 8];
    let mut chunks = seg.chunks_exact(8);
    for c in &mut chunks {
        for (acc, &v) in lanes.iter_mut().zip(c) {
            *acc += v * v;
        }
    }
    let tail: f64 = chunks.remainder().iter().map(|v| v * v).sum();
    (lanes.iter().sum::<f64>() + tail) / seg.len() as f64
}

/// Median of finite values: the middle one, or the mean of the two middle ones.
fn median_of(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let m = sorted.len() / 2;
    if sorted.len() % 2 == 1 {
        sorted[m]
    } else {
        0.5 * (sorted[m - 1] + sorted[m])
    }
}

/// Exact distribution of the number of runs of `n1` items of one kind and `n2` of the other in
/// random order: element `r` is `P(R = r)`, for `r = 0..=n1 + n2`.
///
/// When one kind is absent there is a single run (or none for an empty sequence).
/// Probabilities come from log binomial coefficients, relative error about 1e-14 for a few
/// hundred segments.
pub fn runs_pmf(n1: usize, n2: usize) -> Vec<f64> {
    let n = n1 + n2;
    let mut pmf = vec![0.0; n + 1];
    if n1 == 0 || n2 == 0 {
        pmf[usize::from(n > 0)] = 1.0;
        return pmf;
    }
    let (a, b) = (n1 as u64 - 1, n2 as u64 - 1);
    let ln_total = ln_binomial(n as u64, n1 as u64);
    // ln C(m, j), -inf outside 0..=m so that impossible terms vanish.
    let ln_c = |m: u64, j: u64| {
        if j > m {
            f64::NEG_INFINITY
        } else {
            ln_binomial(m, j)
        }
    };
    for (r, p) in pmf.iter_mut().enumerate().skip(2) {
        let k = (r / 2) as u64;
        *p = if r % 2 == 0 {
            2.0 * (ln_c(a, k - 1) + ln_c(b, k - 1) - ln_total).exp()
        } else {
            (ln_c(a, k) + ln_c(b, k - 1) - ln_total).exp()
                + (ln_c(a, k - 1) + ln_c(b, k) - ln_total).exp()
        };
    }
    pmf
}

/// Two-sided acceptance region of the runs test for `n1` and `n2` items at level `alpha`,
/// from the exact distribution: `(lower, upper, exact_size)`, accept `lower < r <= upper`.
///
/// `lower` is the largest r with `P(R <= r) <= alpha/2` (0 when none; a region that cannot
/// reject on that side), `upper` the smallest r with `P(R > r) <= alpha/2`, and `exact_size`
/// the probability that a random order falls outside. For `n1 = n2 = 10` at 0.05:
/// `(6, 15, 0.0370434519...)`, Bendat & Piersol's Table A.6 row n = 10.
/// `alpha` outside (0, 1) is clamped into [0, 1] (0 accepts everything).
pub fn runs_acceptance_range(n1: usize, n2: usize, alpha: f64) -> (usize, usize, f64) {
    let pmf = runs_pmf(n1, n2);
    let half = if alpha.is_nan() {
        0.0
    } else {
        alpha.clamp(0.0, 1.0) / 2.0
    };
    let limit = half * (1.0 + TAIL_TOLERANCE);

    let mut lower = 0;
    let mut lower_tail = 0.0;
    let mut cumulative = 0.0;
    for (r, &p) in pmf.iter().enumerate() {
        cumulative += p;
        if cumulative <= limit {
            lower = r;
            lower_tail = cumulative;
        } else {
            break;
        }
    }

    let top = pmf.len() - 1;
    let mut upper = top;
    let mut upper_tail = 0.0;
    let mut survival = 0.0; // P(R > r - 1) while r walks down
    for r in (1..=top).rev() {
        survival += pmf[r];
        if survival <= limit {
            upper = r - 1;
            upper_tail = survival;
        } else {
            break;
        }
    }
    (lower, upper, lower_tail + upper_tail)
}

/// The preprocessing of a raw record in two passes on up to two threads (see [`prepare`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Prepared {
    /// [`moments`](super::moments::moments) of the raw samples.
    pub moments: Moments,
    /// The mean removed, `accurate_sum(raw) / n` (as [`remove_mean`] computes it).
    pub mean_removed_nm: f64,
    /// `raw - mean_removed_nm`, sample by sample.
    pub demeaned: Vec<f64>,
    /// [`runs_test`] of `demeaned` on the segment means.
    pub runs_mean: RunsTest,
    /// [`runs_test`] of `demeaned` on the segment mean squares.
    pub runs_mean_square: RunsTest,
}

/// Samples per chunk of the fused copy-and-statistics pass: a multiple of the summation
/// block and of the lane count, so the per-segment sums are formed exactly as
/// [`runs_test`] forms them, while the chunk just written is still in cache.
const CHUNK: usize = 32 * BLOCK;

/// Chunks of the copy between two polls of the interrupt.
const CHUNKS_PER_POLL: usize = POLL_STRIDE.div_ceil(CHUNK);

/// Moments, the demeaned copy and both runs tests of a raw record, with exactly the numbers
/// of `moments(raw)`, `accurate_sum(raw) / n`, `raw.iter().map(|v| v - mean)` and
/// `runs_test(&demeaned, segments, Mean | MeanSquare, alpha)` called one after the other
/// (the same operations in the same order), and the same error for the same input: the
/// moments' first, then the runs tests' (means, then mean squares).
///
/// Cost: pass 1 reads the record for the moments on one thread while the other sums it for
/// the mean; pass 2 writes the demeaned copy and sums each segment's values and squares
/// from the chunk just written, the segments split between two threads (records of
/// 2^20 samples or more on a machine with two cores). Memory: the copy (N values).
/// `interrupt` is polled before each pass and every [`POLL_STRIDE`] samples of the second
/// (pass 1 is one read of the record and is not split).
pub fn prepare(
    raw: &[f64],
    segments: usize,
    alpha: f64,
    interrupt: Interrupt,
) -> Result<Prepared, AnalysisError> {
    interrupt.check()?;
    let n = raw.len();
    let two = worker_count(n) > 1;
    let (moments, mean) = if two {
        std::thread::scope(|s| {
            let sum = s.spawn(|| accurate_sum(raw));
            let m = moments::moments(raw);
            // A panic in the helper is a bug; re-raise it here.
            let total = sum.join().unwrap_or_else(|e| std::panic::resume_unwind(e));
            (m, total)
        })
    } else {
        (moments::moments(raw), accurate_sum(raw))
    };
    let moments = moments?;
    let mean_removed_nm = mean / n as f64;
    check_runs_options(n, segments, alpha)?;
    interrupt.check()?;

    let segment_len = n / segments;
    let mut demeaned = vec![0.0; n];
    let mut means = vec![0.0; segments];
    let mut squares = vec![0.0; segments];
    {
        let work = |raw: &[f64], out: &mut [f64], means: &mut [f64], squares: &mut [f64]| {
            for (((src, dst), m), q) in raw
                .chunks(segment_len)
                .zip(out.chunks_mut(segment_len))
                .zip(means.iter_mut())
                .zip(squares.iter_mut())
            {
                (*m, *q) = copy_segment(src, dst, mean_removed_nm, interrupt);
            }
        };
        let used = segment_len * segments;
        let (head, rest) = demeaned.split_at_mut(used);
        for (d, v) in rest.iter_mut().zip(&raw[used..]) {
            *d = v - mean_removed_nm;
        }
        if two && segments >= 2 {
            let first = segments / 2;
            let cut = first * segment_len;
            let (out_a, out_b) = head.split_at_mut(cut);
            let (means_a, means_b) = means.split_at_mut(first);
            let (sq_a, sq_b) = squares.split_at_mut(first);
            std::thread::scope(|s| {
                let work = &work;
                let other = s.spawn(move || work(&raw[cut..used], out_b, means_b, sq_b));
                work(&raw[..cut], out_a, means_a, sq_a);
                other
                    .join()
                    .unwrap_or_else(|e| std::panic::resume_unwind(e));
            });
        } else {
            work(&raw[..used], head, &mut means, &mut squares);
        }
    }
    interrupt.check()?;
    let runs_mean = runs_test_from_stats(&demeaned, means, SegmentStatistic::Mean, alpha)?;
    let runs_mean_square =
        runs_test_from_stats(&demeaned, squares, SegmentStatistic::MeanSquare, alpha)?;
    Ok(Prepared {
        moments,
        mean_removed_nm,
        demeaned,
        runs_mean,
        runs_mean_square,
    })
}

/// Writes `src - mean` into `dst` and returns the mean and the mean square of what it wrote,
/// summed as `accurate_sum` and `mean_square` sum a whole segment. Polls `interrupt` every
/// [`POLL_STRIDE`] samples and stops once it is raised, leaving meaningless values (the
/// caller checks it).
fn copy_segment(src: &[f64], dst: &mut [f64], mean: f64, interrupt: Interrupt) -> (f64, f64) {
    let len = src.len();
    let mut total = Neumaier::default();
    let mut lanes = [0.0f64; 8];
    let mut tail = 0.0;
    for (c, (s, d)) in src.chunks(CHUNK).zip(dst.chunks_mut(CHUNK)).enumerate() {
        if c % CHUNKS_PER_POLL == 0 && interrupt.is_raised() {
            break;
        }
        for (o, v) in d.iter_mut().zip(s) {
            *o = v - mean;
        }
        for block in d.chunks(BLOCK) {
            total.add(lane_sum(block));
        }
        let mut eights = d.chunks_exact(8);
        for c in &mut eights {
            for (acc, &v) in lanes.iter_mut().zip(c) {
                *acc += v * v;
            }
        }
        // Only the segment's last chunk can leave a remainder (CHUNK is a multiple of 8).
        tail += eights.remainder().iter().map(|v| v * v).sum::<f64>();
    }
    (
        total.total() / len as f64,
        (lanes.iter().sum::<f64>() + tail) / len as f64,
    )
}

/// First differences `x[i+1] - x[i]`, one shorter than `x` (empty for fewer than 2 samples):
/// the transformation applied when the runs test rejects stationarity.
pub fn difference(x: &[f64]) -> Vec<f64> {
    x.windows(2).map(|w| w[1] - w[0]).collect()
}

/// Subtracts the mean of `x` in place and returns it (compensated sum). An empty slice is
/// left alone and 0 is returned; a non-finite sample makes the mean, and so every value, NaN.
pub fn remove_mean(x: &mut [f64]) -> f64 {
    if x.is_empty() {
        return 0.0;
    }
    let mean = accurate_sum(x) / x.len() as f64;
    for v in x.iter_mut() {
        *v -= mean;
    }
    mean
}
