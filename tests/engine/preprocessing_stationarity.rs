//! Runs test, differencing and mean removal against the statsmodels reference
//! (`runs_test_20seg_mean` in `tests/data/ref_results.json`), Bendat & Piersol's table of the
//! run distribution, brute-force enumeration of arrangements, and analytic cases.

use crate::reference_support;
use driftlab::analysis::AnalysisError;
use driftlab::analysis::stationarity::{
    DEFAULT_ALPHA, DEFAULT_SEGMENTS, SegmentStatistic, difference, remove_mean,
    runs_acceptance_range, runs_pmf, runs_test,
};
use reference_support::{Rng, assert_rel, ref_column, ref_results};

/// Distribution of the number of runs by enumerating every arrangement of n1 ones and n2
/// zeros (bit masks), as exact counts over C(n1 + n2, n1).
fn brute_force_counts(n1: usize, n2: usize) -> (Vec<u64>, u64) {
    let n = n1 + n2;
    let mut counts = vec![0u64; n + 1];
    let mut total = 0;
    for mask in 0u32..(1u32 << n) {
        if mask.count_ones() as usize != n1 {
            continue;
        }
        total += 1;
        let mut runs = 1;
        for i in 1..n {
            if (mask >> i) & 1 != (mask >> (i - 1)) & 1 {
                runs += 1;
            }
        }
        counts[runs] += 1;
    }
    (counts, total)
}

/// Bendat-Piersol's region from exact counts: largest lower with P(R <= lower) <= alpha/2,
/// smallest upper with P(R > upper) <= alpha/2, in integer arithmetic (alpha = num/den).
fn region_from_counts(counts: &[u64], total: u64, num: u64, den: u64) -> (usize, usize, u64) {
    // P <= num/(2 den)  <=>  2 den count <= num total
    let ok = |c: u64| 2 * den * c <= num * total;
    let mut lower = 0;
    let mut cum = 0;
    for (r, &c) in counts.iter().enumerate() {
        if ok(cum + c) {
            cum += c;
            lower = r;
        } else {
            break;
        }
    }
    let mut upper = counts.len() - 1;
    let mut tail = 0;
    for r in (1..counts.len()).rev() {
        if ok(tail + counts[r]) {
            tail += counts[r];
            upper = r - 1;
        } else {
            break;
        }
    }
    (lower, upper, cum + tail)
}

#[test]
fn reference_20_segment_mean_runs_test() {
    let z = ref_column(2);
    let r = ref_results();
    let r = &r["runs_test_20seg_mean"];
    let t = runs_test(&z, DEFAULT_SEGMENTS, SegmentStatistic::Mean, DEFAULT_ALPHA).unwrap();
    assert_eq!(t.segments, r["nseg"].as_u64().unwrap() as usize);
    assert_eq!(t.segment_len, 1000);
    assert_eq!(t.samples_dropped, 0);
    assert_eq!((t.n_above, t.n_below), (10, 10));
    assert_eq!(t.runs, r["runs"].as_u64().unwrap() as usize);
    assert_rel(
        t.expected_runs,
        r["expected"].as_f64().unwrap(),
        1e-15,
        "expected runs",
    );
    assert_rel(
        t.variance,
        r["variance"].as_f64().unwrap(),
        1e-14,
        "variance",
    );
    assert_rel(t.z, r["z"].as_f64().unwrap(), 1e-13, "z");
    assert_rel(t.z, r["sm_z"].as_f64().unwrap(), 1e-13, "statsmodels z");
    assert_eq!(t.accept_lower, r["table_lower"].as_u64().unwrap() as usize);
    assert_eq!(t.accept_upper, r["table_upper"].as_u64().unwrap() as usize);
    let size = r["exact_size"].as_f64().unwrap();
    assert!(
        (t.exact_size - size).abs() <= 1e-12,
        "exact size {} vs {size}",
        t.exact_size
    );
    assert_eq!(t.stationary, r["accept_table"].as_bool().unwrap());
    assert!(t.stationary);
}

/// Rows of Bendat & Piersol, Random Data, Table A.6 (percentage points r_{n;1-a/2} and
/// r_{n;a/2} of the run distribution, n = N/2) at alpha = 0.05 and 0.10.
#[test]
fn bendat_piersol_table_rows() {
    let rows_05 = [
        (5, 2, 9),
        (10, 6, 15),
        (20, 14, 27),
        (50, 40, 61),
        (100, 86, 115),
    ];
    for (n, lo, up) in rows_05 {
        let (l, u, size) = runs_acceptance_range(n, n, 0.05);
        assert_eq!((l, u), (lo, up), "N = {} at 5 %", 2 * n);
        assert!(size > 0.0 && size <= 0.05);
    }
    let rows_10 = [(5, 3, 8), (10, 6, 15), (20, 15, 26)];
    for (n, lo, up) in rows_10 {
        let (l, u, _) = runs_acceptance_range(n, n, 0.10);
        assert_eq!((l, u), (lo, up), "N = {} at 10 %", 2 * n);
    }
}

