//! The vector kernels of the Allan computation and their portable twins, in one place.
//!
//! Every kernel here has a portable twin beside it and is chosen through
//! [`cpu::features`] (so `DRIFTLAB_PORTABLE=1` selects the
//! twin everywhere). Each vector kernel keeps its twin's lanes, order of additions and fused
//! multiply-adds, so every result of this module is bitwise the same on every CPU; the tests
//! below hold each kernel to its twin bit for bit.
//!
//! - [`block_sum`]: `sum_i D_i(m)^2`, `D_i = P_{i+2m} - 2 P_{i+m} + P_i`, the overlapping
//!   Allan sum over a block of terms (NIST SP 1065, eq. 11) from the exact integer phase.
//!   Sixteen lanes, each an FMA chain; the conversion of `D` to f64 rounds to nearest, ties
//!   to even, in every variant. O(terms).
//! - [`diff_chain_lanes`]: the sums of a series, its first and its second differences (and
//!   of their squares and lag-1 products) for the lag-1 noise identification (Riley &
//!   Greenhall 2004), for the exact two-pass path. Four lanes, no fused operations.
//!   O(values).
//! - [`lag1_lanes`]: the seven sums of the one-pass path (`allan/lag1_sums.rs`): a series,
//!   its squares, lag-1 products and index-weighted values, and the squares and lag-1 and
//!   lag-2 products of its shifted first differences. Four lanes, fused multiply-adds.
//!   O(values).
//! - [`vectorised`]: runs a closure compiled for AVX2 and FMA, for the streaming code
//!   around those kernels.
//! - [`prefer_huge_pages`]: a paging hint for the phase store; no effect on any value.

use crate::analysis::cpu;

/// Accumulator lanes of [`block_sum`]: term `k` of a block goes to lane `k % LANES`, the lanes
/// are added left to right at the end, and the terms past the last full group of `LANES` are
/// summed separately and added last. Sixteen lanes are four AVX2 registers or two AVX-512
/// ones: independent add chains.
const LANES: usize = 16;

/// `D = p2 - 2 p1 + p0` as f64: exact in wrapping `i64` arithmetic (the true value fits, see
/// `phase.rs`), then rounded to nearest once.
#[inline(always)]
pub(super) fn term(p0: i64, p1: i64, p2: i64) -> f64 {
    p2.wrapping_sub(p1.wrapping_add(p1)).wrapping_add(p0) as f64
}

/// `sum_{i=i0}^{i1-1} D_i(m)^2` from the phase `p` (a store's points or its first points).
///
/// Panics unless `i0 <= i1` and `i1 + 2m <= p.len()` (the three streams lie inside `p`).
pub(super) fn block_sum(p: &[i64], m: usize, i0: usize, i1: usize) -> f64 {
    assert!(i0 <= i1 && i1 + 2 * m <= p.len());
    #[cfg(target_arch = "x86_64")]
    {
        let f = cpu::features();
        if f.avx512 {
            // SAFETY: `features` reports AVX-512F/DQ and FMA on this CPU, and the assertion
            // above is the kernel's bounds contract.
            return unsafe { block_sum_avx512(p, m, i0, i1) };
        }
        if f.avx2_fma {
            // SAFETY: `features` reports AVX2 and FMA on this CPU, and the assertion above is
            // the kernel's bounds contract.
            return unsafe { block_sum_avx2(p, m, i0, i1) };
        }
    }
    block_sum_portable(p, m, i0, i1)
}

