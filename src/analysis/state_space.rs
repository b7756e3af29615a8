//! Linear Gaussian state-space forms of a zero-mean ARMA(p, q) model, and the measurement-noise
//! setting of the Kalman filter that runs on them.
//!
//! Model (the "+" MA form of [`ArmaModel`]):
//! `x(k) = sum_i phi_i x(k-i) + a(k) + sum_j theta_j a(k-j)`, `a(k) ~ N(0, sigma2)`.
//! The filter sees `y(k) = C s(k) + w(k)`, `w(k) ~ N(0, measurement_variance)`, with the state
//! `s(k) = T s(k-1) + (noise with covariance state_noise_covariance)`.
//!
//! Two forms:
//! - [`Form::Harvey`]: the exact ARMA state space of Harvey (*Forecasting, Structural Time
//!   Series Models and the Kalman Filter*, 1989, sec. 3.4; Durbin & Koopman, *Time Series
//!   Analysis by State Space Methods*, 2nd ed. 2012, sec. 3.4), the layout statsmodels'
//!   SARIMAX uses. Dimension `m = max(p, q + 1)`; transition `T` has `phi` in its first column
//!   and ones on the superdiagonal; noise loading `R = [1, theta_1, .., theta_{m-1}]'`; state
//!   noise covariance `sigma2 R R'`; observation `[1, 0, .., 0]`. The prior is the stationary
//!   one: mean 0 and the covariance solving the discrete Lyapunov equation
//!   `P = T P T' + sigma2 R R'`. With zero measurement variance the filter's prediction errors
//!   and their variances give the exact Gaussian likelihood.
//! - [`Form::Paper`]: the equations of Wang et al. 2014 (Optics and Precision Engineering
//!   22(6):1403, sec. 4, eq. 14) taken literally: state `[x(k), x(k-1), ..]` in companion form
//!   of dimension `max(p, q + 1, 2)`, `A` with `phi` in its first row and ones on the
//!   subdiagonal, `B` with first row `[1, theta_1, ..]` and zeros below, state noise covariance
//!   `B (q_scale sigma2 I) B'` (the paper's `Q = 10 sigma_a^2 I`), `C = [1, 0, ..]`, and the
//!   paper's `P(0) = I` read as `s(-1|-1) = 0, P(-1|-1) = I`, so the prior at `k = 0` is mean
//!   0 with covariance `A A' + B Q B'`. This is not a correct ARMA state space (the theta
//!   column acts on a fresh noise term); it is offered to reproduce the paper.
//!
//! The Lyapunov equation is solved exactly: by LU decomposition with partial pivoting
//! (nalgebra) of the vectorised system `(I - T (x) T) vec P = vec Q` for `m <= 8` (O(m^6), at
//! most 64 unknowns), by the doubling iteration `P <- P + A P A', A <- A A` to machine
//! precision above that (O(m^3) per doubling, O(log) doublings). Stationarity is checked first
//! with the Schur-Cohn step-down recursion (the AR polynomial's reflection coefficients must
//! all lie strictly inside (-1, 1)).
//!
//! Representation: the matrices are nalgebra `DMatrix`/`DVector`; in JSON (and the OpenAPI
//! schema) a matrix is an array of rows (row-major nested arrays) and a vector a flat array.
//! Memory: a few m x m matrices.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::{AnalysisError, ArmaModel};

/// Which state-space form a filter ran on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Form {
    /// The exact ARMA state space (Harvey 1989, sec. 3.4) with the stationary prior.
    Harvey,
    /// The paper's equations (Wang et al. 2014, sec. 4) as written.
    Paper,
}

