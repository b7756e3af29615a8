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
//!   over the 80 MB store per far factor.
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
//! Cost: O(Np) per tau, about 2.2e8 terms for 22 octave taus on 1e7 samples. Per term:
//! three integer operations on the exact phase (`D` wraps nowhere: `phase.rs` bounds it), a
//! conversion to f64 and a fused multiply-add into the square sum. Kernels: AVX-512 (two
//! accumulator registers of eight lanes), AVX2 + FMA (four registers of four lanes, with an
//! exact two-halves conversion, as AVX2 has none from 64-bit integers), and portable code
//! (`mul_add`), all with the same sixteen lanes in the same order and the same roundings
//! (the conversion rounds to nearest, ties to even, in all three), so the result does not
//! depend on the CPU. Factors that double one after another (an octave list, the 1-2-4
//! steps of a decade list) are summed in runs of up to [`FUSED_MAX`] by one AVX-512 kernel
//! that loads each of their shared streams once (`P_i` and `P_{i + m0 2^j}`: `k + 2` loads
//! per eight terms for `k` factors instead of `3k`), each factor's lanes exactly as in its
//! own kernel, so the sums are bitwise the same (on 1e7 samples it took the CPU time of a
//! before/after pair from 0.28-0.29 to 0.25-0.27 s in alternating runs). Memory traffic:
//! one pass over the store for the near factors (none on one thread, where they run inside
//! the build) and one per far group (three passes, or two, for an octave list); memory
//! O(number of taus). The near blocks are split in two
//! halves by work and each group's chains in two halves, so one curve can use two threads;
//! each half is summed in the same fixed order either way, so the result does not depend
//! on `parallel`.

use std::ops::Range;

use super::phase::PhaseStore;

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
    /// `members` cut into octave runs ([`octave_runs`]).
    runs: Vec<Vec<usize>>,
}

/// Which factors go through the near pass and which through chain walks.
#[derive(Debug, Clone)]
struct Plan {
    /// Indices into the factor list, increasing.
    near: Vec<usize>,
    /// `near` cut into octave runs ([`octave_runs`]).
    near_runs: Vec<Vec<usize>>,
    groups: Vec<Group>,
}