/// Too few segments cannot reject at 5 %: for 4 + 4 the two-run arrangements alone have
/// probability 2/70 > 0.025; 5 + 4 is the smallest split that can (2/126 <= 0.025).
#[test]
fn smallest_segment_counts() {
    assert_eq!(runs_acceptance_range(4, 4, 0.05), (1, 8, 0.0));
    let (lo, up, size) = runs_acceptance_range(5, 4, 0.05);
    assert_eq!((lo, up), (2, 8));
    assert!((size - 2.0 / 84.0).abs() < 1e-15, "size {size}");
}

#[test]
fn exact_distribution_matches_brute_force_enumeration() {
    for (n1, n2) in [
        (10, 10),
        (5, 5),
        (4, 7),
        (7, 4),
        (6, 3),
        (1, 5),
        (2, 2),
        (11, 9),
    ] {
        let (counts, total) = brute_force_counts(n1, n2);
        let pmf = runs_pmf(n1, n2);
        assert_eq!(pmf.len(), counts.len());
        for (r, (&p, &c)) in pmf.iter().zip(&counts).enumerate() {
            let want = c as f64 / total as f64;
            assert!(
                (p - want).abs() <= 1e-14,
                "({n1},{n2}) r = {r}: {p} vs {want}"
            );
        }
        for (num, den) in [(5, 100), (10, 100), (1, 100)] {
            let alpha = num as f64 / den as f64;
            let (lo, up, outside) = region_from_counts(&counts, total, num, den);
            let (l, u, size) = runs_acceptance_range(n1, n2, alpha);
            assert_eq!((l, u), (lo, up), "({n1},{n2}) alpha {alpha}");
            let want = outside as f64 / total as f64;
            assert!(
                (size - want).abs() <= 1e-14,
                "({n1},{n2}) size {size} vs {want}"
            );
        }
    }
    // n1 = n2 = 10: 6844 of the C(20,10) = 184756 arrangements fall outside 6 < r <= 15.
    let (counts, total) = brute_force_counts(10, 10);
    let (lo, up, outside) = region_from_counts(&counts, total, 5, 100);
    assert_eq!((lo, up, total), (6, 15, 184_756));
    assert!((outside as f64 / total as f64 - 0.03704345190413309).abs() < 1e-15);
}

#[test]
fn large_segment_counts_give_a_proper_distribution() {
    for (n1, n2) in [(500, 500), (1000, 999), (3, 2000)] {
        let pmf = runs_pmf(n1, n2);
        let total: f64 = pmf.iter().sum();
        assert!((total - 1.0).abs() < 1e-10, "({n1},{n2}) sums to {total}");
        let mean: f64 = pmf.iter().enumerate().map(|(r, p)| r as f64 * p).sum();
        let (a, b) = (n1 as f64, n2 as f64);
        assert_rel(mean, 2.0 * a * b / (a + b) + 1.0, 1e-10, "mean of runs");
    }
}

/// Expected runs and variance in the result agree with the moments of the enumerated
/// distribution, also for an odd segment count (21 segments -> 11 above, 10 below).
#[test]
fn expected_runs_and_variance_match_enumeration_for_odd_segments() {
    let mut rng = Rng(7);
    let x: Vec<f64> = (0..21 * 50 + 3).map(|_| rng.normal()).collect();
    let t = runs_test(&x, 21, SegmentStatistic::Mean, 0.05).unwrap();
    assert_eq!((t.n_above, t.n_below), (11, 10));
    assert_eq!((t.segment_len, t.samples_dropped), (50, 3));
    let (counts, total) = brute_force_counts(11, 10);
    let p = |c: u64| c as f64 / total as f64;
    let mean: f64 = counts
        .iter()
        .enumerate()
        .map(|(r, &c)| r as f64 * p(c))
        .sum();
    let var: f64 = counts
        .iter()
        .enumerate()
        .map(|(r, &c)| (r as f64 - mean).powi(2) * p(c))
        .sum();
    assert_rel(t.expected_runs, mean, 1e-12, "expected runs");
    assert_rel(t.variance, var, 1e-12, "variance");
}

