//! Units, calibration and the merging of what a file says with what the caller says.
//!
//! Conversion to nm: nm x 1, um x 1000, V x `scale_nm_per_v` (finite, > 0, required for V).
//! A file can state its rate, unit and calibration (JSON fields, `# key: value` comments in
//! CSV, a unit suffix on a CSV header). The rule, the same for every format: an option fills
//! in only what the file leaves unsaid; when both state a value they must agree (rates and
//! scales within 1e-9 relative, units exactly), otherwise the read fails with a conflict that
//! names both places. O(1) time and memory.

use std::fmt;
use std::str::FromStr;

use super::error::TraceError;
use super::limits;
use super::options::ReadOptions;
use super::{Source, Trace, Unit};

/// Relative tolerance for two stated rates or scales to count as the same value: they are
/// decimal renderings of one number, so only printing precision separates them.
const SAME_VALUE_REL: f64 = 1e-9;

impl FromStr for Unit {
    type Err = String;

    /// Case-insensitive: `nm`; `um`, `µm`, `micron`; `V`, `volt`, `volts`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_lowercase().as_str() {
            "nm" => Ok(Unit::Nm),
            "um" | "µm" | "μm" | "micron" | "microns" => Ok(Unit::Um),
            "v" | "volt" | "volts" => Ok(Unit::V),
            other => Err(format!("unknown unit {other:?}; use nm, um or V")),
        }
    }
}

impl fmt::Display for Unit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Unit::Nm => "nm",
            Unit::Um => "um",
            Unit::V => "V",
        })
    }
}

/// The unit a column name announces by its last token (`z_nm`, `x (um)`, `signal[V]`), if it
/// is one of ours. Other suffixes (`_mv`, `_pm`) announce nothing and leave the unit open.
pub(crate) fn unit_from_name(name: &str) -> Option<Unit> {
    last_token(name).and_then(|t| t.parse().ok())
}

/// The last `_`/space/bracket-separated token of a column name, lowercased.
pub(crate) fn last_token(name: &str) -> Option<String> {
    split_last_token(name).map(|(_, t)| t)
}

/// A column name split into its base and its last token (`"time [ms]"` -> `("time", "ms")`),
/// both lowercased; `None` when there is no separator.
pub(crate) fn split_last_token(name: &str) -> Option<(String, String)> {
    let trimmed = name.trim().trim_end_matches([')', ']']);
    let cut = trimmed.rfind(['_', ' ', '(', '[', '/'])?;
    let token = trimmed[cut + 1..].trim();
    let base = trimmed[..cut]
        .trim_end_matches(['_', ' ', '(', '[', '/'])
        .trim();
    (!token.is_empty()).then(|| (base.to_lowercase(), token.to_lowercase()))
}

/// A value stated somewhere, with the place it was stated ("the JSON field rate_hz").
#[derive(Debug, Clone)]
pub(crate) struct Stated<T> {
    pub value: T,
    pub place: String,
}

/// What a file says about itself.
#[derive(Debug, Clone, Default)]
pub(crate) struct FileMeta {
    pub rate_hz: Option<Stated<f64>>,
    pub unit: Option<Stated<Unit>>,
    pub scale_nm_per_v: Option<Stated<f64>>,
}

impl FileMeta {
    /// Records a unit stated in the file; a second, different statement is a conflict.
    pub fn set_unit(&mut self, unit: Unit, place: String) -> Result<(), TraceError> {
        if let Some(prev) = &self.unit {
            if prev.value != unit {
                return Err(unit_conflict(prev, &Stated { value: unit, place }));
            }
            return Ok(());
        }
        self.unit = Some(Stated { value: unit, place });
        Ok(())
    }

