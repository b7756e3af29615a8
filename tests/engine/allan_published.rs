//! Overlapping ADEV against published NBS14 values (NIST SP 1065 p. 107-108, as used by the
//! allantools tests, rel. tol 1e-4) and against the project's reference results
//! (`ref_results.json` `oadev_freq`, computed with numpy on `z_nm` of `ref_series.csv`).

use crate::allan_support;

use allan_support::{column, rel_err};
use driftlab::analysis::allan::{AllanOptions, DataKind, TauSpec, overlapping_adev};

fn explicit(ms: &[usize]) -> AllanOptions {
    AllanOptions {
        taus: TauSpec::Explicit(ms.to_vec()),
        ..AllanOptions::default()
    }
}

#[test]
fn nbs14_10_point_from_phase_and_from_frequency() {
    // Published OADEV at tau = 1, 2 (tau0 = 1).
    let published = [91.22945, 85.95287];
    let phase = column("nbs14/nbs14_10point.txt", 1);
    let freq = column("nbs14/nbs14_10point.txt", 2);
    assert_eq!((phase.len(), freq.len()), (10, 9));
    for (x, kind) in [(&phase, DataKind::Phase), (&freq, DataKind::Frequency)] {
        // Octave stops at floor(9/4) = 2: exactly the published taus.
        let c = overlapping_adev(x, 1.0, kind, &AllanOptions::default()).unwrap();
        let ms: Vec<usize> = c.points.iter().map(|p| p.m).collect();
        assert_eq!(ms, [1, 2]);
        assert_eq!(c.points[0].terms, 8);
        assert_eq!(c.points[1].terms, 6);
        for (p, want) in c.points.iter().zip(published) {
            let e = rel_err(p.deviation, want);
            assert!(
                e <= 1e-4,
                "{kind:?} m = {}: {} vs {want} ({e:.1e})",
                p.m,
                p.deviation
            );
        }
    }
}

#[test]
fn nbs14_1000_point_frequency_and_its_phase() {
    let published = [2.922319e-01, 9.159953e-02, 3.241343e-02];
    let freq = column("nbs14/nbs14_1000point_frequency.txt", 0);
    let phase = column("phasedat/PHASE.DAT", 0);
    assert_eq!((freq.len(), phase.len()), (1000, 1001));
    for (x, kind) in [(&freq, DataKind::Frequency), (&phase, DataKind::Phase)] {
        let c = overlapping_adev(x, 1.0, kind, &explicit(&[1, 10, 100])).unwrap();
        for (p, want) in c.points.iter().zip(published) {
            let e = rel_err(p.deviation, want);
            assert!(
                e <= 1e-4,
                "{kind:?} m = {}: {} vs {want} ({e:.1e})",
                p.m,
                p.deviation
            );
        }
        let terms: Vec<usize> = c.points.iter().map(|p| p.terms).collect();
        assert_eq!(terms, [999, 981, 801]);
    }
}

/// `z_nm` of `tests/data/ref_series.csv` (header `k,t_s,z_nm,x_nm`).
fn ref_series_z() -> Vec<f64> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/ref_series.csv");
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .skip(1)
        .map(|l| l.split(',').nth(2).unwrap().parse().unwrap())
        .collect()
}

#[test]
fn reference_results_oadev_freq() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/ref_results.json");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let refs = &json["oadev_freq"];
    let ms: Vec<usize> = refs["m"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    let want: Vec<f64> = refs["adev_nm"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let taus: Vec<f64> = refs["tau_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let z = ref_series_z();
    assert_eq!(z.len(), 20_000);
    // The octave list of a 20000-sample trace is exactly the reference's m = 1..4096.
    let c = overlapping_adev(&z, 1e5, DataKind::Frequency, &AllanOptions::default()).unwrap();
    let got_ms: Vec<usize> = c.points.iter().map(|p| p.m).collect();
    assert_eq!(got_ms, ms);
    let mut worst = 0.0_f64;
    for ((p, w), t) in c.points.iter().zip(&want).zip(&taus) {
        assert!(rel_err(p.tau_s, *t) < 1e-12);
        assert_eq!(p.terms, 20_001 - 2 * p.m);
        let e = rel_err(p.deviation, *w);
        worst = worst.max(e);
        assert!(e <= 1e-9, "m = {}: {} vs {w} ({e:.1e})", p.m, p.deviation);
    }
    eprintln!("ref_results oadev_freq: worst relative error {worst:.1e}");
}

/// A curve built in the memory another curve left behind (stale values in every cell, of a
/// larger, offset series) still gives the published values, and exactly the curve of a fresh
/// store; a too-small spare is replaced, not used.
#[test]
fn nbs14_1000_point_in_reused_phase_memory() {
    use driftlab::analysis::allan::{AllanBuffers, overlapping_adev_reusing};
    use driftlab::analysis::interrupt::Interrupt;
    let published = [2.922319e-01, 9.159953e-02, 3.241343e-02];
    let freq = column("nbs14/nbs14_1000point_frequency.txt", 0);
    let opts = explicit(&[1, 10, 100]);
    let fresh = overlapping_adev(&freq, 1.0, DataKind::Frequency, &opts).unwrap();
    let larger: Vec<f64> = (0..5000).map(|k| 1e6 + (k as f64 * 0.37).sin()).collect();
    let smaller = &freq[..100];
    for warm_up in [&larger[..], smaller] {
        let mut buffers = AllanBuffers::default();
        let _ = overlapping_adev_reusing(
            warm_up,
            1.0,
            DataKind::Phase,
            &explicit(&[1, 2]),
            &mut buffers,
            Interrupt::NEVER,
        )
        .unwrap();
        let c = overlapping_adev_reusing(
            &freq,
            1.0,
            DataKind::Frequency,
            &opts,
            &mut buffers,
            Interrupt::NEVER,
        )
        .unwrap();
        for (p, want) in c.points.iter().zip(published) {
            assert!(
                rel_err(p.deviation, want) <= 1e-4,
                "m = {}: {}",
                p.m,
                p.deviation
            );
        }
        assert_eq!(c.points, fresh.points);
    }
}
