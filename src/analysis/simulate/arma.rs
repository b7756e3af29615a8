//! Simulation of a zero-mean ARMA(p, q) series in the "+" MA convention.
//!
//! `x(k) = sum_{i=1..p} phi_i x(k-i) + a(k) + sum_{j=1..q} theta_j a(k-j)`,
//! `a(k) ~ N(0, sigma2)` i.i.d. from ChaCha stream 1 (see the parent module). The recursion
//! starts from zero history (`x = a = 0` before the first step; run as the equivalent
//! state-space recursion, see the code) and the first `burn_in`
//! values are discarded, so the transient decays like the largest AR root modulus to the power
//! `burn_in`.
//!
//! Stationarity of the AR part is checked by the step-down (reverse Levinson-Durbin)
//! recursion: the AR polynomial `1 - phi_1 z - ... - phi_p z^p` has all roots outside the
//! unit circle iff every reflection coefficient `k_m` satisfies `|k_m| < 1` (the Schur-Cohn
//! or step-down test; Percival & Walden, *Spectral Analysis for Physical Applications*, 1993,
//! ch. 9), with
//! `k_m = phi_{m,m}`, `phi_{m-1,i} = (phi_{m,i} + k_m phi_{m,m-i}) / (1 - k_m^2)`.
//! (A public `analysis::ar::is_stationary` belongs to the AR module; this check is private.)
//!
//! O((n + burn_in) max(p, q + 1)) time; memory: the output (n f64) plus a fixed 8 KiB of
//! innovations and O(p + q) state.

use super::streams::{ARMA_INNOVATIONS, NormalStream};
use crate::analysis::{AnalysisError, ArmaModel};

/// Simulate `n` samples of `model` (nm) after discarding `burn_in` samples.
///
/// Deterministic for a given `seed`. The MA part need not be invertible. Errors name the
/// offending parameter: non-finite `phi`/`theta`/`sigma2`, negative `sigma2`, a non-stationary
/// AR part, or a length that cannot be allocated.
///
/// ```
/// use driftlab::analysis::{ArmaModel, simulate::simulate_arma};
/// let m = ArmaModel { phi: vec![0.7358, 0.01263], theta: vec![0.1592], sigma2: 66.5 };
/// let x = simulate_arma(&m, 1000, 42, 500).unwrap();
/// assert_eq!(x.len(), 1000);
/// ```
pub fn simulate_arma(
    model: &ArmaModel,
    n: usize,
    seed: u64,
    burn_in: usize,
) -> Result<Vec<f64>, AnalysisError> {
    validate(model)?;
    let total = n.checked_add(burn_in).ok_or(AnalysisError::InvalidOption {
        name: "burn_in",
        reason: format!("n + burn_in overflows ({n} + {burn_in})"),
    })?;
    let mut out = Vec::new();
    out.try_reserve_exact(n)
        .map_err(|e| AnalysisError::InvalidOption {
            name: "n",
            reason: format!("cannot allocate {n} samples: {e}"),
        })?;

    // The "Harvey form" state space of docs/method.md (A. C. Harvey, *Forecasting, Structural Time
    // Series Models and the Kalman Filter*, 1989): with r = max(p, q + 1), phi_i = 0 for i > p,
    // theta_0 = 1 and theta_j = 0 for j > q,
    //   s_i(k) = phi_{i+1} x(k-1) + s_{i+1}(k-1) + theta_i a(k),  x(k) = s_0(k),
    // updated in place from i = 0 upwards: O(r) per sample, no shifting of histories.
    let r = model.p().max(model.q() + 1);
    let mut phi = vec![0.0; r];
    phi[..model.p()].copy_from_slice(&model.phi);
    let mut loading = vec![0.0; r];
    loading[0] = 1.0;
    loading[1..=model.q()].copy_from_slice(&model.theta);
    let mut state = vec![0.0; r];

    let sd = model.sigma2.sqrt();
    let mut normals = NormalStream::new(seed, ARMA_INNOVATIONS);
    let mut z = vec![0.0; BLOCK];
    let mut k = 0;
    while k < total {
        let len = BLOCK.min(total - k);
        normals.fill(&mut z[..len]);
        for (i, &zi) in z[..len].iter().enumerate() {
            let a = sd * zi;
            let x_prev = state[0];
            for j in 0..r - 1 {
                state[j] = phi[j] * x_prev + state[j + 1] + loading[j] * a;
            }
            state[r - 1] = phi[r - 1] * x_prev + loading[r - 1] * a;
            if k + i >= burn_in {
                out.push(state[0]);
            }
        }
        k += len;
    }
    Ok(out)
}

