//! Maximum-likelihood fit of the structural drift model, its standard errors and the
//! likelihood-ratio test against the drift-free model.
//!
//! References: the likelihood of [`super::filter`] (Durbin & Koopman 2012, sec. 7.2); the
//! Nelder-Mead simplex (Nelder & Mead 1965) of the `argmin` crate on the unconstrained
//! parametrisation of [`super::model`]; standard errors from the inverse of the numerical
//! Hessian of the log-likelihood (central differences in the unconstrained parameters, mapped
//! to the natural ones by the delta method, which at a maximum equals statsmodels'
//! `cov_type='approx'`, the Hessian in the natural parameters); the boundary
//! likelihood-ratio test of Self & Liang (1987, JASA 82, 605): with the drift variances at
//! zero under the null, the statistic `2 (lnL - lnL0)` follows the mixture `1/2 chi2_0 +
//! 1/2 chi2_1` (one variance, the level model) or `1/4 chi2_0 + 1/2 chi2_1 + 1/4 chi2_2`
//! (two, the trend model).
//!
//! Start: the bead's AR part from the given ARMA model (the identification step) or from
//! Yule-Walker on the series; the detector noise at a tenth of the AR innovation variance;
//! the drift variance from the Allan curve's long-tau slope (a random walk of increment
//! variance `s` per sample has Allan variance `s m / 3` at averaging factor m, the bead a
//! `1/m` term: the two are separated from the overlapping Allan variance at m = N/16 and
//! N/8).
//!
//! Contract: the series is demeaned by the caller or not (the level absorbs the mean); at
//! least [`min_samples`] finite samples. A fit that does not converge is an error carrying
//! the optimiser's reason. Complexity: one filter pass (O(N m^2) once the gain has
//! converged) per likelihood evaluation; a few hundred evaluations for the simplex, `1 + 2k
//! + 2k(k-1)` for the Hessian (k parameters), as many again for the drift-free model.

use argmin::core::{CostFunction, Executor, State, TerminationReason, TerminationStatus};
use argmin::solver::neldermead::NelderMead;
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};
use statrs::distribution::{ChiSquared, ContinuousCDF};

use super::filter::{Initialisation, loglik};
use super::model::{DriftKind, Params, Spec, StructuralStateSpace};
use crate::analysis::{AnalysisError, ArmaModel, ar, correlation};

/// Options of [`fit`].
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    pub drift: DriftKind,
    /// AR order of the bead.
    pub ar_order: usize,
    pub initialisation: Initialisation,
    /// The ARMA model whose AR part and innovation variance start the bead component.
    pub start_model: Option<ArmaModel>,
    /// Iteration limit of the simplex.
    pub max_iterations: u64,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            drift: DriftKind::Level,
            ar_order: 1,
            initialisation: Initialisation::ExactDiffuse,
            start_model: None,
            max_iterations: 4000,
        }
    }
}

/// The drift-free model's fit and the likelihood-ratio test against it.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct DriftFreeTest {
    /// The drift-free model's parameters (drift variances 0).
    pub params: Params,
    pub loglik: f64,
    /// `2 (lnL - lnL0)`, at least 0.
    pub statistic: f64,
    /// The p-value under the boundary mixture (see the module doc).
    pub p_value: f64,
}

/// The result of [`fit`].
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Fit {
    pub drift: DriftKind,
    pub ar_order: usize,
    pub initialisation: Initialisation,
    /// Parameter names in statsmodels' order.
    pub param_names: Vec<String>,
    pub params: Params,
    /// Standard errors in the order of `param_names`; None when the Hessian is not negative
    /// definite (e.g. a variance at its bound).
    pub standard_errors: Option<Vec<f64>>,
    /// The maximised log-likelihood.
    pub loglik: f64,
    pub start: Params,
    /// Simplex iterations and likelihood evaluations of the fit.
    pub iterations: u64,
    pub evaluations: u64,
    /// The optimiser's termination reason.
    pub termination: String,
    pub drift_free: DriftFreeTest,
}

/// Fewest samples for a fit of `spec`: ten per parameter and at least 64.
pub fn min_samples(spec: &Spec) -> usize {
    (10 * spec.n_params()).max(64)
}

