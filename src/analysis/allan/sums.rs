//! The overlapping Allan sums `sum_i D_i(m)^2` for many averaging factors in one pass.
//!
//! Reference: W. J. Riley, NIST SP 1065 (2008), sec. 5.2.4, eq. 11: with `Np` phase points
//! the overlapping Allan variance at `tau = m tau0` is
//! `sigma^2 = sum_{i=0}^{Np-2m-1} D_i^2 / (2 (m tau0)^2 (Np - 2m))`,
//! `D_i = x_{i+2m} - 2 x_{i+m} + x_i`; `Np - 2m` is the term count Stable32 reports.
//!
//! Shape: the factors are split in two kinds by how far apart their three streams are.
//! - Near factors (`m < FAR_MIN` = 4096): the terms are visited in blocks of `BLOCK`
//!   consecutive `i`, each block summed for every near factor before moving on, so a block's
//!   streams come from memory once for all of them and from L1/L2 for the rest.
//! - Far factors are grouped (an octave list gives two groups, 2^12..2^18 and 2^19..): all
//!   members of a group are multiples of its smallest member `s` (the stride) and at most
//!   `CHAIN_SPAN / 2` times it. The store is cut into windows of `w <= WINDOW_MAX` points
//!   (`w` divides `s`), and each chain `j, j + s, j + 2s, ...` of windows is walked once for
//!   the whole group: at step `k` member `q s` sums the terms of window `k`, whose streams
//!   are windows `k`, `k + q` and `k + 2q` of the chain. A window thus comes from memory once
//!   per group and serves all three roles of all members from L2 (the next window is
//!   prefetched, as no hardware prefetcher follows the stride). Before this, the in-order
//!   block pass streamed each far factor's regions from memory separately, about one pass
//!   over the 120 MB store per far factor.
//!
//! On one thread ([`FusedSums`]) the near blocks are summed while the phase store is being
//! built, each as soon as the store holds its streams (`BLOCK + 2 m` points past its first
//! term for the widest near factor), so they are read from cache and the separate pass
//! over the store for the near factors disappears; the chain walks follow on the finished
//! store. Each accumulator receives the same block sums in the same order as in the
//! separate pass, so the result is bitwise the same.
//!
//! Every block or window sum is added to its factor's total by Neumaier's compensated
//! summation, so the rounding error is ~`BLOCK/16 eps` relative (the per-lane sums within
//! one block) whatever the number of blocks or their order. The per-tau state is only
//! `(m, sum, terms)`.
//!
//! Cost: O(Np) per tau, about 2.2e8 terms for 22 octave taus on 1e7 samples. Per term: two
//! exact f64 operations on the grid parts (one fused multiply-add, exact because the product
//! by 2 is), two f32 ones on the remainders, a conversion, an add and a fused multiply-add
//! into the square sum. Kernels: AVX-512 (two accumulator registers of eight lanes, the
//! sixteen remainders of a group in one register), AVX2 + FMA (four registers of four
//! lanes), and portable code (`mul_add`), all with the same sixteen lanes in the same order
//! and the same roundings, so the result does not depend on the CPU. Memory traffic: one
//! pass over the store for the near factors (none on one thread, where they run inside the
//! build) and one per far group (three passes, or two, for an octave list); memory
//! O(number of taus). The near blocks are split in two halves by work
//! and each group's chains in two halves, so one curve can use two threads; each half is
//! summed in the same fixed order either way, so the result does not depend on `parallel`.

use std::ops::Range;

use super::phase::PhaseStore;

/// Terms per block of the near pass: with factors below [`FAR_MIN`] a block's streams lie
/// within 8192 + 4096 points (150 KB) and stay in L2 for all of them.
const BLOCK: usize = 4096;

/// Factors from this one up are far: their streams are tens of KiB or more apart, so in the
/// near pass each of them would stream its own regions from memory.
const FAR_MIN: usize = 4096;

/// Window lengths (terms) of a chain: from 4 KiB of grid parts (plus 2 KiB of remainders)
/// down to 512 bytes, below which a window is too short to stream well.
const WINDOW_MAX: usize = 512;
const WINDOW_MIN: usize = 64;

