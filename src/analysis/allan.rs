//! Overlapping Allan deviation with Stable32-compatible term counts and confidence intervals.
//!
//! References: D. W. Allan, "Statistics of atomic frequency standards", Proc. IEEE 54:221
//! (1966); IEEE Std 1139-2008; W. J. Riley, "Handbook of Frequency Stability Analysis",
//! NIST SP 1065 (2008), sec. 5.2.4 (overlapping ADEV, eq. 11), 5.3 (confidence intervals),
//! 5.6 (noise identification); C. A. Greenhall and W. J. Riley, Proc. 35th PTTI (2003) (EDF);
//! W. J. Riley and C. A. Greenhall, Proc. 18th EFTF (2004) (lag-1 noise identification).
//! The paper this project implements (Wang et al. 2014) judges drift by the overlapping
//! Allan deviation of the position trace (Czerwinski et al., Opt. Express 17:13255, 2009).
//!
//! # Conventions
//! - [`DataKind::Frequency`]: `x` is read as "frequency" data `y_k`, which is how a tweezer
//!   position trace is analysed: `sigma^2(tau) = 1/2 <(ybar_{i+m} - ybar_i)^2>` over all
//!   overlapping pairs of adjacent `m`-sample averages. The deviation is in the unit of `x`
//!   (nm for positions). Internally the phase is the running sum of `x` divided by the rate,
//!   `N + 1` phase points for `N` samples.
//! - [`DataKind::Phase`]: `x` is phase (time error, in seconds for clock data) and the
//!   deviation is the dimensionless fractional frequency `sqrt(<(x_{i+2m} - 2x_{i+m} +
//!   x_i)^2> / (2 tau^2))`, i.e. in the unit of `x` per second.
//! - `tau_s = m / rate_hz`. Term count (Stable32's `#` column) `Np - 2m`, `Np` the number of
//!   phase points.
//! - Averaging factors ([`TauSpec`]) stop at Stable32's limit for the overlapping ADEV,
//!   `m_max = floor(Ny / 4)` where `Ny = Np - 1` is the number of frequency values (`N` for
//!   frequency data, `N - 1` for phase data): `Octave` gives `m = 1, 2, 4, 8, ... <= m_max`,
//!   `Decade` gives `m = 1, 2, 4, 10, 20, 40, 100, ... <= m_max` (the 1-2-4 pattern of
//!   Stable32 and allantools), `All` gives every `m = 1..=m_max`, `Explicit` the given `m`
//!   (sorted, duplicates removed), each of which must leave at least one term (`2m < Np`).
//!   Stable32's "all tau" tables list a thinned subset of `1..=m_max`; compare with them by
//!   passing their `AF` column as `Explicit`.
//!   `All` costs O(N m_max) and is meant for short records.
//! - Confidence interval: `alpha` (the exponent of `S_y(f) ~ f^alpha`, clamped to the
//!   Allan variance's range -2..=2) from, in order of precedence,
//!   [`AllanOptions::alpha_per_m`], [`AllanOptions::alpha`], or Stable32's noise
//!   identification at each `m`: the lag-1 autocorrelation method with at least 30 points,
//!   else the B1 ratio, with R(n) to separate white from flicker PM (plus one guard Stable32
//!   lacks, see `allan/noise_id.rs`); at the last tau, where Stable32 does not identify the
//!   noise, the previous tau's alpha (white FM, 0, if there is none). The EDF follows
//!   Greenhall's algorithm (`d = 2`, `F = m`, `S = m`, `N = Np`), the bounds are
//!   `deviation * sqrt(edf / chi2(q, edf))` with `q = (1 + c)/2` for the lower and
//!   `(1 - c)/2` for the upper bound.
//!
//! # Accuracy and cost
//! The phase is exact integer arithmetic on the samples rounded to 2^-F of their scaled range
//! (`allan/phase.rs`; for frequency data F = 40 at 1e7 samples, a rounding of at most 9e-13
//! of the range; for phase data F = 52, the f64 samples' own resolution): on 1e7 samples
//! with a 1e6 offset and a slow drift the deviations match an exact computation on the
//! unrounded samples to 6e-14 relative, where a plain f64 prefix sum is off by ~5e-9
//! (`tests/engine/allan_precision.rs`). The Allan sums (`allan/sums.rs`) are O(N) per tau; the
//! noise identification of all taus is one or two streaming passes over the samples
//! (`allan/noise_id.rs`, O(N/m) per tau beyond the first level); the EDF is O(1) per tau.
//! Memory: 8 bytes per phase point plus O(taus); [`overlapping_adev_reusing`] lets a second
//! curve build its phase in the first one's memory.
//!
//! Every result is bitwise the same on every CPU and with `DRIFTLAB_PORTABLE=1`
//! (`allan/kernels.rs`), and the same whether a curve runs on one thread or two: the work is
//! cut into the same pieces, each summed in a fixed order.

