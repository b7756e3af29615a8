//! Delimited text (CSV, TSV, whitespace columns) into a [`Trace`].
//!
//! The layout rules, in reading order:
//! - Lines end in `\n` or `\r\n`; a UTF-8 byte-order mark is skipped. `#` starts a comment,
//!   on its own line or after data. Blank lines are skipped. Line numbers in messages count
//!   every physical line, from 1.
//! - Comment lines before the first row may carry metadata as `# key: value` or
//!   `# key = value` with the keys `rate_hz`, `unit` and `scale_nm_per_v` (what
//!   [`write`](super::write) puts there). They merge with the options by the rule in
//!   [`meta`](super::meta): options fill gaps, conflicts are errors.
//! - The first non-comment line is a header when none of its cells parses as a number.
//!   Without one, the last comment line before the first row is used as the header when it
//!   has as many cells as the rows and none numeric (NumPy's `savetxt(header=...)` writes
//!   `# t_s,z_nm`).
//! - The separator is detected from the first data row: tab if it has one, else `;`, else `,`,
//!   else runs of whitespace. Cells are trimmed, and surrounding double quotes removed
//!   (quoted separators are not supported). Every row must have the same number of cells.
//! - The time column is `time_column`, or else the first header named `t` or `time`, bare
//!   or with a unit token: `t_s`, `time_s`, `t (s)`, `time [ms]`, `t_us`, ... (units s, ms,
//!   us; an explicit `time_column` is read in seconds unless its name carries one of these
//!   units). Its uniformity is checked as in [`timebase`](super::timebase).
//! - The signal column is `column`; otherwise the single column of a one-column file (which
//!   then has no time column unless `time_column` says so), or the only column that is
//!   neither the time column nor an index column (headers `k`, `i`, `n`, `idx`, `index`,
//!   `sample`, or an empty name as pandas writes for its index). With several candidates the
//!   read fails and lists them, because picking one silently (say the last) would analyse
//!   the wrong signal in files like the reference `k,t_s,z_nm,x_nm`.
//! - The unit is the options', or what a `# unit:` comment or the signal header's last token
//!   (`z_nm`, `x (um)`, `v_V`) says; all stated ones must agree.
//!
//! - Limits ([`limits`](super::limits)): a line is at most 1 MiB (`MAX_LINE_BYTES`, without
//!   its line ending) and a row at most 1024 cells (`MAX_COLUMNS`); the read fails at the
//!   first line beyond either, before buffering more of it. The header must be UTF-8 (an
//!   error names its line and column); a commented header that is not is left as a comment.
//!   Samples beyond 1e50 nm in magnitude are refused.
//!
//! Streaming: lines are found with `memchr` in the reader's own buffer (only a line split
//! across two fills is copied, at most `MAX_LINE_BYTES` of it), only the selected cells are
//! parsed (fast-float2, correctly rounded like `str::parse`; a one-column row that parses
//! whole once trimmed is taken without splitting it into cells), and the samples vector,
//! reserved from the input size when known, is the only allocation that grows. O(bytes) time,
//! O(samples + MAX_LINE_BYTES) memory.

use std::io::BufRead;

use super::error::TraceError;
use super::limits::{self, MAX_COLUMNS, MAX_LINE_BYTES, MAX_QUOTED_CHARS, shorten};
use super::meta::{self, FileMeta, Resolved};
use super::options::{ColumnSelector, ReadOptions};
use super::timebase::{self, TimeAxis};
use super::{Format, Source, Trace};

/// How the cells of a row are separated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sep {
    Byte(u8),
    Whitespace,
}

impl Sep {
    fn detect(line: &[u8]) -> Sep {
        for b in [b'\t', b';', b','] {
            if line.contains(&b) {
                return Sep::Byte(b);
            }
        }
        Sep::Whitespace
    }
}

/// Number of cells [`cells`] would give, without collecting them.
fn cell_count(line: &[u8], sep: Sep) -> usize {
    match sep {
        Sep::Byte(c) => memchr::memchr_iter(c, line).count() + 1,
        Sep::Whitespace => line
            .split(|b| b.is_ascii_whitespace())
            .filter(|c| !c.is_empty())
            .count(),
    }
}

