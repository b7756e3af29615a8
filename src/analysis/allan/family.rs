//! The Allan family on one record: any of the overlapping Allan, modified Allan, overlapping
//! Hadamard, time and total deviations, each with its EDF and chi-squared interval, from one
//! phase store and one noise identification.
//!
//! References: W. J. Riley, NIST SP 1065 (2008), sec. 5.2 (definitions, see
//! `allan/deviation.rs` and the estimator files), 5.3 (intervals); C. A. Greenhall and
//! W. J. Riley, Proc. 35th PTTI (2003) (EDF of ADEV, MDEV, TDEV: `d = 2`; HDEV: `d = 3`;
//! `F = 1` for the modified, `F = m` otherwise; `S = m`); D. A. Howe (2000) for TOTDEV's EDF
//! (`allan/totdev.rs`).
//!
//! Conventions: those of [`overlapping_adev`](super::overlapping_adev) (data kinds, units,
//! taus, confidence). The ADEV curve is exactly what `overlapping_adev` returns. Every
//! deviation is computed on the same exact integer phase (`allan/phase.rs`). The noise
//! exponent at each factor is, in order, [`AllanOptions::alpha_per_m`], [`AllanOptions::alpha`],
//! or the module's one identification (lag-1 autocorrelation with at least 30 points, else
//! B1 and R(n); `allan/noise_id.rs`) run once on the union of all requested factors; at a
//! deviation's last factor, when fewer than 30 points remain there, the previous factor's
//! exponent (white FM without one), as for ADEV. Units: MDEV, HDEV and TOTDEV as ADEV; TDEV
//! in ADEV's unit times seconds (`allan/tdev.rs`).
//!
//! Algorithm: one build of the phase store over the union of the requested factors, with
//! the Allan sums and the noise identification there (the one-thread build of
//! `overlapping_adev`). The ADEV curve takes its factors' sums from the union's when the
//! union's layout cuts them into the same pieces (`sums::sums_of_part`; so for the octave and
//! decade lists once the total deviation's extra factors, all beyond ADEV's, are far ones,
//! `m >= 4096`), else sums them again; its exponents are the union's at the factors where it
//! identifies the noise, bitwise its own identification (a factor's series there derives
//! only from the smaller factors of the list, and the extra factors are larger).
//!
//! Cost: one O(N) build of the phase store (8 bytes per point) with the union's Allan sums
//! (O(N) per tau, shared by ADEV, TOTDEV and the identification) and the identification
//! (O(N) in all); MDEV and HDEV one O(N) pass per tau for both (`allan/mdev.rs`), TOTDEV
//! O(m) per tau beyond the Allan sum, ADEV and TDEV O(1) per tau; in the rare case of a
//! layout that differs, one more O(N) pass per ADEV tau.

use serde::{Deserialize, Serialize};

use super::deviation::{Deviation, deviation_factors};
use super::phase::{PhaseStore, Prepared};
use super::totdev::totdev_edf;
use super::{
    AllanBuffers, AllanCurve, AllanOptions, AllanPoint, CurveParts, DataKind, adev_curve,
    chi2_interval, chosen_alpha, curve, greenhall_edf, identification_wanted, mdev, noise_id, sums,
    tdev, totdev, validate,
};
use crate::analysis::AnalysisError;
use crate::analysis::interrupt::Interrupt;

/// One deviation's curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct DeviationCurve {
    /// Which deviation.
    pub deviation: Deviation,
    /// Its points, with EDF and interval.
    pub curve: AllanCurve,
}

/// The requested `deviations` of `x` (in the order given, duplicates removed), see the
/// module doc. Errors: those of `overlapping_adev`, and an explicit factor that leaves no
/// term for one of the deviations (the error names it).
pub fn allan_family(
    x: &[f64],
    rate_hz: f64,
    kind: DataKind,
    opts: &AllanOptions,
    deviations: &[Deviation],
) -> Result<Vec<DeviationCurve>, AnalysisError> {
    allan_family_interruptible(x, rate_hz, kind, opts, deviations, Interrupt::NEVER)
}

/// [`allan_family`], stopping with `Cancelled` when `interrupt` is raised (polled every
/// `POLL_STRIDE` samples of each pass over the record).
pub fn allan_family_interruptible(
    x: &[f64],
    rate_hz: f64,
    kind: DataKind,
    opts: &AllanOptions,
    deviations: &[Deviation],
    interrupt: Interrupt,
) -> Result<Vec<DeviationCurve>, AnalysisError> {
    validate(x, rate_hz, opts)?;
    family(x, rate_hz, kind, opts, deviations, interrupt)
}

