//! The time deviation, from the modified Allan deviation.
//!
//! Reference: W. J. Riley, NIST SP 1065 (2008), sec. 5.2.6, eq. 15:
//! `sigma_x(tau) = (tau / sqrt(3)) Mod sigma_y(tau)`. It has the modified variance's terms,
//! EDF (Greenhall's algorithm with `d = 2`, `F = 1`, `S = m`) and, scaled by the same factor,
//! its confidence interval. Unit: the modified deviation's unit times seconds (seconds of
//! time error for phase data in seconds; nm s for a position trace read as frequency data).
//! Cost: O(1) per tau.

use super::AllanPoint;

/// The time-deviation point of a modified-Allan point.
pub(crate) fn from_modified(p: &AllanPoint) -> AllanPoint {
    let factor = p.tau_s / 3.0_f64.sqrt();
    AllanPoint {
        deviation: p.deviation * factor,
        lower: p.lower * factor,
        upper: p.upper * factor,
        ..p.clone()
    }
}
