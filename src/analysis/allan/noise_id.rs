//! Power-law noise identification at the averaging factors of a curve: the exponent
//! `alpha` of `S_y(f) ~ f^alpha` that the confidence interval needs.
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
//!   the overlapping Allan variance (NIST TN 1337, sec. A-6; SP 1065 sec. 5.6); when `R(n)`
//!   contradicts B1 (it is near white FM's 1/2, far above any PM value) white FM is
//!   returned, a guard Stable32 lacks (see `rn_alpha`). With fewer than 3 averaged values no
//!   identification is possible and `None` is returned.
//!
//! The result is clamped to `-2..=2`, the range the Allan variance (`d = 2`, `alpha > -3`)
//! and its EDF admit.
//!
//! Paths: for frequency data one pass suffices, since the differenced series do not see a
//! linear trend (their means absorb it) and the residual's moments follow from the raw ones
//! (`allan/lag1_sums.rs`); a factor whose residual or second difference is too small for
//! that algebra, and phase data (quadratic trend), take two passes (trend fits, then the
//! lag-1 sums of the residuals and of their first two differences, `DiffChain`). Both give
//! the same exponent; which one runs depends only on the data, never on the CPU.
//!
//! Contract: [`Lag1Stream`] fed in any number of steps gives bitwise what
//! [`identify_lag1`] gives. Cost: the series of all factors come from one streaming cascade
//! over the samples (`allan/levels.rs`), O(N) in all and O(N/m) per factor, with O(1) state
//! per factor; the lag-1 part needs only the samples and their scaling, not the phase store.
//! Only in the B1 fallback with `mu = -2` (fewer than 30 points, so `m > N/30`) does the
//! modified Allan sum cost one O(N) pass.

use super::DataKind;
use super::kernels::{self, RUN_LANES};
use super::lag1_sums::Lag1Sums;
use super::levels::{self, Cascade, Visitor};
use super::phase::{PhaseStore, Prepared};
use super::sums::{self, TauSum};
use crate::analysis::interrupt::{Interrupt, POLL_STRIDE};

/// Fewest points for the lag-1 autocorrelation method (Riley & Greenhall 2004; Stable32).
pub(crate) const MIN_POINTS_ACF: usize = 30;

/// Largest number of differences for the Allan variance.
const DMAX: usize = 2;

/// Number of points the lag-1 method would see at averaging factor `m`.
pub(crate) fn acf_points(n_phase: usize, kind: DataKind, m: usize) -> usize {
    match kind {
        // Non-overlapping m-averages of the frequency.
        DataKind::Frequency => (n_phase - 1) / m,
        // Phase decimated by m: x_0, x_m, x_2m, ...
        DataKind::Phase => n_phase.div_ceil(m),
    }
}

/// The lag-1 part of the identification: `alpha` (clamped to -2..=2) at the averaging
/// factors `ms` (increasing) for which `wanted` is set and at least 30 points remain; `None`
/// elsewhere. `x` are the samples, `prep` their scaling (the same as the phase store's). It
/// does not need the phase store, so it can run while the store is built. Once `interrupt`
/// is raised the result is meaningless (the caller checks it).
pub(crate) fn identify_lag1(
    x: &[f64],
    prep: &Prepared,
    kind: DataKind,
    ms: &[usize],
    wanted: &[bool],
    interrupt: Interrupt,
) -> Vec<Option<i32>> {
    let mut stream = Lag1Stream::new(x.len(), prep, kind, ms, wanted);
    let mut available = 0;
    while available < x.len() {
        available = (available + POLL_STRIDE).min(x.len());
        stream.feed(x, available);
        if interrupt.is_raised() {
            return vec![None; ms.len()];
        }
    }
    stream.finish(x, interrupt)
}

