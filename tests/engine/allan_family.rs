//! The Allan family (MDEV, HDEV, TDEV, TOTDEV, and ADEV through the same entry point)
//! against two independent references:
//! - allantools 2024.06 on seeded white, flicker and random-walk noise, as phase and as
//!   frequency data (`tests/data/allan_family/allantools.json`, written by
//!   `scripts/reference/allan_family.py`): deviation, EDF and 68.3 % interval within 1e-9
//!   relative at the generating noise's alpha, term counts exactly;
//! - Stable32 1.60 result tables (via the allantools test suite, `tests/data/allan/`):
//!   deviation within 1e-4 relative (Stable32 prints 5 digits), term counts exactly, tau
//!   within 5e-5, and, where a table gives them, the bounds within 1e-3 computed with the
//!   table's alpha. The module's own noise identification on those tables is printed.

use serde_json::Value;

use crate::allan_support::{Row, column, rel_err, stable32_table};
use driftlab::analysis::allan::{
    AllanOptions, DataKind, Deviation, TauSpec, allan_family, deviation_factors,
};

fn reference() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/allan_family/allantools.json"
    );
    let text = std::fs::read_to_string(path).expect("allantools.json");
    serde_json::from_str(&text).expect("valid JSON")
}

#[test]
fn allantools_power_law_noises() {
    let reference = reference();
    let cases = reference["cases"].as_array().expect("cases");
    assert_eq!(cases.len(), 6);
    let rate = reference["rate_hz"].as_f64().unwrap();
    let mut checked = (0, 0, 0);
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let kind = match case["data_type"].as_str().unwrap() {
            "phase" => DataKind::Phase,
            _ => DataKind::Frequency,
        };
        let alpha = case["alpha"].as_i64().unwrap() as i32;
        let x: Vec<f64> = case["samples"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        for d in Deviation::ALL {
            let rows = case["deviations"][d.name()].as_array().expect("rows");
            let ms: Vec<usize> = rows
                .iter()
                .map(|r| r["m"].as_u64().unwrap() as usize)
                .collect();
            let opts = AllanOptions {
                taus: TauSpec::Explicit(ms.clone()),
                alpha: Some(alpha),
                ..AllanOptions::default()
            };
            let out = allan_family(&x, rate, kind, &opts, &[d]).unwrap();
            assert_eq!(out.len(), 1);
            assert_eq!(out[0].deviation, d);
            let points = &out[0].curve.points;
            assert_eq!(points.len(), rows.len(), "{name} {}: taus", d.name());
            for (p, r) in points.iter().zip(rows) {
                let at = format!("{name} {} m = {}", d.name(), p.m);
                assert_eq!(p.m as u64, r["m"].as_u64().unwrap(), "{at}");
                assert_eq!(p.terms as u64, r["n"].as_u64().unwrap(), "{at}: terms");
                assert!(
                    rel_err(p.tau_s, r["tau"].as_f64().unwrap()) <= 1e-12,
                    "{at}: tau"
                );
                let want = r["deviation"].as_f64().unwrap();
                let e = rel_err(p.deviation, want);
                assert!(
                    e <= 1e-9,
                    "{at}: deviation {} vs {want} ({e:.1e})",
                    p.deviation
                );
                checked.0 += 1;
                if let Some(edf) = r["edf"].as_f64() {
                    let e = rel_err(p.edf, edf);
                    assert!(e <= 1e-9, "{at}: edf {} vs {edf} ({e:.1e})", p.edf);
                    checked.1 += 1;
                }
                if let Some(iv) = r["interval_68"].as_array() {
                    let (lo, hi) = (iv[0].as_f64().unwrap(), iv[1].as_f64().unwrap());
                    let (el, eu) = (rel_err(p.lower, lo), rel_err(p.upper, hi));
                    assert!(
                        el <= 1e-9 && eu <= 1e-9,
                        "{at}: interval ({}, {}) vs ({lo}, {hi}) ({el:.1e}, {eu:.1e})",
                        p.lower,
                        p.upper
                    );
                    checked.2 += 1;
                }
            }
        }
    }
    eprintln!(
        "allantools: {} deviations, {} EDFs, {} intervals within 1e-9",
        checked.0, checked.1, checked.2
    );
}

