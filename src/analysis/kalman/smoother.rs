//! The fixed-interval smoother: `C s(k|N)`, the estimate of the signal at each sample from
//! the whole record.
//!
//! Reference: Rauch, Tung & Striebel (1965), in the backward form of de Jong (1989) and
//! Durbin & Koopman (2012), sec. 4.4.4, which needs no inverse of `P(k+1|k)` (singular for
//! the ARMA forms without measurement noise):
//! ```text
//! r(N-1) = 0,   r(k-1) = C' v(k) / F(k) + L(k)' r(k),   L(k) = T (I - K(k) C)
//! C s(k|N) = predicted(k) + (P(k|k-1) C') . r(k-1)
//! ```
//! (a missing sample has `r(k-1) = T' r(k)`).
//!
//! Contract: the forward pass is the [`KalmanFilter`] with the same options, so the steady
//! state is used in both directions (with `steady_state: false` the full recursion runs in
//! both). Complexity: O(N m^2) time; memory the N outputs (which hold the innovations between
//! the passes) plus `(3 + 2m)` values per transient sample (every sample with
//! `steady_state: false`).

use nalgebra::DVector;

use super::KalmanOptions;
use super::filter::{KalmanFilter, TransientLog, degenerate};
use crate::analysis::AnalysisError;
use crate::analysis::state_space::StateSpace;

/// Smooths `y` under `ss`; see the module doc. Errors for an invalid state space or options,
/// or a degenerate one (non-positive innovation variance).
pub fn smooth(ss: &StateSpace, y: &[f64], opts: &KalmanOptions) -> Result<Vec<f64>, AnalysisError> {
    let mut kf = KalmanFilter::new(ss, opts)?;
    kf.log = Some(TransientLog::default());
    let n = y.len();
    let mut out = vec![0.0; n];
    kf.innovations(y, &mut out);
    if let Some(k) = kf.degenerate_at() {
        return Err(degenerate(ss, k));
    }
    let log = kf.log.take().unwrap_or_default();
    let (t, c) = (&kf.t, &kf.c);
    let m = c.len();
    let mut r = DVector::zeros(m);
    let mut u = DVector::zeros(m);
    let mut end = n;
    for next in (0..=log.index.len()).rev() {
        // Samples after the previous record and before `end` were filtered in the steady
        // state; the record (if any) is the sample just before them.
        let rec_k = next.checked_sub(1).map(|i| log.index[i]);
        let start = rec_k.map_or(0, |k| k + 1);
        if start < end {
            let Some((a, pc, f)) = log.steady.as_ref() else {
                return Err(AnalysisError::InvalidOption {
                    name: "smoother",
                    reason: format!("no filter record for samples {start}..{end}"),
                });
            };
            let c_over_f = c / *f;
            for k in (start..end).rev() {
                let v = out[k];
                // r <- A' r + C' v / F
                u.gemv_tr(1.0, a, &r, 0.0);
                u.axpy(v, &c_over_f, 1.0);
                std::mem::swap(&mut r, &mut u);
                out[k] = (y[k] - v) + pc.dot(&r);
            }
        }
        let Some(k) = rec_k else {
            break;
        };
        let rec = &log.records[next - 1];
        // u = T' r; then L' r = u - C' (K . u), plus C' v / F when updated.
        u.gemv_tr(1.0, t, &r, 0.0);
        if rec.v.is_nan() {
            r.copy_from(&u);
        } else {
            let ku = rec.gain.dot(&u);
            for j in 0..m {
                r[j] = u[j] - c[j] * ku + c[j] * rec.v / rec.f;
            }
        }
        out[k] = rec.predicted + rec.pc.dot(&r);
        end = k;
    }
    Ok(out)
}
