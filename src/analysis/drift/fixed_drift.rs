//! The exact diffuse log-likelihood of the drift model with its drift variances at zero (the
//! drift-free model of the likelihood-ratio test), by the augmented Kalman filter.
//!
//! With no drift noise the level (and slope) are constants with a diffuse prior, so the
//! ordinary filter's gain for them decays as 1/t and never reaches a steady state: every
//! sample would take the transient's full covariance update. Written as a regression,
//! `y(t) = X(t) delta + x(t) + e(t)` with `X(t) = [1]` (level) or `[1, t]` (level and slope,
//! `t` counted from 0 so that `delta` is the initial state whose `P_inf` is the identity), `x`
//! the AR(p) bead and `e` white noise, the drift-free part is filtered once for `y` and for
//! each column of `X` with the same gains, and the diffuse constants are concentrated out.
//!
//! Reference: P. de Jong, "The diffuse Kalman filter", Ann. Statist. 19 (1991) 1073; Durbin &
//! Koopman, *Time Series Analysis by State Space Methods* (2nd ed. 2012), sec. 5.7 (the
//! augmented filter) and sec. 7.2.3, where the diffuse log-likelihood is
//! ```text
//! ln L = -0.5 (n ln 2 pi + sum ln F + q - s' S^-1 s + ln det S)
//! ```
//! with `q = sum v_y^2 / F`, `s_j = sum v_y v_j / F`, `S_jk = sum v_j v_k / F` over the
//! innovations `v` of `y` and of the columns of `X`. It equals the exact diffuse filter's
//! (`filter.rs`, sec. 5.2); `tests/engine/drift_statsmodels.rs` checks it against statsmodels.
//!
//! Contract: the model's drift variances are exactly 0; the samples are finite. Complexity:
//! O(p^3) per sample until the AR filter's gain converges (tens of samples), then O(p k) per
//! sample, k = 1 or 2 columns; memory O(p^2).

// Matrix code indexes rows and columns explicitly; iterator chains would hide the formulas.
#![allow(clippy::needless_range_loop)]

use nalgebra::DMatrix;

use super::filter::{LN_2PI, Monitor, degenerate};
use super::model::StructuralStateSpace;
use crate::analysis::AnalysisError;
use crate::analysis::interrupt::{Interrupt, POLL_STRIDE};

/// Highest AR order handled (the model's cap).
const P: usize = super::MAX_AR_ORDER;
/// `y` and at most two regressor columns.
const C: usize = 3;

/// Whether `ss` is the drift-free model this file handles.
pub(crate) fn applies(ss: &StructuralStateSpace) -> bool {
    let d = ss.spec.drift.states();
    (0..d).all(|i| ss.state_noise_covariance[(i, i)] == 0.0)
}

/// The exact diffuse log-likelihood of `y` under the drift-free `ss` and the sample from which
/// the AR filter ran in its steady state; polls `interrupt` every [`POLL_STRIDE`] samples.
pub(crate) fn loglik(
    ss: &StructuralStateSpace,
    y: &[f64],
    interrupt: Interrupt,
) -> Result<(f64, Option<usize>), AnalysisError> {
    let mut pass = Pass::start(ss, y, interrupt)?;
    let end = y.len();
    pass.run_to(y, end, interrupt)?;
    let converged_at = pass.converged_at;
    Ok((pass.finish()?, converged_at))
}

/// One model's augmented filter: the transient done, the steady state (if reached) run up to
/// `next`, the sums so far.
pub(crate) struct Pass {
    d: usize,
    p: usize,
    n: usize,
    /// The next sample of the steady state.
    pub(crate) next: usize,
    pub(crate) converged_at: Option<usize>,
    /// Predicted AR states of each column, a[c][state].
    a: [[f64; P]; C],
    /// Cross products of the transient's innovations, each over its F (lower triangle).
    cross: [[f64; C]; C],
    /// Cross products of the steady state's innovations (F is constant there).
    raw: [[f64; C]; C],
    sum_ln_f: f64,
    /// `A = T (I - K Z)`, `b = T K` and `F` of the steady state.
    am: [[f64; P]; P],
    b: [f64; P],
    f: f64,
}