/// Cells of a line, trimmed and unquoted.
fn cells(line: &[u8], sep: Sep) -> Vec<&[u8]> {
    match sep {
        Sep::Byte(c) => line.split(move |b| *b == c).map(clean).collect(),
        Sep::Whitespace => line
            .split(|b| b.is_ascii_whitespace())
            .filter(|c| !c.is_empty())
            .map(clean)
            .collect(),
    }
}

/// Trims ASCII whitespace and one pair of surrounding double quotes.
fn clean(cell: &[u8]) -> &[u8] {
    let cell = cell.trim_ascii();
    if cell.len() >= 2 && cell[0] == b'"' && cell[cell.len() - 1] == b'"' {
        cell[1..cell.len() - 1].trim_ascii()
    } else {
        cell
    }
}

/// A number in Rust's float syntax (which accepts `inf` and `nan`, rejected later as
/// non-finite). fast-float2 parses bytes directly, about 1.6 times faster than `str::parse`
/// (measured on 17-digit values), and rounds correctly like it.
fn parse_number(cell: &[u8]) -> Option<f64> {
    fast_float2::parse::<f64, _>(cell).ok()
}

/// Removes the line ending and a trailing comment.
fn content(line: &[u8]) -> &[u8] {
    let line = match line.iter().position(|&b| b == b'#') {
        Some(p) => &line[..p],
        None => line,
    };
    line.trim_ascii()
}

fn quoted(cell: &[u8]) -> String {
    // Only the head is decoded (a cell can be as long as a line): one more character than
    // is quoted, of at most 4 bytes each, so that a longer cell still ends in "...".
    let head = &cell[..cell.len().min(4 * (MAX_QUOTED_CHARS + 1))];
    shorten(&String::from_utf8_lossy(head))
}

fn non_numeric(line: usize, column: usize, cell: &[u8]) -> TraceError {
    let text = quoted(cell);
    let hint = if text.contains(',') && text.replace(',', ".").parse::<f64>().is_ok() {
        "; this looks like a decimal comma: write decimals with '.'".to_string()
    } else if text.is_empty() {
        "; the cell is empty".to_string()
    } else {
        String::new()
    };
    TraceError::NonNumeric {
        line,
        column,
        text,
        hint,
    }
}

/// A header name that marks a time column, with the factor from its unit to seconds.
fn time_name(name: &str) -> Option<f64> {
    let lower = name.trim().to_lowercase();
    if lower == "t" || lower == "time" {
        return Some(1.0);
    }
    let (base, token) = meta::split_last_token(&lower)?;
    if base != "t" && base != "time" {
        return None;
    }
    time_unit(&token)
}

/// Seconds per unit of a time unit token.
fn time_unit(token: &str) -> Option<f64> {
    match token {
        "s" | "sec" | "secs" | "seconds" => Some(1.0),
        "ms" => Some(1e-3),
        "us" | "µs" | "μs" => Some(1e-6),
        _ => None,
    }
}

/// The seconds factor for an explicitly chosen time column: from its unit token if it has
/// one we know, else seconds.
fn explicit_time_scale(name: Option<&str>) -> f64 {
    name.and_then(|n| meta::last_token(n).and_then(|t| time_unit(&t)))
        .unwrap_or(1.0)
}

fn is_index_name(name: &str) -> bool {
    matches!(
        name.trim().to_lowercase().as_str(),
        "" | "k" | "i" | "n" | "idx" | "index" | "sample" | "sample_index" | "unnamed: 0"
    )
}

/// Header names, if any, with the line they came from.
struct Header {
    names: Vec<String>,
    /// The header line without comment, to be split again with the data row's separator.
    text: Vec<u8>,
    line: usize,
    from_comment: bool,
}

/// The cells of a header as names; the error is the 1-based column of the first cell that is
/// not UTF-8.
fn header_names(cells: &[&[u8]]) -> Result<Vec<String>, usize> {
    cells
        .iter()
        .enumerate()
        .map(|(i, c)| {
            std::str::from_utf8(c)
                .map(str::to_string)
                .map_err(|_| i + 1)
        })
        .collect()
}