/// The portable twin of the [`block_sum`] kernels: [`LANES`] accumulators over fixed-size
/// views (no bounds checks in the loop), `mul_add` where they fuse.
fn block_sum_portable(p: &[i64], m: usize, i0: usize, i1: usize) -> f64 {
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

/// [`block_sum_portable`] in AVX2 intrinsics, lane for lane (the compiler does not keep four
/// accumulator registers apart when it vectorises the twin).
///
/// # Safety
/// The CPU must support AVX2 and FMA, and `i0 <= i1`, `i1 + 2m <= p.len()`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn block_sum_avx2(p: &[i64], m: usize, i0: usize, i1: usize) -> f64 {
    use std::arch::x86_64::*;
    let n = i1 - i0;
    let full = n / LANES * LANES;
    let mut lanes = [0.0_f64; LANES];
    // SAFETY: every load stays in `i0..i1 + 2m` of `p` (the caller's contract): `k + 16 <=
    // full <= n`, so the last load ends at `i0 + 2m + n = i1 + 2m`; the stores write `lanes`.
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

/// Four `i64` to f64, rounded to nearest (ties to even) as `as f64` and AVX-512's conversion
/// round. With `v = h 2^32 + l` (`h` the signed upper half, `l` the unsigned lower one), both
/// halves convert exactly by the exponent trick (`2^52 + u` has `u` as its low mantissa
/// bits), `h 2^32` is exact, and the fused multiply-add rounds the exact sum once.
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

/// [`block_sum_portable`] in AVX-512 intrinsics, lane for lane: lanes 0..8 and 8..16 are the
/// two accumulator registers.
///
/// # Safety
/// The CPU must support AVX-512F/DQ and FMA, and `i0 <= i1`, `i1 + 2m <= p.len()`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,fma")]
unsafe fn block_sum_avx512(p: &[i64], m: usize, i0: usize, i1: usize) -> f64 {
    use std::arch::x86_64::*;
    let n = i1 - i0;
    let full = n / LANES * LANES;
    let mut lanes = [0.0_f64; LANES];
    // SAFETY: as in `block_sum_avx2`: `k + 16 <= full <= n`, so the last load ends at
    // `i0 + 2m + n = i1 + 2m`; the stores write `lanes`.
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

/// Runs `f` compiled for AVX2 and FMA when the CPU has them, so that the `inline(always)`
/// code it calls is vectorised four lanes wide, else as it is. The values are the same
/// either way: Rust never fuses a separate multiply and add, and `mul_add` rounds once on
/// every path.
#[inline]
pub(super) fn vectorised<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    {
        if cpu::features().avx2_fma {
            // SAFETY: `features` reports AVX2 and FMA on this CPU, the only requirement of
            // the `target_feature` function; its body is safe code.
            return unsafe { with_avx2_fma(f) };
        }
    }
    f()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn with_avx2_fma<R>(f: impl FnOnce() -> R) -> R {
    f()
}

/// Lanes of [`diff_chain_lanes`]: nine accumulators of four lanes fit the sixteen AVX2
/// registers with room for the temporaries.
pub(super) const RUN_LANES: usize = 4;

/// For run elements `i < full` (`full` a multiple of [`RUN_LANES`]) with value `v = s[0][i]`
/// and predecessors `v1 = s[1][i]`, `v2 = s[2][i]`, `v3 = s[3][i]`: lane `i % RUN_LANES` of
/// the sums of `v, v^2, v1 v`, of `w, w^2, w1 w` (`w = v - v1`, `w1 = v1 - v2`) and of
/// `u, u^2, u1 u` (`u = w - w1`, `u1 = w1 - (v2 - v3)`).
///
/// Panics if a slice of `s` is shorter than `full`.
pub(super) fn diff_chain_lanes(s: [&[f64]; 4], full: usize) -> [[f64; RUN_LANES]; 9] {
    assert!(full.is_multiple_of(RUN_LANES) && s.iter().all(|q| q.len() >= full));
    #[cfg(target_arch = "x86_64")]
    {
        if cpu::features().avx2_fma {
            // SAFETY: `features` reports AVX2 on this CPU, and the assertion above is the
            // kernel's bounds contract.
            return unsafe { diff_chain_lanes_avx2(s, full) };
        }
    }
    diff_chain_lanes_portable(s, full)
}

/// The portable twin of [`diff_chain_lanes`].
#[inline(always)]
fn diff_chain_lanes_portable(s: [&[f64]; 4], full: usize) -> [[f64; RUN_LANES]; 9] {
    let mut acc = [[0.0_f64; RUN_LANES]; 9];
    for i in (0..full).step_by(RUN_LANES) {
        for l in 0..RUN_LANES {
            let (v, v1, v2, v3) = (s[0][i + l], s[1][i + l], s[2][i + l], s[3][i + l]);
            let (w, w1, w2) = (v - v1, v1 - v2, v2 - v3);
            let (u, u1) = (w - w1, w1 - w2);
            let t = [v, v * v, v1 * v, w, w * w, w1 * w, u, u * u, u1 * u];
            for (a, t) in acc.iter_mut().zip(t) {
                a[l] += t;
            }
        }
    }
    acc
}

/// [`diff_chain_lanes_portable`] in AVX2 intrinsics, the same operations in the same lanes
/// (the compiler pairs the nine sums instead of the lanes when it vectorises the twin).
///
/// # Safety
/// The CPU must support AVX2, and every slice of `s` must have at least `full` elements,
/// `full` a multiple of [`RUN_LANES`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn diff_chain_lanes_avx2(s: [&[f64]; 4], full: usize) -> [[f64; RUN_LANES]; 9] {
    use std::arch::x86_64::*;
    let mut out = [[0.0_f64; RUN_LANES]; 9];
    // SAFETY: `i + 4 <= full <= len` for every load (the caller's contract); the stores
    // write `out`.
    unsafe {
        let p = s.map(<[f64]>::as_ptr);
        let mut acc = [_mm256_setzero_pd(); 9];
        let mut i = 0;
        while i < full {
            let v = _mm256_loadu_pd(p[0].add(i));
            let v1 = _mm256_loadu_pd(p[1].add(i));
            let v2 = _mm256_loadu_pd(p[2].add(i));
            let v3 = _mm256_loadu_pd(p[3].add(i));
            let w = _mm256_sub_pd(v, v1);
            let w1 = _mm256_sub_pd(v1, v2);
            let w2 = _mm256_sub_pd(v2, v3);
            let u = _mm256_sub_pd(w, w1);
            let u1 = _mm256_sub_pd(w1, w2);
            let t = [
                v,
                _mm256_mul_pd(v, v),
                _mm256_mul_pd(v1, v),
                w,
                _mm256_mul_pd(w, w),
                _mm256_mul_pd(w1, w),
                u,
                _mm256_mul_pd(u, u),
                _mm256_mul_pd(u1, u),
            ];
            for (a, t) in acc.iter_mut().zip(t) {
                *a = _mm256_add_pd(*a, t);
            }
            i += RUN_LANES;
        }
        for (o, a) in out.iter_mut().zip(acc) {
            _mm256_storeu_pd(o.as_mut_ptr(), a);
        }
    }
    out
}

/// Adds value `j`'s terms (`j >= 3`) of `a` to the seven sums of [`lag1_lanes`], in the
/// kernels' order: `v, v^2, v1 v, w^2, w1 w, w2 w, k v` with the shifted differences
/// `w = (v - v1) - c`, ... and the index `k = base + j`.
#[inline(always)]
pub(super) fn add_lag1_terms(acc: &mut [f64; 7], a: &[f64], j: usize, c: f64, base: f64) {
    let (v, v1, v2, v3) = (a[j], a[j - 1], a[j - 2], a[j - 3]);
    let (w, w1, w2) = ((v - v1) - c, (v1 - v2) - c, (v2 - v3) - c);
    acc[0] += v;
    acc[1] = v.mul_add(v, acc[1]);
    acc[2] = v1.mul_add(v, acc[2]);
    acc[3] = w.mul_add(w, acc[3]);
    acc[4] = w1.mul_add(w, acc[4]);
    acc[5] = w2.mul_add(w, acc[5]);
    acc[6] = (base + j as f64).mul_add(v, acc[6]);
}

/// Lanes of [`lag1_lanes`]: seven accumulators of four lanes and the temporaries fit the
/// sixteen AVX2 registers.
pub(super) const LAG1_LANES: usize = 4;

/// The seven sums of the one-pass noise identification (`allan/lag1_sums.rs`) over values
/// `3..3 + full` of `a` (`full` a multiple of [`LAG1_LANES`]): lane `l` takes the values
/// `3 + l mod LAG1_LANES`, each through [`add_lag1_terms`] with the shift `c` and the index
/// of `a[0]` `base`.
///
/// Panics unless `full + 3 <= a.len()`.
pub(super) fn lag1_lanes(a: &[f64], full: usize, c: f64, base: f64) -> [[f64; LAG1_LANES]; 7] {
    assert!(full.is_multiple_of(LAG1_LANES) && full + 3 <= a.len());
    #[cfg(target_arch = "x86_64")]
    {
        if cpu::features().avx2_fma {
            // SAFETY: `features` reports AVX2 and FMA on this CPU, and the assertion above is
            // the kernel's bounds contract.
            return unsafe { lag1_lanes_avx2(a, full, c, base) };
        }
    }
    lag1_lanes_portable(a, full, c, base)
}

/// The portable twin of [`lag1_lanes`].
#[inline(always)]
fn lag1_lanes_portable(a: &[f64], full: usize, c: f64, base: f64) -> [[f64; LAG1_LANES]; 7] {
    let mut lanes = [[0.0_f64; LAG1_LANES]; 7];
    for i in (0..full).step_by(LAG1_LANES) {
        for l in 0..LAG1_LANES {
            let mut acc = lanes.map(|lane| lane[l]);
            add_lag1_terms(&mut acc, a, 3 + i + l, c, base);
            for (lane, v) in lanes.iter_mut().zip(acc) {
                lane[l] = v;
            }
        }
    }
    lanes
}

/// [`lag1_lanes_portable`] in AVX2 intrinsics, the same operations in the same lanes.
///
/// # Safety
/// The CPU must support AVX2 and FMA, and `full + 3 <= a.len()`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn lag1_lanes_avx2(a: &[f64], full: usize, c: f64, base: f64) -> [[f64; LAG1_LANES]; 7] {
    use std::arch::x86_64::*;
    let mut out = [[0.0_f64; LAG1_LANES]; 7];
    // SAFETY: the loads read `a[i..i + 3 + LAG1_LANES]` for `i + LAG1_LANES <= full`, inside `a` by the
    // caller's contract; the stores write `out`.
    unsafe {
        let p = a.as_ptr();
        let shift = _mm256_set1_pd(c);
        let step = _mm256_set1_pd(LAG1_LANES as f64);
        let mut index = _mm256_add_pd(_mm256_set1_pd(base), _mm256_setr_pd(3.0, 4.0, 5.0, 6.0));
        let mut acc = [_mm256_setzero_pd(); 7];
        let mut i = 0;
        while i < full {
            let v = _mm256_loadu_pd(p.add(i + 3));
            let v1 = _mm256_loadu_pd(p.add(i + 2));
            let v2 = _mm256_loadu_pd(p.add(i + 1));
            let v3 = _mm256_loadu_pd(p.add(i));
            let w = _mm256_sub_pd(_mm256_sub_pd(v, v1), shift);
            let w1 = _mm256_sub_pd(_mm256_sub_pd(v1, v2), shift);
            let w2 = _mm256_sub_pd(_mm256_sub_pd(v2, v3), shift);
            acc[0] = _mm256_add_pd(acc[0], v);
            acc[1] = _mm256_fmadd_pd(v, v, acc[1]);
            acc[2] = _mm256_fmadd_pd(v1, v, acc[2]);
            acc[3] = _mm256_fmadd_pd(w, w, acc[3]);
            acc[4] = _mm256_fmadd_pd(w1, w, acc[4]);
            acc[5] = _mm256_fmadd_pd(w2, w, acc[5]);
            acc[6] = _mm256_fmadd_pd(index, v, acc[6]);
            index = _mm256_add_pd(index, step);
            i += LAG1_LANES;
        }
        for (o, a) in out.iter_mut().zip(acc) {
            _mm256_storeu_pd(o.as_mut_ptr(), a);
        }
    }
    out
}