mod ci;
mod deviation;
mod edf;
mod family;
mod hdev;
mod kernels;
mod lag1_sums;
mod levels;
mod mdev;
mod noise_id;
mod phase;
mod sums;
mod tdev;
mod totdev;

use serde::{Deserialize, Serialize};

use crate::analysis::AnalysisError;
use crate::analysis::interrupt::{Interrupt, POLL_STRIDE};

pub use ci::chi2_interval;
pub use deviation::{Deviation, deviation_factors};
pub use edf::greenhall_edf;
pub use family::{DeviationCurve, allan_family, allan_family_interruptible, allan_family_pair};
pub use totdev::totdev_edf;

use phase::{PhaseStore, Prepared};

/// Below this many samples a second thread for the noise identification costs more than it
/// saves.
const PARALLEL_MIN_SAMPLES: usize = 1 << 18;

/// How the samples are to be read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum DataKind {
    /// Frequency-like data (a position trace): deviation of adjacent `m`-averages.
    #[default]
    Frequency,
    /// Phase (time-error) data: second differences at lag `m`, divided by `tau`.
    Phase,
}

/// Which averaging factors `m` to evaluate (see the module doc for the exact lists).
///
/// Serialised as `"octave"`, `"decade"`, `"all"` or a list of factors `[1, 2, 5]`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(from = "TauSpecRepr", into = "TauSpecRepr")]
pub enum TauSpec {
    /// `m = 1, 2, 4, 8, ... <= floor(Ny/4)`.
    #[default]
    Octave,
    /// `m = 1, 2, 4, 10, 20, 40, ... <= floor(Ny/4)`.
    Decade,
    /// Every `m = 1..=floor(Ny/4)`.
    All,
    /// The given factors; each must leave at least one term.
    Explicit(Vec<usize>),
}

#[derive(Serialize, Deserialize, utoipa::ToSchema)]
#[serde(untagged)]
#[schema(as = TauSpec)]
enum TauSpecRepr {
    Named(NamedTaus),
    Explicit(Vec<usize>),
}

#[derive(Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
enum NamedTaus {
    Octave,
    Decade,
    All,
}

impl DataKind {
    /// Phase points of `n` samples read as this kind: `n + 1` for frequency data (the
    /// running sum starts at 0), `n` for phase data.
    pub(crate) fn phase_points(self, n: usize) -> usize {
        match self {
            Self::Frequency => n + 1,
            Self::Phase => n,
        }
    }
}

impl From<TauSpecRepr> for TauSpec {
    fn from(r: TauSpecRepr) -> Self {
        match r {
            TauSpecRepr::Named(NamedTaus::Octave) => Self::Octave,
            TauSpecRepr::Named(NamedTaus::Decade) => Self::Decade,
            TauSpecRepr::Named(NamedTaus::All) => Self::All,
            TauSpecRepr::Explicit(v) => Self::Explicit(v),
        }
    }
}

impl From<TauSpec> for TauSpecRepr {
    fn from(t: TauSpec) -> Self {
        match t {
            TauSpec::Octave => Self::Named(NamedTaus::Octave),
            TauSpec::Decade => Self::Named(NamedTaus::Decade),
            TauSpec::All => Self::Named(NamedTaus::All),
            TauSpec::Explicit(v) => Self::Explicit(v),
        }
    }
}