/// The log-likelihood as a cost for argmin: `-lnL / N` in the free unconstrained parameters.
struct Objective<'a> {
    y: &'a [f64],
    spec: Spec,
    init: Initialisation,
    /// Parameters held at zero (the drift variances of the drift-free model).
    fixed_zero: Vec<bool>,
    evaluations: std::cell::Cell<u64>,
}

impl Objective<'_> {
    fn params(&self, u: &[f64]) -> Params {
        let mut full = Vec::with_capacity(self.fixed_zero.len());
        let mut it = u.iter();
        for &z in &self.fixed_zero {
            full.push(if z {
                f64::NEG_INFINITY
            } else {
                *it.next().unwrap_or(&0.0)
            });
        }
        Params::from_unconstrained(&self.spec, &full)
    }

    fn loglik(&self, u: &[f64]) -> f64 {
        self.evaluations.set(self.evaluations.get() + 1);
        let params = self.params(u);
        StructuralStateSpace::new(&self.spec, &params)
            .and_then(|ss| loglik(&ss, self.y, self.init))
            .map(|s| s.loglik)
            .unwrap_or(f64::NEG_INFINITY)
    }
}

impl CostFunction for &Objective<'_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, u: &Self::Param) -> Result<f64, argmin::core::Error> {
        let ll = self.loglik(u);
        Ok(if ll.is_finite() {
            -ll / self.y.len() as f64
        } else {
            f64::MAX
        })
    }
}

/// Fits the model; see the module doc.
pub fn fit(y: &[f64], options: &FitOptions) -> Result<Fit, AnalysisError> {
    let spec = Spec {
        drift: options.drift,
        ar_order: options.ar_order,
    };
    spec.check()?;
    let needed = min_samples(&spec);
    if y.len() < needed {
        return Err(AnalysisError::TooFewSamples {
            step: "drift model fit",
            needed,
            got: y.len(),
        });
    }
    if let Some(k) = y.iter().position(|v| !v.is_finite()) {
        return Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: format!("sample {k} is not finite"),
        });
    }
    let start = start_params(y, &spec, options.start_model.as_ref())?;
    let n_var = spec.n_params() - spec.ar_order;

    let full = Objective {
        y,
        spec,
        init: options.initialisation,
        fixed_zero: vec![false; spec.n_params()],
        evaluations: 0.into(),
    };
    let (u, iterations) = minimise(&full, start.to_unconstrained(&spec), options.max_iterations)?;
    let (u, se) = polish_and_errors(&full, u, n_var);
    let ll = full.loglik(&u);
    let params = full.params(&u);

    // The drift-free model: the drift variances held at zero, the rest refitted.
    let mut fixed_zero = vec![false; spec.n_params()];
    for z in fixed_zero.iter_mut().skip(1).take(spec.drift.states()) {
        *z = true;
    }
    let restricted = Objective {
        y,
        spec,
        init: options.initialisation,
        fixed_zero: fixed_zero.clone(),
        evaluations: 0.into(),
    };
    let u0: Vec<f64> = u
        .iter()
        .zip(&fixed_zero)
        .filter(|(_, z)| !**z)
        .map(|(v, _)| *v)
        .collect();
    let (u_r, _) = minimise(&restricted, u0, options.max_iterations)?;
    let ll0 = restricted.loglik(&u_r);
    let statistic = (2.0 * (ll - ll0)).max(0.0);
    let drift_free = DriftFreeTest {
        params: restricted.params(&u_r),
        loglik: ll0,
        statistic,
        p_value: boundary_p_value(statistic, spec.drift.states()),
    };
    Ok(Fit {
        drift: spec.drift,
        ar_order: spec.ar_order,
        initialisation: options.initialisation,
        param_names: spec.names(),
        params,
        standard_errors: se,
        loglik: ll,
        start,
        iterations,
        evaluations: full.evaluations.get() + restricted.evaluations.get(),
        termination: "converged: the simplex's cost spread fell below the tolerance".into(),
        drift_free,
    })
}

