//! NumPy `.npy` (format versions 1.0-3.0, NEP 1) into a [`Trace`], through the `npyz` crate.
//!
//! Supported: dtypes f4, f8, i1, i2, i4, u1, u2, u4 in either byte order (all convert to
//! f64 exactly; i8/u8 would not, and are refused with the others: f2, complex, bool, strings,
//! datetimes, structured and object arrays). Shapes: `(n,)`; `(n, 1)` and `(1, n)` read as
//! one dimension; `(rows, cols)` in C or Fortran order with the signal column chosen by a
//! 0-based `column` index (npy columns have no names), and optionally a `time_column` index
//! whose uniformity is checked as in [`timebase`](super::timebase) (no print quantum: the
//! values are binary). 0-D and 3-D or higher arrays are refused. The file carries no rate or
//! unit: those come from the options or the time column.
//!
//! The header's element count is not trusted for the reservation (a few bytes can claim a
//! petabyte): it is capped by the input size when known, else by 2^20 samples. A file whose
//! data ends early is a `Truncated` error saying how many elements arrived. O(bytes) time,
//! O(samples) memory: only the selected column is kept.

use std::io::{self, BufRead};

use npyz::{DType, NpyFile, NpyHeader, Order, TypeChar};

use super::error::TraceError;
use super::limits;
use super::meta::{self, FileMeta, UNTRUSTED_RESERVE};
use super::options::{ColumnSelector, ReadOptions};
use super::timebase::TimeAxis;
use super::{Format, Source, Trace};

/// Which rows and columns to take from the array.
struct Plan {
    rows: u64,
    cols: u64,
    order: Order,
    signal: u64,
    time: Option<u64>,
}

fn header_error(e: io::Error, place: &str) -> TraceError {
    match e.kind() {
        io::ErrorKind::InvalidData => TraceError::BadNpy {
            // The parser's message may quote the header, which the file controls.
            detail: limits::bounded(&e.to_string()),
        },
        io::ErrorKind::UnexpectedEof => TraceError::Truncated {
            format: "npy",
            detail: "the input ends inside the header".to_string(),
        },
        _ => TraceError::io(place, e),
    }
}