/// Options of [`overlapping_adev`]. Every field has a default, also when deserialised.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default)]
pub struct AllanOptions {
    /// Averaging factors.
    #[schema(value_type = TauSpecRepr)]
    pub taus: TauSpec,
    /// Two-sided confidence level of the bounds, in (0, 1); default 0.683 (Stable32's).
    pub confidence: f64,
    /// Noise exponent used for every tau's interval; `None` identifies it per tau.
    pub alpha: Option<i32>,
    /// Noise exponent for particular averaging factors `(m, alpha)`, taking precedence over
    /// `alpha` (e.g. to reproduce a published table's intervals).
    pub alpha_per_m: Option<Vec<(usize, i32)>>,
    /// The deviations of the Allan family a report carries, before and after compensation:
    /// 1 to 5 distinct of `adev`, `mdev`, `hdev`, `tdev`, `totdev` (default `["adev"]`; left
    /// out of the serialised options then). The single-curve functions ignore it.
    #[serde(skip_serializing_if = "Deviation::is_default_list")]
    pub deviations: Vec<Deviation>,
}

impl Default for AllanOptions {
    fn default() -> Self {
        Self {
            taus: TauSpec::Octave,
            confidence: 0.683,
            alpha: None,
            alpha_per_m: None,
            deviations: vec![Deviation::Adev],
        }
    }
}

/// One averaging time of an Allan deviation curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct AllanPoint {
    /// Averaging factor (samples per average).
    pub m: usize,
    /// Averaging time `m / rate_hz`, seconds.
    pub tau_s: f64,
    /// Overlapping Allan deviation, in the unit of the samples (per second for phase data).
    pub deviation: f64,
    /// Number of terms in the sum (Stable32's `#`).
    pub terms: usize,
    /// Noise exponent used for the interval (`S_y ~ f^alpha`).
    pub alpha: i32,
    /// Equivalent degrees of freedom (Greenhall).
    pub edf: f64,
    /// Lower confidence bound, same unit as `deviation`.
    pub lower: f64,
    /// Upper confidence bound, same unit as `deviation`.
    pub upper: f64,
}

/// An overlapping Allan deviation curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct AllanCurve {
    /// How the samples were read.
    pub kind: DataKind,
    /// Confidence level of the bounds.
    pub confidence: f64,
    /// Points in increasing `m`.
    pub points: Vec<AllanPoint>,
}

impl AllanCurve {
    /// The point with the smallest deviation (the first of equal minima), if any.
    pub fn minimum(&self) -> Option<&AllanPoint> {
        self.points.iter().reduce(|best, p| {
            if p.deviation < best.deviation {
                p
            } else {
                best
            }
        })
    }

    /// The deviation at averaging time `tau_s`: the point's value when a point has that tau
    /// (to 1e-9 relative), otherwise interpolated linearly in `log tau` - `log deviation`
    /// between the two neighbouring points (linearly in tau - deviation if one of them is 0).
    /// `None` outside the curve's tau range or for a non-positive `tau_s`.
    pub fn at_tau(&self, tau_s: f64) -> Option<f64> {
        if !(tau_s.is_finite() && tau_s > 0.0) {
            return None;
        }
        let close = |t: f64| (t - tau_s).abs() <= 1e-9 * tau_s;
        if let Some(p) = self.points.iter().find(|p| close(p.tau_s)) {
            return Some(p.deviation);
        }
        let upper = self.points.iter().position(|p| p.tau_s > tau_s)?;
        if upper == 0 {
            return None;
        }
        let (a, b) = (&self.points[upper - 1], &self.points[upper]);
        if a.deviation > 0.0 && b.deviation > 0.0 {
            let w = (tau_s / a.tau_s).ln() / (b.tau_s / a.tau_s).ln();
            Some((a.deviation.ln() + w * (b.deviation / a.deviation).ln()).exp())
        } else {
            let w = (tau_s - a.tau_s) / (b.tau_s - a.tau_s);
            Some(a.deviation + w * (b.deviation - a.deviation))
        }
    }
}

