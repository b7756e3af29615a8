//! The photodiode filter's effect on the Allan variance of a point-sampled trapped bead, as a
//! factor on each point of the Allan-variance fit's model.
//!
//! Why: the fit ([`super::allan_fit`]) models the bead alone, and starting it at
//! `ALLAN_DIODE_TAUS / f_diode` is not enough: with `f_diode` a few times the corner frequency
//! the filter still lowers the Allan variance by about 1 % at the first fitted octave,
//! falling as `1/m`, which biases kappa and D by about one standard error on a 2^18-sample
//! record.
//!
//! Model: the spectrum fit's ([`super::model`]) filter
//! `g(f) = alpha^2 + (1 - alpha^2) / (1 + (f/f_diode)^2)` multiplies the spectrum of the
//! sampled bead (the AR(1) spectrum `(1 - c^2) / (1 - 2c cos 2 pi nu + c^2)` per unit
//! variance, `c = exp(-2 pi fc / fs)`, `nu` in cycles per sample). The change of the
//! autocovariance, `dR(k) = int (g - 1) S e^(2 pi i nu k) d nu`, is short-ranged (and sums to
//! zero, since `g(0) = 1`), so the change of the Allan variance at factor `m`,
//! `dA_m = sum_k w_m(k) dR(k)` with the weights of `A_m = Var(mean of m) - Cov(adjacent
//! means)`, `w_m(k) = ((m - |k|)_+ - (m - |k - m|)_+) / m^2`, needs only its first lags. The
//! factor is `1 + dA_m / A_m`, both per unit variance; it is computed once, at the spectrum
//! fit's `fc`, `f_diode` and `alpha` (it depends on the bead's parameters only through the
//! second order of the fit's small change).
//!
//! Complexity: one real inverse FFT of `L` points (the smallest power of two of at least
//! [`MIN_GRID`] and 16 correlation lengths), then O(correlation length) per factor. `None`
//! when `L` would exceed [`MAX_GRID`].

use realfft::RealFftPlanner;
use realfft::num_complex::Complex;

use super::allan_fit::{AllanDetector, normalised_allan_variance};

/// Fewest frequencies of the grid.
pub const MIN_GRID: usize = 1 << 14;

/// Most frequencies of the grid (a relaxation time of about a million samples).
pub const MAX_GRID: usize = 1 << 24;

/// Where the changed autocovariance is negligible: `exp(-LAGS_IN_DECAYS)` of its scale.
const LAGS_IN_DECAYS: f64 = 30.0;

/// The filter the spectrum fit found, and the bead's corner frequency there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiodeSeen {
    pub f_diode_hz: f64,
    pub alpha: f64,
    pub fc_hz: f64,
}

/// The model factor `1 + dA_m / A_m` of each of `factors` for a trace sampled at `rate_hz`.
pub fn diode_factors(factors: &[usize], rate_hz: f64, diode: &DiodeSeen) -> Option<Vec<f64>> {
    let u = std::f64::consts::TAU * diode.fc_hz / rate_hz;
    let filter_decay = std::f64::consts::TAU * diode.f_diode_hz / rate_hz;
    let lags = (LAGS_IN_DECAYS / u.min(filter_decay)).ceil() as usize + 2;
    let grid = (16 * lags).max(MIN_GRID).checked_next_power_of_two()?;
    if grid > MAX_GRID || !(u.is_finite() && u > 0.0) {
        return None;
    }
    let change = autocovariance_change(grid, u, rate_hz, diode);
    let lags = lags.min(grid / 2);
    Some(
        factors
            .iter()
            .map(|&m| {
                let mi = m as i64;
                let reach = (2 * mi - 1).min(lags as i64);
                let weight = |k: i64| ((mi - k.abs()).max(0) - (mi - (k - mi).abs()).max(0)) as f64;
                let delta: f64 = (-reach..=reach)
                    .map(|k| weight(k) * change[k.unsigned_abs() as usize])
                    .sum::<f64>()
                    / (mi * mi) as f64;
                1.0 + delta / normalised_allan_variance(AllanDetector::Point, m, u)
            })
            .collect(),
    )
}

/// `dR(k)`, `k = 0 .. grid`, per unit variance of the bead, on a grid of `grid` frequencies.
fn autocovariance_change(grid: usize, u: f64, rate_hz: f64, diode: &DiodeSeen) -> Vec<f64> {
    let c = (-u).exp();
    let a2 = diode.alpha * diode.alpha;
    let spectrum: Vec<Complex<f64>> = (0..=grid / 2)
        .map(|j| {
            let nu = j as f64 / grid as f64;
            let bead = (1.0 - c * c) / (1.0 - 2.0 * c * (std::f64::consts::TAU * nu).cos() + c * c);
            let x2 = (nu * rate_hz / diode.f_diode_hz).powi(2);
            let g_minus_one = (1.0 - a2) * (1.0 / (1.0 + x2) - 1.0);
            Complex::new(bead * g_minus_one / grid as f64, 0.0)
        })
        .collect();
    let mut spectrum = spectrum;
    let mut out = vec![0.0; grid];
    let inverse = RealFftPlanner::<f64>::new().plan_fft_inverse(grid);
    // Buffers from the grid's own length, real DC and Nyquist bins: cannot fail.
    inverse
        .process(&mut spectrum, &mut out)
        .expect("buffers sized for the plan");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The filtered bead's Allan variance over the unfiltered one, by the frequency-domain
    /// integral `A_m = int S g |H_m|^2 / 2`, `|H_m|^2 = 4 sin^4(pi nu m) / (m sin pi nu)^2`
    /// (midpoint rule), independent of the lag-domain route.
    fn spectral_ratio(m: usize, rate_hz: f64, d: &DiodeSeen) -> f64 {
        let u = std::f64::consts::TAU * d.fc_hz / rate_hz;
        let c = (-u).exp();
        let n = 1usize << 20;
        let (mut filtered, mut plain) = (0.0, 0.0);
        for i in 0..n {
            let nu = 0.5 * (i as f64 + 0.5) / n as f64;
            let s = (1.0 - c * c) / (1.0 - 2.0 * c * (std::f64::consts::TAU * nu).cos() + c * c);
            let h = (std::f64::consts::PI * nu * m as f64).sin().powi(4)
                / (m as f64 * (std::f64::consts::PI * nu).sin()).powi(2);
            let g = d.alpha * d.alpha
                + (1.0 - d.alpha * d.alpha) / (1.0 + (nu * rate_hz / d.f_diode_hz).powi(2));
            filtered += s * g * h;
            plain += s * h;
        }
        filtered / plain
    }

    #[test]
    fn the_factor_is_the_ratio_of_the_spectral_integrals() {
        let d = DiodeSeen {
            f_diode_hz: 10_000.0,
            alpha: 0.4,
            fc_hz: 950.0,
        };
        let factors = [1usize, 4, 32, 128];
        let fast = diode_factors(&factors, 100_000.0, &d).unwrap();
        for (&m, f) in factors.iter().zip(&fast) {
            let slow = spectral_ratio(m, 100_000.0, &d);
            assert!((f - slow).abs() <= 1e-7, "m {m}: {f} vs {slow}");
        }
        // The filter lowers every point, the short ones most.
        assert!(
            fast.windows(2).all(|w| w[0] < w[1] && w[1] < 1.0),
            "{fast:?}"
        );
    }
}
