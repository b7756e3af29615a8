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
//! Strategy: the simplex maximises the likelihood of the first 2^18 samples (the whole record
//! when shorter); Newton steps on the numerical gradient and Hessian of the whole record's
//! likelihood then finish the fit (the prefix's optimum lies within a few of the whole
//! record's standard errors, where the likelihood is close to quadratic in the unconstrained
//! parameters). The drift-free model is fitted the same way, its Newton steps on the full
//! model's curvature in the remaining parameters and its own gradient.
//!
//! Contract: the series is demeaned by the caller or not (the level absorbs the mean); at
//! least [`min_samples`] finite samples. A fit that does not converge is an error carrying
//! the optimiser's reason. Complexity: one filter pass (O(N m^2) once the gain has
//! converged) per likelihood evaluation; a few hundred evaluations of the prefix for the
//! simplex, `2k + k(k-1)` of the whole record for each Hessian and `2k` for each gradient (k
//! parameters), plus the halvings of each step; the evaluations of one derivative or one
//! line search are filtered side by side (`filter::logliks`), so each such set costs a few
//! passes over the record.

use argmin::core::{CostFunction, Executor, State, TerminationReason, TerminationStatus};
use argmin::solver::neldermead::NelderMead;
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};
use statrs::distribution::{ChiSquared, ContinuousCDF};

use super::filter::{Initialisation, forward_finite, logliks_finite};
use super::model::{DriftKind, Params, Spec, StructuralStateSpace};
use crate::analysis::interrupt::Interrupt;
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
    /// Likelihood evaluations, shared by every objective of one fit.
    evaluations: &'a std::cell::Cell<u64>,
    /// Polled by every likelihood evaluation; once raised, evaluations return at once and
    /// the fit ends with `Cancelled`.
    interrupt: Interrupt<'a>,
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
            .and_then(|ss| forward_finite(&ss, self.y, self.init, None, self.interrupt))
            .map(|s| s.loglik)
            .unwrap_or(f64::NEG_INFINITY)
    }

    /// [`Self::loglik`] at each of `points`, filtered side by side (`filter::logliks`).
    fn logliks(&self, points: &[Vec<f64>]) -> Vec<f64> {
        self.evaluations
            .set(self.evaluations.get() + points.len() as u64);
        let models: Vec<Option<StructuralStateSpace>> = points
            .iter()
            .map(|u| StructuralStateSpace::new(&self.spec, &self.params(u)).ok())
            .collect();
        let built: Vec<StructuralStateSpace> = models.iter().flatten().cloned().collect();
        let mut values = logliks_finite(&built, self.y, self.init, self.interrupt).into_iter();
        models
            .iter()
            .map(|m| match m {
                Some(_) => values
                    .next()
                    .and_then(|r| r.ok())
                    .unwrap_or(f64::NEG_INFINITY),
                None => f64::NEG_INFINITY,
            })
            .collect()
    }
}

impl CostFunction for &Objective<'_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, u: &Self::Param) -> Result<f64, argmin::core::Error> {
        if self.interrupt.is_raised() {
            return Err(argmin::core::Error::msg(
                AnalysisError::Cancelled.to_string(),
            ));
        }
        let ll = self.loglik(u);
        Ok(if ll.is_finite() {
            -ll / self.y.len() as f64
        } else {
            f64::MAX
        })
    }
}