/// Longest a window stays in use along a chain, in chain steps: `CHAIN_SPAN + 1` windows of
/// `WINDOW_MAX` terms are 0.8 MB, well inside one core's L2 (2 MB here).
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
    fn far_half(&self, store: &PhaseStore, ms: &[usize], first: bool, acc: &mut [Compensated]) {
        for g in &self.plan.groups {
            let chains = g.stride / g.window;
            let range = if first {
                0..chains / 2
            } else {
                chains / 2..chains
            };
            chain_walks(store, ms, &self.terms, g, range, acc);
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
pub(crate) fn allan_sums(store: &PhaseStore, ms: &[usize], parallel: bool) -> Vec<TauSum> {
    let layout = Layout::new(ms, store.len());
    let half = |first: bool| {
        let mut acc = vec![Compensated::default(); ms.len()];
        let (hi, lo) = (store.hi(), store.lo());
        near_pass(hi, lo, ms, &layout, layout.blocks(first), &mut acc);
        layout.far_half(store, ms, first, &mut acc);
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

    /// Sums the near blocks, in order, whose streams lie inside `hi` and `lo`, the first
    /// `hi.len()` points of the store being built.
    pub(crate) fn advance(&mut self, hi: &[f64], lo: &[f32]) {
        let built = hi.len().min(lo.len());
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
        near_pass(hi, lo, ms, layout, start..end.min(split), &mut self.first);
        near_pass(hi, lo, ms, layout, start.max(split)..end, &mut self.second);
        self.next_block = end;
    }

    /// The totals, once `store` (the complete store of `np` points) is built.
    pub(crate) fn finish(mut self, store: &PhaseStore) -> Vec<TauSum> {
        assert_eq!(
            store.len(),
            self.np,
            "the store has the length the sums were set up for"
        );
        self.advance(store.hi(), store.lo());
        self.layout.far_half(store, self.ms, true, &mut self.first);
        self.layout
            .far_half(store, self.ms, false, &mut self.second);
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

/// The near pass over the given blocks of the phase points `hi`, `lo` (the store or the
/// part of it built so far, long enough for the blocks): each block is summed for every
/// near factor before moving on, so the block's streams are read from memory once for all
/// of them.
fn near_pass(
    hi: &[f64],
    lo: &[f32],
    ms: &[usize],
    layout: &Layout,
    blocks: Range<usize>,
    acc: &mut [Compensated],
) {
    let terms = &layout.terms;
    for b in blocks {
        let start = b * BLOCK;
        for &t in &layout.plan.near {
            if start < terms[t] {
                acc[t].add(block_sum(
                    hi,
                    lo,
                    ms[t],
                    start,
                    (start + BLOCK).min(terms[t]),
                ));
            }
        }
    }
}

/// The chain walks `chains` of group `g`. Chain `c` visits the windows `j + k stride`,
/// `j = c window`; at step `k` every member `m = q stride` sums its `window` terms from
/// `j + k stride` on, which read the windows `k`, `k + q` and `k + 2q` of the chain. A window is
/// thus fetched from memory once, `2q` steps before its last use, and served from cache to
/// all three roles of every member (at most [`CHAIN_SPAN`] steps). Memory order jumps by
/// `stride` from window to window, which no hardware prefetcher follows, so the window that
/// first comes into use at the next step is prefetched.
fn chain_walks(
    store: &PhaseStore,
    ms: &[usize],
    terms: &[usize],
    g: &Group,
    chains: Range<usize>,
    acc: &mut [Compensated],
) {
    let longest = g.members.iter().map(|&t| terms[t]).max().unwrap_or(0);
    let span = g
        .members
        .iter()
        .map(|&t| 2 * (ms[t] / g.stride))
        .max()
        .unwrap_or(0);
    for c in chains {
        let j = c * g.window;
        let mut i0 = j;
        // The first `span` windows are needed at once; later, one new window per step.
        for k in 0..=span {
            store.prefetch(j + k * g.stride, g.window);
        }
        while i0 < longest {
            store.prefetch(i0 + (span + 1) * g.stride, g.window);
            for &t in &g.members {
                if i0 < terms[t] {
                    let i1 = (i0 + g.window).min(terms[t]);
                    acc[t].add(block_sum(store.hi(), store.lo(), ms[t], i0, i1));
                }
            }
            i0 += g.stride;
        }
    }
}

/// Accumulator lanes of [`block_sum`]: term `k` of a block goes to lane `k % LANES`, the
/// lanes are added left to right at the end, and the terms past the last full group of
/// `LANES` are summed separately and added last. Sixteen lanes are four AVX2 registers (two
/// AVX-512 ones), independent add chains that hide the latency bounding a single-register
/// loop. Every implementation below keeps exactly this order and uses fused multiply-adds
/// at the same places, so the result does not depend on the CPU (the portable `mul_add` is
/// slow only on CPUs without FMA, which also lack AVX2).
const LANES: usize = 16;

/// `sum_{i=i0}^{i1-1} D_i(m)^2`, `D_i = P_{i+2m} - 2 P_{i+m} + P_i` from the two-part phase
/// `hi`, `lo` (a store's parts or their first points).
fn block_sum(hi: &[f64], lo: &[f32], m: usize, i0: usize, i1: usize) -> f64 {
    // The three streams must lie inside the store; the kernels rely on it.
    assert!(i0 <= i1 && i1 + 2 * m <= hi.len() && hi.len() == lo.len());
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX-512F and FMA (checked just above), and the
            // assertion above keeps every load of the kernel inside `hi` and `lo`.
            return unsafe { block_sum_avx512(hi, lo, m, i0, i1) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX2 and FMA (checked just above), and the assertion
            // above keeps every load of the kernel inside `hi` and `lo`.
            return unsafe { block_sum_avx2(hi, lo, m, i0, i1) };
        }
    }
    block_sum_body(hi, lo, m, i0, i1)
}

/// The kernel in AVX2 intrinsics, in exactly the lane order of [`block_sum_body`] (the
/// compiler does not keep four accumulator registers apart when it vectorises that loop).
///
/// # Safety
/// The CPU must support AVX2 and FMA, and `i1 + 2m <= hi.len() == lo.len()`, `i0 <= i1`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn block_sum_avx2(hi: &[f64], lo: &[f32], m: usize, i0: usize, i1: usize) -> f64 {
    use std::arch::x86_64::*;
    let n = i1 - i0;
    let full = n / LANES * LANES;
    let mut lanes = [0.0_f64; LANES];
    // SAFETY: every pointer below stays in `i0..i1 + 2m` of `hi` and `lo` (the caller's
    // contract): `k + 16 <= full <= n`, so the last load ends at `i0 + 2m + n = i1 + 2m`.
    unsafe {
        let (h, l) = (hi.as_ptr().add(i0), lo.as_ptr().add(i0));
        let two = _mm256_set1_pd(2.0);
        let two_s = _mm_set1_ps(2.0);
        let mut acc = [_mm256_setzero_pd(); LANES / 4];
        let mut k = 0;
        while k < full {
            for (g, a) in acc.iter_mut().enumerate() {
                let o = k + 4 * g;
                let h0 = _mm256_loadu_pd(h.add(o));
                let h1 = _mm256_loadu_pd(h.add(o + m));
                let h2 = _mm256_loadu_pd(h.add(o + 2 * m));
                let l0 = _mm_loadu_ps(l.add(o));
                let l1 = _mm_loadu_ps(l.add(o + m));
                let l2 = _mm_loadu_ps(l.add(o + 2 * m));
                let dh = _mm256_add_pd(_mm256_sub_pd(h2, _mm256_mul_pd(two, h1)), h0);
                let dl = _mm_add_ps(_mm_sub_ps(l2, _mm_mul_ps(two_s, l1)), l0);
                let d = _mm256_add_pd(dh, _mm256_cvtps_pd(dl));
                *a = _mm256_fmadd_pd(d, d, *a);
            }
            k += LANES;
        }
        for (g, a) in acc.iter().enumerate() {
            _mm256_storeu_pd(lanes.as_mut_ptr().add(4 * g), *a);
        }
    }
    finish(hi, lo, m, i0, full, n, &lanes)
}

/// The kernel in AVX-512 intrinsics, in exactly the lane order of [`block_sum_body`]: lanes
/// 0..8 and 8..16 are the two accumulator registers. `h2 - 2 h1` (and `l2 - 2 l1`) is one
/// fused multiply-add, which rounds exactly as the separate multiply and subtract of the
/// other kernels (the product by 2 is exact), so the result is bitwise theirs.
///
/// # Safety
/// The CPU must support AVX-512F and FMA, and `i1 + 2m <= hi.len() == lo.len()`, `i0 <= i1`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn block_sum_avx512(hi: &[f64], lo: &[f32], m: usize, i0: usize, i1: usize) -> f64 {
    use std::arch::x86_64::*;
    let n = i1 - i0;
    let full = n / LANES * LANES;
    let mut lanes = [0.0_f64; LANES];
    // SAFETY: as in `block_sum_avx2`: `k + 16 <= full <= n`, so the last load ends at
    // `i0 + 2m + n = i1 + 2m`.
    unsafe {
        let (h, l) = (hi.as_ptr().add(i0), lo.as_ptr().add(i0));
        let two = _mm512_set1_pd(2.0);
        let two_s = _mm512_set1_ps(2.0);
        let mut acc = [_mm512_setzero_pd(); LANES / 8];
        let mut k = 0;
        while k < full {
            // The sixteen remainders of the group in one register, widened in two halves.
            let l0 = _mm512_loadu_ps(l.add(k));
            let l1 = _mm512_loadu_ps(l.add(k + m));
            let l2 = _mm512_loadu_ps(l.add(k + 2 * m));
            let dl = _mm512_add_ps(_mm512_fnmadd_ps(two_s, l1, l2), l0);
            let halves = [
                _mm512_castps512_ps256(dl),
                _mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(dl))),
            ];
            for ((g, a), dl) in acc.iter_mut().enumerate().zip(halves) {
                let o = k + 8 * g;
                let h0 = _mm512_loadu_pd(h.add(o));
                let h1 = _mm512_loadu_pd(h.add(o + m));
                let h2 = _mm512_loadu_pd(h.add(o + 2 * m));
                let dh = _mm512_add_pd(_mm512_fnmadd_pd(two, h1, h2), h0);
                let d = _mm512_add_pd(dh, _mm512_cvtps_pd(dl));
                *a = _mm512_fmadd_pd(d, d, *a);
            }
            k += LANES;
        }
        for (g, a) in acc.iter().enumerate() {
            _mm512_storeu_pd(lanes.as_mut_ptr().add(8 * g), *a);
        }
    }
    finish(hi, lo, m, i0, full, n, &lanes)
}

