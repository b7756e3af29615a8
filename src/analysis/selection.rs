//! Model identification and selection: fit every candidate, score it by an information
//! criterion, check its residuals for whiteness, and pick one (docs/method.md, steps 2-4).
//!
//! References: Akaike, "A new look at the statistical model identification", IEEE Trans.
//! Automatic Control 19(6):716-723 (1974); Schwarz, "Estimating the dimension of a model",
//! Ann. Statist. 6(2):461-464 (1978); the residual test is `analysis::ljung_box`.
//! Conventions as statsmodels 0.15:
//!
//! - AR(p) candidates are fitted by Yule-Walker (biased autocovariance) or Burg, ARMA(p, q>0)
//!   candidates by Hannan-Rissanen; each is then scored by the *exact* Gaussian
//!   log-likelihood `llf` at those parameters (Kalman filter, stationary prior,
//!   `analysis::likelihood`), not re-optimised.
//! - `AIC = -2 llf + 2k`, `BIC = -2 llf + k ln N`, `k = p + q + 1` (sigma^2 counted, the mean
//!   not: the series is demeaned beforehand, as statsmodels `trend='n'`).
//! - Ljung-Box on the one-step prediction errors with `model_df = p + q`.
//! - The MA sign is the "+" form: `x(k) = sum phi_i x(k-i) + a(k) + sum theta_j a(k-j)`.
//!
//! The paper warns that AIC tends to over-fit; [`SelectionOptions::parsimony_threshold`]
//! implements its caution: the lowest-order candidate whose criterion is within that many
//! units of the minimum is chosen instead (2 is the usual "not distinguishable" margin for
//! AIC differences, 10 a "very strong evidence" margin for BIC, Kass & Raftery 1995).
//!
//! Cost for N samples: one autocovariance pass to lag max(L, p, acf_max_lag) shared by the
//! correlogram and every AR fit (FFT, two threads); one streamed long-AR residual pass per
//! long-AR order shared by the ARMA candidates (O(N log M), no stored residual series) plus
//! one bias-correction pass per ARMA candidate; per candidate ONE fused pass: the Kalman
//! filter's prediction errors (for pure AR candidates its exact steady-state FIR after the
//! first block, see `analysis::likelihood`), 4096 at a time, feed the exact likelihood, the
//! Ljung-Box lag sums and the Welch segments while they are in cache
//! (O(N (m + h) + N log L)).
//! Threads (N >= 2^20 and two cores): two workers take jobs from one queue
//! (`analysis::parallel`), the Hannan-Rissanen fits first (each queues its ARMA candidates
//! when done), then the AR candidates, so one core fits the ARMA models while the other
//! scores the AR ones; the calling thread collects the results and runs the progress
//! callback. Memory: no series-length buffer at all; O(L + h + 4096) per job.

use std::fmt;
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, Ordering};

use serde::{Deserialize, Serialize};

use super::ar::{burg_from_sums, is_invertible, is_stationary, yule_walker};
use super::ar_residual_sums::ArResidualSums;
use super::arma::{
    HannanRissanenOptions, MAX_AR_ORDER, MAX_MA_ORDER, Step2Fit, default_initial_ar_order,
    streamed_step2_fits,
};
use super::correlation::{
    Correlogram, LagSumStream, correlogram_from_autocovariance, demeaned_lag_sums_checked,
    sums_to_autocovariance, worker_count,
};
use super::interrupt::Interrupt;
use super::likelihood::gaussian_loglik_streamed;
pub use super::ljung_box::{LjungBox, ljung_box};
use super::ljung_box::{ljung_box_from_sums, ljung_box_max_lag};
use super::parallel::{Queue, run_jobs};
use super::spectrum::{
    DEFAULT_SEGMENT_LEN, MIN_SEGMENT_LEN, Overlap, PsdSummary, WelchStream, summarize_residual_psd,
};
use super::{AnalysisError, ArmaModel};

/// One candidate model order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CandidateSpec {
    /// AR order p.
    pub p: usize,
    /// MA order q.
    pub q: usize,
}

impl CandidateSpec {
    /// Number of parameters counted by the criteria: `p + q + 1` (sigma^2 included).
    pub fn n_params(&self) -> usize {
        self.p + self.q + 1
    }
}

impl fmt::Display for CandidateSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.q == 0 {
            write!(f, "AR({})", self.p)
        } else {
            write!(f, "ARMA({},{})", self.p, self.q)
        }
    }
}

impl FromStr for CandidateSpec {
    type Err = AnalysisError;