/// A `# key: value` metadata comment.
fn metadata_comment(text: &str) -> Option<(String, &str)> {
    let body = text.trim_start_matches('#').trim();
    let cut = body.find([':', '='])?;
    let key = body[..cut].trim().to_lowercase();
    let value = body[cut + 1..].trim();
    matches!(key.as_str(), "rate_hz" | "unit" | "scale_nm_per_v").then_some((key, value))
}

fn apply_metadata(
    meta: &mut FileMeta,
    key: &str,
    value: &str,
    line: usize,
) -> Result<(), TraceError> {
    let place = format!("the comment on line {line}");
    match key {
        "unit" => {
            let unit = value.parse().map_err(|_| TraceError::UnknownUnit {
                text: shorten(value),
                place: place.clone(),
            })?;
            meta.set_unit(unit, place)
        }
        _ => {
            let what = if key == "rate_hz" {
                "rate_hz"
            } else {
                "scale_nm_per_v"
            };
            let v = value.parse::<f64>().map_err(|_| TraceError::InvalidValue {
                what,
                value: f64::NAN,
                place: format!("{place}: {:?} is not a number", shorten(value)),
            })?;
            if key == "rate_hz" {
                meta.set_rate(v, place)
            } else {
                meta.set_scale(v, place)
            }
        }
    }
}

/// Which cells to take from each row.
struct Layout {
    sep: Sep,
    ncols: usize,
    reference_line: usize,
    signal: usize,
    signal_name: String,
    time: Option<usize>,
}

fn available(header: Option<&Header>, ncols: usize) -> String {
    match header {
        Some(h) => format!(
            "available: {}",
            limits::join_bounded(h.names.iter().map(String::as_str))
        ),
        None => format!(
            "the file has no header; choose a column by its 0-based index, 0..={}",
            ncols.saturating_sub(1)
        ),
    }
}

fn find_column(
    sel: &ColumnSelector,
    header: Option<&Header>,
    ncols: usize,
) -> Result<usize, TraceError> {
    let unknown = || TraceError::UnknownColumn {
        requested: match sel {
            ColumnSelector::Name(n) => format!("{:?}", shorten(n)),
            ColumnSelector::Index(i) => format!("index {i}"),
        },
        available: available(header, ncols),
    };
    match sel {
        ColumnSelector::Index(i) if *i < ncols => Ok(*i),
        ColumnSelector::Index(_) => Err(unknown()),
        ColumnSelector::Name(name) => {
            let h = header.ok_or_else(unknown)?;
            let want = name.trim();
            if let Some(i) = h.names.iter().position(|n| n == want) {
                return Ok(i);
            }
            let folded: Vec<usize> = (0..h.names.len())
                .filter(|&i| h.names[i].eq_ignore_ascii_case(want))
                .collect();
            match folded.as_slice() {
                [i] => Ok(*i),
                _ => Err(unknown()),
            }
        }
    }
}

fn column_label(header: Option<&Header>, i: usize) -> String {
    match header {
        Some(h) => h.names[i].clone(),
        None => i.to_string(),
    }
}