/// [`allan_family`] of two records of the same rate (e.g. before and after compensation),
/// on two threads. Each result equals what `allan_family` returns for that record.
pub fn allan_family_pair(
    a: &[f64],
    b: &[f64],
    rate_hz: f64,
    kind: DataKind,
    opts: &AllanOptions,
    deviations: &[Deviation],
) -> Result<(Vec<DeviationCurve>, Vec<DeviationCurve>), AnalysisError> {
    validate(a, rate_hz, opts)?;
    validate(b, rate_hz, opts)?;
    let one = |x: &[f64]| family(x, rate_hz, kind, opts, deviations, Interrupt::NEVER);
    let (ra, rb) = std::thread::scope(|scope| {
        let handle = scope.spawn(|| one(b));
        let ra = one(a);
        // The worker runs only this module's code; a panic there is a bug, so re-raise it.
        let rb = handle
            .join()
            .unwrap_or_else(|p| std::panic::resume_unwind(p));
        (ra, rb)
    });
    Ok((ra?, rb?))
}

fn family(
    x: &[f64],
    rate_hz: f64,
    kind: DataKind,
    opts: &AllanOptions,
    deviations: &[Deviation],
    interrupt: Interrupt,
) -> Result<Vec<DeviationCurve>, AnalysisError> {
    let mut wanted: Vec<Deviation> = Vec::with_capacity(deviations.len());
    for &d in deviations {
        if !wanted.contains(&d) {
            wanted.push(d);
        }
    }
    let np = kind.phase_points(x.len());
    let factors = wanted
        .iter()
        .map(|&d| deviation_factors(d, &opts.taus, np))
        .collect::<Result<Vec<_>, _>>()?;
    let others = wanted.iter().any(|&d| d != Deviation::Adev);
    if !others {
        let adev = curve(
            x,
            rate_hz,
            kind,
            opts,
            false,
            &mut AllanBuffers::default(),
            interrupt,
        )?;
        return Ok(vec![DeviationCurve {
            deviation: Deviation::Adev,
            curve: adev,
        }]);
    }
    let shared = Shared::new(x, kind, opts, &wanted, &factors, interrupt)?;
    let adev = match wanted.iter().position(|&d| d == Deviation::Adev) {
        Some(i) => Some(shared.adev(&factors[i], rate_hz, kind, opts, interrupt)?),
        None => None,
    };
    let mut out = Vec::with_capacity(wanted.len());
    let mut modified: Option<AllanCurve> = None;
    for (&d, ms) in wanted.iter().zip(&factors) {
        let curve = match d {
            Deviation::Adev => adev.clone().expect("computed above"),
            Deviation::Mdev | Deviation::Tdev => {
                let mcurve = match &modified {
                    Some(c) => c.clone(),
                    None => {
                        let c =
                            shared.curve(Deviation::Mdev, ms, rate_hz, kind, opts, interrupt)?;
                        modified = Some(c.clone());
                        c
                    }
                };
                if d == Deviation::Tdev {
                    AllanCurve {
                        points: mcurve.points.iter().map(tdev::from_modified).collect(),
                        ..mcurve
                    }
                } else {
                    mcurve
                }
            }
            _ => shared.curve(d, ms, rate_hz, kind, opts, interrupt)?,
        };
        out.push(DeviationCurve {
            deviation: d,
            curve,
        });
    }
    Ok(out)
}

/// What the deviations share: the phase store, the union of their factors, the Allan sums
/// there and the noise exponents identified there, all from one build (`CurveParts`).
struct Shared {
    store: PhaseStore,
    union: Vec<usize>,
    allan: Vec<sums::TauSum>,
    identified: Vec<Option<i32>>,
    /// The modified and Hadamard sums at the union's factors, where MDEV, TDEV or HDEV need
    /// them (one pass serves both).
    modified: Vec<Option<mdev::ModifiedSums>>,
}