    /// Parses `AR1`, `AR(1)`, `MA(1)`, `ARMA11`, `ARMA(2,1)` (case-insensitive, spaces
    /// ignored). Without parentheses an ARMA name needs exactly two digits, p then q.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = |why: &str| AnalysisError::InvalidOption {
            name: "candidates",
            reason: format!("cannot read model {s:?}: {why} (expected e.g. AR(1), ARMA(2,1))"),
        };
        let t: String = s
            .chars()
            .filter(|c| !c.is_whitespace())
            .collect::<String>()
            .to_ascii_uppercase();
        let (kind, rest) = if let Some(r) = t.strip_prefix("ARMA") {
            ("ARMA", r)
        } else if let Some(r) = t.strip_prefix("AR") {
            ("AR", r)
        } else if let Some(r) = t.strip_prefix("MA") {
            ("MA", r)
        } else {
            return Err(bad("unknown model family"));
        };
        let orders: Vec<usize> = if let Some(inner) = rest.strip_prefix('(') {
            let inner = inner.strip_suffix(')').ok_or_else(|| bad("missing ')'"))?;
            inner
                .split(',')
                .map(|v| {
                    v.parse::<usize>()
                        .map_err(|_| bad("orders must be integers"))
                })
                .collect::<Result<_, _>>()?
        } else if kind == "ARMA" {
            let digits: Vec<usize> = rest
                .chars()
                .map(|c| c.to_digit(10).map(|d| d as usize))
                .collect::<Option<_>>()
                .ok_or_else(|| bad("orders must be digits"))?;
            if digits.len() != 2 {
                return Err(bad("ARMA without parentheses takes two digits, p and q"));
            }
            digits
        } else {
            vec![
                rest.parse::<usize>()
                    .map_err(|_| bad("order must be an integer"))?,
            ]
        };
        let spec = match (kind, orders.as_slice()) {
            ("AR", [p]) => CandidateSpec { p: *p, q: 0 },
            ("MA", [q]) => CandidateSpec { p: 0, q: *q },
            ("ARMA", [p, q]) => CandidateSpec { p: *p, q: *q },
            _ => return Err(bad("wrong number of orders")),
        };
        spec.validate()?;
        Ok(spec)
    }
}

impl CandidateSpec {
    fn validate(&self) -> Result<(), AnalysisError> {
        if self.p > MAX_AR_ORDER || self.q > MAX_MA_ORDER {
            return Err(AnalysisError::InvalidOption {
                name: "candidates",
                reason: format!(
                    "{self}: orders up to p = {MAX_AR_ORDER}, q = {MAX_MA_ORDER} are supported"
                ),
            });
        }
        Ok(())
    }
}

/// Serialized as its name (`"ARMA(2,1)"`); read from a name or from `{"p": 2, "q": 1}`.
impl Serialize for CandidateSpec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for CandidateSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Repr {
            Name(String),
            Orders { p: usize, q: usize },
        }
        let spec = match Repr::deserialize(d)? {
            Repr::Name(s) => s.parse().map_err(serde::de::Error::custom)?,
            Repr::Orders { p, q } => CandidateSpec { p, q },
        };
        spec.validate().map_err(serde::de::Error::custom)?;
        Ok(spec)
    }
}

/// The paper's candidates (its Table 1): AR(1), AR(2), AR(3), ARMA(1,1), ARMA(2,1).
pub fn paper_candidates() -> Vec<CandidateSpec> {
    [(1, 0), (2, 0), (3, 0), (1, 1), (2, 1)]
        .into_iter()
        .map(|(p, q)| CandidateSpec { p, q })
        .collect()
}

/// Information criterion used to rank candidates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Criterion {
    /// Akaike: `-2 llf + 2k` (the paper's choice).
    Aic,
    /// Schwarz/Bayesian: `-2 llf + k ln N`.
    Bic,
}

impl fmt::Display for Criterion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Criterion::Aic => "AIC",
            Criterion::Bic => "BIC",
        })
    }
}

/// Estimator for the pure AR candidates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum ArMethod {
    /// Yule-Walker on the biased autocovariance (statsmodels `method="mle"`).
    YuleWalker,
    /// Burg's method (statsmodels `burg`).
    Burg,
}

impl ArMethod {
    fn name(&self) -> &'static str {
        match self {
            ArMethod::YuleWalker => "yule-walker",
            ArMethod::Burg => "burg",
        }
    }
}