impl Pass {
    /// Whether [`ConstantAr1Lanes`] can run this pass's steady state: AR(1), a constant level.
    pub(crate) fn is_constant_ar1(&self) -> bool {
        self.p == 1 && self.d == 1 && self.converged_at.is_some()
    }

    /// The transient of the augmented filter, up to the steady state or the record's end.
    pub(crate) fn start(
        ss: &StructuralStateSpace,
        y: &[f64],
        interrupt: Interrupt,
    ) -> Result<Self, AnalysisError> {
        let d = ss.spec.drift.states();
        let p = ss.spec.ar_order;
        let cols = 1 + d;
        let n = y.len();
        if n < d {
            return Err(AnalysisError::TooFewSamples {
                step: "drift-free likelihood",
                needed: d,
                got: n,
            });
        }
        let mut t = [[0.0; P]; P];
        let mut p_cov = [[0.0; P]; P];
        for r in 0..p {
            for c in 0..p {
                t[r][c] = ss.transition[(d + r, d + c)];
                p_cov[r][c] = ss.p_star[(d + r, d + c)];
            }
        }
        let q_ar = ss.state_noise_covariance[(d, d)];
        let h = ss.measurement_variance;
        let column = |j: usize, i: usize| -> f64 {
            match j {
                0 => y[i],
                1 => 1.0,
                _ => i as f64,
            }
        };

        // Predicted AR states of each column, a[c][state].
        let mut a = [[0.0; P]; C];
        let mut cross = [[0.0; C]; C];
        let mut sum_ln_f = 0.0;
        let mut monitor = Monitor::default();
        let (mut k_prev, mut f_prev) = ([0.0; P], f64::NAN);
        let mut i = 0;
        let mut converged_at = None;
        let mut k = [0.0; P];
        while i < n {
            if i.is_multiple_of(POLL_STRIDE) {
                interrupt.check()?;
            }
            let f = p_cov[0][0] + h;
            if !(f > 0.0 && f.is_finite()) {
                return Err(degenerate(i));
            }
            let mut v = [0.0; C];
            for c in 0..cols {
                v[c] = column(c, i) - a[c][0];
            }
            sum_ln_f += f.ln();
            for r in 0..cols {
                for c in 0..=r {
                    cross[r][c] += v[r] * v[c] / f;
                }
            }
            let mut mz = [0.0; P];
            for r in 0..p {
                mz[r] = p_cov[r][0];
                k[r] = mz[r] / f;
            }
            for c in 0..cols {
                let mut att = [0.0; P];
                for r in 0..p {
                    att[r] = a[c][r] + k[r] * v[c];
                }
                a[c] = mul_vec(&t, &att, p);
            }
            let mut filtered = p_cov;
            for r in 0..p {
                for c in 0..p {
                    filtered[r][c] -= mz[r] * mz[c] / f;
                }
            }
            p_cov = congruence(&t, &filtered, p);
            p_cov[0][0] += q_ar;
            i += 1;
            if monitor.converged(&k[..p], &k_prev[..p], f, f_prev) {
                converged_at = Some(i);
                break;
            }
            k_prev = k;
            f_prev = f;
        }
        let f = p_cov[0][0] + h;
        let b = mul_vec(&t, &k, p);
        let mut am = t;
        for r in 0..p {
            am[r][0] -= b[r];
        }
        Ok(Self {
            d,
            p,
            n,
            next: i,
            converged_at,
            a,
            cross,
            raw: [[0.0; C]; C],
            sum_ln_f,
            am,
            b,
            f,
        })
    }

    /// The steady state from `next` up to sample `end` of `y`, on this pass alone.
    pub(crate) fn run_to(
        &mut self,
        y: &[f64],
        end: usize,
        interrupt: Interrupt,
    ) -> Result<(), AnalysisError> {
        if self.converged_at.is_none() {
            return Ok(());
        }
        while self.next < end {
            interrupt.check()?;
            let stop = (self.next + POLL_STRIDE).min(end);
            steady_pass(
                &self.am,
                &self.b,
                self.p,
                1 + self.d,
                &y[self.next..stop],
                self.next,
                &mut self.a,
                &mut self.raw,
            );
            self.next = stop;
        }
        Ok(())
    }