/// [`identify_lag1`] with the samples fed as they become available (e.g. while a phase store
/// is built from them, so that they are read from cache), in the same chunks and order as
/// one streaming pass: the result is bitwise [`identify_lag1`]'s. For frequency data the
/// one-pass moments are formed by [`Lag1Stream::feed`]; the factors that need the two-pass
/// computation, and all factors of phase data, are done in [`Lag1Stream::finish`] from the
/// samples in memory.
pub(crate) struct Lag1Stream {
    kind: DataKind,
    scale: f64,
    centre: f64,
    /// Indices of the factors that get the lag-1 method, and those factors.
    acf: Vec<usize>,
    acf_ms: Vec<usize>,
    n_factors: usize,
    /// Frequency data: the cascade of `acf_ms` and its one-pass moments.
    single: Option<(Cascade, FreqPass)>,
    /// Samples fed so far (a multiple of [`levels::CHUNK`] until the last).
    fed: usize,
}

impl Lag1Stream {
    /// A stream for `n` samples read as `kind`, scaled by `prep`, at the factors `ms`
    /// (increasing) where `wanted` is set (see [`identify_lag1`]).
    pub(crate) fn new(
        n: usize,
        prep: &Prepared,
        kind: DataKind,
        ms: &[usize],
        wanted: &[bool],
    ) -> Self {
        let np = kind.phase_points(n);
        // Lag-1 method for every wanted factor with enough points.
        let acf: Vec<usize> = (0..ms.len())
            .filter(|&i| wanted[i] && acf_points(np, kind, ms[i]) >= MIN_POINTS_ACF)
            .collect();
        let acf_ms: Vec<usize> = acf.iter().map(|&i| ms[i]).collect();
        let single = (kind == DataKind::Frequency && !acf_ms.is_empty()).then(|| {
            let cascade = Cascade::new(&acf_ms, n, kind);
            let pass = FreqPass {
                levels: vec![FreqMoments::default(); cascade.count()],
            };
            (cascade, pass)
        });
        Self {
            kind,
            scale: prep.scale,
            centre: prep.mean,
            acf,
            acf_ms,
            n_factors: ms.len(),
            single,
            fed: 0,
        }
    }

    /// Feeds the samples of `x[..available]` not fed yet, in whole chunks (the last,
    /// shorter one once `available == x.len()`). `x` is the whole record, the same in every
    /// call.
    pub(crate) fn feed(&mut self, x: &[f64], available: usize) {
        if self.single.is_none() {
            return;
        }
        kernels::vectorised(|| self.feed_body(x, available));
    }

    /// Every helper is `inline(always)`, so that [`kernels::vectorised`] compiles all of it
    /// for the vector unit.
    #[inline(always)]
    fn feed_body(&mut self, x: &[f64], available: usize) {
        let Some((cascade, pass)) = &mut self.single else {
            return;
        };
        let available = available.min(x.len());
        while self.fed < x.len() {
            let end = (self.fed + levels::CHUNK).min(x.len());
            if end > available {
                break;
            }
            if self.fed == 0 {
                cascade.reset();
            }
            let c = self.fed / levels::CHUNK;
            cascade.feed(c, &x[self.fed..end], self.scale, self.centre, pass);
            self.fed = end;
        }
    }

    /// The exponents (see [`identify_lag1`]); `x` is the whole record, fed completely for
    /// frequency data. Meaningless once `interrupt` is raised (the caller checks it).
    pub(crate) fn finish(mut self, x: &[f64], interrupt: Interrupt) -> Vec<Option<i32>> {
        self.feed(x, x.len());
        let (scale, centre, kind) = (self.scale, self.centre, self.kind);
        let exponents = match self.single.take() {
            Some((_, pass)) => {
                let single: Vec<Option<i32>> =
                    pass.levels.iter().map(FreqMoments::exponent).collect();
                let redo: Vec<usize> = (0..self.acf_ms.len())
                    .filter(|&i| single[i].is_none())
                    .map(|i| self.acf_ms[i])
                    .collect();
                let mut redone =
                    two_pass_exponents(x, scale, centre, kind, &redo, interrupt).into_iter();
                single
                    .into_iter()
                    .map(|p| p.or_else(|| redone.next()).unwrap_or(0))
                    .collect()
            }
            None if self.acf_ms.is_empty() => Vec::new(),
            None => two_pass_exponents(x, scale, centre, kind, &self.acf_ms, interrupt),
        };
        let mut out = vec![None; self.n_factors];
        for (&i, p) in self.acf.iter().zip(exponents) {
            let alpha = match kind {
                DataKind::Phase => p + 2,
                DataKind::Frequency => p,
            };
            out[i] = Some(alpha.clamp(-2, 2));
        }
        out
    }
}

