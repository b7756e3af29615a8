//! Overlapping ADEV against Stable32 1.60 result tables (via the allantools test suite):
//! deviation to 1e-4 relative (Stable32 prints 5 digits), term counts exactly, and the 68.3 %
//! bounds to 1e-3 relative when computed with the table's alpha. The agreement of this
//! module's own noise identification with the tables' alpha is reported (not asserted).

use crate::allan_support;

use allan_support::{Row, column, rel_err, stable32_table};
use driftlab::analysis::allan::{AllanOptions, DataKind, TauSpec, overlapping_adev};

struct Case {
    name: &'static str,
    data: &'static str,
    table: &'static str,
    kind: DataKind,
    rate_hz: f64,
    /// The table carries confidence bounds and alpha.
    with_ci: bool,
    /// The table is an octave listing that `TauSpec::Octave` must reproduce.
    octave: bool,
}

const CASES: &[Case] = &[
    Case {
        name: "PHASE.DAT all tau",
        data: "phasedat/PHASE.DAT",
        table: "phasedat/phase_dat_oadev.txt",
        kind: DataKind::Phase,
        rate_hz: 1.0,
        with_ci: false,
        octave: false,
    },
    Case {
        name: "PHASE.DAT octave",
        data: "phasedat/PHASE.DAT",
        table: "phasedat/phase_dat_oadev_octave.txt",
        kind: DataKind::Phase,
        rate_hz: 1.0,
        with_ci: true,
        octave: true,
    },
    Case {
        name: "pink frequency all tau (tau0 = 42 s)",
        data: "pink_frequency/pink_frequency.txt",
        table: "pink_frequency/oadev.txt",
        kind: DataKind::Frequency,
        rate_hz: 1.0 / 42.0,
        with_ci: false,
        octave: false,
    },
    Case {
        name: "pink frequency octave (tau0 = 1 s)",
        data: "pink_frequency/pink_frequency.txt",
        table: "pink_frequency/s32_oadev_octave.txt",
        kind: DataKind::Frequency,
        rate_hz: 1.0,
        with_ci: true,
        octave: true,
    },
    Case {
        name: "Keysight 53230A TIC octave",
        data: "Keysight53230A_ti_noise_floor/tic_phase.txt",
        table: "Keysight53230A_ti_noise_floor/tic_oadev.txt",
        kind: DataKind::Phase,
        rate_hz: 1.0,
        with_ci: true,
        octave: true,
    },
];

fn run(
    case: &Case,
) -> (
    Vec<Row>,
    driftlab::analysis::allan::AllanCurve,
    driftlab::analysis::allan::AllanCurve,
) {
    let x = column(case.data, 0);
    let rows = stable32_table(case.table);
    let ms: Vec<usize> = rows.iter().map(|r| r.af).collect();
    let taus = if case.octave {
        TauSpec::Octave
    } else {
        TauSpec::Explicit(ms)
    };
    let with_table_alpha = AllanOptions {
        taus: taus.clone(),
        alpha_per_m: Some(rows.iter().map(|r| (r.af, r.alpha)).collect()),
        ..AllanOptions::default()
    };
    let own = AllanOptions {
        taus,
        ..AllanOptions::default()
    };
    let a = overlapping_adev(&x, case.rate_hz, case.kind, &with_table_alpha).unwrap();
    let b = overlapping_adev(&x, case.rate_hz, case.kind, &own).unwrap();
    (rows, a, b)
}

#[test]
fn stable32_tables() {
    let mut agree = 0;
    let mut total = 0;
    for case in CASES {
        let (rows, curve, own) = run(case);
        assert_eq!(
            curve.points.len(),
            rows.len(),
            "{}: number of taus",
            case.name
        );
        let (mut worst_dev, mut worst_ci) = (0.0_f64, 0.0_f64);
        for (p, r) in curve.points.iter().zip(&rows) {
            assert_eq!(p.m, r.af, "{}: AF", case.name);
            assert_eq!(p.terms, r.terms, "{}: terms at m = {}", case.name, r.af);
            assert!(
                rel_err(p.tau_s, r.tau) <= 5e-5,
                "{}: tau at m = {}",
                case.name,
                r.af
            );
            let e = rel_err(p.deviation, r.dev);
            worst_dev = worst_dev.max(e);
            assert!(
                e <= 1e-4,
                "{}: m = {} dev {} vs {} ({e:.2e})",
                case.name,
                r.af,
                p.deviation,
                r.dev
            );
            if case.with_ci {
                let el = rel_err(p.lower, r.min);
                let eu = rel_err(p.upper, r.max);
                worst_ci = worst_ci.max(el).max(eu);
                assert!(
                    el <= 1e-3 && eu <= 1e-3,
                    "{}: m = {} alpha {} bounds ({}, {}) vs ({}, {})",
                    case.name,
                    r.af,
                    r.alpha,
                    p.lower,
                    p.upper,
                    r.min,
                    r.max
                );
            }
        }
        let mut line = String::new();
        if case.with_ci {
            let mine: Vec<i32> = own.points.iter().map(|p| p.alpha).collect();
            let theirs: Vec<i32> = rows.iter().map(|r| r.alpha).collect();
            let n_agree = mine.iter().zip(&theirs).filter(|(a, b)| a == b).count();
            agree += n_agree;
            total += rows.len();
            line = format!(
                "; noise id agrees {n_agree}/{} (own {mine:?}, table {theirs:?})",
                rows.len()
            );
        }
        eprintln!(
            "{}: {} taus, worst dev {worst_dev:.1e}, worst bound {worst_ci:.1e}{line}",
            case.name,
            rows.len()
        );
    }
    eprintln!("noise identification agrees with Stable32 at {agree} of {total} taus");
}