/// Options of [`identify`]; the defaults are the paper's settings. Any field may be omitted
/// from JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default)]
pub struct SelectionOptions {
    /// Candidate orders, fitted and reported in this order.
    #[schema(
        value_type = Vec<String>,
        pattern = r"^(AR\([0-8]\)|MA\([0-4]\)|ARMA\([0-8],[0-4]\))$",
        example = json!(["AR(1)", "ARMA(2,1)"])
    )]
    pub candidates: Vec<CandidateSpec>,
    /// Criterion that ranks them (AIC in the paper).
    pub criterion: Criterion,
    /// Estimator of the pure AR candidates.
    pub ar_method: ArMethod,
    /// Hannan-Rissanen settings for the ARMA candidates.
    pub hannan_rissanen: HannanRissanenOptions,
    /// Lags h at which the Ljung-Box statistic of each candidate's residuals is reported.
    pub ljung_box_lags: Vec<usize>,
    /// `None`: pick the criterion's minimum. `Some(d)`: pick the candidate with the fewest
    /// parameters among those within `d` of the minimum (e.g. 2 for AIC, 10 for BIC).
    pub parsimony_threshold: Option<f64>,
    /// Welch segment length (samples) of the residual PSD summary.
    pub psd_segment_len: usize,
    /// Overlap of the residual PSD's Welch segments. `none` (default): disjoint Hann
    /// segments, N/L of them, 2 N/L degrees of freedom per bin (4882 on 1e7 samples with
    /// L = 4096). `half`: scipy's default, about 1.9 times the degrees of freedom for twice
    /// the FFTs, which are most of the scoring time of a candidate.
    pub psd_overlap: Overlap,
    /// Largest lag of the reported ACF/PACF (clamped to N - 1).
    pub acf_max_lag: usize,
}

impl Default for SelectionOptions {
    fn default() -> Self {
        Self {
            candidates: paper_candidates(),
            criterion: Criterion::Aic,
            ar_method: ArMethod::YuleWalker,
            hannan_rissanen: HannanRissanenOptions::default(),
            ljung_box_lags: vec![10, 20],
            parsimony_threshold: None,
            psd_segment_len: DEFAULT_SEGMENT_LEN,
            psd_overlap: Overlap::None,
            acf_max_lag: 50,
        }
    }
}

/// One fitted and scored candidate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct CandidateResult {
    /// Model name, e.g. `ARMA(2,1)`.
    pub name: String,
    /// AR order.
    pub p: usize,
    /// MA order.
    pub q: usize,
    /// Estimator: `yule-walker`, `burg` or `hannan-rissanen` (with its long-AR order and
    /// whether the bias correction ran).
    pub method: String,
    /// `phi_1..phi_p`.
    pub phi: Vec<f64>,
    /// `theta_1..theta_q`, "+" sign.
    pub theta: Vec<f64>,
    /// The estimator's innovation variance, nm^2.
    pub sigma2_nm2: f64,
    /// Exact Gaussian log-likelihood at these parameters (NaN if not computed).
    #[schema(nullable)]
    pub loglik: f64,
    /// Parameters counted by the criteria, `p + q + 1`.
    pub n_params: usize,
    /// `-2 llf + 2k`.
    #[schema(nullable)]
    pub aic: f64,
    /// `-2 llf + k ln N`.
    #[schema(nullable)]
    pub bic: f64,
    /// AR part stationary.
    pub stationary: bool,
    /// MA part invertible.
    pub invertible: bool,
    /// Ljung-Box tests of the one-step prediction errors at the requested lags.
    pub ljung_box: Vec<LjungBox>,
    /// Summary of the prediction errors' PSD (None if it could not be computed).
    pub residual_psd: Option<PsdSummary>,
    /// Why the candidate could not be fitted or scored; such a candidate is never selected.
    pub error: Option<String>,
}

/// The outcome of identification.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Identification {
    /// ACF and PACF of the demeaned series with the 95 % band.
    pub correlogram: Correlogram,
    /// Every candidate in the order requested.
    pub candidates: Vec<CandidateResult>,
    /// Name of the selected candidate.
    pub selected: String,
    /// Criterion used.
    pub criterion: Criterion,
    /// Why it was selected, in words.
    pub reason: String,
    /// The MA sign convention of all `theta` values.
    pub ma_sign_convention: String,
}

impl Identification {
    /// The selected candidate's result.
    pub fn selected_result(&self) -> Option<&CandidateResult> {
        self.candidates.iter().find(|c| c.name == self.selected)
    }

    /// The selected model.
    pub fn selected_model(&self) -> Option<ArmaModel> {
        self.selected_result().map(|c| ArmaModel {
            phi: c.phi.clone(),
            theta: c.theta.clone(),
            sigma2: c.sigma2_nm2,
        })
    }
}

