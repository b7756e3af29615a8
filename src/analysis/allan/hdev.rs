//! The overlapping Hadamard sum `sum_j H_j(m)^2`, the core of the Hadamard deviation.
//!
//! Reference: W. J. Riley, NIST SP 1065 (2008), sec. 5.2.9, eq. 20: with `Np` phase points
//! the overlapping Hadamard variance at `tau = m tau0` is
//! `sigma^2 = sum_{j=0}^{Np-3m-1} H_j^2 / (6 tau^2 (Np - 3m))`,
//! `H_j = x_{j+3m} - 3 x_{j+2m} + 3 x_{j+m} - x_j` (a third difference, blind to a linear
//! frequency drift); `Np - 3m` is the term count Stable32 reports.
//!
//! Exactness: `H_j` is formed from the store's three phase differences over `m` samples
//! (each an exact `i64`, `allan/phase.rs`), in `i64` where the store's bounds keep every
//! `|H_j| < 2^63` and in `i128` otherwise, so it is exact, and rounded to f64 before it is
//! squared into the sum.
//!
//! The sum is formed in the pass of the modified Allan sum (`allan/mdev.rs`), whose sliding
//! window moves by exactly `H_j`. Contract: `3m < Np`. Cost: O(Np) per tau, memory O(1).

/// `H_j(m)` exactly, from the phase `p`; needs `j + 3m < p.len()`.
#[inline(always)]
pub(super) fn hadamard_term(p: &[i64], j: usize, m: usize) -> i128 {
    let a = i128::from(p[j + 3 * m].wrapping_sub(p[j + 2 * m]));
    let b = i128::from(p[j + 2 * m].wrapping_sub(p[j + m]));
    let c = i128::from(p[j + m].wrapping_sub(p[j]));
    a - 2 * b + c
}

/// `H_j(m)` from `P_j, P_{j+m}, P_{j+2m}, P_{j+3m}` in wrapping `i64` arithmetic: exact
/// when `|H_j| < 2^63`, which the caller guarantees from the store's bounds.
#[inline(always)]
pub(super) fn hadamard_term_i64(p0: i64, p1: i64, p2: i64, p3: i64) -> i64 {
    let a = p3.wrapping_sub(p2);
    let b = p2.wrapping_sub(p1);
    let c = p1.wrapping_sub(p0);
    a.wrapping_sub(b.wrapping_add(b)).wrapping_add(c)
}

/// An exact integer `|v| < 2^95` as f64, within two roundings (relative error below
/// `2^-52`): the high part `v >> 32` converts by the hardware's `i64` conversion, the low 32
/// bits are exact in f64, and `hi 2^32` is exact. The sums here are bounded that way (at
/// most `m < 2^32` terms of an `i64`). `i128 as f64` rounds once but is a library call, too
/// slow for a per-term conversion.
#[inline(always)]
pub(super) fn to_f64(v: i128) -> f64 {
    let hi = (v >> 32) as i64;
    let lo = (v as u64 & 0xFFFF_FFFF) as f64;
    hi as f64 * 4_294_967_296.0 + lo
}
