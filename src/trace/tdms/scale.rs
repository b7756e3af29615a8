//! The NI linear scale of a TDMS channel.
//!
//! Reference: NI's scaling properties as DAQmx and LabVIEW write them, and as npTDMS applies
//! them: `NI_Number_Of_Scales`, `NI_Scale[n]_Scale_Type`, `NI_Scale[n]_Linear_Slope`,
//! `NI_Scale[n]_Linear_Y_Intercept`, and `NI_Scaling_Status` ("scaled" when the stored
//! values are already scaled). The first of the channel, its group and the file that states a
//! number of scales decides. Supported: no scale, or one linear scale, `raw * slope +
//! intercept` computed in f64 (a multiplication and an addition, each rounded, as NumPy does
//! for an integer array times a float); other scale types and chains of several scales are
//! refused with their names. O(properties).

use super::super::error::TraceError;
use super::segment::Object;
use super::types::{FORMAT, Prop, bad};

/// `y = slope * x + intercept`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Linear {
    pub slope: f64,
    pub intercept: f64,
}

impl Linear {
    #[inline]
    pub fn apply(self, raw: f64) -> f64 {
        raw * self.slope + self.intercept
    }
}

fn number(obj: &Object, name: &str, channel: &str) -> Result<Option<f64>, TraceError> {
    match obj.prop(name) {
        None => Ok(None),
        Some(Prop::Num(v)) => Ok(Some(*v)),
        Some(_) => Err(bad(format!("property {name} of {channel} is not a number"))),
    }
}

/// The scale of `channel`, looking at the channel, then `group`, then `root` (any may be
/// absent); `None` when the values are used as stored (no arithmetic at all, so that a
/// stored -0.0 stays -0.0 as npTDMS returns it).
pub(super) fn scale_of(
    channel_name: &str,
    levels: [Option<&Object>; 3],
) -> Result<Option<Linear>, TraceError> {
    for obj in levels.into_iter().flatten() {
        let Some(n) = number(obj, "NI_Number_Of_Scales", channel_name)? else {
            continue;
        };
        if n == 0.0 {
            continue;
        }
        if let Some(Prop::Str(s)) = obj.prop("NI_Scaling_Status")
            && s.eq_ignore_ascii_case("scaled")
        {
            return Ok(None);
        }
        if n != 1.0 {
            return Err(TraceError::UnsupportedData {
                format: FORMAT,
                detail: format!(
                    "channel {channel_name} has {n} chained NI scales; supported is one linear scale"
                ),
            });
        }
        let kind = match obj.prop("NI_Scale[0]_Scale_Type") {
            Some(Prop::Str(s)) => s.clone(),
            _ => String::new(),
        };
        if kind != "Linear" {
            return Err(TraceError::UnsupportedData {
                format: FORMAT,
                detail: format!(
                    "channel {channel_name} has an NI scale of type {:?}; supported is Linear",
                    super::super::limits::shorten(&kind)
                ),
            });
        }
        let slope = number(obj, "NI_Scale[0]_Linear_Slope", channel_name)?;
        let intercept = number(obj, "NI_Scale[0]_Linear_Y_Intercept", channel_name)?;
        let (Some(slope), Some(intercept)) = (slope, intercept) else {
            return Err(bad(format!(
                "channel {channel_name} has a linear NI scale without its slope or intercept"
            )));
        };
        if !(slope.is_finite() && intercept.is_finite()) {
            return Err(bad(format!(
                "channel {channel_name} has a non-finite NI scale ({slope} x + {intercept})"
            )));
        }
        return Ok(Some(Linear { slope, intercept }));
    }
    Ok(None)
}
