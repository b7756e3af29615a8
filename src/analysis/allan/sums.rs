//! The overlapping Allan sums `sum_i D_i(m)^2` for many averaging factors in one pass.
//!
//! Reference: W. J. Riley, NIST SP 1065 (2008), sec. 5.2.4, eq. 11: with `Np` phase points
//! the overlapping Allan variance at `tau = m tau0` is
//! `sigma^2 = sum_{i=0}^{Np-2m-1} D_i^2 / (2 (m tau0)^2 (Np - 2m))`,
//! `D_i = x_{i+2m} - 2 x_{i+m} + x_i`; `Np - 2m` is the term count Stable32 reports.
//!
//! Order of summation: the terms of every factor are cut into pieces, each summed by the
//! block kernel of `allan/kernels.rs` and added to the factor's total by Neumaier's
//! compensated summation, so the rounding error is ~`BLOCK/16 eps` relative (the per-lane
//! sums within one piece) whatever the number of pieces or their order.
//! - Near factors (`m < FAR_MIN`): the terms are taken in blocks of `BLOCK` consecutive `i`,
//!   each block summed for every near factor before the next.
//! - Far factors are grouped: all members of a group are multiples of its smallest member
//!   `s` (the stride) and at most `CHAIN_SPAN / 2` times it. The store is cut into windows
//!   of `w <= WINDOW_MAX` points (`w` divides `s`), and each chain `j, j + s, j + 2s, ...` of
//!   windows is walked once for the whole group: at step `k` member `q s` sums the terms of
//!   window `k`, whose streams are windows `k`, `k + q` and `k + 2q` of the chain.
//!
//! Contract: the result depends neither on the CPU nor on `parallel` nor on whether the
//! near blocks are summed during the build ([`FusedSums`]) or after it ([`allan_sums`]):
//! the work is cut into the same two halves (near blocks split by work, each group's chains
//! in two), each accumulator receives the same piece sums in the same order, and the halves
//! are added last. The per-tau state is only `(m, sum, terms)`.
//!
//! Cost: O(Np) time per tau (three integer operations, a conversion and a fused
//! multiply-add per term); memory O(number of taus).

use std::ops::Range;

use super::kernels::{block_sum, term};
use super::phase::PhaseStore;
use crate::analysis::interrupt::{Interrupt, POLL_STRIDE};

/// Terms per block of the near pass: with factors below [`FAR_MIN`] a block's streams lie
/// within 8192 + 4096 points (150 KB) and stay in L2 for all of them.
const BLOCK: usize = 4096;

/// Factors from this one up are far: their streams are tens of KiB or more apart, so in the
/// near pass each of them would stream its own regions from memory.
const FAR_MIN: usize = 4096;

/// Window lengths (terms) of a chain: from 4 KiB of phase points down to 512 bytes, below
/// which a window is too short to stream well.
const WINDOW_MAX: usize = 512;
const WINDOW_MIN: usize = 64;

/// Longest a window stays in use along a chain, in chain steps: `CHAIN_SPAN + 1` windows of
/// `WINDOW_MAX` terms are 0.5 MB, well inside one core's L2 (2 MB here).
const CHAIN_SPAN: usize = 128;

/// Below this many terms (all taus together) a second thread costs more than it saves.
const PARALLEL_MIN_TERMS: usize = 1 << 20;

/// Accumulated overlapping Allan sum of one averaging factor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct TauSum {
    /// Averaging factor.
    pub(crate) m: usize,
    /// `sum_i D_i^2` in the store's scaled units.
    pub(crate) sum_sq: f64,
    /// Number of terms summed.
    pub(crate) terms: usize,
}

/// Far factors served by one walk: all are multiples of `stride`, and the walk visits the
/// windows `j + k stride` (`j` a multiple of `window`, `k = 0, 1, ...`) of each chain `j`.
#[derive(Debug, Clone)]
struct Group {
    stride: usize,
    window: usize,
    /// Indices into the factor list.
    members: Vec<usize>,
}

