//! From the fitted corner frequency and diffusion coefficient to the trap's physics: the
//! viscosity of water, Stokes drag with the optional Faxen correction, the stiffness, and the
//! displacement and force sensitivities, with propagated standard errors.
//!
//! References:
//! - Viscosity of water at 0.1 MPa: J. Kestin, M. Sokolov, W. A. Wakeham, "Viscosity of
//!   liquid water in the range -8 C to 150 C", J. Phys. Chem. Ref. Data 7, 941 (1978), eq. 7
//!   (as in the CRC Handbook): `log10(eta(T) / eta(20 C)) = (20 - T) / (T + 96)
//!   (1.2364 - 1.37e-3 (20 - T) + 5.7e-6 (20 - T)^2)`, `eta(20 C) = 1.002 mPa s`, T in C.
//!   Accepted for 0-100 C (within 0.1 % of IAPWS 2008 at 25 and 40 C, see the tests).
//! - Stokes drag `gamma0 = 3 pi eta d`; Faxen's correction for motion parallel to a wall at
//!   distance `h` (surface to bead centre), `r = d/2`:
//!   `gamma = gamma0 / (1 - 9/16 (r/h) + 1/8 (r/h)^3 - 45/256 (r/h)^4 - 1/16 (r/h)^5)`
//!   (E. Schaffer, S. F. Norrelykke, J. Howard, Langmuir 23, 3654 (2007), eq. 2).
//! - K. Berg-Sorensen, H. Flyvbjerg, Rev. Sci. Instrum. 75, 594 (2004): `kappa = 2 pi gamma
//!   fc`, `D_phys = k_B T / gamma`; the displacement sensitivity `Rd = sqrt(D_phys / D_volts)`
//!   and the force sensitivity `Rf = Rd kappa`.
//!
//! Errors: first-order propagation from the fit's covariance of `(fc, D)`; the bead
//! diameter, temperature and viscosity are taken as exact. O(1).

use serde::{Deserialize, Serialize};

use crate::analysis::simulate::BOLTZMANN_J_PER_K;

/// Zero Celsius in kelvin.
pub const ZERO_CELSIUS_K: f64 = 273.15;

/// Viscosity of water at `temperature_c` (Kestin et al. 1978), Pa s.
pub fn water_viscosity_pa_s(temperature_c: f64) -> f64 {
    let dt = 20.0 - temperature_c;
    let log_ratio = dt / (temperature_c + 96.0) * (1.2364 - 1.37e-3 * dt + 5.7e-6 * dt * dt);
    1.002e-3 * 10f64.powf(log_ratio)
}

/// Faxen's factor `gamma / gamma0` at centre distance `height` from a wall, for a bead of
/// `radius` (same units; `height > radius`).
pub fn faxen_factor(radius: f64, height: f64) -> f64 {
    let x = radius / height;
    1.0 / (1.0 - 9.0 / 16.0 * x + x.powi(3) / 8.0 - 45.0 / 256.0 * x.powi(4) - x.powi(5) / 16.0)
}

/// The trap's physics from a fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Physics {
    /// Viscosity used, Pa s.
    pub viscosity_pa_s: f64,
    /// Drag coefficient (with Faxen's factor when a distance was given), kg/s.
    pub gamma_kg_per_s: f64,
    /// Thermal energy `k_B T`, J.
    pub kt_j: f64,
    /// `D_phys = k_B T / gamma`, um^2/s.
    pub diffusion_um2_per_s: f64,
    /// Trap stiffness `2 pi gamma fc`, pN/nm.
    pub kappa_pn_per_nm: f64,
    pub kappa_std_error: f64,
}

/// The sensitivities of a volt trace.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Sensitivity {
    /// Displacement sensitivity `sqrt(D_phys / D_volts)`, um/V.
    pub rd_um_per_v: f64,
    pub rd_std_error: f64,
    /// Force sensitivity `Rd kappa`, pN/V.
    pub rf_pn_per_v: f64,
    pub rf_std_error: f64,
}

/// Physics from `fc` (Hz, standard error `fc_se`), the bead and the medium.
pub fn physics(
    fc: f64,
    fc_se: f64,
    bead_diameter_um: f64,
    temperature_c: f64,
    viscosity_pa_s: f64,
    distance_to_surface_um: Option<f64>,
) -> Physics {
    let d = bead_diameter_um * 1e-6;
    let mut gamma = 3.0 * std::f64::consts::PI * viscosity_pa_s * d;
    if let Some(h) = distance_to_surface_um {
        gamma *= faxen_factor(bead_diameter_um / 2.0, h);
    }
    let kt = BOLTZMANN_J_PER_K * (temperature_c + ZERO_CELSIUS_K);
    // N/m to pN/nm: 1e12 pN / 1e9 nm.
    let kappa = std::f64::consts::TAU * gamma * fc * 1e3;
    Physics {
        viscosity_pa_s,
        gamma_kg_per_s: gamma,
        kt_j: kt,
        diffusion_um2_per_s: kt / gamma * 1e12,
        kappa_pn_per_nm: kappa,
        kappa_std_error: kappa * fc_se / fc,
    }
}

/// Sensitivities from the physics and the fitted `D` in V^2/s; `var_fc`, `var_d`, `cov`
/// are the fit's covariance entries of `(fc, D)`.
pub fn sensitivity(
    physics: &Physics,
    fc: f64,
    d_volts: f64,
    var_fc: f64,
    var_d: f64,
    cov_fc_d: f64,
) -> Sensitivity {
    let rd = (physics.diffusion_um2_per_s / d_volts).sqrt();
    let rd_rel = 0.5 * var_d.sqrt() / d_volts;
    // Rf ~ fc D^(-1/2): relative variance by the delta method.
    let rf_rel2 =
        var_fc / (fc * fc) + var_d / (4.0 * d_volts * d_volts) - cov_fc_d / (fc * d_volts);
    let rf = rd * physics.kappa_pn_per_nm * 1e3;
    Sensitivity {
        rd_um_per_v: rd,
        rd_std_error: rd * rd_rel,
        rf_pn_per_v: rf,
        rf_std_error: rf * rf_rel2.max(0.0).sqrt(),
    }
}
