//! The pair of curves ([`overlapping_adev_pair`], one thread per curve, the near Allan sums
//! run while the phase store is built) must equal, bit for bit, the single curves of
//! [`overlapping_adev`] (two threads, the near sums in a separate pass over the finished
//! store): both sum the same blocks and windows in the same order per accumulator, so every
//! field of every point has to be identical, not merely close. The series are long enough
//! for the near pass to span many blocks of 4096 terms and carry a large offset and a drift
//! (so the compensated phase matters); the factor lists include octave and decade lists and
//! explicit factors on both sides of the near/far boundary at 4096, far factors without a
//! usable window (which go through the near pass with a wide reach) and the largest factor
//! the record allows.

use crate::allan_support;

use allan_support::Rng;
use driftlab::analysis::allan::{
    AllanOptions, DataKind, TauSpec, overlapping_adev, overlapping_adev_pair,
};

fn trace(n: usize, seed: u64, offset: f64, drift: f64) -> Vec<f64> {
    let mut rng = Rng::new(seed);
    let mut ar = 0.0;
    (0..n)
        .map(|k| {
            let t = k as f64 / n as f64;
            ar = 0.9 * ar + rng.normal();
            offset + drift * t + 0.3 * drift * (2.0 * std::f64::consts::PI * 3.0 * t).sin() + ar
        })
        .collect()
}

fn assert_pair_matches_singles(a: &[f64], b: &[f64], kind: DataKind, taus: TauSpec) {
    let opts = AllanOptions {
        taus: taus.clone(),
        ..AllanOptions::default()
    };
    let (pa, pb) = overlapping_adev_pair(a, b, 1e3, kind, &opts).expect("pair");
    let sa = overlapping_adev(a, 1e3, kind, &opts).expect("first single curve");
    let sb = overlapping_adev(b, 1e3, kind, &opts).expect("second single curve");
    assert!(!pa.points.is_empty());
    // `AllanCurve`'s equality compares every field of every point exactly (f64 `==`).
    assert_eq!(
        pa,
        sa,
        "first curve, {kind:?}, {taus:?}, {} samples",
        a.len()
    );
    assert_eq!(
        pb,
        sb,
        "second curve, {kind:?}, {taus:?}, {} samples",
        b.len()
    );
}

fn factor_lists(n: usize) -> Vec<TauSpec> {
    let largest = (n - 1) / 2;
    vec![
        TauSpec::Octave,
        TauSpec::Decade,
        TauSpec::Explicit(vec![
            1, 3, 17, 2047, 2048, 4095, 4096, 4097, 4099, 8191, 8192, 12288, 65536, largest,
        ]),
    ]
}

#[test]
fn pair_equals_single_curves_on_long_series() {
    let n = 300_000;
    let a = trace(n, 11, 1.0e6, 40.0);
    let b = trace(n, 12, -3.0e5, 4.0);
    for kind in [DataKind::Frequency, DataKind::Phase] {
        for taus in factor_lists(n) {
            assert_pair_matches_singles(&a, &b, kind, taus);
        }
    }
}

/// Below the size at which a single curve starts its second thread for the build, and at
/// lengths that end inside a chunk, a visit interval or the first block.
#[test]
fn pair_equals_single_curves_on_shorter_series() {
    for n in [5, 9, 1_000, 1_025, 4_096, 4_097, 8_193, 12_289, 100_003] {
        let a = trace(n, 21, 5.0e5, 20.0);
        let b = trace(n, 22, 10.0, 1.0);
        for kind in [DataKind::Frequency, DataKind::Phase] {
            assert_pair_matches_singles(&a, &b, kind, TauSpec::Octave);
            assert_pair_matches_singles(&a, &b, kind, TauSpec::Decade);
            assert_pair_matches_singles(&a, &b, kind, TauSpec::Explicit(vec![1, (n - 1) / 2]));
        }
    }
}