/// Which factors go through the near pass and which through chain walks.
#[derive(Debug, Clone)]
struct Plan {
    /// Indices into the factor list, increasing.
    near: Vec<usize>,
    groups: Vec<Group>,
}

impl Plan {
    /// Far factors join the open group while they are multiples of its stride and span at
    /// most [`CHAIN_SPAN`] steps; a far factor without a usable window length goes near.
    fn new(ms: &[usize]) -> Self {
        let mut near = Vec::new();
        let mut groups: Vec<Group> = Vec::new();
        for (index, &m) in ms.iter().enumerate() {
            if m < FAR_MIN {
                near.push(index);
                continue;
            }
            if let Some(g) = groups.last_mut()
                && m % g.stride == 0
                && 2 * (m / g.stride) <= CHAIN_SPAN
            {
                g.members.push(index);
                continue;
            }
            match (WINDOW_MIN..=WINDOW_MAX).rev().find(|w| m % w == 0) {
                Some(window) => groups.push(Group {
                    stride: m,
                    window,
                    members: vec![index],
                }),
                None => near.push(index),
            }
        }
        Self { near, groups }
    }
}

/// How the terms of every factor are cut up: the plan, the term counts and the near blocks
/// with the block that halves their work. Both orders of evaluation ([`allan_sums`],
/// [`FusedSums`]) use it, so they sum the same blocks and windows.
#[derive(Debug, Clone)]
struct Layout {
    terms: Vec<usize>,
    plan: Plan,
    n_blocks: usize,
    split: usize,
}

impl Layout {
    fn new(ms: &[usize], np: usize) -> Self {
        let terms: Vec<usize> = ms.iter().map(|&m| np.saturating_sub(2 * m)).collect();
        let plan = Plan::new(ms);
        let near_terms: Vec<usize> = plan.near.iter().map(|&t| terms[t]).collect();
        let n_blocks = near_terms
            .iter()
            .copied()
            .max()
            .unwrap_or(0)
            .div_ceil(BLOCK);
        let split = balanced_split(&near_terms, n_blocks);
        Self {
            terms,
            plan,
            n_blocks,
            split,
        }
    }

    /// The near blocks of the first (`0..split`) or the second half.
    fn blocks(&self, first: bool) -> Range<usize> {
        if first {
            0..self.split
        } else {
            self.split..self.n_blocks
        }
    }

    /// The chain walks of one half of every far group, in group order.
    fn far_half(
        &self,
        store: &PhaseStore,
        ms: &[usize],
        first: bool,
        acc: &mut [Compensated],
        interrupt: Interrupt,
    ) {
        for g in &self.plan.groups {
            let chains = g.stride / g.window;
            let range = if first {
                0..chains / 2
            } else {
                chains / 2..chains
            };
            chain_walks(store, ms, &self.terms, g, range, acc, interrupt);
        }
    }

    /// The two halves' totals added, one [`TauSum`] per factor.
    fn combine(&self, ms: &[usize], first: &[Compensated], second: &[Compensated]) -> Vec<TauSum> {
        ms.iter()
            .zip(&self.terms)
            .zip(first.iter().zip(second))
            .map(|((&m, &t), (a, b))| TauSum {
                m,
                sum_sq: a.value() + b.value(),
                terms: t,
            })
            .collect()
    }
}

