//! Seeded, reproducible generators of synthetic tweezer traces for demos, tests and benchmarks.
//!
//! Three generators:
//! - [`simulate_arma`]: a zero-mean ARMA(p, q) series in the "+" MA convention of
//!   [`ArmaModel`](crate::analysis::ArmaModel),
//!   `x(k) = sum_i phi_i x(k-i) + a(k) + sum_j theta_j a(k-j)`, `a(k) ~ N(0, sigma2)`.
//! - [`simulate_bead`]: a physical trace of a bead in a harmonic optical trap, as a QPD + DAQ
//!   would record it: overdamped Brownian motion (an Ornstein-Uhlenbeck process, optionally
//!   averaged over each sample interval by the detector), plus slow drift (a random walk and a
//!   1/f-like component) and white detector noise. [`paper_preset`] sets it up to resemble the
//!   record of Wang et al. 2014 (see `docs/method.md`).
//! - [`simulate_calibration_trace`]: a point-sampled (aliased) trapped bead in volts, with
//!   an optional photodiode filter, the truth for trap calibration.
//!
//! # References
//! - D. T. Gillespie, "Exact numerical simulation of the Ornstein-Uhlenbeck process and its
//!   integral", Phys. Rev. E 54, 2084 (1996): exact one-step update of an OU process and the
//!   joint Gaussian law of its end point and its time integral over a step.
//! - S. F. Norrelykke, H. Flyvbjerg, "Harmonic oscillator in heat bath: exact simulation of
//!   time-lapse-recorded data ...", Phys. Rev. E 83, 041103 (2011): the same for recorded
//!   (time-averaged) positions; the overdamped limit is used here.
//! - K. Berg-Sorensen, H. Flyvbjerg, "Power spectrum analysis for optical tweezers",
//!   Rev. Sci. Instrum. 75, 594 (2004): Stokes drag `gamma = 6 pi eta r`, corner frequency
//!   `f_c = kappa / (2 pi gamma)`, equipartition variance `kT / kappa`.
//! - A. van der Ziel, "On the noise spectra of semi-conductor noise and of flicker effect",
//!   Physica 16, 359 (1950); M. S. Keshner, "1/f noise", Proc. IEEE 70, 212 (1982): a
//!   superposition of relaxation (Lorentzian) processes with relaxation rates spread uniformly
//!   in log frequency has a 1/f spectrum between the slowest and fastest rate.
//! - J. A. Barnes et al., "Characterization of frequency stability", IEEE Trans. Instrum.
//!   Meas. IM-20, 105 (1971): Allan variance `2 ln 2 h_-1` of flicker noise with one-sided
//!   spectrum `h_-1 / f`, `q tau / 3` of a random walk with diffusion `q`.
//!
//! # Random streams and reproducibility
//! Every random component draws from its own ChaCha8 generator. All generators share one
//! 256-bit key, expanded from the `u64` seed by SplitMix64 (Steele, Lea, Flood 2014; four
//! consecutive outputs, little-endian), and differ in the ChaCha stream number (the 64-bit
//! nonce), which is the component's fixed id:
//!
//! | stream | component |
//! |---|---|
//! | 1 | ARMA innovations `a(k)` ([`simulate_arma`]) |
//! | 2 | bead thermal motion (1 normal per sample, 2 with detector averaging, +1 at the start) |
//! | 3 | white detector noise |
//! | 4 | random-walk drift |
//! | 16 + j | j-th OU term of the 1/f drift (j = 0 is the slowest) |
//!
//! Switching a component on or off, or changing its amplitude, therefore leaves every other
//! component's samples bit-identical, and a new component only needs a new stream id; the
//! length of a trace does not change its first samples either. Normal deviates come from
//! `rand_distr::StandardNormal` (a ziggurat using one `u64` per draw almost always). The ChaCha
//! output is fixed by the cipher (test vectors); the normal transform is value-stable within
//! `rand_distr` 0.6. Traces are bit-identical across runs for a given build; across platforms
//! the only possible differences come from the platform's `exp` (used for the coefficients and
//! in the ziggurat's rare wedge test), which may differ in the last bit.
//!
//! # Complexity and memory
//! O(N) time with O(1) work per sample and component (the cost is the normal draws: one per
//! sample for an ARMA series; for a bead trace 2 for the averaged thermal motion (1 without
//! averaging), 1 each for the random walk and the detector noise, and K for the flicker
//! terms, 9 in all for [`paper_preset`]); memory is the output buffer (N f64), a fixed 16 KiB of scratch
//! and about 2.3 KiB of generator state per component. No other N-sized buffer.

mod arma;
mod bead;
mod calibration;
mod ou;
mod preset;
mod streams;

pub use arma::simulate_arma;
pub use bead::{BOLTZMANN_J_PER_K, BeadParams, Output, simulate_bead};
pub use calibration::{CalibrationTrace, simulate_calibration_trace};
pub use preset::{paper_preset, paper_preset_with};