/// Fits, scores and selects among `opts.candidates` for a demeaned series sampled at
/// `rate_hz`. `on_candidate(done, total)` runs on the calling thread after each candidate is
/// scored (`done` counts them, in the order they finish, usually the AR candidates first),
/// and also while that thread waits for one (with an unchanged `done`); an `Err` from it
/// aborts identification with that error (cancellation), stopping the running fits and
/// scores too. Results are reported in the requested order.
///
/// Errors: invalid options, or a series on which no autocovariance can be computed (too
/// short, constant, non-finite), or no candidate could be fitted. A single candidate that
/// fails is reported with its `error` instead.
pub fn identify(
    x_demeaned: &[f64],
    rate_hz: f64,
    opts: &SelectionOptions,
    on_candidate: &mut dyn FnMut(usize, usize) -> Result<(), AnalysisError>,
) -> Result<Identification, AnalysisError> {
    identify_interruptible(x_demeaned, rate_hz, opts, on_candidate, Interrupt::NEVER)
}

/// [`identify`], stopping with `Cancelled` when `interrupt` is raised, also inside the
/// autocovariance of the whole series (the one step that reports no candidate).
pub fn identify_interruptible(
    x_demeaned: &[f64],
    rate_hz: f64,
    opts: &SelectionOptions,
    on_candidate: &mut dyn FnMut(usize, usize) -> Result<(), AnalysisError>,
    interrupt: Interrupt,
) -> Result<Identification, AnalysisError> {
    let x = x_demeaned;
    let n = x.len();
    validate_options(rate_hz, opts)?;

    // Long-AR order per ARMA candidate (statsmodels' default depends on p and q).
    let long_order = |c: &CandidateSpec| {
        opts.hannan_rissanen
            .initial_ar_order
            .unwrap_or_else(|| default_initial_ar_order(n, c.p, c.q))
    };
    // The AR candidates' residual lag sums come from the series' own, to lag p + h.
    let residual_lags = ljung_box_max_lag(&opts.ljung_box_lags, n);
    let max_needed = opts
        .candidates
        .iter()
        .map(|c| match (c.p, c.q) {
            (_, q) if q > 0 => long_order(c),
            (0, _) => 0,
            (p, _) => p + residual_lags,
        })
        .max()
        .unwrap_or(0)
        .max(opts.acf_max_lag)
        .min(n.saturating_sub(1));
    let (mean, sums) = demeaned_lag_sums_checked(x, max_needed, interrupt)?;
    let acov = sums_to_autocovariance(&sums, n);
    let acf_lag = opts.acf_max_lag.min(max_needed);
    let correlogram = correlogram_from_autocovariance(&acov, n, acf_lag);

    // Work for the two cores: the Hannan-Rissanen step-2 pass of each long-AR group (which
    // then queues a step-3 job per ARMA candidate, which queues its score) and the scoring
    // of every candidate. Each job streams the series once and needs O(L) memory; the
    // caller's thread collects the results.
    let total = opts.candidates.len();
    let mut results: Vec<Option<CandidateResult>> = vec![None; total];
    let arma_jobs = arma_jobs(opts, &acov, n, &long_order);
    let mut jobs: Vec<Job> = (0..arma_jobs.len()).map(Job::Fit).collect();
    for (i, c) in opts.candidates.iter().enumerate() {
        if c.q > 0 {
            continue;
        }
        jobs.push(match fit_ar(x, mean, &sums, &acov, c.p, opts.ar_method) {
            Ok((model, method)) => Job::Score {
                index: i,
                model,
                method,
            },
            Err(e) => Job::Failed(i, e.to_string()),
        });
    }
    let work = Work {
        x,
        mean,
        sums: &sums,
        rate_hz,
        opts,
        arma_jobs: &arma_jobs,
    };
    // Called on each result and, while the calling thread waits, as often as the queue's
    // idle poll (the caller's cancellation check lives in it).
    let done = std::cell::Cell::new(0usize);
    let on_candidate = std::cell::RefCell::new(on_candidate);
    run_jobs(
        jobs,
        worker_count(n),
        |job, queue| work.run(job, queue),
        |msg: Msg| match msg {
            Msg::Scored(i, r) => {
                results[i] = Some(*r);
                done.set(done.get() + 1);
                (*on_candidate.borrow_mut())(done.get(), total)
            }
            Msg::Fatal(e) => Err(e),
        },
        || (*on_candidate.borrow_mut())(done.get(), total),
    )?;
    let results: Vec<CandidateResult> = results
        .into_iter()
        .zip(&opts.candidates)
        .map(|(r, c)| r.unwrap_or_else(|| failed(*c, "not fitted".to_string())))
        .collect();

    let (selected, reason) = select(&results, opts)?;
    Ok(Identification {
        correlogram,
        candidates: results,
        selected,
        criterion: opts.criterion,
        reason,
        ma_sign_convention: "+: x(k) = sum_i phi_i x(k-i) + a(k) + sum_j theta_j a(k-j)"
            .to_string(),
    })
}

