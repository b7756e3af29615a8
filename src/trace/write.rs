//! Writing traces (samples in nm) to every format the readers accept.
//!
//! What is written, per format:
//! - CSV: metadata comments `# rate_hz: ..`, `# unit: ..` (and `# scale_nm_per_v: ..` for
//!   V), then a header `<channel>_<unit>` or, with `with_time_column`, `t_s,<channel>_<unit>`
//!   with t = i / rate, then one row per sample. The channel is `WriteOptions::channel`
//!   without its unit token (`z_nm` -> `z`), or `x`; a name the reader would not take back
//!   as the signal's header (a number, a time or index name, one with a separator, quote or
//!   `#`) is replaced by `x`, so the file always reads back as written. Tools that do not
//!   skip `#` comments (pandas without `comment="#"`) need to be told; NumPy's
//!   `loadtxt`/`genfromtxt` skip them.
//! - f32 / f64: raw little-endian samples, nothing else (rate and unit are not stored).
//! - npy: a 1-D little-endian f8 array (format 1.0); rate and unit are not stored.
//! - JSON: `{"rate_hz": .., "unit": .., ["scale_nm_per_v": ..,] "samples": [..]}`.
//!
//! Numbers are printed with Rust's shortest round-trip formatting (`{:?}`, which switches to
//! exponent notation for very large or small magnitudes), so text formats round-trip f64
//! exactly, like the f64 and npy formats. Samples are converted from nm to the unit by
//! dividing by 1000 (um) or `scale_nm_per_v` (V); reading multiplies back, which returns the
//! original within one ulp (exactly for nm). f32 output rounds to single precision.
//!
//! All samples are checked (finite, and within f32 range for f32 output) before the first
//! byte is written, so bad input never leaves half a file. Output goes through a 64 KiB
//! buffer. O(samples) time, O(1) extra memory.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use npyz::WriterBuilder;

use super::error::TraceError;
use super::meta::{check_positive, split_last_token};
use super::options::WriteOptions;
use super::{Format, Unit, format_from_extension};

const BUFFER: usize = 1 << 16;

/// Divisor from nm to the output unit.
fn divisor(opts: &WriteOptions) -> Result<f64, TraceError> {
    match opts.unit {
        Unit::Nm => Ok(1.0),
        Unit::Um => Ok(1000.0),
        Unit::V if opts.volts_unscaled && opts.scale_nm_per_v.is_none() => Ok(1.0),
        Unit::V => {
            let s = opts
                .scale_nm_per_v
                .ok_or_else(|| TraceError::MissingScale {
                    place: "the write options".to_string(),
                })?;
            check_positive("scale_nm_per_v", s, "the write options")?;
            Ok(s)
        }
    }
}

fn out_err(e: std::io::Error) -> TraceError {
    TraceError::io("output", e)
}

/// Writes `samples` (nm) sampled at `rate_hz` to `writer` in `format`.
///
/// Fails without writing anything when the rate is not finite and > 0, a V output has no
/// valid scale, or a sample is non-finite (or overflows f32 for f32 output).
pub fn write<W: Write>(
    writer: W,
    samples: &[f64],
    rate_hz: f64,
    format: Format,
    opts: &WriteOptions,
) -> Result<(), TraceError> {
    if matches!(format, Format::Tdms | Format::Hdf5) {
        return Err(TraceError::UnknownFormat {
            name: "the output".to_string(),
            detail: format!("{format} is read, not written; write csv, f32, f64, npy or json"),
        });
    }
    check_positive("rate_hz", rate_hz, "the write call")?;
    let d = divisor(opts)?;
    let bad = match format {
        Format::F32 => samples.iter().position(|&x| !((x / d) as f32).is_finite()),
        _ => samples.iter().position(|&x| !(x / d).is_finite()),
    };
    if let Some(index) = bad {
        return Err(TraceError::NonFinite {
            what: "sample",
            index,
            line: None,
        });
    }
    let mut w = BufWriter::with_capacity(BUFFER, writer);
    match format {
        Format::Csv => write_csv(&mut w, samples, rate_hz, d, opts),
        Format::F32 => write_raw(&mut w, samples, d, |x, out| {
            out.extend_from_slice(&(x as f32).to_le_bytes())
        }),
        Format::F64 => write_raw(&mut w, samples, d, |x, out| {
            out.extend_from_slice(&x.to_le_bytes())
        }),
        Format::Npy => write_npy(&mut w, samples, d),
        Format::Json => write_json(&mut w, samples, rate_hz, d, opts),
        Format::Tdms | Format::Hdf5 => Ok(()),
    }
    .map_err(out_err)?;
    w.flush().map_err(out_err)
}

