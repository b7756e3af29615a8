//! Shared by the preprocessing and spectrum tests: readers for the statsmodels reference
//! (`tests/data/ref_series.csv`, `tests/data/ref_results.json`, see `tests/data/README.md`),
//! a relative-error assertion, and a small seeded normal generator independent of the crate.

#![allow(dead_code)] // each test file uses its own subset

use serde_json::Value;

/// Column `col` of `tests/data/ref_series.csv` (header skipped).
pub fn ref_column(col: usize) -> Vec<f64> {
    let text = std::fs::read_to_string("tests/data/ref_series.csv").expect("ref_series.csv");
    text.lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            l.split(',')
                .nth(col)
                .expect("column")
                .trim()
                .parse()
                .expect("number")
        })
        .collect()
}

/// `tests/data/ref_results.json`, parsed.
pub fn ref_results() -> Value {
    let text = std::fs::read_to_string("tests/data/ref_results.json").expect("ref_results.json");
    serde_json::from_str(&text).expect("valid JSON")
}

/// The number at `path` (object keys) in `v`.
pub fn num(v: &Value, path: &[&str]) -> f64 {
    path.iter()
        .fold(v, |v, k| &v[*k])
        .as_f64()
        .unwrap_or_else(|| panic!("missing number at {path:?}"))
}

/// Asserts `|got - want| / |want| <= tol`.
pub fn assert_rel(got: f64, want: f64, tol: f64, what: &str) {
    let rel = ((got - want) / want).abs();
    assert!(
        rel <= tol,
        "{what}: got {got:e}, want {want:e}, relative error {rel:e} > {tol:e}"
    );
}

/// Small seeded generator (xorshift64*) with Box-Muller normals, independent of the crate.
pub struct Rng(pub u64);

impl Rng {
    /// Uniform on (0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let v = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D);
        ((v >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    /// Standard normal.
    pub fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}