    /// Records a rate stated in the file (validated); a second, different one is a conflict.
    pub fn set_rate(&mut self, rate_hz: f64, place: String) -> Result<(), TraceError> {
        limits::check_rate(rate_hz, &place)?;
        if let Some(prev) = &self.rate_hz {
            if !same_value(prev.value, rate_hz) {
                return Err(TraceError::RateConflict {
                    stated_hz: prev.value,
                    stated_place: prev.place.clone(),
                    found_hz: rate_hz,
                    found_place: place,
                });
            }
            return Ok(());
        }
        self.rate_hz = Some(Stated {
            value: rate_hz,
            place,
        });
        Ok(())
    }

    /// Records a calibration stated in the file (validated).
    pub fn set_scale(&mut self, scale: f64, place: String) -> Result<(), TraceError> {
        check_positive("scale_nm_per_v", scale, &place)?;
        if let Some(prev) = &self.scale_nm_per_v {
            if !same_value(prev.value, scale) {
                return Err(scale_conflict(
                    prev,
                    &Stated {
                        value: scale,
                        place,
                    },
                ));
            }
            return Ok(());
        }
        self.scale_nm_per_v = Some(Stated {
            value: scale,
            place,
        });
        Ok(())
    }
}

/// The merged answer: the unit, the factor to nm, the calibration and the rate if stated.
#[derive(Debug, Clone)]
pub(crate) struct Resolved {
    pub unit: Unit,
    /// Multiply a recorded value by this to get nm.
    pub factor_to_nm: f64,
    /// Only for volt traces.
    pub scale_nm_per_v: Option<f64>,
    /// The rate if the options or the file state it (a time column is checked later).
    pub rate: Option<Stated<f64>>,
}

const OPTIONS: &str = "the options";

/// Merges file statements with the options under the rule in the module doc.
pub(crate) fn resolve(meta: &FileMeta, opts: &ReadOptions) -> Result<Resolved, TraceError> {
    let opt_unit = opts.unit.map(|u| Stated {
        value: u,
        place: OPTIONS.to_string(),
    });
    let unit = match (&meta.unit, opt_unit) {
        (Some(f), Some(o)) if f.value != o.value => return Err(unit_conflict(f, &o)),
        (Some(f), _) => f.clone(),
        (None, Some(o)) => o,
        (None, None) => Stated {
            value: Unit::Nm,
            place: "the default".to_string(),
        },
    };

    if let Some(s) = opts.scale_nm_per_v {
        check_positive("scale_nm_per_v", s, OPTIONS)?;
    }
    let opt_scale = opts.scale_nm_per_v.map(|s| Stated {
        value: s,
        place: OPTIONS.to_string(),
    });
    let scale = match (&meta.scale_nm_per_v, opt_scale) {
        (Some(f), Some(o)) if !same_value(f.value, o.value) => {
            return Err(scale_conflict(f, &o));
        }
        (Some(f), _) => Some(f.value),
        (None, o) => o.map(|o| o.value),
    };

    if let Some(r) = opts.rate_hz {
        limits::check_rate(r, OPTIONS)?;
    }
    let rate = match (&meta.rate_hz, opts.rate_hz) {
        (Some(f), Some(o)) if !same_value(f.value, o) => {
            return Err(TraceError::RateConflict {
                stated_hz: o,
                stated_place: OPTIONS.to_string(),
                found_hz: f.value,
                found_place: f.place.clone(),
            });
        }
        (Some(f), _) => Some(f.clone()),
        (None, Some(o)) => Some(Stated {
            value: o,
            place: OPTIONS.to_string(),
        }),
        (None, None) => None,
    };

    let (factor_to_nm, scale_nm_per_v) = match unit.value {
        Unit::Nm => (1.0, None),
        Unit::Um => (1000.0, None),
        Unit::V => match scale {
            Some(s) => (s, Some(s)),
            None if opts.volts_unscaled => (1.0, None),
            None => {
                return Err(TraceError::MissingScale {
                    place: format!("unit from {}", unit.place),
                });
            }
        },
    };
    Ok(Resolved {
        unit: unit.value,
        factor_to_nm,
        scale_nm_per_v,
        rate,
    })
}

