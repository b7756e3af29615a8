//! The series at many averaging factors, produced in one streaming pass over the samples.
//!
//! For frequency data the series at factor `m` is the non-overlapping `m`-sums
//! `v_k = sum_{j<m} x_{km+j}`, `k < floor(N/m)`; for phase data it is the decimated phase
//! `v_k = x_{km}`, `k < ceil(N/m)` (Riley & Greenhall 2004; allantools' `autocorr_noise_id`).
//! Samples enter as `x * scale - reference` (the phase store's exact power-of-two scale and
//! a centring offset, the scaled mean, so neither huge values nor offsets reach the sums).
//! Each requested factor is derived from the largest requested factor
//! dividing it (or from the samples): an octave list is a chain 1 -> 2 -> 4 -> ..., a decade
//! list a tree 1 -> 2 -> {4, 10 -> {20 -> {40, 100 -> ...}}}. The samples are streamed in
//! chunks; every level turns its parent's chunk into its own and hands it to a visitor, so
//! all levels are served by one sequential read of the input. The chunks can also be fed
//! one at a time (`Cascade::feed`), as another pass over the samples reaches them.
//!
//! Cost: one pass over the `N` samples plus `O(N / parent factor)` per level (O(N) in all for
//! octave and decade lists); memory one chunk per level.

use super::DataKind;
use crate::analysis::interrupt::{Interrupt, POLL_STRIDE};

/// Samples per chunk at the root (so no level's chunk is longer).
pub(crate) const CHUNK: usize = 8192;

/// Root chunks between two polls of the interrupt in [`Cascade::run`].
const CHUNKS_PER_POLL: usize = POLL_STRIDE / CHUNK;

/// One series of the cascade.
#[derive(Debug, Clone)]
struct Level {
    /// Averaging factor.
    m: usize,
    /// Index of the level this one is derived from (`None` for the samples themselves).
    parent: Option<usize>,
    /// `m / parent's m`.
    ratio: usize,
    /// Values produced so far (the index of the next value).
    produced: usize,
    /// Total number of values of this series.
    len: usize,
    /// Partial group sum (frequency data) carried across chunk boundaries.
    carry: f64,
    /// Parent values in the partial group, or the parent index phase (phase data).
    carry_n: usize,
    /// This level's values from the current chunk.
    chunk: Vec<f64>,
}

/// Receives the chunks of every level (a trait rather than a closure so the call inlines
/// into the caller's target-feature context).
pub(crate) trait Visitor {
    /// Values `first..first + values.len()` of level `level`.
    fn visit(&mut self, level: usize, first: usize, values: &[f64]);
}

/// The tree of series for a set of averaging factors.
#[derive(Debug, Clone)]
pub(crate) struct Cascade {
    kind: DataKind,
    levels: Vec<Level>,
    /// The current root chunk, `x * scale - reference`.
    root: Vec<f64>,
}

impl Cascade {
    /// A cascade for the (sorted, distinct, non-zero) factors `ms` of `n` samples.
    pub(crate) fn new(ms: &[usize], n: usize, kind: DataKind) -> Self {
        let mut levels: Vec<Level> = Vec::with_capacity(ms.len());
        for &m in ms {
            let parent = levels.iter().rposition(|l| m % l.m == 0);
            let parent_m = parent.map_or(1, |p| levels[p].m);
            let len = match kind {
                DataKind::Frequency => n / m,
                DataKind::Phase => n.div_ceil(m),
            };
            levels.push(Level {
                m,
                parent,
                ratio: m / parent_m,
                produced: 0,
                len,
                carry: 0.0,
                carry_n: 0,
                chunk: Vec::with_capacity(CHUNK / parent_m.max(1) + 1),
            });
        }
        Self {
            kind,
            levels,
            root: Vec::with_capacity(CHUNK),
        }
    }

    /// Averaging factor of level `i`.
    pub(crate) fn m(&self, i: usize) -> usize {
        self.levels[i].m
    }

    /// Number of values of level `i`.
    pub(crate) fn len(&self, i: usize) -> usize {
        self.levels[i].len
    }

    /// Number of levels.
    pub(crate) fn count(&self) -> usize {
        self.levels.len()
    }

    /// Streams `x` (as `x * scale - reference`) through the cascade, calling
    /// `visitor.visit(level, first_index, values)` for every chunk of every level, in order.
    /// Polls `interrupt` every [`POLL_STRIDE`] samples and stops once it is raised; returns
    /// whether the whole of `x` was streamed.
    #[inline(always)]
    pub(crate) fn run<V: Visitor>(
        &mut self,
        x: &[f64],
        scale: f64,
        reference: f64,
        visitor: &mut V,
        interrupt: Interrupt,
    ) -> bool {
        self.reset();
        for (c, xs) in x.chunks(CHUNK).enumerate() {
            if c % CHUNKS_PER_POLL == 0 && interrupt.is_raised() {
                return false;
            }
            self.feed(c, xs, scale, reference, visitor);
        }
        true
    }