fn shape_text(shape: &[u64]) -> String {
    let parts: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

fn pick_index(sel: &ColumnSelector, cols: u64, what: &str) -> Result<u64, TraceError> {
    match sel {
        ColumnSelector::Index(i) if (*i as u64) < cols => Ok(*i as u64),
        ColumnSelector::Index(i) => Err(TraceError::UnknownColumn {
            requested: format!("index {i}"),
            available: format!("the array has columns 0..={}", cols - 1),
        }),
        ColumnSelector::Name(n) => Err(TraceError::UnknownColumn {
            requested: format!("{n:?}"),
            available: format!(
                "npy columns have no names; choose the {what} by its 0-based index, 0..={}",
                cols - 1
            ),
        }),
    }
}

fn plan(header: &NpyHeader, opts: &ReadOptions) -> Result<Plan, TraceError> {
    let shape = header.shape();
    let (rows, cols) = match *shape {
        [n] => (n, 1),
        [r, 1] => (r, 1),
        [1, c] => (c, 1),
        [r, c] => (r, c),
        _ => {
            return Err(TraceError::UnsupportedNpy {
                what: "shape",
                detail: format!(
                    "{} has {} dimensions; supported are (n,) and (rows, cols)",
                    shape_text(shape),
                    shape.len()
                ),
            });
        }
    };
    // A (1, n) row vector is read like (n,): its storage order is the same either way.
    let order = if cols == 1 { Order::C } else { header.order() };
    let time = match &opts.time_column {
        Some(sel) => Some(pick_index(sel, cols, "time column")?),
        None => None,
    };
    let signal = match &opts.column {
        Some(sel) => pick_index(sel, cols, "column")?,
        None if cols == 1 => 0,
        None if cols == 2 && time.is_some() => 1 - time.unwrap_or(0),
        None => {
            return Err(TraceError::AmbiguousColumn {
                count: cols as usize,
                candidates: format!("a {} array has columns 0..={}", shape_text(shape), cols - 1),
            });
        }
    };
    if Some(signal) == time {
        return Err(TraceError::ColumnClash {
            column: signal.to_string(),
        });
    }
    Ok(Plan {
        rows,
        cols,
        order,
        signal,
        time,
    })
}

/// The number of columns of a `.npy` array (1 for `(n,)`, `(n, 1)` and `(1, n)`), from its
/// header only.
pub(crate) fn column_count<R: BufRead>(mut reader: R) -> Result<u64, TraceError> {
    let header = NpyHeader::from_reader(&mut reader).map_err(|e| header_error(e, "input"))?;
    let probe = ReadOptions {
        column: Some(ColumnSelector::Index(0)),
        ..ReadOptions::default()
    };
    Ok(plan(&header, &probe)?.cols)
}

/// Reads a `.npy` stream.
pub(crate) fn read_npy<R: BufRead>(
    mut reader: R,
    opts: &ReadOptions,
    name: Option<String>,
) -> Result<Trace, TraceError> {
    let place = name.clone().unwrap_or_else(|| "input".into());
    let header = NpyHeader::from_reader(&mut reader).map_err(|e| header_error(e, &place))?;
    let plan = plan(&header, opts)?;
    let resolved = meta::resolve(&FileMeta::default(), opts)?;
    let dtype = header.dtype();
    let ts = match &dtype {
        DType::Plain(ts) => ts.clone(),
        other => {
            return Err(TraceError::UnsupportedNpy {
                what: "dtype",
                detail: format!(
                    "{} (a structured or sub-array dtype); {SUPPORTED}",
                    other.descr()
                ),
            });
        }
    };
    let file = NpyFile::with_header(header, reader);
    let item_size = (ts.size_field() as u64).max(1);
    let mut out = Collect::new(&plan, item_size, opts);
    let result = match (ts.type_char(), ts.size_field()) {
        (TypeChar::Float, 8) => out.run::<f64, _>(file, &plan, resolved.factor_to_nm),
        (TypeChar::Float, 4) => out.run::<f32, _>(file, &plan, resolved.factor_to_nm),
        (TypeChar::Int, 4) => out.run::<i32, _>(file, &plan, resolved.factor_to_nm),
        (TypeChar::Int, 2) => out.run::<i16, _>(file, &plan, resolved.factor_to_nm),
        (TypeChar::Int, 1) => out.run::<i8, _>(file, &plan, resolved.factor_to_nm),
        (TypeChar::Uint, 4) => out.run::<u32, _>(file, &plan, resolved.factor_to_nm),
        (TypeChar::Uint, 2) => out.run::<u16, _>(file, &plan, resolved.factor_to_nm),
        (TypeChar::Uint, 1) => out.run::<u8, _>(file, &plan, resolved.factor_to_nm),
        _ => {
            return Err(TraceError::UnsupportedNpy {
                what: "dtype",
                detail: format!("{}; {SUPPORTED}", limits::shorten(&dtype.descr())),
            });
        }
    };
    result.map_err(|e| match e {
        TraceError::Io { source, .. } => TraceError::io(place.clone(), source),
        other => other,
    })?;
    let Collect { mut samples, axis } = out;
    meta::trim_capacity(&mut samples);

    let estimate = match &axis {
        Some(a) => a.finish()?,
        None => None,
    };
    let rate_hz = match (&resolved.rate, estimate) {
        (Some(stated), Some(est)) => {
            if (stated.value / est.rate_hz - 1.0).abs() > est.rel_tol + 1e-9 {
                return Err(TraceError::RateConflict {
                    stated_hz: stated.value,
                    stated_place: stated.place.clone(),
                    found_hz: est.rate_hz,
                    found_place: format!("the time column {}", plan.time.unwrap_or(0)),
                });
            }
            stated.value
        }
        (Some(stated), None) => stated.value,
        (None, Some(est)) => est.rate_hz,
        (None, None) => {
            return Err(TraceError::MissingRate {
                detail:
                    "npy data carries no rate; give rate_hz (or a time_column index of a 2-D array)"
                        .to_string(),
            });
        }
    };
    let source = Source {
        format: Some(Format::Npy),
        column: (plan.cols > 1).then(|| plan.signal.to_string()),
        name,
    };
    meta::finish_trace(samples, rate_hz, &resolved, source, opts, || {
        "the array has no elements".to_string()
    })
}

const SUPPORTED: &str = "supported dtypes are f4, f8, i1, i2, i4, u1, u2, u4 (either byte order)";

/// The selected column (and time column) accumulated in row order.
struct Collect {
    samples: Vec<f64>,
    axis: Option<TimeAxis>,
}

impl Collect {
    fn new(plan: &Plan, item_size: u64, opts: &ReadOptions) -> Self {
        let rows_that_fit = opts.size_hint_bytes.map_or(UNTRUSTED_RESERVE as u64, |b| {
            b / (plan.cols.max(1) * item_size)
        });
        let reserve = plan.rows.min(rows_that_fit).min(usize::MAX as u64) as usize;
        Collect {
            samples: Vec::with_capacity(reserve),
            axis: plan.time.map(|t| TimeAxis::new(t.to_string(), 1.0, "row")),
        }
    }

    fn run<T, R>(&mut self, file: NpyFile<R>, plan: &Plan, factor: f64) -> Result<(), TraceError>
    where
        T: npyz::Deserialize + Into<f64>,
        R: io::Read,
    {
        let total = plan.rows * plan.cols;
        let data = file.data::<T>().map_err(|e| TraceError::UnsupportedNpy {
            what: "dtype",
            detail: limits::bounded(&e.to_string()),
        })?;
        // Walk storage order, tracking (row, col) incrementally: C order runs along rows
        // (col fastest), Fortran order along columns (row fastest).
        let (mut row, mut col) = (0u64, 0u64);
        for (k, item) in data.enumerate() {
            let value: f64 = match item {
                Ok(v) => v.into(),
                Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => {
                    return Err(TraceError::Truncated {
                        format: "npy",
                        detail: format!(
                            "the header declares {total} elements, the data ends after {k}"
                        ),
                    });
                }
                Err(e) => return Err(TraceError::io("input", e)),
            };
            if col == plan.signal {
                let nm = value * factor;
                if !limits::sample_in_range(nm) {
                    return Err(limits::sample_error(nm, row as usize, None));
                }
                self.samples.push(nm);
            } else if Some(col) == plan.time
                && let Some(axis) = self.axis.as_mut()
            {
                axis.push(value, None, row as usize, None)?;
            }
            match plan.order {
                Order::C => {
                    col += 1;
                    if col == plan.cols {
                        col = 0;
                        row += 1;
                    }
                }
                Order::Fortran => {
                    row += 1;
                    if row == plan.rows {
                        row = 0;
                        col += 1;
                    }
                }
            }
        }
        Ok(())
    }
}
