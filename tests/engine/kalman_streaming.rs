//! Properties of the streaming filter: the steady-state switch is invisible at 1e-12, any
//! chunking of the input gives exactly the batch output, and missing samples are skipped
//! the way the full recursion skips them.

use crate::kalman_support;

use driftlab::analysis::ArmaModel;
use driftlab::analysis::kalman::{KalmanFilter, KalmanOptions, filter};
use driftlab::analysis::state_space::StateSpace;
use kalman_support::*;
use nalgebra::DMatrix;

fn paper_model() -> ArmaModel {
    ArmaModel {
        phi: vec![0.7358, 0.01263],
        theta: vec![0.1592],
        sigma2: 66.51461458478457,
    }
}

fn spaces() -> Vec<StateSpace> {
    let m = paper_model();
    let harvey = StateSpace::harvey(&m, 10.0).unwrap();
    // The same model in another state basis: dense transition, observation [1, -0.5].
    let dense = transformed(
        &harvey,
        &DMatrix::from_row_slice(2, 2, &[1.0, 0.5, 0.0, 1.0]),
        &DMatrix::from_row_slice(2, 2, &[1.0, -0.5, 0.0, 1.0]),
    );
    vec![
        dense,
        StateSpace::harvey(&m, 10.0).unwrap(),
        StateSpace::paper(&m, 10.0, m.sigma2).unwrap(),
        // Dimension 1, 3 and 4 (the slice loop), with measurement noise.
        StateSpace::harvey(
            &ArmaModel {
                phi: vec![0.8],
                theta: vec![],
                sigma2: 66.0,
            },
            10.0,
        )
        .unwrap(),
        StateSpace::harvey(
            &ArmaModel {
                phi: vec![0.9, -0.13, 0.02],
                theta: vec![],
                sigma2: 66.0,
            },
            10.0,
        )
        .unwrap(),
        StateSpace::harvey(
            &ArmaModel {
                phi: vec![0.6, 0.1],
                theta: vec![0.3, -0.2, 0.1],
                sigma2: 66.0,
            },
            10.0,
        )
        .unwrap(),
    ]
}

/// max |a - b| / max |b|, and the element-wise relative error with a 1 nm floor.
fn rel_diff(a: &[f64], b: &[f64]) -> (f64, f64) {
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let mut worst_abs = 0.0f64;
    let mut worst_rel = 0.0f64;
    for (x, y) in a.iter().zip(b) {
        worst_abs = worst_abs.max((x - y).abs());
        worst_rel = worst_rel.max((x - y).abs() / y.abs().max(1.0));
    }
    (worst_abs / scale, worst_rel)
}

#[test]
fn steady_state_switch_changes_output_below_1e_12() {
    let z = series().z_nm;
    for ss in spaces() {
        let fast = filter(&ss, &z, &KalmanOptions::default(), None).unwrap();
        let full = filter(
            &ss,
            &z,
            &KalmanOptions {
                steady_state: false,
                ..Default::default()
            },
            None,
        )
        .unwrap();
        assert!(
            fast.converged_at.is_some(),
            "dim {} never converged",
            ss.dim
        );
        assert_eq!(fast.converged_at, full.converged_at);
        let (rel_max, rel_elem) = rel_diff(&fast.filtered, &full.filtered);
        eprintln!(
            "{:?} dim {}: converged at {:?}, max diff / max {rel_max:.2e}, element-wise {rel_elem:.2e}",
            ss.form, ss.dim, fast.converged_at
        );
        assert!(
            rel_max < 1e-12 && rel_elem < 1e-12,
            "steady state moved the output by {rel_max:e}"
        );
        assert_rel(
            "loglik steady vs full",
            fast.loglik,
            full.loglik,
            1e-12,
            0.0,
        );
    }
}