/// The portable kernel: [`LANES`] accumulators over fixed-size views (no bounds checks in
/// the loop).
#[inline(always)]
fn block_sum_body(hi: &[f64], lo: &[f32], m: usize, i0: usize, i1: usize) -> f64 {
    let n = i1 - i0;
    let h = [
        &hi[i0..i0 + n],
        &hi[i0 + m..i0 + m + n],
        &hi[i0 + 2 * m..i0 + 2 * m + n],
    ];
    let l = [
        &lo[i0..i0 + n],
        &lo[i0 + m..i0 + m + n],
        &lo[i0 + 2 * m..i0 + 2 * m + n],
    ];
    let mut acc = [0.0_f64; LANES];
    let full = n / LANES * LANES;
    let mut k = 0;
    while k < full {
        let view =
            |s: &[f64]| -> [f64; LANES] { s[k..k + LANES].try_into().unwrap_or([0.0; LANES]) };
        let view32 =
            |s: &[f32]| -> [f32; LANES] { s[k..k + LANES].try_into().unwrap_or([0.0; LANES]) };
        let (a0, a1, a2) = (view(h[0]), view(h[1]), view(h[2]));
        let (b0, b1, b2) = (view32(l[0]), view32(l[1]), view32(l[2]));
        for j in 0..LANES {
            let d = term(a0[j], a1[j], a2[j], b0[j], b1[j], b2[j]);
            acc[j] = d.mul_add(d, acc[j]);
        }
        k += LANES;
    }
    finish(hi, lo, m, i0, full, n, &acc)
}