/// Innovations drawn per block of the recursion.
const BLOCK: usize = 1024;

fn validate(model: &ArmaModel) -> Result<(), AnalysisError> {
    if let Some((i, v)) = model.phi.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(AnalysisError::InvalidOption {
            name: "phi",
            reason: format!("phi_{} = {v} is not finite", i + 1),
        });
    }
    if let Some((j, v)) = model.theta.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(AnalysisError::InvalidOption {
            name: "theta",
            reason: format!("theta_{} = {v} is not finite", j + 1),
        });
    }
    if !(model.sigma2.is_finite() && model.sigma2 >= 0.0) {
        return Err(AnalysisError::InvalidOption {
            name: "sigma2",
            reason: format!(
                "innovation variance must be finite and >= 0, got {}",
                model.sigma2
            ),
        });
    }
    if let Some((m, k)) = first_bad_reflection(&model.phi) {
        return Err(AnalysisError::UnusableModel {
            model: model.name(),
            reason: format!(
                "AR part phi = {:?} is not stationary: reflection coefficient k_{m} = {k} \
                 (stationarity needs |k| < 1 for all)",
                model.phi
            ),
        });
    }
    Ok(())
}

/// The first (from the top order down) reflection coefficient with `|k| >= 1`, if any.
fn first_bad_reflection(phi: &[f64]) -> Option<(usize, f64)> {
    let mut a = phi.to_vec();
    let mut prev = Vec::with_capacity(a.len());
    for m in (1..=a.len()).rev() {
        let k = a[m - 1];
        // NaN (from a near-singular earlier step) counts as failing, too.
        if k.is_nan() || k.abs() >= 1.0 {
            return Some((m, k));
        }
        let denom = 1.0 - k * k;
        prev.clear();
        prev.extend((0..m - 1).map(|j| (a[j] + k * a[m - 2 - j]) / denom));
        a.truncate(m - 1);
        a.copy_from_slice(&prev);
    }
    None
}

#[cfg(test)]
mod tests {
    use super::first_bad_reflection;

    #[test]
    fn reflection_check_matches_root_locations() {
        // AR(1): stationary iff |phi| < 1.
        assert!(first_bad_reflection(&[0.99]).is_none());
        assert!(first_bad_reflection(&[1.0]).is_some());
        // AR(2) triangle: phi2 + phi1 < 1, phi2 - phi1 < 1, |phi2| < 1.
        assert!(first_bad_reflection(&[0.7358, 0.01263]).is_none());
        assert!(first_bad_reflection(&[0.5, 0.6]).is_some()); // phi1 + phi2 > 1: root in (0,1)
        assert!(first_bad_reflection(&[-0.5, 0.6]).is_some()); // phi2 - phi1 > 1
        assert!(first_bad_reflection(&[1.8, -0.9]).is_none()); // complex roots, |z| = 1/sqrt(.9)
        assert!(first_bad_reflection(&[1.8, -1.01]).is_some());
        // (1 - 0.5z)(1 - 1.25z) = 1 - 1.75z + 0.625z^2: one root inside the unit circle.
        assert!(first_bad_reflection(&[1.75, -0.625]).is_some());
        // (1 - 0.5z)(1 - 0.8z)(1 + 0.9z): phi = [0.4, 0.77, -0.36].
        assert!(first_bad_reflection(&[0.4, 0.77, -0.36]).is_none());
        assert!(first_bad_reflection(&[]).is_none());
    }
}
