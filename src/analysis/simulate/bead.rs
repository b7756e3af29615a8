//! A trapped bead as a QPD + DAQ records it: thermal motion + slow drift + detector noise.
//!
//! Components, each added into the one output buffer (nm, optionally volts):
//! 1. Thermal motion of an overdamped bead in a harmonic trap: an Ornstein-Uhlenbeck process
//!    with drag `gamma = 6 pi eta r` (Stokes), relaxation time `tau_c = gamma / kappa`, corner
//!    frequency `f_c = kappa / (2 pi gamma)` and variance `k_B T / kappa` (equipartition),
//!    simulated exactly at the sample interval (Gillespie 1996) from a stationary start.
//!    With `detector_averaging` the recorded sample is the mean position over the sample
//!    interval, drawn exactly from the joint Gaussian of the OU end point and its integral
//!    (Gillespie 1996; Norrelykke & Flyvbjerg 2011, overdamped limit). The recorded series is
//!    then exactly ARMA(1,1) with `phi = exp(-dt/tau_c)` and a positive ("+") MA coefficient,
//!    variance `(k_B T/kappa) 2 (u - 1 + e^-u) / u^2` and lag-1 autocorrelation
//!    `(1 - e^-u)^2 / (2 (u - 1 + e^-u))`, `u = dt / tau_c`.
//! 2. Random-walk drift, `w(0) = 0`, increments N(0, q dt).
//! 3. 1/f-like drift: a sum of K independent stationary OU processes with corner frequencies
//!    spaced evenly in log frequency from `drift_flicker_low_hz` to `drift_flicker_high_hz`
//!    (at most a decade apart) and equal variance each (van der Ziel 1950; Keshner 1982).
//!    With spacing ratio `r`, the sum's one-sided spectrum is `h / f` between the corners with
//!    `h = v / ln r` for per-term variance `v`. At one term per decade the spectrum ripples by
//!    +-5 % and the Allan deviation by +-1.2 % about the ideal 1/f values (half-decade spacing
//!    would give 0.3 % at twice the cost; one decade was chosen for speed).
//!    `v` is set so that the Allan deviation (of tau-averaged positions) inside the band is
//!    `drift_flicker_nm`: `sigma^2 = 2 ln 2 h` (Barnes et al. 1971).
//! 4. White Gaussian detector noise.
//!
//! The drift terms are point-sampled: over one sample interval they change by a fraction
//! `dt / tau` of their correlation time, so averaging them would change nothing measurable.
//! Streams per component are listed in the parent module. The loop runs over blocks of 1024
//! samples, component by component, so each component's recursion is a tight loop over data
//! in cache. O(N (K + 4)) normal draws; memory is the output buffer, 16 KiB of scratch and
//! O(K) generator state.

use serde::{Deserialize, Serialize};

use super::ou::{AveragedOu, PointOu, RandomWalk};
use super::streams::{
    BEAD_THERMAL, DETECTOR_NOISE, DRIFT_FLICKER_BASE, DRIFT_RANDOM_WALK, NormalStream,
};
use crate::analysis::AnalysisError;

/// Boltzmann constant in J/K (exact in the 2019 SI).
pub const BOLTZMANN_J_PER_K: f64 = 1.380_649e-23;

/// Largest number of OU terms in the 1/f drift (one per decade: a band of 63 decades).
const MAX_FLICKER_TERMS: usize = 64;

/// Unit of the simulated samples.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "unit", rename_all = "snake_case")]
pub enum Output {
    /// Displacement in nanometres.
    #[default]
    Nm,
    /// Detector voltage: displacement divided by the calibration factor `nm_per_v` (nm/V, > 0).
    Volts {
        /// Calibration factor in nm per volt.
        nm_per_v: f64,
    },
}