struct Case {
    deviation: Deviation,
    data: &'static str,
    table: &'static str,
    kind: DataKind,
    rate_hz: f64,
    /// The table carries confidence bounds (with the alpha Stable32 used).
    with_ci: bool,
    /// An octave listing that `TauSpec::Octave` must reproduce; else the table's factors
    /// are passed explicitly.
    octave: bool,
}

const PHASE_DAT: &str = "phasedat/PHASE.DAT";
const TIC: &str = "Keysight53230A_ti_noise_floor/tic_phase.txt";
const PINK: &str = "pink_frequency/pink_frequency.txt";

const fn case(
    deviation: Deviation,
    data: &'static str,
    table: &'static str,
    kind: DataKind,
    rate_hz: f64,
    octave: bool,
) -> Case {
    Case {
        deviation,
        data,
        table,
        kind,
        rate_hz,
        with_ci: octave,
        octave,
    }
}

const CASES: &[Case] = &[
    case(
        Deviation::Mdev,
        PHASE_DAT,
        "phasedat/phase_dat_mdev_octave.txt",
        DataKind::Phase,
        1.0,
        true,
    ),
    case(
        Deviation::Mdev,
        PHASE_DAT,
        "phasedat/phase_dat_mdev.txt",
        DataKind::Phase,
        1.0,
        false,
    ),
    case(
        Deviation::Hdev,
        PHASE_DAT,
        "phasedat/phase_dat_ohdev_octave.txt",
        DataKind::Phase,
        1.0,
        true,
    ),
    case(
        Deviation::Hdev,
        PHASE_DAT,
        "phasedat/phase_dat_ohdev.txt",
        DataKind::Phase,
        1.0,
        false,
    ),
    case(
        Deviation::Tdev,
        PHASE_DAT,
        "phasedat/phase_dat_tdev_octave.txt",
        DataKind::Phase,
        1.0,
        true,
    ),
    case(
        Deviation::Tdev,
        PHASE_DAT,
        "phasedat/phase_dat_tdev.txt",
        DataKind::Phase,
        1.0,
        false,
    ),
    case(
        Deviation::Totdev,
        PHASE_DAT,
        "phasedat/phase_dat_totdev_octave.txt",
        DataKind::Phase,
        1.0,
        true,
    ),
    case(
        Deviation::Totdev,
        PHASE_DAT,
        "phasedat/phase_dat_totdev.txt",
        DataKind::Phase,
        1.0,
        false,
    ),
    case(
        Deviation::Mdev,
        TIC,
        "Keysight53230A_ti_noise_floor/tic_mdev.txt",
        DataKind::Phase,
        1.0,
        true,
    ),
    case(
        Deviation::Hdev,
        TIC,
        "Keysight53230A_ti_noise_floor/tic_ohdev.txt",
        DataKind::Phase,
        1.0,
        true,
    ),
    case(
        Deviation::Tdev,
        TIC,
        "Keysight53230A_ti_noise_floor/tic_tdev.txt",
        DataKind::Phase,
        1.0,
        true,
    ),
    case(
        Deviation::Totdev,
        TIC,
        "Keysight53230A_ti_noise_floor/tic_totdev.txt",
        DataKind::Phase,
        1.0,
        true,
    ),
    case(
        Deviation::Mdev,
        PINK,
        "pink_frequency/mdev.txt",
        DataKind::Frequency,
        1.0 / 42.0,
        false,
    ),
    case(
        Deviation::Hdev,
        PINK,
        "pink_frequency/ohdev.txt",
        DataKind::Frequency,
        1.0 / 42.0,
        false,
    ),
    case(
        Deviation::Tdev,
        PINK,
        "pink_frequency/tdev.txt",
        DataKind::Frequency,
        1.0 / 42.0,
        false,
    ),
    case(
        Deviation::Totdev,
        PINK,
        "pink_frequency/totdev_alpha0.txt",
        DataKind::Frequency,
        1.0 / 42.0,
        false,
    ),
];

