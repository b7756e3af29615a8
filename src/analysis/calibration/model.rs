//! The power-spectrum model of a trapped bead seen through a photodiode: a Lorentzian,
//! plain or aliased, times the diode's filter, with its partial derivatives.
//!
//! References:
//! - K. Berg-Sorensen, H. Flyvbjerg, Rev. Sci. Instrum. 75, 594 (2004): the one-sided
//!   Lorentzian `P(f) = D / (pi^2 (fc^2 + f^2))` (eq. 10, in the one-sided convention whose
//!   integral over `(0, inf)` is the variance `D / (2 pi fc)`), and the spectrum of the
//!   point-sampled position (eq. 29, aliasing summed in closed form): with `dt = 1/fs`,
//!   `c = exp(-2 pi fc dt)`,
//!   `P(f) = (D dt / (pi fc)) (1 - c^2) / (1 + c^2 - 2 c cos(2 pi f dt))`,
//!   which is the exact spectrum of the exactly discretised Ornstein-Uhlenbeck process and
//!   tends to the plain Lorentzian as `fs -> inf`.
//! - K. Berg-Sorensen, L. Oddershede, E.-L. Florin, H. Flyvbjerg, J. Appl. Phys. 93, 3167
//!   (2003): the photodiode's filter `g(f) = alpha^2 + (1 - alpha^2) / (1 + (f/f_diode)^2)`,
//!   `alpha` the fraction of the signal the diode passes instantly.
//!
//! The filter multiplies the (aliased) Lorentzian, as in the model of the issue and of
//! pylake; the diode filter's own aliasing is neglected. Parameters are `[fc, D]` followed by
//! `[f_diode, alpha]` when the filter is fitted; a fixed filter is a constant factor.
//! O(1) per frequency.

use serde::{Deserialize, Serialize};

/// The diode filter's role in a fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Diode {
    /// `f_diode` and `alpha` are fitted with `fc` and `D`.
    Fitted,
    /// `f_diode` and `alpha` are known (e.g. from a previous calibration).
    Fixed,
    /// No filter: `g = 1`.
    None,
}

/// The model a spectrum is fitted with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpectrumModel {
    /// Sampling rate, Hz (used by the aliased Lorentzian).
    pub rate_hz: f64,
    /// Whether the Lorentzian is aliased (sampled) or plain (continuous).
    pub aliasing: bool,
    /// The filter's role.
    pub diode: Diode,
    /// `(f_diode, alpha)` of a fixed filter.
    pub fixed_diode: (f64, f64),
}

impl SpectrumModel {
    /// Number of fitted parameters: 4 with a fitted filter, else 2.
    pub fn parameters(&self) -> usize {
        if self.diode == Diode::Fitted { 4 } else { 2 }
    }

    /// `(L, dL/dfc, dL/dD)` of the (aliased) Lorentzian at `f`.
    fn lorentzian(&self, f: f64, fc: f64, d: f64) -> (f64, f64, f64) {
        if !self.aliasing {
            let den = fc * fc + f * f;
            let l = d / (std::f64::consts::PI.powi(2) * den);
            return (l, -2.0 * fc * l / den, l / d);
        }
        let tau = std::f64::consts::TAU;
        let dt = 1.0 / self.rate_hz;
        let c = (-tau * fc * dt).exp();
        let dc = -tau * dt * c;
        let cos = (tau * f * dt).cos();
        let one_minus_c2 = -(-2.0 * tau * fc * dt).exp_m1();
        let den = 1.0 + c * c - 2.0 * c * cos;
        let l = d * dt / (std::f64::consts::PI * fc) * one_minus_c2 / den;
        // d ln L / d fc, from ln L = ln(1 - c^2) - ln fc - ln den + const.
        let dlog = -2.0 * c * dc / one_minus_c2 - 1.0 / fc - (2.0 * c - 2.0 * cos) * dc / den;
        (l, l * dlog, l / d)
    }

    /// The model at `f` and its gradient with respect to the parameters (module doc order);
    /// `grad` must have [`parameters`](Self::parameters) entries.
    pub fn eval(&self, f: f64, params: &[f64], grad: &mut [f64]) -> f64 {
        let (l, dl_fc, dl_d) = self.lorentzian(f, params[0], params[1]);
        let (fd, alpha) = match self.diode {
            Diode::Fitted => (params[2], params[3]),
            Diode::Fixed => self.fixed_diode,
            Diode::None => {
                grad[0] = dl_fc;
                grad[1] = dl_d;
                return l;
            }
        };
        let (g, dg_fd, dg_alpha) = diode_filter(f, fd, alpha);
        grad[0] = dl_fc * g;
        grad[1] = dl_d * g;
        if self.diode == Diode::Fitted {
            grad[2] = l * dg_fd;
            grad[3] = l * dg_alpha;
        }
        l * g
    }

    /// The model at `f` (no gradient).
    pub fn value(&self, f: f64, params: &[f64]) -> f64 {
        let mut grad = [0.0; 4];
        self.eval(f, params, &mut grad[..self.parameters()])
    }
}

/// `(g, dg/df_diode, dg/dalpha)` of the diode filter at `f`.
pub fn diode_filter(f: f64, f_diode: f64, alpha: f64) -> (f64, f64, f64) {
    let x2 = (f / f_diode).powi(2);
    let low = 1.0 / (1.0 + x2);
    let a2 = alpha * alpha;
    let g = a2 + (1.0 - a2) * low;
    let dg_fd = (1.0 - a2) * 2.0 * x2 / f_diode * low * low;
    let dg_alpha = 2.0 * alpha * (1.0 - low);
    (g, dg_fd, dg_alpha)
}
