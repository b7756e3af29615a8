//! The public surface of `analysis::allan`: tau lists, serde forms and defaults, curve
//! helpers, and the errors bad input must produce (never a panic).

use crate::allan_support;

use allan_support::{Rng, column, stable32_table};
use driftlab::analysis::AnalysisError;
use driftlab::analysis::allan::{
    AllanCurve, AllanOptions, AllanPoint, DataKind, TauSpec, averaging_factors, overlapping_adev,
};

#[test]
fn tau_lists_follow_stable32() {
    // 10000 frequency values = 10001 phase points: m_max = 2500.
    let octave = averaging_factors(&TauSpec::Octave, 10_001).unwrap();
    assert_eq!(octave, [1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024, 2048]);
    let decade = averaging_factors(&TauSpec::Decade, 10_001).unwrap();
    assert_eq!(decade, [1, 2, 4, 10, 20, 40, 100, 200, 400, 1000, 2000]);
    let all = averaging_factors(&TauSpec::All, 10_001).unwrap();
    assert_eq!((all.len(), all[0], all[2499]), (2500, 1, 2500));
    let explicit = averaging_factors(&TauSpec::Explicit(vec![7, 3, 7, 5000]), 10_001).unwrap();
    assert_eq!(explicit, [3, 7, 5000]);
    // The octave tables' AF columns are exactly TauSpec::Octave of their data.
    for (table, n_phase) in [
        ("phasedat/phase_dat_oadev_octave.txt", 1001),
        ("pink_frequency/s32_oadev_octave.txt", 10_001),
        ("Keysight53230A_ti_noise_floor/tic_oadev.txt", 55_688),
    ] {
        let afs: Vec<usize> = stable32_table(table).iter().map(|r| r.af).collect();
        assert_eq!(
            averaging_factors(&TauSpec::Octave, n_phase).unwrap(),
            afs,
            "{table}"
        );
    }
    // Stable32's decade pattern (its MTOTDEV/TTOTDEV decade tables of PHASE.DAT list the
    // same factors, which also fit below the OADEV limit 250).
    let afs: Vec<usize> = stable32_table("phasedat/phase_dat_ttotdev_decade.txt")
        .iter()
        .map(|r| r.af)
        .collect();
    assert_eq!(averaging_factors(&TauSpec::Decade, 1001).unwrap(), afs);
}