    /// Starts a new stream (every level empty).
    pub(crate) fn reset(&mut self) {
        for l in &mut self.levels {
            l.produced = 0;
            l.carry = 0.0;
            l.carry_n = 0;
        }
    }

    /// Root chunk `c`, the samples `xs = x[c CHUNK..]` (`CHUNK` of them, fewer only for the
    /// last chunk), after chunks `0..c`: the step of [`Cascade::run`] for one chunk, so that
    /// a caller can feed the samples as they become available.
    #[inline(always)]
    pub(crate) fn feed<V: Visitor>(
        &mut self,
        c: usize,
        xs: &[f64],
        scale: f64,
        reference: f64,
        visitor: &mut V,
    ) {
        let Self { kind, levels, root } = self;
        let scaled = xs.iter().map(|&v| v * scale - reference);
        let root_start = c * CHUNK;
        root.clear();
        for i in 0..levels.len() {
            let (done, rest) = levels.split_at_mut(i);
            let level = &mut rest[0];
            level.chunk.clear();
            if level.parent.is_none() && level.ratio == 1 {
                // The samples themselves (m = 1): scaled straight into the level's chunk.
                level.chunk.extend(scaled.clone());
            } else {
                if level.parent.is_none() && root.is_empty() {
                    root.extend(scaled.clone());
                }
                let (input, input_start) = match level.parent {
                    Some(p) => (&done[p].chunk[..], done[p].produced - done[p].chunk.len()),
                    None => (&root[..], root_start),
                };
                match (*kind, level.ratio) {
                    (_, 1) => level.chunk.extend_from_slice(input),
                    (DataKind::Frequency, _) => sum_groups(level, input),
                    (DataKind::Phase, _) => decimate(level, input, input_start),
                }
            }
            // Never more than the series' length (the last partial group is dropped).
            let room = level.len - level.produced;
            level.chunk.truncate(room);
            let first = level.produced;
            level.produced += level.chunk.len();
            if !level.chunk.is_empty() {
                visitor.visit(i, first, &level.chunk);
            }
        }
    }
}

/// Frequency data: sums of `ratio` consecutive parent values, carrying a partial group.
#[inline(always)]
fn sum_groups(level: &mut Level, input: &[f64]) {
    let r = level.ratio;
    let mut rest = input;
    if level.carry_n > 0 {
        let take = (r - level.carry_n).min(rest.len());
        level.carry += rest[..take].iter().sum::<f64>();
        level.carry_n += take;
        rest = &rest[take..];
        if level.carry_n == r {
            level.chunk.push(level.carry);
            level.carry = 0.0;
            level.carry_n = 0;
        }
    }
    let groups = rest.chunks_exact(r);
    let tail = groups.remainder();
    if r == 2 {
        // The common octave step, kept simple enough to vectorise.
        level.chunk.extend(groups.map(|g| g[0] + g[1]));
    } else {
        level.chunk.extend(groups.map(|g| g.iter().sum::<f64>()));
    }
    if !tail.is_empty() {
        level.carry = tail.iter().sum();
        level.carry_n = tail.len();
    }
}

/// Phase data: every `ratio`-th parent value, counted from the parent's first value.
#[inline(always)]
fn decimate(level: &mut Level, input: &[f64], input_start: usize) {
    let r = level.ratio;
    let first = (r - input_start % r) % r;
    level.chunk.extend(input.iter().skip(first).step_by(r));
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Collect(Vec<Vec<(usize, f64)>>);

    impl Visitor for Collect {
        fn visit(&mut self, level: usize, first: usize, values: &[f64]) {
            let out = &mut self.0[level];
            assert_eq!(out.len(), first, "chunks arrive in order without gaps");
            out.extend(values.iter().enumerate().map(|(j, &v)| (first + j, v)));
        }
    }

    /// Every level equals the direct definition (sums of m samples / every m-th sample),
    /// across chunk boundaries and for factors that are not multiples of each other.
    #[test]
    fn cascade_matches_the_direct_series() {
        let n = 3 * CHUNK + 1234;
        let x: Vec<f64> = (0..n).map(|k| ((k * 7919) % 1009) as f64 - 500.0).collect();
        let ms = [1usize, 2, 3, 4, 6, 10, 20, 40, 100, 1000, 4097];
        for kind in [DataKind::Frequency, DataKind::Phase] {
            let mut cascade = Cascade::new(&ms, n, kind);
            let mut got = Collect(vec![Vec::new(); ms.len()]);
            assert!(cascade.run(&x, 1.0, 0.0, &mut got, Interrupt::NEVER));
            for (i, &m) in ms.iter().enumerate() {
                let want: Vec<f64> = match kind {
                    DataKind::Frequency => x.chunks_exact(m).map(|g| g.iter().sum()).collect(),
                    DataKind::Phase => x.iter().copied().step_by(m).collect(),
                };
                assert_eq!(cascade.len(i), want.len(), "{kind:?} m = {m}");
                let values: Vec<f64> = got.0[i].iter().map(|p| p.1).collect();
                assert_eq!(values, want, "{kind:?} m = {m}");
            }
        }
    }
}