/// Decides the columns once the header and first row are known.
fn layout(
    opts: &ReadOptions,
    header: Option<&Header>,
    sep: Sep,
    ncols: usize,
    first_row_line: usize,
    meta: &mut FileMeta,
) -> Result<(Layout, Option<TimeAxis>), TraceError> {
    let names = header.map(|h| h.names.as_slice());
    let time = match &opts.time_column {
        Some(sel) => {
            let i = find_column(sel, header, ncols)?;
            Some((i, explicit_time_scale(names.map(|n| n[i].as_str()))))
        }
        None if ncols == 1 => None,
        None => names.and_then(|n| {
            n.iter()
                .enumerate()
                .find_map(|(i, name)| time_name(name).map(|s| (i, s)))
        }),
    };
    let time_idx = time.map(|(i, _)| i);

    let signal = match &opts.column {
        Some(sel) => find_column(sel, header, ncols)?,
        None => {
            let candidates: Vec<usize> = if ncols == 1 {
                vec![0]
            } else {
                (0..ncols)
                    .filter(|&i| Some(i) != time_idx)
                    .filter(|&i| names.is_none_or(|n| !is_index_name(&n[i])))
                    .collect()
            };
            match candidates.as_slice() {
                [i] => *i,
                [] => {
                    return Err(TraceError::AmbiguousColumn {
                        count: 0,
                        candidates: format!(
                            "none besides time/index columns; {}",
                            available(header, ncols)
                        ),
                    });
                }
                many => {
                    let labels: Vec<String> =
                        many.iter().map(|&i| column_label(header, i)).collect();
                    return Err(TraceError::AmbiguousColumn {
                        count: many.len(),
                        candidates: limits::join_bounded(labels.iter().map(String::as_str)),
                    });
                }
            }
        }
    };
    if Some(signal) == time_idx {
        return Err(TraceError::ColumnClash {
            column: shorten(&column_label(header, signal)),
        });
    }
    let signal_name = column_label(header, signal);
    if let Some(h) = header
        && let Some(unit) = meta::unit_from_name(&h.names[signal])
    {
        let what = if h.from_comment {
            "commented header"
        } else {
            "header"
        };
        meta.set_unit(
            unit,
            format!(
                "the {what} {:?} on line {}",
                shorten(&h.names[signal]),
                h.line
            ),
        )?;
    }
    // The axis keeps the name for messages only.
    let axis =
        time.map(|(i, scale)| TimeAxis::new(shorten(&column_label(header, i)), scale, "line"));
    Ok((
        Layout {
            sep,
            ncols,
            reference_line: header.map_or(first_row_line, |h| h.line),
            signal,
            signal_name,
            time: time_idx,
        },
        axis,
    ))
}

/// The cells one row contributes.
struct Row<'a> {
    signal: &'a [u8],
    time: Option<&'a [u8]>,
}

/// Collects the wanted cells while a row is walked, and counts them all.
struct Picker<'a> {
    signal_idx: usize,
    time_idx: usize,
    signal: Option<&'a [u8]>,
    time: Option<&'a [u8]>,
    count: usize,
}

impl<'a> Picker<'a> {
    fn new(lay: &Layout) -> Self {
        Picker {
            signal_idx: lay.signal,
            time_idx: lay.time.unwrap_or(usize::MAX),
            signal: None,
            time: None,
            count: 0,
        }
    }

    #[inline]
    fn cell(&mut self, cell: &'a [u8]) {
        if self.count == self.signal_idx {
            self.signal = Some(cell);
        } else if self.count == self.time_idx {
            self.time = Some(cell);
        }
        self.count += 1;
    }
}

/// Walks a row once, stopping at a `#` comment: picks the signal and time cells and checks
/// the cell count. `Ok(None)` for a row that is blank once the comment is cut.
fn split_row<'a>(
    line: &'a [u8],
    lay: &Layout,
    line_no: usize,
) -> Result<Option<Row<'a>>, TraceError> {
    let mut p = Picker::new(lay);
    match lay.sep {
        Sep::Byte(sep) => {
            let mut start = 0;
            let mut end = line.len();
            for i in memchr::memchr2_iter(sep, b'#', line) {
                if line[i] == b'#' {
                    end = i;
                    break;
                }
                p.cell(&line[start..i]);
                start = i + 1;
            }
            let last = &line[start..end];
            if p.count == 0 && last.trim_ascii().is_empty() {
                return Ok(None);
            }
            p.cell(last);
        }
        Sep::Whitespace => {
            let mut start = None;
            for (i, &b) in line.iter().enumerate() {
                if b == b'#' {
                    if let Some(s) = start.take() {
                        p.cell(&line[s..i]);
                    }
                    break;
                }
                if b.is_ascii_whitespace() {
                    if let Some(s) = start.take() {
                        p.cell(&line[s..i]);
                    }
                } else if start.is_none() {
                    start = Some(i);
                }
            }
            if let Some(s) = start {
                p.cell(&line[s..]);
            }
            if p.count == 0 {
                return Ok(None);
            }
        }
    }
    match p.signal {
        Some(signal) if p.count == lay.ncols => Ok(Some(Row {
            signal: clean(signal),
            time: p.time.map(clean),
        })),
        _ => Err(TraceError::RaggedRow {
            line: line_no,
            found: p.count,
            expected: lay.ncols,
            reference_line: lay.reference_line,
        }),
    }
}

