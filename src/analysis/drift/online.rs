//! The online filtered drift of the structural drift model: the filter of `filter.rs` run
//! sample by sample with its state carried across calls, for a live stream.
//!
//! Reference: Durbin & Koopman, *Time Series Analysis by State Space Methods* (2nd ed.
//! 2012), sec. 4.3.2 (the filter) and 4.3.4 (its steady state). The filtered drift of sample
//! t is `a(t|t)[0] = a(t)[0] + K(t)[0] v(t)`, the level state's estimate from the samples up
//! to t; the smoother, which also uses later samples, is offline only.
//!
//! Contract: the prior is the approximate diffuse one of the batch smoother's forward pass
//! (variance 1e6 nm^2 on the drift states, mean 0), and every step is the batch pass's own
//! arithmetic (`filter::transient_step`, then the steady-state recursion
//! `a(t+1) = A a(t) + b y(t)` from the same sample, since the switch depends only on the
//! sample index). So feeding a record in pieces of any sizes gives bit for bit the values of
//! [`super::filter::filtered_drift`] on the whole record. Samples must be finite.
//!
//! Complexity: O(m^3) per sample during the transient (m the state dimension), O(m^2) after;
//! memory O(m^2), nothing allocated per sample.

#![allow(clippy::needless_range_loop)]

use super::filter::{
    APPROXIMATE_DIFFUSE_VARIANCE, Monitor, Steady, Update, steady_level_variance, steady_state,
    transient_step,
};
use super::model::StructuralStateSpace;
use crate::analysis::AnalysisError;

/// The filter of one stream.
#[derive(Debug, Clone)]
pub struct OnlineDriftFilter {
    m: usize,
    d: usize,
    t: Vec<f64>,
    q: Vec<f64>,
    h: f64,
    /// The prediction `a(t)`, `P(t)` of the next sample.
    a: Vec<f64>,
    p: Vec<f64>,
    k: Vec<f64>,
    k_prev: Vec<f64>,
    f_prev: f64,
    att: Vec<f64>,
    tp: Vec<f64>,
    next: Vec<f64>,
    monitor: Monitor,
    steady: Option<Steady>,
    steady_variance: f64,
    /// Samples filtered.
    index: usize,
    converged_at: Option<usize>,
    last: Option<(f64, f64)>,
}

impl OnlineDriftFilter {
    /// A filter at sample 0 of `ss`.
    pub fn new(ss: &StructuralStateSpace) -> OnlineDriftFilter {
        let m = ss.spec.dim();
        let d = ss.spec.drift.states();
        let flat = |mat: &nalgebra::DMatrix<f64>| -> Vec<f64> {
            (0..m * m).map(|i| mat[(i / m, i % m)]).collect()
        };
        let mut p = flat(&ss.p_star);
        for i in 0..d {
            p[i * m + i] += APPROXIMATE_DIFFUSE_VARIANCE;
        }
        OnlineDriftFilter {
            m,
            d,
            t: flat(&ss.transition),
            q: flat(&ss.state_noise_covariance),
            h: ss.measurement_variance,
            a: vec![0.0; m],
            p,
            k: vec![0.0; m],
            k_prev: vec![0.0; m],
            f_prev: f64::NAN,
            att: vec![0.0; m],
            tp: vec![0.0; m * m],
            next: vec![0.0; m],
            monitor: Monitor::default(),
            steady: None,
            steady_variance: f64::NAN,
            index: 0,
            converged_at: None,
            last: None,
        }
    }

    /// Filters `y` (nm), writing the filtered drift of each sample into `drift` (same
    /// length). A degenerate model (innovation variance not positive) is an error.
    pub fn process(&mut self, y: &[f64], drift: &mut [f64]) -> Result<(), AnalysisError> {
        if y.len() != drift.len() {
            return Err(AnalysisError::InvalidOption {
                name: "drift output",
                reason: format!("has {} samples, the input {}", drift.len(), y.len()),
            });
        }
        let (m, d) = (self.m, self.d);
        for (&yi, out) in y.iter().zip(drift.iter_mut()) {
            if let Some(s) = &self.steady {
                let v = yi - self.a[0] - self.a[d];
                *out = self.a[0] + s.k[0] * v;
                for r in 0..m {
                    self.next[r] =
                        (0..m).map(|c| s.a[r * m + c] * self.a[c]).sum::<f64>() + s.b[r] * yi;
                }
                self.a.copy_from_slice(&self.next);
                self.index += 1;
                self.last = Some((*out, self.steady_variance));
                continue;
            }
            let Update {
                f, level_variance, ..
            } = transient_step(
                &self.t,
                &self.q,
                self.h,
                d,
                yi,
                self.index,
                &mut self.a,
                &mut self.p,
                &mut self.k,
                &mut self.att,
                &mut self.tp,
            )?;
            *out = self.att[0];
            self.last = Some((*out, level_variance));
            self.index += 1;
            if self
                .monitor
                .converged(&self.k, &self.k_prev, f, self.f_prev)
            {
                let p = &self.p;
                let f = p[0] + p[d] + p[d * m] + p[d * m + d] + self.h;
                let s = steady_state(&self.t, &self.k, p, f, m, d);
                self.steady_variance = steady_level_variance(&s, d);
                self.steady = Some(s);
                self.converged_at = Some(self.index);
            } else {
                self.k_prev.copy_from_slice(&self.k);
                self.f_prev = f;
            }
        }
        Ok(())
    }

    /// The filtered drift of the last sample and its variance (None before the first).
    pub fn last(&self) -> Option<(f64, f64)> {
        self.last
    }

    /// Samples filtered so far.
    pub fn samples(&self) -> usize {
        self.index
    }

    /// Index of the first sample filtered with the steady-state gain.
    pub fn converged_at(&self) -> Option<usize> {
        self.converged_at
    }
}