/// Overlapping Allan deviation of `x` sampled at `rate_hz`, read as `kind`, at the averaging
/// factors of `opts.taus`, with confidence bounds (see the module doc for every convention).
///
/// Errors: a non-positive or non-finite rate, a confidence outside (0, 1), a non-finite
/// sample, a record too short for any averaging factor, an explicit factor of 0 or one that
/// leaves no term, an alpha outside -2..=2.
pub fn overlapping_adev(
    x: &[f64],
    rate_hz: f64,
    kind: DataKind,
    opts: &AllanOptions,
) -> Result<AllanCurve, AnalysisError> {
    validate(x, rate_hz, opts)?;
    curve(
        x,
        rate_hz,
        kind,
        opts,
        true,
        &mut AllanBuffers::default(),
        Interrupt::NEVER,
    )
}

/// Memory one Allan curve leaves for the next: the phase store's buffer (8 bytes per phase
/// point), which a later curve of at most as many points builds its phase in instead of a
/// fresh allocation.
#[derive(Debug, Default)]
pub struct AllanBuffers {
    store: Option<PhaseStore>,
}

/// [`overlapping_adev`], building the phase in `buffers` when they are large enough and
/// leaving its own there for the next curve, and stopping with `Cancelled` when `interrupt`
/// is raised. The curve is the same either way.
pub fn overlapping_adev_reusing(
    x: &[f64],
    rate_hz: f64,
    kind: DataKind,
    opts: &AllanOptions,
    buffers: &mut AllanBuffers,
    interrupt: Interrupt,
) -> Result<AllanCurve, AnalysisError> {
    validate(x, rate_hz, opts)?;
    curve(x, rate_hz, kind, opts, true, buffers, interrupt)
}

/// The overlapping Allan deviations of two traces of the same rate (e.g. before and after
/// compensation), computed on two threads. Each curve equals what [`overlapping_adev`]
/// returns for that trace.
pub fn overlapping_adev_pair(
    a: &[f64],
    b: &[f64],
    rate_hz: f64,
    kind: DataKind,
    opts: &AllanOptions,
) -> Result<(AllanCurve, AllanCurve), AnalysisError> {
    validate(a, rate_hz, opts)?;
    validate(b, rate_hz, opts)?;
    let one = |x: &[f64]| {
        curve(
            x,
            rate_hz,
            kind,
            opts,
            false,
            &mut AllanBuffers::default(),
            Interrupt::NEVER,
        )
    };
    let (ca, cb) = std::thread::scope(|scope| {
        let handle = scope.spawn(|| one(b));
        let ca = one(a);
        // The worker runs only this module's code; a panic there is a bug, so re-raise it.
        let cb = handle
            .join()
            .unwrap_or_else(|p| std::panic::resume_unwind(p));
        (ca, cb)
    });
    Ok((ca?, cb?))
}

fn validate(x: &[f64], rate_hz: f64, opts: &AllanOptions) -> Result<(), AnalysisError> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(AnalysisError::InvalidOption {
            name: "rate_hz",
            reason: format!("sample rate must be positive and finite, got {rate_hz}"),
        });
    }
    if !(opts.confidence > 0.0 && opts.confidence < 1.0) {
        return Err(AnalysisError::InvalidOption {
            name: "confidence",
            reason: format!("must lie strictly between 0 and 1, got {}", opts.confidence),
        });
    }
    let alphas = opts
        .alpha
        .iter()
        .chain(opts.alpha_per_m.iter().flatten().map(|(_, a)| a));
    for &a in alphas {
        if !(-2..=2).contains(&a) {
            return Err(AnalysisError::InvalidOption {
                name: "alpha",
                reason: format!(
                    "noise exponent {a} is outside -2..=2, the range the Allan variance admits"
                ),
            });
        }
    }
    if x.len() < 2 {
        return Err(AnalysisError::TooFewSamples {
            step: "overlapping Allan deviation",
            needed: 2,
            got: x.len(),
        });
    }
    Ok(())
}

/// The averaging factors of `spec` for `n_phase` phase points (see the module doc).
pub fn averaging_factors(spec: &TauSpec, n_phase: usize) -> Result<Vec<usize>, AnalysisError> {
    if let TauSpec::Explicit(list) = spec {
        let largest = n_phase.saturating_sub(1) / 2;
        if let Some(&bad) = list.iter().find(|&&m| m == 0 || m > largest) {
            return Err(AnalysisError::InvalidOption {
                name: "taus",
                reason: format!(
                    "averaging factor {bad} leaves no term: need 1 <= m <= {largest} for \
                     {n_phase} phase points"
                ),
            });
        }
    }
    averaging_factors_up_to(spec, n_phase, n_phase.saturating_sub(1) / 4)
}