#[test]
fn stable32_tables() {
    let (mut agree, mut total) = (0, 0);
    let mut disagree = Vec::new();
    for c in CASES {
        let x = column(c.data, 0);
        let rows: Vec<Row> = stable32_table(c.table);
        let taus = if c.octave {
            TauSpec::Octave
        } else {
            TauSpec::Explicit(rows.iter().map(|r| r.af).collect())
        };
        let with_table_alpha = AllanOptions {
            taus: taus.clone(),
            alpha_per_m: Some(rows.iter().map(|r| (r.af, r.alpha.clamp(-2, 2))).collect()),
            ..AllanOptions::default()
        };
        let own = AllanOptions {
            taus,
            ..AllanOptions::default()
        };
        let name = format!("{} {}", c.deviation.name(), c.table);
        let curve = &allan_family(&x, c.rate_hz, c.kind, &with_table_alpha, &[c.deviation])
            .unwrap()[0]
            .curve;
        let mine = &allan_family(&x, c.rate_hz, c.kind, &own, &[c.deviation]).unwrap()[0].curve;
        assert_eq!(curve.points.len(), rows.len(), "{name}: number of taus");
        let (mut worst_dev, mut worst_ci) = (0.0_f64, 0.0_f64);
        for (p, r) in curve.points.iter().zip(&rows) {
            assert_eq!(p.m, r.af, "{name}: AF");
            assert_eq!(p.terms, r.terms, "{name}: terms at m = {}", r.af);
            assert!(
                rel_err(p.tau_s, r.tau) <= 5e-5,
                "{name}: tau at m = {}",
                r.af
            );
            let e = rel_err(p.deviation, r.dev);
            worst_dev = worst_dev.max(e);
            assert!(
                e <= 1e-4,
                "{name}: m = {} dev {} vs {} ({e:.2e})",
                r.af,
                p.deviation,
                r.dev
            );
            if c.with_ci {
                let (el, eu) = (rel_err(p.lower, r.min), rel_err(p.upper, r.max));
                worst_ci = worst_ci.max(el).max(eu);
                assert!(
                    el <= 1e-3 && eu <= 1e-3,
                    "{name}: m = {} alpha {} bounds ({}, {}) vs ({}, {})",
                    r.af,
                    r.alpha,
                    p.lower,
                    p.upper,
                    r.min,
                    r.max
                );
            }
        }
        let n_agree = mine
            .points
            .iter()
            .zip(&rows)
            .filter(|(p, r)| p.alpha == r.alpha)
            .count();
        agree += n_agree;
        total += rows.len();
        if c.with_ci {
            disagree.extend(
                mine.points
                    .iter()
                    .zip(&rows)
                    .filter(|(p, r)| p.alpha != r.alpha)
                    .map(|(p, r)| {
                        format!("{name} m = {}: own {}, table {}", r.af, p.alpha, r.alpha)
                    }),
            );
        }
        eprintln!(
            "{name}: {} taus, worst dev {worst_dev:.1e}, worst bound {worst_ci:.1e}; \
             noise id agrees {n_agree}/{}",
            rows.len(),
            rows.len()
        );
    }
    eprintln!("noise identification agrees with Stable32's alpha at {agree} of {total} taus");
    eprintln!("on the tables with bounds it differs at: {disagree:?}");
}

/// The family's ADEV is the existing overlapping ADEV, and TDEV is `tau MDEV / sqrt(3)`
/// (SP 1065 eq. 15) point by point, on a record where both are computed independently.
#[test]
fn adev_and_tdev_follow_their_definitions() {
    let x = column(PHASE_DAT, 0);
    let opts = AllanOptions::default();
    let all = allan_family(&x, 1.0, DataKind::Phase, &opts, &Deviation::ALL).unwrap();
    let names: Vec<Deviation> = all.iter().map(|c| c.deviation).collect();
    assert_eq!(names, Deviation::ALL);
    let adev =
        driftlab::analysis::allan::overlapping_adev(&x, 1.0, DataKind::Phase, &opts).unwrap();
    assert_eq!(all[0].curve, adev);
    for (t, m) in all[3].curve.points.iter().zip(&all[1].curve.points) {
        let factor = m.tau_s / 3.0_f64.sqrt();
        assert!(rel_err(t.deviation, m.deviation * factor) <= 1e-15);
        assert_eq!(t.edf, m.edf);
    }
}