/// Completes `identified` (from [`identify_lag1`]) at the wanted factors it left open, the
/// ones with fewer than 30 points, by the B1 ratio and R(n). `sums` are the overlapping
/// Allan sums of the store's samples at the same factors (R(n) needs them).
pub(crate) fn identify_few_points(
    store: &PhaseStore,
    sums: &[TauSum],
    wanted: &[bool],
    identified: &mut [Option<i32>],
) {
    for i in 0..sums.len() {
        if wanted[i] && identified[i].is_none() {
            identified[i] = identify_few(store, &sums[i]);
        }
    }
}

/// The B1 (and R(n)) identification for a factor with fewer than 30 points.
fn identify_few(store: &PhaseStore, allan: &TauSum) -> Option<i32> {
    let m = allan.m;
    let n_avg = (store.len() - 1) / m;
    if n_avg < 3 {
        return None;
    }
    let ratio = b1_ratio(store, m, n_avg);
    let mu = b1_mu(ratio, n_avg as f64);
    if mu != -2 {
        return Some((-mu - 1).clamp(-2, 2));
    }
    // White or flicker PM: the B1 ratio cannot tell them apart, R(n) can.
    let alpha = match sums::modified_sum(store, m) {
        Some((mod_sum, mod_terms)) if allan.terms > 0 && allan.sum_sq > 0.0 => {
            let mf = m as f64;
            let mvar = mod_sum / (mf * mf * mod_terms as f64);
            let avar = allan.sum_sq / allan.terms as f64;
            rn_alpha(mvar / avar, mf)
        }
        _ => 2,
    };
    Some(alpha)
}

/// White (2) or flicker (1) PM from the measured `R(n) = Mod sigma^2 / sigma^2`, against its
/// expectations `1/m` and `3 ln(256/27) / (2 (1.038 + 3 ln(pi m)))` (NIST TN 1337, table 2,
/// with the measurement bandwidth `f_h = 1/(2 tau0)`), boundary at their geometric mean.
///
/// Guard (not in Stable32): with only a few averages B1 often mistakes white FM for PM; then
/// `R(n)` sits near white FM's 1/2, far above any PM value, and white FM (`alpha = 0`, the
/// B1 class next to PM) is returned instead of an overconfident flicker PM. The boundary is
/// the geometric mean of the flicker-PM and white-FM expectations. None of the Stable32
/// reference tables reaches this branch.
fn rn_alpha(ratio: f64, m: f64) -> i32 {
    let white = 1.0 / m;
    let flicker =
        3.0 * (256.0_f64 / 27.0).ln() / (2.0 * (1.038 + 3.0 * (std::f64::consts::PI * m).ln()));
    const WHITE_FM: f64 = 0.5;
    if ratio > (flicker * WHITE_FM).sqrt() {
        0
    } else if ratio > (white * flicker).sqrt() {
        1
    } else {
        2
    }
}

/// `p = -round(2 delta) - 2 d` of the lag-1 algorithm for each factor in `ms`, the samples
/// entering as `x * scale - centre`, by [`two_pass`]; meaningless once `interrupt` is
/// raised (the passes stop at its next poll).
fn two_pass_exponents(
    x: &[f64],
    scale: f64,
    centre: f64,
    kind: DataKind,
    ms: &[usize],
    interrupt: Interrupt,
) -> Vec<i32> {
    kernels::vectorised(|| two_pass(x, scale, centre, kind, ms, interrupt))
}

