//! Shared helpers of the Allan deviation tests: readers for the reference tables in
//! `tests/data/allan/` (Stable32 format, see `tests/data/README.md`) and a seeded generator.
#![allow(dead_code)]

use std::path::PathBuf;

/// One row of a Stable32 result table: `AF Tau # Alpha MinSigma Sigma MaxSigma`.
#[derive(Debug, Clone, Copy)]
pub struct Row {
    pub af: usize,
    pub tau: f64,
    pub terms: usize,
    pub alpha: i32,
    pub min: f64,
    pub dev: f64,
    pub max: f64,
}

pub fn data_path(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/allan")
        .join(rel)
}

fn read(rel: &str) -> String {
    let p = data_path(rel);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("cannot read {}: {e}", p.display()))
}

/// Rows of a Stable32 table (lines starting with `#` are headers or disabled rows).
pub fn stable32_table(rel: &str) -> Vec<Row> {
    read(rel)
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            assert_eq!(f.len(), 7, "expected 7 columns in {rel}: {l}");
            Row {
                af: f[0].parse().unwrap(),
                tau: f[1].parse().unwrap(),
                terms: f[2].parse().unwrap(),
                alpha: f[3].parse().unwrap(),
                min: f[4].parse().unwrap(),
                dev: f[5].parse().unwrap(),
                max: f[6].parse().unwrap(),
            }
        })
        .collect()
}

/// One numeric column (0-based) of a whitespace-separated data file; `#` lines skipped,
/// rows without that column skipped.
pub fn column(rel: &str, col: usize) -> Vec<f64> {
    read(rel)
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .filter_map(|l| l.split_whitespace().nth(col).map(|v| v.parse().unwrap()))
        .collect()
}

pub fn rel_err(a: f64, b: f64) -> f64 {
    if a == b { 0.0 } else { (a - b).abs() / b.abs() }
}

/// SplitMix64 (Steele, Lea, Flood 2014) with Box-Muller normals: a small, fully specified
/// seeded generator so the analytic tests do not depend on any crate's stream.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in (0, 1].
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }

    pub fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}