/// A time-invariant linear Gaussian state space with a scalar observation.
///
/// Recursion: `s(k) = T s(k-1) + eta(k)`, `Cov eta = state_noise_covariance`;
/// `y(k) = observation . s(k) + w(k)`, `Var w = measurement_variance`.
/// `initial_state` and `initial_covariance` are the prior of the state at `k = 0` before the
/// first observation, i.e. `s(0|-1)` and `P(0|-1)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StateSpace {
    /// Which form this is.
    pub form: Form,
    /// State dimension m.
    pub dim: usize,
    /// Transition matrix T (the paper's A), m x m, row-major.
    #[serde(with = "json::matrix")]
    #[schema(value_type = [[f64]])]
    pub transition: DMatrix<f64>,
    /// Noise loading B (Harvey: the m x 1 column `[1, theta_1, ..]'`; paper: the m x m `B`).
    #[serde(with = "json::matrix")]
    #[schema(value_type = [[f64]])]
    pub noise_loading: DMatrix<f64>,
    /// State noise covariance `B Q B'` as used in the recursion, in nm^2, m x m.
    #[serde(with = "json::matrix")]
    #[schema(value_type = [[f64]])]
    pub state_noise_covariance: DMatrix<f64>,
    /// Observation row C, length m.
    #[serde(with = "json::vector")]
    #[schema(value_type = [f64])]
    pub observation: DVector<f64>,
    /// Measurement noise variance R in nm^2.
    pub measurement_variance: f64,
    /// Prior mean of the state at k = 0, `s(0|-1)`, in nm.
    #[serde(with = "json::vector")]
    #[schema(value_type = [f64])]
    pub initial_state: DVector<f64>,
    /// Prior covariance of the state at k = 0, `P(0|-1)`, in nm^2, m x m.
    #[serde(with = "json::matrix")]
    #[schema(value_type = [[f64]])]
    pub initial_covariance: DMatrix<f64>,
}

/// How the measurement noise variance R of the filter is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub enum MeasurementNoise {
    /// R = the model's innovation variance sigma_a^2 (the paper's "variance of the model
    /// estimation error", the one-step prediction error of the fitted model).
    #[serde(rename = "sigma_a2")]
    SigmaA2,
    /// A given R in nm^2.
    #[serde(rename = "value")]
    Value(f64),
    /// R estimated from the record as white measurement noise on top of the model's signal;
    /// see [`MeasurementNoise::resolve`].
    #[serde(rename = "estimated")]
    Estimated,
}

/// Highest lag used by the [`MeasurementNoise::Estimated`] estimator.
const NOISE_ESTIMATE_MAX_LAG: usize = 20;

impl MeasurementNoise {
    /// The measurement variance R in nm^2 for the record `x` and the signal model `model`.
    ///
    /// `Estimated`: the record is read as `x = s + w` with `s` following `model` and `w` white.
    /// White noise adds only to the lag-0 autocovariance, so a lag `h >= 1` carries the signal
    /// alone: with the model's autocorrelation `rho_s(h)` the signal variance is
    /// `c(h) / rho_s(h)`, and `R = max(0, c(0) - c(h) / rho_s(h))` with the biased, demeaned
    /// sample autocovariances `c`. The lag is the one of `1..=20` where `|rho_s|` is largest
    /// (lag 1 for the paper's models): there `c(0)` and `c(h)` share the most sampling error,
    /// which cancels in the difference. On the paper's ARMA(2,1) plus white noise of 10 nm^2
    /// (N = 20000) this has a standard deviation of about 1 nm^2, against about 3.7 nm^2 for
    /// `c(0)` minus the model's variance, and about 3 nm^2 for a least-squares fit over lags
    /// 1..20 (Monte Carlo, tests/engine/kalman_noise.rs). The estimate needs only the shape of the
    /// model, not its sigma2, but the model must describe the signal without the measurement
    /// noise (known parameters, or a fit to a clean record): a model fitted to the noisy
    /// record itself has absorbed the noise into its correlation shape, and the estimate then
    /// tends to 0. Cost: O(N) time, O(1) memory.
    pub fn resolve(&self, x: &[f64], model: &ArmaModel) -> Result<f64, AnalysisError> {
        match *self {
            MeasurementNoise::SigmaA2 => {
                check_model(model)?;
                Ok(model.sigma2)
            }
            MeasurementNoise::Value(r) => {
                if r.is_finite() && r >= 0.0 {
                    Ok(r)
                } else {
                    Err(AnalysisError::InvalidOption {
                        name: "measurement_variance",
                        reason: format!("must be finite and >= 0, got {r}"),
                    })
                }
            }
            MeasurementNoise::Estimated => estimate_white_noise(x, model),
        }
    }
}

