//! Weighted least-squares fit of the spectrum model to a blocked spectrum, with standard
//! errors, chi-squared per degree of freedom and the support (its p-value).
//!
//! Reference: K. Berg-Sorensen, H. Flyvbjerg, Rev. Sci. Instrum. 75, 594 (2004):
//! - sec. IV: the analytical fit of a plain Lorentzian, `1/P = (pi^2/D)(fc^2 + f^2)` is linear
//!   in `f^2`, solved by weighted linear least squares; it gives the start;
//! - sec. V, eq. 39: a blocked value is the mean of `n_b` exponential variables, Gaussian with
//!   standard deviation `P / sqrt(n_b)` for large `n_b`; the fit minimises
//!   `chi^2 = sum_k n_b (P_data,k / P_model,k - 1)^2`, i.e. the least squares of the
//!   reciprocals `1/P_model - 1/P_data` with standard deviations `1 / (P_data sqrt(n_b))`
//!   ("fitting the reciprocal", as pylake 1.8.0 also does);
//! - the support: `chi^2` follows chi-squared with `n - p` degrees of freedom, the support is
//!   its survival function at the observed value;
//! - optional bias correction of D by `n_b / (n_b + 1)` (the data-based weights bias D).
//!
//! Optimiser: Levenberg-Marquardt (Marquardt 1963, the damping scaled by the diagonal of
//! `J^T J`) on the analytic Jacobian of [`super::model`], from several starts of the diode
//! parameters (the chi-squared surface in `f_diode` is flat and has local minima when the
//! corner frequency is far below the fit range's end); the lowest minimum is kept. Steps that
//! would leave `fc, D, f_diode > 0`, `0 <= alpha <= 1` are refused (more damping). On a
//! spectrum of more than [`COARSE_BLOCKS`] blocks the starts are tried on the spectrum
//! re-blocked to about that many, and the best minimum is refined on the full spectrum.
//! Standard errors: square roots of the diagonal of `(J^T W J)^-1` at the minimum (the
//! weights taken as known, as `scipy.optimize.curve_fit(absolute_sigma=True)` does).
//!
//! Contract: at least `p + 1` blocks (one degree of freedom). Errors: too few blocks, no
//! convergence within the iteration limit, a singular curvature, a corner frequency near
//! Nyquist. Complexity: O(n p^2) per iteration for n blocks and p <= 4 parameters.

use nalgebra::{DMatrix, DVector};
use statrs::distribution::{ChiSquared, ContinuousCDF};

use super::blocked::BlockedSpectrum;
use super::model::{Diode, SpectrumModel};
use crate::analysis::AnalysisError;

/// Iteration limit of one Levenberg-Marquardt run.
pub const MAX_ITERATIONS: usize = 500;
/// The fitted corner frequency must lie below this fraction of the Nyquist frequency: above
/// it the aliased spectrum is nearly flat over the band and `fc` is not determined.
pub const MAX_FC_OVER_NYQUIST: f64 = 0.5;

/// Blocks above which the starts are searched on a coarser blocking.
pub const COARSE_BLOCKS: usize = 512;

/// The spectrum re-blocked to at most about `target` blocks (consecutive blocks merged), or
/// `None` when it is already that short.
fn coarsen(spectrum: &BlockedSpectrum, target: usize) -> Option<BlockedSpectrum> {
    let n = spectrum.power.len();
    if n <= target {
        return None;
    }
    let group = n.div_ceil(target);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let full = n / group * group;
    Some(BlockedSpectrum {
        frequency_hz: spectrum.frequency_hz[..full]
            .chunks(group)
            .map(mean)
            .collect(),
        power: spectrum.power[..full].chunks(group).map(mean).collect(),
        points_per_block: spectrum.points_per_block * group,
    })
}

/// The result of a spectrum fit.
#[derive(Debug, Clone, PartialEq)]
pub struct SpectrumFit {
    /// Fitted parameters `[fc, D, (f_diode, alpha)]`.
    pub params: Vec<f64>,
    /// Their covariance, `(J^T W J)^-1`.
    pub covariance: DMatrix<f64>,
    /// `chi^2 / (n - p)`.
    pub chi2_per_dof: f64,
    /// Degrees of freedom `n - p`.
    pub dof: usize,
    /// `P(chi2_dof >= chi^2)`.
    pub support: f64,
    /// Iterations of the run that gave the minimum.
    pub iterations: usize,
}

