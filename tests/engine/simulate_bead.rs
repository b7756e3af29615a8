//! `simulate_bead` against the closed forms of its components, stream independence,
//! units and input validation.
//!
//! Closed forms used (overdamped bead, Ornstein-Uhlenbeck with variance s2 = k_B T / kappa,
//! relaxation time tau_c = 6 pi eta r / kappa, sample interval dt, u = dt / tau_c):
//! - point samples: an AR(1) with phi = e^{-u}: variance s2, r_k = e^{-k u}.
//! - samples averaged over each interval, y_k = (1/dt) int_{k dt}^{(k+1) dt} x(t) dt: from
//!   Cov x(t) x(t') = s2 e^{-|t-t'|/tau_c},
//!   Var y = (s2/dt^2) int int e^{-|t-t'|/tau_c} = s2 * 2 (u - 1 + e^{-u}) / u^2,
//!   Cov(y_0, y_k) = (s2/dt^2) (tau_c (1 - e^{-u}))^2 e^{-(k-1) u} for k >= 1, so
//!   r_1 = (1 - e^{-u})^2 / (2 (u - 1 + e^{-u})), r_k = r_1 e^{-(k-1) u}.
//! - random walk: increments over L samples have variance q L dt.

use crate::simulate_common;

use driftlab::analysis::AnalysisError;
use driftlab::analysis::simulate::{BeadParams, Output, simulate_bead};
use simulate_common::{acf, acf_se, assert_within, autocov, mean, oadev, variance_se};

const KB: f64 = 1.380649e-23;

/// Thermal motion only: no drift, no detector noise.
fn quiet(samples: usize, averaging: bool) -> BeadParams {
    BeadParams {
        samples,
        detector_averaging: averaging,
        drift_random_walk_nm2_per_s: 0.0,
        drift_flicker_nm: 0.0,
        detector_noise_nm: 0.0,
        ..BeadParams::default()
    }
}

/// (s2 in nm^2, u = dt / tau_c) from the physical parameters, computed here independently.
fn ou_constants(p: &BeadParams) -> (f64, f64) {
    let s2 = KB * p.temperature_k / p.stiffness_n_per_m * 1e18;
    let gamma = 6.0 * std::f64::consts::PI * p.viscosity_pa_s * p.bead_radius_m;
    let u = p.stiffness_n_per_m / gamma / p.rate_hz;
    (s2, u)
}

#[test]
fn same_seed_same_output_different_seed_different() {
    let p = BeadParams {
        samples: 20_000,
        ..BeadParams::default()
    };
    let a = simulate_bead(&p).unwrap();
    let b = simulate_bead(&p).unwrap();
    let c = simulate_bead(&BeadParams {
        seed: 2,
        ..p.clone()
    })
    .unwrap();
    assert_eq!(a.len(), 20_000);
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
    assert!(a.iter().zip(&c).filter(|(x, y)| x != y).count() > 19_990);
    // A longer trace starts with the shorter one (block boundaries do not matter).
    let longer = simulate_bead(&BeadParams {
        samples: 20_500,
        ..p.clone()
    })
    .unwrap();
    assert!(
        a.iter()
            .zip(&longer)
            .all(|(x, y)| x.to_bits() == y.to_bits())
    );
}

#[test]
fn point_sampled_ou_variance_and_lag1() {
    let n = 1_000_000;
    let p = quiet(n, false);
    let (s2, u) = ou_constants(&p);
    let phi = (-u).exp();
    let x = simulate_bead(&p).unwrap();
    let c = autocov(&x, 2);
    let r = acf(&x, 2);
    let rho = |j: usize| phi.powi(j as i32);
    assert_within(
        "OU variance (nm^2)",
        c[0],
        s2,
        variance_se(|j| s2 * rho(j), n, 2000),
        4.0,
    );
    assert_within("OU r1", r[1], phi, acf_se(rho, 1, n, 2000), 4.0);
    assert_within("OU r2", r[2], phi * phi, acf_se(rho, 2, n, 2000), 4.0);
}