#[test]
fn random_chunks_give_exactly_the_batch_output() {
    let z = series().z_nm;
    let mut rng = Normal::new(7);
    for ss in spaces() {
        let mut batch_innov = Vec::new();
        let batch = filter(&ss, &z, &KalmanOptions::default(), Some(&mut batch_innov)).unwrap();
        for round in 0..3 {
            let mut kf = KalmanFilter::new(&ss, &KalmanOptions::default()).unwrap();
            let mut out = vec![f64::NAN; z.len()];
            let mut innov = vec![f64::NAN; z.len()];
            let mut i = 0;
            while i < z.len() {
                // Sizes 0..=700, some single steps, some empty chunks.
                let u = rng.uniform();
                let len = ((u * u * 700.0) as usize).min(z.len() - i);
                if round == 2 && len.is_multiple_of(3) {
                    let st = kf.step(z[i]);
                    out[i] = st.filtered;
                    innov[i] = st.innovation;
                    i += 1;
                    continue;
                }
                let (fo, io) = (&mut out[i..i + len], &mut innov[i..i + len]);
                if round == 0 {
                    kf.process(&z[i..i + len], fo).unwrap();
                    io.copy_from_slice(&batch_innov[i..i + len]);
                } else {
                    kf.process_with_innovations(&z[i..i + len], fo, io).unwrap();
                }
                i += len;
            }
            assert_eq!(kf.samples_seen(), z.len());
            assert_eq!(kf.converged_at(), batch.converged_at);
            for k in 0..z.len() {
                assert_eq!(
                    out[k].to_bits(),
                    batch.filtered[k].to_bits(),
                    "round {round}, sample {k}"
                );
                assert_eq!(
                    innov[k].to_bits(),
                    batch_innov[k].to_bits(),
                    "innovation {k}"
                );
            }
            assert_eq!(kf.loglik().to_bits(), batch.loglik.to_bits());
            assert_eq!(kf.gain(), &batch.steady_state_gain[..]);
        }
    }
}

#[test]
fn missing_samples_are_skipped_like_the_full_recursion() {
    let mut z = series().z_nm;
    for k in [0, 5000, 5001, 12000, 19999] {
        z[k] = f64::NAN;
    }
    z[7000] = f64::INFINITY;
    for ss in spaces() {
        let mut innov = Vec::new();
        let fast = filter(&ss, &z, &KalmanOptions::default(), Some(&mut innov)).unwrap();
        let full = filter(
            &ss,
            &z,
            &KalmanOptions {
                steady_state: false,
                ..Default::default()
            },
            None,
        )
        .unwrap();
        let (rel_max, rel_elem) = rel_diff(&fast.filtered, &full.filtered);
        assert!(
            rel_max < 1e-12 && rel_elem < 1e-12,
            "dim {}: {rel_max:e} {rel_elem:e}",
            ss.dim
        );
        assert!(fast.loglik.is_finite());
        assert_rel("loglik with gaps", fast.loglik, full.loglik, 1e-12, 0.0);
        assert!(innov[5000].is_nan() && innov[7000].is_nan() && innov[19999].is_nan());
        assert!(fast.filtered.iter().all(|v| v.is_finite()));
        // A missing sample's filtered value is the prediction: 5001 follows 5000 by T alone.
        let mut kf = KalmanFilter::new(&ss, &KalmanOptions::default()).unwrap();
        let mut out = vec![0.0; 5000];
        kf.process(&z[..5000], &mut out).unwrap();
        let st = kf.step(f64::NAN);
        assert_eq!(st.filtered, st.predicted);
        assert_eq!(st.filtered.to_bits(), fast.filtered[5000].to_bits());
    }
}

#[test]
fn rejects_inconsistent_input() {
    let ss = StateSpace::harvey(&paper_model(), 10.0).unwrap();
    let mut kf = KalmanFilter::new(&ss, &KalmanOptions::default()).unwrap();
    assert!(kf.process(&[1.0, 2.0], &mut [0.0]).is_err());
    assert!(
        kf.process_with_innovations(&[1.0], &mut [0.0], &mut [])
            .is_err()
    );
    let mut bad = ss.clone();
    bad.transition = bad.transition.remove_column(1);
    assert!(KalmanFilter::new(&bad, &KalmanOptions::default()).is_err());
    let mut bad = ss.clone();
    bad.initial_covariance[(1, 1)] = f64::NAN;
    assert!(KalmanFilter::new(&bad, &KalmanOptions::default()).is_err());
    let mut bad = ss.clone();
    bad.measurement_variance = -1.0;
    assert!(filter(&bad, &[1.0], &KalmanOptions::default(), None).is_err());
    let opts = KalmanOptions {
        convergence_tolerance: f64::NAN,
        ..Default::default()
    };
    assert!(KalmanFilter::new(&ss, &opts).is_err());
    // A degenerate space (no noise anywhere) is reported, not filtered into NaNs.
    let mut dead = ss.clone();
    dead.state_noise_covariance = nalgebra::DMatrix::zeros(2, 2);
    dead.initial_covariance = nalgebra::DMatrix::zeros(2, 2);
    dead.measurement_variance = 0.0;
    assert!(filter(&dead, &[1.0, 2.0], &KalmanOptions::default(), None).is_err());
    // Empty input is fine.
    let run = filter(&ss, &[], &KalmanOptions::default(), None).unwrap();
    assert!(run.filtered.is_empty() && run.loglik == 0.0);
}

