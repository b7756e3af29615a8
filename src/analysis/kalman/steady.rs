//! The steady-state loop of the Kalman filter: once the gain has converged, each sample is
//! `predicted = C s`, `v = y - predicted`, `filtered = predicted + (C K) v`,
//! `s <- A s + b y` with `A = T (I - K C)` and `b = T K` (Durbin & Koopman 2012, sec. 4.3.4).
//!
//! Contract: [`SteadyState::run`] filters until the first non-finite sample, writes the
//! filtered values and innovations asked for, adds the squared innovations to the running
//! sum, and leaves the state as a single call over the concatenated input would (chunked
//! input gives the batch output bit for bit).
//!
//! For m <= 8 the loop runs on fixed-size arrays, specialised to the sparsity of `A` found
//! when the steady state is entered ([`Structure`]: the Harvey form's observer pattern, the
//! paper's companion pattern, or dense), so structural zeros and ones cost nothing. The loop
//! is bound by the dependency from one sample's state to the next, so the component `s_0`,
//! the only short feedback loop, is carried ahead of the others. Above m = 8 a dense loop
//! over slices runs. The specialisation is kept because the full pipeline depends on it (the
//! A/B in BENCHMARKS.md, "A/B: linear-algebra core").
//! Complexity: O(m^2) per sample, O(m^2) memory, no allocation per sample.

// Matrix code indexes rows and columns explicitly; iterator chains would hide the formulas.
#![allow(clippy::needless_range_loop)]

use nalgebra::{DMatrix, DVector};

/// Coefficients of the steady-state recursion.
#[derive(Debug, Clone)]
pub(super) struct SteadyState {
    /// `A = T (I - K C)`, row-major m x m.
    a: Vec<f64>,
    /// `b = T K`.
    b: Vec<f64>,
    c: Vec<f64>,
    /// `C K`.
    ck: f64,
    structure: Structure,
    /// Scratch of the dense loop.
    next: Vec<f64>,
}

impl SteadyState {
    pub(super) fn new(a: &DMatrix<f64>, b: &DVector<f64>, c: &DVector<f64>, ck: f64) -> Self {
        let m = c.len();
        let a_rows: Vec<f64> = (0..m * m).map(|k| a[(k / m, k % m)]).collect();
        let structure = Structure::detect(&a_rows, c.as_slice(), m);
        SteadyState {
            a: a_rows,
            b: b.as_slice().to_vec(),
            c: c.as_slice().to_vec(),
            ck,
            structure,
            next: vec![0.0; m],
        }
    }

    /// Filters `y` from the state `s` (see the module doc); returns the samples filtered.
    pub(super) fn run<const WF: bool, const WV: bool>(
        &mut self,
        s: &mut [f64],
        ssq: &mut f64,
        y: &[f64],
        f: &mut [f64],
        v: &mut [f64],
    ) -> usize {
        match s.len() {
            1 => self.fixed::<1, WF, WV>(s, ssq, y, f, v),
            2 => self.fixed::<2, WF, WV>(s, ssq, y, f, v),
            3 => self.fixed::<3, WF, WV>(s, ssq, y, f, v),
            4 => self.fixed::<4, WF, WV>(s, ssq, y, f, v),
            5 => self.fixed::<5, WF, WV>(s, ssq, y, f, v),
            6 => self.fixed::<6, WF, WV>(s, ssq, y, f, v),
            7 => self.fixed::<7, WF, WV>(s, ssq, y, f, v),
            8 => self.fixed::<8, WF, WV>(s, ssq, y, f, v),
            _ => self.dense::<WF, WV>(s, ssq, y, f, v),
        }
    }

    /// The steady-state loop for a fixed dimension M, specialised to the structure.
    fn fixed<const M: usize, const WF: bool, const WV: bool>(
        &self,
        state: &mut [f64],
        ssq: &mut f64,
        y: &[f64],
        out_f: &mut [f64],
        out_v: &mut [f64],
    ) -> usize {
        let st = self;
        let mut s = [0.0; M];
        s.copy_from_slice(state);
        let mut b = [0.0; M];
        b.copy_from_slice(&st.b);
        let column0 = || {
            let mut a0 = [0.0; M];
            for i in 0..M {
                a0[i] = st.a[i * M];
            }
            a0
        };
        let n = match st.structure {
            Structure::Observer => {
                let rec = ObserverStep { a0: column0(), b };
                steady_loop::<M, WF, WV, _>(&rec, st.ck, &mut s, ssq, y, out_f, out_v)
            }
            Structure::Companion => {
                let mut row0 = [0.0; M];
                row0.copy_from_slice(&st.a[..M]);
                let rec = CompanionStep {
                    a0: column0(),
                    row0,
                    b,
                };
                steady_loop::<M, WF, WV, _>(&rec, st.ck, &mut s, ssq, y, out_f, out_v)
            }
            Structure::Dense => {
                let mut a = [[0.0; M]; M];
                for (i, row) in a.iter_mut().enumerate() {
                    row.copy_from_slice(&st.a[i * M..(i + 1) * M]);
                }
                let mut c = [0.0; M];
                c.copy_from_slice(&st.c);
                let rec = DenseStep { a, b, c };
                steady_loop::<M, WF, WV, _>(&rec, st.ck, &mut s, ssq, y, out_f, out_v)
            }
        };
        state.copy_from_slice(&s);
        n
    }

