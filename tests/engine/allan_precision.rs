//! Accuracy on a long trace with a large offset and a slow drift: 1e7 samples around 1e6 nm
//! (white noise 10 nm, a linear ramp and a 3-cycle sinusoid of 80 nm), against an exact
//! reference. Every sample lies in [2^19, 2^20), where f64 values are integer multiples of
//! 2^-33, so `Y_k = y_k 2^33` is an exact integer, its prefix sums are exact in i128, and so
//! is every `D_i = S_{i+2m} - 2 S_{i+m} + S_i`; only the final `D_i` to f64 conversion and a
//! compensated (Neumaier) sum of squares round. The overlapping ADEV must match to 1e-10
//! relative at every octave tau. A plain f64 prefix sum is also computed to show that the
//! trace defeats it (so the test can tell compensated from uncompensated code).
//!
//! Phase data get the same kind of check on a clock-like record: a steep ramp (a frequency
//! offset) with white phase noise twelve orders of magnitude below the ramp's range, where
//! any rounding of the samples much coarser than their own resolution would show.

use crate::allan_support;

use allan_support::{Rng, rel_err};
use driftlab::analysis::allan::{AllanOptions, DataKind, overlapping_adev, overlapping_adev_pair};

const N: usize = 10_000_000;

fn trace(seed: u64) -> Vec<f64> {
    let mut rng = Rng::new(seed);
    (0..N)
        .map(|k| {
            let t = k as f64 / N as f64;
            let drift = 50.0 * t + 80.0 * (2.0 * std::f64::consts::PI * 3.0 * t).sin();
            1.0e6 + drift + 10.0 * rng.normal()
        })
        .collect()
}

/// Neumaier's compensated sum.
fn neumaier(values: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut c) = (0.0_f64, 0.0_f64);
    for v in values {
        let t = s + v;
        c += if s.abs() >= v.abs() {
            (s - t) + v
        } else {
            (v - t) + s
        };
        s = t;
    }
    s + c
}

fn exact_oadev(y: &[f64], m: usize) -> f64 {
    let scale = 2.0_f64.powi(33);
    let mut prefix = Vec::with_capacity(y.len() + 1);
    let mut acc: i128 = 0;
    prefix.push(acc);
    for &v in y {
        assert!(
            (524_288.0..1_048_576.0).contains(&v),
            "sample {v} outside [2^19, 2^20)"
        );
        let q = v * scale;
        assert_eq!(q.fract(), 0.0);
        acc += q as i128;
        prefix.push(acc);
    }
    let terms = prefix.len() - 2 * m;
    let sum_sq = neumaier((0..terms).map(|i| {
        let d = prefix[i + 2 * m] - 2 * prefix[i + m] + prefix[i];
        let d = d as f64;
        d * d
    }));
    (sum_sq / (2.0 * terms as f64)).sqrt() / (m as f64 * scale)
}

fn naive_oadev(y: &[f64], m: usize) -> f64 {
    let mut prefix = Vec::with_capacity(y.len() + 1);
    let mut acc = 0.0;
    prefix.push(acc);
    for &v in y {
        acc += v;
        prefix.push(acc);
    }
    let terms = prefix.len() - 2 * m;
    let sum_sq: f64 = (0..terms)
        .map(|i| {
            let d = prefix[i + 2 * m] - 2.0 * prefix[i + m] + prefix[i];
            d * d
        })
        .sum();
    (sum_sq / (2.0 * terms as f64)).sqrt() / m as f64
}

#[test]
fn ten_million_samples_with_offset_and_drift_match_an_exact_reference() {
    let y = trace(2024);
    let c = overlapping_adev(&y, 1e5, DataKind::Frequency, &AllanOptions::default()).unwrap();
    assert_eq!(c.points.last().map(|p| p.m), Some(1 << 21));
    let mut worst = 0.0_f64;
    for p in &c.points {
        let exact = exact_oadev(&y, p.m);
        let e = rel_err(p.deviation, exact);
        worst = worst.max(e);
        assert!(
            e <= 1e-10,
            "m = {}: {} vs exact {exact} ({e:.1e})",
            p.m,
            p.deviation
        );
    }
    let naive_err = [1, 1 << 21]
        .iter()
        .map(|&m| rel_err(naive_oadev(&y, m), exact_oadev(&y, m)))
        .fold(0.0, f64::max);
    eprintln!(
        "1e7 samples, {} octave taus: worst relative error {worst:.1e} (a plain f64 prefix sum \
         is off by up to {naive_err:.1e} at m = 1 and 2^21)",
        c.points.len()
    );
    assert!(
        naive_err > 1e-10,
        "the trace should defeat an uncompensated prefix sum"
    );
}

#[test]
fn pair_equals_two_single_curves() {
    let a: Vec<f64> = trace(1).into_iter().take(300_000).collect();
    let b: Vec<f64> = a
        .iter()
        .enumerate()
        .map(|(k, v)| v - 1e6 + (k % 7) as f64)
        .collect();
    let opts = AllanOptions::default();
    let (ca, cb) = overlapping_adev_pair(&a, &b, 1e5, DataKind::Frequency, &opts).unwrap();
    assert_eq!(
        ca,
        overlapping_adev(&a, 1e5, DataKind::Frequency, &opts).unwrap()
    );
    assert_eq!(
        cb,
        overlapping_adev(&b, 1e5, DataKind::Frequency, &opts).unwrap()
    );
}

/// Phase `x_k = 1/2 + 1e-6 + k / (4N) + 1e-13 n_k` (seconds) at 1 Hz: every sample lies in
/// [1/2, 1), so it is an integer multiple of 2^-53 and `D_i` is exact in i128.
#[test]
fn phase_data_on_a_steep_ramp_keep_the_samples_resolution() {
    const N_PHASE: usize = 100_000;
    let mut rng = Rng::new(77);
    let x: Vec<f64> = (0..N_PHASE)
        .map(|k| 0.5 + 1e-6 + k as f64 / (4.0 * N_PHASE as f64) + 1e-13 * rng.normal())
        .collect();
    let c = overlapping_adev(&x, 1.0, DataKind::Phase, &AllanOptions::default()).unwrap();
    let scale = 2.0_f64.powi(53);
    let ints: Vec<i128> = x
        .iter()
        .map(|&v| {
            assert!((0.5..1.0).contains(&v));
            let q = v * scale;
            assert_eq!(q.fract(), 0.0);
            q as i128
        })
        .collect();
    let mut worst = 0.0_f64;
    for p in &c.points {
        let m = p.m;
        let terms = N_PHASE - 2 * m;
        let sum_sq = neumaier((0..terms).map(|i| {
            let d = (ints[i + 2 * m] - 2 * ints[i + m] + ints[i]) as f64;
            d * d
        }));
        let exact = (sum_sq / (2.0 * terms as f64)).sqrt() / (m as f64 * scale);
        let e = rel_err(p.deviation, exact);
        worst = worst.max(e);
        assert!(
            e <= 1e-12,
            "m = {m}: {} vs exact {exact} ({e:.1e})",
            p.deviation
        );
    }
    eprintln!(
        "phase ramp, {} octave taus: worst relative error {worst:.1e}",
        c.points.len()
    );
}
