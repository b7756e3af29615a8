//! Power-law noise identification at one averaging factor: the exponent `alpha` of
//! `S_y(f) ~ f^alpha` that the confidence interval needs.
//!
//! References:
//! - W. J. Riley and C. A. Greenhall, "Power law noise identification using the lag 1
//!   autocorrelation", Proc. 18th EFTF (2004); NIST SP 1065 sec. 5.6. The series at the
//!   averaging time of interest (phase decimated by `m`, or frequency averaged in
//!   non-overlapping groups of `m`) is differenced `d = 0, 1, ...` times until
//!   `delta = r1 / (1 + r1) < 0.25` or `d = dmax` (2 for the Allan variance), `r1` being the
//!   lag-1 autocorrelation `sum (z_k - zbar)(z_{k+1} - zbar) / sum (z_k - zbar)^2`; then
//!   `p = -round(2 delta) - 2 d` and `alpha = p + 2` for phase data, `alpha = p` for frequency
//!   data. As in allantools' `autocorr_noise_id`, the decimated phase is first freed of a
//!   quadratic and the averaged frequency of a linear least-squares trend.
//! - With fewer than 30 points at this `m` (Stable32's rule), the B1 bias ratio is used
//!   instead (Barnes; D. A. Howe, R. L. Beard, C. A. Greenhall, W. J. Riley, 32nd PTTI
//!   (2000), tables 3-4; SP 1065 sec. 5.6): `B1 = s^2 / sigma_A^2` of the `n` averaged
//!   frequencies, compared with its expectation for each `mu` (the tau-exponent of the Allan
//!   variance) at geometric-mean boundaries, `alpha = -mu - 1`. White and flicker PM (both
//!   `mu = -2`) are then separated, as Stable32 does, by the ratio `R(n)` of the modified to
//!   the overlapping Allan variance (NIST TN 1337, sec. A-6; SP 1065 sec. 5.6). With fewer
//!   than 3 averaged values no identification is possible and `None` is returned.
//!
//! The result is clamped to `-2..=2`, the range the Allan variance (`d = 2`, `alpha > -3`)
//! and its EDF admit.
//!
//! Cost: two passes over the `n = N/m` points of the series at this `m` (trend fit, then the
//! lag-1 sums of the residual and its first two differences kept in O(1) state); memory O(1).
//! Only in the fallback with `mu = -2` (fewer than 30 points, so `m > N/30`) the modified
//! Allan sum costs one O(N) pass.

use super::DataKind;
use super::phase::PhaseStore;
use super::sums::{self, TauSum};

/// Fewest points for the lag-1 autocorrelation method (Riley & Greenhall 2004; Stable32).
pub(crate) const MIN_POINTS_ACF: usize = 30;

/// Largest number of differences for the Allan variance.
const DMAX: usize = 2;

/// Which method produced an identification.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Method {
    /// Lag-1 autocorrelation.
    Lag1Acf,
    /// B1 bias ratio.
    B1,
    /// B1 bias ratio, then the R(n) ratio to separate white from flicker PM.
    B1Rn,
}

/// The identified noise exponent at one averaging factor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct NoiseId {
    /// Integer exponent, clamped to -2..=2.
    pub(crate) alpha: i32,
    /// The method used.
    pub(crate) method: Method,
}

/// Number of points the lag-1 method would see at averaging factor `m`.
pub(crate) fn acf_points(n_phase: usize, kind: DataKind, m: usize) -> usize {
    match kind {
        // Non-overlapping m-averages of the frequency.
        DataKind::Frequency => (n_phase - 1) / m,
        // Phase decimated by m: x_0, x_m, x_2m, ...
        DataKind::Phase => n_phase.div_ceil(m),
    }
}