/// The factors of `spec`: the named lists up to `m_max`, an explicit list sorted and without
/// duplicates (its range is the caller's to check). An empty list is an error.
pub(crate) fn averaging_factors_up_to(
    spec: &TauSpec,
    n_phase: usize,
    m_max: usize,
) -> Result<Vec<usize>, AnalysisError> {
    let ms: Vec<usize> = match spec {
        TauSpec::Octave => std::iter::successors(Some(1usize), |&m| m.checked_mul(2))
            .take_while(|&m| m <= m_max)
            .collect(),
        TauSpec::Decade => std::iter::successors(Some(1usize), |&d| d.checked_mul(10))
            .flat_map(|d| [d, 2 * d, 4 * d])
            .take_while(|&m| m <= m_max)
            .collect(),
        TauSpec::All => (1..=m_max).collect(),
        TauSpec::Explicit(list) => {
            let mut v = list.clone();
            v.sort_unstable();
            v.dedup();
            v
        }
    };
    if ms.is_empty() {
        return Err(AnalysisError::TooFewSamples {
            step: "named tau lists (Stable32 stops at m = Ny/4; counted in phase points)",
            needed: 5,
            got: n_phase,
        });
    }
    Ok(ms)
}

/// One curve; on two threads when `parallel` (the lag-1 noise identification runs while
/// the phase store is built, then the Allan sums are split). The phase store is built in
/// `buffers` and left there. The result depends on neither. `interrupt` is polled every
/// [`POLL_STRIDE`] phase points of the one-thread build and between the steps of the other.
fn curve(
    x: &[f64],
    rate_hz: f64,
    kind: DataKind,
    opts: &AllanOptions,
    parallel: bool,
    buffers: &mut AllanBuffers,
    interrupt: Interrupt,
) -> Result<AllanCurve, AnalysisError> {
    interrupt.check()?;
    let prep = Prepared::new(x, kind)?;
    let np = kind.phase_points(x.len());
    let ms = averaging_factors(&opts.taus, np)?;
    let wanted = identification_wanted(opts, kind, np, &ms);
    let parts = CurveParts::build(x, kind, &prep, &ms, &wanted, parallel, buffers, interrupt)?;
    let curve = adev_curve(
        &parts.store,
        &parts.sums,
        &parts.identified,
        rate_hz,
        kind,
        opts,
    )?;
    buffers.store = Some(parts.store);
    Ok(curve)
}

/// Where the ADEV curve at the factors `ms` identifies the noise: every factor without a
/// chosen exponent, except the last when only a handful of averages remain there (Stable32
/// keeps the previous tau's alpha then).
fn identification_wanted(
    opts: &AllanOptions,
    kind: DataKind,
    np: usize,
    ms: &[usize],
) -> Vec<bool> {
    let n_taus = ms.len();
    (0..n_taus)
        .map(|i| {
            let keep_previous = i > 0
                && i + 1 == n_taus
                && noise_id::acf_points(np, kind, ms[i]) < noise_id::MIN_POINTS_ACF;
            chosen_alpha(opts, ms[i]).is_none() && !keep_previous
        })
        .collect()
}

/// What a curve is made of: the phase store, the overlapping Allan sums at its factors and
/// the noise exponents identified where wanted (`None` elsewhere).
struct CurveParts {
    store: PhaseStore,
    sums: Vec<sums::TauSum>,
    identified: Vec<Option<i32>>,
}