/// State of the pass over the data rows.
struct Rows {
    lay: Layout,
    axis: Option<TimeAxis>,
    resolved: Resolved,
    samples: Vec<f64>,
}

impl Rows {
    /// Adds one data row (the raw line, comments and line ending included).
    fn push(&mut self, line: &[u8], line_no: usize) -> Result<(), TraceError> {
        // A one-column row that is a number once trimmed has exactly one cell, no comment
        // and no quotes; any other row (and every error) takes the general path below.
        if self.lay.ncols == 1
            && let Ok(value) = fast_float2::parse::<f64, _>(line.trim_ascii())
        {
            return self.push_sample(value, line_no);
        }
        let Some(row) = split_row(line, &self.lay, line_no)? else {
            return Ok(());
        };
        let value = parse_number(row.signal)
            .ok_or_else(|| non_numeric(line_no, self.lay.signal + 1, row.signal))?;
        let nm = self.to_nm(value, line_no)?;
        if let (Some(axis), Some(cell)) = (self.axis.as_mut(), row.time) {
            let col = self.lay.time.map_or(0, |t| t + 1);
            let t = parse_number(cell).ok_or_else(|| non_numeric(line_no, col, cell))?;
            axis.push(t, Some(timebase::decimals(cell)), line_no, Some(line_no))?;
        }
        self.samples.push(nm);
        Ok(())
    }

    /// Converts one parsed signal value to nm and appends it.
    #[inline]
    fn push_sample(&mut self, value: f64, line_no: usize) -> Result<(), TraceError> {
        let nm = self.to_nm(value, line_no)?;
        self.samples.push(nm);
        Ok(())
    }

    /// The value in nm; an error if that is not finite.
    #[inline]
    fn to_nm(&self, value: f64, line_no: usize) -> Result<f64, TraceError> {
        let nm = value * self.resolved.factor_to_nm;
        if !limits::sample_in_range(nm) {
            return Err(limits::sample_error(nm, self.samples.len(), Some(line_no)));
        }
        Ok(nm)
    }
}

/// Feeds every line (without its `\n`) and the input offset after it to `f`, scanning the
/// reader's own buffer with `memchr`; only a line split across two buffer fills is copied.
/// A line longer than [`MAX_LINE_BYTES`] fails as soon as that much of it is seen, so at most
/// that much is ever copied. `f` returns whether to go on. Returns the number of lines.
fn for_each_line<R: BufRead>(
    reader: &mut R,
    place: &str,
    mut f: impl FnMut(&[u8], u64) -> Result<bool, TraceError>,
) -> Result<usize, TraceError> {
    let mut carry: Vec<u8> = Vec::new();
    let mut offset = 0u64;
    let mut lines = 0usize;
    loop {
        let chunk = match reader.fill_buf() {
            Ok(c) => c,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(TraceError::io(place, e)),
        };
        if chunk.is_empty() {
            break;
        }
        let len = chunk.len();
        let mut start = 0;
        for end in memchr::memchr_iter(b'\n', chunk) {
            offset += (end + 1 - start) as u64;
            lines += 1;
            if carry.len() + (end - start) > MAX_LINE_BYTES {
                return Err(line_too_long(lines));
            }
            let go_on = if carry.is_empty() {
                f(&chunk[start..end], offset)?
            } else {
                carry.extend_from_slice(&chunk[start..end]);
                let go_on = f(&carry, offset)?;
                carry.clear();
                go_on
            };
            if !go_on {
                return Ok(lines);
            }
            start = end + 1;
        }
        if carry.len() + (len - start) > MAX_LINE_BYTES {
            return Err(line_too_long(lines + 1));
        }
        carry.extend_from_slice(&chunk[start..]);
        offset += (len - start) as u64;
        reader.consume(len);
    }
    if !carry.is_empty() {
        lines += 1;
        f(&carry, offset)?;
    }
    Ok(lines)
}