fn estimate_white_noise(x: &[f64], model: &ArmaModel) -> Result<f64, AnalysisError> {
    const NEEDED: usize = 8;
    if x.len() < NEEDED {
        return Err(AnalysisError::TooFewSamples {
            step: "measurement noise estimate",
            needed: NEEDED,
            got: x.len(),
        });
    }
    let lags = NOISE_ESTIMATE_MAX_LAG.min(x.len() / 4);
    let rho = model_autocorrelation(model, lags)?;
    let (lag, r) = rho
        .iter()
        .copied()
        .enumerate()
        .skip(1)
        .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
        .unwrap_or((1, 0.0));
    if r.abs() < 1e-9 {
        // A white-noise model: signal and measurement noise cannot be told apart.
        return Err(AnalysisError::UnusableModel {
            model: model.name(),
            reason: "the model has no autocorrelation at lags 1..20, so white measurement \
                     noise cannot be separated from it"
                .into(),
        });
    }
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    if !mean.is_finite() {
        return Err(AnalysisError::InvalidOption {
            name: "samples",
            reason: "the series contains non-finite values".into(),
        });
    }
    let autocov = |k: usize| -> f64 {
        x[k..]
            .iter()
            .zip(x)
            .map(|(a, b)| (a - mean) * (b - mean))
            .sum::<f64>()
            / n
    };
    let c0 = autocov(0);
    if c0 <= 0.0 {
        return Err(AnalysisError::ZeroVariance);
    }
    Ok((c0 - autocov(lag) / r).max(0.0))
}

/// The model's autocorrelations rho(0..=lags) from its stationary state covariance:
/// in the Harvey form `Cov(s(k+h), s(k)) = T^h P`, so `gamma(h) = (T^h P)[0][0]`.
fn model_autocorrelation(model: &ArmaModel, lags: usize) -> Result<Vec<f64>, AnalysisError> {
    let ss = StateSpace::harvey(model, 0.0)?;
    let mut cur = ss.initial_covariance;
    let g0 = cur[(0, 0)];
    let mut rho = Vec::with_capacity(lags + 1);
    rho.push(1.0);
    for _ in 0..lags {
        cur = &ss.transition * cur;
        rho.push(cur[(0, 0)] / g0);
    }
    Ok(rho)
}

impl StateSpace {
    /// The Harvey (1989, sec. 3.4) ARMA state space with the stationary prior; see the module
    /// doc. `measurement_variance` is R in nm^2 (0 for the exact ARMA likelihood).
    pub fn harvey(
        model: &ArmaModel,
        measurement_variance: f64,
    ) -> Result<StateSpace, AnalysisError> {
        check_model(model)?;
        check_measurement_variance(measurement_variance)?;
        let (p, q) = (model.p(), model.q());
        let m = p.max(q + 1);
        let t = DMatrix::from_fn(m, m, |i, j| match j {
            0 if i < p => model.phi[i],
            _ if j == i + 1 => 1.0,
            _ => 0.0,
        });
        let loading = DVector::from_fn(m, |i, _| match i {
            0 => 1.0,
            _ => model.theta.get(i - 1).copied().unwrap_or(0.0),
        });
        let qm = DMatrix::from_fn(m, m, |i, j| model.sigma2 * loading[i] * loading[j]);
        let p0 = solve_lyapunov(&t, &qm).map_err(|reason| AnalysisError::UnusableModel {
            model: model.name(),
            reason,
        })?;
        Ok(StateSpace {
            form: Form::Harvey,
            dim: m,
            transition: t,
            noise_loading: DMatrix::from_column_slice(m, 1, loading.as_slice()),
            state_noise_covariance: qm,
            observation: unit_vector(m),
            measurement_variance,
            initial_state: DVector::zeros(m),
            initial_covariance: p0,
        })
    }

