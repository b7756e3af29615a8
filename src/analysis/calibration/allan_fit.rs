//! Trap stiffness and diffusion coefficient from the octave overlapping Allan variance of the
//! calibrated position, by maximum likelihood.
//!
//! Reference: B. M. Lansdorp, O. A. Saleh, "Power spectrum and Allan variance methods for
//! calibrating single-molecule video-tracking instruments", Rev. Sci. Instrum. 83, 025115
//! (2012). For an overdamped bead in a harmonic trap (stiffness `kappa`, drag `gamma`,
//! position variance `s2 = k_B T / kappa`, relaxation time `tc = gamma / kappa`, diffusion
//! coefficient `D = k_B T / gamma = s2 / tc`) the Allan variance of the position averaged
//! continuously over `tau` is their eq. 17 (without tracking error):
//! `sigma^2(tau) = (2 k_B T gamma / (kappa^2 tau)) (1 + 2 (tc/tau) exp(-tau/tc)
//!  - (tc / (2 tau)) exp(-2 tau/tc) - 3 tc / (2 tau))`
//! ([`AllanDetector::Integrating`]: a camera exposing for the whole frame). A position that
//! is point-sampled every `dt` (a photodiode read by a DAQ, [`AllanDetector::Point`], the
//! default) is an AR(1) series with `c = exp(-dt/tc)`; the Allan variance of its `m`-sample
//! averages follows from the variance of one average and the covariance of two adjacent
//! ones: `sigma^2(m) = (s2 / m^2) (m + (2c (m (1 - c) - (1 - c^m)) - c (1 - c^m)^2) / (1 - c)^2)`;
//! both tend to the same curve for `tau >> dt`.
//!
//! Estimator: L&S's maximum-likelihood fit, as tweezepy implements it (I. L. Morgan,
//! O. A. Saleh, PLoS ONE 16, e0262028 (2021)): each Allan point `y_i` is taken as
//! `sigma^2_i chi^2_{eta_i} / eta_i` (a gamma variable of shape `eta_i / 2`), `eta_i` its
//! equivalent degrees of freedom (the curve's Greenhall EDF), the points at octave spacing
//! independent. The negative log-likelihood `sum (eta_i/2) (y_i / sigma^2_i + ln sigma^2_i)`
//! is minimised in `(ln s2, ln tc)`: for a given `tc` the best `s2` is closed-form
//! (`sum eta_i y_i / h_i / sum eta_i`, `h_i = sigma^2_i / s2`), so the profile over `ln tc`
//! is scanned on a grid and its minimum refined by Brent's method (argmin).
//!
//! Errors: the octave points of one record are not independent (neighbouring octaves share
//! most of their data), so the inverse of the observed information `H` (tweezepy's errors,
//! [`AllanErrors::Independent`]) is too narrow. When the record's length is known the
//! covariance of the estimates is the sandwich `H^-1 V H^-1` of M-estimation (e.g. D. D.
//! Boos, L. A. Stefanski, *Essential Statistical Inference*, Springer 2013, sec. 7.2), `V` the
//! covariance of the likelihood's gradient, linear in the points, under the points' exact
//! joint covariance at the fitted parameters ([`super::allan_covariance`];
//! [`AllanErrors::Correlated`]). The per-point derivatives of `ln h` are central differences;
//! then `kappa = k_B T / s2`, `D = s2 / tc`, `fc = 1 / (2 pi tc)` with their log-space
//! covariance carried over exactly. The deviance `2 sum (eta_i/2) (r - 1 - ln r)`,
//! `r = y_i / sigma^2_i`, is reported with its `n - 2` degrees of freedom.
//!
//! Contract: the curve is in nm (`variance_nm2 = deviation^2`), `k_B T` in J. Errors
//! (`Calibration`): fewer than [`MIN_POINTS`] usable points, a profile whose minimum lies at
//! the edge of the scanned `tc` range (the curve shows no roll-off: the fit does not
//! converge), a singular information matrix. Complexity: O(points x grid) model
//! evaluations and the covariance's O(points^2 x tc / dt), independent of the record's
//! length.