/// Trend fits in a first pass, lag-1 moments of the residuals and of their first two
/// differences in a second.
#[inline(always)]
fn two_pass(
    x: &[f64],
    scale: f64,
    centre: f64,
    kind: DataKind,
    ms: &[usize],
    interrupt: Interrupt,
) -> Vec<i32> {
    if ms.is_empty() {
        return Vec::new();
    }
    let degree = match kind {
        DataKind::Frequency => 1,
        DataKind::Phase => 2,
    };
    let mut cascade = Cascade::new(ms, x.len(), kind);
    let mut fits = FitPass(
        (0..cascade.count())
            .map(|i| TrendFit::new(cascade.len(i), degree))
            .collect(),
    );
    if !cascade.run(x, scale, centre, &mut fits, interrupt) {
        return vec![0; ms.len()];
    }
    let mut lags = LagPass {
        trends: fits.0.iter().map(TrendFit::trend).collect(),
        chains: vec![LagChain::default(); cascade.count()],
    };
    if !cascade.run(x, scale, centre, &mut lags, interrupt) {
        return vec![0; ms.len()];
    }
    debug_assert!((0..cascade.count()).all(|i| cascade.m(i) == ms[i]));
    lags.chains.iter().map(LagChain::exponent).collect()
}

/// One pass for frequency data: raw moments of each level `v` (plus `sum k v_k`), and the
/// moments of its first and second differences (`allan/lag1_sums.rs`). A linear trend only
/// shifts the differences by a constant, which their means remove, so only level 0 needs
/// the trend, and its residual moments follow from the raw ones
/// (`FreqMoments::residual_r1`).
struct FreqPass {
    levels: Vec<FreqMoments>,
}

impl Visitor for FreqPass {
    #[inline(always)]
    fn visit(&mut self, level: usize, first: usize, values: &[f64]) {
        self.levels[level].push(first, values);
    }
}

/// See [`FreqPass`].
#[derive(Debug, Clone, Default)]
struct FreqMoments {
    sums: Lag1Sums,
}

impl FreqMoments {
    #[inline(always)]
    fn push(&mut self, k0: usize, values: &[f64]) {
        debug_assert_eq!(k0, self.sums.v().n, "chunks arrive in order");
        self.sums.push(values);
    }

    /// Lag-1 autocorrelation of the least-squares residual `z = v - a - b t`
    /// (`t = k - c`, `c = (n - 1)/2`) from the raw moments. With `S0 = sum v`,
    /// `S1 = sum t v`, `T2 = sum t^2 = n (n^2 - 1)/12`, `a = S0/n`, `b = S1/T2`:
    /// `sum z^2 = sum v^2 - a S0 - b S1`, and `sum_{k<n-1} z_k z_{k+1}` is
    /// `sum v_k v_{k+1}` minus the two cross sums and plus the trend's own lag sum (each
    /// written out below); the mean of `z` is zero. `None` when `sum z^2` is below 1e-9 of
    /// the variance of `v`, where cancellation could dominate.
    fn residual_r1(&self) -> Option<f64> {
        let m = self.sums.v();
        if m.n < 3 {
            return Some(0.0);
        }
        let n = m.n as f64;
        let c = 0.5 * (n - 1.0);
        let t2 = n * (n * n - 1.0) / 12.0;
        let s0 = m.sum;
        let s1 = self.sums.kv() - c * s0;
        let (a, b) = (s0 / n, s1 / t2);
        let (vf, vl) = (m.first, m.last);
        let variance = m.sq - a * s0;
        let zz = variance - b * s1;
        // Also catches NaN (a degenerate series).
        let well_conditioned = zz > 1e-9 * variance;
        if !well_conditioned {
            return None;
        }
        // sum_{k<n-1} v_k (a + b t_{k+1}), with t_{k+1} = t_k + 1 and t_{n-1} = c.
        let a1 = a * (s0 - vl) + b * ((s1 - c * vl) + (s0 - vl));
        // sum_{k<n-1} v_{k+1} (a + b t_k), with t_k = t_{k+1} - 1 and t_0 = -c.
        let a2 = a * (s0 - vf) + b * ((s1 + c * vf) - (s0 - vf));
        // sum_{k<n-1} (a + b t_k)(a + b t_{k+1}) = (n-1) a^2 + b^2 (T2 - c^2 - c).
        let a3 = (n - 1.0) * a * a + b * b * (t2 - c * c - c);
        Some((m.lag - a1 - a2 + a3) / zz)
    }

    /// The lag-1 exponent `p`, or `None` if the exact two-pass computation is needed (the
    /// residual of level 0, or the second difference where the algorithm reaches it, would
    /// lose too many digits to cancellation).
    fn exponent(&self) -> Option<i32> {
        let r0 = self.residual_r1()?;
        let rw = self.sums.w().r1();
        lag1_exponent_with(|d| match d {
            0 => Some(r0),
            1 => Some(rw),
            _ => self.sums.u().map(|u| u.r1()),
        })
    }
}