fn line_too_long(line: usize) -> TraceError {
    TraceError::LineTooLong {
        line,
        limit: MAX_LINE_BYTES,
    }
}

/// What is known before the first data row.
#[derive(Default)]
struct Preamble {
    meta: FileMeta,
    header: Option<Header>,
    last_comment: Option<(usize, Vec<u8>)>,
}

/// The first data row as the preamble sees it: its separator, cell count and which of its
/// cells are numbers (the header, if any, is in the preamble).
struct FirstRow {
    sep: Sep,
    ncols: usize,
    numeric: Vec<bool>,
}

impl Preamble {
    /// Takes one line before the data; returns the row state once `raw` is the first data row.
    fn line(
        &mut self,
        raw: &[u8],
        line_no: usize,
        offset: u64,
        opts: &ReadOptions,
    ) -> Result<Option<Rows>, TraceError> {
        let Some(first) = self.first_row(raw, line_no)? else {
            return Ok(None);
        };
        let (lay, axis) = layout(
            opts,
            self.header.as_ref(),
            first.sep,
            first.ncols,
            line_no,
            &mut self.meta,
        )?;
        let resolved = meta::resolve(&self.meta, opts)?;
        let mut samples = Vec::new();
        if let Some(total) = opts.size_hint_bytes {
            // Rows like this one fill the rest of the input; 1/8 spare covers longer rows.
            let remaining = total.saturating_sub(offset) as usize;
            let estimate = remaining / (raw.len() + 1) + 1;
            samples.reserve(estimate + estimate / 8);
        }
        let mut state = Rows {
            lay,
            axis,
            resolved,
            samples,
        };
        state.push(raw, line_no)?;
        Ok(Some(state))
    }

    /// Takes one line before the data (a comment, a blank line, the header); once `raw` is
    /// the first data row, fixes the header's names and returns what the row says.
    fn first_row(&mut self, raw: &[u8], line_no: usize) -> Result<Option<FirstRow>, TraceError> {
        let trimmed = raw.trim_ascii();
        if trimmed.is_empty() {
            return Ok(None);
        }
        if trimmed[0] == b'#' {
            let text = String::from_utf8_lossy(trimmed);
            match metadata_comment(&text) {
                Some((key, value)) => apply_metadata(&mut self.meta, &key, value, line_no)?,
                None => self.last_comment = Some((line_no, trimmed.to_vec())),
            }
            return Ok(None);
        }
        let line = content(raw);
        let sep = Sep::detect(line);
        if cell_count(line, sep) > MAX_COLUMNS {
            return Err(TraceError::TooManyColumns {
                line: line_no,
                limit: MAX_COLUMNS,
            });
        }
        let own_cells = cells(line, sep);
        let numeric: Vec<bool> = own_cells
            .iter()
            .map(|c| parse_number(c).is_some())
            .collect();
        if self.header.is_none() && !numeric.contains(&true) {
            self.header = Some(Header {
                names: Vec::new(),
                text: line.to_vec(),
                line: line_no,
                from_comment: false,
            });
            return Ok(None);
        }

        // The first data row: it fixes the separator and the column count.
        let ncols = own_cells.len();
        if let Some(h) = self.header.as_mut() {
            let names =
                header_names(&cells(&h.text, sep)).map_err(|column| TraceError::InvalidUtf8 {
                    line: h.line,
                    column,
                })?;
            if names.len() != ncols {
                return Err(TraceError::RaggedRow {
                    line: h.line,
                    found: names.len(),
                    expected: ncols,
                    reference_line: line_no,
                });
            }
            h.names = names;
        } else if let Some((cline, text)) = &self.last_comment {
            let body = strip_comment_mark(text);
            let cand = cells(body, sep);
            // A comment that is not UTF-8 is no header: comments may be in any encoding.
            if cand.len() == ncols
                && cand.iter().all(|c| parse_number(c).is_none())
                && let Ok(names) = header_names(&cand)
            {
                self.header = Some(Header {
                    names,
                    text: body.to_vec(),
                    line: *cline,
                    from_comment: true,
                });
            }
        }
        Ok(Some(FirstRow {
            sep,
            ncols,
            numeric,
        }))
    }
}