/// Identifies `alpha` at averaging factor `m`, or `None` when too few points remain.
/// `allan` is this factor's overlapping Allan sum (needed by the R(n) ratio).
pub(crate) fn identify(
    store: &PhaseStore,
    kind: DataKind,
    m: usize,
    allan: &TauSum,
) -> Option<NoiseId> {
    let np = store.len();
    let series = Series::new(store, kind, m);
    if series.len >= MIN_POINTS_ACF {
        let (p, _) = lag1_exponent(&series);
        let alpha = match kind {
            DataKind::Phase => p + 2,
            DataKind::Frequency => p,
        };
        return Some(NoiseId {
            alpha: alpha.clamp(-2, 2),
            method: Method::Lag1Acf,
        });
    }
    let n_avg = (np - 1) / m;
    if n_avg < 3 {
        return None;
    }
    let ratio = b1_ratio(store, m, n_avg);
    let mu = b1_mu(ratio, n_avg as f64);
    if mu != -2 {
        return Some(NoiseId {
            alpha: (-mu - 1).clamp(-2, 2),
            method: Method::B1,
        });
    }
    // White or flicker PM: the B1 ratio cannot tell them apart, R(n) can.
    let alpha = match (sums::modified_sum(store, m), allan.terms) {
        (Some((mod_sum, mod_terms)), t) if t > 0 && allan.sum_sq > 0.0 => {
            let mf = m as f64;
            let mvar = mod_sum / (mf * mf * mod_terms as f64);
            let avar = allan.sum_sq / t as f64;
            rn_alpha(mvar / avar, mf)
        }
        _ => 2,
    };
    Some(NoiseId {
        alpha,
        method: Method::B1Rn,
    })
}

/// White (2) or flicker (1) PM from the measured `R(n) = Mod sigma^2 / sigma^2`, against its
/// expectations `1/m` and `3 ln(256/27) / (2 (1.038 + 3 ln(pi m)))` (NIST TN 1337, table 2,
/// with the measurement bandwidth `f_h = 1/(2 tau0)`), boundary at their geometric mean.
fn rn_alpha(ratio: f64, m: f64) -> i32 {
    let white = 1.0 / m;
    let flicker =
        3.0 * (256.0_f64 / 27.0).ln() / (2.0 * (1.038 + 3.0 * (std::f64::consts::PI * m).ln()));
    if ratio > (white * flicker).sqrt() { 1 } else { 2 }
}

/// The series the lag-1 method works on at averaging factor `m`.
struct Series<'a> {
    store: &'a PhaseStore,
    kind: DataKind,
    m: usize,
    len: usize,
}

impl<'a> Series<'a> {
    fn new(store: &'a PhaseStore, kind: DataKind, m: usize) -> Self {
        let len = acf_points(store.len(), kind, m);
        Self {
            store,
            kind,
            m,
            len,
        }
    }

    #[inline]
    fn get(&self, k: usize) -> f64 {
        match self.kind {
            DataKind::Frequency => self.store.diff(k * self.m, (k + 1) * self.m),
            DataKind::Phase => self.store.at(k * self.m),
        }
    }

    /// Degree of the least-squares trend removed first.
    fn trend_degree(&self) -> usize {
        match self.kind {
            DataKind::Frequency => 1,
            DataKind::Phase => 2,
        }
    }
}

/// `p = -round(2 delta) - 2 d` of the lag-1 algorithm, and the `d` it stopped at.
fn lag1_exponent(series: &Series<'_>) -> (i32, usize) {
    let trend = Trend::fit(series);
    let mut levels = [LagStats::default(); DMAX + 1];
    let mut prev = [0.0_f64; DMAX];
    for k in 0..series.len {
        let z = series.get(k) - trend.eval(k as f64);
        levels[0].push(z);
        if k >= 1 {
            let w = z - prev[0];
            levels[1].push(w);
            if k >= 2 {
                levels[2].push(w - prev[1]);
            }
            prev[1] = w;
        }
        prev[0] = z;
    }
    let mut d = 0;
    loop {
        let r1 = levels[d].r1();
        let delta = r1 / (1.0 + r1);
        if delta < 0.25 || d >= DMAX {
            let p = -(2.0 * delta).round() as i32 - 2 * d as i32;
            return (p, d);
        }
        d += 1;
    }
}

/// Least-squares polynomial trend of degree 0..=2 in `k`, by orthogonal polynomials on the
/// equally spaced abscissae (so the fit is well conditioned for any length).
struct Trend {
    c: f64,
    coef: [f64; 3],
    q2: f64,
}

