//! Trap stiffness by equipartition, `kappa = k_B T / <x^2>`, from the calibrated variance of
//! the trace, with the photodiode filter's loss of variance undone and the standard error of
//! a variance estimated from a correlated (Ornstein-Uhlenbeck) series.
//!
//! References: K. Berg-Sorensen, H. Flyvbjerg, Rev. Sci. Instrum. 75, 594 (2004)
//! (equipartition; the OU autocorrelation `exp(-2 pi fc |t|)`). The sample variance of N
//! points of a Gaussian series with autocorrelation `rho_k` has variance
//! `(2 s^4 / N) sum_k rho_k^2` (M. B. Priestley, "Spectral Analysis and Time Series" (1981),
//! eq. 5.3.21, large N); for `rho_k = c^|k|`, `c = exp(-2 pi fc / fs)`, the sum is
//! `(1 + c^2) / (1 - c^2)`. The measured variance is the integral of the filtered spectrum;
//! the position's is that of the unfiltered one; their ratio comes from the fitted model
//! (midpoint sum over `(0, fs/2)`). The sensitivity's error enters through `Rd^2`.
//!
//! O(N) for the variance, O(1) otherwise (a fixed number of model evaluations).

use serde::{Deserialize, Serialize};

use super::model::{Diode, SpectrumModel};
use crate::analysis::AnalysisError;
use crate::analysis::interrupt::{Interrupt, POLL_STRIDE};

/// Points of the midpoint sum of the filter's variance ratio.
const RATIO_POINTS: usize = 1 << 14;

/// The equipartition stiffness.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Equipartition {
    /// Variance of the position (filter loss undone), nm^2.
    pub variance_nm2: f64,
    /// `k_B T / variance`, pN/nm.
    pub kappa_pn_per_nm: f64,
    pub kappa_std_error: f64,
}

/// Ratio of the filtered to the unfiltered variance of the fitted model.
pub fn filter_variance_ratio(model: &SpectrumModel, params: &[f64]) -> f64 {
    if model.diode == Diode::None {
        return 1.0;
    }
    let plain = SpectrumModel {
        diode: Diode::None,
        ..*model
    };
    let df = model.rate_hz / 2.0 / RATIO_POINTS as f64;
    let (mut filtered, mut unfiltered) = (0.0, 0.0);
    for i in 0..RATIO_POINTS {
        let f = (i as f64 + 0.5) * df;
        filtered += model.value(f, params);
        unfiltered += plain.value(f, &params[..2]);
    }
    filtered / unfiltered
}

/// Equipartition from `samples` (in any unit), `nm_per_unit` (with relative standard error
/// `scale_rel_se`), the fitted model and `k_B T` (J); `Cancelled` once `interrupt` is raised
/// (polled every [`POLL_STRIDE`] samples).
pub fn equipartition(
    samples: &[f64],
    nm_per_unit: f64,
    scale_rel_se: f64,
    model: &SpectrumModel,
    params: &[f64],
    kt_j: f64,
    interrupt: Interrupt,
) -> Result<Equipartition, AnalysisError> {
    let n = samples.len() as f64;
    // Two passes: the mean first, so the squares do not cancel. Each is one running sum in
    // sample order, polled between strides.
    let (mut sum, mut squares) = (0.0, 0.0);
    for chunk in samples.chunks(POLL_STRIDE) {
        interrupt.check()?;
        for x in chunk {
            sum += x;
        }
    }
    let mean = sum / n;
    for chunk in samples.chunks(POLL_STRIDE) {
        interrupt.check()?;
        for x in chunk {
            squares += (x - mean) * (x - mean);
        }
    }
    let var = squares / n;
    let variance_nm2 = var * nm_per_unit * nm_per_unit / filter_variance_ratio(model, params);
    // J/nm^2 = 1e18 N/m = 1e21 pN/nm.
    let kappa = kt_j / variance_nm2 * 1e21;
    let c = (-std::f64::consts::TAU * params[0] / model.rate_hz).exp();
    let var_rel2 = 2.0 * (1.0 + c * c) / ((1.0 - c * c) * n);
    let rel = (var_rel2 + 4.0 * scale_rel_se * scale_rel_se).sqrt();
    Ok(Equipartition {
        variance_nm2,
        kappa_pn_per_nm: kappa,
        kappa_std_error: kappa * rel,
    })
}
