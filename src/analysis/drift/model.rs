//! The structural drift model `y(t) = b(t) + d(t) + e(t)` as a linear Gaussian state space on
//! nalgebra, its parameters in statsmodels' `UnobservedComponents` order, and the
//! unconstrained parametrisation the optimiser works in.
//!
//! Reference: Harvey, *Forecasting, Structural Time Series Models and the Kalman Filter*
//! (1989), sec. 2.3 (local level, local linear trend) and sec. 3.4 (AR components); Durbin &
//! Koopman, *Time Series Analysis by State Space Methods* (2nd ed. 2012), sec. 3.2 and 5.1.
//!
//! State `alpha = [level, (slope), x(t), x(t-1), .., x(t-p+1)]`:
//! ```text
//! level(t+1) = level(t) + slope(t) + eta(t)    eta  ~ N(0, sigma2_level)
//! slope(t+1) = slope(t) + zeta(t)              zeta ~ N(0, sigma2_trend)   (trend model)
//! x(t+1)     = sum_i phi_i x(t+1-i) + w(t)     w    ~ N(0, sigma2_ar)      (the bead, AR(p))
//! y(t)       = level(t) + x(t) + e(t)          e    ~ N(0, sigma2_irregular)
//! ```
//! The prior: the drift states (level, slope) diffuse, the AR block at its stationary
//! covariance (the discrete Lyapunov equation), every mean 0: `P1 = kappa P_inf + P_star` with
//! `P_inf` the indicator of the drift states. This is the layout and the initialisation of
//! statsmodels' `UnobservedComponents(level='llevel' | 'lltrend', autoregressive=p,
//! irregular=True)`.
//!
//! Parametrisation for the optimiser: every variance as its natural logarithm, the AR
//! coefficients through their partial autocorrelations `r_i = u_i / sqrt(1 + u_i^2)`
//! (Monahan 1984; Durbin-Levinson from the `r_i` to `phi`), so every unconstrained vector is a
//! stationary model with positive variances.
//!
//! Complexity: building the state space is O(m^6) for the Lyapunov solve, m = p + 1 or p + 2.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::analysis::AnalysisError;
use crate::analysis::state_space::{is_stationary, solve_lyapunov};

/// Highest AR order of the bead component.
pub const MAX_AR_ORDER: usize = 4;

/// The drift component.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum DriftKind {
    /// A random walk (statsmodels' `llevel`).
    #[default]
    Level,
    /// A random walk whose slope is itself a random walk (statsmodels' `lltrend`).
    Trend,
}

impl DriftKind {
    /// Number of drift states (the diffuse ones).
    pub fn states(self) -> usize {
        match self {
            DriftKind::Level => 1,
            DriftKind::Trend => 2,
        }
    }
}

/// The model's shape: drift kind and the bead's AR order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Spec {
    pub drift: DriftKind,
    /// AR order p of the bead, 1..=[`MAX_AR_ORDER`].
    pub ar_order: usize,
}

impl Spec {
    /// Number of parameters: the variances (irregular, level, (trend), ar) and p coefficients.
    pub fn n_params(&self) -> usize {
        2 + self.drift.states() + self.ar_order
    }

    /// State dimension.
    pub fn dim(&self) -> usize {
        self.drift.states() + self.ar_order
    }

    /// Parameter names in statsmodels' order.
    pub fn names(&self) -> Vec<String> {
        let mut names = vec!["sigma2.irregular".to_string(), "sigma2.level".to_string()];
        if self.drift == DriftKind::Trend {
            names.push("sigma2.trend".into());
        }
        names.push("sigma2.ar".into());
        names.extend((1..=self.ar_order).map(|i| format!("ar.L{i}")));
        names
    }

    pub(crate) fn check(&self) -> Result<(), AnalysisError> {
        if (1..=MAX_AR_ORDER).contains(&self.ar_order) {
            Ok(())
        } else {
            Err(AnalysisError::InvalidOption {
                name: "compensation.drift_ar_order",
                reason: format!("must be in 1..={MAX_AR_ORDER}, got {}", self.ar_order),
            })
        }
    }
}

/// Parameters of the model, variances per sample in nm^2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Params {
    /// White detector noise variance (statsmodels' `sigma2.irregular`).
    pub sigma2_irregular: f64,
    /// Variance of the level's increment per sample (`sigma2.level`).
    pub sigma2_level: f64,
    /// Variance of the slope's increment per sample (`sigma2.trend`; trend model only).
    pub sigma2_trend: Option<f64>,
    /// Innovation variance of the bead's AR part (`sigma2.ar`).
    pub sigma2_ar: f64,
    /// AR coefficients of the bead (`ar.L1`, ..).
    pub ar: Vec<f64>,
}