/// `S A S^-1` etc. for a state space written in another basis `s~ = S s`.
fn transformed(ss: &StateSpace, s: &DMatrix<f64>, s_inv: &DMatrix<f64>) -> StateSpace {
    let mut out = ss.clone();
    out.transition = s * &ss.transition * s_inv;
    out.state_noise_covariance = s * &ss.state_noise_covariance * s.transpose();
    out.initial_covariance = s * &ss.initial_covariance * s.transpose();
    out.observation = s_inv.tr_mul(&ss.observation);
    out
}

#[test]
fn a_change_of_state_basis_leaves_the_output_unchanged() {
    // The observation model is basis-free, so a dense, non-e1 form (the general loop) must
    // reproduce the structured Harvey loop. S is triangular with unit diagonal, so S^-1 is
    // exact to write down.
    let z = series().z_nm;
    for ss in [spaces()[1].clone(), spaces()[5].clone()] {
        let m = ss.dim;
        let mut s = DMatrix::identity(m, m);
        let mut s_inv = DMatrix::identity(m, m);
        // S = I + 0.5 E_{01}: S^-1 = I - 0.5 E_{01}, and C S^-1 = [1, -0.5, 0, ..].
        s[(0, 1)] = 0.5;
        s_inv[(0, 1)] = -0.5;
        let other = transformed(&ss, &s, &s_inv);
        assert_eq!(other.observation[1], -0.5);
        let (mut i1, mut i2) = (Vec::new(), Vec::new());
        let a = filter(&ss, &z, &KalmanOptions::default(), Some(&mut i1)).unwrap();
        let b = filter(&other, &z, &KalmanOptions::default(), Some(&mut i2)).unwrap();
        let (rel_max, rel_elem) = rel_diff(&b.filtered, &a.filtered);
        eprintln!(
            "dim {m}: basis change moves the output by {rel_max:.2e} (element-wise {rel_elem:.2e})"
        );
        assert!(rel_max < 1e-12 && rel_elem < 1e-11);
        let (rel_max, _) = rel_diff(&i2, &i1);
        assert!(rel_max < 1e-12);
        assert_rel("loglik in another basis", b.loglik, a.loglik, 1e-12, 0.0);
    }
}

#[test]
fn steady_state_switch_on_random_models() {
    // Random stationary ARMA(p <= 4, q <= 3) models, sigma2 and R over six decades, R = 0 in
    // a third of them, both forms: the gain always converges (also when rounding leaves it
    // cycling between neighbouring values) and the switch stays below 1e-12.
    let mut g = Normal::new(77);
    let y: Vec<f64> = (0..8000).map(|_| 10.0 * g.sample()).collect();
    let mut tried = 0;
    let mut worst = 0.0f64;
    let mut converged = 0;
    while tried < 400 {
        let p = (g.uniform() * 5.0) as usize;
        let q = (g.uniform() * 4.0) as usize;
        let phi: Vec<f64> = (0..p).map(|_| (g.uniform() - 0.5) * 1.6).collect();
        if !driftlab::analysis::state_space::is_stationary(&phi) {
            continue;
        }
        let theta: Vec<f64> = (0..q).map(|_| (g.uniform() - 0.5) * 1.6).collect();
        let sigma2 = 10f64.powf(g.uniform() * 6.0 - 3.0);
        let r = if g.uniform() < 0.3 {
            0.0
        } else {
            10f64.powf(g.uniform() * 6.0 - 3.0)
        };
        let model = ArmaModel { phi, theta, sigma2 };
        for ss in [
            StateSpace::harvey(&model, r).unwrap(),
            StateSpace::paper(&model, 10.0, r.max(1e-3)).unwrap(),
        ] {
            tried += 1;
            let fast = filter(&ss, &y, &KalmanOptions::default(), None).unwrap();
            let full = filter(
                &ss,
                &y,
                &KalmanOptions {
                    steady_state: false,
                    ..Default::default()
                },
                None,
            )
            .unwrap();
            let (rel_max, _) = rel_diff(&fast.filtered, &full.filtered);
            worst = worst.max(rel_max);
            assert!(
                rel_max < 1e-12,
                "{model:?} R {r} {:?}: {rel_max:e}",
                ss.form
            );
            converged += usize::from(fast.converged_at.is_some());
        }
    }
    eprintln!("{tried} random filters, {converged} converged: worst switch effect {worst:.2e}");
    // Slow cases (an MA root near the unit circle with R = 0) may need more than 8000
    // samples; the rest must reach the steady state.
    assert!(
        converged >= tried * 9 / 10,
        "only {converged} of {tried} converged"
    );
}
