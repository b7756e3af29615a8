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
//! window (O(m)) each term costs one exact integer addition (the loop-unrolled form of
//! allantools, after `adev_lib.c`), and the Hadamard terms `H_0..H_{Np-3m-1}` pass through
//! the same loop: their squares are the Hadamard sum. `W_j` stays exact (`i64` where the
//! store's bounds keep `|W_j| < 2^63`, else `i128`; `|W_j| < m 2^63`), so no rounding
//! accumulates along the slide; each `W_j` and `H_j` is rounded to f64
//! (`hdev::to_f64`) and squared into one of four lane sums (term `j` into lane `j mod 4`),
//! added pairwise at the end.
//!
//! Contract: `3m <= Np`. Cost: O(Np) per tau for both sums, memory O(1).

use super::DataKind;
use super::hdev::{hadamard_term, hadamard_term_i64, to_f64};
use super::phase::PhaseStore;
use crate::analysis::interrupt::{Interrupt, POLL_STRIDE};

/// Independent accumulators of each sum.
const LANES: usize = 4;

/// The modified Allan and overlapping Hadamard sums at one factor, in the store's integer
/// units.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ModifiedSums {
    /// `sum_j W_j^2` over `Np - 3m + 1` terms.
    pub(crate) modified: (f64, usize),
    /// `sum_j H_j^2` over `Np - 3m` terms; `None` when `3m = Np`.
    pub(crate) hadamard: Option<(f64, usize)>,
}

/// Both sums at factor `m` of the store's phase read as `kind`; `None` when `m = 0` or
/// `3m > Np`. Once `interrupt` is raised the sums are partial (the caller checks it).
pub(crate) fn modified_sums(
    store: &PhaseStore,
    kind: DataKind,
    m: usize,
    interrupt: Interrupt,
) -> Option<ModifiedSums> {
    let np = store.len();
    if m == 0 || 3 * m > np {
        return None;
    }
    let had_terms = np - 3 * m;
    let p = store.points();
    let window: i128 = (0..m)
        .map(|i| {
            let a = i128::from(p[i + 2 * m].wrapping_sub(p[i + m]));
            let b = i128::from(p[i + m].wrapping_sub(p[i]));
            a - b
        })
        .sum();
    // |D_i| <= 2 s and |H_j| <= 4 s, s the bound of a phase difference over m points, and
    // every window is at most m |D|: the narrowest exact integer type for each.
    let span = store.span_bound(kind, m);
    let fits = |bound: u128| bound < 1 << 63;
    let h64 = fits(4 * span);
    let w64 = fits(2 * m as u128 * span + 4 * span);
    let (wsum, hsum) = if h64 && w64 {
        pass(
            had_terms,
            window as i64,
            |j| hadamard_term_i64(p, j, m),
            interrupt,
        )
    } else if h64 {
        pass(had_terms, window, |j| hadamard_term_i64(p, j, m), interrupt)
    } else {
        pass(had_terms, window, |j| hadamard_term(p, j, m), interrupt)
    };
    Some(ModifiedSums {
        modified: (wsum, had_terms + 1),
        hadamard: (had_terms > 0).then_some((hsum, had_terms)),
    })
}

/// An exact integer type of the loop and its rounding to f64.
trait Exact: Copy + std::ops::AddAssign {
    fn to_f64(self) -> f64;
}

impl Exact for i64 {
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
}

impl Exact for i128 {
    #[inline(always)]
    fn to_f64(self) -> f64 {
        to_f64(self)
    }
}

/// `(sum_j W_j^2, sum_j H_j^2)`: the window starts at `W_0` and moves by `term(j)` for
/// `j < terms`, both sums over four lanes; stops early once `interrupt` is raised.
#[inline(always)]
fn pass<H: Exact, W: Exact + From<H>>(
    terms: usize,
    mut window: W,
    term: impl Fn(usize) -> H,
    interrupt: Interrupt,
) -> (f64, f64) {
    let first = window.to_f64();
    // Four lanes of each sum, so that the additions do not wait on one another.
    let (mut wsum, mut hsum) = ([first * first, 0.0, 0.0, 0.0], [0.0; LANES]);
    let full = terms - terms % LANES;
    for start in (0..full).step_by(POLL_STRIDE) {
        if interrupt.is_raised() {
            break;
        }
        for j0 in (start..(start + POLL_STRIDE).min(full)).step_by(LANES) {
            for lane in 0..LANES {
                let h = term(j0 + lane);
                window += W::from(h);
                let (hf, wf) = (h.to_f64(), window.to_f64());
                hsum[lane] += hf * hf;
                wsum[lane] += wf * wf;
            }
        }
    }
    for j in full..terms {
        let h = term(j);
        window += W::from(h);
        let (hf, wf) = (h.to_f64(), window.to_f64());
        hsum[0] += hf * hf;
        wsum[0] += wf * wf;
    }
    (
        (wsum[0] + wsum[1]) + (wsum[2] + wsum[3]),
        (hsum[0] + hsum[1]) + (hsum[2] + hsum[3]),
    )
}