use argmin::core::{CostFunction, Executor, State};
use argmin::solver::brent::BrentOpt;
use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use super::allan_covariance::{Autocovariance, allan_covariance};
use super::allan_diode::{DiodeSeen, diode_factors};
use crate::analysis::AnalysisError;

/// Fewest Allan points the fit accepts (two parameters and at least one degree of freedom).
pub const MIN_POINTS: usize = 3;

/// Grid points per decade of the `tc` scan.
const GRID_PER_DECADE: usize = 20;

/// Step in `ln tc` of the central differences of `ln h`.
const LN_STEP: f64 = 1e-3;

/// How the detector sees the position within one sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum AllanDetector {
    /// The position at the sampling instants (photodiode and DAQ).
    #[default]
    Point,
    /// The position averaged over each sampling interval (a camera's full exposure; L&S eq.
    /// 17).
    Integrating,
}

/// One point of the curve given to the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AllanSample {
    /// Averaging factor.
    pub m: usize,
    /// Allan variance, nm^2.
    pub variance_nm2: f64,
    /// Equivalent degrees of freedom.
    pub edf: f64,
}

/// What the standard errors of an [`AllanFit`] assume about its points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum AllanErrors {
    /// The points' joint covariance under the fitted model (the sandwich; module doc).
    Correlated,
    /// Independent points (the inverse information, as tweezepy): too narrow, used only when
    /// the record's length is unknown or the bead's relaxation spans too many samples for the
    /// covariance's budget.
    Independent,
}

/// The Allan-variance fit (report field `calibration.allan_fit`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct AllanFit {
    pub detector: AllanDetector,
    /// What the standard errors below assume.
    pub errors: AllanErrors,
    /// Trap stiffness `k_B T / s2`, pN/nm.
    pub kappa_pn_per_nm: f64,
    pub kappa_std_error: f64,
    /// Diffusion coefficient `s2 / tc`, nm^2/s.
    pub diffusion_nm2_per_s: f64,
    pub diffusion_std_error: f64,
    /// Corner frequency `1 / (2 pi tc)`, Hz.
    pub fc_hz: f64,
    pub fc_std_error: f64,
    /// Position variance `s2`, nm^2.
    pub variance_nm2: f64,
    /// Correlation of the estimates of `ln kappa` and `ln D`.
    pub kappa_diffusion_correlation: f64,
    /// The fitted points' averaging times, s, their Allan variances (nm^2) and the model's.
    pub tau_s: Vec<f64>,
    pub allan_variance_nm2: Vec<f64>,
    pub model_nm2: Vec<f64>,
    /// Deviance of the fit and its degrees of freedom (points - 2).
    pub deviance: f64,
    pub dof: usize,
}

/// The Allan variance over `s2` of the model at factor `m`, `u = dt / tc`.
pub fn normalised_allan_variance(detector: AllanDetector, m: usize, u: f64) -> f64 {
    let mf = m as f64;
    match detector {
        AllanDetector::Integrating => integrated(mf * u),
        AllanDetector::Point => {
            let one_minus_c = -(-u).exp_m1();
            let c = 1.0 - one_minus_c;
            let one_minus_cm = -(-mf * u).exp_m1();
            let bracket =
                2.0 * c * (mf * one_minus_c - one_minus_cm) - c * one_minus_cm * one_minus_cm;
            (mf + bracket / (one_minus_c * one_minus_c)) / (mf * mf)
        }
    }
}

/// L&S eq. 17 over `s2` at `a = tau / tc`; its Taylor series below `a = 0.03`, where the
/// closed form cancels.
fn integrated(a: f64) -> f64 {
    if a < 0.03 {
        // Coefficients of (4 e^-a - e^-2a) / a^2 beyond the cancelling terms.
        a * (2.0 / 3.0 + a * (-0.5 + a * (7.0 / 30.0 + a * (-1.0 / 12.0 + a * (31.0 / 1260.0)))))
    } else {
        let e1 = (-a).exp();
        2.0 / a - 3.0 / (a * a) + (4.0 * e1 - e1 * e1) / (a * a)
    }
}

