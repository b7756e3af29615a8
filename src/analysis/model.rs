//! The ARMA model type shared by estimation, selection, the state space and simulation.
//!
//! Reference: Box, Jenkins, Reinsel & Ljung, *Time Series Analysis* (5th ed., 2015), ch. 3;
//! the convention is the "+" MA form of statsmodels and of the paper's eq. 2:
//! `x(k) = sum_i phi_i x(k-i) + a(k) + sum_j theta_j a(k-j)`, `a(k) ~ N(0, sigma2)` white.
//!
//! Contract: a plain value type; it checks nothing (stationarity, invertibility and a
//! positive `sigma2` are checked where a model is used, e.g. `state_space`). Every method is
//! O(1) but [`ArmaModel::name`], which formats a short string.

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