/// Fits the model; see the module doc. Stops with `Cancelled` when `interrupt` is raised
/// (polled by every likelihood evaluation, every `POLL_STRIDE` samples).
pub fn fit(y: &[f64], options: &FitOptions, interrupt: Interrupt) -> Result<Fit, AnalysisError> {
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

    // The simplex runs on a prefix of a long record; Newton steps on the whole record then
    // finish the fit (the prefix's optimum is within a few standard errors of the whole
    // record's, inside Newton's quadratic region).
    let prefix = &y[..y.len().min(SIMPLEX_PREFIX)];
    let evaluations = std::cell::Cell::new(0);
    let objective = |y, fixed_zero: Vec<bool>| Objective {
        y,
        spec,
        init: options.initialisation,
        fixed_zero,
        evaluations: &evaluations,
        interrupt,
    };
    let cancelled = || {
        if interrupt.is_raised() {
            Err(AnalysisError::Cancelled)
        } else {
            Ok(())
        }
    };
    let no_fixed = vec![false; spec.n_params()];
    let (u, iterations) = minimise(
        &objective(prefix, no_fixed.clone()),
        start.to_unconstrained(&spec),
        options.max_iterations,
    )?;
    let full = objective(y, no_fixed);
    let (u, hessian) = newton(&full, u, None);
    cancelled()?;
    let se = standard_errors(&full, &u, &hessian, n_var);
    let ll = full.loglik(&u);
    let params = full.params(&u);

    // The drift-free model: the drift variances held at zero, the rest refitted, with the
    // full model's curvature in the other parameters for its Newton steps.
    let mut fixed_zero = vec![false; spec.n_params()];
    for z in fixed_zero.iter_mut().skip(1).take(spec.drift.states()) {
        *z = true;
    }
    let free: Vec<usize> = (0..spec.n_params()).filter(|&i| !fixed_zero[i]).collect();
    let u0: Vec<f64> = free.iter().map(|&i| u[i]).collect();
    let (u_r, _) = minimise(
        &objective(prefix, fixed_zero.clone()),
        u0,
        options.max_iterations,
    )?;
    let restricted = objective(y, fixed_zero);
    let sub = DMatrix::from_fn(free.len(), free.len(), |a, b| hessian[(free[a], free[b])]);
    let (u_r, _) = newton(&restricted, u_r, Some(sub));
    let ll0 = restricted.loglik(&u_r);
    cancelled()?;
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
        evaluations: evaluations.get(),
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
        .with_sd_tolerance(1e-10)
        .map_err(|e| failed(e.to_string()))?;
    let result = Executor::new(obj, solver)
        .configure(|s| s.max_iters(max_iters))
        .run()
        .map_err(|e| {
            if obj.interrupt.is_raised() {
                AnalysisError::Cancelled
            } else {
                failed(e.to_string())
            }
        })?;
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

/// Records up to this length are fitted by the simplex whole; longer ones on this prefix,
/// then by Newton steps on the whole.
const SIMPLEX_PREFIX: usize = 1 << 18;

/// Newton steps on the numerical gradient and Hessian (or on the given fixed curvature
/// `hessian`, with the gradient alone), accepted while they raise the likelihood; returns the
/// point and the curvature there.
fn newton(
    obj: &Objective,
    mut u: Vec<f64>,
    hessian: Option<DMatrix<f64>>,
) -> (Vec<f64>, DMatrix<f64>) {
    let mut best = obj.loglik(&u);
    let derivatives = |u: &[f64], f0: f64| match &hessian {
        Some(h) => (gradient(obj, u), h.clone()),
        None => gradient_hessian(obj, u, f0),
    };
    let (mut g, mut h) = derivatives(&u, best);
    for _ in 0..NEWTON_ROUNDS {
        let step = ascent_step(&h, &g);
        // The largest of the halved steps that raises the likelihood (a variance running to
        // its bound makes the surface far from quadratic along it); all are filtered at once.
        let candidates: Vec<Vec<f64>> = (0..STEP_HALVINGS)
            .map(|halving| {
                let scale = 0.5_f64.powi(halving);
                u.iter()
                    .zip(step.iter())
                    .map(|(a, b)| a + scale * b)
                    .collect()
            })
            .collect();
        let values = obj.logliks(&candidates);
        let accepted = candidates
            .into_iter()
            .zip(values)
            .find(|(_, ll)| *ll > best);
        let Some((cand, ll)) = accepted else {
            break;
        };
        let gain = ll - best;
        u = cand;
        best = ll;
        (g, h) = derivatives(&u, best);
        if gain < 1e-9 * best.abs() {
            break;
        }
    }
    (u, h)
}

/// Most Newton steps after the simplex.
const NEWTON_ROUNDS: usize = 3;

/// Most halvings of one Newton step.
const STEP_HALVINGS: i32 = 6;

/// The Newton step `(-H)^-1 g`, with the eigenvalues of `-H` replaced by their magnitudes
/// and floored at 1e-8 of the largest where `-H` is not positive definite (Nocedal & Wright,
/// *Numerical Optimization*, 2nd ed. 2006, sec. 3.4), so the step always ascends.
fn ascent_step(h: &DMatrix<f64>, g: &nalgebra::DVector<f64>) -> nalgebra::DVector<f64> {
    let neg = -h;
    if let Some(c) = neg.clone().cholesky() {
        return c.solve(g);
    }
    let eig = neg.symmetric_eigen();
    let top = eig.eigenvalues.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    let floor = (1e-8 * top).max(f64::MIN_POSITIVE);
    let q = &eig.eigenvectors;
    let coords = q.transpose() * g;
    let scaled = nalgebra::DVector::from_fn(coords.len(), |i, _| {
        coords[i] / eig.eigenvalues[i].abs().max(floor)
    });
    q * scaled
}

/// Standard errors in the natural parameters from the unconstrained Hessian `hessian` at
/// `u`; None when it is not negative definite.
fn standard_errors(
    obj: &Objective,
    u: &[f64],
    hessian: &DMatrix<f64>,
    n_var: usize,
) -> Option<Vec<f64>> {
    let cov_u = (-hessian).cholesky().map(|c| c.inverse())?;
    // Delta method: J = d(natural) / d(unconstrained), numerically for the AR block.
    let k = u.len();
    let natural = |u: &[f64]| obj.params(u).to_vec();
    let mut jac = DMatrix::zeros(k, k);
    let base = natural(u);
    for j in 0..k {
        if j < n_var {
            jac[(j, j)] = base[j];
        } else {
            let (mut up, mut dn) = (u.to_vec(), u.to_vec());
            up[j] += 1e-6;
            dn[j] -= 1e-6;
            let (a, b) = (natural(&up), natural(&dn));
            for i in n_var..k {
                jac[(i, j)] = (a[i] - b[i]) / 2e-6;
            }
        }
    }
    let cov = &jac * cov_u * jac.transpose();
    Some((0..k).map(|i| cov[(i, i)].max(0.0).sqrt()).collect())
}

/// Central-difference gradient of the log-likelihood at `u`.
fn gradient(obj: &Objective, u: &[f64]) -> nalgebra::DVector<f64> {
    let k = u.len();
    let points: Vec<Vec<f64>> = (0..k)
        .flat_map(|i| [shifted(u, &[(i, STEP)]), shifted(u, &[(i, -STEP)])])
        .collect();
    let f = obj.logliks(&points);
    nalgebra::DVector::from_fn(k, |i, _| (f[2 * i] - f[2 * i + 1]) / (2.0 * STEP))
}

/// Step of the numerical derivatives in the unconstrained parameters.
const STEP: f64 = 1e-3;

/// `u` with `shifts` (index, amount) added.
fn shifted(u: &[f64], shifts: &[(usize, f64)]) -> Vec<f64> {
    let mut v = u.to_vec();
    for &(i, s) in shifts {
        v[i] += s;
    }
    v
}

/// Central-difference gradient and Hessian of the log-likelihood at `u` (`f0 = lnL(u)`):
/// the diagonal from `f(u +- h e_i)`, each off-diagonal term from the two diagonal shifts
/// `f(u +- h (e_i + e_j))` (Abramowitz & Stegun 25.3.27), so `2k + k(k-1)` evaluations, all
/// filtered side by side.
fn gradient_hessian(obj: &Objective, u: &[f64], f0: f64) -> (nalgebra::DVector<f64>, DMatrix<f64>) {
    let k = u.len();
    let h = STEP;
    let mut points = Vec::new();
    for i in 0..k {
        points.push(shifted(u, &[(i, h)]));
        points.push(shifted(u, &[(i, -h)]));
    }
    for i in 0..k {
        for j in 0..i {
            points.push(shifted(u, &[(i, h), (j, h)]));
            points.push(shifted(u, &[(i, -h), (j, -h)]));
        }
    }
    let f = obj.logliks(&points);
    let (plus, minus) = (|i: usize| f[2 * i], |i: usize| f[2 * i + 1]);
    let mut g = nalgebra::DVector::zeros(k);
    let mut hess = DMatrix::zeros(k, k);
    for i in 0..k {
        g[i] = (plus(i) - minus(i)) / (2.0 * h);
        hess[(i, i)] = (plus(i) - 2.0 * f0 + minus(i)) / (h * h);
    }
    let mut next = 2 * k;
    for i in 0..k {
        for j in 0..i {
            let (pp, mm) = (f[next], f[next + 1]);
            next += 2;
            let v = (pp - plus(i) - plus(j) + 2.0 * f0 - minus(i) - minus(j) + mm) / (2.0 * h * h);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boundary_p_value_halves_the_chi2_tail() {
        // chi2_1's upper 10 % point is 2.7055; half of it is the 5 % level of the mixture.
        assert!((boundary_p_value(2.705_543_454_095_404, 1) - 0.05).abs() < 1e-9);
        // chi2_1 and chi2_2 upper 5 % points 3.8415 and 5.9915 (mixture 1/4, 1/2, 1/4).
        let p = boundary_p_value(5.991_464_547_107_979, 2);
        let want = 0.5 * ChiSquared::new(1.0).unwrap().sf(5.991_464_547_107_979) + 0.25 * 0.05;
        assert!((p - want).abs() < 1e-12, "{p} vs {want}");
        assert_eq!(boundary_p_value(0.0, 1), 1.0);
    }

    #[test]
    fn allan_variance_of_a_ramp_is_half_the_squared_step() {
        // y_k = k: consecutive m-averages differ by exactly m.
        let y: Vec<f64> = (0..1000).map(|k| k as f64).collect();
        for m in [1, 7, 100] {
            assert!((allan_variance(&y, m) - (m * m) as f64 / 2.0).abs() < 1e-9 * (m * m) as f64);
        }
    }

    #[test]
    fn short_or_non_finite_records_are_refused() {
        let options = FitOptions::default();
        let short = vec![1.0; 20];
        assert!(matches!(
            fit(&short, &options, Interrupt::NEVER),
            Err(AnalysisError::TooFewSamples { .. })
        ));
        let mut bad: Vec<f64> = (0..200).map(|k| (k as f64).sin()).collect();
        bad[50] = f64::NAN;
        assert!(matches!(
            fit(&bad, &options, Interrupt::NEVER),
            Err(AnalysisError::InvalidOption { .. })
        ));
    }
}