impl SpectrumFit {
    /// Standard error of parameter `i`.
    pub fn std_error(&self, i: usize) -> f64 {
        self.covariance[(i, i)].max(0.0).sqrt()
    }
}

fn calibration_error(reason: String) -> AnalysisError {
    AnalysisError::Calibration { reason }
}

/// The analytical Lorentzian fit of sec. IV: `(fc, D)` from the weighted linear regression
/// of `1/P` on `f^2`, weights `P^2`.
pub fn analytical_lorentzian(spectrum: &BlockedSpectrum) -> Option<(f64, f64)> {
    let (mut s0, mut s1, mut s2, mut t0, mut t1) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (&f, &p) in spectrum.frequency_hz.iter().zip(&spectrum.power) {
        let w = p * p;
        let x = f * f;
        let y = 1.0 / p;
        s0 += w;
        s1 += w * x;
        s2 += w * x * x;
        t0 += w * y;
        t1 += w * x * y;
    }
    let det = s0 * s2 - s1 * s1;
    let a = (t0 * s2 - t1 * s1) / det;
    let b = (s0 * t1 - s1 * t0) / det;
    (a > 0.0 && b > 0.0 && a.is_finite() && b.is_finite())
        .then(|| ((a / b).sqrt(), std::f64::consts::PI.powi(2) / b))
}

/// Residuals `sqrt(n_b) (P_data / P_model - 1)` and, when asked, their Jacobian.
fn residuals(
    model: &SpectrumModel,
    spectrum: &BlockedSpectrum,
    params: &[f64],
    jac: Option<&mut DMatrix<f64>>,
) -> DVector<f64> {
    let sn = (spectrum.points_per_block as f64).sqrt();
    let p = model.parameters();
    let mut grad = [0.0; 4];
    let mut r = DVector::zeros(spectrum.power.len());
    let mut jac = jac;
    for (k, (&f, &data)) in spectrum
        .frequency_hz
        .iter()
        .zip(&spectrum.power)
        .enumerate()
    {
        let m = model.eval(f, params, &mut grad[..p]);
        r[k] = sn * (data / m - 1.0);
        if let Some(j) = jac.as_deref_mut() {
            let factor = -sn * data / (m * m);
            for i in 0..p {
                j[(k, i)] = factor * grad[i];
            }
        }
    }
    r
}

fn admissible(model: &SpectrumModel, params: &[f64]) -> bool {
    let positive = params[..model.parameters().min(3)]
        .iter()
        .all(|&x| x > 0.0 && x.is_finite());
    positive && (model.diode != Diode::Fitted || (0.0..=1.0).contains(&params[3]))
}

