//! The headline of a finished job's report ([`JobSummary`]): the model the compensation ran
//! on, the variance ratio and the Allan deviation at tau = 1 s, stored in the job's row so
//! that the job list shows them without reading a report per row.
//!
//! Contract: the same names and numbers as the 2nd store migration derives from a stored
//! report (`migrations/20260301000000_job_summary.sql`): `AR(p)` or `ARMA(p,q)` for the
//! Kalman method, `drift: level + AR(p)` (or `trend`) for the drift method; the ratio is
//! variance before over after, absent when not finite. O(1).

use crate::analysis::drift::DriftKind;
use crate::analysis::pipeline::Report;
use crate::store::JobSummary;

/// The summary of a report.
pub fn summary_of(report: &Report) -> JobSummary {
    let finite = |v: f64| v.is_finite().then_some(v);
    let (model, ratio) = match (&report.drift, &report.compensation) {
        (Some(d), _) => {
            let kind = match d.fit.drift {
                DriftKind::Level => "level",
                DriftKind::Trend => "trend",
            };
            (
                format!("drift: {kind} + AR({})", d.fit.ar_order),
                finite(d.variance_before_nm2 / d.variance_after_nm2),
            )
        }
        (None, Some(c)) => (c.model.name(), finite(c.reduction_ratio)),
        (None, None) => (report.identification.selected.clone(), None),
    };
    JobSummary {
        model,
        variance_ratio: ratio,
        allan_1s_before_nm: report.allan.at_1s_before_nm,
        allan_1s_after_nm: report.allan.at_1s_after_nm,
    }
}