    /// The paper's state space (Wang et al. 2014, sec. 4) as written; see the module doc.
    /// `q_scale` multiplies sigma_a^2 in `Q = q_scale sigma_a^2 I` (the paper uses 10);
    /// `measurement_variance` is R in nm^2.
    pub fn paper(
        model: &ArmaModel,
        q_scale: f64,
        measurement_variance: f64,
    ) -> Result<StateSpace, AnalysisError> {
        check_model(model)?;
        check_measurement_variance(measurement_variance)?;
        if !(q_scale.is_finite() && q_scale >= 0.0) {
            return Err(AnalysisError::InvalidOption {
                name: "q_scale",
                reason: format!("must be finite and >= 0, got {q_scale}"),
            });
        }
        let (p, q) = (model.p(), model.q());
        let m = p.max(q + 1).max(2);
        let a = DMatrix::from_fn(m, m, |i, j| match i {
            0 => model.phi.get(j).copied().unwrap_or(0.0),
            _ if j + 1 == i => 1.0,
            _ => 0.0,
        });
        let b = DMatrix::from_fn(m, m, |i, j| match (i, j) {
            (0, 0) => 1.0,
            (0, _) => model.theta.get(j - 1).copied().unwrap_or(0.0),
            _ => 0.0,
        });
        let scale = q_scale * model.sigma2;
        let bqb = (&b * b.transpose()).map(|v| scale * v);
        let p0 = &a * a.transpose() + &bqb;
        Ok(StateSpace {
            form: Form::Paper,
            dim: m,
            transition: a,
            noise_loading: b,
            state_noise_covariance: bqb,
            observation: unit_vector(m),
            measurement_variance,
            initial_state: DVector::zeros(m),
            initial_covariance: p0,
        })
    }
}

/// True when the AR polynomial `1 - phi_1 z - .. - phi_p z^p` has all roots outside the unit
/// circle, by the Schur-Cohn step-down (inverse Levinson-Durbin) recursion: every reflection
/// coefficient must lie strictly inside (-1, 1).
pub fn is_stationary(phi: &[f64]) -> bool {
    if phi.iter().any(|v| !v.is_finite()) {
        return false;
    }
    let mut a = phi.to_vec();
    while let Some(&k) = a.last() {
        if k.abs() >= 1.0 {
            return false;
        }
        let j = a.len();
        let d = 1.0 - k * k;
        let prev: Vec<f64> = (0..j - 1).map(|i| (a[i] + k * a[j - 2 - i]) / d).collect();
        a = prev;
    }
    true
}

fn check_model(model: &ArmaModel) -> Result<(), AnalysisError> {
    let unusable = |reason: String| AnalysisError::UnusableModel {
        model: model.name(),
        reason,
    };
    if model.phi.iter().chain(&model.theta).any(|v| !v.is_finite()) {
        return Err(unusable("non-finite coefficient".into()));
    }
    if !(model.sigma2.is_finite() && model.sigma2 > 0.0) {
        return Err(unusable(format!(
            "innovation variance sigma2 must be finite and > 0, got {}",
            model.sigma2
        )));
    }
    if !is_stationary(&model.phi) {
        return Err(unusable(
            "the AR part is not stationary (a root of the AR polynomial lies on or inside the \
             unit circle)"
                .into(),
        ));
    }
    Ok(())
}

fn check_measurement_variance(r: f64) -> Result<(), AnalysisError> {
    if r.is_finite() && r >= 0.0 {
        Ok(())
    } else {
        Err(AnalysisError::InvalidOption {
            name: "measurement_variance",
            reason: format!("must be finite and >= 0, got {r}"),
        })
    }
}

fn unit_vector(m: usize) -> DVector<f64> {
    DVector::from_fn(m, |i, _| if i == 0 { 1.0 } else { 0.0 })
}

/// Largest dimension solved by the Kronecker system; above it the doubling iteration runs.
const KRONECKER_MAX_DIM: usize = 8;

