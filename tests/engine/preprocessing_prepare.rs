//! `stationarity::prepare` (two passes, two threads for long records) must give exactly the
//! numbers of the one-by-one preprocessing it replaces, whose parts are checked against the
//! scipy/statsmodels references in preprocessing_moments.rs and preprocessing_stationarity.rs:
//! `moments(raw)`, the mean `accurate_sum(raw) / n` (= what `remove_mean` subtracts), the
//! demeaned copy and both runs tests of it, and the same error for the same bad input.

use driftlab::analysis::AnalysisError;
use driftlab::analysis::interrupt::Interrupt;
use driftlab::analysis::moments::moments;
use driftlab::analysis::stationarity::{SegmentStatistic, prepare, remove_mean, runs_test};

/// A drifting AR(1) record with a large offset, from a small xorshift generator.
fn record(n: usize, seed: u64) -> Vec<f64> {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut x = 0.0;
    (0..n)
        .map(|t| {
            state ^= state >> 12;
            state ^= state << 25;
            state ^= state >> 27;
            let u = (state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64;
            x = 0.8 * x + (u - 0.5) * 10.0;
            1e4 + x + 1e-6 * t as f64
        })
        .collect()
}

fn one_by_one(raw: &[f64], segments: usize, alpha: f64) -> Result<(f64, Vec<f64>), AnalysisError> {
    moments(raw)?;
    let mut demeaned = raw.to_vec();
    let mean = remove_mean(&mut demeaned);
    runs_test(&demeaned, segments, SegmentStatistic::Mean, alpha)?;
    runs_test(&demeaned, segments, SegmentStatistic::MeanSquare, alpha)?;
    Ok((mean, demeaned))
}

#[test]
fn prepare_equals_the_one_by_one_steps() {
    // Two-thread records (>= 2^20 samples, with leftover samples after the last segment,
    // and an odd segment count so the halves differ) and one-thread ones.
    for &(n, segments) in &[
        ((1usize << 20) + 12_345, 20usize),
        ((1 << 21) + 7, 21),
        (100_003, 20),
        (1000, 4),
    ] {
        let raw = record(n, n as u64);
        let p = prepare(&raw, segments, 0.05, Interrupt::NEVER).unwrap();
        assert_eq!(p.moments, moments(&raw).unwrap(), "n={n}");
        let mut demeaned = raw.clone();
        let mean = remove_mean(&mut demeaned);
        assert_eq!(p.mean_removed_nm, mean, "n={n}");
        assert_eq!(p.demeaned, demeaned, "n={n}");
        let want = runs_test(&demeaned, segments, SegmentStatistic::Mean, 0.05).unwrap();
        assert_eq!(p.runs_mean, want, "n={n}");
        let want = runs_test(&demeaned, segments, SegmentStatistic::MeanSquare, 0.05).unwrap();
        assert_eq!(p.runs_mean_square, want, "n={n}");
    }
}

#[test]
fn prepare_fails_as_the_one_by_one_steps() {
    let good = record((1 << 20) + 3, 1);
    let mut nan = good.clone();
    nan[700_001] = f64::NAN;
    let cases: Vec<(&str, Vec<f64>, usize, f64)> = vec![
        ("non-finite sample", nan, 20, 0.05),
        ("constant", vec![2.5; 5000], 20, 0.05),
        ("one sample", vec![1.0], 20, 0.05),
        ("too few segments", good.clone(), 3, 0.05),
        ("more segments than samples", record(10, 2), 20, 0.05),
        ("alpha", good, 20, 1.5),
    ];
    for (what, raw, segments, alpha) in cases {
        let want = one_by_one(&raw, segments, alpha).unwrap_err();
        let got = prepare(&raw, segments, alpha, Interrupt::NEVER).unwrap_err();
        assert_eq!(got, want, "{what}");
    }
}