/// The segment means of independent noise are a random order: over many series the test
/// rejects with frequency close to its exact size 0.0370 (4000 trials, sd 0.003).
#[test]
fn rejection_rate_of_white_noise_is_the_exact_size() {
    let mut rng = Rng(12345);
    let trials = 4000;
    let mut rejected = 0;
    let mut x = vec![0.0; 20 * 8];
    for _ in 0..trials {
        x.iter_mut().for_each(|v| *v = rng.normal());
        let t = runs_test(&x, 20, SegmentStatistic::Mean, 0.05).unwrap();
        rejected += usize::from(!t.stationary);
    }
    let rate = rejected as f64 / trials as f64;
    assert!((rate - 0.03704).abs() < 0.012, "rejection rate {rate}");
}

#[test]
fn linear_trend_gives_two_runs_and_is_rejected() {
    let x: Vec<f64> = (0..100_000).map(|i| 1e9 + 0.01 * i as f64).collect();
    let t = runs_test(&x, 20, SegmentStatistic::Mean, 0.05).unwrap();
    assert_eq!(t.runs, 2);
    assert!(!t.stationary);
    assert!(t.z < -3.0);
    // Differencing removes the trend: the differences are constant.
    let d = difference(&x);
    assert_eq!(d.len(), x.len() - 1);
    assert!(d.iter().all(|v| (v - 0.01).abs() < 1e-6));
}

#[test]
fn doubling_variance_is_rejected_by_mean_square() {
    let mut rng = Rng(99);
    let n = 200_000;
    let x: Vec<f64> = (0..n)
        .map(|i| rng.normal() * if i < n / 2 { 1.0 } else { 2f64.sqrt() })
        .collect();
    let t = runs_test(&x, 20, SegmentStatistic::MeanSquare, 0.05).unwrap();
    assert_eq!(t.statistic, SegmentStatistic::MeanSquare);
    assert_eq!(t.runs, 2);
    assert!(!t.stationary);
}

#[test]
fn invalid_input_gives_errors() {
    let x: Vec<f64> = (0..100).map(|i| (i as f64).sin()).collect();
    for segments in [0, 1, 3] {
        assert!(matches!(
            runs_test(&x, segments, SegmentStatistic::Mean, 0.05),
            Err(AnalysisError::InvalidOption {
                name: "segments",
                ..
            })
        ));
    }
    assert!(matches!(
        runs_test(&x[..10], 20, SegmentStatistic::Mean, 0.05),
        Err(AnalysisError::TooFewSamples {
            needed: 20,
            got: 10,
            ..
        })
    ));
    for alpha in [0.0, 1.0, f64::NAN, -1.0] {
        assert!(matches!(
            runs_test(&x, 20, SegmentStatistic::Mean, alpha),
            Err(AnalysisError::InvalidOption { name: "alpha", .. })
        ));
    }
    assert_eq!(
        runs_test(&[3.0; 100], 20, SegmentStatistic::Mean, 0.05),
        Err(AnalysisError::ZeroVariance)
    );
    // Ties: segment means 1, 1, 1, 2 have median 1 and nothing below it.
    assert!(matches!(
        runs_test(&[1.0, 1.0, 1.0, 2.0], 4, SegmentStatistic::Mean, 0.05),
        Err(AnalysisError::InvalidOption {
            name: "segments",
            ..
        })
    ));
    let mut bad = x.clone();
    bad[57] = f64::NAN;
    match runs_test(&bad, 20, SegmentStatistic::Mean, 0.05) {
        Err(AnalysisError::InvalidOption { reason, .. }) => assert!(reason.contains("57")),
        other => panic!("expected an error naming sample 57, got {other:?}"),
    }
}

#[test]
fn difference_and_remove_mean() {
    assert_eq!(difference(&[1.0, 4.0, 9.0, 16.0]), vec![3.0, 5.0, 7.0]);
    assert!(difference(&[1.0]).is_empty());
    assert!(difference(&[]).is_empty());

    // 1e9 + (0, 0, 0, 4) repeated: mean 1e9 + 1 exactly, deviations (-1, -1, -1, 3) exactly.
    let mut x: Vec<f64> = (0..4_000_000)
        .map(|i| 1e9 + if i % 4 == 3 { 4.0 } else { 0.0 })
        .collect();
    let mean = remove_mean(&mut x);
    assert_eq!(mean, 1e9 + 1.0);
    assert!(
        x.iter()
            .enumerate()
            .all(|(i, &v)| v == if i % 4 == 3 { 3.0 } else { -1.0 })
    );

    let mut empty: [f64; 0] = [];
    assert_eq!(remove_mean(&mut empty), 0.0);
}
