//! Moments and the normality verdict against the statsmodels/scipy reference
//! (`tests/data/ref_results.json`, `descriptive` and `noise_free_x`) and analytic cases.

use crate::reference_support;
use driftlab::analysis::AnalysisError;
use driftlab::analysis::moments::{DEFAULT_NORMALITY_ALPHA, moments, normality};
use reference_support::{assert_rel, num, ref_column, ref_results};

#[test]
fn descriptive_matches_reference_on_z() {
    let z = ref_column(2);
    assert_eq!(z.len(), 20_000);
    let r = ref_results();
    let m = moments(&z).unwrap();
    assert_eq!(m.n, 20_000);
    let tol = 1e-8;
    assert_rel(m.mean_nm, num(&r, &["descriptive", "mean"]), tol, "mean");
    assert_rel(
        m.variance_population_nm2,
        num(&r, &["descriptive", "var_pop"]),
        tol,
        "var_pop",
    );
    assert_rel(
        m.variance_sample_nm2,
        num(&r, &["descriptive", "var_sample"]),
        tol,
        "var_sample",
    );
    assert_rel(
        m.std_dev_nm,
        num(&r, &["descriptive", "var_pop"]).sqrt(),
        tol,
        "std_dev",
    );
    assert_rel(
        m.skewness,
        num(&r, &["descriptive", "skew_g1"]),
        tol,
        "skew_g1",
    );
    assert_rel(
        m.kurtosis,
        num(&r, &["descriptive", "kurtosis_pearson"]),
        tol,
        "kurtosis",
    );
    assert_rel(
        m.jarque_bera,
        num(&r, &["descriptive", "jarque_bera", "JB"]),
        tol,
        "JB",
    );
    assert_rel(
        m.jarque_bera_p,
        num(&r, &["descriptive", "jarque_bera", "p"]),
        tol,
        "JB p",
    );
}

#[test]
fn mean_and_variance_match_reference_on_noise_free_x() {
    let x = ref_column(3);
    let r = ref_results();
    let m = moments(&x).unwrap();
    assert_rel(m.mean_nm, num(&r, &["noise_free_x", "mean"]), 1e-8, "mean");
    assert_rel(
        m.variance_population_nm2,
        num(&r, &["noise_free_x", "var_pop"]),
        1e-8,
        "var_pop",
    );
}

/// 1e7 samples of 1e9 + (0, 0, 0, 4) repeated: every value is exact in f64, but a naive
/// running sum (1e16) is far past 2^53. Deviations from the mean 1e9 + 1 are (-1, -1, -1, 3):
/// m2 = 3, m3 = 6, m4 = 21, so g1 = 6 / 3^1.5 and b2 = 21/9.
#[test]
fn large_offset_known_sequence_is_exact() {
    let n = 10_000_000;
    let x: Vec<f64> = (0..n)
        .map(|i| 1e9 + if i % 4 == 3 { 4.0 } else { 0.0 })
        .collect();
    let m = moments(&x).unwrap();
    assert_rel(m.mean_nm, 1e9 + 1.0, 1e-15, "mean");
    assert_rel(m.variance_population_nm2, 3.0, 1e-12, "m2");
    assert_rel(
        m.variance_sample_nm2,
        3.0 * n as f64 / (n as f64 - 1.0),
        1e-12,
        "sample var",
    );
    let g1 = 6.0 / 3f64.powf(1.5);
    let b2 = 21.0 / 9.0;
    assert_rel(m.skewness, g1, 1e-12, "g1");
    assert_rel(m.kurtosis, b2, 1e-12, "b2");
    let jb = n as f64 / 6.0 * (g1 * g1 + (b2 - 3.0) * (b2 - 3.0) / 4.0);
    assert_rel(m.jarque_bera, jb, 1e-12, "JB");
    assert_eq!(m.jarque_bera_p, 0.0); // exp(-JB/2) underflows: JB ~ 2.8e6
}

/// A symmetric non-integer pattern on a large offset: 1e9 + (-1.5, -0.5, 0.5, 1.5) / 8.
/// Deviations d = (-3, -1, 1, 3)/16: m2 = 5/256, m3 = 0, m4 = 41/65536, b2 = 41/25.
#[test]
fn large_offset_symmetric_pattern() {
    let pattern = [-1.5, -0.5, 0.5, 1.5];
    let x: Vec<f64> = (0..4_000_000).map(|i| 1e9 + pattern[i % 4] / 8.0).collect();
    let m = moments(&x).unwrap();
    assert_rel(m.mean_nm, 1e9, 1e-15, "mean");
    assert_rel(m.variance_population_nm2, 5.0 / 256.0, 1e-10, "m2");
    assert!(m.skewness.abs() < 1e-9, "skewness {}", m.skewness);
    assert_rel(m.kurtosis, 41.0 / 25.0, 1e-10, "b2");
}

#[test]
fn two_samples_are_enough() {
    let m = moments(&[1.0, 3.0]).unwrap();
    assert_eq!(m.mean_nm, 2.0);
    assert_eq!(m.variance_population_nm2, 1.0);
    assert_eq!(m.variance_sample_nm2, 2.0);
    assert_eq!(m.skewness, 0.0);
    assert_eq!(m.kurtosis, 1.0);
}