#[test]
fn detector_averaged_ou_variance_and_lag1() {
    // A corner frequency near 4.7 kHz at 100 kHz (u ~ 0.3) makes averaging matter:
    // the averaged variance is ~9 % below s2 and r1 ~0.83 instead of e^{-u} ~0.74.
    let n = 1_000_000;
    let p = BeadParams {
        viscosity_pa_s: 7.5e-5,
        stiffness_n_per_m: 2.1e-5,
        ..quiet(n, true)
    };
    let (s2, u) = ou_constants(&p);
    let e = (-u).exp();
    let var = s2 * 2.0 * (u - 1.0 + e) / (u * u);
    let r1 = (1.0 - e).powi(2) / (2.0 * (u - 1.0 + e));
    let rho = |j: usize| {
        if j == 0 {
            1.0
        } else {
            r1 * e.powi(j as i32 - 1)
        }
    };
    eprintln!("u = {u:.4}, s2 = {s2:.3}, averaged variance {var:.3}, r1 {r1:.5}");
    assert!(var < 0.93 * s2 && r1 > e + 0.05);

    let x = simulate_bead(&p).unwrap();
    let c = autocov(&x, 3);
    let r = acf(&x, 3);
    assert_within(
        "averaged variance (nm^2)",
        c[0],
        var,
        variance_se(|j| var * rho(j), n, 500),
        4.0,
    );
    assert_within("averaged r1", r[1], r1, acf_se(rho, 1, n, 500), 4.0);
    assert_within("averaged r2", r[2], rho(2), acf_se(rho, 2, n, 500), 4.0);
    assert_within("averaged r3", r[3], rho(3), acf_se(rho, 3, n, 500), 4.0);
}

#[test]
fn averaging_a_slow_bead_changes_little() {
    // u ~ 0.06: averaged variance s2 * (1 - u/3 + ...) and r1 ~ e^{-u} (1 + u^2/12 ...):
    // a check of the small-u branch of the simulator against the same closed forms.
    let n = 500_000;
    let p = quiet(n, true);
    let (s2, u) = ou_constants(&p);
    let e = (-u).exp();
    let var = s2 * 2.0 * (u - 1.0 + e) / (u * u);
    let r1 = (1.0 - e).powi(2) / (2.0 * (u - 1.0 + e));
    let rho = |j: usize| {
        if j == 0 {
            1.0
        } else {
            r1 * e.powi(j as i32 - 1)
        }
    };
    let x = simulate_bead(&p).unwrap();
    let c = autocov(&x, 1);
    let r = acf(&x, 1);
    assert_within(
        "slow averaged variance",
        c[0],
        var,
        variance_se(|j| var * rho(j), n, 3000),
        4.0,
    );
    assert_within("slow averaged r1", r[1], r1, acf_se(rho, 1, n, 3000), 4.0);
}

#[test]
fn random_walk_increments_have_variance_q_dt() {
    // The random walk is isolated exactly as (trace with walk) - (trace without): the other
    // components use their own streams and are unchanged.
    let n = 1_000_000;
    let q = 0.05;
    let base = BeadParams {
        drift_random_walk_nm2_per_s: 0.0,
        ..BeadParams {
            samples: n,
            ..BeadParams::default()
        }
    };
    let with = BeadParams {
        drift_random_walk_nm2_per_s: q,
        ..base.clone()
    };
    let a = simulate_bead(&base).unwrap();
    let b = simulate_bead(&with).unwrap();
    let walk: Vec<f64> = b.iter().zip(&a).map(|(b, a)| b - a).collect();
    assert_eq!(walk[0], 0.0, "the walk starts at 0");
    let dt = 1.0 / base.rate_hz;
    let inc: Vec<f64> = walk.windows(2).map(|w| w[1] - w[0]).collect();
    let m = inc.len();
    let v = inc.iter().map(|d| d * d).sum::<f64>() / m as f64;
    assert_within(
        "walk increment variance",
        v,
        q * dt,
        q * dt * (2.0 / m as f64).sqrt(),
        4.0,
    );
    let r = acf(&inc, 1);
    assert_within("walk increment r1", r[1], 0.0, 1.0 / (m as f64).sqrt(), 4.0);
    // Over L = 1000 samples (disjoint spans): variance q L dt.
    let l = 1000;
    let big: Vec<f64> = walk.chunks_exact(l).map(|c| c[l - 1] - c[0]).collect();
    let vb = big.iter().map(|d| d * d).sum::<f64>() / big.len() as f64;
    let want = q * (l - 1) as f64 * dt;
    assert_within(
        "walk L-step variance",
        vb,
        want,
        want * (2.0 / big.len() as f64).sqrt(),
        4.0,
    );
}