/// `indices` (into `ms`, increasing factors) cut into runs of factors each twice the one
/// before, at most [`FUSED_MAX`] long and balanced (a run of 12 becomes two of 6): each run
/// is summed by one [`octave_block_sums`] call, whose streams the run's members share.
fn octave_runs(ms: &[usize], indices: &[usize]) -> Vec<Vec<usize>> {
    let mut runs: Vec<Vec<usize>> = Vec::new();
    let mut current: Vec<usize> = Vec::new();
    for &t in indices {
        if let Some(&last) = current.last()
            && ms[t] != 2 * ms[last]
        {
            runs.push(std::mem::take(&mut current));
        }
        current.push(t);
    }
    if !current.is_empty() {
        runs.push(current);
    }
    runs.into_iter()
        .flat_map(|run| {
            let pieces = run.len().div_ceil(FUSED_MAX);
            let size = run.len().div_ceil(pieces);
            run.chunks(size).map(<[usize]>::to_vec).collect::<Vec<_>>()
        })
        .collect()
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
                    runs: Vec::new(),
                }),
                None => near.push(index),
            }
        }
        for g in &mut groups {
            g.runs = octave_runs(ms, &g.members);
        }
        Self {
            near_runs: octave_runs(ms, &near),
            near,
            groups,
        }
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
        near_pass(store.points(), ms, &layout, layout.blocks(first), &mut acc);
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
        near_pass(points, ms, layout, start..end.min(split), &mut self.first);
        near_pass(points, ms, layout, start.max(split)..end, &mut self.second);
        self.next_block = end;
    }

    /// The totals, once `store` (the complete store of `np` points) is built.
    pub(crate) fn finish(mut self, store: &PhaseStore) -> Vec<TauSum> {
        assert_eq!(
            store.len(),
            self.np,
            "the store has the length the sums were set up for"
        );
        self.advance(store.points());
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

/// The near pass over the given blocks of the phase `points` (the store or the part of it
/// built so far, long enough for the blocks): each block is summed for every near factor
/// before moving on, so the block's streams are read from memory once for all of them.
fn near_pass(
    points: &[i64],
    ms: &[usize],
    layout: &Layout,
    blocks: Range<usize>,
    acc: &mut [Compensated],
) {
    for b in blocks {
        let start = b * BLOCK;
        for run in &layout.plan.near_runs {
            add_run(points, ms, &layout.terms, run, start, BLOCK, acc);
        }
    }
}

/// Adds to `acc[t]`, for every factor `t` of the octave run `run`, its sum over the terms
/// `start..start + len` (clipped to its term count): in one fused call when every member
/// has all of them, else factor by factor. Either way each accumulator receives the same
/// value ([`octave_block_sums`]).
fn add_run(
    points: &[i64],
    ms: &[usize],
    terms: &[usize],
    run: &[usize],
    start: usize,
    len: usize,
    acc: &mut [Compensated],
) {
    if run.len() > 1 && run.iter().all(|&t| start + len <= terms[t]) {
        let sums = octave_block_sums(points, ms[run[0]], run.len(), start, start + len);
        for (&t, s) in run.iter().zip(sums) {
            acc[t].add(s);
        }
        return;
    }
    for &t in run {
        if start < terms[t] {
            acc[t].add(block_sum(points, ms[t], start, (start + len).min(terms[t])));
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
            for run in &g.runs {
                add_run(store.points(), ms, terms, run, i0, g.window, acc);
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

/// `sum_{i=i0}^{i1-1} D_i(m)^2`, `D_i = P_{i+2m} - 2 P_{i+m} + P_i`, from the phase `p` (a
/// store's points or its first points).
fn block_sum(p: &[i64], m: usize, i0: usize, i1: usize) -> f64 {
    // The three streams must lie inside the store; the kernels rely on it.
    assert!(i0 <= i1 && i1 + 2 * m <= p.len());
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512dq")
            && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX-512F/DQ and FMA (checked just above), and the
            // assertion above keeps every load of the kernel inside `p`.
            return unsafe { block_sum_avx512(p, m, i0, i1) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX2 and FMA (checked just above), and the assertion
            // above keeps every load of the kernel inside `p`.
            return unsafe { block_sum_avx2(p, m, i0, i1) };
        }
    }
    block_sum_body(p, m, i0, i1)
}

/// The kernel in AVX2 intrinsics, in exactly the lane order of [`block_sum_body`] (the
/// compiler does not keep four accumulator registers apart when it vectorises that loop).
///
/// # Safety
/// The CPU must support AVX2 and FMA, and `i1 + 2m <= p.len()`, `i0 <= i1`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn block_sum_avx2(p: &[i64], m: usize, i0: usize, i1: usize) -> f64 {
    use std::arch::x86_64::*;
    let n = i1 - i0;
    let full = n / LANES * LANES;
    let mut lanes = [0.0_f64; LANES];
    // SAFETY: every pointer below stays in `i0..i1 + 2m` of `p` (the caller's contract):
    // `k + 16 <= full <= n`, so the last load ends at `i0 + 2m + n = i1 + 2m`.
    unsafe {
        let h = p.as_ptr().add(i0);
        let mut acc = [_mm256_setzero_pd(); LANES / 4];
        let mut k = 0;
        while k < full {
            for (g, a) in acc.iter_mut().enumerate() {
                let o = k + 4 * g;
                let p0 = _mm256_loadu_si256(h.add(o).cast());
                let p1 = _mm256_loadu_si256(h.add(o + m).cast());
                let p2 = _mm256_loadu_si256(h.add(o + 2 * m).cast());
                let d = _mm256_add_epi64(_mm256_sub_epi64(p2, _mm256_add_epi64(p1, p1)), p0);
                let d = i64_to_f64_avx2(d);
                *a = _mm256_fmadd_pd(d, d, *a);
            }
            k += LANES;
        }
        for (g, a) in acc.iter().enumerate() {
            _mm256_storeu_pd(lanes.as_mut_ptr().add(4 * g), *a);
        }
    }
    finish(p, m, i0, full, n, &lanes)
}

/// Four `i64` to f64, rounded to nearest (ties to even) as `as f64` and AVX-512's
/// conversion round. With `v = h 2^32 + l` (`h` the signed upper half, `l` the unsigned
/// lower one), both halves convert exactly by the exponent trick (`2^52 + u` has `u` as its
/// low mantissa bits), `h 2^32` is exact, and the fused multiply-add rounds the exact sum
/// once.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn i64_to_f64_avx2(v: std::arch::x86_64::__m256i) -> std::arch::x86_64::__m256d {
    use std::arch::x86_64::*;
    const EXP_52: i64 = 0x4330_0000_0000_0000; // the bits of 2^52
    let low_mask = _mm256_set1_epi64x(0xFFFF_FFFF);
    let exp = _mm256_set1_epi64x(EXP_52);
    let two52 = _mm256_set1_pd(4_503_599_627_370_496.0);
    // The lower half as an unsigned 32-bit value: 2^52 + l, minus 2^52.
    let l = _mm256_or_si256(_mm256_and_si256(v, low_mask), exp);
    let l = _mm256_sub_pd(_mm256_castsi256_pd(l), two52);
    // The upper half offset by 2^31 to make it unsigned: 2^52 + h + 2^31, minus both.
    let h = _mm256_xor_si256(_mm256_srli_epi64::<32>(v), _mm256_set1_epi64x(0x8000_0000));
    let h = _mm256_or_si256(h, exp);
    let h = _mm256_sub_pd(
        _mm256_castsi256_pd(h),
        _mm256_set1_pd(4_503_599_627_370_496.0 + 2_147_483_648.0),
    );
    _mm256_fmadd_pd(h, _mm256_set1_pd(4_294_967_296.0), l)
}

/// The kernel in AVX-512 intrinsics, in exactly the lane order of [`block_sum_body`]: lanes
/// 0..8 and 8..16 are the two accumulator registers.
///
/// # Safety
/// The CPU must support AVX-512F/DQ and FMA, and `i1 + 2m <= p.len()`, `i0 <= i1`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,fma")]
unsafe fn block_sum_avx512(p: &[i64], m: usize, i0: usize, i1: usize) -> f64 {
    use std::arch::x86_64::*;
    let n = i1 - i0;
    let full = n / LANES * LANES;
    let mut lanes = [0.0_f64; LANES];
    // SAFETY: as in `block_sum_avx2`: `k + 16 <= full <= n`, so the last load ends at
    // `i0 + 2m + n = i1 + 2m`.
    unsafe {
        let h = p.as_ptr().add(i0);
        let mut acc = [_mm512_setzero_pd(); LANES / 8];
        let mut k = 0;
        while k < full {
            for (g, a) in acc.iter_mut().enumerate() {
                let o = k + 8 * g;
                let p0 = _mm512_loadu_si512(h.add(o).cast());
                let p1 = _mm512_loadu_si512(h.add(o + m).cast());
                let p2 = _mm512_loadu_si512(h.add(o + 2 * m).cast());
                let d = _mm512_add_epi64(_mm512_sub_epi64(p2, _mm512_add_epi64(p1, p1)), p0);
                let d = _mm512_cvtepi64_pd(d);
                *a = _mm512_fmadd_pd(d, d, *a);
            }
            k += LANES;
        }
        for (g, a) in acc.iter().enumerate() {
            _mm512_storeu_pd(lanes.as_mut_ptr().add(8 * g), *a);
        }
    }
    finish(p, m, i0, full, n, &lanes)
}

/// The portable kernel: [`LANES`] accumulators over fixed-size views (no bounds checks in
/// the loop).
#[inline(always)]
fn block_sum_body(p: &[i64], m: usize, i0: usize, i1: usize) -> f64 {
    let n = i1 - i0;
    let s = [
        &p[i0..i0 + n],
        &p[i0 + m..i0 + m + n],
        &p[i0 + 2 * m..i0 + 2 * m + n],
    ];
    let mut acc = [0.0_f64; LANES];
    let full = n / LANES * LANES;
    let mut k = 0;
    while k < full {
        let view = |s: &[i64]| -> [i64; LANES] { s[k..k + LANES].try_into().unwrap_or([0; LANES]) };
        let (a0, a1, a2) = (view(s[0]), view(s[1]), view(s[2]));
        for j in 0..LANES {
            let d = term(a0[j], a1[j], a2[j]);
            acc[j] = d.mul_add(d, acc[j]);
        }
        k += LANES;
    }
    finish(p, m, i0, full, n, &acc)
}

/// Longest octave run summed by one fused call: its `2 FUSED_MAX` accumulators and
/// `FUSED_MAX + 2` streams fit the 32 AVX-512 registers.
const FUSED_MAX: usize = 7;

/// `block_sum(p, m0 2^f, i0, i1)` for `f = 0..k` (`2 <= k <= FUSED_MAX`), in the first `k`
/// places. The factors' streams `P_i`, `P_{i + m0 2^j}` (`j = 0..=k`) are shared: `k + 2`
/// loads per eight terms where `k` separate calls make `3k`. Each factor's lanes receive
/// the same terms in the same order as in its own call, so the sums are bitwise
/// [`block_sum`]'s (without AVX-512 they are its calls).
fn octave_block_sums(p: &[i64], m0: usize, k: usize, i0: usize, i1: usize) -> [f64; FUSED_MAX] {
    assert!((2..=FUSED_MAX).contains(&k) && i0 <= i1 && i1 + (m0 << k) <= p.len());
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512dq")
            && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX-512F/DQ and FMA (checked just above), and the
            // assertion above keeps every load of the kernel inside `p`.
            return unsafe {
                match k {
                    2 => octave_sums_avx512::<2>(p, m0, i0, i1),
                    3 => octave_sums_avx512::<3>(p, m0, i0, i1),
                    4 => octave_sums_avx512::<4>(p, m0, i0, i1),
                    5 => octave_sums_avx512::<5>(p, m0, i0, i1),
                    6 => octave_sums_avx512::<6>(p, m0, i0, i1),
                    _ => octave_sums_avx512::<7>(p, m0, i0, i1),
                }
            };
        }
    }
    let mut out = [0.0; FUSED_MAX];
    for (f, o) in out.iter_mut().enumerate().take(k) {
        *o = block_sum(p, m0 << f, i0, i1);
    }
    out
}