/// One shared long AR and the ARMA candidates (index, p, q) that use it.
struct ArmaJob {
    long_phi: Result<Vec<f64>, AnalysisError>,
    members: Vec<(usize, usize, usize)>,
}

/// Groups the ARMA candidates by long-AR order and fits each long AR by Yule-Walker.
fn arma_jobs(
    opts: &SelectionOptions,
    acov: &[f64],
    n: usize,
    long_order: &dyn Fn(&CandidateSpec) -> usize,
) -> Vec<ArmaJob> {
    let mut orders: Vec<usize> = opts
        .candidates
        .iter()
        .filter(|c| c.q > 0)
        .map(long_order)
        .collect();
    orders.sort_unstable();
    orders.dedup();
    orders
        .into_iter()
        .map(|l| {
            let long_phi = if l == 0 || l >= acov.len() {
                Err(AnalysisError::TooFewSamples {
                    step: "Hannan-Rissanen long AR",
                    needed: l + 2,
                    got: n,
                })
            } else {
                yule_walker(acov, l).map(|f| f.phi)
            };
            let members = opts
                .candidates
                .iter()
                .enumerate()
                .filter(|(_, c)| c.q > 0 && long_order(c) == l)
                .map(|(i, c)| (i, c.p, c.q))
                .collect();
            ArmaJob { long_phi, members }
        })
        .collect()
}

/// A unit of work of [`identify`].
enum Job {
    /// The shared Hannan-Rissanen step-2 pass of `arma_jobs[i]`; queues a finish job per
    /// candidate.
    Fit(usize),
    /// Step 3 (the bias correction) of one ARMA candidate; queues its score job.
    Finish { index: usize, fit: Box<Step2Fit> },
    /// Likelihood, criteria, Ljung-Box and PSD of one fitted candidate.
    Score {
        index: usize,
        model: ArmaModel,
        method: String,
    },
    /// A candidate that could not be fitted, with the reason.
    Failed(usize, String),
}

/// What a job reports to the collecting thread.
enum Msg {
    Scored(usize, Box<CandidateResult>),
    /// An error of a shared pass (cancellation): identification fails with it.
    Fatal(AnalysisError),
}

/// The inputs every job of one identification shares.
struct Work<'a> {
    x: &'a [f64],
    /// The series' mean and its lag sums about it, `S_0..S_max_needed`.
    mean: f64,
    sums: &'a [f64],
    rate_hz: f64,
    opts: &'a SelectionOptions,
    arma_jobs: &'a [ArmaJob],
}

impl Work<'_> {
    /// Runs one job; the jobs it leads to go to the back of `queue`: a thread that is free
    /// takes the remaining AR scores first, so the two threads finish the ARMA candidates
    /// side by side.
    fn run(&self, job: Job, queue: &Queue<Job>) -> Vec<Msg> {
        match job {
            Job::Failed(i, reason) => {
                vec![Msg::Scored(
                    i,
                    Box::new(failed(self.opts.candidates[i], reason)),
                )]
            }
            Job::Score {
                index,
                model,
                method,
            } => {
                let c = self.opts.candidates[index];
                match score(
                    self.x,
                    (self.mean, self.sums),
                    self.rate_hz,
                    self.opts,
                    c,
                    model,
                    method,
                    queue.cancel_flag(),
                ) {
                    Ok(r) => vec![Msg::Scored(index, Box::new(r))],
                    Err(e) => vec![Msg::Fatal(e)],
                }
            }
            Job::Fit(j) => {
                let cancel = queue.cancel_flag();
                let (new_jobs, msgs) = match fit_step2(self.x, &self.arma_jobs[j], cancel) {
                    Ok(fits) => (
                        fits.into_iter()
                            .map(|(index, fit)| match fit {
                                Ok(fit) => Job::Finish {
                                    index,
                                    fit: Box::new(fit),
                                },
                                Err(reason) => Job::Failed(index, reason),
                            })
                            .collect(),
                        Vec::new(),
                    ),
                    Err(e) => (Vec::new(), vec![Msg::Fatal(e)]),
                };
                queue.push(new_jobs);
                msgs
            }
            Job::Finish { index, fit } => {
                let job = match finish_fit(self.x, &fit, self.opts.hannan_rissanen.unbiased) {
                    Ok((model, method)) => Job::Score {
                        index,
                        model,
                        method,
                    },
                    Err(reason) => Job::Failed(index, reason),
                };
                queue.push([job]);
                Vec::new()
            }
        }
    }
}

