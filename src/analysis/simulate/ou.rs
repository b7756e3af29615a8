//! Exact one-step updates of the Ornstein-Uhlenbeck process, point-sampled or averaged over
//! the sample interval, and of a random walk.
//!
//! An OU process `dx = -x/tau dt + sqrt(2 s2 / tau) dW` has stationary variance `s2` and
//! autocovariance `s2 exp(-|t|/tau)`. With `u = dt/tau`, `a = exp(-u)`, `b = 1 - a`
//! (Gillespie 1996, Phys. Rev. E 54, 2084; eqs. for the position and its integral):
//! - end point: `x(dt) = a x(0) + xi1`, `Var xi1 = s2 (1 - a^2) = s2 b (2 - b)`;
//! - mean over the step: `(1/dt) int_0^dt x = (b/u) x(0) + xi2 / (u tau)` with
//!   `Var xi2 = s2 tau^2 A(u)`, `A(u) = 2u - 3 + 4a - a^2`, `Cov(xi1, xi2) = s2 tau b^2`.
//!
//! `(xi1, xi2)` is drawn by a 2x2 Cholesky factor. `A(u) ~ 2u^3/3` for small `u` is summed
//! from its Taylor series (coefficients `(-1)^n (4 - 2^n) / n!`, n >= 3) to avoid the
//! cancellation of the closed form; `b` comes from `expm1`. O(1) time and memory per step.

use super::streams::NormalStream;

/// `A(u) = 2u - 3 + 4 e^-u - e^-2u`, accurate for all `u > 0`.
pub(crate) fn integral_variance_factor(u: f64) -> f64 {
    if u >= 0.5 {
        let a = (-u).exp();
        return 2.0 * u - 3.0 + 4.0 * a - a * a;
    }
    // Terms (-1)^n (4 - 2^n) u^n / n!, n >= 3; their ratio is below 2u/n <= 1/3 in size.
    let mut sum = 0.0;
    let mut u_pow_over_fact = u * u * u / 6.0;
    let mut two_pow = 8.0;
    let mut sign = -1.0;
    for n in 3..60 {
        let term = sign * (4.0 - two_pow) * u_pow_over_fact;
        sum += term;
        if term.abs() <= 1e-18 * sum.abs() {
            break;
        }
        let next = f64::from(n + 1);
        u_pow_over_fact *= u / next;
        two_pow *= 2.0;
        sign = -sign;
    }
    sum
}

/// An OU process recorded at instants `k dt` (no averaging).
#[derive(Debug, Clone)]
pub(crate) struct PointOu {
    decay: f64,
    kick: f64,
    state: f64,
}

impl PointOu {
    /// Stationary variance `variance`, step ratio `u = dt/tau > 0`; starts from a stationary
    /// draw taken from `normals`.
    pub(crate) fn new(variance: f64, u: f64, normals: &mut NormalStream) -> Self {
        let sd = variance.sqrt();
        Self {
            decay: (-u).exp(),
            kick: sd * (-(-2.0 * u).exp_m1()).sqrt(),
            state: sd * normals.next(),
        }
    }

    /// Add the next `out.len()` samples to `out`, using `z` (same length) as scratch.
    pub(crate) fn add_to(&mut self, out: &mut [f64], z: &mut [f64], normals: &mut NormalStream) {
        normals.fill(z);
        let (decay, kick) = (self.decay, self.kick);
        let mut x = self.state;
        for (o, &z) in out.iter_mut().zip(z.iter()) {
            *o += x;
            x = decay * x + kick * z;
        }
        self.state = x;
    }
}

/// An OU process recorded as its mean over each sample interval `[k dt, (k+1) dt)`.
#[derive(Debug, Clone)]
pub(crate) struct AveragedOu {
    decay: f64,
    end_kick: f64,
    mean_from_start: f64,
    mean_from_end_kick: f64,
    mean_own_kick: f64,
    /// Position at the start of the next interval (not a recorded quantity).
    start: f64,
}

impl AveragedOu {
    /// Stationary variance `variance` of the underlying position, `u = dt/tau > 0`.
    pub(crate) fn new(variance: f64, u: f64, normals: &mut NormalStream) -> Self {
        let sd = variance.sqrt();
        let b = -(-u).exp_m1();
        let v1 = b * (2.0 - b);
        let cov = b * b;
        let v2 = integral_variance_factor(u);
        let cond = (v2 - cov * cov / v1).max(0.0);
        let z1_loading = if v1 > 0.0 { cov / v1.sqrt() } else { 0.0 };
        Self {
            decay: 1.0 - b,
            end_kick: sd * v1.sqrt(),
            mean_from_start: b / u,
            mean_from_end_kick: sd * z1_loading / u,
            mean_own_kick: sd * cond.sqrt() / u,
            start: sd * normals.next(),
        }
    }

    /// Append the means of the next `z.len() / 2` intervals to `out`; `z` is scratch.
    ///
    /// Each interval takes two deviates in stream order: `z1` (shared by the end point and
    /// the mean) and `z2` (the mean's own part).
    pub(crate) fn push_to(
        &mut self,
        out: &mut Vec<f64>,
        z: &mut [f64],
        normals: &mut NormalStream,
    ) {
        normals.fill(z);
        let mut x = self.start;
        out.extend(z.chunks_exact(2).map(|pair| {
            let (z1, z2) = (pair[0], pair[1]);
            let mean =
                self.mean_from_start * x + self.mean_from_end_kick * z1 + self.mean_own_kick * z2;
            x = self.decay * x + self.end_kick * z1;
            mean
        }));
        self.start = x;
    }
}

/// A random walk started at 0 with increment variance `diffusion * dt` per sample.
#[derive(Debug, Clone)]
pub(crate) struct RandomWalk {
    kick: f64,
    state: f64,
}

impl RandomWalk {
    /// `increment_variance` is the variance of one step.
    pub(crate) fn new(increment_variance: f64) -> Self {
        Self {
            kick: increment_variance.sqrt(),
            state: 0.0,
        }
    }

    /// Add the next `out.len()` samples to `out`, using `z` (same length) as scratch.
    pub(crate) fn add_to(&mut self, out: &mut [f64], z: &mut [f64], normals: &mut NormalStream) {
        normals.fill(z);
        let mut w = self.state;
        for (o, &z) in out.iter_mut().zip(z.iter()) {
            *o += w;
            w += self.kick * z;
        }
        self.state = w;
    }
}

#[cfg(test)]
mod tests {
    use super::integral_variance_factor;

    #[test]
    fn integral_factor_series_and_closed_form_agree_at_the_switch() {
        // Just below the switch the series is used; the closed form is well conditioned there.
        let u: f64 = 0.4999;
        let a = (-u).exp();
        let closed = 2.0 * u - 3.0 + 4.0 * a - a * a;
        assert!((integral_variance_factor(u) - closed).abs() < 1e-14);
    }

    #[test]
    fn integral_factor_small_u_leading_term() {
        let u = 1e-6;
        let rel = integral_variance_factor(u) / (2.0 * u * u * u / 3.0) - 1.0;
        // Next term is -u^4/2, relative -3u/4.
        assert!((rel + 0.75 * u).abs() < 1e-12);
    }
}