/// A factor that leaves no term for one deviation is an error naming that deviation, while
/// the same factor is accepted for a deviation it leaves terms for.
#[test]
fn factor_without_terms_names_the_deviation() {
    let x = column(PHASE_DAT, 0);
    let np = x.len();
    // 400 leaves Np - 2m = 201 Allan terms, none of the modified or Hadamard deviations.
    let opts = AllanOptions {
        taus: TauSpec::Explicit(vec![1, 400]),
        ..AllanOptions::default()
    };
    assert!(allan_family(&x, 1.0, DataKind::Phase, &opts, &[Deviation::Adev]).is_ok());
    for d in [Deviation::Mdev, Deviation::Hdev, Deviation::Tdev] {
        let err = allan_family(&x, 1.0, DataKind::Phase, &opts, &[Deviation::Adev, d])
            .unwrap_err()
            .to_string();
        assert!(err.contains(d.name()) && err.contains("400"), "{err}");
    }
    assert_eq!(Deviation::Mdev.terms(np / 3, np), np + 1 - 3 * (np / 3));
    assert!(
        deviation_factors(Deviation::Totdev, &TauSpec::Explicit(vec![np / 2 + 1]), np).is_err()
    );
}

/// MDEV and HDEV on frequency data of large integers with a steep drift, where the sliding
/// window outgrows `i64` from m = 64 and the Hadamard term from m = 1024, against the
/// definitions (SP 1065 eqs. 14 and 20) evaluated directly, every window summed afresh in
/// `i128` from the exact integer phase. The samples are integers below 2^40, which the
/// phase store holds to 2^-52 of their range, so the two agree to rounding (1e-12).
#[test]
fn wide_integers_match_the_definitions() {
    let n = 4000;
    let mut rng = crate::allan_support::Rng::new(7);
    let y: Vec<f64> = (0..n)
        .map(|k| {
            let noise = (rng.uniform() * 2f64.powi(30)).floor();
            (1u64 << 39) as f64 + noise + (k as f64) * 2f64.powi(28)
        })
        .collect();
    let phase: Vec<i128> = std::iter::once(0)
        .chain(y.iter().scan(0i128, |acc, &v| {
            *acc += v as i128;
            Some(*acc)
        }))
        .collect();
    let np = phase.len();
    let ms = vec![1, 16, 64, 256, 1024, 1300];
    let opts = AllanOptions {
        taus: TauSpec::Explicit(ms.clone()),
        alpha: Some(0),
        ..AllanOptions::default()
    };
    let out = allan_family(
        &y,
        1.0,
        DataKind::Frequency,
        &opts,
        &[Deviation::Mdev, Deviation::Hdev],
    )
    .unwrap();
    for (i, &m) in ms.iter().enumerate() {
        let d = |i: usize| phase[i + 2 * m] - 2 * phase[i + m] + phase[i];
        let n_mod = np - 3 * m + 1;
        let mut s = 0.0;
        for j in 0..n_mod {
            let w: i128 = (j..j + m).map(d).sum();
            s += (w as f64) * (w as f64);
        }
        let mdev = (s / (2.0 * n_mod as f64)).sqrt() / (m * m) as f64;
        let n_had = np - 3 * m;
        let h: f64 = (0..n_had)
            .map(|j| {
                let v =
                    (phase[j + 3 * m] - 3 * phase[j + 2 * m] + 3 * phase[j + m] - phase[j]) as f64;
                v * v
            })
            .sum();
        let hdev = (h / (6.0 * n_had as f64)).sqrt() / m as f64;
        let (gm, gh) = (
            out[0].curve.points[i].deviation,
            out[1].curve.points[i].deviation,
        );
        assert!(rel_err(gm, mdev) <= 1e-12, "m = {m}: mdev {gm} vs {mdev}");
        assert!(rel_err(gh, hdev) <= 1e-12, "m = {m}: hdev {gh} vs {hdev}");
    }
}