/// The shared Hannan-Rissanen step-2 pass of one long-AR group, on one thread. Returns
/// (candidate index, step-2 fit or reason); the outer error is cancellation.
#[allow(clippy::type_complexity)]
fn fit_step2(
    x: &[f64],
    job: &ArmaJob,
    cancel: &AtomicBool,
) -> Result<Vec<(usize, Result<Step2Fit, String>)>, AnalysisError> {
    let long_phi = match &job.long_phi {
        Ok(phi) => phi,
        Err(e) => {
            return Ok(job
                .members
                .iter()
                .map(|&(i, _, _)| (i, Err(e.to_string())))
                .collect());
        }
    };
    let specs: Vec<(usize, usize)> = job.members.iter().map(|&(_, p, q)| (p, q)).collect();
    let fits = streamed_step2_fits(x, &specs, long_phi, 1, Some(cancel))?;
    Ok(job
        .members
        .iter()
        .zip(fits)
        .map(|(&(i, _, _), fit)| (i, fit.map_err(|e| e.to_string())))
        .collect())
}

/// Step 3 of one ARMA candidate: the model and how it was estimated, or why not.
fn finish_fit(x: &[f64], fit: &Step2Fit, unbiased: bool) -> Result<(ArmaModel, String), String> {
    let f = fit.finish(x, unbiased).map_err(|e| e.to_string())?;
    let how = if f.bias_corrected {
        "bias-corrected"
    } else {
        "no bias correction"
    };
    Ok((
        f.model,
        format!("hannan-rissanen (long AR {}, {how})", f.initial_ar_order),
    ))
}

fn validate_options(rate_hz: f64, opts: &SelectionOptions) -> Result<(), AnalysisError> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(AnalysisError::InvalidOption {
            name: "rate_hz",
            reason: format!("the sample rate must be positive and finite, got {rate_hz}"),
        });
    }
    if opts.candidates.is_empty() {
        return Err(AnalysisError::InvalidOption {
            name: "candidates",
            reason: "at least one candidate model is needed".to_string(),
        });
    }
    for c in &opts.candidates {
        c.validate()?;
    }
    if let Some(d) = opts.parsimony_threshold
        && !(d.is_finite() && d >= 0.0)
    {
        return Err(AnalysisError::InvalidOption {
            name: "parsimony_threshold",
            reason: format!("must be a non-negative number, got {d}"),
        });
    }
    Ok(())
}

fn fit_ar(
    x: &[f64],
    mean: f64,
    sums: &[f64],
    acov: &[f64],
    p: usize,
    method: ArMethod,
) -> Result<(ArmaModel, String), AnalysisError> {
    if p >= acov.len() {
        return Err(AnalysisError::TooFewSamples {
            step: "AR fit",
            needed: p + 1,
            got: x.len(),
        });
    }
    let fit = match method {
        ArMethod::YuleWalker => yule_walker(acov, p)?,
        // Burg with p = 0 is the variance, as Yule-Walker's.
        ArMethod::Burg if p == 0 => yule_walker(acov, 0)?,
        ArMethod::Burg => burg_from_sums(x, mean, sums, p)?,
    };
    Ok((
        ArmaModel {
            phi: fit.phi,
            theta: Vec::new(),
            sigma2: fit.sigma2,
        },
        method.name().to_string(),
    ))
}

fn failed(c: CandidateSpec, reason: String) -> CandidateResult {
    CandidateResult {
        name: c.to_string(),
        p: c.p,
        q: c.q,
        method: String::new(),
        phi: Vec::new(),
        theta: Vec::new(),
        sigma2_nm2: f64::NAN,
        loglik: f64::NAN,
        n_params: c.n_params(),
        aic: f64::NAN,
        bic: f64::NAN,
        stationary: false,
        invertible: false,
        ljung_box: Vec::new(),
        residual_psd: None,
        error: Some(reason),
    }
}