impl Trend {
    fn fit(series: &Series<'_>) -> Self {
        let n = series.len as f64;
        let c = 0.5 * (n - 1.0);
        // p0 = 1, p1 = k - c, p2 = (k - c)^2 - (n^2 - 1)/12; their squared norms.
        let q2 = (n * n - 1.0) / 12.0;
        let norms = [n, n * (n * n - 1.0) / 12.0, n * (n * n - 1.0) * (n * n - 4.0) / 180.0];
        let degree = series.trend_degree();
        let mut dots = [0.0_f64; 3];
        for k in 0..series.len {
            let v = series.get(k);
            let t = k as f64 - c;
            dots[0] += v;
            dots[1] += v * t;
            dots[2] += v * (t * t - q2);
        }
        let mut coef = [0.0; 3];
        for j in 0..=degree {
            if norms[j] > 0.0 {
                coef[j] = dots[j] / norms[j];
            }
        }
        Self { c, coef, q2 }
    }

    fn eval(&self, k: f64) -> f64 {
        let t = k - self.c;
        self.coef[0] + self.coef[1] * t + self.coef[2] * (t * t - self.q2)
    }
}

/// Running sums for the lag-1 autocorrelation of one series.
#[derive(Debug, Clone, Copy, Default)]
struct LagStats {
    n: usize,
    sum: f64,
    sum_sq: f64,
    lag_prod: f64,
    first: f64,
    last: f64,
}

impl LagStats {
    fn push(&mut self, v: f64) {
        if self.n == 0 {
            self.first = v;
        } else {
            self.lag_prod += self.last * v;
        }
        self.n += 1;
        self.sum += v;
        self.sum_sq += v * v;
        self.last = v;
    }

    /// `sum_{k<n-1} (z_k - zbar)(z_{k+1} - zbar) / sum_k (z_k - zbar)^2` (0 if degenerate).
    fn r1(&self) -> f64 {
        if self.n < 2 {
            return 0.0;
        }
        let n = self.n as f64;
        let mean = self.sum / n;
        let num = self.lag_prod - mean * (2.0 * self.sum - self.first - self.last)
            + (n - 1.0) * mean * mean;
        let den = self.sum_sq - n * mean * mean;
        if den > 0.0 { num / den } else { 0.0 }
    }
}

/// `B1 = s^2 / sigma_A^2` of the `n` non-overlapping `m`-averages of the frequency.
fn b1_ratio(store: &PhaseStore, m: usize, n: usize) -> f64 {
    let avg = |k: usize| store.diff(k * m, (k + 1) * m);
    let mut mean = 0.0;
    for k in 0..n {
        mean += avg(k);
    }
    mean /= n as f64;
    let (mut ss, mut diff_sq) = (0.0, 0.0);
    let mut prev = avg(0);
    ss += (prev - mean) * (prev - mean);
    for k in 1..n {
        let v = avg(k);
        ss += (v - mean) * (v - mean);
        diff_sq += (v - prev) * (v - prev);
        prev = v;
    }
    let sample_var = ss / (n as f64 - 1.0);
    let allan_var = diff_sq / (2.0 * (n as f64 - 1.0));
    if allan_var > 0.0 { sample_var / allan_var } else { 1.0 }
}

/// Expected B1 for `n` frequency values and Allan-variance tau-exponent `mu` (Howe et al.
/// 2000, table 3, dead-time ratio 1).
fn b1_expected(n: f64, mu: i32) -> f64 {
    match mu {
        2 => n * (n + 1.0) / 6.0,
        1 => n / 2.0,
        0 => n * n.ln() / (2.0 * (n - 1.0) * std::f64::consts::LN_2),
        -1 => 1.0,
        _ => (n * n - 1.0) / (1.5 * n * (n - 1.0)),
    }
}

/// The `mu` whose expected B1 is nearest `ratio` on a log scale (boundaries at geometric
/// means of neighbouring expectations), searched from `mu = 2` down.
fn b1_mu(ratio: f64, n: f64) -> i32 {
    for mu in (-1..=2).rev() {
        let boundary = (b1_expected(n, mu) * b1_expected(n, mu - 1)).sqrt();
        if ratio > boundary {
            return mu;
        }
    }
    -2
}