/// The simplex from `u0`; an error with the optimiser's reason unless it converged.
fn minimise(
    obj: &Objective,
    u0: Vec<f64>,
    max_iters: u64,
) -> Result<(Vec<f64>, u64), AnalysisError> {
    let n_free_var = obj.fixed_zero.iter().filter(|z| !**z).count() - obj.spec.ar_order;
    let mut simplex = vec![u0.clone()];
    for i in 0..u0.len() {
        let mut v = u0.clone();
        v[i] += if i < n_free_var {
            0.5
        } else {
            0.1 * (1.0 + u0[i].abs())
        };
        simplex.push(v);
    }
    let failed = |reason: String| AnalysisError::UnusableModel {
        model: "structural drift model".into(),
        reason: format!("the fit did not converge: {reason}"),
    };
    let solver = NelderMead::new(simplex)
        .with_sd_tolerance(1e-13)
        .map_err(|e| failed(e.to_string()))?;
    let result = Executor::new(obj, solver)
        .configure(|s| s.max_iters(max_iters))
        .run()
        .map_err(|e| failed(e.to_string()))?;
    let state = result.state();
    match state.get_termination_status() {
        TerminationStatus::Terminated(TerminationReason::SolverConverged) => {}
        TerminationStatus::Terminated(reason) => return Err(failed(reason.text().to_string())),
        TerminationStatus::NotTerminated => return Err(failed("not terminated".into())),
    }
    let best = state
        .get_best_param()
        .cloned()
        .ok_or_else(|| failed("no parameter".into()))?;
    if !state.get_best_cost().is_finite() || state.get_best_cost() == f64::MAX {
        return Err(failed("the likelihood is not finite at the optimum".into()));
    }
    Ok((best, state.get_iter()))
}

/// Step of the numerical derivatives in the unconstrained parameters.
const STEP: f64 = 1e-3;

/// Newton steps from the simplex's optimum on the numerical gradient and Hessian (accepted
/// while they raise the likelihood), then the standard errors in the natural parameters.
fn polish_and_errors(
    obj: &Objective,
    mut u: Vec<f64>,
    n_var: usize,
) -> (Vec<f64>, Option<Vec<f64>>) {
    let mut best = obj.loglik(&u);
    let mut hessian;
    let mut rounds = 0;
    loop {
        let (g, h) = gradient_hessian(obj, &u, best);
        hessian = h;
        rounds += 1;
        if rounds > 3 {
            break;
        }
        let Some(step) = (-&hessian).cholesky().map(|c| c.solve(&g)) else {
            break;
        };
        let cand: Vec<f64> = u.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
        let ll = obj.loglik(&cand);
        if ll > best {
            let gain = ll - best;
            u = cand;
            best = ll;
            if gain < 1e-9 * best.abs() {
                let (_, h) = gradient_hessian(obj, &u, best);
                hessian = h;
                break;
            }
        } else {
            break;
        }
    }
    let Some(cov_u) = (-&hessian).cholesky().map(|c| c.inverse()) else {
        return (u, None);
    };
    // Delta method: J = d(natural) / d(unconstrained), numerically for the AR block.
    let k = u.len();
    let natural = |u: &[f64]| obj.params(u).to_vec();
    let mut jac = DMatrix::zeros(k, k);
    let base = natural(&u);
    for j in 0..k {
        if j < n_var {
            jac[(j, j)] = base[j];
        } else {
            let mut up = u.clone();
            let mut dn = u.clone();
            up[j] += 1e-6;
            dn[j] -= 1e-6;
            let (a, b) = (natural(&up), natural(&dn));
            for i in n_var..k {
                jac[(i, j)] = (a[i] - b[i]) / 2e-6;
            }
        }
    }
    let cov = &jac * cov_u * jac.transpose();
    let se = (0..k).map(|i| cov[(i, i)].max(0.0).sqrt()).collect();
    (u, Some(se))
}