impl Params {
    /// The parameters in statsmodels' order (see [`Spec::names`]).
    pub fn to_vec(&self) -> Vec<f64> {
        let mut v = vec![self.sigma2_irregular, self.sigma2_level];
        v.extend(self.sigma2_trend);
        v.push(self.sigma2_ar);
        v.extend(&self.ar);
        v
    }

    /// The inverse of [`Params::to_vec`] for `spec`.
    pub fn from_vec(spec: &Spec, v: &[f64]) -> Params {
        let trend = spec.drift == DriftKind::Trend;
        let k = if trend { 3 } else { 2 };
        Params {
            sigma2_irregular: v[0],
            sigma2_level: v[1],
            sigma2_trend: trend.then(|| v[2]),
            sigma2_ar: v[k],
            ar: v[k + 1..k + 1 + spec.ar_order].to_vec(),
        }
    }

    /// The unconstrained vector of these parameters (log variances, transformed partial
    /// autocorrelations). Variances must be > 0 and the AR part stationary.
    pub fn to_unconstrained(&self, spec: &Spec) -> Vec<f64> {
        let v = self.to_vec();
        let nv = v.len() - spec.ar_order;
        let mut u: Vec<f64> = v[..nv].iter().map(|s| s.ln()).collect();
        u.extend(
            partial_autocorrelations(&self.ar)
                .into_iter()
                .map(|r| r / (1.0 - r * r).sqrt()),
        );
        u
    }

    /// The parameters of an unconstrained vector.
    pub fn from_unconstrained(spec: &Spec, u: &[f64]) -> Params {
        let nv = u.len() - spec.ar_order;
        let mut v: Vec<f64> = u[..nv].iter().map(|s| s.exp()).collect();
        let r: Vec<f64> = u[nv..].iter().map(|x| x / (1.0 + x * x).sqrt()).collect();
        v.extend(ar_from_partial(&r));
        Params::from_vec(spec, &v)
    }

    /// Checks that the parameters are finite, variances >= 0 (the AR one > 0), the AR part
    /// stationary and of the spec's order.
    pub fn check(&self, spec: &Spec) -> Result<(), AnalysisError> {
        let bad = |reason: String| AnalysisError::UnusableModel {
            model: "structural drift model".into(),
            reason,
        };
        if self.ar.len() != spec.ar_order
            || self.sigma2_trend.is_some() != (spec.drift == DriftKind::Trend)
        {
            return Err(bad("parameters do not match the model's shape".into()));
        }
        let v = self.to_vec();
        if v.iter().any(|x| !x.is_finite()) {
            return Err(bad("non-finite parameter".into()));
        }
        if v[..v.len() - spec.ar_order].iter().any(|&s| s < 0.0) || self.sigma2_ar <= 0.0 {
            return Err(bad("variances must be >= 0 and sigma2.ar > 0".into()));
        }
        if !is_stationary(&self.ar) {
            return Err(bad("the bead's AR part is not stationary".into()));
        }
        Ok(())
    }
}

/// Partial autocorrelations of a stationary AR polynomial (the step-down recursion).
fn partial_autocorrelations(phi: &[f64]) -> Vec<f64> {
    let mut a = phi.to_vec();
    let mut r = vec![0.0; phi.len()];
    while let Some(&k) = a.last() {
        let j = a.len();
        r[j - 1] = k;
        let d = 1.0 - k * k;
        a = (0..j - 1).map(|i| (a[i] + k * a[j - 2 - i]) / d).collect();
    }
    r
}

/// AR coefficients from partial autocorrelations (Durbin-Levinson step-up).
fn ar_from_partial(r: &[f64]) -> Vec<f64> {
    let mut phi: Vec<f64> = Vec::with_capacity(r.len());
    for &k in r {
        let prev = phi.clone();
        let j = prev.len();
        phi = (0..j).map(|i| prev[i] - k * prev[j - 1 - i]).collect();
        phi.push(k);
    }
    phi
}