/// Solves `P = T P T' + Q` for a stable T. Returns a message if the solution is not a finite
/// covariance (T not stable to working precision).
pub(crate) fn solve_lyapunov(t: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<DMatrix<f64>, String> {
    let m = t.nrows();
    let p = if m <= KRONECKER_MAX_DIM {
        lyapunov_kronecker(t, q)?
    } else {
        lyapunov_doubling(t, q)?
    };
    let p = (&p + p.transpose()).map(|v| 0.5 * v);
    if p.iter().any(|v| !v.is_finite()) || p.diagonal().iter().any(|&v| v < 0.0) {
        return Err(
            "the stationary covariance is not finite and non-negative; the model is \
                    too close to non-stationary"
                .into(),
        );
    }
    Ok(p)
}

/// `(I - T (x) T) vec P = vec Q` with the column-major `vec` (nalgebra's storage order), for
/// which `vec(T P T') = (T (x) T) vec P`.
fn lyapunov_kronecker(t: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<DMatrix<f64>, String> {
    let m = t.nrows();
    let n = m * m;
    let system = DMatrix::identity(n, n) - t.kronecker(t);
    let lu = system.lu();
    // A pivot lost to rounding means a unit-modulus eigenvalue of T: the solution would be
    // rounding noise, not a covariance.
    let singular = lu
        .u()
        .diagonal()
        .iter()
        .any(|v| !v.is_finite() || v.abs() <= f64::EPSILON * 1e-3);
    let x = if singular {
        None
    } else {
        lu.solve(&DVector::from_column_slice(q.as_slice()))
    };
    x.map(|x| DMatrix::from_column_slice(m, m, x.as_slice()))
        .ok_or_else(|| {
            "the Lyapunov system is singular: the transition has a unit-modulus eigenvalue".into()
        })
}

/// Doubling: after k steps `P = sum_{h < 2^k} T^h Q T'^h`; stops when the added term no
/// longer changes P in the last bit.
fn lyapunov_doubling(t: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<DMatrix<f64>, String> {
    let mut a = t.clone();
    let mut p = q.clone();
    for _ in 0..100 {
        let d = &a * &p * a.transpose();
        p += &d;
        let p_max = p.amax();
        if !p_max.is_finite() {
            break;
        }
        if d.amax() <= f64::EPSILON * 1e-2 * p_max {
            return Ok(p);
        }
        a = &a * &a;
    }
    Err(
        "the doubling iteration for the stationary covariance did not converge; the model is \
         too close to non-stationary"
            .into(),
    )
}

/// The JSON form of the state space's matrices and vectors: a matrix is an array of its rows,
/// a vector a flat array, as in the report and the OpenAPI schema.
mod json {
    pub(super) mod matrix {
        use nalgebra::DMatrix;
        use serde::de::Error;
        use serde::ser::SerializeSeq;
        use serde::{Deserialize, Deserializer, Serializer};

        pub(crate) fn serialize<S: Serializer>(m: &DMatrix<f64>, s: S) -> Result<S::Ok, S::Error> {
            let mut seq = s.serialize_seq(Some(m.nrows()))?;
            for row in m.row_iter() {
                seq.serialize_element(&row.iter().collect::<Vec<_>>())?;
            }
            seq.end()
        }

        #[derive(Deserialize)]
        #[serde(transparent)]
        struct Row(Vec<f64>);

        pub(crate) fn deserialize<'de, D: Deserializer<'de>>(
            d: D,
        ) -> Result<DMatrix<f64>, D::Error> {
            let rows = Vec::<Row>::deserialize(d)?;
            let ncols = rows.first().map_or(0, |r| r.0.len());
            if rows.iter().any(|r| r.0.len() != ncols) {
                return Err(D::Error::custom("matrix rows have different lengths"));
            }
            Ok(DMatrix::from_fn(rows.len(), ncols, |i, j| rows[i].0[j]))
        }
    }

    pub(super) mod vector {
        use nalgebra::DVector;
        use serde::{Deserialize, Deserializer, Serializer};

        pub(crate) fn serialize<S: Serializer>(v: &DVector<f64>, s: S) -> Result<S::Ok, S::Error> {
            s.collect_seq(v.iter())
        }

        pub(crate) fn deserialize<'de, D: Deserializer<'de>>(
            d: D,
        ) -> Result<DVector<f64>, D::Error> {
            Vec::<f64>::deserialize(d).map(DVector::from_vec)
        }
    }
}