/// Asks the kernel to back a large, not yet touched buffer with transparent huge pages
/// (Linux `madvise(MADV_HUGEPAGE)`), so that faulting in a phase store takes fewer, larger
/// pages. Only advice: the contents are unchanged, failure is harmless and ignored;
/// elsewhere this is a no-op.
pub(super) fn prefer_huge_pages<T>(buf: &mut [T]) {
    #[cfg(target_os = "linux")]
    {
        const HUGE: usize = 2 << 20;
        let start = buf.as_mut_ptr() as usize;
        let end = start + std::mem::size_of_val(buf);
        let aligned = start.next_multiple_of(HUGE);
        if end > aligned + HUGE {
            let len = (end - aligned) / HUGE * HUGE;
            // SAFETY: [aligned, aligned + len) lies inside `buf`, memory this process owns
            // for the duration of the call; MADV_HUGEPAGE only changes how the kernel backs
            // the pages, never their contents or validity, so no Rust invariant is affected.
            let _ =
                unsafe { libc::madvise(aligned as *mut libc::c_void, len, libc::MADV_HUGEPAGE) };
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = buf;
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
    /// added in order: the reference the portable twin is held to.
    fn straight_sum(p: &[i64], m: usize, i0: usize, i1: usize) -> f64 {
        (i0..i1)
            .map(|i| {
                let d = i128::from(p[i + 2 * m]) - 2 * i128::from(p[i + m]) + i128::from(p[i]);
                (d as f64) * (d as f64)
            })
            .sum()
    }

    /// A series with a large offset and a slow drift, as the noise identification sees.
    fn series(n: usize, seed: u64) -> Vec<f64> {
        let mut state = seed;
        let mut ar = 0.0;
        (0..n)
            .map(|k| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let e = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
                ar = 0.6 * ar + e;
                1e3 + ar + 0.01 * k as f64
            })
            .collect()
    }

    const BLOCKS: [(usize, usize, usize); 5] = [
        (1, 0, 4998),
        (3, 5, 700),
        (64, 17, 4000),
        (1000, 1, 2999),
        (7, 9, 9),
    ];

    #[test]
    fn the_portable_block_sum_is_the_straight_sum_to_rounding() {
        let p = wide_phase(5000);
        for (m, i0, i1) in BLOCKS.into_iter().filter(|b| b.1 < b.2) {
            let portable = block_sum_portable(&p, m, i0, i1);
            // Only the order of the additions differs (all terms positive, a few thousand).
            let reference = straight_sum(&p, m, i0, i1);
            assert!(
                ((portable - reference) / reference).abs() < 1e-12,
                "m = {m}: {portable} vs {reference}"
            );
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_vector_block_sums_are_the_portable_twin_to_the_bit() {
        let f = cpu::detected();
        assert!(f.avx2_fma || !f.avx512, "AVX-512 without AVX2");
        let p = wide_phase(5000);
        for (m, i0, i1) in BLOCKS {
            let portable = block_sum_portable(&p, m, i0, i1);
            if f.avx2_fma {
                // SAFETY: the CPU has AVX2 and FMA; `i0 <= i1`, `i1 + 2m <= p.len()`.
                let v = unsafe { block_sum_avx2(&p, m, i0, i1) };
                assert_eq!(v.to_bits(), portable.to_bits(), "AVX2, m = {m}");
            }
            if f.avx512 {
                // SAFETY: the CPU has AVX-512F/DQ and FMA; bounds as above.
                let v = unsafe { block_sum_avx512(&p, m, i0, i1) };
                assert_eq!(v.to_bits(), portable.to_bits(), "AVX-512, m = {m}");
            }
            assert_eq!(block_sum(&p, m, i0, i1).to_bits(), portable.to_bits());
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_conversion_rounds_as_the_cast() {
        if !cpu::detected().avx2_fma {
            eprintln!("no AVX2 + FMA on this CPU: nothing to compare");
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
        let values: Vec<i64> = edge.iter().copied().chain(wide_phase(4000)).collect();
        for chunk in values.chunks_exact(4) {
            let mut out = [0.0_f64; 4];
            // SAFETY: the CPU has AVX2 and FMA; loads and stores of four elements.
            unsafe {
                let v = _mm256_loadu_si256(chunk.as_ptr().cast());
                _mm256_storeu_pd(out.as_mut_ptr(), i64_to_f64_avx2(v));
            }
            for (v, f) in chunk.iter().zip(out) {
                assert_eq!(f.to_bits(), (*v as f64).to_bits(), "{v}");
            }
        }
    }

    #[test]
    fn the_difference_chain_lanes_are_the_direct_sums_to_rounding() {
        let a = series(4099, 5);
        let full = 4096;
        let s = [&a[3..], &a[2..4098], &a[1..4097], &a[..4096]];
        let lanes = diff_chain_lanes_portable(s, full);
        let mut want = [0.0_f64; 9];
        let mut scale = [0.0_f64; 9];
        for (((&v, &v1), &v2), &v3) in s[0].iter().zip(s[1]).zip(s[2]).zip(s[3]).take(full) {
            let (w, w1, w2) = (v - v1, v1 - v2, v2 - v3);
            let (u, u1) = (w - w1, w1 - w2);
            let t = [v, v * v, v1 * v, w, w * w, w1 * w, u, u * u, u1 * u];
            for ((a, b), t) in want.iter_mut().zip(&mut scale).zip(t) {
                *a += t;
                *b += t.abs();
            }
        }
        for j in 0..9 {
            let got: f64 = lanes[j].iter().sum();
            assert!((got - want[j]).abs() <= 1e-12 * scale[j], "sum {j}");
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_difference_chain_lanes_are_the_portable_twin_to_the_bit() {
        if !cpu::detected().avx2_fma {
            eprintln!("no AVX2 + FMA on this CPU: nothing to compare");
            return;
        }
        let a = series(4099, 11);
        for full in [0, 4, 8, 4096] {
            let s = [&a[3..], &a[2..4098], &a[1..4097], &a[..4096]];
            let portable = diff_chain_lanes_portable(s, full);
            // SAFETY: the CPU has AVX2; every slice holds 4096 >= `full` values.
            let avx2 = unsafe { diff_chain_lanes_avx2(s, full) };
            let bits = |l: [[f64; RUN_LANES]; 9]| l.map(|r| r.map(f64::to_bits));
            assert_eq!(bits(portable), bits(avx2), "full {full}");
            assert_eq!(bits(diff_chain_lanes(s, full)), bits(portable));
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_lag1_lanes_are_the_portable_twin_to_the_bit() {
        if !cpu::detected().avx2_fma {
            eprintln!("no AVX2 + FMA on this CPU: nothing to compare");
            return;
        }
        let a = series(4099, 11);
        for full in [0, 4, 8, 4096] {
            let portable = lag1_lanes_portable(&a, full, 0.37, 1234.0);
            // SAFETY: the CPU has AVX2 and FMA; `full + 3 <= a.len()`.
            let avx2 = unsafe { lag1_lanes_avx2(&a, full, 0.37, 1234.0) };
            let bits = |l: [[f64; LAG1_LANES]; 7]| l.map(|r| r.map(f64::to_bits));
            assert_eq!(bits(portable), bits(avx2), "full {full}");
            assert_eq!(bits(lag1_lanes(&a, full, 0.37, 1234.0)), bits(portable));
        }
    }

    /// The streaming code compiled for AVX2 + FMA is its baseline build to the bit: here the
    /// portable lanes, whose `mul_add`s become fused instructions there and library calls
    /// here.
    #[test]
    fn vectorised_code_is_the_baseline_build_to_the_bit() {
        let a = series(4099, 13);
        let bits = |l: [[f64; LAG1_LANES]; 7]| l.map(|r| r.map(f64::to_bits));
        let plain = lag1_lanes_portable(&a, 4096, -0.11, 77.0);
        let fast = vectorised(|| lag1_lanes_portable(&a, 4096, -0.11, 77.0));
        assert_eq!(bits(plain), bits(fast));
    }
}