/// Difference until `delta = r1/(1 + r1) < 0.25` or `d = dmax`; `p = -round(2 delta) - 2d`,
/// given `r1` of the series and of its first `DMAX` differences.
fn lag1_exponent(r1: [f64; DMAX + 1]) -> i32 {
    let p = lag1_exponent_with(|d| Some(r1[d]));
    // Every `r1` is given, so the rule always ends.
    p.unwrap_or(0)
}

/// [`lag1_exponent`] asking for `r1` of the `d`-th difference only when the rule reaches
/// it; `None` if that `r1` is `None`.
fn lag1_exponent_with(mut r1: impl FnMut(usize) -> Option<f64>) -> Option<i32> {
    let mut d = 0;
    loop {
        let r = r1(d)?;
        let delta = r / (1.0 + r);
        if delta < 0.25 || d >= DMAX {
            return Some(-(2.0 * delta).round() as i32 - 2 * d as i32);
        }
        d += 1;
    }
}

/// First pass: the trend fit of every level.
struct FitPass(Vec<TrendFit>);

impl Visitor for FitPass {
    #[inline(always)]
    fn visit(&mut self, level: usize, first: usize, values: &[f64]) {
        self.0[level].push(first, values);
    }
}

/// Second pass: the lag-1 moments of every level's residuals.
struct LagPass {
    trends: Vec<Trend>,
    chains: Vec<LagChain>,
}

impl Visitor for LagPass {
    #[inline(always)]
    fn visit(&mut self, level: usize, first: usize, values: &[f64]) {
        self.chains[level].push(first, values, &mut self.trends[level]);
    }
}

/// Accumulates the least-squares projections of a series on the orthogonal polynomials
/// `1, t, t^2 - (n^2 - 1)/12` of the centred index `t = k - (n - 1)/2`.
#[derive(Debug, Clone)]
struct TrendFit {
    n: f64,
    c: f64,
    q2: f64,
    degree: usize,
    dots: [f64; 3],
    basis: Basis,
}

impl TrendFit {
    fn new(len: usize, degree: usize) -> Self {
        let n = len as f64;
        let c = 0.5 * (n - 1.0);
        let q2 = (n * n - 1.0) / 12.0;
        Self {
            n,
            c,
            q2,
            degree,
            dots: [0.0; 3],
            basis: Basis::new(c, q2),
        }
    }

    #[inline(always)]
    fn push(&mut self, k0: usize, values: &[f64]) {
        let (t, p2) = self.basis.at(k0, values.len());
        self.dots[0] += lane_sum(values);
        self.dots[1] += lane_dot(values, t);
        if self.degree >= 2 {
            self.dots[2] += lane_dot(values, p2);
        }
    }

    fn trend(&self) -> Trend {
        let n = self.n;
        let norms = [
            n,
            n * (n * n - 1.0) / 12.0,
            n * (n * n - 1.0) * (n * n - 4.0) / 180.0,
        ];
        let mut coef = [0.0; 3];
        for j in 0..=self.degree {
            if norms[j] > 0.0 {
                coef[j] = self.dots[j] / norms[j];
            }
        }
        Trend {
            coef,
            basis: Basis::new(self.c, self.q2),
        }
    }
}

/// The basis values `t = k - c` and `t^2 - q2` for a run of consecutive indices, in buffers
/// reused from chunk to chunk.
#[derive(Debug, Clone)]
struct Basis {
    c: f64,
    q2: f64,
    t: Vec<f64>,
    p2: Vec<f64>,
}

impl Basis {
    fn new(c: f64, q2: f64) -> Self {
        Self {
            c,
            q2,
            t: Vec::new(),
            p2: Vec::new(),
        }
    }