/// Likelihood, criteria, Ljung-Box and residual PSD of one fitted candidate, in one pass:
/// each block of one-step prediction errors from the Kalman filter feeds the Ljung-Box lag
/// sums and the Welch segments while it is in cache, so no residual series is stored. A pure
/// AR candidate's Ljung-Box lag sums come instead from the series' lag sums `data`
/// (mean, `S_0..`) and its first p prediction errors ([`ArResidualSums`]) when that is
/// accurate. The outer error is cancellation.
#[allow(clippy::too_many_arguments)]
fn score(
    x: &[f64],
    data: (f64, &[f64]),
    rate_hz: f64,
    opts: &SelectionOptions,
    c: CandidateSpec,
    model: ArmaModel,
    method: String,
    cancel: &AtomicBool,
) -> Result<CandidateResult, AnalysisError> {
    let n = x.len();
    let stationary = is_stationary(&model.phi);
    let invertible = is_invertible(&model.theta);
    let mut out = CandidateResult {
        name: c.to_string(),
        p: c.p,
        q: c.q,
        method,
        phi: model.phi.clone(),
        theta: model.theta.clone(),
        sigma2_nm2: model.sigma2,
        loglik: f64::NAN,
        n_params: c.n_params(),
        aic: f64::NAN,
        bic: f64::NAN,
        stationary,
        invertible,
        ljung_box: Vec::new(),
        residual_psd: None,
        error: None,
    };
    if !stationary {
        out.error = Some("the AR part is not stationary; the exact likelihood is undefined".into());
        return Ok(out);
    }
    let max_lag = ljung_box_max_lag(&opts.ljung_box_lags, n);
    let from_data = if model.theta.is_empty() {
        ArResidualSums::new(x, data.0, data.1, &model.phi, max_lag)
    } else {
        None
    };
    let mut lag_sums = from_data.is_none().then(|| LagSumStream::new(max_lag));
    // The filter's first p prediction errors, which the lag sums from the data need.
    let head_len = model.phi.len();
    let mut head = Vec::with_capacity(head_len);
    let l = opts.psd_segment_len;
    // As `welch` requires: a usable segment length and at least one segment.
    let mut psd = (l >= MIN_SEGMENT_LEN && n >= l).then(|| WelchStream::new(l, opts.psd_overlap));
    let mut on_block = |v: &[f64]| -> Result<(), AnalysisError> {
        if cancel.load(Ordering::Relaxed) {
            return Err(AnalysisError::Cancelled);
        }
        match &mut lag_sums {
            Some(sums) => sums.push(v),
            None if head.len() < head_len => {
                let take = (head_len - head.len()).min(v.len());
                head.extend_from_slice(&v[..take]);
            }
            None => {}
        }
        if let Some(w) = &mut psd
            && w.push(v).is_err()
        {
            psd = None;
        }
        Ok(())
    };
    let llf = match gaussian_loglik_streamed(x, &model, &mut on_block) {
        Ok(v) if v.is_finite() => v,
        Ok(v) => {
            out.error = Some(format!("the log-likelihood is not finite ({v})"));
            return Ok(out);
        }
        Err(AnalysisError::Cancelled) => return Err(AnalysisError::Cancelled),
        Err(e) => {
            out.error = Some(e.to_string());
            return Ok(out);
        }
    };
    let k = c.n_params() as f64;
    out.loglik = llf;
    out.aic = -2.0 * llf + 2.0 * k;
    out.bic = -2.0 * llf + k * (n as f64).ln();
    let sums = match (lag_sums, from_data) {
        (Some(stream), _) => stream.finish().ok().map(|(_, s)| s),
        (None, Some(ar)) => ar.finish(&head),
        (None, None) => None,
    };
    out.ljung_box = ljung_box_from_sums(sums.as_deref(), n, &opts.ljung_box_lags, c.p + c.q);
    out.residual_psd = psd
        .filter(|w| w.segments() > 0)
        .and_then(|w| w.finish(rate_hz).ok())
        .and_then(|p| summarize_residual_psd(p).ok());
    if !invertible {
        out.error = Some(
            "the MA part is not invertible; an equivalent invertible model exists".to_string(),
        );
    }
    Ok(out)
}

fn criterion_value(r: &CandidateResult, criterion: Criterion) -> f64 {
    match criterion {
        Criterion::Aic => r.aic,
        Criterion::Bic => r.bic,
    }
}