/// A point as the likelihood sees it: the sample and the photodiode filter's factor on its
/// model ([`super::allan_diode`]; 1 without a filter).
#[derive(Debug, Clone, Copy)]
struct FitPoint {
    m: usize,
    variance_nm2: f64,
    edf: f64,
    filter: f64,
}

/// The points, their weights and the detector: everything the likelihood needs.
struct Problem<'a> {
    detector: AllanDetector,
    dt: f64,
    points: &'a [FitPoint],
}

impl Problem<'_> {
    fn shape(&self, p: &FitPoint) -> f64 {
        p.edf / 2.0
    }

    fn h(&self, p: &FitPoint, ln_tc: f64) -> f64 {
        p.filter * normalised_allan_variance(self.detector, p.m, self.dt / ln_tc.exp())
    }

    /// The best `ln s2` at `ln tc` and the profile negative log-likelihood there.
    fn profile(&self, ln_tc: f64) -> (f64, f64) {
        let (mut num, mut den) = (0.0, 0.0);
        for p in self.points {
            let k = self.shape(p);
            num += k * p.variance_nm2 / self.h(p, ln_tc);
            den += k;
        }
        let s2 = num / den;
        let ln_s2 = s2.ln();
        (ln_s2, self.nll(ln_s2, ln_tc))
    }

    fn nll(&self, ln_s2: f64, ln_tc: f64) -> f64 {
        self.points
            .iter()
            .map(|p| {
                let ln_mu = ln_s2 + self.h(p, ln_tc).ln();
                self.shape(p) * (p.variance_nm2 * (-ln_mu).exp() + ln_mu)
            })
            .sum()
    }

    /// Observed information (Hessian of the negative log-likelihood) in `(ln s2, ln tc)`.
    /// `ln h` of point `p` at `ln tc` and its first and second derivatives in `ln tc`
    /// (central differences).
    fn ln_h_derivatives(&self, p: &FitPoint, ln_tc: f64) -> (f64, f64, f64) {
        let l0 = self.h(p, ln_tc).ln();
        let lp = self.h(p, ln_tc + LN_STEP).ln();
        let lm = self.h(p, ln_tc - LN_STEP).ln();
        let d1 = (lp - lm) / (2.0 * LN_STEP);
        let d2 = (lp - 2.0 * l0 + lm) / (LN_STEP * LN_STEP);
        (l0, d1, d2)
    }

    fn information(&self, ln_s2: f64, ln_tc: f64) -> Matrix2<f64> {
        let mut info = Matrix2::zeros();
        for p in self.points {
            let (l0, d1, d2) = self.ln_h_derivatives(p, ln_tc);
            let r = p.variance_nm2 * (-(ln_s2 + l0)).exp();
            let k = self.shape(p);
            // d ln mu / d(ln s2, ln tc) = (1, d1); the only second derivative is d2.
            info[(0, 0)] += k * r;
            info[(0, 1)] += k * r * d1;
            info[(1, 1)] += k * (r * d1 * d1 + (1.0 - r) * d2);
        }
        info[(1, 0)] = info[(0, 1)];
        info
    }

    /// The sandwich covariance of `(ln s2, ln tc)` given the inverse information, or `None`
    /// when the points' covariance is over budget.
    fn sandwich(
        &self,
        ln_s2: f64,
        ln_tc: f64,
        inverse_information: &Matrix2<f64>,
        samples: usize,
    ) -> Option<Matrix2<f64>> {
        let acv =
            Autocovariance::ornstein_uhlenbeck(self.detector, ln_s2.exp(), self.dt / ln_tc.exp());
        let factors: Vec<usize> = self.points.iter().map(|p| p.m).collect();
        let cov = allan_covariance(&acv, samples, &factors)?;
        // The gradient of the negative log-likelihood is
        // sum_i k_i (1 - y_i / mu_i) (d ln mu_i / d theta): linear in y with these weights.
        let weights: Vec<Vector2<f64>> = self
            .points
            .iter()
            .map(|p| {
                let (l0, d1, _) = self.ln_h_derivatives(p, ln_tc);
                let mu = (ln_s2 + l0).exp();
                Vector2::new(1.0, d1) * (self.shape(p) / mu)
            })
            .collect();
        let mut gradient_cov = Matrix2::zeros();
        for (i, wi) in weights.iter().enumerate() {
            for (j, wj) in weights.iter().enumerate() {
                gradient_cov += wi * wj.transpose() * cov[(i, j)];
            }
        }
        Some(inverse_information * gradient_cov * inverse_information)
    }
}

