//! The overlapping Hadamard sum `sum_j H_j(m)^2`, the core of the Hadamard deviation.
//!
//! Reference: W. J. Riley, NIST SP 1065 (2008), sec. 5.2.9, eq. 20: with `Np` phase points
//! the overlapping Hadamard variance at `tau = m tau0` is
//! `sigma^2 = sum_{j=0}^{Np-3m-1} H_j^2 / (6 tau^2 (Np - 3m))`,
//! `H_j = x_{j+3m} - 3 x_{j+2m} + 3 x_{j+m} - x_j` (a third difference, blind to a linear
//! frequency drift); `Np - 3m` is the term count Stable32 reports.
//!
//! Exactness: `H_j` is formed from the store's three phase differences over `m` samples
//! (each an exact `i64`, `allan/phase.rs`) in `i128`, so it is exact; each term is rounded
//! once to f64 and squared into a plain sum.
//!
//! Contract: `3m < Np`. Cost: O(Np) per tau, memory O(1).

use super::phase::PhaseStore;

/// `H_j(m)` exactly, from the phase `p` (see the module doc); needs `j + 3m < p.len()`.
#[inline(always)]
pub(super) fn hadamard_term(p: &[i64], j: usize, m: usize) -> i128 {
    let a = p[j + 3 * m].wrapping_sub(p[j + 2 * m]) as i128;
    let b = p[j + 2 * m].wrapping_sub(p[j + m]) as i128;
    let c = p[j + m].wrapping_sub(p[j]) as i128;
    a - 2 * b + c
}

/// An exact integer rounded once to the nearest f64 (the common `i64` case by the single
/// hardware conversion).
#[inline(always)]
pub(super) fn to_f64(v: i128) -> f64 {
    match i64::try_from(v) {
        Ok(small) => small as f64,
        Err(_) => v as f64,
    }
}

/// `(sum_j H_j(m)^2, Np - 3m)` in the store's integer units; `None` when `3m >= Np`.
pub(crate) fn hadamard_sum(store: &PhaseStore, m: usize) -> Option<(f64, usize)> {
    let np = store.len();
    if m == 0 || 3 * m >= np {
        return None;
    }
    let terms = np - 3 * m;
    let p = store.points();
    let sum = (0..terms)
        .map(|j| {
            let h = to_f64(hadamard_term(p, j, m));
            h * h
        })
        .sum();
    Some((sum, terms))
}