/// The sums for every `m` in `ms` (each must satisfy `2m < store.len()`), on two threads
/// when `parallel`. The result does not depend on `parallel`: the work is cut into the same
/// two halves either way, each summed in a fixed order, and the halves are added last.
/// Once `interrupt` is raised the passes stop and the sums are partial: the caller checks it.
pub(crate) fn allan_sums(
    store: &PhaseStore,
    ms: &[usize],
    parallel: bool,
    interrupt: Interrupt,
) -> Vec<TauSum> {
    let layout = Layout::new(ms, store.len());
    let half = |first: bool| {
        let mut acc = vec![Compensated::default(); ms.len()];
        near_pass(
            store.points(),
            ms,
            &layout,
            layout.blocks(first),
            &mut acc,
            interrupt,
        );
        layout.far_half(store, ms, first, &mut acc, interrupt);
        acc
    };
    let work: usize = layout.terms.iter().sum();
    let (first, second) = if parallel && work >= PARALLEL_MIN_TERMS {
        std::thread::scope(|scope| {
            let handle = scope.spawn(|| half(false));
            let first = half(true);
            // A panic in the worker is a bug in this module (all indices are checked
            // above), so propagating it is the honest outcome.
            let second = handle
                .join()
                .unwrap_or_else(|p| std::panic::resume_unwind(p));
            (first, second)
        })
    } else {
        (half(true), half(false))
    };
    layout.combine(ms, &first, &second)
}

/// The sums of the factors `part` (each one of `ms`, both increasing) taken from `sums`, the
/// sums of `ms`, when bitwise what [`allan_sums`] of `part` gives: when both lists' layouts
/// cut every factor of `part` into the same pieces summed into the same half (near in both
/// with the same split, or far in groups of the same stride and window); `None` otherwise.
/// A list that only adds far factors to `part` beyond its largest, such as the total
/// deviation's longer named lists, leaves the layout of `part` as it is. Cost: O(taus^2).
pub(crate) fn sums_of_part(
    ms: &[usize],
    sums: &[TauSum],
    part: &[usize],
    np: usize,
) -> Option<Vec<TauSum>> {
    let whole = Layout::new(ms, np);
    let own = Layout::new(part, np);
    part.iter()
        .enumerate()
        .map(|(ip, m)| {
            let iw = ms.binary_search(m).ok()?;
            let same = match (whole.cut(iw), own.cut(ip)) {
                (Cut::Near, Cut::Near) => whole.split == own.split,
                (a, b) => a == b,
            };
            same.then_some(sums[iw])
        })
        .collect()
}

/// How [`Layout`] cuts one factor's terms: in near blocks, or in the windows of a far group.
#[derive(Debug, PartialEq)]
enum Cut {
    Near,
    Far { stride: usize, window: usize },
}

impl Layout {
    fn cut(&self, t: usize) -> Cut {
        match self.plan.groups.iter().find(|g| g.members.contains(&t)) {
            Some(g) => Cut::Far {
                stride: g.stride,
                window: g.window,
            },
            None => Cut::Near,
        }
    }
}

/// [`allan_sums`] on one thread, with the near pass run while the phase store is being
/// built: [`FusedSums::advance`] sums every near block whose streams the store already holds,
/// while they are still in cache, and [`FusedSums::finish`] adds the chain walks over the
/// complete store. Each half's accumulators receive the same block and window sums in the
/// same order as in [`allan_sums`] (the near blocks of a half in order, then that half of
/// every far group's chains), so the result is bitwise the same.
#[derive(Debug, Clone)]
pub(crate) struct FusedSums<'a> {
    ms: &'a [usize],
    layout: Layout,
    /// Phase points a near block's streams reach past its first term: the block length
    /// plus twice the largest near factor.
    reach: usize,
    np: usize,
    next_block: usize,
    first: Vec<Compensated>,
    second: Vec<Compensated>,
}

impl<'a> FusedSums<'a> {
    /// Sums for the factors `ms` (each with `2m < np`) of a store of `np` points.
    pub(crate) fn new(ms: &'a [usize], np: usize) -> Self {
        let layout = Layout::new(ms, np);
        let widest = layout.plan.near.iter().map(|&t| ms[t]).max().unwrap_or(0);
        Self {
            ms,
            layout,
            reach: BLOCK + 2 * widest,
            np,
            next_block: 0,
            first: vec![Compensated::default(); ms.len()],
            second: vec![Compensated::default(); ms.len()],
        }
    }

