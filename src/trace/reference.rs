//! The reference-bead difference: a signal channel minus a reference channel of the same
//! file, sample by sample.
//!
//! Why: a second, fixed bead (or a reference channel) records the stage and instrument drift
//! the trapped bead shares; their difference removes it before the drift model sees it.
//! Contract: both are read from the same input with the same options except the column (so
//! both are in nm); they must have the same rate (within the 1e-9 relative tolerance of
//! [`meta`](super::meta)), else a `MixedRates` error, and the same length, else a
//! `LengthMismatch` error; the result keeps the signal's rate, unit and name, and its
//! `source.column` reads `signal - reference`. Each difference is held to the sample limit.
//! O(n) time, the reference's samples as extra memory while it runs.

use super::Trace;
use super::error::TraceError;
use super::limits;
use super::meta;
use super::options::ReadOptions;

/// Reads with `read(opts, name)`, and when `opts.reference_column` is set, reads the
/// reference the same way and subtracts it.
pub(crate) fn with_reference(
    opts: &ReadOptions,
    name: Option<String>,
    read: impl Fn(&ReadOptions, Option<String>) -> Result<Trace, TraceError>,
) -> Result<Trace, TraceError> {
    let Some(reference) = &opts.reference_column else {
        return read(opts, name);
    };
    let mut plain = opts.clone();
    plain.reference_column = None;
    let signal = read(&plain, name)?;
    plain.column = Some(reference.clone());
    let reference = read(&plain, None)?;
    subtract(signal, &reference, &reference_name(opts))
}

fn reference_name(opts: &ReadOptions) -> String {
    opts.reference_column
        .as_ref()
        .map_or_else(String::new, |c| c.to_string())
}

/// `signal - reference`, checked as the module doc says.
pub(crate) fn subtract(
    mut signal: Trace,
    reference: &Trace,
    reference_selector: &str,
) -> Result<Trace, TraceError> {
    let signal_name = signal
        .source
        .column
        .clone()
        .unwrap_or_else(|| "the signal".to_string());
    let reference_name = reference
        .source
        .column
        .clone()
        .unwrap_or_else(|| reference_selector.to_string());
    if !meta::same_value(signal.rate_hz, reference.rate_hz) {
        return Err(TraceError::MixedRates {
            first: signal_name,
            first_hz: signal.rate_hz,
            second: reference_name,
            second_hz: reference.rate_hz,
        });
    }
    if signal.samples.len() != reference.samples.len() {
        return Err(TraceError::LengthMismatch {
            first: signal_name,
            first_len: signal.samples.len(),
            second: reference_name,
            second_len: reference.samples.len(),
        });
    }
    for (i, (s, r)) in signal
        .samples
        .iter_mut()
        .zip(&reference.samples)
        .enumerate()
    {
        *s -= r;
        if !limits::sample_in_range(*s) {
            return Err(limits::sample_error(*s, i, None));
        }
    }
    signal.source.column = Some(format!("{signal_name} - {reference_name}"));
    Ok(signal)
}