    #[inline(always)]
    fn at(&mut self, k0: usize, len: usize) -> (&[f64], &[f64]) {
        let t0 = k0 as f64 - self.c;
        self.t.clear();
        // Chunks are short (see `levels::CHUNK`), so the offsets fit an i32, whose
        // conversion to f64 vectorises (a usize's does not).
        self.t.extend((0..len as i32).map(|j| t0 + f64::from(j)));
        self.p2.clear();
        let q2 = self.q2;
        self.p2.extend(self.t.iter().map(|&t| t * t - q2));
        (&self.t, &self.p2)
    }
}

/// A least-squares polynomial trend of degree 0..=2 (orthogonal-polynomial coefficients).
#[derive(Debug, Clone)]
struct Trend {
    coef: [f64; 3],
    basis: Basis,
}

impl Trend {
    /// `out = values - trend` for indices `k0..k0 + values.len()`.
    #[inline(always)]
    fn residuals(&mut self, k0: usize, values: &[f64], out: &mut Vec<f64>) {
        let [a, b, c] = self.coef;
        let (t, p2) = self.basis.at(k0, values.len());
        out.clear();
        out.extend(
            values
                .iter()
                .zip(t)
                .zip(p2)
                .map(|((&v, &t), &p)| v - (a + b * t + c * p)),
        );
    }
}

/// Running moments of one series for its lag-1 autocorrelation.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Moments {
    pub(super) n: usize,
    pub(super) sum: f64,
    pub(super) sq: f64,
    pub(super) lag: f64,
    pub(super) first: f64,
    pub(super) last: f64,
}

impl Moments {
    /// Appends one value.
    #[inline(always)]
    fn push_one(&mut self, v: f64) {
        if self.n == 0 {
            self.first = v;
        } else {
            self.lag += self.last * v;
        }
        self.sum += v;
        self.sq += v * v;
        self.last = v;
        self.n += 1;
    }

    /// `sum_{k<n-1} (a_k - abar)(a_{k+1} - abar) / sum_k (a_k - abar)^2` (0 if degenerate),
    /// from the raw sums (the series are centred up to rounding: a least-squares residual
    /// and its differences).
    pub(super) fn r1(&self) -> f64 {
        if self.n < 2 {
            return 0.0;
        }
        let n = self.n as f64;
        let mean = self.sum / n;
        let num =
            self.lag - mean * (2.0 * self.sum - self.first - self.last) + (n - 1.0) * mean * mean;
        let den = self.sq - n * mean * mean;
        if den > 0.0 { num / den } else { 0.0 }
    }
}

/// Lag-1 moments of a series `v` (level 0) and of its first and second differences
/// `w_k = v_k - v_{k-1}`, `u_k = w_k - w_{k-1}` (levels 1 and 2), fed chunk by chunk, for
/// the exact two-pass path (the one-pass path derives the second difference's sums instead,
/// `allan/lag1_sums.rs`). All nine sums are formed in one pass over each chunk: the
/// differences at `k` and `k - 1` need only `v_k .. v_{k-3}`.
#[derive(Debug, Clone, Default)]
struct DiffChain {
    levels: [Moments; DMAX + 1],
}

impl DiffChain {
    #[inline(always)]
    fn push(&mut self, values: &[f64]) {
        // The first three values of a chunk reach back into the previous one; they, and a
        // series' first values (no differences yet), go one by one.
        let head = values.len().min(3);
        for &v in &values[..head] {
            self.push_one(v);
        }
        if values.len() > head {
            self.push_run(values);
        }
    }

    #[inline(always)]
    fn push_one(&mut self, v: f64) {
        let [lv, lw, lu] = &mut self.levels;
        if lv.n > 0 {
            let w = v - lv.last;
            if lw.n > 0 {
                lu.push_one(w - lw.last);
            }
            lw.push_one(w);
        }
        lv.push_one(v);
    }

    /// Values `3..` of `a` (the first three were pushed one by one, so every difference
    /// and lag product of the run lies inside `a`).
    #[inline(always)]
    fn push_run(&mut self, a: &[f64]) {
        let n = a.len();
        // `s[q][i] = a[i + 3 - q]`: the value, and the three before it, of run element `i`.
        let s = [&a[3..], &a[2..n - 1], &a[1..n - 2], &a[..n - 3]];
        let total = run_sums(s);
        let count = n - 3;
        for (d, level) in self.levels.iter_mut().enumerate() {
            level.sum += total[3 * d];
            level.sq += total[3 * d + 1];
            level.lag += total[3 * d + 2];
            level.n += count;
        }
        let (v, v1, v2) = (a[n - 1], a[n - 2], a[n - 3]);
        let (w, w1) = (v - v1, v1 - v2);
        self.levels[0].last = v;
        self.levels[1].last = w;
        self.levels[2].last = w - w1;
    }