/// Parameters of [`simulate_bead`]. Every field has a unit; see [`BeadParams::default`] for a
/// plausible lab setting and [`paper_preset`](super::paper_preset) for the paper's record.
///
/// Deserialising fills missing fields from the default; unknown fields are rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BeadParams {
    /// Sample rate of the DAQ in Hz (> 0); the sample interval is `dt = 1 / rate_hz`.
    pub rate_hz: f64,
    /// Number of samples to generate.
    pub samples: usize,
    /// Bead radius in metres (> 0); a 1 um bead has radius 0.5e-6 m.
    pub bead_radius_m: f64,
    /// Dynamic viscosity of the medium in Pa s (> 0); water is 0.89e-3 at 25 degC.
    pub viscosity_pa_s: f64,
    /// Absolute temperature in K (> 0).
    pub temperature_k: f64,
    /// Trap stiffness kappa in N/m (> 0); 1e-5 N/m = 0.01 pN/nm.
    pub stiffness_n_per_m: f64,
    /// If true, each sample is the mean bead position over its sample interval (the detector
    /// or DAQ integrates); if false, the position at the sampling instant.
    pub detector_averaging: bool,
    /// Diffusion coefficient q of the random-walk drift in nm^2/s (>= 0): the drift's
    /// increment over a time t has variance q t; its Allan variance is q tau / 3. 0 = off.
    pub drift_random_walk_nm2_per_s: f64,
    /// Level of the 1/f drift in nm (>= 0), given as the Allan deviation it produces for
    /// averaging times well inside its band (its flicker floor); one-sided spectrum
    /// `h / f` with `h = drift_flicker_nm^2 / (2 ln 2)` nm^2. 0 = off.
    pub drift_flicker_nm: f64,
    /// Lowest corner frequency of the 1/f drift in Hz (> 0): below it the spectrum flattens.
    pub drift_flicker_low_hz: f64,
    /// Highest corner frequency of the 1/f drift in Hz (> low): above it the spectrum falls
    /// as 1/f^2. The flat Allan floor holds for roughly
    /// `3 / (2 pi high) < tau < 1 / (3 * 2 pi low)`, a few per cent low near the edges.
    pub drift_flicker_high_hz: f64,
    /// White detector (electronic, shot) noise in nm rms (>= 0), independent per sample.
    pub detector_noise_nm: f64,
    /// Unit of the returned samples.
    pub output: Output,
    /// Seed of all random streams.
    pub seed: u64,
}

impl Default for BeadParams {
    /// A plausible lab setting: a 1 um polystyrene bead in water at 25 degC in a
    /// 0.05 pN/nm trap (f_c ~ 950 Hz, thermal rms ~ 9 nm), recorded at 100 kHz for 1 s by a
    /// QPD whose DAQ averages each sample, with 1 nm rms detector noise, a 0.3 nm flicker
    /// floor over 0.01-100 Hz and a 0.05 nm^2/s random walk, in nm, seed 1.
    fn default() -> Self {
        Self {
            rate_hz: 100_000.0,
            samples: 100_000,
            bead_radius_m: 0.5e-6,
            viscosity_pa_s: 0.89e-3,
            temperature_k: 298.15,
            stiffness_n_per_m: 5e-5,
            detector_averaging: true,
            drift_random_walk_nm2_per_s: 0.05,
            drift_flicker_nm: 0.3,
            drift_flicker_low_hz: 0.01,
            drift_flicker_high_hz: 100.0,
            detector_noise_nm: 1.0,
            output: Output::Nm,
            seed: 1,
        }
    }
}

impl BeadParams {
    /// Stokes drag `gamma = 6 pi eta r` in N s/m.
    pub fn drag_n_s_per_m(&self) -> f64 {
        6.0 * std::f64::consts::PI * self.viscosity_pa_s * self.bead_radius_m
    }

    /// Corner frequency `f_c = kappa / (2 pi gamma)` in Hz.
    pub fn corner_frequency_hz(&self) -> f64 {
        self.stiffness_n_per_m / (2.0 * std::f64::consts::PI * self.drag_n_s_per_m())
    }

    /// Equipartition variance of the bead position `k_B T / kappa` in nm^2 (before any
    /// detector averaging).
    pub fn thermal_variance_nm2(&self) -> f64 {
        BOLTZMANN_J_PER_K * self.temperature_k / self.stiffness_n_per_m * 1e18
    }
}