/// The fused kernel of [`octave_block_sums`] for `K` factors: stream `j` is `P_{i + o_j}`
/// with `o_0 = 0`, `o_j = m0 2^(j-1)`; factor `f` (`m = m0 2^f`) takes
/// `D = s_{f+2} - 2 s_{f+1} + s_0` into lanes 0..8 and 8..16 exactly as
/// [`block_sum_avx512`].
///
/// # Safety
/// The CPU must support AVX-512F/DQ and FMA, and `i0 <= i1`, `i1 + m0 2^K <= p.len()`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,fma")]
unsafe fn octave_sums_avx512<const K: usize>(
    p: &[i64],
    m0: usize,
    i0: usize,
    i1: usize,
) -> [f64; FUSED_MAX] {
    use std::arch::x86_64::*;
    let n = i1 - i0;
    let full = n / LANES * LANES;
    let mut offsets = [0_usize; FUSED_MAX + 2];
    for (j, o) in offsets.iter_mut().enumerate().take(K + 2).skip(1) {
        *o = m0 << (j - 1);
    }
    let mut lanes = [[0.0_f64; LANES]; K];
    // SAFETY: the largest offset is `m0 2^K`, and `k + 16 <= full <= n`, so the last load
    // ends at `i0 + n + m0 2^K = i1 + m0 2^K <= p.len()` (the caller's contract).
    unsafe {
        let h = p.as_ptr().add(i0);
        let mut acc = [[_mm512_setzero_pd(); LANES / 8]; K];
        let mut k = 0;
        while k < full {
            for g in 0..LANES / 8 {
                let o = k + 8 * g;
                let mut s = [_mm512_setzero_si512(); FUSED_MAX + 2];
                for j in 0..K + 2 {
                    s[j] = _mm512_loadu_si512(h.add(o + offsets[j]).cast());
                }
                for (f, a) in acc.iter_mut().enumerate() {
                    let d = _mm512_add_epi64(
                        _mm512_sub_epi64(s[f + 2], _mm512_add_epi64(s[f + 1], s[f + 1])),
                        s[0],
                    );
                    let d = _mm512_cvtepi64_pd(d);
                    a[g] = _mm512_fmadd_pd(d, d, a[g]);
                }
            }
            k += LANES;
        }
        for (l, a) in lanes.iter_mut().zip(&acc) {
            for (g, v) in a.iter().enumerate() {
                _mm512_storeu_pd(l.as_mut_ptr().add(8 * g), *v);
            }
        }
    }
    let mut out = [0.0; FUSED_MAX];
    for (f, (o, l)) in out.iter_mut().zip(&lanes).enumerate() {
        *o = finish(p, m0 << f, i0, full, n, l);
    }
    out
}