/// One Levenberg-Marquardt run from `start`: `(params, chi2, iterations)`, or `None` when
/// it does not converge.
fn levenberg_marquardt(
    model: &SpectrumModel,
    spectrum: &BlockedSpectrum,
    start: &[f64],
) -> Option<(Vec<f64>, f64, usize)> {
    let p = model.parameters();
    let n = spectrum.power.len();
    let mut x = start.to_vec();
    let mut jac = DMatrix::zeros(n, p);
    let mut r = residuals(model, spectrum, &x, Some(&mut jac));
    let mut chi2 = r.norm_squared();
    let mut lambda = 1e-3;
    for iteration in 1..=MAX_ITERATIONS {
        let jtj = jac.transpose() * &jac;
        let jtr = jac.transpose() * &r;
        let mut accepted = false;
        while lambda < 1e16 {
            let mut a = jtj.clone();
            for i in 0..p {
                a[(i, i)] += lambda * jtj[(i, i)].max(1e-300);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-&jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let trial: Vec<f64> = x.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
            if !admissible(model, &trial) {
                lambda *= 10.0;
                continue;
            }
            let r_trial = residuals(model, spectrum, &trial, None);
            let chi2_trial = r_trial.norm_squared();
            if chi2_trial.is_finite() && chi2_trial <= chi2 {
                let relative_step = x
                    .iter()
                    .zip(&trial)
                    .map(|(a, b)| ((b - a) / a).abs())
                    .fold(0.0, f64::max);
                let decrease = chi2 - chi2_trial;
                x = trial;
                r = residuals(model, spectrum, &x, Some(&mut jac));
                chi2 = chi2_trial;
                lambda = (lambda / 10.0).max(1e-12);
                accepted = true;
                if relative_step < 1e-10 || decrease <= 1e-14 * chi2 {
                    return Some((x, chi2, iteration));
                }
                break;
            }
            lambda *= 10.0;
        }
        if !accepted {
            // No step decreases chi^2 at any damping: the gradient vanishes to rounding.
            return Some((x, chi2, iteration));
        }
    }
    None
}

/// Fits `model` to `spectrum` (module doc).
pub fn fit_spectrum(
    model: &SpectrumModel,
    spectrum: &BlockedSpectrum,
) -> Result<SpectrumFit, AnalysisError> {
    let p = model.parameters();
    let n = spectrum.power.len();
    if n < p + 1 {
        return Err(calibration_error(format!(
            "the fit needs at least {} blocks of {} points in the fit range, there are {n}; \
             widen the fit range, lower points_per_block or record longer",
            p + 1,
            spectrum.points_per_block
        )));
    }
    if spectrum.power.iter().any(|&x| !(x > 0.0 && x.is_finite())) {
        return Err(calibration_error(
            "the blocked spectrum has zero or non-finite values".into(),
        ));
    }
    let (fc0, d0) = analytical_lorentzian(spectrum).ok_or_else(|| {
        calibration_error(
            "the spectrum does not fall off like a Lorentzian in the fit range".into(),
        )
    })?;
    let f_hi = spectrum.frequency_hz[n - 1];
    let starts: Vec<Vec<f64>> = match model.diode {
        Diode::Fitted => [0.25, 0.5, 1.0, 2.0, 4.0]
            .iter()
            .flat_map(|&s| [0.3, 0.7].map(|a| vec![fc0, d0, s * f_hi, a]))
            .collect(),
        _ => vec![vec![fc0, d0]],
    };
    // The starts are searched on a coarser blocking when the spectrum is long (the minimum
    // moves little, and each run costs O(n)); the best is then refined on the full one.
    let coarse = coarsen(spectrum, COARSE_BLOCKS);
    let search = coarse.as_ref().unwrap_or(spectrum);
    let mut best: Option<(Vec<f64>, f64, usize)> = None;
    for start in &starts {
        if let Some(run) = levenberg_marquardt(model, search, start)
            && best.as_ref().is_none_or(|b| run.1 < b.1)
        {
            best = Some(run);
        }
    }
    if coarse.is_some() {
        best = best.and_then(|b| levenberg_marquardt(model, spectrum, &b.0));
    }
    let (params, chi2, iterations) = best.ok_or_else(|| {
        calibration_error(format!(
            "the spectrum fit did not converge within {MAX_ITERATIONS} iterations"
        ))
    })?;
    let nyquist = model.rate_hz / 2.0;
    if params[0] > MAX_FC_OVER_NYQUIST * nyquist {
        return Err(calibration_error(format!(
            "the corner frequency {:.1} Hz is too close to the Nyquist frequency {nyquist} Hz \
             to be determined (limit {MAX_FC_OVER_NYQUIST} fs/2); record at a higher rate",
            params[0]
        )));
    }
    let mut jac = DMatrix::zeros(n, p);
    residuals(model, spectrum, &params, Some(&mut jac));
    let covariance = (jac.transpose() * &jac)
        .try_inverse()
        .filter(|c| (0..p).all(|i| c[(i, i)] > 0.0 && c[(i, i)].is_finite()))
        .ok_or_else(|| {
            calibration_error(
                "the fit's curvature is singular: the parameters are not determined by the \
                 spectrum (try --diode none or a wider fit range)"
                    .into(),
            )
        })?;
    let dof = n - p;
    let support = ChiSquared::new(dof as f64)
        .map(|d| d.sf(chi2))
        .unwrap_or(f64::NAN);
    Ok(SpectrumFit {
        params,
        covariance,
        chi2_per_dof: chi2 / dof as f64,
        dof,
        support,
        iterations,
    })
}