/// Fails unless `value` is finite and > 0.
pub(crate) fn check_positive(
    what: &'static str,
    value: f64,
    place: &str,
) -> Result<(), TraceError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(TraceError::InvalidValue {
            what,
            value,
            place: place.to_string(),
        })
    }
}

/// Two statements of the same number.
pub(crate) fn same_value(a: f64, b: f64) -> bool {
    (a - b).abs() <= SAME_VALUE_REL * a.abs().max(b.abs())
}

fn unit_conflict(a: &Stated<Unit>, b: &Stated<Unit>) -> TraceError {
    TraceError::MetadataConflict {
        field: "unit",
        first: a.value.to_string(),
        first_place: a.place.clone(),
        second: b.value.to_string(),
        second_place: b.place.clone(),
    }
}

fn scale_conflict(a: &Stated<f64>, b: &Stated<f64>) -> TraceError {
    TraceError::MetadataConflict {
        field: "scale_nm_per_v",
        first: a.value.to_string(),
        first_place: a.place.clone(),
        second: b.value.to_string(),
        second_place: b.place.clone(),
    }
}

/// Builds the trace once the samples (already in nm and within the magnitude limit) and the
/// rate are known, applying the checks every format shares: not empty, at least
/// `min_samples`, a rate in the supported range (a time column's rate is checked here; a
/// stated one was checked where it was read), a name within the length limit.
pub(crate) fn finish_trace(
    samples: Vec<f64>,
    rate_hz: f64,
    resolved: &Resolved,
    source: Source,
    opts: &ReadOptions,
    empty_detail: impl FnOnce() -> String,
) -> Result<Trace, TraceError> {
    check_count(samples.len(), opts, empty_detail)?;
    limits::check_rate(rate_hz, "the sampling rate of the trace")?;
    if let Some(name) = &source.name {
        limits::check_name(name)?;
    }
    Ok(Trace {
        samples,
        rate_hz,
        unit: resolved.unit,
        scale_nm_per_v: resolved.scale_nm_per_v,
        source,
    })
}

/// Fails on no samples or fewer than `opts.min_samples`.
pub(crate) fn check_count(
    n: usize,
    opts: &ReadOptions,
    empty_detail: impl FnOnce() -> String,
) -> Result<(), TraceError> {
    if n == 0 {
        return Err(TraceError::Empty {
            detail: empty_detail(),
        });
    }
    if n < opts.min_samples {
        return Err(TraceError::TooFewSamples {
            found: n,
            required: opts.min_samples,
        });
    }
    Ok(())
}

/// The rate to use when no time column is involved: stated, or a `MissingRate` error.
pub(crate) fn require_rate(resolved: &Resolved, what: &str) -> Result<f64, TraceError> {
    resolved
        .rate
        .as_ref()
        .map(|r| r.value)
        .ok_or_else(|| TraceError::MissingRate {
            detail: format!("{what} carries no rate; give rate_hz"),
        })
}

/// Shrinks a vector whose capacity overshot (reservation from an estimated size) by more
/// than a quarter, so a trace kept for long does not hold dead memory.
pub(crate) fn trim_capacity(v: &mut Vec<f64>) {
    if v.capacity() > v.len() + v.len() / 4 + 1024 {
        v.shrink_to_fit();
    }
}

/// Upper bound for a reservation taken from an untrusted count (a header's shape) when the
/// input size is unknown: 2^20 samples (8 MiB); beyond that the vector grows as data arrives.
pub(crate) const UNTRUSTED_RESERVE: usize = 1 << 20;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_tokens() {
        assert_eq!(unit_from_name("z_nm"), Some(Unit::Nm));
        assert_eq!(unit_from_name("x (um)"), Some(Unit::Um));
        assert_eq!(unit_from_name("qpd[V]"), Some(Unit::V));
        assert_eq!(unit_from_name("x_mv"), None);
        assert_eq!(unit_from_name("nm"), None);
        assert_eq!(last_token("time [ms]").as_deref(), Some("ms"));
    }
}
