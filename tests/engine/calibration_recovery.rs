//! Trap calibration on simulated traces with known truth: an Ornstein-Uhlenbeck bead
//! sampled exactly (so aliased), in volts, with and without a photodiode filter
//! (`simulate_calibration_trace`). Over 20 seeds the 95 % intervals `estimate +- 1.96 se`
//! of fc and D cover the truth in at least 17 (a binomial(20, 0.95) count is below 17 with
//! probability 1.6 %), and so does the equipartition stiffness's interval around the true
//! stiffness; the fitted diode parameters' intervals too when the filter is fitted.

use driftlab::analysis::calibration::calibrate;
use driftlab::analysis::simulate::simulate_calibration_trace;

use crate::calibration_support::trap;

const SEEDS: u64 = 20;
const SAMPLES: usize = 1 << 18;
const Z95: f64 = 1.959_964;

fn covers(estimate: f64, se: f64, truth: f64) -> bool {
    (estimate - truth).abs() <= Z95 * se
}

fn check(diode: Option<(f64, f64)>) {
    let (p, o) = trap(diode);
    let (mut fc, mut d, mut eq, mut fd, mut alpha) = (0, 0, 0, 0, 0);
    for seed in 0..SEEDS {
        let volts = simulate_calibration_trace(&p, SAMPLES, 1000 + seed);
        let c = calibrate(&volts, p.rate_hz, false, &o).expect("calibration");
        fc += usize::from(covers(c.fc_hz, c.fc_std_error, p.fc_hz()));
        d += usize::from(covers(
            c.diffusion,
            c.diffusion_std_error,
            p.diffusion_v2_per_s(),
        ));
        eq += usize::from(covers(
            c.equipartition.kappa_pn_per_nm,
            c.equipartition.kappa_std_error,
            p.kappa_pn_per_nm,
        ));
        if let Some((f_diode, a)) = diode {
            fd += usize::from(covers(
                c.f_diode_hz.unwrap(),
                c.f_diode_std_error.unwrap(),
                f_diode,
            ));
            alpha += usize::from(covers(c.alpha.unwrap(), c.alpha_std_error.unwrap(), a));
        }
    }
    eprintln!(
        "diode {diode:?}: covered fc {fc}, D {d}, equipartition {eq}, f_diode {fd}, alpha {alpha} of {SEEDS}"
    );
    assert!(fc >= 17, "fc covered in {fc} of {SEEDS}");
    assert!(d >= 17, "D covered in {d} of {SEEDS}");
    assert!(eq >= 17, "equipartition kappa covered in {eq} of {SEEDS}");
    if diode.is_some() {
        assert!(fd >= 17, "f_diode covered in {fd} of {SEEDS}");
        assert!(alpha >= 17, "alpha covered in {alpha} of {SEEDS}");
    }
}

#[test]
fn intervals_cover_the_truth_without_a_diode_filter() {
    check(None);
}

#[test]
fn intervals_cover_the_truth_with_a_fitted_diode_filter() {
    check(Some((10_000.0, 0.4)));
}