/// The data columns of delimited text, as (label, 0-based index) in file order: every column
/// whose first data cell is a number, except the time column (`time_column`, else a header
/// named like one, see the module doc) and index columns (headers `k`, `i`, `idx`, ...). The
/// label is the header name, or the index as text without a header. Only the lines up to the
/// first data row are read.
pub(crate) fn data_columns<R: BufRead>(
    mut reader: R,
    opts: &ReadOptions,
) -> Result<Vec<(String, usize)>, TraceError> {
    let mut pre = Preamble::default();
    let mut found: Option<FirstRow> = None;
    let mut line_no = 0usize;
    for_each_line(&mut reader, "input", |raw, _| {
        line_no += 1;
        let raw = if line_no == 1 {
            raw.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(raw)
        } else {
            raw
        };
        found = pre.first_row(raw, line_no)?;
        Ok(found.is_none())
    })?;
    let Some(first) = found else {
        return Err(TraceError::Empty {
            detail: "no data rows".to_string(),
        });
    };
    let header = pre.header.as_ref();
    let names = header.map(|h| h.names.as_slice());
    if first.ncols == 1 {
        return Ok(vec![(column_label(header, 0), 0)]);
    }
    let time = match &opts.time_column {
        Some(sel) => Some(find_column(sel, header, first.ncols)?),
        None => names.and_then(|n| n.iter().position(|name| time_name(name).is_some())),
    };
    Ok((0..first.ncols)
        .filter(|&i| Some(i) != time && first.numeric[i])
        .filter(|&i| names.is_none_or(|n| !is_index_name(&n[i])))
        .map(|i| (column_label(header, i), i))
        .collect())
}

/// A comment line without its leading `#` marks and surrounding whitespace.
fn strip_comment_mark(line: &[u8]) -> &[u8] {
    let start = line.iter().position(|&b| b != b'#').unwrap_or(line.len());
    line[start..].trim_ascii()
}