impl CostFunction for Problem<'_> {
    type Param = f64;
    type Output = f64;

    fn cost(&self, ln_tc: &f64) -> Result<f64, argmin::core::Error> {
        Ok(self.profile(*ln_tc).1)
    }
}

fn failed(reason: String) -> AnalysisError {
    AnalysisError::Calibration { reason }
}

/// Fits the model of `detector` to `points` of a curve sampled at `rate_hz` (module doc);
/// `record_samples`, the length of the record the curve came from, gives the correlated
/// errors; `diode`, the photodiode filter the spectrum fit found, its factors on the model
/// (point-sampled detector only).
pub fn fit_allan(
    points: &[AllanSample],
    rate_hz: f64,
    detector: AllanDetector,
    kt_j: f64,
    record_samples: Option<usize>,
    diode: Option<&DiodeSeen>,
) -> Result<AllanFit, AnalysisError> {
    let kept: Vec<AllanSample> = points
        .iter()
        .copied()
        .filter(|p| p.m > 0 && p.variance_nm2 > 0.0 && p.variance_nm2.is_finite() && p.edf > 0.0)
        .collect();
    let factors: Vec<usize> = kept.iter().map(|p| p.m).collect();
    let filters = match (detector, diode) {
        (AllanDetector::Point, Some(d)) => {
            diode_factors(&factors, rate_hz, d).ok_or_else(|| {
                failed(
                    "the photodiode filter's effect on the Allan variance cannot be computed for \
                 a bead this slow at this rate (set calibration.allan_min_tau_s far above \
                 1 / f_diode and the diode to none for the Allan fit)"
                        .into(),
                )
            })?
        }
        _ => vec![1.0; kept.len()],
    };
    let usable: Vec<FitPoint> = kept
        .iter()
        .zip(filters)
        .map(|(p, filter)| FitPoint {
            m: p.m,
            variance_nm2: p.variance_nm2,
            edf: p.edf,
            filter,
        })
        .collect();
    if usable.len() < MIN_POINTS {
        return Err(failed(format!(
            "the Allan-variance fit needs at least {MIN_POINTS} points with a positive variance \
             and EDF, got {} (record longer, or lower calibration.allan_min_tau_s)",
            usable.len()
        )));
    }
    let dt = 1.0 / rate_hz;
    let problem = Problem {
        detector,
        dt,
        points: &usable,
    };
    // Scan tc from a tenth of the shortest to ten times the longest averaging time.
    let tau_lo = usable[0].m as f64 * dt;
    let tau_hi = usable[usable.len() - 1].m as f64 * dt;
    let (lo, hi) = ((tau_lo / 10.0).ln(), (tau_hi * 10.0).ln());
    let steps = (((hi - lo) / std::f64::consts::LN_10) * GRID_PER_DECADE as f64).ceil() as usize;
    let grid: Vec<f64> = (0..=steps)
        .map(|i| lo + (hi - lo) * i as f64 / steps as f64)
        .collect();
    let values: Vec<f64> = grid.iter().map(|&b| problem.profile(b).1).collect();
    let best = values
        .iter()
        .enumerate()
        .filter(|(_, v)| v.is_finite())
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, _)| i)
        .ok_or_else(|| failed("the Allan-variance likelihood is not finite anywhere".into()))?;
    if best == 0 || best == steps {
        return Err(failed(format!(
            "the Allan-variance fit did not converge: the likelihood is best at the edge of the \
             scanned relaxation times ({:.3e} to {:.3e} s), so the curve shows no trap \
             roll-off between tau = {tau_lo:.3e} and {tau_hi:.3e} s",
            lo.exp(),
            hi.exp()
        )));
    }
    let solver = BrentOpt::new(grid[best - 1], grid[best + 1]).set_tolerance(1e-12, 1e-14);
    let result = Executor::new(problem, solver)
        .configure(|s| s.param(grid[best]).max_iters(200))
        .run()
        .map_err(|e| failed(format!("the Allan-variance fit failed: {e}")))?;
    let problem = Problem {
        detector,
        dt,
        points: &usable,
    };
    let ln_tc = *result
        .state
        .get_best_param()
        .ok_or_else(|| failed("the Allan-variance fit found no minimum".into()))?;
    let (ln_s2, _) = problem.profile(ln_tc);
    let usable_cov =
        |c: &Matrix2<f64>| c[(0, 0)] > 0.0 && c[(1, 1)] > 0.0 && c.iter().all(|x| x.is_finite());
    let inverse_information = problem
        .information(ln_s2, ln_tc)
        .try_inverse()
        .filter(usable_cov)
        .ok_or_else(|| {
            failed("the Allan-variance fit's information matrix is singular (kappa and D not determined)".into())
        })?;
    let correlated = record_samples
        .and_then(|n| problem.sandwich(ln_s2, ln_tc, &inverse_information, n))
        .filter(usable_cov);
    let (errors, cov) = match correlated {
        Some(c) => (AllanErrors::Correlated, c),
        None => (AllanErrors::Independent, inverse_information),
    };
    let (s2, tc) = (ln_s2.exp(), ln_tc.exp());
    // ln kappa = ln kT - ln s2, ln D = ln s2 - ln tc, ln fc = -ln(2 pi) - ln tc.
    let var_ln_kappa = cov[(0, 0)];
    let var_ln_d = cov[(0, 0)] + cov[(1, 1)] - 2.0 * cov[(0, 1)];
    let cov_kd = -(cov[(0, 0)] - cov[(0, 1)]);
    let kappa = kt_j / s2 * 1e21;
    let d = s2 / tc;
    let fc = 1.0 / (std::f64::consts::TAU * tc);
    let model: Vec<f64> = usable.iter().map(|p| s2 * problem.h(p, ln_tc)).collect();
    let deviance = usable
        .iter()
        .zip(&model)
        .map(|(p, mu)| {
            let r = p.variance_nm2 / mu;
            p.edf * (r - 1.0 - r.ln())
        })
        .sum();
    Ok(AllanFit {
        detector,
        errors,
        kappa_pn_per_nm: kappa,
        kappa_std_error: kappa * var_ln_kappa.sqrt(),
        diffusion_nm2_per_s: d,
        diffusion_std_error: d * var_ln_d.sqrt(),
        fc_hz: fc,
        fc_std_error: fc * cov[(1, 1)].sqrt(),
        variance_nm2: s2,
        kappa_diffusion_correlation: cov_kd / (var_ln_kappa * var_ln_d).sqrt(),
        tau_s: usable.iter().map(|p| p.m as f64 * dt).collect(),
        allan_variance_nm2: usable.iter().map(|p| p.variance_nm2).collect(),
        model_nm2: model,
        deviance,
        dof: usable.len() - 2,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_series_meets_the_closed_form() {
        for a in [0.029_999f64, 0.030_001] {
            let e1 = (-a).exp();
            let closed = 2.0 / a - 3.0 / (a * a) + (4.0 * e1 - e1 * e1) / (a * a);
            assert!((integrated(a) - closed).abs() <= 1e-9 * closed);
        }
    }

    #[test]
    fn one_point_sample_is_half_the_squared_difference() {
        // m = 1: sigma^2 = s2 (1 - c).
        let u: f64 = 0.07;
        let h = normalised_allan_variance(AllanDetector::Point, 1, u);
        assert!((h - (1.0 - (-u).exp())).abs() < 1e-15);
    }
}