#[test]
fn components_add_up_in_the_recorded_trace() {
    // Stiff trap + strong random walk, point sampling: increments over L = 100 samples
    // (e^{-L u} ~ 0) have variance 2 s2 (1 - e^{-L u}) + q L dt, all from the closed forms.
    let n = 2_000_000;
    let q = 1.0e4;
    let p = BeadParams {
        stiffness_n_per_m: 1e-3,
        drift_random_walk_nm2_per_s: q,
        ..quiet(n, false)
    };
    let (s2, u) = ou_constants(&p);
    let l = 100;
    let dt = 1.0 / p.rate_hz;
    let want = 2.0 * s2 * (1.0 - (-(l as f64) * u).exp()) + q * l as f64 * dt;
    let x = simulate_bead(&p).unwrap();
    // Every other span, so the increments share no end point and are independent.
    let inc: Vec<f64> = x.chunks_exact(2 * l).map(|c| c[l] - c[0]).collect();
    let v = inc.iter().map(|d| d * d).sum::<f64>() / inc.len() as f64;
    assert_within(
        "thermal + walk increment variance",
        v,
        want,
        want * (2.0 / inc.len() as f64).sqrt(),
        4.0,
    );
}

#[test]
fn detector_noise_is_white_and_independent_of_the_rest() {
    let n = 1_000_000;
    let base = BeadParams {
        detector_noise_nm: 0.0,
        samples: n,
        ..BeadParams::default()
    };
    let noisy = BeadParams {
        detector_noise_nm: 2.0,
        ..base.clone()
    };
    let a = simulate_bead(&base).unwrap();
    let b = simulate_bead(&noisy).unwrap();
    let d: Vec<f64> = b.iter().zip(&a).map(|(b, a)| b - a).collect();
    let c = autocov(&d, 1);
    assert_within(
        "noise variance",
        c[0],
        4.0,
        4.0 * (2.0 / n as f64).sqrt(),
        4.0,
    );
    assert_within("noise r1", c[1] / c[0], 0.0, 1.0 / (n as f64).sqrt(), 4.0);
    assert_within("noise mean", mean(&d), 0.0, 2.0 / (n as f64).sqrt(), 4.0);
}

/// Expected Allan variance of m-sample averages of a stationary AR(1) with variance v and
/// coefficient a: (1/m^2) [Var S - Cov(S_1, S_2)] for adjacent block sums S_1, S_2.
fn ar1_avar(v: f64, a: f64, m: usize) -> f64 {
    let mut var_s = m as f64;
    let mut cov = 0.0;
    let mut ak = 1.0;
    for k in 1..2 * m {
        ak *= a;
        if k < m {
            var_s += 2.0 * (m - k) as f64 * ak;
        }
        cov += (m as f64 - (k as f64 - m as f64).abs()) * ak;
    }
    v * (var_s - cov) / (m * m) as f64
}

#[test]
fn flicker_drift_has_the_requested_allan_floor() {
    // The 1/f drift, isolated as a difference of two traces, over a band of 1 Hz - 10 kHz.
    // Construction (module doc): one OU term per decade at f_j = 1, 10, ..., 1e4 Hz, each with
    // variance h ln 10, h = A^2 / (2 ln 2). Its exact Allan variance at tau = m dt is the sum
    // of the terms' AR(1) Allan variances; inside the band it should be A^2 within the
    // documented ripple (+-2.5 % in variance). Estimator spread from 10 independent seeds.
    let amp = 5.0;
    let n = 1_000_000;
    let m = 300; // tau = 3 ms, inside 3/(2 pi 1e4) .. 1/(6 pi) s
    let base = BeadParams {
        samples: n,
        drift_flicker_nm: 0.0,
        drift_random_walk_nm2_per_s: 0.0,
        drift_flicker_low_hz: 1.0,
        drift_flicker_high_hz: 1e4,
        ..BeadParams::default()
    };
    let dt = 1.0 / base.rate_hz;
    let h = amp * amp / (2.0 * std::f64::consts::LN_2);
    let v = h * std::f64::consts::LN_10;
    let expected: f64 = (0..5)
        .map(|j| {
            let f = 10f64.powi(j);
            ar1_avar(v, (-2.0 * std::f64::consts::PI * f * dt).exp(), m)
        })
        .sum();
    assert!(
        (expected / (amp * amp) - 1.0).abs() < 0.025,
        "construction {expected}"
    );

    let mut est = Vec::new();
    for seed in 0..10 {
        let off = BeadParams {
            seed,
            ..base.clone()
        };
        let on = BeadParams {
            drift_flicker_nm: amp,
            ..off.clone()
        };
        let a = simulate_bead(&off).unwrap();
        let b = simulate_bead(&on).unwrap();
        let d: Vec<f64> = b.iter().zip(&a).map(|(b, a)| b - a).collect();
        est.push(oadev(&d, m).powi(2));
    }
    let k = est.len() as f64;
    let avg = est.iter().sum::<f64>() / k;
    let sd = (est.iter().map(|e| (e - avg).powi(2)).sum::<f64>() / (k - 1.0)).sqrt();
    assert_within(
        "flicker Allan variance (nm^2)",
        avg,
        expected,
        sd / k.sqrt(),
        4.5,
    );
}