/// The lanes added left to right, plus the terms `full..n` of the block.
#[inline(always)]
fn finish(p: &[i64], m: usize, i0: usize, full: usize, n: usize, lanes: &[f64; LANES]) -> f64 {
    let mut tail = 0.0;
    for i in i0 + full..i0 + n {
        let d = term(p[i], p[i + m], p[i + 2 * m]);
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

/// `D = p2 - 2 p1 + p0` as f64: exact in wrapping `i64` arithmetic (the true value fits,
/// `phase.rs`), then rounded to nearest once.
#[inline(always)]
fn term(p0: i64, p1: i64, p2: i64) -> f64 {
    p2.wrapping_sub(p1.wrapping_add(p1)).wrapping_add(p0) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A phase of `n` points whose differences reach far beyond 2^53 (so the conversion to
    /// f64 rounds) while every `D` stays well inside `i64`.
    fn wide_phase(n: usize) -> Vec<i64> {
        let mut state = 0x2545_F491_4F6C_DD1D_u64;
        let mut acc = 0_i64;
        (0..n)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                acc = acc.wrapping_add((state >> 12) as i64 - (1 << 51));
                acc
            })
            .collect()
    }

    /// `sum D_i^2` with each `D_i` formed in i128 (no wrapping possible) and the squares
    /// added in order: the reference the lane-wise kernels are held to.
    fn straight_sum(p: &[i64], m: usize, i0: usize, i1: usize) -> f64 {
        (i0..i1)
            .map(|i| {
                let d = i128::from(p[i + 2 * m]) - 2 * i128::from(p[i + m]) + i128::from(p[i]);
                (d as f64) * (d as f64)
            })
            .sum()
    }

    #[test]
    fn every_kernel_gives_the_portable_result_to_the_bit() {
        let p = wide_phase(5000);
        for (m, i0, i1) in [(1, 0, 4998), (3, 5, 700), (64, 17, 4000), (1000, 1, 2999)] {
            let portable = block_sum_body(&p, m, i0, i1);
            // Only the order of the additions differs from the straight sum (all terms
            // positive, a few thousand of them).
            let reference = straight_sum(&p, m, i0, i1);
            assert!(
                ((portable - reference) / reference).abs() < 1e-12,
                "m = {m}: {portable} vs {reference}"
            );
            #[cfg(target_arch = "x86_64")]
            {
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: features checked just above; `i1 + 2m <= p.len()`.
                    let v = unsafe { block_sum_avx2(&p, m, i0, i1) };
                    assert_eq!(v.to_bits(), portable.to_bits(), "AVX2, m = {m}");
                }
                if std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx512dq")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: as above.
                    let v = unsafe { block_sum_avx512(&p, m, i0, i1) };
                    assert_eq!(v.to_bits(), portable.to_bits(), "AVX-512, m = {m}");
                }
            }
        }
    }

    #[test]
    fn fused_octave_sums_are_each_factors_own_sum_to_the_bit() {
        let p = wide_phase(9000);
        for k in 2..=FUSED_MAX {
            for (m0, i0, i1) in [(1, 0, 3000), (3, 5, 700), (16, 17, 1000), (1, 9, 9)] {
                if i1 + (m0 << k) > p.len() {
                    continue;
                }
                let fused = octave_block_sums(&p, m0, k, i0, i1);
                for (f, got) in fused.iter().enumerate().take(k) {
                    let own = block_sum_body(&p, m0 << f, i0, i1);
                    assert_eq!(got.to_bits(), own.to_bits(), "k {k} m0 {m0} f {f}");
                }
            }
        }
    }

    #[test]
    fn octave_runs_are_doubling_chains_of_at_most_the_fused_length() {
        let ms = [
            1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024, 2048, 3000, 6000, 7000,
        ];
        let all: Vec<usize> = (0..ms.len()).collect();
        let runs = octave_runs(&ms, &all);
        let lens: Vec<usize> = runs.iter().map(Vec::len).collect();
        assert_eq!(lens, [6, 6, 2, 1]);
        assert_eq!(runs.concat(), all);
        let decade = [1, 2, 4, 10, 20, 40, 100];
        let runs = octave_runs(&decade, &[0, 1, 2, 3, 4, 5, 6]);
        assert_eq!(runs, [vec![0, 1, 2], vec![3, 4, 5], vec![6]]);
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_conversion_rounds_as_the_cast() {
        if !(std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma"))
        {
            return;
        }
        use std::arch::x86_64::*;
        let edge = [
            0,
            1,
            -1,
            (1 << 53) + 1,
            (1 << 53) + 3,
            -(1 << 53) - 1,
            i64::MAX,
            i64::MIN,
            i64::MIN + 1,
            0x7FFF_FFFF_0000_0001,
            -0x0000_0001_8000_0001,
            0x0000_0000_FFFF_FFFF,
        ];
        let values = edge.iter().copied().chain(wide_phase(4000));
        let values: Vec<i64> = values.collect();
        for chunk in values.chunks_exact(4) {
            let mut out = [0.0_f64; 4];
            // SAFETY: features checked above; loads and stores of four elements.
            unsafe {
                let v = _mm256_loadu_si256(chunk.as_ptr().cast());
                _mm256_storeu_pd(out.as_mut_ptr(), i64_to_f64_avx2(v));
            }
            for (v, f) in chunk.iter().zip(out) {
                assert_eq!(f.to_bits(), (*v as f64).to_bits(), "{v}");
            }
        }
    }
}
