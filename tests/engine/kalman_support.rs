//! Shared readers for the Kalman tests: the reference series CSV and the reference JSON.
#![allow(dead_code)]

use serde_json::Value;

/// Columns of tests/data/ref_series.csv.
pub struct Series {
    pub z_nm: Vec<f64>,
    pub x_nm: Vec<f64>,
}

pub fn series() -> Series {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/ref_series.csv"
    ))
    .expect("read ref_series.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let zi = header
        .iter()
        .position(|h| *h == "z_nm")
        .expect("z_nm column");
    let xi = header
        .iter()
        .position(|h| *h == "x_nm")
        .expect("x_nm column");
    let (mut z_nm, mut x_nm) = (Vec::new(), Vec::new());
    for line in lines.filter(|l| !l.trim().is_empty()) {
        let f: Vec<&str> = line.split(',').collect();
        z_nm.push(f[zi].trim().parse().expect("z value"));
        x_nm.push(f[xi].trim().parse().expect("x value"));
    }
    Series { z_nm, x_nm }
}

pub fn results() -> Value {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/ref_results.json"
    ))
    .expect("read ref_results.json");
    serde_json::from_str(&text).expect("parse ref_results.json")
}

pub fn demeaned(x: &[f64]) -> Vec<f64> {
    let mean = x.iter().sum::<f64>() / x.len() as f64;
    x.iter().map(|v| v - mean).collect()
}

pub fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|e| e.as_f64().expect("number"))
        .collect()
}

pub fn matrix(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().expect("array").iter().map(f64s).collect()
}

/// The rows of a state-space matrix, to compare with the reference's nested arrays.
pub fn rows(m: &nalgebra::DMatrix<f64>) -> Vec<Vec<f64>> {
    m.row_iter().map(|r| r.iter().copied().collect()).collect()
}

pub fn num(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

/// |a - b| <= tol * max(|b|, floor), with a message naming what differs.
pub fn assert_rel(what: &str, a: f64, b: f64, tol: f64, floor: f64) {
    let err = (a - b).abs() / b.abs().max(floor);
    assert!(
        err <= tol,
        "{what}: got {a:.17e}, reference {b:.17e}, relative error {err:.3e} > {tol:e}"
    );
}

/// Element-wise relative comparison; `floor` is the magnitude below which the error is taken
/// as absolute relative to `floor` (for values near zero).
pub fn assert_all_rel(what: &str, a: &[f64], b: &[f64], tol: f64, floor: f64) {
    assert_eq!(a.len(), b.len(), "{what}: length");
    let mut worst = 0.0f64;
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        let err = (x - y).abs() / y.abs().max(floor);
        assert!(
            err <= tol,
            "{what}[{i}]: got {x:.17e}, reference {y:.17e}, relative error {err:.3e} > {tol:e}"
        );
        worst = worst.max(err);
    }
    eprintln!("{what}: worst relative error {worst:.3e}");
}

/// A small deterministic normal generator (xorshift64* + Box-Muller), so tests need no
/// external data beyond tests/data.
pub struct Normal(u64);

impl Normal {
    pub fn new(seed: u64) -> Self {
        Normal(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    pub fn uniform(&mut self) -> f64 {
        let s = &mut self.0;
        *s ^= *s >> 12;
        *s ^= *s << 25;
        *s ^= *s >> 27;
        ((s.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    pub fn sample(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// Simulates `n` samples of the ARMA ("+" MA) model after a burn-in of 2000.
pub fn simulate_arma(phi: &[f64], theta: &[f64], sigma2: f64, n: usize, seed: u64) -> Vec<f64> {
    let mut g = Normal::new(seed);
    let burn = 2000;
    let (mut x, mut a) = (vec![0.0; n + burn], vec![0.0; n + burn]);
    for t in 0..n + burn {
        a[t] = sigma2.sqrt() * g.sample();
        let mut v = a[t];
        for (i, p) in phi.iter().enumerate() {
            if t > i {
                v += p * x[t - 1 - i];
            }
        }
        for (j, th) in theta.iter().enumerate() {
            if t > j {
                v += th * a[t - 1 - j];
            }
        }
        x[t] = v;
    }
    x.split_off(burn)
}

/// ARMA autocovariances gamma(0..=lags) from the MA(infinity) weights psi_j
/// (psi_0 = 1, psi_j = theta_j + sum_i phi_i psi_{j-i}), truncated at `terms` weights:
/// gamma(k) = sigma2 sum_j psi_j psi_{j+k}. Independent of any state-space computation.
pub fn arma_autocov(
    phi: &[f64],
    theta: &[f64],
    sigma2: f64,
    lags: usize,
    terms: usize,
) -> Vec<f64> {
    let mut psi = vec![0.0; terms + lags];
    for j in 0..psi.len() {
        let mut v = if j == 0 {
            1.0
        } else {
            theta.get(j - 1).copied().unwrap_or(0.0)
        };
        for (i, p) in phi.iter().enumerate() {
            if j > i {
                v += p * psi[j - 1 - i];
            }
        }
        psi[j] = v;
    }
    (0..=lags)
        .map(|k| sigma2 * (0..terms).map(|j| psi[j] * psi[j + k]).sum::<f64>())
        .collect()
}

/// Exact Gaussian log-likelihood and one-step prediction errors of a zero-mean stationary
/// series with autocovariances `gamma` (length >= x.len()), by the Durbin-Levinson recursion
/// (Brockwell & Davis, Time Series: Theory and Methods, 1991, sec. 5.2): O(n^2).
pub fn durbin_levinson_loglik(x: &[f64], gamma: &[f64]) -> (f64, Vec<f64>, Vec<f64>) {
    let n = x.len();
    let mut phi: Vec<f64> = Vec::new();
    let mut f = gamma[0];
    let (mut innov, mut vars) = (Vec::with_capacity(n), Vec::with_capacity(n));
    let mut ll = 0.0;
    for t in 0..n {
        if t > 0 {
            // Order-t predictor from order t-1.
            let num = gamma[t] - (0..t - 1).map(|j| phi[j] * gamma[t - 1 - j]).sum::<f64>();
            let k = num / f;
            let prev = phi.clone();
            phi = (0..t - 1).map(|j| prev[j] - k * prev[t - 2 - j]).collect();
            phi.push(k);
            f *= 1.0 - k * k;
        }
        let pred: f64 = (0..t).map(|j| phi[j] * x[t - 1 - j]).sum();
        let v = x[t] - pred;
        ll += (2.0 * std::f64::consts::PI * f).ln() + v * v / f;
        innov.push(v);
        vars.push(f);
    }
    (-0.5 * ll, innov, vars)
}

/// Population variance (divide by N), as numpy's default `var`.
pub fn var_pop(x: &[f64]) -> f64 {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / n
}