    /// The log-likelihood once the steady state has run to the record's end.
    pub(crate) fn finish(&self) -> Result<f64, AnalysisError> {
        let (d, n) = (self.d, self.n);
        let mut cross = self.cross;
        let mut sum_ln_f = self.sum_ln_f;
        if let Some(at) = self.converged_at {
            sum_ln_f += (n - at) as f64 * self.f.ln();
            for r in 0..=d {
                for c in 0..=r {
                    cross[r][c] += self.raw[r][c] / self.f;
                }
            }
        }
        let q = cross[0][0];
        let s = DMatrix::from_fn(d, 1, |j, _| cross[1 + j][0]);
        let big_s = DMatrix::from_fn(d, d, |r, c| {
            let (r, c) = (1 + r.max(c), 1 + r.min(c));
            cross[r][c]
        });
        let chol = big_s
            .cholesky()
            .ok_or_else(|| AnalysisError::UnusableModel {
                model: "drift-free model".into(),
                reason: "the diffuse drift states are not identified by the record".into(),
            })?;
        let ln_det: f64 = (0..d).map(|j| 2.0 * chol.l()[(j, j)].ln()).sum();
        let explained = (s.transpose() * chol.solve(&s))[(0, 0)];
        Ok(-0.5 * (n as f64 * LN_2PI + sum_ln_f + q - explained + ln_det))
    }
}

/// The steady states of up to [`LANES`](super::filter::LANES) constant-level AR(1) passes
/// side by side, from `start` to the record's end: each pass's arithmetic is that of
/// [`steady_pass`], so the sums equal a lone run's. Every pass must stand at `start`.
pub(crate) fn run_constant_ar1_lanes(
    passes: &mut [&mut Pass],
    y: &[f64],
    start: usize,
    interrupt: Interrupt,
) -> Result<(), AnalysisError> {
    const L: usize = super::filter::LANES;
    let zero = [0.0; L];
    let mut lanes = ConstantAr1Lanes::<L> {
        am: zero,
        b: zero,
        sy: zero,
        s1: zero,
        yy: zero,
        y1: zero,
        ones: zero,
    };
    for (l, pass) in passes.iter().enumerate().take(L) {
        lanes.am[l] = pass.am[0][0];
        lanes.b[l] = pass.b[0];
        lanes.sy[l] = pass.a[0][0];
        lanes.s1[l] = pass.a[1][0];
        lanes.yy[l] = pass.raw[0][0];
        lanes.y1[l] = pass.raw[1][0];
        lanes.ones[l] = pass.raw[1][1];
    }
    for chunk in y[start..].chunks(POLL_STRIDE) {
        interrupt.check()?;
        lanes.run(chunk);
    }
    for (l, pass) in passes.iter_mut().enumerate().take(L) {
        pass.a[0][0] = lanes.sy[l];
        pass.a[1][0] = lanes.s1[l];
        pass.raw[0][0] = lanes.yy[l];
        pass.raw[1][0] = lanes.y1[l];
        pass.raw[1][1] = lanes.ones[l];
        pass.next = y.len();
    }
    Ok(())
}

/// `L` constant-level AR(1) passes: the predictions of `y` and of the constant column, and
/// the three cross products of their innovations. Unused lanes run a zero model.
struct ConstantAr1Lanes<const L: usize> {
    am: [f64; L],
    b: [f64; L],
    sy: [f64; L],
    s1: [f64; L],
    yy: [f64; L],
    y1: [f64; L],
    ones: [f64; L],
}

impl<const L: usize> ConstantAr1Lanes<L> {
    #[inline(never)]
    fn run(&mut self, y: &[f64]) {
        let Self { am, b, .. } = *self;
        let (mut sy, mut s1) = (self.sy, self.s1);
        let (mut yy, mut y1, mut ones) = (self.yy, self.y1, self.ones);
        for &yi in y {
            for l in 0..L {
                let vy = yi - sy[l];
                let v1 = 1.0 - s1[l];
                yy[l] += vy * vy;
                y1[l] += v1 * vy;
                ones[l] += v1 * v1;
                sy[l] = b[l] * yi + am[l] * sy[l];
                s1[l] = b[l] * 1.0 + am[l] * s1[l];
            }
        }
        (self.sy, self.s1) = (sy, s1);
        (self.yy, self.y1, self.ones) = (yy, y1, ones);
    }
}

