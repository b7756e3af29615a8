//! The total deviation: the Allan variance of the record extended by reflection at both
//! ends, and its equivalent degrees of freedom.
//!
//! Reference: D. A. Howe, "The total deviation approach to long-term characterization of
//! frequency stability", IEEE Trans. UFFC 47:1102 (2000); W. J. Riley, NIST SP 1065 (2008),
//! sec. 5.2.11, eq. 25, and sec. 5.3.3, table 7 (EDF). With phase points `x_0..x_{N-1}`
//! the record is extended by `x*_{-j} = 2 x_0 - x_j` and `x*_{N-1+j} = 2 x_{N-1} - x_{N-1-j}`
//! (`j = 1..N-2`), and
//! `Tot sigma^2(m tau0) = sum_{i=1}^{N-2} (x*_{i-m} - 2 x*_i + x*_{i+m})^2 / (2 tau^2 (N-2))`;
//! the term count is `N - 2` at every tau (Stable32's `#`).
//!
//! Algorithm: the terms with `m <= i <= N-1-m` are exactly the overlapping Allan terms
//! `D_{i-m}`, whose sum the Allan pass already has (`allan/sums.rs`); only the `2(m - 1)`
//! terms that reach into a reflection are summed here, each formed exactly from three phase
//! differences in `i128`. Contract: `1 <= m <= (N-1)/2` (so no term reaches into both
//! reflections). Cost: O(m) per tau beyond the Allan sum, memory O(1).
//!
//! EDF (Howe; SP 1065 table 7): `edf = b N / m - c` with `(b, c) = (1.50, 0)` for white FM,
//! `(1.17, 0.22)` flicker FM and `(0.93, 0.36)` random-walk FM (`N` phase points). The
//! table gives no values for phase noise; there, as Stable32 and allantools' `edf_totdev` do,
//! the simple approximation of the overlapping Allan variance's EDF (SP 1065 table 5, after
//! Stein 1985) is used: `(N+1)(N-2m) / (2(N-m))` for white PM and
//! `exp(sqrt(ln((N-1)/(2m)) ln((2m+1)(N-1)/4)))` for flicker PM.

use super::hdev::to_f64;
use super::phase::PhaseStore;
use crate::analysis::AnalysisError;
use crate::analysis::interrupt::{Interrupt, POLL_STRIDE};

/// The sum of the reflected terms (`1 <= i < m` and `N-m <= i <= N-2`) of the total
/// variance at factor `m`, in the store's integer units (module doc); needs `2m < N`.
/// Polls `interrupt` every [`POLL_STRIDE`] terms (the largest factors make this a pass of
/// the order of the record).
pub(crate) fn reflected_sum(
    store: &PhaseStore,
    m: usize,
    interrupt: Interrupt,
) -> Result<f64, AnalysisError> {
    let n = store.len();
    debug_assert!(m >= 1 && 2 * m < n);
    let p = store.points();
    // `P_b - P_a` exactly (both within the record).
    let diff = |a: usize, b: usize| p[b].wrapping_sub(p[a]) as i128;
    let last = n - 1;
    let mut sum = 0.0;
    for i in 1..m {
        if i % POLL_STRIDE == 0 {
            interrupt.check()?;
        }
        // x*_{i-m} = 2 x_0 - x_{m-i}.
        let t = diff(m - i, 0) + diff(i, 0) + diff(i, i + m);
        let v = to_f64(t);
        sum += v * v;
    }
    for i in (n - m).max(1)..=n.saturating_sub(2) {
        if i % POLL_STRIDE == 0 {
            interrupt.check()?;
        }
        // x*_{i+m} = 2 x_{N-1} - x_{2(N-1)-i-m}.
        let t = diff(i, i - m) + diff(i, last) + diff(2 * last - i - m, last);
        let v = to_f64(t);
        sum += v * v;
    }
    Ok(sum)
}

/// Equivalent degrees of freedom of the total variance at factor `m` with `n_phase` phase
/// points and noise exponent `alpha` (-2..=2), see the module doc.
pub fn totdev_edf(alpha: i32, m: usize, n_phase: usize) -> f64 {
    let n = n_phase as f64;
    let mf = m as f64;
    match alpha {
        2 => (n + 1.0) * (n - 2.0 * mf) / (2.0 * (n - mf)),
        1 => {
            let a = (n - 1.0) / (2.0 * mf);
            let b = (2.0 * mf + 1.0) * (n - 1.0) / 4.0;
            (a.ln() * b.ln()).sqrt().exp()
        }
        0 => 1.50 * n / mf,
        -1 => 1.17 * n / mf - 0.22,
        _ => 0.93 * n / mf - 0.36,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::allan::DataKind;
    use crate::analysis::allan::phase::Prepared;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// The reflected terms of a large factor are a pass of the order of the record: it polls
    /// at the interrupt stride, gives the same sum as when never interrupted, and stops with
    /// `Cancelled` once raised.
    #[test]
    fn the_reflected_sum_polls_at_the_stride_and_stops_when_raised() {
        let n = 4 * POLL_STRIDE + 3;
        let x: Vec<f64> = (0..n).map(|k| ((k * 7919) % 1009) as f64 - 500.0).collect();
        let prep = Prepared::new(&x, DataKind::Frequency).unwrap();
        let store = PhaseStore::build(&x, DataKind::Frequency, &prep, None);
        let m = 2 * POLL_STRIDE;
        let polls = AtomicUsize::new(0);
        let counting = || {
            polls.fetch_add(1, Ordering::Relaxed);
            false
        };
        let counted = reflected_sum(&store, m, Interrupt::new(&counting)).unwrap();
        assert_eq!(
            counted.to_bits(),
            reflected_sum(&store, m, Interrupt::NEVER)
                .unwrap()
                .to_bits()
        );
        // `2 (m - 1)` terms: at least one poll per stride of them.
        assert!(polls.load(Ordering::Relaxed) >= 2 * (m - 1) / POLL_STRIDE - 1);
        let raised = || true;
        assert_eq!(
            reflected_sum(&store, m, Interrupt::new(&raised)),
            Err(AnalysisError::Cancelled)
        );
    }
}