    /// The steady-state loop for dimensions above 8: dense, over slices.
    fn dense<const WF: bool, const WV: bool>(
        &mut self,
        s: &mut [f64],
        ssq: &mut f64,
        y: &[f64],
        out_f: &mut [f64],
        out_v: &mut [f64],
    ) -> usize {
        let m = s.len();
        let mut sum = *ssq;
        let mut n = 0;
        for (k, &yk) in y.iter().enumerate() {
            if !yk.is_finite() {
                break;
            }
            let pred = dot(&self.c, s);
            let v = yk - pred;
            if WF {
                out_f[k] = pred + self.ck * v;
            }
            if WV {
                out_v[k] = v;
            }
            sum += v * v;
            for i in 0..m {
                let mut acc = self.b[i] * yk;
                for j in 0..m {
                    acc += self.a[i * m + j] * s[j];
                }
                self.next[i] = acc;
            }
            s.copy_from_slice(&self.next);
            n = k + 1;
        }
        *ssq = sum;
        n
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).fold(0.0, |acc, (x, y)| acc + x * y)
}

#[inline(always)]
fn dot_fixed<const M: usize>(a: &[f64; M], b: &[f64; M]) -> f64 {
    let mut acc = 0.0;
    for i in 0..M {
        acc += a[i] * b[i];
    }
    acc
}

/// The sparsity of the steady-state recursion, found by exact comparison when it is built.
/// With `C = e_1` only the first column of `A` differs from `T`, so the two ARMA forms keep
/// their pattern. Skipping the structural zeros and ones matters because the loop is bound
/// by the latency of the dependency chain from one sample to the next, not by arithmetic: a
/// term `0 * s_j` still lengthens that chain.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Structure {
    /// `C = e_1`, `A[i][j] = [j == i + 1]` for `j >= 1` (the Harvey form):
    /// `s_i' = (b_i y + s_{i+1}) + A[i][0] s_0`.
    Observer,
    /// `C = e_1`, `A[i][j] = [j == i - 1]` for `i, j >= 1` (the paper's companion form):
    /// `s_0' = (b_0 y + sum_{j>=1} A[0][j] s_j) + A[0][0] s_0`, `s_1' = b_1 y + A[1][0] s_0`,
    /// `s_i' = (b_i y + s_{i-1}) + A[i][0] s_0`.
    Companion,
    /// No known pattern: `s' = A s + b y`, `predicted = C s`.
    Dense,
}

impl Structure {
    fn detect(a: &[f64], c: &[f64], m: usize) -> Structure {
        let c_is_e1 = c[0] == 1.0 && c[1..].iter().all(|&v| v == 0.0);
        let pattern = |f: &dyn Fn(usize, usize) -> Option<f64>| {
            (0..m).all(|i| (1..m).all(|j| f(i, j).is_none_or(|want| a[i * m + j] == want)))
        };
        let one = |b: bool| if b { 1.0 } else { 0.0 };
        if c_is_e1 && pattern(&|i, j| Some(one(j == i + 1))) {
            Structure::Observer
        } else if c_is_e1 && pattern(&|i, j| (i >= 1).then(|| one(j + 1 == i))) {
            Structure::Companion
        } else {
            Structure::Dense
        }
    }
}

/// One steady-state step of a fixed dimension M, split so that the loop can keep the
/// component s_0 (the one the prediction depends on, and the only short feedback loop) apart
/// from the others; see [`steady_loop`].
trait Recurrence<const M: usize> {
    /// `C s`.
    fn predicted(&self, s: &[f64; M]) -> f64;
    /// Component 0 of the next state.
    fn head(&self, s: &[f64; M], y: f64) -> f64;
    /// Components 1.. of the next state (component 0 is left 0).
    fn rest(&self, s: &[f64; M], y: f64) -> [f64; M];
}

struct ObserverStep<const M: usize> {
    a0: [f64; M],
    b: [f64; M],
}