#[test]
fn serde_forms_and_defaults() {
    let t: TauSpec = serde_json::from_str("\"octave\"").unwrap();
    assert_eq!(t, TauSpec::Octave);
    let t: TauSpec = serde_json::from_str("\"decade\"").unwrap();
    assert_eq!(t, TauSpec::Decade);
    let t: TauSpec = serde_json::from_str("\"all\"").unwrap();
    assert_eq!(t, TauSpec::All);
    let t: TauSpec = serde_json::from_str("[1, 2, 5]").unwrap();
    assert_eq!(t, TauSpec::Explicit(vec![1, 2, 5]));
    assert!(serde_json::from_str::<TauSpec>("\"weekly\"").is_err());
    assert_eq!(
        serde_json::to_string(&TauSpec::Decade).unwrap(),
        "\"decade\""
    );
    assert_eq!(
        serde_json::to_string(&TauSpec::Explicit(vec![3])).unwrap(),
        "[3]"
    );

    let o: AllanOptions = serde_json::from_str("{}").unwrap();
    assert_eq!(o, AllanOptions::default());
    assert_eq!(
        (o.taus.clone(), o.confidence, o.alpha, o.alpha_per_m.clone()),
        (TauSpec::Octave, 0.683, None, None)
    );
    let o: AllanOptions =
        serde_json::from_str(r#"{"taus": [1, 4], "alpha": 0, "alpha_per_m": [[4, -1]]}"#).unwrap();
    assert_eq!(o.taus, TauSpec::Explicit(vec![1, 4]));
    assert_eq!(
        (o.alpha, o.alpha_per_m.clone()),
        (Some(0), Some(vec![(4, -1)]))
    );
    let back: AllanOptions = serde_json::from_str(&serde_json::to_string(&o).unwrap()).unwrap();
    assert_eq!(back, o);
}

#[test]
fn given_alphas_take_precedence() {
    let x = column("phasedat/PHASE.DAT", 0);
    let opts = AllanOptions {
        alpha: Some(-1),
        alpha_per_m: Some(vec![(4, 2)]),
        ..AllanOptions::default()
    };
    let c = overlapping_adev(&x, 1.0, DataKind::Phase, &opts).unwrap();
    for p in &c.points {
        assert_eq!(p.alpha, if p.m == 4 { 2 } else { -1 }, "m = {}", p.m);
        assert!(p.lower < p.deviation && p.deviation < p.upper && p.edf > 0.0);
    }
}

fn point(m: usize, tau_s: f64, deviation: f64) -> AllanPoint {
    AllanPoint {
        m,
        tau_s,
        deviation,
        terms: 10,
        alpha: 0,
        edf: 5.0,
        lower: 0.0,
        upper: 0.0,
    }
}

#[test]
fn minimum_and_value_at_tau() {
    let curve = AllanCurve {
        kind: DataKind::Frequency,
        confidence: 0.683,
        points: vec![
            point(1, 0.5, 4.0),
            point(2, 1.0, 2.0),
            point(4, 2.0, 1.0),
            point(8, 4.0, 3.0),
        ],
    };
    assert_eq!(curve.minimum().map(|p| p.m), Some(4));
    // An existing point is returned as is.
    assert_eq!(curve.at_tau(1.0), Some(2.0));
    // Between points: linear in log-log, so a power law is reproduced exactly.
    let mid = curve.at_tau(2.0_f64.sqrt()).unwrap();
    assert!((mid - 2.0_f64.sqrt()).abs() < 1e-12, "{mid}");
    let v = curve.at_tau(3.0).unwrap();
    let w = (3.0_f64 / 2.0).ln() / 2.0_f64.ln();
    assert!((v - (3.0_f64.ln() * w).exp()).abs() < 1e-12);
    assert_eq!(curve.at_tau(0.25), None);
    assert_eq!(curve.at_tau(5.0), None);
    assert_eq!(curve.at_tau(-1.0), None);
    assert_eq!(curve.at_tau(f64::NAN), None);
    let empty = AllanCurve {
        kind: DataKind::Phase,
        confidence: 0.683,
        points: vec![],
    };
    assert!(empty.minimum().is_none() && empty.at_tau(1.0).is_none());
}

#[test]
fn a_tweezer_trace_at_one_second() {
    // 100 kHz, 6 s of white position noise (sigma 10 nm): sigma/sqrt(1e5) at tau = 1 s,
    // interpolated between the octave points m = 65536 and 131072.
    let mut rng = Rng::new(5);
    let y: Vec<f64> = (0..600_000).map(|_| 10.0 * rng.normal()).collect();
    let c = overlapping_adev(&y, 1e5, DataKind::Frequency, &AllanOptions::default()).unwrap();
    let at_1s = c.at_tau(1.0).unwrap();
    let truth = 10.0 / 1e5_f64.sqrt();
    assert!((at_1s / truth - 1.0).abs() < 0.5, "{at_1s} vs {truth}");
    let exact = overlapping_adev(
        &y,
        1e5,
        DataKind::Frequency,
        &AllanOptions {
            taus: TauSpec::Explicit(vec![100_000]),
            ..AllanOptions::default()
        },
    )
    .unwrap();
    assert_eq!(exact.at_tau(1.0), Some(exact.points[0].deviation));
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let x: Vec<f64> = (0..100).map(|k| (k as f64).sin()).collect();
    let o = AllanOptions::default();
    let invalid = |r: Result<AllanCurve, AnalysisError>, name: &str| match r {
        Err(AnalysisError::InvalidOption { name: n, .. }) => assert_eq!(n, name),
        other => panic!("expected InvalidOption({name}), got {other:?}"),
    };
    invalid(
        overlapping_adev(&x, 0.0, DataKind::Frequency, &o),
        "rate_hz",
    );
    invalid(
        overlapping_adev(&x, f64::NAN, DataKind::Frequency, &o),
        "rate_hz",
    );
    invalid(
        overlapping_adev(&x, -1.0, DataKind::Frequency, &o),
        "rate_hz",
    );
    for c in [0.0, 1.0, 1.5, f64::NAN] {
        invalid(
            overlapping_adev(
                &x,
                1.0,
                DataKind::Frequency,
                &AllanOptions {
                    confidence: c,
                    ..o.clone()
                },
            ),
            "confidence",
        );
    }
    invalid(
        overlapping_adev(
            &x,
            1.0,
            DataKind::Frequency,
            &AllanOptions {
                alpha: Some(3),
                ..o.clone()
            },
        ),
        "alpha",
    );
    invalid(
        overlapping_adev(
            &x,
            1.0,
            DataKind::Frequency,
            &AllanOptions {
                alpha_per_m: Some(vec![(1, -3)]),
                ..o.clone()
            },
        ),
        "alpha",
    );
    let mut bad = x.clone();
    bad[17] = f64::NAN;
    invalid(
        overlapping_adev(&bad, 1.0, DataKind::Frequency, &o),
        "samples",
    );
    bad[17] = f64::INFINITY;
    invalid(overlapping_adev(&bad, 1.0, DataKind::Phase, &o), "samples");
    for ms in [vec![0], vec![51], vec![1, 60], vec![usize::MAX]] {
        invalid(
            overlapping_adev(
                &x,
                1.0,
                DataKind::Frequency,
                &AllanOptions {
                    taus: TauSpec::Explicit(ms),
                    ..o.clone()
                },
            ),
            "taus",
        );
    }
    // 50 is the largest factor that leaves a term for 100 frequency values (101 phase points).
    let edge = AllanOptions {
        taus: TauSpec::Explicit(vec![50]),
        ..o.clone()
    };
    assert_eq!(
        overlapping_adev(&x, 1.0, DataKind::Frequency, &edge)
            .unwrap()
            .points[0]
            .terms,
        1
    );
    for short in [&[][..], &[1.0][..]] {
        assert!(matches!(
            overlapping_adev(short, 1.0, DataKind::Frequency, &o),
            Err(AnalysisError::TooFewSamples { .. })
        ));
    }
    // Too short for Stable32's m <= Ny/4 limit.
    assert!(matches!(
        overlapping_adev(&[1.0, 2.0, 4.0], 1.0, DataKind::Frequency, &o),
        Err(AnalysisError::TooFewSamples { .. })
    ));
    // Huge and tiny magnitudes are scaled exactly.
    let big: Vec<f64> = x.iter().map(|v| 1e300 * v).collect();
    let small: Vec<f64> = x.iter().map(|v| 1e-300 * v).collect();
    let c1 = overlapping_adev(&x, 1.0, DataKind::Frequency, &o).unwrap();
    let cb = overlapping_adev(&big, 1.0, DataKind::Frequency, &o).unwrap();
    let cs = overlapping_adev(&small, 1.0, DataKind::Frequency, &o).unwrap();
    for ((a, b), s) in c1.points.iter().zip(&cb.points).zip(&cs.points) {
        assert!((b.deviation / (1e300 * a.deviation) - 1.0).abs() < 1e-12);
        assert!((s.deviation / (1e-300 * a.deviation) - 1.0).abs() < 1e-12);
    }
    // A constant trace has zero deviation and zero-width bounds.
    let flat = vec![3.0; 64];
    for p in overlapping_adev(&flat, 1.0, DataKind::Frequency, &o)
        .unwrap()
        .points
    {
        assert_eq!((p.deviation, p.lower, p.upper), (0.0, 0.0, 0.0));
    }
}