impl Shared {
    fn new(
        x: &[f64],
        kind: DataKind,
        opts: &AllanOptions,
        deviations: &[Deviation],
        factors: &[Vec<usize>],
        interrupt: Interrupt,
    ) -> Result<Self, AnalysisError> {
        interrupt.check()?;
        let prep = Prepared::new(x, kind)?;
        let mut union: Vec<usize> = factors.iter().flatten().copied().collect();
        union.sort_unstable();
        union.dedup();
        let want: Vec<bool> = union
            .iter()
            .map(|&m| chosen_alpha(opts, m).is_none())
            .collect();
        let CurveParts {
            store,
            sums: allan,
            identified,
        } = CurveParts::build(
            x,
            kind,
            &prep,
            &union,
            &want,
            false,
            &mut AllanBuffers::default(),
            interrupt,
        )?;
        let needs_modified: Vec<usize> = deviations
            .iter()
            .zip(factors)
            .filter(|(d, _)| matches!(d, Deviation::Mdev | Deviation::Tdev | Deviation::Hdev))
            .flat_map(|(_, ms)| ms.iter().copied())
            .collect();
        let modified = union
            .iter()
            .map(|m| {
                interrupt.check()?;
                Ok(if needs_modified.contains(m) {
                    mdev::modified_sums(&store, kind, *m, interrupt)
                } else {
                    None
                })
            })
            .collect::<Result<_, AnalysisError>>()?;
        interrupt.check()?;
        Ok(Self {
            store,
            union,
            allan,
            identified,
            modified,
        })
    }

    /// The ADEV curve at its factors `ms`, exactly what `overlapping_adev` returns: the
    /// union's Allan sums where they are bitwise that curve's (`sums::sums_of_part`), else
    /// a pass of its own; the union's exponents where that curve identifies the noise.
    fn adev(
        &self,
        ms: &[usize],
        rate_hz: f64,
        kind: DataKind,
        opts: &AllanOptions,
        interrupt: Interrupt,
    ) -> Result<AllanCurve, AnalysisError> {
        let np = self.store.len();
        let own = match sums::sums_of_part(&self.union, &self.allan, ms, np) {
            Some(s) => s,
            None => {
                let s = sums::allan_sums(&self.store, ms, false, interrupt);
                interrupt.check()?;
                s
            }
        };
        let wanted = identification_wanted(opts, kind, np, ms);
        let identified: Vec<Option<i32>> = ms
            .iter()
            .zip(&wanted)
            .map(|(&m, &w)| {
                if w {
                    self.identified[self.index(m)]
                } else {
                    None
                }
            })
            .collect();
        adev_curve(&self.store, &own, &identified, rate_hz, kind, opts)
    }

    fn modified(&self, m: usize) -> mdev::ModifiedSums {
        self.modified[self.index(m)].expect("factors are checked to leave a term")
    }

    fn index(&self, m: usize) -> usize {
        self.union
            .binary_search(&m)
            .expect("every factor is in the union")
    }

    /// The curve of `d` (MDEV, HDEV or TOTDEV) at the factors `ms`.
    fn curve(
        &self,
        d: Deviation,
        ms: &[usize],
        rate_hz: f64,
        kind: DataKind,
        opts: &AllanOptions,
        interrupt: Interrupt,
    ) -> Result<AllanCurve, AnalysisError> {
        let np = self.store.len();
        let mut points = Vec::with_capacity(ms.len());
        let mut previous_alpha = 0;
        for (index, &m) in ms.iter().enumerate() {
            let mf = m as f64;
            let (scaled, terms) = match d {
                Deviation::Mdev => {
                    let (sum, terms) = self.modified(m).modified;
                    ((sum / (2.0 * terms as f64)).sqrt() / (mf * mf), terms)
                }
                Deviation::Hdev => {
                    let (sum, terms) = self
                        .modified(m)
                        .hadamard
                        .expect("factors are checked to leave a term");
                    ((sum / (6.0 * terms as f64)).sqrt() / mf, terms)
                }
                _ => {
                    let inner = self.allan[self.index(m)].sum_sq;
                    let sum = inner + totdev::reflected_sum(&self.store, m, interrupt)?;
                    let terms = np - 2;
                    ((sum / (2.0 * terms as f64)).sqrt() / mf, terms)
                }
            };
            let deviation = match kind {
                DataKind::Frequency => self.store.to_sample_units(scaled),
                DataKind::Phase => self.store.to_sample_units(scaled) * rate_hz,
            };
            let last_few = index > 0
                && index + 1 == ms.len()
                && noise_id::acf_points(np, kind, m) < noise_id::MIN_POINTS_ACF;
            let identified = if last_few {
                None
            } else {
                self.identified[self.index(m)]
            };
            let alpha = chosen_alpha(opts, m)
                .or(identified)
                .unwrap_or(previous_alpha);
            previous_alpha = alpha;
            let edf = match d {
                Deviation::Mdev => greenhall_edf(alpha, 2, m, np, true, true)?,
                Deviation::Hdev => greenhall_edf(alpha, 3, m, np, true, false)?,
                _ => totdev_edf(alpha, m, np),
            };
            let (lower, upper) = chi2_interval(deviation, edf, opts.confidence)?;
            points.push(AllanPoint {
                m,
                tau_s: mf / rate_hz,
                deviation,
                terms,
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
}