    fn exponent(&self) -> i32 {
        lag1_exponent(self.levels.each_ref().map(Moments::r1))
    }
}

/// For run elements `i` with value `v = s[0][i]` and predecessors `v1 = s[1][i]`,
/// `v2 = s[2][i]`, `v3 = s[3][i]`, the sums of `v, v^2, v1 v` and of the same for the
/// differences `w = v - v1`, `w1 = v1 - v2` and `u = w - w1`, `u1 = w1 - (v2 - v3)`. Lane
/// `l` takes the elements `i = l mod RUN_LANES` of the full groups, the lanes are added left
/// to right and the rest last; the AVX2 kernel keeps that order exactly.
#[inline(always)]
fn run_sums(s: [&[f64]; 4]) -> [f64; 9] {
    let n = s[0].len();
    assert!(s.iter().all(|q| q.len() == n));
    let full = n / RUN_LANES * RUN_LANES;
    let lanes = kernels::diff_chain_lanes(s, full);
    let mut total = [0.0_f64; 9];
    for (t, l) in total.iter_mut().zip(&lanes) {
        *t = l.iter().sum::<f64>();
    }
    let mut tail = [0.0_f64; 9];
    let rest = |q: usize| &s[q][full..];
    for (((&v, &v1), &v2), &v3) in rest(0).iter().zip(rest(1)).zip(rest(2)).zip(rest(3)) {
        let (w, w1, w2) = (v - v1, v1 - v2, v2 - v3);
        let (u, u1) = (w - w1, w1 - w2);
        let t = [v, v * v, v1 * v, w, w * w, w1 * w, u, u * u, u1 * u];
        for (a, t) in tail.iter_mut().zip(t) {
            *a += t;
        }
    }
    for (t, r) in total.iter_mut().zip(tail) {
        *t += r;
    }
    total
}

/// Lag-1 moments of a detrended series `z` and of its first two differences.
#[derive(Debug, Clone, Default)]
struct LagChain {
    chain: DiffChain,
    z: Vec<f64>,
}

impl LagChain {
    #[inline(always)]
    fn push(&mut self, k0: usize, values: &[f64], trend: &mut Trend) {
        trend.residuals(k0, values, &mut self.z);
        self.chain.push(&self.z);
    }

    fn exponent(&self) -> i32 {
        self.chain.exponent()
    }
}

/// Lanes of the reductions below: eight, so that two vector accumulators hide the add
/// latency. The final reduction runs left to right (a pairwise one makes the vectoriser
/// split the lanes and shuffle in the loop, see `sums::block_sum_body`).
const LANES: usize = 8;

