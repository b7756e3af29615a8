//! Raw little-endian f32 / f64 samples into a [`Trace`].
//!
//! The input is nothing but samples, back to back, IEEE 754 little endian; it carries no rate
//! or unit, so `rate_hz` is required and the unit comes from the options (default nm). The
//! byte length must be a whole number of samples. Reading walks the reader's own buffer
//! (`fill_buf`/`consume`), converting whole samples in place and carrying at most one split
//! sample across buffer boundaries: no copy of the input is ever held. O(bytes) time,
//! O(samples) memory, reserved exactly when the input size is known.

use std::io::BufRead;

use super::error::TraceError;
use super::limits;
use super::meta::{self, FileMeta};
use super::options::ReadOptions;
use super::{Format, Source, Trace};

/// The element type of a raw stream.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Dtype {
    F32,
    F64,
}

impl Dtype {
    fn size(self) -> usize {
        match self {
            Dtype::F32 => 4,
            Dtype::F64 => 8,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Dtype::F32 => "f32",
            Dtype::F64 => "f64",
        }
    }

    #[inline]
    fn decode(self, bytes: &[u8]) -> f64 {
        match self {
            Dtype::F32 => {
                let mut b = [0u8; 4];
                b.copy_from_slice(bytes);
                f32::from_le_bytes(b) as f64
            }
            Dtype::F64 => {
                let mut b = [0u8; 8];
                b.copy_from_slice(bytes);
                f64::from_le_bytes(b)
            }
        }
    }
}

/// Appends decoded, converted samples; fails on the first one that is not finite or beyond
/// the magnitude limit.
fn push_all(
    dtype: Dtype,
    chunk: &[u8],
    factor: f64,
    samples: &mut Vec<f64>,
) -> Result<(), TraceError> {
    let start = samples.len();
    samples.extend(
        chunk
            .chunks_exact(dtype.size())
            .map(|c| dtype.decode(c) * factor),
    );
    // One branch-free pass to convert, a second cheap scan to validate: faster than checking
    // inside the conversion loop, which would stop it from vectorising.
    if let Some(p) = samples[start..]
        .iter()
        .position(|&v| !limits::sample_in_range(v))
    {
        return Err(limits::sample_error(samples[start + p], start + p, None));
    }
    Ok(())
}

/// Reads raw samples of type `dtype`.
pub(crate) fn read_raw<R: BufRead>(
    mut reader: R,
    dtype: Dtype,
    opts: &ReadOptions,
    name: Option<String>,
) -> Result<Trace, TraceError> {
    let resolved = meta::resolve(&FileMeta::default(), opts)?;
    let rate_hz = meta::require_rate(&resolved, &format!("raw {} data", dtype.name()))?;
    let size = dtype.size();
    let mut samples: Vec<f64> = Vec::new();
    if let Some(total) = opts.size_hint_bytes {
        samples.reserve((total / size as u64) as usize);
    }
    let place = || name.clone().unwrap_or_else(|| "input".into());
    let mut carry = [0u8; 8];
    let mut carried = 0usize;
    let mut length = 0u64;
    loop {
        let chunk = match reader.fill_buf() {
            Ok(c) => c,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(TraceError::io(place(), e)),
        };
        if chunk.is_empty() {
            break;
        }
        let len = chunk.len();
        length += len as u64;
        let mut body = chunk;
        if carried > 0 {
            let take = (size - carried).min(body.len());
            carry[carried..carried + take].copy_from_slice(&body[..take]);
            carried += take;
            body = &body[take..];
            if carried == size {
                push_all(dtype, &carry[..size], resolved.factor_to_nm, &mut samples)?;
                carried = 0;
            }
        }
        let whole = body.len() / size * size;
        push_all(dtype, &body[..whole], resolved.factor_to_nm, &mut samples)?;
        let rest = &body[whole..];
        carry[carried..carried + rest.len()].copy_from_slice(rest);
        carried += rest.len();
        reader.consume(len);
    }
    if carried != 0 {
        return Err(TraceError::RawLength {
            dtype: dtype.name(),
            length,
            size,
        });
    }
    let format = match dtype {
        Dtype::F32 => Format::F32,
        Dtype::F64 => Format::F64,
    };
    let source = Source {
        format: Some(format),
        column: None,
        name,
    };
    meta::finish_trace(samples, rate_hz, &resolved, source, opts, || {
        "no bytes".to_string()
    })
}