impl<const M: usize> Recurrence<M> for ObserverStep<M> {
    #[inline(always)]
    fn predicted(&self, s: &[f64; M]) -> f64 {
        s[0]
    }
    #[inline(always)]
    fn head(&self, s: &[f64; M], y: f64) -> f64 {
        // The product with s_0 joins last: s_1 is ready one add earlier.
        let shifted = if M > 1 {
            self.b[0] * y + s[1]
        } else {
            self.b[0] * y
        };
        shifted + self.a0[0] * s[0]
    }
    #[inline(always)]
    fn rest(&self, s: &[f64; M], y: f64) -> [f64; M] {
        let mut n = [0.0; M];
        for i in 1..M {
            let shifted = if i + 1 < M {
                self.b[i] * y + s[i + 1]
            } else {
                self.b[i] * y
            };
            n[i] = shifted + self.a0[i] * s[0];
        }
        n
    }
}

struct CompanionStep<const M: usize> {
    a0: [f64; M],
    row0: [f64; M],
    b: [f64; M],
}

impl<const M: usize> Recurrence<M> for CompanionStep<M> {
    #[inline(always)]
    fn predicted(&self, s: &[f64; M]) -> f64 {
        s[0]
    }
    #[inline(always)]
    fn head(&self, s: &[f64; M], y: f64) -> f64 {
        let mut acc = self.b[0] * y;
        for j in 1..M {
            acc += self.row0[j] * s[j];
        }
        acc + self.a0[0] * s[0]
    }
    #[inline(always)]
    fn rest(&self, s: &[f64; M], y: f64) -> [f64; M] {
        let mut n = [0.0; M];
        for i in 1..M {
            let shifted = if i >= 2 {
                self.b[i] * y + s[i - 1]
            } else {
                self.b[i] * y
            };
            n[i] = shifted + self.a0[i] * s[0];
        }
        n
    }
}

struct DenseStep<const M: usize> {
    a: [[f64; M]; M],
    b: [f64; M],
    c: [f64; M],
}

impl<const M: usize> DenseStep<M> {
    #[inline(always)]
    fn row(&self, i: usize, s: &[f64; M], y: f64) -> f64 {
        // The diagonal term joins last, so each component's own feedback loop is as short
        // as it can be.
        let mut acc = self.b[i] * y;
        for j in 0..M {
            if j != i {
                acc += self.a[i][j] * s[j];
            }
        }
        acc + self.a[i][i] * s[i]
    }
}

impl<const M: usize> Recurrence<M> for DenseStep<M> {
    #[inline(always)]
    fn predicted(&self, s: &[f64; M]) -> f64 {
        dot_fixed(&self.c, s)
    }
    #[inline(always)]
    fn head(&self, s: &[f64; M], y: f64) -> f64 {
        self.row(0, s, y)
    }
    #[inline(always)]
    fn rest(&self, s: &[f64; M], y: f64) -> [f64; M] {
        let mut n = [0.0; M];
        for i in 1..M {
            n[i] = self.row(i, s, y);
        }
        n
    }
}

/// The steady-state loop with the state in registers. Writes the filtered values (if `WF`)
/// and innovations (if `WV`), adds the squared innovations to `ssq`, stops before a
/// non-finite sample and returns how many samples it filtered.
///
/// The loop is bound by the latency from one sample's state to the next, not by arithmetic.
/// Computing all components of the next state side by side invites the compiler to pack
/// them into vector registers, and the shuffles that needs lengthen the s_0 feedback loop.
/// So components 1.. of state k are computed
/// at the start of step k, from state k-1 and y(k-1), and only s_0 is carried ahead: the
/// same operations in the same order, hence the same numbers, with nothing to pack.
/// Kept out of line so that each instantiation is register-allocated on its own.
#[inline(never)]
fn steady_loop<const M: usize, const WF: bool, const WV: bool, R: Recurrence<M>>(
    rec: &R,
    ck: f64,
    s: &mut [f64; M],
    ssq: &mut f64,
    y: &[f64],
    out_f: &mut [f64],
    out_v: &mut [f64],
) -> usize {
    let n = y.len();
    // Length checks once here, so the loop carries none.
    let out_f = if WF { &mut out_f[..n] } else { out_f };
    let out_v = if WV { &mut out_v[..n] } else { out_v };
    let mut sum = *ssq;
    let mut cur = *s;
    let mut prev = cur;
    let mut y_prev = 0.0;
    let mut done = 0;
    for k in 0..n {
        let yk = y[k];
        if !yk.is_finite() {
            break;
        }
        if k > 0 {
            let r = rec.rest(&prev, y_prev);
            cur[1..].copy_from_slice(&r[1..]);
        }
        let pred = rec.predicted(&cur);
        let v = yk - pred;
        if WF {
            out_f[k] = pred + ck * v;
        }
        if WV {
            out_v[k] = v;
        }
        sum += v * v;
        let head = rec.head(&cur, yk);
        prev = cur;
        y_prev = yk;
        cur[0] = head;
        done = k + 1;
    }
    if done > 0 {
        let r = rec.rest(&prev, y_prev);
        cur[1..].copy_from_slice(&r[1..]);
        *s = cur;
    }
    *ssq = sum;
    done
}