/// Simulate the recorded trace of a trapped bead (see the module doc for the model).
///
/// Returns `params.samples` values in nm, or in volts (nm / `nm_per_v`) with
/// [`Output::Volts`]. Deterministic for a given `params.seed`. Errors name the first invalid
/// parameter (non-finite, non-positive where a positive value is required, an empty flicker
/// band, or a length that cannot be allocated).
pub fn simulate_bead(params: &BeadParams) -> Result<Vec<f64>, AnalysisError> {
    let plan = Plan::new(params)?;
    let n = params.samples;
    let mut out = Vec::new();
    out.try_reserve_exact(n)
        .map_err(|e| invalid("samples", format!("cannot allocate {n} samples: {e}")))?;

    let seed = params.seed;
    let mut thermal_normals = NormalStream::new(seed, BEAD_THERMAL);
    let mut thermal = if params.detector_averaging {
        Thermal::Averaged(AveragedOu::new(
            plan.thermal_variance_nm2,
            plan.u,
            &mut thermal_normals,
        ))
    } else {
        Thermal::Point(PointOu::new(
            plan.thermal_variance_nm2,
            plan.u,
            &mut thermal_normals,
        ))
    };
    let mut walk = (plan.walk_increment_variance_nm2 > 0.0).then(|| {
        (
            RandomWalk::new(plan.walk_increment_variance_nm2),
            NormalStream::new(seed, DRIFT_RANDOM_WALK),
        )
    });
    let mut flicker: Vec<(PointOu, NormalStream)> = plan
        .flicker_u
        .iter()
        .zip(0u64..)
        .map(|(&u, j)| {
            let mut normals = NormalStream::new(seed, DRIFT_FLICKER_BASE + j);
            let ou = PointOu::new(plan.flicker_term_variance_nm2, u, &mut normals);
            (ou, normals)
        })
        .collect();
    let mut detector = (plan.detector_sd_nm > 0.0)
        .then(|| (plan.detector_sd_nm, NormalStream::new(seed, DETECTOR_NOISE)));

    // Block by block, component by component: each component's loop is a tight recursion
    // over a block that stays in cache; the scratch is fixed-size, not N-sized.
    let mut z = vec![0.0; 2 * BLOCK];
    let mut done = 0;
    while done < n {
        let len = BLOCK.min(n - done);
        match &mut thermal {
            Thermal::Averaged(ou) => ou.push_to(&mut out, &mut z[..2 * len], &mut thermal_normals),
            Thermal::Point(ou) => {
                out.resize(done + len, 0.0);
                ou.add_to(&mut out[done..], &mut z[..len], &mut thermal_normals);
            }
        }
        let block = &mut out[done..];
        if let Some((w, normals)) = &mut walk {
            w.add_to(block, &mut z[..len], normals);
        }
        for (ou, normals) in &mut flicker {
            ou.add_to(block, &mut z[..len], normals);
        }
        if let Some((sd, normals)) = &mut detector {
            normals.fill(&mut z[..len]);
            for (o, &z) in block.iter_mut().zip(z.iter()) {
                *o += *sd * z;
            }
        }
        if plan.scale != 1.0 {
            for o in block.iter_mut() {
                *o *= plan.scale;
            }
        }
        done += len;
    }
    Ok(out)
}

/// Samples per block of the generation loop.
const BLOCK: usize = 1024;

/// The bead's thermal motion, point-sampled or averaged by the detector.
enum Thermal {
    Point(PointOu),
    Averaged(AveragedOu),
}

/// Validated parameters turned into the numbers the generators need.
struct Plan {
    thermal_variance_nm2: f64,
    /// `dt / tau_c` of the thermal motion.
    u: f64,
    walk_increment_variance_nm2: f64,
    flicker_term_variance_nm2: f64,
    /// `dt / tau_j` of each flicker term, slowest first.
    flicker_u: Vec<f64>,
    detector_sd_nm: f64,
    scale: f64,
}

