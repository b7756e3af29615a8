//! Benchmark of the overlapping Allan deviation (octave taus with confidence intervals) on
//! 1e7 samples: one curve, and the before/after pair on two threads; and of the whole
//! family (ADEV, MDEV, HDEV, TDEV, TOTDEV) before and after, on two threads. Plain `main`, timed
//! with `Instant`; prints the best of several runs (the machine is shared).
//!
//! The last line printed is the host's speed at the start and at the end and the steal
//! time in between (`common::HostWatch`), to tell a slow host from slow code.

mod common;

use common::{HostWatch, best_wall_and_mean_cpu as time};

use driftlab::analysis::allan::{
    AllanOptions, DataKind, Deviation, allan_family_pair, overlapping_adev, overlapping_adev_pair,
};

/// A tweezer-like trace: AR(1)-correlated bead motion, white detector noise and a slow
/// drift on a large offset (SplitMix64 + Box-Muller, seeded).
fn trace(n: usize, seed: u64, drift_nm: f64) -> Vec<f64> {
    let mut state = seed;
    let mut next = move || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 + 1e-300
    };
    let mut ar = 0.0;
    (0..n)
        .map(|k| {
            let g = (-2.0 * next().ln()).sqrt() * (2.0 * std::f64::consts::PI * next()).cos();
            ar = 0.8 * ar + 8.0 * g;
            let t = k as f64 / n as f64;
            500.0 + ar + drift_nm * (2.0 * std::f64::consts::PI * 2.0 * t).sin()
        })
        .collect()
}

fn report(label: &str, (wall, cpu): (f64, Option<f64>)) {
    match cpu {
        Some(c) => println!("{label:<24} best wall {wall:.4} s, mean CPU {c:.4} s"),
        None => println!("{label:<24} best wall {wall:.4} s"),
    }
}

fn main() {
    let host = HostWatch::start();
    let n = 10_000_000;
    let before = trace(n, 1, 30.0);
    let after = trace(n, 2, 3.0);
    let opts = AllanOptions::default();
    let curve = overlapping_adev(&before, 1e5, DataKind::Frequency, &opts).expect("curve");
    println!(
        "overlapping ADEV, {} samples, {} octave taus with 68.3 % intervals",
        n,
        curve.points.len()
    );
    report(
        "one curve:",
        time(9, || {
            overlapping_adev(&before, 1e5, DataKind::Frequency, &opts)
        }),
    );
    report(
        "pair (before, after):",
        time(9, || {
            overlapping_adev_pair(&before, &after, 1e5, DataKind::Frequency, &opts)
        }),
    );
    report(
        "one curve, phase data:",
        time(3, || overlapping_adev(&before, 1e5, DataKind::Phase, &opts)),
    );
    report(
        "family pair (5 deviations):",
        time(5, || {
            allan_family_pair(
                &before,
                &after,
                1e5,
                DataKind::Frequency,
                &opts,
                &Deviation::ALL,
            )
        }),
    );
    println!("{}", host.finish());
}
