//! A calibration trace with known truth: a bead in a harmonic trap, point-sampled by the
//! DAQ (so aliased), optionally seen through a photodiode filter, recorded in volts.
//!
//! The position is the exactly discretised Ornstein-Uhlenbeck process of [`super::ou`]
//! (Gillespie 1996), stationary variance `k_B T / kappa`, relaxation time `gamma / kappa`;
//! its spectrum is exactly the aliased Lorentzian (Berg-Sorensen & Flyvbjerg 2004, eq. 29).
//! The diode filter `g(f) = alpha^2 + (1 - alpha^2) / (1 + (f/f_diode)^2)` (Berg-Sorensen
//! et al. 2003) is applied to the record's DFT as the amplitude factor `sqrt(g(f_k))` (a
//! zero-phase filter whose power response is g at every DFT frequency; circular over the
//! record), so the recorded spectrum is the aliased Lorentzian times g, the model that
//! [`crate::analysis::calibration`] fits. Volts are nanometres over `nm_per_v`.
//!
//! Randomness: stream 2 of the seed (the bead's thermal motion, as in [`super::bead`]).
//! O(N) without the filter; with it one forward and one inverse real FFT of length N,
//! O(N log N) time and O(N) extra memory.

use realfft::RealFftPlanner;

use super::bead::BOLTZMANN_J_PER_K;
use super::ou::PointOu;
use super::streams::NormalStream;

/// The trap, the medium and the detector of a simulated calibration trace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationTrace {
    pub rate_hz: f64,
    /// Trap stiffness, pN/nm.
    pub kappa_pn_per_nm: f64,
    /// Drag coefficient, kg/s.
    pub gamma_kg_per_s: f64,
    pub temperature_k: f64,
    /// Detector sensitivity, nm/V.
    pub nm_per_v: f64,
    /// `(f_diode, alpha)` of the photodiode, or none.
    pub diode: Option<(f64, f64)>,
}

impl CalibrationTrace {
    /// Corner frequency `kappa / (2 pi gamma)`, Hz.
    pub fn fc_hz(&self) -> f64 {
        self.kappa_pn_per_nm * 1e-3 / (std::f64::consts::TAU * self.gamma_kg_per_s)
    }

    /// Diffusion coefficient of the recorded signal, `k_B T / gamma` in V^2/s.
    pub fn diffusion_v2_per_s(&self) -> f64 {
        BOLTZMANN_J_PER_K * self.temperature_k / self.gamma_kg_per_s * 1e18
            / (self.nm_per_v * self.nm_per_v)
    }

    /// Position variance `k_B T / kappa`, nm^2.
    pub fn variance_nm2(&self) -> f64 {
        BOLTZMANN_J_PER_K * self.temperature_k / (self.kappa_pn_per_nm * 1e-3) * 1e18
    }
}

/// `n` samples (volts) of the trace of `p` (module doc).
pub fn simulate_calibration_trace(p: &CalibrationTrace, n: usize, seed: u64) -> Vec<f64> {
    let mut normals = NormalStream::new(seed, 2);
    let u = (1.0 / p.rate_hz) / (p.gamma_kg_per_s / (p.kappa_pn_per_nm * 1e-3));
    let mut ou = PointOu::new(p.variance_nm2(), u, &mut normals);
    let mut out = vec![0.0; n];
    let mut scratch = vec![0.0; n.min(1 << 14)];
    for chunk in out.chunks_mut(1 << 14) {
        let len = chunk.len();
        ou.add_to(chunk, &mut scratch[..len], &mut normals);
    }
    let scale = 1.0 / p.nm_per_v;
    out.iter_mut().for_each(|x| *x *= scale);
    if let Some((f_diode, alpha)) = p.diode
        && n >= 2
    {
        let mut planner = RealFftPlanner::<f64>::new();
        let forward = planner.plan_fft_forward(n);
        let inverse = planner.plan_fft_inverse(n);
        let mut spectrum = forward.make_output_vec();
        // Lengths come from the plans, so the transforms cannot fail.
        forward
            .process(&mut out, &mut spectrum)
            .expect("buffers made by the plan");
        let df = p.rate_hz / n as f64;
        for (k, c) in spectrum.iter_mut().enumerate() {
            let x2 = (k as f64 * df / f_diode).powi(2);
            let g = alpha * alpha + (1.0 - alpha * alpha) / (1.0 + x2);
            *c *= g.sqrt() / n as f64;
        }
        // The inverse needs a real DC (and Nyquist) bin; rounding may leave a tiny
        // imaginary part.
        spectrum[0].im = 0.0;
        if n.is_multiple_of(2) {
            spectrum[n / 2].im = 0.0;
        }
        inverse
            .process(&mut spectrum, &mut out)
            .expect("buffers made by the plan");
    }
    out
}