    /// Sums the near blocks, in order, whose streams lie inside `points`, the first points
    /// of the store being built.
    pub(crate) fn advance(&mut self, points: &[i64]) {
        let built = points.len();
        let start = self.next_block;
        let mut end = start;
        while end < self.layout.n_blocks && (end * BLOCK + self.reach).min(self.np) <= built {
            end += 1;
        }
        if end == start {
            return;
        }
        let split = self.layout.split;
        let (ms, layout) = (self.ms, &self.layout);
        // The caller of `advance` polls its own interrupt between calls.
        let never = Interrupt::NEVER;
        near_pass(
            points,
            ms,
            layout,
            start..end.min(split),
            &mut self.first,
            never,
        );
        near_pass(
            points,
            ms,
            layout,
            start.max(split)..end,
            &mut self.second,
            never,
        );
        self.next_block = end;
    }

    /// The totals, once `store` (the complete store of `np` points) is built; partial once
    /// `interrupt` is raised (the caller checks it).
    pub(crate) fn finish(mut self, store: &PhaseStore, interrupt: Interrupt) -> Vec<TauSum> {
        assert_eq!(
            store.len(),
            self.np,
            "the store has the length the sums were set up for"
        );
        self.advance(store.points());
        self.layout
            .far_half(store, self.ms, true, &mut self.first, interrupt);
        self.layout
            .far_half(store, self.ms, false, &mut self.second, interrupt);
        self.layout.combine(self.ms, &self.first, &self.second)
    }
}

/// Neumaier's compensated sum of block sums: the per-tau total then carries no rounding
/// from the number of blocks, whatever order the blocks are visited in.
#[derive(Debug, Clone, Copy, Default)]
struct Compensated {
    sum: f64,
    comp: f64,
}

impl Compensated {
    #[inline]
    fn add(&mut self, v: f64) {
        let t = self.sum + v;
        self.comp += if self.sum.abs() >= v.abs() {
            (self.sum - t) + v
        } else {
            (v - t) + self.sum
        };
        self.sum = t;
    }

    fn value(&self) -> f64 {
        self.sum + self.comp
    }
}

/// Block index that halves the work (terms summed over all taus).
fn balanced_split(terms: &[usize], n_blocks: usize) -> usize {
    let total: usize = terms.iter().sum();
    let mut done = 0usize;
    for b in 0..n_blocks {
        let start = b * BLOCK;
        done += terms
            .iter()
            .map(|&t| t.saturating_sub(start).min(BLOCK))
            .sum::<usize>();
        if 2 * done >= total {
            return b + 1;
        }
    }
    n_blocks
}

/// The near pass over the given blocks of the phase `points` (the store or the part of it
/// built so far, long enough for the blocks): each block is summed for every near factor
/// before moving on, so the block's streams are read from memory once for all of them.
fn near_pass(
    points: &[i64],
    ms: &[usize],
    layout: &Layout,
    blocks: Range<usize>,
    acc: &mut [Compensated],
    interrupt: Interrupt,
) {
    for b in blocks {
        if b.is_multiple_of(POLL_STRIDE / BLOCK) && interrupt.is_raised() {
            return;
        }
        let start = b * BLOCK;
        for &t in &layout.plan.near {
            add_piece(points, ms, &layout.terms, t, start, BLOCK, acc);
        }
    }
}

/// Adds to `acc[t]` the sum of factor `t`'s terms `start..start + len`, clipped to its term
/// count.
fn add_piece(
    points: &[i64],
    ms: &[usize],
    terms: &[usize],
    t: usize,
    start: usize,
    len: usize,
    acc: &mut [Compensated],
) {
    if start < terms[t] {
        acc[t].add(block_sum(points, ms[t], start, (start + len).min(terms[t])));
    }
}