/// Picks the selected candidate and explains why.
fn select(
    results: &[CandidateResult],
    opts: &SelectionOptions,
) -> Result<(String, String), AnalysisError> {
    let crit = opts.criterion;
    let eligible: Vec<&CandidateResult> = results
        .iter()
        .filter(|r| r.error.is_none() && criterion_value(r, crit).is_finite())
        .collect();
    let best = eligible
        .iter()
        .copied()
        .min_by(|a, b| criterion_value(a, crit).total_cmp(&criterion_value(b, crit)))
        .ok_or_else(|| AnalysisError::UnusableModel {
            model: "every candidate".to_string(),
            reason: results
                .iter()
                .map(|r| format!("{}: {}", r.name, r.error.as_deref().unwrap_or("not scored")))
                .collect::<Vec<_>>()
                .join("; "),
        })?;
    let best_value = criterion_value(best, crit);
    let mut chosen = best;
    let mut reason = format!(
        "{} minimum: {} ({crit} = {best_value:.3}",
        best.name, best.name
    );
    if let Some(second) = eligible
        .iter()
        .filter(|r| r.name != best.name)
        .map(|r| (r, criterion_value(r, crit) - best_value))
        .min_by(|a, b| a.1.total_cmp(&b.1))
    {
        reason = format!(
            "{crit} minimum: {} ({crit} = {best_value:.3}; next {} at +{:.3}",
            best.name, second.0.name, second.1
        );
    }
    reason.push(')');
    if let Some(d) = opts.parsimony_threshold {
        let simplest = eligible
            .iter()
            .copied()
            .filter(|r| criterion_value(r, crit) <= best_value + d)
            .min_by(|a, b| {
                a.n_params
                    .cmp(&b.n_params)
                    .then(criterion_value(a, crit).total_cmp(&criterion_value(b, crit)))
            })
            .unwrap_or(best);
        if simplest.name != best.name {
            reason = format!(
                "{} is the lowest-order candidate within {d} of the {crit} minimum {} \
                 ({crit} +{:.3}); {reason}",
                simplest.name,
                best.name,
                criterion_value(simplest, crit) - best_value
            );
            chosen = simplest;
        } else {
            reason.push_str(&format!(
                "; no lower-order candidate within the parsimony threshold {d}"
            ));
        }
    }
    if let Some(lb) = chosen.ljung_box.iter().rev().find(|l| l.p_value.is_some()) {
        let p = lb.p_value.unwrap_or(f64::NAN);
        let verdict = if p >= 0.05 {
            "no evidence against white residuals"
        } else {
            "residuals not white at the 5 % level"
        };
        reason.push_str(&format!(
            "; Ljung-Box Q({}) = {:.2}, p = {:.3}: {verdict}",
            lb.lag, lb.q, p
        ));
    }
    Ok((chosen.name.clone(), reason))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candidate_names_parse_and_print() {
        let cases = [
            ("AR1", (1, 0)),
            ("ar(3)", (3, 0)),
            ("ARMA11", (1, 1)),
            ("arma(2, 1)", (2, 1)),
            ("MA(2)", (0, 2)),
        ];
        for (s, (p, q)) in cases {
            let c: CandidateSpec = s.parse().unwrap();
            assert_eq!((c.p, c.q), (p, q), "{s}");
        }
        assert_eq!(CandidateSpec { p: 2, q: 1 }.to_string(), "ARMA(2,1)");
        assert_eq!(CandidateSpec { p: 3, q: 0 }.to_string(), "AR(3)");
        for bad in [
            "",
            "AR",
            "ARMA1",
            "ARMA(1)",
            "ARX1",
            "AR(9)",
            "ARMA(1,5)",
            "AR(-1)",
        ] {
            assert!(bad.parse::<CandidateSpec>().is_err(), "{bad}");
        }
    }

    #[test]
    fn options_deserialize_from_partial_json() {
        let o: SelectionOptions =
            serde_json::from_str(r#"{"criterion":"bic","candidates":["AR(1)",{"p":2,"q":1}]}"#)
                .unwrap();
        assert_eq!(o.criterion, Criterion::Bic);
        assert_eq!(
            o.candidates,
            vec![CandidateSpec { p: 1, q: 0 }, CandidateSpec { p: 2, q: 1 }]
        );
        assert_eq!(o.ljung_box_lags, vec![10, 20]);
        let o: SelectionOptions = serde_json::from_str(r#"{"ar_method":"yule-walker"}"#).unwrap();
        assert_eq!(o.ar_method, ArMethod::YuleWalker);
        assert_eq!(o.candidates, paper_candidates());
        assert!(serde_json::from_str::<SelectionOptions>(r#"{"candidates":["AR(12)"]}"#).is_err());
        let json = serde_json::to_string(&SelectionOptions::default()).unwrap();
        assert!(json.contains(r#""ARMA(2,1)""#));
    }
}
