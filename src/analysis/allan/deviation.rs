//! The members of the Allan family this module computes, their names and their tau limits.
//!
//! Reference: W. J. Riley, "Handbook of Frequency Stability Analysis", NIST SP 1065 (2008):
//! overlapping Allan (sec. 5.2.4), modified Allan (5.2.5), time (5.2.6), overlapping
//! Hadamard (5.2.9) and total deviation (5.2.11). Term counts with `Np` phase points at
//! averaging factor `m` (Stable32's `#` column): ADEV `Np - 2m`, MDEV and TDEV
//! `Np - 3m + 1`, HDEV `Np - 3m`, TOTDEV `Np - 2` for every `m`.
//!
//! Tau lists: the named lists (`octave`, `decade`, `all`) stop where Stable32 stops,
//! `m <= floor(Ny / 4)` for ADEV, MDEV, TDEV and HDEV and `m <= floor(Ny / 2)` for TOTDEV
//! (`Ny = Np - 1`; Stable32's "stop ratios", W. J. Riley, "Evolution of frequency stability
//! analysis software", table III). An explicit factor must leave at least one term; for
//! TOTDEV, whose term count does not depend on `m`, it must not exceed `floor(Ny / 2)`, where
//! the reflected record and the noise identification's Allan sum still reach. Cost: O(taus).

use serde::{Deserialize, Deserializer, Serialize};

use super::{TauSpec, averaging_factors_up_to};
use crate::analysis::AnalysisError;

/// One deviation of the Allan family (each overlapping where an overlapping form exists).
///
/// Serialised by its name (`adev`, `mdev`, `hdev`, `tdev`, `totdev`); an unknown name is
/// refused with the list of the known ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Deviation {
    /// Overlapping Allan deviation.
    Adev,
    /// Modified Allan deviation.
    Mdev,
    /// Overlapping Hadamard deviation.
    Hdev,
    /// Time deviation, `tau MDEV / sqrt(3)`.
    Tdev,
    /// Total deviation.
    Totdev,
}

impl Deviation {
    /// Every member, in the order of the report.
    pub const ALL: [Deviation; 5] = [
        Deviation::Adev,
        Deviation::Mdev,
        Deviation::Hdev,
        Deviation::Tdev,
        Deviation::Totdev,
    ];

    /// The name used in options, the CLI and the report.
    pub fn name(self) -> &'static str {
        match self {
            Self::Adev => "adev",
            Self::Mdev => "mdev",
            Self::Hdev => "hdev",
            Self::Tdev => "tdev",
            Self::Totdev => "totdev",
        }
    }

    /// The deviation called `name`, if any.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|d| d.name() == name)
    }

    /// The known names, comma-separated (for messages).
    pub fn known_names() -> String {
        Self::ALL.map(Self::name).join(", ")
    }

    /// Whether `list` is the default list, `["adev"]`.
    pub fn is_default_list(list: &[Deviation]) -> bool {
        list == [Deviation::Adev]
    }

    fn long_name(self) -> &'static str {
        match self {
            Self::Adev => "overlapping Allan deviation",
            Self::Mdev => "modified Allan deviation",
            Self::Hdev => "overlapping Hadamard deviation",
            Self::Tdev => "time deviation",
            Self::Totdev => "total deviation",
        }
    }

    /// Number of terms at factor `m` with `n_phase` phase points (0 when none is left).
    pub fn terms(self, m: usize, n_phase: usize) -> usize {
        match self {
            Self::Adev => n_phase.saturating_sub(2 * m),
            Self::Mdev | Self::Tdev => (n_phase + 1).saturating_sub(3 * m),
            Self::Hdev => n_phase.saturating_sub(3 * m),
            Self::Totdev => {
                if m <= n_phase.saturating_sub(1) / 2 {
                    n_phase.saturating_sub(2)
                } else {
                    0
                }
            }
        }
    }

    /// Largest factor of the named tau lists.
    fn named_limit(self, n_phase: usize) -> usize {
        let ny = n_phase.saturating_sub(1);
        match self {
            Self::Totdev => ny / 2,
            _ => ny / 4,
        }
    }

    /// Largest explicit factor that leaves a term.
    pub fn explicit_limit(self, n_phase: usize) -> usize {
        match self {
            Self::Adev | Self::Totdev => n_phase.saturating_sub(1) / 2,
            Self::Mdev | Self::Tdev => n_phase / 3,
            Self::Hdev => n_phase.saturating_sub(1) / 3,
        }
    }
}

impl<'de> Deserialize<'de> for Deviation {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let name = String::deserialize(deserializer)?;
        Self::from_name(&name).ok_or_else(|| {
            serde::de::Error::custom(format!(
                "unknown deviation {name:?} in allan.deviations (known: {})",
                Self::known_names()
            ))
        })
    }
}

/// The averaging factors of `spec` for this deviation with `n_phase` phase points (module
/// doc); an explicit factor that leaves no term is an error naming the deviation.
pub fn deviation_factors(
    deviation: Deviation,
    spec: &TauSpec,
    n_phase: usize,
) -> Result<Vec<usize>, AnalysisError> {
    if let TauSpec::Explicit(list) = spec {
        let largest = deviation.explicit_limit(n_phase);
        if let Some(&bad) = list.iter().find(|&&m| m == 0 || m > largest) {
            return Err(AnalysisError::InvalidOption {
                name: "taus",
                reason: format!(
                    "averaging factor {bad} leaves no term of the {} ({}): need 1 <= m <= \
                     {largest} for {n_phase} phase points",
                    deviation.long_name(),
                    deviation.name()
                ),
            });
        }
    }
    averaging_factors_up_to(spec, n_phase, deviation.named_limit(n_phase))
}
