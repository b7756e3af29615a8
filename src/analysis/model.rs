//! The ARMA model type shared by estimation, selection, the state space and simulation.
//!
//! Convention (the "+" MA form, statsmodels' and the paper's eq. 2):
//! `x(k) = sum_i phi_i x(k-i) + a(k) + sum_j theta_j a(k-j)`, `a(k) ~ N(0, sigma2)` white.

use serde::{Deserialize, Serialize};

/// A zero-mean ARMA(p, q) model in the "+" MA convention.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ArmaModel {
    /// AR coefficients phi_1..phi_p.
    pub phi: Vec<f64>,
    /// MA coefficients theta_1..theta_q, "+" form.
    pub theta: Vec<f64>,
    /// Innovation variance sigma_a^2 in nm^2.
    pub sigma2: f64,
}

impl ArmaModel {
    /// AR order p.
    pub fn p(&self) -> usize {
        self.phi.len()
    }

    /// MA order q.
    pub fn q(&self) -> usize {
        self.theta.len()
    }

    /// A short name such as `AR(2)` or `ARMA(2,1)`.
    pub fn name(&self) -> String {
        if self.q() == 0 {
            format!("AR({})", self.p())
        } else {
            format!("ARMA({},{})", self.p(), self.q())
        }
    }
}