#[test]
fn volts_are_nanometres_over_the_calibration() {
    let p = BeadParams {
        samples: 10_000,
        ..BeadParams::default()
    };
    let nm = simulate_bead(&p).unwrap();
    let v = simulate_bead(&BeadParams {
        output: Output::Volts { nm_per_v: 250.0 },
        ..p.clone()
    })
    .unwrap();
    for (a, b) in nm.iter().zip(&v) {
        assert!((b * 250.0 - a).abs() <= 1e-12 * a.abs().max(1.0));
    }
}

#[test]
fn params_serde_roundtrip_defaults_and_unknown_fields() {
    let p = BeadParams {
        output: Output::Volts { nm_per_v: 100.0 },
        ..BeadParams::default()
    };
    let json = serde_json::to_string(&p).unwrap();
    assert!(json.contains("\"unit\":\"volts\""), "{json}");
    let back: BeadParams = serde_json::from_str(&json).unwrap();
    assert_eq!(back, p);
    let partial: BeadParams = serde_json::from_str(r#"{"samples": 10, "seed": 5}"#).unwrap();
    assert_eq!(
        partial,
        BeadParams {
            samples: 10,
            seed: 5,
            ..BeadParams::default()
        }
    );
    assert!(serde_json::from_str::<BeadParams>(r#"{"stifness_n_per_m": 1}"#).is_err());
}

fn rejects(p: BeadParams, name: &str) {
    let err = simulate_bead(&p).unwrap_err();
    assert!(
        matches!(&err, AnalysisError::InvalidOption { name: n, .. } if *n == name),
        "expected {name}, got {err}"
    );
    assert!(err.to_string().contains(name), "{err}");
}

#[test]
fn bad_params_are_rejected_naming_the_parameter() {
    let ok = BeadParams {
        samples: 10,
        ..BeadParams::default()
    };
    rejects(
        BeadParams {
            stiffness_n_per_m: -1e-5,
            ..ok.clone()
        },
        "stiffness_n_per_m",
    );
    rejects(
        BeadParams {
            stiffness_n_per_m: 0.0,
            ..ok.clone()
        },
        "stiffness_n_per_m",
    );
    rejects(
        BeadParams {
            viscosity_pa_s: f64::NAN,
            ..ok.clone()
        },
        "viscosity_pa_s",
    );
    rejects(
        BeadParams {
            rate_hz: 0.0,
            ..ok.clone()
        },
        "rate_hz",
    );
    rejects(
        BeadParams {
            rate_hz: f64::INFINITY,
            ..ok.clone()
        },
        "rate_hz",
    );
    rejects(
        BeadParams {
            bead_radius_m: -0.5e-6,
            ..ok.clone()
        },
        "bead_radius_m",
    );
    rejects(
        BeadParams {
            temperature_k: 0.0,
            ..ok.clone()
        },
        "temperature_k",
    );
    rejects(
        BeadParams {
            detector_noise_nm: -1.0,
            ..ok.clone()
        },
        "detector_noise_nm",
    );
    rejects(
        BeadParams {
            drift_random_walk_nm2_per_s: f64::NAN,
            ..ok.clone()
        },
        "drift_random_walk_nm2_per_s",
    );
    rejects(
        BeadParams {
            drift_flicker_nm: -0.1,
            ..ok.clone()
        },
        "drift_flicker_nm",
    );
    rejects(
        BeadParams {
            drift_flicker_low_hz: 0.0,
            ..ok.clone()
        },
        "drift_flicker_low_hz",
    );
    rejects(
        BeadParams {
            drift_flicker_high_hz: 0.001,
            ..ok.clone()
        },
        "drift_flicker_high_hz",
    );
    rejects(
        BeadParams {
            drift_flicker_low_hz: 1e-300,
            drift_flicker_high_hz: 1e300,
            ..ok.clone()
        },
        "drift_flicker_high_hz",
    );
    rejects(
        BeadParams {
            output: Output::Volts { nm_per_v: 0.0 },
            ..ok.clone()
        },
        "nm_per_v",
    );
    // Switched-off components do not need a valid band.
    let no_flicker = BeadParams {
        drift_flicker_nm: 0.0,
        drift_flicker_low_hz: f64::NAN,
        ..ok.clone()
    };
    assert_eq!(simulate_bead(&no_flicker).unwrap().len(), 10);
    assert!(
        simulate_bead(&BeadParams {
            samples: 0,
            ..ok.clone()
        })
        .unwrap()
        .is_empty()
    );
    rejects(
        BeadParams {
            samples: usize::MAX,
            ..ok
        },
        "samples",
    );
}