/// `sum a_k`.
#[inline(always)]
fn lane_sum(a: &[f64]) -> f64 {
    let mut acc = [0.0_f64; LANES];
    let chunks = a.chunks_exact(LANES);
    let tail: f64 = chunks.remainder().iter().sum();
    for c in chunks {
        for j in 0..LANES {
            acc[j] += c[j];
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// `sum a_k b_k` over the common length.
#[inline(always)]
fn lane_dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0_f64; LANES];
    let full = n / LANES * LANES;
    for (x, y) in a[..full]
        .chunks_exact(LANES)
        .zip(b[..full].chunks_exact(LANES))
    {
        for j in 0..LANES {
            acc[j] += x[j] * y[j];
        }
    }
    let tail: f64 = a[full..].iter().zip(&b[full..]).map(|(x, y)| x * y).sum();
    acc.iter().sum::<f64>() + tail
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
    if allan_var > 0.0 {
        sample_var / allan_var
    } else {
        1.0
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Lag-1 autocorrelations of the residual and its two differences for every factor,
    /// by the single-pass frequency path and by the exact two-pass path.
    fn both_paths(x: &[f64], ms: &[usize]) -> Vec<([f64; 3], Option<[f64; 3]>)> {
        let store = Prepared::new(x, DataKind::Frequency).unwrap();
        let mut cascade = Cascade::new(ms, x.len(), DataKind::Frequency);
        let mut single = FreqPass {
            levels: vec![FreqMoments::default(); ms.len()],
        };
        cascade.run(x, store.scale, store.mean, &mut single, Interrupt::NEVER);
        let mut fits = FitPass(
            ms.iter()
                .enumerate()
                .map(|(i, _)| TrendFit::new(cascade.len(i), 1))
                .collect(),
        );
        cascade.run(x, store.scale, store.mean, &mut fits, Interrupt::NEVER);
        let mut lags = LagPass {
            trends: fits.0.iter().map(TrendFit::trend).collect(),
            chains: vec![LagChain::default(); ms.len()],
        };
        cascade.run(x, store.scale, store.mean, &mut lags, Interrupt::NEVER);
        lags.chains
            .iter()
            .zip(&single.levels)
            .map(|(c, f)| {
                let [z, w, u] = &c.chain.levels;
                let exact = [z.r1(), w.r1(), u.r1()];
                let fast = f
                    .residual_r1()
                    .zip(f.sums.u())
                    .map(|(r0, u)| [r0, f.sums.w().r1(), u.r1()]);
                (exact, fast)
            })
            .collect()
    }

    #[test]
    fn single_pass_frequency_moments_equal_the_two_pass_ones() {
        // AR(1) noise on a large offset, a strong ramp and a slow sinusoid.
        let mut state = 12345u64;
        let mut ar = 0.0;
        let x: Vec<f64> = (0..200_003)
            .map(|k| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let u = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
                ar = 0.7 * ar + u;
                let t = k as f64 / 200_003.0;
                1e6 + 300.0 * t + 20.0 * (6.0 * t).sin() + ar
            })
            .collect();
        let ms = [1, 2, 4, 8, 16, 64, 256, 1024, 4096];
        for (m, (exact, fast)) in ms.iter().zip(both_paths(&x, &ms)) {
            let fast = fast.expect("well conditioned");
            for d in 0..3 {
                assert!(
                    (exact[d] - fast[d]).abs() < 1e-9,
                    "m {m} d {d}: {} vs {}",
                    exact[d],
                    fast[d]
                );
            }
        }
    }

    #[test]
    fn smooth_differences_are_identified_as_by_the_exact_path() {
        // An integrated random walk: its first difference is a random walk, so the rule
        // reaches the second difference, whose sums the one-pass path cannot derive here.
        let mut state = 99u64;
        let (mut walk, mut level) = (0.0, 0.0);
        let x: Vec<f64> = (0..300_000)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                walk += (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
                level += walk;
                level
            })
            .collect();
        let ms = [1, 2, 4, 8, 64, 512];
        let wanted = vec![true; ms.len()];
        let prep = Prepared::new(&x, DataKind::Frequency).unwrap();
        let mut cascade = Cascade::new(&ms, x.len(), DataKind::Frequency);
        let mut single = FreqPass {
            levels: vec![FreqMoments::default(); ms.len()],
        };
        cascade.run(&x, prep.scale, prep.mean, &mut single, Interrupt::NEVER);
        assert!(
            single
                .levels
                .iter()
                .any(|f| f.residual_r1().is_some() && f.sums.u().is_none())
        );
        let got = identify_lag1(
            &x,
            &prep,
            DataKind::Frequency,
            &ms,
            &wanted,
            Interrupt::NEVER,
        );
        let exact = two_pass_exponents(
            &x,
            prep.scale,
            prep.mean,
            DataKind::Frequency,
            &ms,
            Interrupt::NEVER,
        );
        let want: Vec<Option<i32>> = exact.iter().map(|p| Some((*p).clamp(-2, 2))).collect();
        assert_eq!(got, want);
    }

    #[test]
    fn an_exact_line_falls_back_to_the_two_pass_path() {
        let x: Vec<f64> = (0..5000).map(|k| 3.0 + 0.25 * k as f64).collect();
        let got = both_paths(&x, &[1, 4]);
        assert!(got.iter().all(|(_, fast)| fast.is_none()));
    }
}
