//! The paper preset against the statistics of Wang et al. 2014 (docs/method.md): variance
//! 188.90 nm^2, lag-1/lag-2 autocorrelation 0.802/0.603 (implied by all of Table 1's models),
//! an ARMA(1,1) near phi = 0.7523, theta = +0.1440, and an overlapping Allan deviation of
//! 0.7 nm at tau = 1 s. Tolerances as the task sets them (variance 5 %, r1 +- 0.02, ADEV
//! 0.5-0.9 nm). The ARMA(1,1) is fitted here by the method of moments: phi = r2 / r1 and
//! theta the invertible root of r1 = (1 + phi theta)(phi + theta) / (1 + 2 phi theta + theta^2).

use crate::simulate_common;

use driftlab::analysis::simulate::{paper_preset, paper_preset_with, simulate_bead};
use simulate_common::{acf, autocov, oadev};

/// ARMA(1,1) by moments ("+" MA sign) from r1, r2; theta by bisection on (-1, 1).
fn arma11_moments(r1: f64, r2: f64) -> (f64, f64) {
    let phi = r2 / r1;
    let rho1 = |t: f64| (1.0 + phi * t) * (phi + t) / (1.0 + 2.0 * phi * t + t * t);
    let (mut lo, mut hi) = (-0.999, 0.999);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if rho1(mid) < r1 { lo = mid } else { hi = mid }
    }
    (phi, 0.5 * (lo + hi))
}

#[test]
fn short_preset_has_the_papers_short_time_structure() {
    // 10 s, the length the paper's ARMA fits used (docs/method.md: AIC values imply N = 1e6).
    let x = simulate_bead(&paper_preset_with(1_000_000, 7)).unwrap();
    assert_eq!(x.len(), 1_000_000);
    let r = acf(&x, 2);
    let (phi, theta) = arma11_moments(r[1], r[2]);
    eprintln!(
        "1e6 samples: var {:.2} r1 {:.4} r2 {:.4} phi {phi:.4} theta {theta:.4}",
        autocov(&x, 0)[0],
        r[1],
        r[2]
    );
    assert!((r[1] - 0.80).abs() <= 0.02, "r1 {}", r[1]);
    assert!((r[2] - 0.60).abs() <= 0.02, "r2 {}", r[2]);
    assert!((0.74..=0.80).contains(&phi), "phi {phi}");
    assert!((0.10..=0.20).contains(&theta), "theta {theta}");
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "1e7 samples: run with cargo test --release"
)]
fn full_preset_matches_the_papers_statistics() {
    let p = paper_preset();
    assert_eq!(p.samples, 10_000_000);
    assert_eq!(p.rate_hz, 100_000.0);
    let x = simulate_bead(&p).unwrap();
    let c = autocov(&x, 2);
    let r = [1.0, c[1] / c[0], c[2] / c[0]];
    let (phi, theta) = arma11_moments(r[1], r[2]);
    let adev_1s = oadev(&x, 100_000);
    eprintln!(
        "preset: var {:.3} nm^2, r1 {:.4}, r2 {:.4}, ARMA(1,1) phi {phi:.4} theta {theta:.4}, \
         ADEV(1 s) {adev_1s:.4} nm",
        c[0], r[1], r[2]
    );
    assert!((c[0] / 189.0 - 1.0).abs() <= 0.05, "variance {}", c[0]);
    assert!((r[1] - 0.80).abs() <= 0.02, "r1 {}", r[1]);
    assert!((r[2] - 0.60).abs() <= 0.02, "r2 {}", r[2]);
    assert!((0.74..=0.80).contains(&phi), "phi {phi}");
    assert!((0.10..=0.20).contains(&theta), "theta {theta}");
    assert!((0.5..=0.9).contains(&adev_1s), "ADEV at 1 s {adev_1s}");
}
