//! Greenhall's EDF and the chi-squared interval, tested directly against the 68.3 % bounds of
//! Stable32 tables for the whole Allan family the algorithm covers (Allan and Hadamard,
//! overlapping or not, modified or not; alpha as printed in each table). Each bound is
//! recomputed from the table's own deviation, so only the EDF and the quantiles are tested.

use crate::allan_support;

use allan_support::{rel_err, stable32_table};
use driftlab::analysis::AnalysisError;
use driftlab::analysis::allan::{chi2_interval, greenhall_edf};

struct Table {
    file: &'static str,
    n_phase: usize,
    d: u32,
    overlapping: bool,
    modified: bool,
}

const PHASE_DAT: usize = 1001;
const TIC: usize = 55688;

const TABLES: &[Table] = &[
    Table {
        file: "phasedat/phase_dat_oadev_octave.txt",
        n_phase: PHASE_DAT,
        d: 2,
        overlapping: true,
        modified: false,
    },
    Table {
        file: "phasedat/phase_dat_adev_octave.txt",
        n_phase: PHASE_DAT,
        d: 2,
        overlapping: false,
        modified: false,
    },
    Table {
        file: "phasedat/phase_dat_mdev_octave.txt",
        n_phase: PHASE_DAT,
        d: 2,
        overlapping: true,
        modified: true,
    },
    Table {
        file: "phasedat/phase_dat_hdev_octave.txt",
        n_phase: PHASE_DAT,
        d: 3,
        overlapping: false,
        modified: false,
    },
    Table {
        file: "phasedat/phase_dat_ohdev_octave.txt",
        n_phase: PHASE_DAT,
        d: 3,
        overlapping: true,
        modified: false,
    },
    Table {
        file: "Keysight53230A_ti_noise_floor/tic_oadev.txt",
        n_phase: TIC,
        d: 2,
        overlapping: true,
        modified: false,
    },
    Table {
        file: "Keysight53230A_ti_noise_floor/tic_mdev.txt",
        n_phase: TIC,
        d: 2,
        overlapping: true,
        modified: true,
    },
    Table {
        file: "Keysight53230A_ti_noise_floor/tic_hdev.txt",
        n_phase: TIC,
        d: 3,
        overlapping: false,
        modified: false,
    },
    Table {
        file: "Keysight53230A_ti_noise_floor/tic_ohdev.txt",
        n_phase: TIC,
        d: 3,
        overlapping: true,
        modified: false,
    },
    // Frequency data: 10000 values are 10001 phase points.
    Table {
        file: "pink_frequency/s32_oadev_octave.txt",
        n_phase: 10001,
        d: 2,
        overlapping: true,
        modified: false,
    },
];

#[test]
fn bounds_match_stable32_for_the_allan_family() {
    for t in TABLES {
        let mut worst = 0.0_f64;
        for r in stable32_table(t.file) {
            let edf =
                greenhall_edf(r.alpha, t.d, r.af, t.n_phase, t.overlapping, t.modified).unwrap();
            let (lo, hi) = chi2_interval(r.dev, edf, 0.683).unwrap();
            let (el, eh) = (rel_err(lo, r.min), rel_err(hi, r.max));
            worst = worst.max(el).max(eh);
            assert!(
                el <= 1e-3 && eh <= 1e-3,
                "{} m = {} alpha = {}: edf {edf:.3}, ({lo:.5e}, {hi:.5e}) vs ({:.5e}, {:.5e})",
                t.file,
                r.af,
                r.alpha,
                r.min,
                r.max
            );
        }
        eprintln!("{}: worst bound error {worst:.1e}", t.file);
    }
}

/// For white PM the phase samples are iid, so the Allan sum is a Gaussian quadratic form
/// `Q = x' A x`, `A = sum_i c_i c_i'` with `c_i` the second-difference stencil at lag `m`
/// starting at `i` (stride 1 overlapping, `m` otherwise), and its EDF is exactly
/// `2 (E Q)^2 / Var Q = (tr A)^2 / tr(A^2) = (sum_i |c_i|^2)^2 / sum_{i,j} (c_i . c_j)^2`.
fn exact_white_pm_edf(m: usize, n: usize, overlapping: bool) -> f64 {
    let stride = if overlapping { 1 } else { m };
    let starts: Vec<usize> = (0..)
        .map(|k| k * stride)
        .take_while(|&i| i + 2 * m < n)
        .collect();
    let stencil = |i: usize| {
        let mut c = vec![0.0; n];
        c[i] += 1.0;
        c[i + m] -= 2.0;
        c[i + 2 * m] += 1.0;
        c
    };
    let cs: Vec<Vec<f64>> = starts.iter().map(|&i| stencil(i)).collect();
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let tr: f64 = cs.iter().map(|c| dot(c, c)).sum();
    let tr2: f64 = cs
        .iter()
        .flat_map(|a| cs.iter().map(move |b| dot(a, b).powi(2)))
        .sum();
    tr * tr / tr2
}

#[test]
fn white_pm_edf_equals_the_exact_quadratic_form() {
    for &(m, n) in &[
        (1usize, 40usize),
        (3, 60),
        (5, 31),
        (9, 40),
        (12, 50),
        (12, 45),
        (12, 40),
        (10, 21),
    ] {
        for overlapping in [true, false] {
            let exact = exact_white_pm_edf(m, n, overlapping);
            let edf = greenhall_edf(2, 2, m, n, overlapping, false).unwrap();
            assert!(
                rel_err(edf, exact) < 1e-12,
                "m {m}, n {n}, overlapping {overlapping}: {edf} vs exact {exact}"
            );
        }
    }
}

#[test]
fn invalid_arguments_are_errors() {
    assert!(matches!(
        greenhall_edf(-3, 2, 4, 100, true, false),
        Err(AnalysisError::InvalidOption { .. })
    ));
    assert!(matches!(
        greenhall_edf(0, 4, 4, 100, true, false),
        Err(AnalysisError::InvalidOption { .. })
    ));
    assert!(matches!(
        greenhall_edf(0, 2, 0, 100, true, false),
        Err(AnalysisError::InvalidOption { .. })
    ));
    assert!(matches!(
        greenhall_edf(0, 2, 60, 100, true, false),
        Err(AnalysisError::TooFewSamples { .. })
    ));
    assert!(matches!(
        chi2_interval(1.0, 10.0, 1.0),
        Err(AnalysisError::InvalidOption { .. })
    ));
    assert!(matches!(
        chi2_interval(1.0, 0.0, 0.683),
        Err(AnalysisError::InvalidOption { .. })
    ));
    assert!(matches!(
        chi2_interval(1.0, f64::NAN, 0.683),
        Err(AnalysisError::InvalidOption { .. })
    ));
}
