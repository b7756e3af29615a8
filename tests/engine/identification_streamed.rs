//! identify() on a series long enough for its two-worker path (N >= 2^20) scores each
//! candidate in one fused pass without storing residuals. Each candidate's figures must be
//! those of the stored-residual functions, which the reference tests check against
//! statsmodels and scipy: the same log-likelihood (same Kalman blocks, so bit for bit), the
//! same Welch summary (same residual values and segments), and the Ljung-Box Q to rounding
//! (the streamed lag sums are moved to the mean after the pass instead of before it; the AR
//! candidates' lag sums come from the series' own lag sums instead of their residuals).

use crate::identification_support;

use driftlab::analysis::ArmaModel;
use driftlab::analysis::likelihood::gaussian_loglik;
use driftlab::analysis::selection::{
    CandidateResult, CandidateSpec, SelectionOptions, identify, ljung_box,
};
use driftlab::analysis::spectrum::residual_psd_summary;

#[test]
fn fused_scores_equal_the_stored_residual_scores() {
    let n = (1 << 20) + 4321;
    let mut x = identification_support::arma(n, &[0.7358, 0.01263], &[0.1592], 66.5, 11);
    identification_support::demean(&mut x);
    let opts = SelectionOptions::default();
    // A new count comes one at a time; the calls while the thread waits repeat the last.
    let mut calls = 0;
    let id = identify(&x, 1e5, &opts, &mut |d, t| {
        assert_eq!(t, 5);
        assert!(d == calls || d == calls + 1, "count {d} after {calls}");
        calls = d;
        Ok(())
    })
    .unwrap();
    assert_eq!(calls, 5);
    let mut resid = Vec::new();
    for c in &id.candidates {
        let llf = check_q_against_stored_residuals(&x, c, &opts, &mut resid);
        assert_eq!(c.loglik, llf, "{} llf", c.name);
        let psd =
            residual_psd_summary(&resid, 1e5, opts.psd_segment_len, opts.psd_overlap).unwrap();
        assert_eq!(c.residual_psd.as_ref(), Some(&psd), "{} PSD", c.name);
    }
    assert_eq!(id.selected, "ARMA(2,1)");
}

#[test]
fn an_ar_fit_to_a_random_walk_streams_its_residuals_and_agrees() {
    // phi near 1 on a drifting series: the lag sums from the data would amplify rounding
    // too much, so the residuals' own lag sums are streamed; Q must still be the stored
    // residuals' Q to rounding.
    let n = (1 << 20) + 77;
    let mut x = identification_support::arma(n, &[0.999_99], &[], 1.0, 5);
    identification_support::demean(&mut x);
    let opts = SelectionOptions {
        candidates: vec![CandidateSpec { p: 1, q: 0 }, CandidateSpec { p: 2, q: 0 }],
        ..SelectionOptions::default()
    };
    let id = identify(&x, 1e5, &opts, &mut |_, _| Ok(())).unwrap();
    let mut resid = Vec::new();
    for c in &id.candidates {
        check_q_against_stored_residuals(&x, c, &opts, &mut resid);
    }
}

/// Holds a scored candidate's Ljung-Box statistics to `ljung_box` on its stored residuals
/// (Q to 1e-9 relative; lags and degrees of freedom exactly). The residuals are left in
/// `resid` and the stored-residual log-likelihood is returned.
fn check_q_against_stored_residuals(
    x: &[f64],
    c: &CandidateResult,
    opts: &SelectionOptions,
    resid: &mut Vec<f64>,
) -> f64 {
    assert!(c.error.is_none(), "{}: {:?}", c.name, c.error);
    let model = ArmaModel {
        phi: c.phi.clone(),
        theta: c.theta.clone(),
        sigma2: c.sigma2_nm2,
    };
    let llf = gaussian_loglik(x, &model, resid).unwrap();
    let lb = ljung_box(resid, &opts.ljung_box_lags, c.p + c.q);
    assert_eq!(lb.len(), c.ljung_box.len());
    for (got, want) in c.ljung_box.iter().zip(&lb) {
        assert_eq!((got.lag, got.dof), (want.lag, want.dof));
        assert!(
            (got.q - want.q).abs() <= 1e-9 * want.q,
            "{} Q({}): {} vs {}",
            c.name,
            want.lag,
            got.q,
            want.q
        );
    }
    llf
}

#[test]
fn cancellation_from_the_callback_stops_identification() {
    let n = (1 << 20) + 1;
    let mut x = identification_support::arma(n, &[0.5], &[], 1.0, 3);
    identification_support::demean(&mut x);
    let r = identify(&x, 1e5, &SelectionOptions::default(), &mut |_, _| {
        Err(driftlab::analysis::AnalysisError::Cancelled)
    });
    assert!(matches!(
        r,
        Err(driftlab::analysis::AnalysisError::Cancelled)
    ));
}
