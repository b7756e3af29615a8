//! Plain statistics for the simulation tests, written out directly (no crate code), with the
//! large-sample standard errors the tests use as tolerances.
#![allow(dead_code)]

/// Sample mean.
pub fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// Biased sample autocovariance at lags 0..=max_lag (divide by N, mean removed).
pub fn autocov(x: &[f64], max_lag: usize) -> Vec<f64> {
    let m = mean(x);
    let n = x.len();
    (0..=max_lag)
        .map(|k| {
            let mut s = 0.0;
            for i in 0..n - k {
                s += (x[i] - m) * (x[i + k] - m);
            }
            s / n as f64
        })
        .collect()
}

/// Sample autocorrelation r_k = c_k / c_0 at lags 0..=max_lag.
pub fn acf(x: &[f64], max_lag: usize) -> Vec<f64> {
    let c = autocov(x, max_lag);
    c.iter().map(|v| v / c[0]).collect()
}

/// Large-sample standard error of the sample variance of a Gaussian series with
/// autocovariance `c(j)`: Var(c_0 hat) ~ (2/N) sum_{j=-inf..inf} c_j^2 (Bartlett 1946).
pub fn variance_se(c: impl Fn(usize) -> f64, n: usize, terms: usize) -> f64 {
    let mut s = c(0).powi(2);
    for j in 1..terms {
        s += 2.0 * c(j).powi(2);
    }
    (2.0 * s / n as f64).sqrt()
}

/// Bartlett's large-sample standard error of r_k for a Gaussian series with ACF `rho(j)`
/// (j >= 0; rho(-j) = rho(j)):
/// Var(r_k) ~ (1/N) sum_j [rho_j^2 + rho_{j+k} rho_{j-k} - 4 rho_k rho_j rho_{j-k}
///                         + 2 rho_j^2 rho_k^2].
pub fn acf_se(rho: impl Fn(usize) -> f64, k: usize, n: usize, terms: usize) -> f64 {
    let r = |j: i64| rho(j.unsigned_abs() as usize);
    let k = k as i64;
    let rk = r(k);
    let mut s = 0.0;
    for j in -(terms as i64)..=(terms as i64) {
        s += r(j).powi(2) + r(j + k) * r(j - k) - 4.0 * rk * r(j) * r(j - k)
            + 2.0 * r(j).powi(2) * rk * rk;
    }
    (s / n as f64).sqrt()
}

/// Overlapping Allan deviation of `x` treated as "frequency" data at averaging factor m:
/// sigma^2 = 1/(2 (N - 2m + 1)) sum_i (ybar_{i+m} - ybar_i)^2, ybar_i = mean of x[i..i+m].
pub fn oadev(x: &[f64], m: usize) -> f64 {
    let n = x.len();
    assert!(n >= 2 * m, "record too short for m = {m}");
    let x0 = mean(x);
    let mut prefix = Vec::with_capacity(n + 1);
    prefix.push(0.0);
    let mut s = 0.0;
    for v in x {
        s += v - x0;
        prefix.push(s);
    }
    let terms = n - 2 * m + 1;
    let mut sum = 0.0;
    for i in 0..terms {
        let first = prefix[i + m] - prefix[i];
        let second = prefix[i + 2 * m] - prefix[i + m];
        let d = (second - first) / m as f64;
        sum += d * d;
    }
    (sum / (2.0 * terms as f64)).sqrt()
}

/// Asserts |got - want| <= k * se and prints the margin in standard errors.
pub fn assert_within(what: &str, got: f64, want: f64, se: f64, k: f64) {
    let z = (got - want) / se;
    eprintln!("{what}: got {got:.6}, expected {want:.6}, se {se:.3e}, z = {z:+.2}");
    assert!(
        z.abs() <= k,
        "{what}: got {got}, expected {want}, {z:.2} standard errors off (limit {k})"
    );
}
