//! The modified Allan sum `sum_j (sum_{i=j}^{j+m-1} D_i(m))^2`, the core of the modified
//! Allan and the time deviation.
//!
//! Reference: W. J. Riley, NIST SP 1065 (2008), sec. 5.2.5, eq. 14: with `Np` phase points
//! the modified Allan variance at `tau = m tau0` is
//! `Mod sigma^2 = sum_{j=0}^{Np-3m} (sum_{i=j}^{j+m-1} D_i)^2 / (2 m^2 tau^2 (Np - 3m + 1))`,
//! `D_i = x_{i+2m} - 2 x_{i+m} + x_i`; `Np - 3m + 1` is the term count Stable32 reports.
//!
//! Algorithm: the inner window slides, `W_{j+1} = W_j + D_{j+m} - D_j`, and
//! `D_{j+m} - D_j` is the Hadamard term `H_j(m)` (`allan/hdev.rs`), so after the first
//! window (O(m)) each term costs one exact `i128` addition (the loop-unrolled form of
//! allantools, after `adev_lib.c`). `W_j` stays exact, so no rounding accumulates along the
//! slide; each `W_j` is rounded once to f64 and squared into a plain sum.
//!
//! Contract: `3m <= Np`. Cost: O(Np) per tau, memory O(1).

use super::hdev::{hadamard_term, to_f64};
use super::phase::PhaseStore;

/// `(sum_j W_j(m)^2, Np - 3m + 1)` in the store's integer units; `None` when `3m > Np`.
pub(crate) fn modified_sum(store: &PhaseStore, m: usize) -> Option<(f64, usize)> {
    let np = store.len();
    if m == 0 || 3 * m > np {
        return None;
    }
    let terms = np - 3 * m + 1;
    let p = store.points();
    let d = |i: usize| {
        let a = p[i + 2 * m].wrapping_sub(p[i + m]) as i128;
        let b = p[i + m].wrapping_sub(p[i]) as i128;
        a - b
    };
    let mut window: i128 = (0..m).map(d).sum();
    let first = to_f64(window);
    let mut sum = first * first;
    for j in 0..terms - 1 {
        window += hadamard_term(p, j, m);
        let w = to_f64(window);
        sum += w * w;
    }
    Some((sum, terms))
}
