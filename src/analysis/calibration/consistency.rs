//! The three stiffnesses side by side (power spectrum, Allan-variance fit, equipartition) and
//! the two diffusion coefficients (spectrum, Allan fit), with a consistency verdict.
//!
//! Rule: two estimates `a +- sa`, `b +- sb` agree when `|a - b| <= Z_LIMIT sqrt(sa^2 + sb^2)`;
//! the calibration is consistent when every pair of stiffnesses and the pair of diffusion
//! coefficients agree. The estimates come from the same record and are positively
//! correlated, so the true standard deviation of a difference is smaller than the combined
//! one: the rule errs towards "consistent", and a disagreement it reports is real. The
//! spectrum's stiffness depends on the assumed drag (bead size, viscosity, distance to the
//! surface); the Allan fit's and equipartition's do not, so a drag that is wrong shows as a
//! disagreement. O(1).

use serde::{Deserialize, Serialize};

/// Combined standard errors within which two estimates agree.
pub const Z_LIMIT: f64 = 3.0;

/// One estimate of a quantity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Estimate {
    /// "spectrum", "allan" or "equipartition".
    pub method: String,
    pub value: f64,
    pub std_error: f64,
}

/// Two estimates compared.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Comparison {
    /// "kappa" or "diffusion".
    pub quantity: String,
    pub first: String,
    pub second: String,
    /// `|a - b| / sqrt(sa^2 + sb^2)`.
    pub z: f64,
    pub agree: bool,
}

/// The verdict (report field `calibration.consistency`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Consistency {
    /// Stiffnesses, pN/nm.
    pub kappa: Vec<Estimate>,
    /// Diffusion coefficients, nm^2/s.
    pub diffusion: Vec<Estimate>,
    pub comparisons: Vec<Comparison>,
    /// The largest `z` of the comparisons.
    pub max_z: f64,
    pub consistent: bool,
    /// The rule, in words.
    pub rule: String,
}

fn estimate(method: &str, value: f64, std_error: f64) -> Estimate {
    Estimate {
        method: method.into(),
        value,
        std_error,
    }
}

fn compare(quantity: &str, a: &Estimate, b: &Estimate) -> Comparison {
    let combined = (a.std_error * a.std_error + b.std_error * b.std_error).sqrt();
    let z = (a.value - b.value).abs() / combined;
    Comparison {
        quantity: quantity.into(),
        first: a.method.clone(),
        second: b.method.clone(),
        z,
        // A zero combined error (or NaN) never agrees unless the values are equal.
        agree: z <= Z_LIMIT || a.value == b.value,
    }
}

/// The verdict on `(value, std_error)` pairs: stiffnesses from the spectrum, the Allan fit
/// and equipartition, diffusion coefficients (nm^2/s) from the spectrum and the Allan fit.
pub fn consistency(
    kappa_spectrum: (f64, f64),
    kappa_allan: (f64, f64),
    kappa_equipartition: (f64, f64),
    diffusion_spectrum: (f64, f64),
    diffusion_allan: (f64, f64),
) -> Consistency {
    let kappa = vec![
        estimate("spectrum", kappa_spectrum.0, kappa_spectrum.1),
        estimate("allan", kappa_allan.0, kappa_allan.1),
        estimate(
            "equipartition",
            kappa_equipartition.0,
            kappa_equipartition.1,
        ),
    ];
    let diffusion = vec![
        estimate("spectrum", diffusion_spectrum.0, diffusion_spectrum.1),
        estimate("allan", diffusion_allan.0, diffusion_allan.1),
    ];
    let comparisons = vec![
        compare("kappa", &kappa[0], &kappa[1]),
        compare("kappa", &kappa[0], &kappa[2]),
        compare("kappa", &kappa[1], &kappa[2]),
        compare("diffusion", &diffusion[0], &diffusion[1]),
    ];
    let consistent = comparisons.iter().all(|c| c.agree);
    let max_z = comparisons.iter().map(|c| c.z).fold(0.0, f64::max);
    Consistency {
        kappa,
        diffusion,
        comparisons,
        max_z,
        consistent,
        rule: format!(
            "two estimates agree when they differ by at most {Z_LIMIT} combined standard errors \
             sqrt(se1^2 + se2^2); consistent when all pairs agree"
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rule_is_three_combined_standard_errors() {
        let c = consistency(
            (1.0, 0.03),
            (1.0 + 3.0 * 0.05 - 1e-9, 0.04),
            (1.0, 0.03),
            (10.0, 1.0),
            (10.0, 1.0),
        );
        assert!(c.consistent);
        let c = consistency(
            (1.0, 0.03),
            (1.0 + 3.0 * 0.05 + 1e-9, 0.04),
            (1.0, 0.03),
            (10.0, 1.0),
            (10.0, 1.0),
        );
        assert!(!c.consistent);
        assert!(!c.comparisons[0].agree && c.comparisons[1].agree);
    }
}