/// Reads delimited text; see the module doc for the rules.
pub(crate) fn read_csv<R: BufRead>(
    mut reader: R,
    opts: &ReadOptions,
    name: Option<String>,
) -> Result<Trace, TraceError> {
    let place = name.clone().unwrap_or_else(|| "input".into());
    let mut pre = Preamble::default();
    let mut rows: Option<Rows> = None;
    let mut line_no = 0usize;
    for_each_line(&mut reader, &place, |raw, offset| {
        line_no += 1;
        if let Some(state) = rows.as_mut() {
            state.push(raw, line_no)?;
            return Ok(true);
        }
        let raw = if line_no == 1 {
            raw.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(raw)
        } else {
            raw
        };
        rows = pre.line(raw, line_no, offset, opts)?;
        Ok(true)
    })?;
    let header = pre.header;

    let Some(mut state) = rows else {
        let detail = match &header {
            Some(h) => format!("no data rows after the header on line {}", h.line),
            None if line_no == 0 => "no lines".to_string(),
            None => format!("no data rows in {line_no} lines (only comments or blank lines)"),
        };
        return Err(TraceError::Empty { detail });
    };
    meta::trim_capacity(&mut state.samples);
    // Counting first: "3 samples, need 20" says more than a rate problem on a 3-line file.
    meta::check_count(state.samples.len(), opts, String::new)?;

    let estimate = match &state.axis {
        Some(axis) => axis.finish()?,
        None => None,
    };
    let rate_hz = match (&state.resolved.rate, estimate, &state.axis) {
        (Some(stated), Some(est), Some(axis)) => {
            if (stated.value / est.rate_hz - 1.0).abs() > est.rel_tol + 1e-9 {
                return Err(TraceError::RateConflict {
                    stated_hz: stated.value,
                    stated_place: stated.place.clone(),
                    found_hz: est.rate_hz,
                    found_place: format!("the time column {}", axis.column()),
                });
            }
            stated.value
        }
        (Some(stated), _, _) => stated.value,
        (None, Some(est), _) => est.rate_hz,
        (None, None, Some(axis)) => {
            return Err(TraceError::MissingRate {
                detail: format!(
                    "the time column {} has fewer than two rows; give rate_hz",
                    axis.column()
                ),
            });
        }
        (None, None, None) => {
            return Err(TraceError::MissingRate {
                detail: "the file has no time column (header t, time, t_s, time_s, ...) \
                         and no `# rate_hz:` comment; give rate_hz or time_column"
                    .to_string(),
            });
        }
    };
    let source = Source {
        format: Some(Format::Csv),
        column: Some(state.lay.signal_name.clone()),
        name,
    };
    meta::finish_trace(
        state.samples,
        rate_hz,
        &state.resolved,
        source,
        opts,
        String::new,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_names() {
        assert_eq!(time_name("t"), Some(1.0));
        assert_eq!(time_name("Time"), Some(1.0));
        assert_eq!(time_name("t_s"), Some(1.0));
        assert_eq!(time_name("time (s)"), Some(1.0));
        assert_eq!(time_name("time [ms]"), Some(1e-3));
        assert_eq!(time_name("t_us"), Some(1e-6));
        assert_eq!(time_name("z_nm"), None);
        assert_eq!(time_name("tx_s"), None);
    }

    #[test]
    fn number_syntax_matches_std() {
        let texts = [
            "1",
            "-1",
            "+1",
            "1.",
            ".5",
            "-.5e-3",
            "1E5",
            "1e+05",
            "28.40786268266044",
            "-6.6061544958248621",
            "4.9e-324",
            "1e400",
            "inf",
            "-Infinity",
            "NaN",
            "nan",
            "0x10",
            "1,5",
            "",
            "-",
            "e5",
            "1e",
            "1.2.3",
            "١",
            " 1",
        ];
        for t in texts {
            let ours = parse_number(t.as_bytes()).map(f64::to_bits);
            let std = t.parse::<f64>().ok().map(f64::to_bits);
            if t.eq_ignore_ascii_case("nan") {
                assert!(ours.is_some_and(|b| f64::from_bits(b).is_nan()), "{t:?}");
            } else {
                assert_eq!(ours, std, "{t:?}");
            }
        }
    }

    #[test]
    fn row_splitting() {
        let lay = |sep, ncols| Layout {
            sep,
            ncols,
            reference_line: 1,
            signal: 1,
            signal_name: String::new(),
            time: Some(0),
        };
        let l = lay(Sep::Byte(b','), 3);
        let row = split_row(b" 1 , 2 ,3 # c\r", &l, 2).unwrap().unwrap();
        assert_eq!((row.signal, row.time), (&b"2"[..], Some(&b"1"[..])));
        assert!(split_row(b"  # only\r", &l, 2).unwrap().is_none());
        assert!(split_row(b"1,2", &l, 2).is_err());
        let w = lay(Sep::Whitespace, 3);
        let row = split_row(b"\t1  2\t3#x", &w, 2).unwrap().unwrap();
        assert_eq!((row.signal, row.time), (&b"2"[..], Some(&b"1"[..])));
        assert!(split_row(b"  \r", &w, 2).unwrap().is_none());
        assert!(split_row(b"1 2 3 4", &w, 2).is_err());
    }

    #[test]
    fn separators() {
        assert_eq!(Sep::detect(b"1\t2"), Sep::Byte(b'\t'));
        assert_eq!(Sep::detect(b"1,5;2,5"), Sep::Byte(b';'));
        assert_eq!(Sep::detect(b"1, 2"), Sep::Byte(b','));
        assert_eq!(Sep::detect(b"1 2"), Sep::Whitespace);
    }
}
