//! Seeded series generators shared by the identification tests and benchmark.
//!
//! Innovations are standard normals from ChaCha8 (rand_distr's ziggurat), so every run of a
//! test sees the same series; the ARMA recursion and burn-in are written out here so the tests
//! do not depend on the crate's own simulator.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// `n` samples of `x_t = sum phi_i x_{t-i} + a_t + sum theta_j a_{t-j}`, `a ~ N(0, sigma2)`,
/// after a burn-in of 5000 samples, from `seed`.
#[allow(dead_code)]
pub fn arma(n: usize, phi: &[f64], theta: &[f64], sigma2: f64, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let sd = sigma2.sqrt();
    let burn = 5000;
    let (p, q) = (phi.len(), theta.len());
    let mut xs = vec![0.0; p.max(1)];
    let mut a_hist = vec![0.0; q.max(1)];
    let mut out = Vec::with_capacity(n);
    for t in 0..n + burn {
        let a: f64 = sd * rng.sample::<f64, _>(StandardNormal);
        let mut v = a;
        for i in 0..p {
            v += phi[i] * xs[i];
        }
        for j in 0..q {
            v += theta[j] * a_hist[j];
        }
        if p > 0 {
            xs.rotate_right(1);
            xs[0] = v;
        }
        if q > 0 {
            a_hist.rotate_right(1);
            a_hist[0] = a;
        }
        if t >= burn {
            out.push(v);
        }
    }
    out
}

/// Subtracts the sample mean.
#[allow(dead_code)]
pub fn demean(x: &mut [f64]) {
    let mean = x.iter().sum::<f64>() / x.len() as f64;
    for v in x {
        *v -= mean;
    }
}
