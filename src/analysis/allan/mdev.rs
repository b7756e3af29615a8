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
//! the same loop: their squares are the Hadamard sum. `W_j` stays exact (`|W_j| < m 2^63`):
//! where the store's bounds keep every `|H_j| < 2^63`, each stretch of `POLL_STRIDE` terms
//! runs the window in wrapping `i64` and is summed again with an `i128` window only if an
//! addition overflowed (the bounds are loose: the window of a tweezer trace stays far
//! inside `i64` where they would call for `i128`); otherwise all of it is `i128`. No
//! rounding accumulates along the slide; each `W_j` and `H_j` is rounded to f64 once
//! (`hdev::to_f64`, which is `as f64` for a value that fits `i64`) and squared into one of
//! four lane sums (term `j` into lane `j mod 4`), added pairwise at the end.
//!
//! Contract: `3m <= Np`; the sums do not depend on which stretches ran in `i64`. Cost:
//! O(Np) per tau for both sums (one more pass over a stretch whose window leaves `i64`),
//! memory O(1).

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
    let (wsum, hsum) = if fits(4 * span) {
        pass_i64(p, m, had_terms, window, interrupt)
    } else {
        pass(had_terms, window, |j| hadamard_term(p, j, m), interrupt)
    };
    Some(ModifiedSums {
        modified: (wsum, had_terms + 1),
        hadamard: (had_terms > 0).then_some((hsum, had_terms)),
    })
}

/// [`pass`] for Hadamard terms that fit `i64`, with the window in `i64` too for as long as
/// it stays there: each stretch of [`POLL_STRIDE`] terms runs in wrapping `i64` arithmetic
/// and notes whether an addition overflowed; if one did, the stretch is summed again from
/// its start with the window in `i128`. Every window value is exact either way, and rounds
/// to the same f64 (`hdev::to_f64` of a value that fits `i64` is `as f64`), so the sums are
/// bitwise [`pass`]'s, whatever the store's bounds. The streams are four slices of equal
/// length, so the loop needs no bounds checks.
fn pass_i64(p: &[i64], m: usize, terms: usize, window: i128, interrupt: Interrupt) -> (f64, f64) {
    let s = [
        &p[..terms],
        &p[m..m + terms],
        &p[2 * m..2 * m + terms],
        &p[3 * m..3 * m + terms],
    ];
    let term = |j: usize| hadamard_term_i64(s[0][j], s[1][j], s[2][j], s[3][j]);
    let first = to_f64(window);
    let mut state = Lanes {
        window,
        wsum: [first * first, 0.0, 0.0, 0.0],
        hsum: [0.0; LANES],
    };
    let full = terms - terms % LANES;
    for start in (0..full).step_by(POLL_STRIDE) {
        if interrupt.is_raised() {
            break;
        }
        let end = (start + POLL_STRIDE).min(full);
        let fast = i64::try_from(state.window)
            .ok()
            .and_then(|w| stretch_i64(s, start..end, w, state.wsum, state.hsum));
        match fast {
            Some(next) => state = next,
            None => {
                for j0 in (start..end).step_by(LANES) {
                    for lane in 0..LANES {
                        state.add(lane, term(j0 + lane));
                    }
                }
            }
        }
    }
    for j in full..terms {
        state.add(0, term(j));
    }
    state.totals()
}

/// The loop state of [`pass_i64`]'s slow stretches: the window and the lane sums.
struct Lanes {
    window: i128,
    wsum: [f64; LANES],
    hsum: [f64; LANES],
}

impl Lanes {
    #[inline(always)]
    fn add(&mut self, lane: usize, h: i64) {
        self.window += i128::from(h);
        let (hf, wf) = (h as f64, to_f64(self.window));
        self.hsum[lane] += hf * hf;
        self.wsum[lane] += wf * wf;
    }

    fn totals(&self) -> (f64, f64) {
        let (w, h) = (&self.wsum, &self.hsum);
        ((w[0] + w[1]) + (w[2] + w[3]), (h[0] + h[1]) + (h[2] + h[3]))
    }
}