/// Writes to a file; the format is `format` or else the one its extension names.
pub fn write_path(
    path: &Path,
    samples: &[f64],
    rate_hz: f64,
    format: Option<Format>,
    opts: &WriteOptions,
) -> Result<(), TraceError> {
    let format = match format.or_else(|| format_from_extension(path)) {
        Some(f) => f,
        None => {
            return Err(TraceError::UnknownFormat {
                name: path.display().to_string(),
                detail: "the extension names no format (.csv .tsv .txt .dat .f32 .f64 .npy .json); give one"
                    .to_string(),
            });
        }
    };
    let file = File::create(path).map_err(|e| TraceError::io(path.display().to_string(), e))?;
    write(file, samples, rate_hz, format, opts).map_err(|e| match e {
        TraceError::Io { source, .. } => TraceError::io(path.display().to_string(), source),
        other => other,
    })
}

/// Writes several channels (nm) sampled at `rate_hz` as one CSV file: the metadata comments,
/// a header `t_s,<channel>_nm,...` (each name as [`write`] would head it alone), and one row
/// per sample. The channels must have one length.
pub fn write_csv_channels<W: Write>(
    writer: W,
    channels: &[(Option<&str>, &[f64])],
    rate_hz: f64,
) -> Result<(), TraceError> {
    check_positive("rate_hz", rate_hz, "the write call")?;
    let n = channels.first().map_or(0, |(_, s)| s.len());
    if channels.iter().any(|(_, s)| s.len() != n) {
        return Err(TraceError::LengthMismatch {
            first: "the first channel".into(),
            first_len: n,
            second: "another channel".into(),
            second_len: channels
                .iter()
                .map(|(_, s)| s.len())
                .find(|&l| l != n)
                .unwrap_or(n),
        });
    }
    let bad = channels
        .iter()
        .flat_map(|(_, s)| s.iter().enumerate())
        .find(|(_, x)| !x.is_finite());
    if let Some((index, _)) = bad {
        return Err(TraceError::NonFinite {
            what: "sample",
            index,
            line: None,
        });
    }
    let mut w = BufWriter::with_capacity(BUFFER, writer);
    let opts = WriteOptions::default();
    write_metadata(&mut w, rate_hz, &opts).map_err(out_err)?;
    let mut header = String::from("t_s");
    for (name, _) in channels {
        header.push_str(&format!(",{}_{}", channel_base(*name), Unit::Nm));
    }
    writeln!(w, "{header}").map_err(out_err)?;
    for i in 0..n {
        write!(w, "{:?}", i as f64 / rate_hz).map_err(out_err)?;
        for (_, s) in channels {
            write!(w, ",{:?}", s[i]).map_err(out_err)?;
        }
        writeln!(w).map_err(out_err)?;
    }
    w.flush().map_err(out_err)
}

fn write_metadata<W: Write>(w: &mut W, rate_hz: f64, opts: &WriteOptions) -> std::io::Result<()> {
    writeln!(w, "# rate_hz: {rate_hz:?}")?;
    writeln!(w, "# unit: {}", opts.unit)?;
    if let (Unit::V, Some(s)) = (opts.unit, opts.scale_nm_per_v) {
        writeln!(w, "# scale_nm_per_v: {s:?}")?;
    }
    Ok(())
}