/// The model as matrices: `alpha(t+1) = T alpha(t) + eta`, `Cov eta = Q`;
/// `y(t) = Z alpha(t) + e`, `Var e = H`; prior mean 0, covariance `kappa P_inf + P_star`.
#[derive(Debug, Clone)]
pub struct StructuralStateSpace {
    pub spec: Spec,
    pub transition: DMatrix<f64>,
    pub observation: DVector<f64>,
    pub state_noise_covariance: DMatrix<f64>,
    pub measurement_variance: f64,
    /// Indicator of the diffuse (drift) states.
    pub p_inf: DMatrix<f64>,
    /// The proper part of the prior covariance (the AR block's stationary covariance).
    pub p_star: DMatrix<f64>,
}

impl StructuralStateSpace {
    /// The state space of `params` (checked first).
    pub fn new(spec: &Spec, params: &Params) -> Result<Self, AnalysisError> {
        spec.check()?;
        params.check(spec)?;
        let d = spec.drift.states();
        let p = spec.ar_order;
        let m = d + p;
        let mut t = DMatrix::zeros(m, m);
        t[(0, 0)] = 1.0;
        if d == 2 {
            t[(0, 1)] = 1.0;
            t[(1, 1)] = 1.0;
        }
        for (j, &phi) in params.ar.iter().enumerate() {
            t[(d, d + j)] = phi;
        }
        for i in 1..p {
            t[(d + i, d + i - 1)] = 1.0;
        }
        let mut z = DVector::zeros(m);
        z[0] = 1.0;
        z[d] = 1.0;
        let mut q = DMatrix::zeros(m, m);
        q[(0, 0)] = params.sigma2_level;
        if let Some(s) = params.sigma2_trend {
            q[(1, 1)] = s;
        }
        q[(d, d)] = params.sigma2_ar;
        let t_ar = t.view((d, d), (p, p)).clone_owned();
        let q_ar = q.view((d, d), (p, p)).clone_owned();
        let p_ar = solve_lyapunov(&t_ar, &q_ar).map_err(|reason| AnalysisError::UnusableModel {
            model: "structural drift model".into(),
            reason,
        })?;
        let mut p_star = DMatrix::zeros(m, m);
        p_star.view_mut((d, d), (p, p)).copy_from(&p_ar);
        let p_inf = DMatrix::from_fn(m, m, |i, j| if i == j && i < d { 1.0 } else { 0.0 });
        Ok(StructuralStateSpace {
            spec: *spec,
            transition: t,
            observation: z,
            state_noise_covariance: q,
            measurement_variance: params.sigma2_irregular,
            p_inf,
            p_star,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unconstrained_round_trip_is_the_identity() {
        let spec = Spec {
            drift: DriftKind::Trend,
            ar_order: 3,
        };
        let params = Params {
            sigma2_irregular: 1.5,
            sigma2_level: 1e-4,
            sigma2_trend: Some(1e-9),
            sigma2_ar: 12.0,
            ar: vec![1.2, -0.5, 0.1],
        };
        let back = Params::from_unconstrained(&spec, &params.to_unconstrained(&spec));
        for (a, b) in back.to_vec().iter().zip(params.to_vec()) {
            assert!((a - b).abs() <= 1e-12 * b.abs(), "{a} vs {b}");
        }
    }

    #[test]
    fn every_unconstrained_vector_is_a_stationary_model() {
        let spec = Spec {
            drift: DriftKind::Level,
            ar_order: 2,
        };
        for u in [[0.0, -3.0, 1.0, 5.0, -7.0], [2.0, 0.0, -1.0, -40.0, 40.0]] {
            let p = Params::from_unconstrained(&spec, &u);
            assert!(p.check(&spec).is_ok(), "{p:?}");
        }
    }

    #[test]
    fn level_ar1_matrices_follow_the_layout() {
        let spec = Spec {
            drift: DriftKind::Level,
            ar_order: 1,
        };
        let params = Params {
            sigma2_irregular: 1.0,
            sigma2_level: 0.01,
            sigma2_trend: None,
            sigma2_ar: 3.0,
            ar: vec![0.5],
        };
        let ss = StructuralStateSpace::new(&spec, &params).unwrap();
        assert_eq!(
            ss.transition,
            DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 0.5])
        );
        assert_eq!(ss.observation.as_slice(), &[1.0, 1.0]);
        // The AR(1)'s stationary variance sigma2 / (1 - phi^2) = 4.
        assert!((ss.p_star[(1, 1)] - 4.0).abs() < 1e-12);
        assert_eq!(ss.p_inf[(0, 0)], 1.0);
    }
}