/// Central-difference gradient and Hessian of the log-likelihood at `u` (`f0 = lnL(u)`).
fn gradient_hessian(obj: &Objective, u: &[f64], f0: f64) -> (nalgebra::DVector<f64>, DMatrix<f64>) {
    let k = u.len();
    let h = STEP;
    let at = |shifts: &[(usize, f64)]| {
        let mut v = u.to_vec();
        for &(i, s) in shifts {
            v[i] += s;
        }
        obj.loglik(&v)
    };
    let mut g = nalgebra::DVector::zeros(k);
    let mut hess = DMatrix::zeros(k, k);
    for i in 0..k {
        let (fp, fm) = (at(&[(i, h)]), at(&[(i, -h)]));
        g[i] = (fp - fm) / (2.0 * h);
        hess[(i, i)] = (fp - 2.0 * f0 + fm) / (h * h);
        for j in 0..i {
            let v = (at(&[(i, h), (j, h)]) - at(&[(i, h), (j, -h)]) - at(&[(i, -h), (j, h)])
                + at(&[(i, -h), (j, -h)]))
                / (4.0 * h * h);
            hess[(i, j)] = v;
            hess[(j, i)] = v;
        }
    }
    (g, hess)
}

/// p-value of the boundary likelihood-ratio statistic with `k` variances at zero.
fn boundary_p_value(statistic: f64, k: usize) -> f64 {
    let tail = |df: f64| {
        ChiSquared::new(df)
            .map(|c| c.sf(statistic))
            .unwrap_or(f64::NAN)
    };
    let zero = if statistic > 0.0 { 0.0 } else { 1.0 };
    match k {
        1 => 0.5 * zero + 0.5 * tail(1.0),
        _ => 0.25 * zero + 0.5 * tail(1.0) + 0.25 * tail(2.0),
    }
}

/// Start values; see the module doc.
fn start_params(
    y: &[f64],
    spec: &Spec,
    model: Option<&ArmaModel>,
) -> Result<Params, AnalysisError> {
    let p = spec.ar_order;
    let (mut phi, sigma2) = match model {
        Some(m) if !m.phi.is_empty() && m.sigma2 > 0.0 => (m.phi.clone(), m.sigma2),
        _ => {
            let acov = correlation::autocovariance(y, p, true);
            let fit = ar::yule_walker(&acov, p)?;
            (fit.phi, fit.sigma2)
        }
    };
    phi.resize(p, 0.0);
    if !crate::analysis::state_space::is_stationary(&phi) {
        phi = vec![0.0; p];
        phi[0] = 0.9;
    }
    let n = y.len();
    let level = allan_slope_drift(y, n / 16, n / 8).unwrap_or(0.0);
    let sigma2_level = if level > 0.0 { level } else { 1e-6 * sigma2 };
    Ok(Params {
        sigma2_irregular: 0.1 * sigma2,
        sigma2_level,
        sigma2_trend: (spec.drift == DriftKind::Trend).then_some(1e-6 * sigma2_level),
        sigma2_ar: sigma2,
        ar: phi,
    })
}

/// The random walk's increment variance from the overlapping Allan variances at averaging
/// factors `m1 < m2`: `A(m) = a / m + (s / 3) m` solved for s.
fn allan_slope_drift(y: &[f64], m1: usize, m2: usize) -> Option<f64> {
    if m1 == 0 || m2 <= m1 || 2 * m2 >= y.len() {
        return None;
    }
    let (a1, a2) = (allan_variance(y, m1), allan_variance(y, m2));
    let (m1, m2) = (m1 as f64, m2 as f64);
    Some(3.0 * (a2 * m2 - a1 * m1) / (m2 * m2 - m1 * m1))
}

/// The overlapping Allan variance of `y` at averaging factor m, by two sliding window sums.
fn allan_variance(y: &[f64], m: usize) -> f64 {
    let mut first: f64 = y[..m].iter().sum();
    let mut second: f64 = y[m..2 * m].iter().sum();
    let terms = y.len() - 2 * m + 1;
    let mut sum = 0.0;
    for k in 0..terms {
        let d = (second - first) / m as f64;
        sum += d * d;
        if k + 1 < terms {
            first += y[k + m] - y[k];
            second += y[k + 2 * m] - y[k + m];
        }
    }
    sum / (2.0 * terms as f64)
}