/// The steady-state samples `start..end`: each column's innovation against its prediction,
/// their cross products into `raw` (lower triangle), then the prediction's update; for the
/// model's AR order `p` and column count `cols`, fixed at compile time so that the loops
/// unroll.
#[allow(clippy::too_many_arguments)]
fn steady_pass(
    am: &[[f64; P]; P],
    b: &[f64; P],
    p: usize,
    cols: usize,
    y: &[f64],
    start: usize,
    a: &mut [[f64; P]; C],
    raw: &mut [[f64; C]; C],
) {
    match (p, cols) {
        (1, 2) => steady_fixed::<1, 2>(am, b, y, start, a, raw),
        (2, 2) => steady_fixed::<2, 2>(am, b, y, start, a, raw),
        (3, 2) => steady_fixed::<3, 2>(am, b, y, start, a, raw),
        (4, 2) => steady_fixed::<4, 2>(am, b, y, start, a, raw),
        (1, _) => steady_fixed::<1, 3>(am, b, y, start, a, raw),
        (2, _) => steady_fixed::<2, 3>(am, b, y, start, a, raw),
        (3, _) => steady_fixed::<3, 3>(am, b, y, start, a, raw),
        _ => steady_fixed::<4, 3>(am, b, y, start, a, raw),
    }
}

/// [`steady_pass`] for AR order `PP` and `CC` columns; `y` holds the samples from `start`.
#[inline(never)]
fn steady_fixed<const PP: usize, const CC: usize>(
    am: &[[f64; P]; P],
    b: &[f64; P],
    y: &[f64],
    start: usize,
    a: &mut [[f64; P]; C],
    raw: &mut [[f64; C]; C],
) {
    let mut s = [[0.0; PP]; CC];
    for c in 0..CC {
        s[c].copy_from_slice(&a[c][..PP]);
    }
    let mut sums = [[0.0; CC]; CC];
    for r in 0..CC {
        sums[r][..=r].copy_from_slice(&raw[r][..=r]);
    }
    for (offset, &yi) in y.iter().enumerate() {
        let mut x = [0.0; CC];
        x[0] = yi;
        x[1] = 1.0;
        if CC > 2 {
            x[2] = (start + offset) as f64;
        }
        let mut v = [0.0; CC];
        for c in 0..CC {
            v[c] = x[c] - s[c][0];
        }
        for r in 0..CC {
            for c in 0..=r {
                sums[r][c] += v[r] * v[c];
            }
        }
        for c in 0..CC {
            let mut next = [0.0; PP];
            for r in 0..PP {
                let mut sum = b[r] * x[c];
                for j in 0..PP {
                    sum += am[r][j] * s[c][j];
                }
                next[r] = sum;
            }
            s[c] = next;
        }
    }
    for c in 0..CC {
        a[c][..PP].copy_from_slice(&s[c]);
    }
    for r in 0..CC {
        raw[r][..=r].copy_from_slice(&sums[r][..=r]);
    }
}

/// `T x` on the leading p entries.
fn mul_vec(t: &[[f64; P]; P], x: &[f64; P], p: usize) -> [f64; P] {
    let mut out = [0.0; P];
    for r in 0..p {
        out[r] = (0..p).map(|j| t[r][j] * x[j]).sum();
    }
    out
}

/// `T M T'` on the leading p x p block, kept exactly symmetric.
fn congruence(t: &[[f64; P]; P], m: &[[f64; P]; P], p: usize) -> [[f64; P]; P] {
    let mut tm = [[0.0; P]; P];
    for r in 0..p {
        for c in 0..p {
            tm[r][c] = (0..p).map(|j| t[r][j] * m[j][c]).sum();
        }
    }
    let mut out = [[0.0; P]; P];
    for r in 0..p {
        for c in 0..=r {
            let v: f64 = (0..p).map(|j| tm[r][j] * t[c][j]).sum();
            out[r][c] = v;
            out[c][r] = v;
        }
    }
    out
}