/// The chain walks `chains` of group `g`. Chain `c` visits the windows `j + k stride`,
/// `j = c window`; at step `k` every member `m = q stride` sums its `window` terms from
/// `j + k stride` on, which read the windows `k`, `k + q` and `k + 2q` of the chain: a window
/// serves all three roles of every member within at most [`CHAIN_SPAN`] steps.
fn chain_walks(
    store: &PhaseStore,
    ms: &[usize],
    terms: &[usize],
    g: &Group,
    chains: Range<usize>,
    acc: &mut [Compensated],
    interrupt: Interrupt,
) {
    let longest = g.members.iter().map(|&t| terms[t]).max().unwrap_or(0);
    let step_terms = g.window * g.members.len();
    let mut since_poll = 0;
    for c in chains {
        let mut i0 = c * g.window;
        while i0 < longest {
            since_poll += step_terms;
            if since_poll >= POLL_STRIDE {
                since_poll = 0;
                if interrupt.is_raised() {
                    return;
                }
            }
            for &t in &g.members {
                add_piece(store.points(), ms, terms, t, i0, g.window, acc);
            }
            i0 += g.stride;
        }
    }
}

/// `sum_j (sum_{i=j}^{j+m-1} D_i)^2` and its number of terms `Np - 3m + 1`: the sum of the
/// modified Allan variance (SP 1065 eq. 14), `None` when `3m > Np`. The inner window sum
/// slides (one add and one subtract per step), so the cost is O(Np) for any `m`; its
/// accumulated rounding (~sqrt(Np) eps relative) is far below what its one use here, the
/// R(n) noise discrimination, needs.
pub(crate) fn modified_sum(store: &PhaseStore, m: usize) -> Option<(f64, usize)> {
    let np = store.len();
    if m == 0 || 3 * m > np {
        return None;
    }
    let n_terms = np - 3 * m + 1;
    let p = store.points();
    let d = |i: usize| term(p[i], p[i + m], p[i + 2 * m]);
    let mut inner: f64 = (0..m).map(d).sum();
    let mut total = inner * inner;
    for j in 1..n_terms {
        inner += d(j + m - 1) - d(j - 1);
        total += inner * inner;
    }
    Some((total, n_terms))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::allan::DataKind;
    use crate::analysis::allan::phase::Prepared;

    fn store(n: usize) -> PhaseStore {
        let x: Vec<f64> = (0..n)
            .map(|k| ((k * 7919) % 1009) as f64 * 0.37 + (k as f64 * 1e-4).sin() * 50.0)
            .collect();
        let prep = Prepared::new(&x, DataKind::Frequency).expect("finite samples");
        PhaseStore::build(&x, DataKind::Frequency, &prep, None)
    }

    /// Whenever a part's sums are taken from a longer list, they are bitwise the part's own;
    /// a list that adds far factors beyond the part's largest always lends them, one that
    /// moves the near split does not.
    #[test]
    fn a_part_lends_only_the_sums_of_its_own_layout() {
        let st = store(3 << 20);
        let np = st.len();
        let octave: Vec<usize> = (0..19).map(|k| 1usize << k).collect();
        let cases: [(Vec<usize>, Vec<usize>, bool); 3] = [
            // ADEV's octave list and the total deviation's longer one.
            (
                octave.clone(),
                [octave.clone(), vec![1 << 19, 1 << 20]].concat(),
                true,
            ),
            // A near factor added beyond the part moves the split of the near blocks.
            (
                (1..=8).collect(),
                (1..=3000).step_by(7).chain([8]).collect(),
                false,
            ),
            // A far factor without a window joins the near blocks; here the split stays.
            (vec![3, 4096, 8192], vec![3, 4096, 8192, 4099], true),
        ];
        for (part, mut whole, lends) in cases {
            whole.sort_unstable();
            whole.dedup();
            let all = allan_sums(&st, &whole, false, Interrupt::NEVER);
            let own = allan_sums(&st, &part, false, Interrupt::NEVER);
            let lent = sums_of_part(&whole, &all, &part, np);
            assert_eq!(lent.is_some(), lends, "{part:?}");
            if let Some(lent) = lent {
                for (a, b) in lent.iter().zip(&own) {
                    assert_eq!((a.m, a.terms), (b.m, b.terms));
                    assert_eq!(a.sum_sq.to_bits(), b.sum_sq.to_bits(), "m = {}", a.m);
                }
            }
        }
    }
}