fn write_csv<W: Write>(
    w: &mut W,
    samples: &[f64],
    rate_hz: f64,
    d: f64,
    opts: &WriteOptions,
) -> std::io::Result<()> {
    write_metadata(w, rate_hz, opts)?;
    let column = format!("{}_{}", channel_base(opts.channel.as_deref()), opts.unit);
    if opts.with_time_column {
        writeln!(w, "t_s,{column}")?;
        for (i, &x) in samples.iter().enumerate() {
            writeln!(w, "{:?},{:?}", i as f64 / rate_hz, x / d)?;
        }
    } else {
        writeln!(w, "{column}")?;
        for &x in samples {
            writeln!(w, "{:?}", x / d)?;
        }
    }
    Ok(())
}

/// The channel's name without its unit token (`z_nm` -> `z`, `x (um)` -> `x`, `QPD x` ->
/// `QPD x`), or `x` when there is none or the reader would take the name for something
/// else than the signal's header.
fn channel_base(channel: Option<&str>) -> &str {
    let Some(name) = channel.map(str::trim).filter(|n| !n.is_empty()) else {
        return "x";
    };
    let base = match split_last_token(name) {
        Some((_, token)) if token.parse::<Unit>().is_ok() => {
            let cut = name
                .trim_end_matches([')', ']'])
                .rfind(['_', ' ', '(', '[', '/'])
                .unwrap_or(name.len());
            name[..cut]
                .trim_end_matches(['_', ' ', '(', '[', '/'])
                .trim()
        }
        _ => name,
    };
    let lower = base.to_ascii_lowercase();
    let reserved = matches!(
        lower.as_str(),
        "" | "t" | "time" | "k" | "i" | "n" | "idx" | "index" | "sample"
    ) || split_last_token(base).is_some_and(|(b, _)| b == "t" || b == "time");
    let unsafe_char = base
        .chars()
        .any(|c| matches!(c, ',' | ';' | '\t' | '"' | '#' | '\n' | '\r'));
    if reserved || unsafe_char || base.parse::<f64>().is_ok() {
        "x"
    } else {
        base
    }
}

fn write_raw<W: Write>(
    w: &mut W,
    samples: &[f64],
    d: f64,
    encode: impl Fn(f64, &mut Vec<u8>),
) -> std::io::Result<()> {
    let mut chunk = Vec::with_capacity(BUFFER);
    for block in samples.chunks(BUFFER / 8) {
        chunk.clear();
        for &x in block {
            encode(x / d, &mut chunk);
        }
        w.write_all(&chunk)?;
    }
    Ok(())
}

fn write_npy<W: Write>(w: &mut W, samples: &[f64], d: f64) -> std::io::Result<()> {
    let mut npy = npyz::WriteOptions::<f64>::new()
        .default_dtype()
        .shape(&[samples.len() as u64])
        .writer(w)
        .begin_nd()?;
    for &x in samples {
        npy.push(&(x / d))?;
    }
    npy.finish()
}

fn write_json<W: Write>(
    w: &mut W,
    samples: &[f64],
    rate_hz: f64,
    d: f64,
    opts: &WriteOptions,
) -> std::io::Result<()> {
    write!(w, "{{\"rate_hz\":{rate_hz:?},\"unit\":\"{}\"", opts.unit)?;
    if let (Unit::V, Some(s)) = (opts.unit, opts.scale_nm_per_v) {
        write!(w, ",\"scale_nm_per_v\":{s:?}")?;
    }
    w.write_all(b",\"samples\":[")?;
    for (i, &x) in samples.iter().enumerate() {
        if i > 0 {
            w.write_all(b",")?;
        }
        write!(w, "{:?}", x / d)?;
    }
    w.write_all(b"]}\n")
}
