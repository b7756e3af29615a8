//! A [`BeadParams`] preset whose trace has the statistics of the record in Wang et al. 2014.
//!
//! Targets (docs/method.md): 100 kHz, 100 s, variance 188.90 nm^2, lag-1/lag-2 autocorrelation
//! 0.802/0.603 (implied by every model of the paper's Table 1), an ARMA(1,1) near
//! phi = 0.752, theta = +0.144, and an overlapping Allan deviation of 0.7 nm at tau = 1 s.
//!
//! How the values were obtained (closed forms of the components, see `bead.rs`): the drift
//! adds a nearly constant D ~ 4.5 nm^2 to the autocovariance at lags 0-2 (expected values for
//! a demeaned 100-s record). The averaged OU has autocovariance `C_k = C_1 a^(k-1)`, so with
//! V = 188.90 nm^2, `a = (0.603 V - D) / (0.802 V - D) = 0.7443` (u = dt/tau_c = 0.2953, f_c = 4.70 kHz),
//! `k_B T / kappa = C_1 u^2 / (1 - a)^2 = 196.0 nm^2` (recorded, averaged variance
//! 178.1 nm^2), and the white detector noise takes the remaining 6.28 nm^2 (2.51 nm rms).
//! Allan variance at 1 s: the stationary part gives `S(0) / (2 tau) = 0.0133 nm^2` (ADEV 0.115 nm),
//! the random walk `q/3 = 0.0167 nm^2`, and the flicker term the rest of 0.49 nm^2, which
//! with the five-term OU sum over 0.01-100 Hz needs a floor of 0.688 nm.

use super::bead::{BeadParams, Output};

/// Parameters reproducing the statistics of the paper's 100-s, 100-kHz record.
///
/// Expected statistics of the full 1e7-sample trace: variance ~189 nm^2, lag-1 and lag-2
/// autocorrelation ~0.80 and ~0.60 (ARMA(1,1) by moments phi ~ 0.75, theta ~ +0.14), Allan
/// deviation ~0.7 nm at tau = 1 s, corner frequency 4.70 kHz.
///
/// Physical versus fitted values:
/// - physical: the bead radius (0.5 um, the paper's 1 um bead), the temperature
///   (298.15 K, assumed room temperature), 100 kHz and 100 s (the paper's), detector
///   averaging over each sample (a DAQ integrating the QPD signal; it is what gives the
///   positive MA coefficient the paper fits);
/// - fitted to the paper's statistics: the stiffness (2.100e-5 N/m, from the variance), the
///   viscosity (7.54e-5 Pa s, from the corner frequency), the detector noise (2.51 nm rms),
///   the flicker floor (0.688 nm) and the random walk (0.05 nm^2/s, a choice; the flicker
///   term carries most of the 1-s Allan deviation).
///
/// The paper's numbers cannot all hold for a 1 um bead in water: lag-2/lag-1 = 0.75 at
/// 100 kHz implies f_c ~ 4.7 kHz, which in water (eta = 0.89e-3 Pa s, gamma = 8.4e-9 N s/m)
/// needs kappa ~ 2.5e-4 N/m and gives a variance k_B T / kappa ~ 17 nm^2, not 189; with the
/// stiffness set by the variance instead, f_c would be ~400 Hz and the lag-1 autocorrelation
/// ~0.975. The "effective viscosity" here is about 1/12 of water's; a calibration factor
/// (nm/V) off by ~3.4x would be another explanation. The preset reproduces the statistics,
/// not a particular physical trap.
pub fn paper_preset() -> BeadParams {
    paper_preset_with(10_000_000, 2014)
}

/// [`paper_preset`] with another length and seed, e.g. for short demo traces.
///
/// Short records hold less of the slow drift (its lowest corner is 0.01 Hz), so their
/// variance sits slightly below the full record's and their long-tau Allan deviation is noisy.
pub fn paper_preset_with(samples: usize, seed: u64) -> BeadParams {
    BeadParams {
        rate_hz: 100_000.0,
        samples,
        bead_radius_m: 0.5e-6,
        viscosity_pa_s: 7.5432e-5,
        temperature_k: 298.15,
        stiffness_n_per_m: 2.0997e-5,
        detector_averaging: true,
        drift_random_walk_nm2_per_s: 0.05,
        drift_flicker_nm: 0.6879,
        drift_flicker_low_hz: 0.01,
        drift_flicker_high_hz: 100.0,
        detector_noise_nm: 2.506,
        output: Output::Nm,
        seed,
    }
}
