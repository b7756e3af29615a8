//! Analytic checks on seeded synthetic traces (own SplitMix64 + Box-Muller generator):
//! white frequency noise has `sigma_A(m) = sigma / sqrt(m)` exactly in expectation, and the
//! confidence intervals must cover it at their nominal rate; a random walk read as frequency
//! data has `sigma_A^2(m) = sigma_w^2 (2 m^2 + 1) / (6 m)` (sum over the triangular weights of
//! the increments), i.e. a log-log slope of 1/2.

use crate::allan_support;

use allan_support::Rng;
use driftlab::analysis::allan::{AllanOptions, DataKind, overlapping_adev};

#[test]
fn white_noise_is_sigma_over_sqrt_m_within_its_intervals() {
    let sigma = 3.0;
    let n = 1 << 16;
    let seeds = 8u64;
    let (mut inside_683, mut total) = (0usize, 0usize);
    let mut alpha_zero = 0usize;
    for seed in 0..seeds {
        let mut rng = Rng::new(1000 + seed);
        let y: Vec<f64> = (0..n).map(|_| 5.0 + sigma * rng.normal()).collect();
        let wide = AllanOptions {
            confidence: 0.999,
            ..AllanOptions::default()
        };
        let c = overlapping_adev(&y, 1000.0, DataKind::Frequency, &wide).unwrap();
        let c68 =
            overlapping_adev(&y, 1000.0, DataKind::Frequency, &AllanOptions::default()).unwrap();
        for (p, q) in c.points.iter().zip(&c68.points) {
            let truth = sigma / (p.m as f64).sqrt();
            assert!(
                p.lower <= truth && truth <= p.upper,
                "seed {seed} m = {}: {truth} outside the 99.9 % interval ({}, {}), dev {}",
                p.m,
                p.lower,
                p.upper,
                p.deviation
            );
            total += 1;
            inside_683 += usize::from(q.lower <= truth && truth <= q.upper);
            alpha_zero += usize::from(q.alpha == 0);
        }
    }
    let coverage = inside_683 as f64 / total as f64;
    eprintln!(
        "white FM: 68.3 % intervals cover the truth at {inside_683}/{total} taus ({coverage:.3}); \
         noise id says alpha = 0 at {alpha_zero}/{total}"
    );
    // Nominal 0.683; the taus of one trace are correlated, so allow a generous band.
    assert!((0.55..=0.82).contains(&coverage), "coverage {coverage}");
}

#[test]
fn random_walk_grows_as_sqrt_tau() {
    let sigma_w = 0.5;
    let n = 1 << 20;
    let mut rng = Rng::new(77);
    let mut level = 100.0;
    let y: Vec<f64> = (0..n)
        .map(|_| {
            level += sigma_w * rng.normal();
            level
        })
        .collect();
    let c = overlapping_adev(&y, 1.0, DataKind::Frequency, &AllanOptions::default()).unwrap();
    // Least-squares slope of log dev on log tau over m = 4 .. 2^14 (where enough
    // independent averages remain for a few-percent estimate).
    let pts: Vec<(f64, f64)> = c
        .points
        .iter()
        .filter(|p| (4..=1 << 14).contains(&p.m))
        .map(|p| (p.tau_s.ln(), p.deviation.ln()))
        .collect();
    let k = pts.len() as f64;
    let (mx, my) = (
        pts.iter().map(|p| p.0).sum::<f64>() / k,
        pts.iter().map(|p| p.1).sum::<f64>() / k,
    );
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let slope = sxy / sxx;
    eprintln!(
        "random walk: log-log slope {slope:.4} over {} octave taus",
        pts.len()
    );
    assert!((slope - 0.5).abs() < 0.03, "slope {slope}");
    // Each point against the exact expectation, inside its 99.9 % interval.
    let wide = AllanOptions {
        confidence: 0.999,
        ..AllanOptions::default()
    };
    let cw = overlapping_adev(&y, 1.0, DataKind::Frequency, &wide).unwrap();
    for p in &cw.points {
        let m = p.m as f64;
        let truth = sigma_w * ((2.0 * m * m + 1.0) / (6.0 * m)).sqrt();
        assert!(
            p.lower <= truth && truth <= p.upper,
            "m = {}: exact {truth} outside ({}, {}), alpha {}",
            p.m,
            p.lower,
            p.upper,
            p.alpha
        );
    }
    let alphas: Vec<i32> = c.points.iter().map(|p| p.alpha).collect();
    eprintln!("random walk: identified alpha per octave tau {alphas:?}");
}
