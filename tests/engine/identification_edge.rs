//! Bad input and control flow of identification: short, constant or non-finite series,
//! invalid options, cancellation. Nothing may panic; errors must name the problem.

use crate::identification_support;

use driftlab::analysis::AnalysisError;
use driftlab::analysis::ar::{burg, yule_walker};
use driftlab::analysis::arma::{HannanRissanenOptions, hannan_rissanen};
use driftlab::analysis::correlation::{acf, correlogram, pacf};
use driftlab::analysis::selection::{CandidateSpec, SelectionOptions, identify};
use identification_support::arma;

fn run(
    x: &[f64],
    opts: &SelectionOptions,
) -> Result<driftlab::analysis::selection::Identification, AnalysisError> {
    identify(x, 1e5, opts, &mut |_, _| Ok(()))
}

#[test]
fn short_series_reports_unfittable_candidates() {
    // N = 40: L = floor(ln(40)^2) = 13, so ARMA(2,1) needs 13 + 1 + 3 + 1 = 18 samples (ok);
    // with L forced to 38 the ARMA candidates need L + q + p + q + 1 >= 42 samples and cannot
    // be fitted, but the AR ones can.
    let x = arma(40, &[0.5], &[], 1.0, 3);
    let id = run(&x, &SelectionOptions::default()).unwrap();
    assert_eq!(id.candidates.len(), 5);
    assert_eq!(id.correlogram.max_lag, 39);
    let mut opts = SelectionOptions::default();
    opts.hannan_rissanen.initial_ar_order = Some(38);
    let id = run(&x, &opts).unwrap();
    for c in &id.candidates {
        if c.q > 0 {
            let why = c.error.as_deref().unwrap_or_default();
            assert!(why.contains("samples"), "{}: {why}", c.name);
            assert!(c.aic.is_nan());
        } else {
            assert!(c.error.is_none(), "{}: {:?}", c.name, c.error);
        }
    }
    assert!(id.selected.starts_with("AR("));
}

#[test]
fn degenerate_series_are_errors_not_panics() {
    let opts = SelectionOptions::default();
    assert_eq!(
        run(&[2.5; 1000], &opts).unwrap_err(),
        AnalysisError::ZeroVariance
    );
    assert!(matches!(
        run(&[1.0], &opts),
        Err(AnalysisError::TooFewSamples { .. })
    ));
    assert!(matches!(
        run(&[], &opts),
        Err(AnalysisError::TooFewSamples { .. })
    ));
    let mut x = arma(500, &[0.5], &[], 1.0, 4);
    x[100] = f64::NAN;
    assert!(matches!(
        run(&x, &opts),
        Err(AnalysisError::InvalidOption { .. })
    ));
    assert!(acf(&x, 5).is_err());
    assert!(correlogram(&[], 5).is_err());
    assert!(pacf(&[]).is_empty());
    assert!(yule_walker(&[1.0, 0.5], 3).is_err());
    assert!(yule_walker(&[0.0, 0.0], 1).is_err());
    assert!(burg(&[1.0, 2.0], 2, true).is_err());
    assert!(burg(&[1.0, 2.0, 3.0], 0, true).is_err());
    let y = arma(500, &[0.5], &[0.3], 1.0, 5);
    assert!(hannan_rissanen(&y, 9, 1, &HannanRissanenOptions::default()).is_err());
    assert!(hannan_rissanen(&y, 1, 5, &HannanRissanenOptions::default()).is_err());
    // N = 8: L = max(floor(ln(8)^2), 2 max(p, q)) = 4 needs 4 + 1 + 2 + 1 + 1 = 9 samples.
    assert!(matches!(
        hannan_rissanen(&y[..8], 2, 1, &HannanRissanenOptions::default()),
        Err(AnalysisError::TooFewSamples { .. })
    ));
}

#[test]
fn invalid_options_are_rejected() {
    let x = arma(2000, &[0.5], &[], 1.0, 6);
    let mut opts = SelectionOptions {
        candidates: Vec::new(),
        ..Default::default()
    };
    assert!(matches!(
        run(&x, &opts),
        Err(AnalysisError::InvalidOption {
            name: "candidates",
            ..
        })
    ));
    opts.candidates = vec![CandidateSpec { p: 9, q: 0 }];
    assert!(run(&x, &opts).is_err());
    opts.candidates = vec![CandidateSpec { p: 1, q: 0 }];
    opts.parsimony_threshold = Some(-1.0);
    assert!(run(&x, &opts).is_err());
    opts.parsimony_threshold = None;
    assert!(identify(&x, 0.0, &opts, &mut |_, _| Ok(())).is_err());
    assert!(identify(&x, f64::NAN, &opts, &mut |_, _| Ok(())).is_err());
}

#[test]
fn callback_error_cancels() {
    let x = arma(5000, &[0.7], &[0.2], 1.0, 8);
    let mut seen = 0;
    let r = identify(&x, 1e5, &SelectionOptions::default(), &mut |done, _| {
        seen = done;
        if done == 2 {
            Err(AnalysisError::Cancelled)
        } else {
            Ok(())
        }
    });
    assert_eq!(r.unwrap_err(), AnalysisError::Cancelled);
    assert_eq!(seen, 2);
}

#[test]
fn parsimony_prefers_the_smaller_model_within_the_threshold() {
    // A true AR(1): AR(2) and AR(3) gain little, so within 10 AIC units AR(1) is chosen.
    let x = arma(20_000, &[0.6], &[], 1.0, 9);
    let opts = SelectionOptions {
        parsimony_threshold: Some(10.0),
        ..Default::default()
    };
    let id = run(&x, &opts).unwrap();
    let best = id
        .candidates
        .iter()
        .filter(|c| c.error.is_none())
        .map(|c| c.aic)
        .fold(f64::INFINITY, f64::min);
    let chosen = id.selected_result().unwrap();
    assert!(chosen.aic <= best + 10.0);
    assert_eq!(id.selected, "AR(1)", "{}", id.reason);
    assert!(id.selected_model().unwrap().phi[0] > 0.55);
}