impl Plan {
    fn new(p: &BeadParams) -> Result<Self, AnalysisError> {
        positive("rate_hz", p.rate_hz)?;
        positive("bead_radius_m", p.bead_radius_m)?;
        positive("viscosity_pa_s", p.viscosity_pa_s)?;
        positive("temperature_k", p.temperature_k)?;
        positive("stiffness_n_per_m", p.stiffness_n_per_m)?;
        non_negative("drift_random_walk_nm2_per_s", p.drift_random_walk_nm2_per_s)?;
        non_negative("drift_flicker_nm", p.drift_flicker_nm)?;
        non_negative("detector_noise_nm", p.detector_noise_nm)?;
        let scale = match p.output {
            Output::Nm => 1.0,
            Output::Volts { nm_per_v } => {
                positive("nm_per_v", nm_per_v)?;
                1.0 / nm_per_v
            }
        };

        let dt = 1.0 / p.rate_hz;
        let u = dt * p.stiffness_n_per_m / p.drag_n_s_per_m();
        let thermal_variance_nm2 = p.thermal_variance_nm2();
        if !(u.is_finite() && u > 0.0 && thermal_variance_nm2.is_finite()) {
            return Err(invalid(
                "stiffness_n_per_m",
                format!(
                    "with these parameters dt/tau_c = {u} and k_B T/kappa = \
                     {thermal_variance_nm2} nm^2; both must be finite and positive"
                ),
            ));
        }

        let (flicker_term_variance_nm2, flicker_u) = if p.drift_flicker_nm > 0.0 {
            flicker_terms(p, dt)?
        } else {
            (0.0, Vec::new())
        };

        Ok(Self {
            thermal_variance_nm2,
            u,
            walk_increment_variance_nm2: p.drift_random_walk_nm2_per_s * dt,
            flicker_term_variance_nm2,
            flicker_u,
            detector_sd_nm: p.detector_noise_nm,
            scale,
        })
    }
}

/// Per-term variance and `dt / tau_j` of the 1/f drift's OU terms.
fn flicker_terms(p: &BeadParams, dt: f64) -> Result<(f64, Vec<f64>), AnalysisError> {
    positive("drift_flicker_low_hz", p.drift_flicker_low_hz)?;
    positive("drift_flicker_high_hz", p.drift_flicker_high_hz)?;
    let (low, high) = (p.drift_flicker_low_hz, p.drift_flicker_high_hz);
    if high <= low {
        return Err(invalid(
            "drift_flicker_high_hz",
            format!("must exceed drift_flicker_low_hz ({high} <= {low})"),
        ));
    }
    // At most a decade between neighbouring corners keeps the ripple at +-5 %.
    let decades = (high / low).log10();
    let gaps = decades.ceil().max(1.0);
    if gaps >= MAX_FLICKER_TERMS as f64 {
        return Err(invalid(
            "drift_flicker_high_hz",
            format!(
                "the band {low}-{high} Hz spans {decades:.1} decades; at most {} are supported",
                MAX_FLICKER_TERMS - 1
            ),
        ));
    }
    let gaps = gaps as usize;
    let ln_ratio = (high / low).ln() / gaps as f64;
    let h = p.drift_flicker_nm.powi(2) / (2.0 * std::f64::consts::LN_2);
    let term_variance = h * ln_ratio;
    let two_pi_dt = 2.0 * std::f64::consts::PI * dt;
    let u = (0..=gaps)
        .map(|j| two_pi_dt * low * (ln_ratio * j as f64).exp())
        .collect();
    Ok((term_variance, u))
}

fn invalid(name: &'static str, reason: String) -> AnalysisError {
    AnalysisError::InvalidOption { name, reason }
}

fn positive(name: &'static str, v: f64) -> Result<(), AnalysisError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(name, format!("must be finite and > 0, got {v}")))
    }
}

fn non_negative(name: &'static str, v: f64) -> Result<(), AnalysisError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(name, format!("must be finite and >= 0, got {v}")))
    }
}