impl CurveParts {
    /// The parts at the factors `ms`, identifying where `wanted`; on two threads when
    /// `parallel`, the store built in `buffers`' memory when it is large enough. The result
    /// depends on neither.
    #[allow(clippy::too_many_arguments)]
    fn build(
        x: &[f64],
        kind: DataKind,
        prep: &Prepared,
        ms: &[usize],
        wanted: &[bool],
        parallel: bool,
        buffers: &mut AllanBuffers,
        interrupt: Interrupt,
    ) -> Result<Self, AnalysisError> {
        let np = kind.phase_points(x.len());
        let lag1 = || noise_id::identify_lag1(x, prep, kind, ms, wanted, interrupt);
        let spare = buffers.store.take();
        let (store, sums, mut identified) = if !parallel {
            // One thread: the near Allan sums run inside the build, on the newest points
            // while they are in cache, instead of a second pass over the store.
            let mut fused = sums::FusedSums::new(ms, np);
            let mut lag = noise_id::Lag1Stream::new(x.len(), prep, kind, ms, wanted);
            // Phase point `k` of frequency data needs the samples `..k - 1`.
            let lead = usize::from(kind == DataKind::Frequency);
            // The build cannot be left early, so once interrupted the visits do nothing and
            // the (cheap) rest of the build runs out.
            let (mut stopped, mut since_poll) = (false, 0);
            let store = PhaseStore::build_visiting(x, kind, prep, spare, &mut |points| {
                since_poll += points.len();
                if since_poll >= POLL_STRIDE {
                    since_poll = 0;
                    stopped = stopped || interrupt.is_raised();
                }
                if !stopped {
                    fused.advance(points);
                    lag.feed(x, points.len() - lead);
                }
            });
            if stopped {
                return Err(AnalysisError::Cancelled);
            }
            let sums = fused.finish(&store, interrupt);
            (store, sums, lag.finish(x, interrupt))
        } else if x.len() >= PARALLEL_MIN_SAMPLES {
            let (store, identified) = std::thread::scope(|scope| {
                let handle = scope.spawn(lag1);
                let store = PhaseStore::build(x, kind, prep, spare);
                // The worker runs only this module's code; a panic there is a bug, re-raise it.
                let identified = handle
                    .join()
                    .unwrap_or_else(|p| std::panic::resume_unwind(p));
                (store, identified)
            });
            interrupt.check()?;
            let sums = sums::allan_sums(&store, ms, true, interrupt);
            (store, sums, identified)
        } else {
            let store = PhaseStore::build(x, kind, prep, spare);
            interrupt.check()?;
            let sums = sums::allan_sums(&store, ms, true, interrupt);
            (store, sums, lag1())
        };
        interrupt.check()?;
        debug_assert_eq!(store.len(), np);
        noise_id::identify_few_points(&store, &sums, wanted, &mut identified);
        Ok(Self {
            store,
            sums,
            identified,
        })
    }
}

/// The ADEV curve from the Allan sums at its factors and the exponents identified there
/// (`None` where none is wanted).
fn adev_curve(
    store: &PhaseStore,
    sums: &[sums::TauSum],
    identified: &[Option<i32>],
    rate_hz: f64,
    kind: DataKind,
    opts: &AllanOptions,
) -> Result<AllanCurve, AnalysisError> {
    let np = store.len();
    let mut points = Vec::with_capacity(sums.len());
    let mut previous_alpha = 0;
    for (s, id) in sums.iter().zip(identified) {
        let mf = s.m as f64;
        // Deviation in the store's integer units per sample step, then back to x units.
        let dev_scaled = (s.sum_sq / (2.0 * s.terms as f64)).sqrt() / mf;
        let deviation = match kind {
            DataKind::Frequency => store.to_sample_units(dev_scaled),
            DataKind::Phase => store.to_sample_units(dev_scaled) * rate_hz,
        };
        let alpha = chosen_alpha(opts, s.m).or(*id).unwrap_or(previous_alpha);
        previous_alpha = alpha;
        let edf = greenhall_edf(alpha, 2, s.m, np, true, false)?;
        let (lower, upper) = chi2_interval(deviation, edf, opts.confidence)?;
        points.push(AllanPoint {
            m: s.m,
            tau_s: mf / rate_hz,
            deviation,
            terms: s.terms,
            alpha,
            edf,
            lower,
            upper,
        });
    }
    Ok(AllanCurve {
        kind,
        confidence: opts.confidence,
        points,
    })
}

fn chosen_alpha(opts: &AllanOptions, m: usize) -> Option<i32> {
    opts.alpha_per_m
        .as_ref()
        .and_then(|list| list.iter().find(|(mm, _)| *mm == m).map(|&(_, a)| a))
        .or(opts.alpha)
}