/// The terms `range` (whole groups of [`LANES`]) of the streams `s` with the window in
/// wrapping `i64`; `None` when an addition to the window overflowed (then the values are
/// wrong and the caller sums the stretch again).
#[inline(always)]
fn stretch_i64(
    s: [&[i64]; 4],
    range: std::ops::Range<usize>,
    mut window: i64,
    mut wsum: [f64; LANES],
    mut hsum: [f64; LANES],
) -> Option<Lanes> {
    let (a, b) = (&s[0][range.clone()], &s[1][range.clone()]);
    let (c, d) = (&s[2][range.clone()], &s[3][range]);
    let mut overflowed = false;
    let groups = a
        .chunks_exact(LANES)
        .zip(b.chunks_exact(LANES))
        .zip(c.chunks_exact(LANES).zip(d.chunks_exact(LANES)));
    for ((a, b), (c, d)) in groups {
        for lane in 0..LANES {
            let h = hadamard_term_i64(a[lane], b[lane], c[lane], d[lane]);
            let (w, o) = window.overflowing_add(h);
            window = w;
            overflowed |= o;
            let (hf, wf) = (h as f64, w as f64);
            hsum[lane] += hf * hf;
            wsum[lane] += wf * wf;
        }
    }
    (!overflowed).then_some(Lanes {
        window: i128::from(window),
        wsum,
        hsum,
    })
}

/// An exact integer type of the loop and its rounding to f64.
trait Exact: Copy + std::ops::AddAssign {
    fn to_f64(self) -> f64;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A phase whose third difference is `2^44` plus a small jitter, in wrapping `i64`
    /// (the store's arithmetic), so the window climbs by about `2^44` a term.
    fn climbing_phase(n: usize) -> Vec<i64> {
        let mut state = 0x2545_F491_4F6C_DD1D_u64;
        let (mut p, mut d1, mut d2) = (0i64, 0i64, 0i64);
        (0..n)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let jitter = (state >> 44) as i64 - (1 << 19);
                d2 = d2.wrapping_add((1 << 44) + jitter);
                d1 = d1.wrapping_add(d2);
                p = p.wrapping_add(d1);
                p
            })
            .collect()
    }

    /// The window starts far below `i64` and ends far above it, so stretches run in `i128`,
    /// in `i64`, and in `i64` until an overflow sends them back: the sums are bitwise those
    /// of the all-`i128` loop.
    #[test]
    fn the_i64_window_gives_the_i128_sums_across_overflows() {
        for m in [1usize, 3] {
            let terms = 3 << 20;
            let p = climbing_phase(terms + 3 * m + 1);
            let start: i128 = -(3 << 63);
            let want = pass(
                terms,
                start,
                |j| {
                    i128::from(hadamard_term_i64(
                        p[j],
                        p[j + m],
                        p[j + 2 * m],
                        p[j + 3 * m],
                    ))
                },
                Interrupt::NEVER,
            );
            let got = pass_i64(&p, m, terms, start, Interrupt::NEVER);
            assert_eq!(got.0.to_bits(), want.0.to_bits(), "modified sum, m = {m}");
            assert_eq!(got.1.to_bits(), want.1.to_bits(), "Hadamard sum, m = {m}");
            let fast = pass_i64(&p, m, terms, 0, Interrupt::NEVER);
            assert_ne!(fast.0, got.0, "the start changes the windows");
        }
    }

    /// `hdev::to_f64` rounds an `i128` that fits `i64` as `as f64` does, which is what lets
    /// a stretch switch between the two types.
    #[test]
    fn to_f64_of_an_i64_value_is_its_rounding() {
        let mut v = 0x9E37_79B9_7F4A_7C15_u64;
        for _ in 0..100_000 {
            v = v.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
            let x = (v as i64) >> (v % 60);
            assert_eq!(to_f64(i128::from(x)).to_bits(), (x as f64).to_bits(), "{x}");
        }
        for x in [i64::MIN, i64::MAX, (1 << 53) + 1, -(1 << 53) - 3, -1, 0] {
            assert_eq!(to_f64(i128::from(x)).to_bits(), (x as f64).to_bits(), "{x}");
        }
    }
}