#[test]
fn bad_input_gives_errors() {
    assert!(matches!(
        moments(&[]),
        Err(AnalysisError::TooFewSamples { got: 0, .. })
    ));
    assert!(matches!(
        moments(&[1.0]),
        Err(AnalysisError::TooFewSamples { got: 1, .. })
    ));
    assert_eq!(moments(&[2.5; 100]), Err(AnalysisError::ZeroVariance));
    let offset_constant = vec![1e9 + 0.1; 1_000_001];
    assert_eq!(moments(&offset_constant), Err(AnalysisError::ZeroVariance));
    let mut x = vec![1.0, 2.0, 3.0, 4.0];
    x[2] = f64::NAN;
    match moments(&x) {
        Err(AnalysisError::InvalidOption { reason, .. }) => assert!(reason.contains("sample 2")),
        other => panic!("expected an error naming sample 2, got {other:?}"),
    }
    assert!(moments(&[1.0, f64::INFINITY]).is_err());
    assert!(moments(&[f64::MAX, -f64::MAX, 1e300]).is_err());
}

#[test]
fn normality_verdict_on_reference_series() {
    let z = ref_column(2);
    let m = moments(&z).unwrap();
    let v = normality(&m, DEFAULT_NORMALITY_ALPHA).unwrap();
    // JB p = 0.2255 (reference) >= 0.05: normal.
    assert!(v.normal);
    assert_eq!(v.alpha, 0.05);
    assert_eq!(v.skewness, m.skewness);
    assert_eq!(v.kurtosis, m.kurtosis);
    assert_eq!(v.jarque_bera_p, m.jarque_bera_p);
    assert!(
        v.rule.contains("Jarque-Bera") && v.rule.contains("normal"),
        "{}",
        v.rule
    );
    // At alpha = 0.3 the same p-value (0.2255) rejects.
    let strict = normality(&m, 0.3).unwrap();
    assert!(!strict.normal);
    assert!(strict.rule.contains("not normal"), "{}", strict.rule);
}

#[test]
fn normality_rejects_a_skewed_series_and_bad_alpha() {
    let x: Vec<f64> = (0..1000)
        .map(|i| if i % 4 == 3 { 4.0 } else { 0.0 })
        .collect();
    let m = moments(&x).unwrap();
    assert!(!normality(&m, 0.05).unwrap().normal);
    for alpha in [0.0, 1.0, -0.1, f64::NAN] {
        assert!(matches!(
            normality(&m, alpha),
            Err(AnalysisError::InvalidOption { name: "alpha", .. })
        ));
    }
}

/// Noise on an offset of 1e9: `y = fl(1e9 + e)` and `d = y - 1e9` (exact by Sterbenz's
/// lemma) hold the same deviations, so `moments(y)` must equal the well-conditioned
/// `moments(d)` shifted by 1e9; a naive one-pass formula loses all digits here.
#[test]
fn large_offset_noise_equals_exactly_shifted_noise() {
    let mut state = 0x1234_5678_9ABC_DEF1u64;
    let mut uniform = move || {
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        ((state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    let n = 10_000_000;
    // skewed noise (exponential, mean 3) so that m3 is not zero
    let y: Vec<f64> = (0..n).map(|_| 1e9 - 3.0 * uniform().ln()).collect();
    let d: Vec<f64> = y.iter().map(|v| v - 1e9).collect();
    let my = moments(&y).unwrap();
    let md = moments(&d).unwrap();
    assert_rel(my.mean_nm - 1e9, md.mean_nm, 1e-8, "mean - offset");
    assert_rel(
        my.variance_population_nm2,
        md.variance_population_nm2,
        1e-12,
        "m2",
    );
    assert_rel(my.skewness, md.skewness, 1e-11, "g1");
    assert_rel(my.kurtosis, md.kurtosis, 1e-11, "b2");
    // exponential: g1 = 2, b2 = 9 (sampling error at n = 1e7 is ~1 %)
    assert!((md.skewness - 2.0).abs() < 0.05 && (md.kurtosis - 9.0).abs() < 0.5);
}

/// Plain two-pass moments (mean, then sums of powers of deviations) as an independent check
/// on data where that textbook algorithm is well conditioned: no large common offset, but
/// level jumps, a leading outlier and a length that is not a multiple of any block size.
#[test]
fn agrees_with_plain_two_pass_on_jumps_and_outliers() {
    let mut state = 0xDEAD_BEEF_CAFE_F00Du64;
    let mut uniform = move || {
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        ((state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    let n = 100_037;
    let mut x: Vec<f64> = (0..n)
        .map(|i| {
            let level = match (i / 700) % 3 {
                0 => 0.0,
                1 => 5e4,
                _ => -2e3,
            };
            level + uniform() - 0.5
        })
        .collect();
    x[0] = 1e7; // an outlier as the first sample
    let nf = n as f64;
    let mean = x.iter().sum::<f64>() / nf;
    let central = |p: i32| x.iter().map(|v| (v - mean).powi(p)).sum::<f64>() / nf;
    let (m2, m3, m4) = (central(2), central(3), central(4));
    let m = moments(&x).unwrap();
    assert_rel(m.mean_nm, mean, 1e-11, "mean");
    assert_rel(m.variance_population_nm2, m2, 1e-11, "m2");
    assert_rel(m.skewness, m3 / m2.powf(1.5), 1e-10, "g1");
    assert_rel(m.kurtosis, m4 / (m2 * m2), 1e-10, "b2");
}