/// The lanes added left to right, plus the terms `full..n` of the block.
#[inline(always)]
fn finish(
    hi: &[f64],
    lo: &[f32],
    m: usize,
    i0: usize,
    full: usize,
    n: usize,
    lanes: &[f64; LANES],
) -> f64 {
    let mut tail = 0.0;
    for i in i0 + full..i0 + n {
        let d = term(
            hi[i],
            hi[i + m],
            hi[i + 2 * m],
            lo[i],
            lo[i + m],
            lo[i + 2 * m],
        );
        tail = d.mul_add(d, tail);
    }
    lanes.iter().sum::<f64>() + tail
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
    let (hi, lo) = (store.hi(), store.lo());
    let d = |i: usize| {
        term(
            hi[i],
            hi[i + m],
            hi[i + 2 * m],
            lo[i],
            lo[i + m],
            lo[i + 2 * m],
        )
    };
    let mut inner: f64 = (0..m).map(d).sum();
    let mut total = inner * inner;
    for j in 1..n_terms {
        inner += d(j + m - 1) - d(j - 1);
        total += inner * inner;
    }
    Some((total, n_terms))
}

/// `D = (h2 - 2 h1 + h0) + (l2 - 2 l1 + l0)`. The `hi` part is exact: the values are
/// multiples of the grid below `2^51` grid steps, so every intermediate (`2 h1`, `h2 - 2 h1`,
/// the sum) is a representable multiple too. The `lo` part is formed in f32: its rounding
/// (~`2^-24` of the grid) is of the order of the f32 storage error already present.
#[inline(always)]
fn term(h0: f64, h1: f64, h2: f64, l0: f32, l1: f32, l2: f32) -> f64 {
    let dh = (h2 - 2.0 * h1) + h0;
    let dl = (l2 - 2.0 * l1) + l0;
    dh + f64::from(dl)
}
