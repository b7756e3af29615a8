//! The modified Allan sum `sum_j (sum_{i=j}^{j+m-1} D_i(m))^2`, the core of the modified
//! Allan and the time deviation, and in the same pass the overlapping Hadamard sum.
//!
//! Reference: W. J. Riley, NIST SP 1065 (2008), sec. 5.2.5, eq. 14: with `Np` phase points
//! the modified Allan variance at `tau = m tau0` is
//! `Mod sigma^2 = sum_{j=0}^{Np-3m} (sum_{i=j}^{j+m-1} D_i)^2 / (2 m^2 tau^2 (Np - 3m + 1))`,
//! `D_i = x_{i+2m} - 2 x_{i+m} + x_i`; `Np - 3m + 1` is the term count Stable32 reports.
//!
//! Algorithm: the inner window slides, `W_{j+1} = W_j + D_{j+m} - D_j`, and
//! `D_{j+m} - D_j` is the Hadamard term `H_j(m)` (`allan/hdev.rs`), so after the first
//! window (O(m)) each term costs one exact `i128` addition (the loop-unrolled form of
//! allantools, after `adev_lib.c`), and the Hadamard terms `H_0..H_{Np-3m-1}` pass through
//! the same loop: their squares are the Hadamard sum. `W_j` stays exact (`|W_j| < m 2^63`),
//! so no rounding accumulates along the slide; each `W_j` and `H_j` is rounded to f64
//! (`hdev::to_f64`) and squared into a plain sum.
//!
//! Contract: `3m <= Np`. Cost: O(Np) per tau for both sums, memory O(1).

use super::hdev::{hadamard_term, to_f64};
use super::phase::PhaseStore;

/// The modified Allan and overlapping Hadamard sums at one factor, in the store's integer
/// units.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ModifiedSums {
    /// `sum_j W_j^2` over `Np - 3m + 1` terms.
    pub(crate) modified: (f64, usize),
    /// `sum_j H_j^2` over `Np - 3m` terms; `None` when `3m = Np`.
    pub(crate) hadamard: Option<(f64, usize)>,
}

/// Both sums at factor `m`; `None` when `m = 0` or `3m > Np`.
pub(crate) fn modified_sums(store: &PhaseStore, m: usize) -> Option<ModifiedSums> {
    let np = store.len();
    if m == 0 || 3 * m > np {
        return None;
    }
    let had_terms = np - 3 * m;
    let p = store.points();
    let mut window: i128 = (0..m)
        .map(|i| {
            let a = i128::from(p[i + 2 * m].wrapping_sub(p[i + m]));
            let b = i128::from(p[i + m].wrapping_sub(p[i]));
            a - b
        })
        .sum();
    let first = to_f64(window);
    let (mut wsum, mut hsum) = (first * first, 0.0);
    for j in 0..had_terms {
        let h = hadamard_term(p, j, m);
        window += h;
        let (hf, wf) = (to_f64(h), to_f64(window));
        hsum += hf * hf;
        wsum += wf * wf;
    }
    Some(ModifiedSums {
        modified: (wsum, had_terms + 1),
        hadamard: (had_terms > 0).then_some((hsum, had_terms)),
    })
}
