//! Every class of bad input gives its own `TraceError` variant, whose message names the
//! place (line, column, index, field) and whose `kind()` slug is stable.

use std::collections::HashSet;
use std::path::Path;

use driftlab::trace::{
    ColumnSelector, Format, ReadOptions, TraceError, Unit, WriteOptions, read, read_path, write,
};

fn opts() -> ReadOptions {
    ReadOptions {
        min_samples: 1,
        ..ReadOptions::default()
    }
}

fn with_rate(rate: f64) -> ReadOptions {
    ReadOptions {
        rate_hz: Some(rate),
        ..opts()
    }
}

fn err(bytes: &[u8], format: Format, o: &ReadOptions) -> TraceError {
    match read(bytes, format, o) {
        Ok(t) => panic!("expected an error, got {} samples", t.samples.len()),
        Err(e) => e,
    }
}

fn csv_err(text: &str, o: &ReadOptions) -> TraceError {
    err(text.as_bytes(), Format::Csv, o)
}

fn has(e: &TraceError, parts: &[&str]) {
    let msg = e.to_string();
    for p in parts {
        assert!(msg.contains(p), "message {msg:?} lacks {p:?}");
    }
}

fn ref_series() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/ref_series.csv")
}

#[test]
fn empty_inputs() {
    for (bytes, format) in [
        (&b""[..], Format::Csv),
        (&b"# only a comment\n\n"[..], Format::Csv),
        (&b""[..], Format::F64),
        (&b"[]"[..], Format::Json),
        (&br#"{"rate_hz": 1}"#[..], Format::Json),
    ] {
        let e = err(bytes, format, &with_rate(1.0));
        assert!(
            matches!(e, TraceError::Empty { .. }),
            "{format:?} {bytes:?}: {e}"
        );
        assert_eq!(e.kind(), "empty-input");
    }
    let e = csv_err("# c\nt_s,x_nm\n", &with_rate(1.0));
    assert!(matches!(e, TraceError::Empty { .. }), "{e}");
    has(&e, &["header on line 2"]);
}

#[test]
fn too_few_samples() {
    let o = ReadOptions {
        rate_hz: Some(1.0),
        ..ReadOptions::default()
    };
    let e = csv_err("1\n2\n3\n4\n5\n", &o);
    assert!(
        matches!(
            e,
            TraceError::TooFewSamples {
                found: 5,
                required: 20
            }
        ),
        "{e}"
    );
    has(&e, &["5", "20"]);
    // The minimum is what the default job needs: its runs test takes 20 segments.
    assert_eq!(
        driftlab::trace::DEFAULT_MIN_SAMPLES,
        driftlab::analysis::pipeline::PreprocessingOptions::default().segments
    );
    let nineteen: String = (0..19).map(|i| format!("{i}\n")).collect();
    let e = csv_err(&nineteen, &o);
    assert!(
        matches!(
            e,
            TraceError::TooFewSamples {
                found: 19,
                required: 20
            }
        ),
        "{e}"
    );
    assert_eq!(e.kind(), "too-few-samples");
    // Counted before the rate is looked for.
    let e = csv_err("t,x\n0,1\n", &ReadOptions::default());
    assert!(
        matches!(e, TraceError::TooFewSamples { found: 1, .. }),
        "{e}"
    );
}

#[test]
fn nan_and_inf_name_index_and_line() {
    let e = csv_err("x\n1\n# c\n2\nNaN\n", &with_rate(1.0));
    assert!(
        matches!(
            e,
            TraceError::NonFinite {
                index: 2,
                line: Some(5),
                ..
            }
        ),
        "{e}"
    );
    has(&e, &["index 2", "line 5"]);
    assert_eq!(e.kind(), "non-finite");

    let e = csv_err("1\ninf\n", &with_rate(1.0));
    assert!(
        matches!(
            e,
            TraceError::NonFinite {
                index: 1,
                line: Some(2),
                ..
            }
        ),
        "{e}"
    );
    // Overflow on parsing, and on unit conversion.
    let e = csv_err("1\n1e400\n", &with_rate(1.0));
    has(&e, &["index 1", "line 2"]);
    let o = ReadOptions {
        unit: Some(Unit::Um),
        ..with_rate(1.0)
    };
    let e = csv_err("1\n1e306\n", &o);
    assert!(matches!(e, TraceError::NonFinite { index: 1, .. }), "{e}");

    let raw: Vec<u8> = [1.0f64, 2.0, 3.0, f64::INFINITY]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let e = err(&raw, Format::F64, &with_rate(1.0));
    assert!(
        matches!(
            e,
            TraceError::NonFinite {
                index: 3,
                line: None,
                ..
            }
        ),
        "{e}"
    );
    has(&e, &["index 3"]);

    // A NaN in the time column.
    let e = csv_err("t,x\n0,1\nnan,2\n", &opts());
    assert!(
        matches!(
            e,
            TraceError::NonFinite {
                what: "time value",
                line: Some(3),
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn non_numeric_cell_names_line_column_and_text() {
    let e = csv_err("x\n1.0\n2.0\nabc\n", &with_rate(1.0));
    match &e {
        TraceError::NonNumeric {
            line, column, text, ..
        } => assert_eq!((*line, *column, text.as_str()), (4, 1, "abc")),
        other => panic!("{other}"),
    }
    has(&e, &["line 4", "column 1", "\"abc\""]);
    assert_eq!(e.kind(), "non-numeric-cell");

    let o = ReadOptions {
        column: Some("z".parse().unwrap()),
        ..opts()
    };
    let e = csv_err("t,y,z\n0,1,2\n1,1,2x\n", &o);
    assert!(
        matches!(
            e,
            TraceError::NonNumeric {
                line: 3,
                column: 3,
                ..
            }
        ),
        "{e}"
    );
    has(&e, &["line 3", "column 3", "2x"]);

    // An empty cell, and a decimal comma with a semicolon separator.
    let e = csv_err("t,x\n0,1\n1,\n", &opts());
    has(&e, &["line 3", "column 2", "empty"]);
    let e = csv_err("t;x\n0;1,5\n", &opts());
    has(&e, &["line 2", "column 2", "decimal comma"]);
    // A bad time cell.
    let e = csv_err("t,x\n0,1\nzz,2\n", &opts());
    assert!(
        matches!(
            e,
            TraceError::NonNumeric {
                line: 3,
                column: 1,
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn ragged_rows() {
    let e = csv_err("t,x\n0,1\n1,2,3\n", &opts());
    assert!(
        matches!(
            e,
            TraceError::RaggedRow {
                line: 3,
                found: 3,
                expected: 2,
                ..
            }
        ),
        "{e}"
    );
    has(&e, &["line 3", "3 fields", "expected 2"]);
    assert_eq!(e.kind(), "ragged-row");
    let e = csv_err("a,b,c\n0,1\n", &opts());
    assert!(matches!(e, TraceError::RaggedRow { line: 1, .. }), "{e}");
}

#[test]
fn unknown_and_ambiguous_columns() {
    let o = ReadOptions {
        column: Some(ColumnSelector::Name("y_nm".into())),
        ..ReadOptions::default()
    };
    let e = read_path(&ref_series(), &o).unwrap_err();
    assert!(matches!(e, TraceError::UnknownColumn { .. }), "{e}");
    has(&e, &["\"y_nm\"", "k, t_s, z_nm, x_nm"]);
    assert_eq!(e.kind(), "unknown-column");

    let o = ReadOptions {
        column: Some(ColumnSelector::Index(4)),
        ..ReadOptions::default()
    };
    let e = read_path(&ref_series(), &o).unwrap_err();
    has(&e, &["index 4", "k, t_s, z_nm, x_nm"]);

    let o = ReadOptions {
        column: Some(ColumnSelector::Name("x".into())),
        ..with_rate(1.0)
    };
    let e = csv_err("1,2\n3,4\n", &o);
    has(&e, &["no header", "0..=1"]);

    // The reference file has two data columns besides k and t_s.
    let e = read_path(&ref_series(), &ReadOptions::default()).unwrap_err();
    assert!(
        matches!(e, TraceError::AmbiguousColumn { count: 2, .. }),
        "{e}"
    );
    has(&e, &["z_nm, x_nm", "column"]);
    assert_eq!(e.kind(), "ambiguous-column");
    let e = csv_err("1,2\n3,4\n", &with_rate(1.0));
    assert!(
        matches!(e, TraceError::AmbiguousColumn { count: 2, .. }),
        "{e}"
    );

    let o = ReadOptions {
        column: Some(ColumnSelector::Name("t_s".into())),
        ..ReadOptions::default()
    };
    let e = read_path(&ref_series(), &o).unwrap_err();
    assert!(matches!(e, TraceError::ColumnClash { .. }), "{e}");
    has(&e, &["t_s"]);
    assert_eq!(e.kind(), "column-clash");
}

#[test]
fn non_uniform_time_column_names_the_line() {
    // Line 5 holds t = 0.0040 after 0.0020: a dropped sample. Printed with 4 decimals the
    // tolerance is 1e-4 s plus 1e-6 relative; the gap step is 2e-3 s against a mean of
    // 1.25e-3 s.
    let e = csv_err(
        "t_s,x\n0.0000,1\n0.0010,2\n0.0020,3\n0.0040,4\n0.0050,5\n",
        &opts(),
    );
    match &e {
        TraceError::NonUniformTime {
            line,
            step_s,
            expected_s,
            tolerance_s,
            ..
        } => {
            assert_eq!(*line, 5);
            assert!((step_s - 0.002).abs() < 1e-12);
            assert!((expected_s - 0.00125).abs() < 1e-12);
            assert!((tolerance_s - (1e-4 + 1.25e-9)).abs() < 1e-12);
        }
        other => panic!("{other}"),
    }
    has(&e, &["line 5", "t_s"]);
    assert_eq!(e.kind(), "non-uniform-time");

    // Time going backwards, and a repeated time.
    let e = csv_err("t,x\n0,1\n1,2\n0.5,3\n", &opts());
    assert!(
        matches!(e, TraceError::NonUniformTime { line: 4, .. }),
        "{e}"
    );
    let e = csv_err("t,x\n0,1\n1,2\n1,3\n", &opts());
    assert!(
        matches!(e, TraceError::NonUniformTime { line: 4, .. }),
        "{e}"
    );
    // Full-precision times: a 1e-4 relative jitter is beyond 1e-6.
    let e = csv_err(
        "t,x\n0.0,1\n0.1,2\n0.20002,3\n0.30000,4\n0.40000,5\n0.5,6\n",
        &opts(),
    );
    assert!(matches!(e, TraceError::NonUniformTime { .. }), "{e}");
}

#[test]
fn rate_conflicts() {
    let o = ReadOptions {
        column: Some("z_nm".parse().unwrap()),
        rate_hz: Some(50000.0),
        ..ReadOptions::default()
    };
    let e = read_path(&ref_series(), &o).unwrap_err();
    assert!(matches!(e, TraceError::RateConflict { .. }), "{e}");
    has(&e, &["50000", "100000", "t_s", "options"]);
    assert_eq!(e.kind(), "rate-conflict");

    let e = err(
        br#"{"rate_hz": 1000, "samples": [1]}"#,
        Format::Json,
        &with_rate(2000.0),
    );
    assert!(matches!(e, TraceError::RateConflict { .. }), "{e}");
    has(&e, &["JSON field rate_hz", "1000", "2000"]);

    let e = csv_err("# rate_hz: 10\nt,x\n0,1\n1,2\n", &opts());
    has(&e, &["line 1", "time column t"]);
}

#[test]
fn metadata_conflicts_and_units() {
    let o = ReadOptions {
        unit: Some(Unit::Nm),
        ..with_rate(1.0)
    };
    let e = err(br#"{"unit": "um", "samples": [1]}"#, Format::Json, &o);
    assert!(
        matches!(e, TraceError::MetadataConflict { field: "unit", .. }),
        "{e}"
    );
    has(&e, &["JSON field unit", "options", "um", "nm"]);
    assert_eq!(e.kind(), "metadata-conflict");

    let o = ReadOptions {
        scale_nm_per_v: Some(10.0),
        ..with_rate(1.0)
    };
    let e = err(
        br#"{"unit": "V", "scale_nm_per_v": 20, "samples": [1]}"#,
        Format::Json,
        &o,
    );
    assert!(
        matches!(
            e,
            TraceError::MetadataConflict {
                field: "scale_nm_per_v",
                ..
            }
        ),
        "{e}"
    );

    let o = ReadOptions {
        unit: Some(Unit::Um),
        ..with_rate(1.0)
    };
    let e = csv_err("x_nm\n1\n", &o);
    has(&e, &["header \"x_nm\" on line 1", "options"]);
    let e = csv_err("# unit: um\nx_nm\n1\n", &with_rate(1.0));
    has(&e, &["comment on line 1", "line 2"]);

    let e = err(
        br#"{"unit": "mm", "samples": [1]}"#,
        Format::Json,
        &with_rate(1.0),
    );
    assert!(matches!(e, TraceError::UnknownUnit { .. }), "{e}");
    has(&e, &["\"mm\"", "JSON field unit"]);
    assert_eq!(e.kind(), "unknown-unit");
}

#[test]
fn raw_length_not_a_multiple() {
    let e = err(&[0u8; 13], Format::F64, &with_rate(1.0));
    assert!(
        matches!(
            e,
            TraceError::RawLength {
                length: 13,
                size: 8,
                ..
            }
        ),
        "{e}"
    );
    has(&e, &["13 bytes", "8-byte"]);
    assert_eq!(e.kind(), "raw-length");
    let e = err(&[0u8; 10], Format::F32, &with_rate(1.0));
    assert!(
        matches!(
            e,
            TraceError::RawLength {
                length: 10,
                size: 4,
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn missing_rate_and_scale() {
    for (bytes, format) in [
        (&b"x\n1\n"[..], Format::Csv),
        (&[0u8; 8][..], Format::F64),
        (&b"[1, 2]"[..], Format::Json),
    ] {
        let e = err(bytes, format, &opts());
        assert!(
            matches!(e, TraceError::MissingRate { .. }),
            "{format:?}: {e}"
        );
        has(&e, &["rate_hz"]);
        assert_eq!(e.kind(), "missing-rate");
    }
    let e = csv_err("t,x\n0,1\n", &opts());
    has(&e, &["fewer than two rows"]);

    let o = ReadOptions {
        unit: Some(Unit::V),
        ..with_rate(1.0)
    };
    let e = csv_err("1\n", &o);
    assert!(matches!(e, TraceError::MissingScale { .. }), "{e}");
    has(&e, &["scale_nm_per_v", "options"]);
    assert_eq!(e.kind(), "missing-scale");
    let e = err(
        br#"{"unit": "V", "samples": [1]}"#,
        Format::Json,
        &with_rate(1.0),
    );
    has(&e, &["JSON field unit"]);
    let e = csv_err("x_V\n1\n", &with_rate(1.0));
    has(&e, &["x_V"]);
}

#[test]
fn invalid_values() {
    for rate in [-1.0, 0.0, f64::NAN, f64::INFINITY] {
        let e = csv_err("1\n", &with_rate(rate));
        assert!(
            matches!(
                e,
                TraceError::InvalidValue {
                    what: "rate_hz",
                    ..
                }
            ),
            "{e}"
        );
        assert_eq!(e.kind(), "invalid-value");
    }
    let o = ReadOptions {
        unit: Some(Unit::V),
        scale_nm_per_v: Some(0.0),
        ..with_rate(1.0)
    };
    let e = csv_err("1\n", &o);
    assert!(
        matches!(
            e,
            TraceError::InvalidValue {
                what: "scale_nm_per_v",
                ..
            }
        ),
        "{e}"
    );
    let e = err(br#"{"rate_hz": -5, "samples": [1]}"#, Format::Json, &opts());
    has(&e, &["rate_hz", "-5", "JSON field rate_hz"]);
    let e = csv_err("# rate_hz: fast\n1\n", &opts());
    has(&e, &["line 1", "fast"]);
}

#[test]
fn bad_json_names_line_and_column() {
    // The second comma of `  "samples": [1, 2,, 3]` is column 20 of line 3.
    let e = err(
        b"{\n  \"rate_hz\": 10,\n  \"samples\": [1, 2,, 3]\n}",
        Format::Json,
        &opts(),
    );
    match &e {
        TraceError::BadJson { line, column, .. } => assert_eq!((*line, *column), (3, 20)),
        other => panic!("{other}"),
    }
    has(&e, &["line 3", "column 20"]);
    assert_eq!(e.kind(), "bad-json");

    let e = err(
        br#"{"rate_hz": 10, "samples": [1, "2"]}"#,
        Format::Json,
        &opts(),
    );
    assert!(matches!(e, TraceError::BadJson { line: 1, .. }), "{e}");
    has(&e, &["column"]);
    let e = err(
        br#"{"rate_hz": 10, "samples": [1, null]}"#,
        Format::Json,
        &opts(),
    );
    assert!(matches!(e, TraceError::BadJson { .. }), "{e}");
    let e = err(
        br#"{"samples": [1], "samples": [2]}"#,
        Format::Json,
        &with_rate(1.0),
    );
    has(&e, &["duplicate"]);
    let e = err(b"[1, 2] trailing", Format::Json, &with_rate(1.0));
    assert!(matches!(e, TraceError::BadJson { .. }), "{e}");
    let e = err(b"\"just a string\"", Format::Json, &with_rate(1.0));
    assert!(matches!(e, TraceError::BadJson { .. }), "{e}");
}

#[test]
fn io_errors_name_the_file() {
    let path = Path::new("/nonexistent/dir/trace.csv");
    let e = read_path(path, &opts()).unwrap_err();
    assert!(matches!(e, TraceError::Io { .. }), "{e}");
    has(&e, &["/nonexistent/dir/trace.csv"]);
    assert_eq!(e.kind(), "io");
    assert!(!e.is_input_error());

    struct Broken;
    impl std::io::Read for Broken {
        fn read(&mut self, _: &mut [u8]) -> std::io::Result<usize> {
            Err(std::io::Error::other("link down"))
        }
    }
    for format in [Format::Csv, Format::F64, Format::Npy, Format::Json] {
        let e = read(Broken, format, &with_rate(1.0)).unwrap_err();
        assert!(matches!(e, TraceError::Io { .. }), "{format:?}: {e}");
        has(&e, &["link down"]);
    }

    let e = read_path(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data/allan/LICENSE-allantools-tests.txt.bin"),
        &with_rate(1.0),
    )
    .unwrap_err();
    assert!(matches!(e, TraceError::Io { .. }), "{e}");
}

#[test]
fn unknown_format_for_binary_without_extension() {
    let path = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("trace_errors_{}.bin", std::process::id()));
    std::fs::write(&path, [0u8, 1, 2, 3, 0xff, 0xfe, 7, 8]).unwrap();
    let e = read_path(&path, &with_rate(1.0)).unwrap_err();
    assert!(matches!(e, TraceError::UnknownFormat { .. }), "{e}");
    has(&e, &[".bin", "f32 or f64"]);
    assert_eq!(e.kind(), "unknown-format");
}

#[test]
fn write_rejects_bad_input_before_writing() {
    let mut out = Vec::new();
    let e = write(
        &mut out,
        &[1.0, f64::NAN],
        10.0,
        Format::Csv,
        &WriteOptions::default(),
    )
    .unwrap_err();
    assert!(matches!(e, TraceError::NonFinite { index: 1, .. }), "{e}");
    assert!(out.is_empty());
    let e = write(
        &mut out,
        &[1.0, 1e300],
        10.0,
        Format::F32,
        &WriteOptions::default(),
    )
    .unwrap_err();
    assert!(matches!(e, TraceError::NonFinite { index: 1, .. }), "{e}");
    let e = write(&mut out, &[1.0], 0.0, Format::F64, &WriteOptions::default()).unwrap_err();
    assert!(
        matches!(
            e,
            TraceError::InvalidValue {
                what: "rate_hz",
                ..
            }
        ),
        "{e}"
    );
    let v = WriteOptions {
        unit: Unit::V,
        ..WriteOptions::default()
    };
    let e = write(&mut out, &[1.0], 1.0, Format::Json, &v).unwrap_err();
    assert!(matches!(e, TraceError::MissingScale { .. }), "{e}");
    assert!(out.is_empty());
}

#[test]
fn kinds_are_distinct_slugs() {
    let first = ReadOptions {
        column: Some(ColumnSelector::Index(0)),
        ..with_rate(1.0)
    };
    let samples: Vec<TraceError> = vec![
        csv_err("", &opts()),
        csv_err(
            "1\n",
            &ReadOptions {
                rate_hz: Some(1.0),
                ..ReadOptions::default()
            },
        ),
        csv_err("nan\n", &with_rate(1.0)),
        csv_err("1\nx\n", &with_rate(1.0)),
        csv_err("1,2\n1\n", &first),
        csv_err("1,2\n1,2\n", &with_rate(1.0)),
        err(&[0u8; 3], Format::F64, &with_rate(1.0)),
        err(b"[1]", Format::Json, &opts()),
        err(b"{", Format::Json, &opts()),
    ];
    let kinds: HashSet<&str> = samples.iter().map(|e| e.kind()).collect();
    assert_eq!(kinds.len(), samples.len(), "{kinds:?}");
    for k in kinds {
        assert!(
            k.bytes().all(|b| b.is_ascii_lowercase() || b == b'-'),
            "{k}"
        );
    }
}

/// A reader that produces `len` bytes of `pattern` repeated (then `tail`), counting what was
/// taken from it: a large input that is never held in memory by the test itself.
struct Generated {
    pattern: &'static [u8],
    tail: &'static [u8],
    len: usize,
    produced: std::rc::Rc<std::cell::Cell<usize>>,
}

impl std::io::Read for Generated {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let at = self.produced.get();
        let total = self.len + self.tail.len();
        if at >= total {
            return Ok(0);
        }
        let n = buf.len().min(total - at);
        for (i, b) in buf[..n].iter_mut().enumerate() {
            let k = at + i;
            *b = if k < self.len {
                self.pattern[k % self.pattern.len()]
            } else {
                self.tail[k - self.len]
            };
        }
        self.produced.set(at + n);
        Ok(n)
    }
}

fn generated(
    pattern: &'static [u8],
    tail: &'static [u8],
    len: usize,
) -> (Generated, std::rc::Rc<std::cell::Cell<usize>>) {
    let produced = std::rc::Rc::new(std::cell::Cell::new(0));
    (
        Generated {
            pattern,
            tail,
            len,
            produced: produced.clone(),
        },
        produced,
    )
}

fn bounded_message(e: &TraceError) {
    let len = e.to_string().len();
    assert!(
        len <= driftlab::trace::MAX_DETAIL_BYTES,
        "a {len}-byte message: {}",
        &e.to_string()[..200.min(len)]
    );
}

#[test]
fn a_long_single_line_fails_at_the_line_limit_without_reading_the_rest() {
    // 50 MB of "1.5," on one line: 12.5 million columns, no line end.
    for (pattern, tail) in [(&b"1.5,"[..], &b""[..]), (&b"c,"[..], &b"\n1\n"[..])] {
        let (input, produced) = generated(pattern, tail, 50_000_000);
        let e = read(input, Format::Csv, &with_rate(1.0)).unwrap_err();
        assert!(
            matches!(
                e,
                TraceError::LineTooLong {
                    line: 1,
                    limit: driftlab::trace::MAX_LINE_BYTES
                }
            ),
            "{e}"
        );
        assert_eq!(e.kind(), "line-too-long");
        has(&e, &["line 1", "1048576 bytes"]);
        bounded_message(&e);
        // Stopped within a read buffer of the limit: the rest was never read.
        let read_bytes = produced.get();
        assert!(
            read_bytes <= driftlab::trace::MAX_LINE_BYTES + (1 << 17),
            "{read_bytes} bytes read"
        );
    }
    // A long line after good ones names its own line number.
    let mut text = String::from("x\n1\n2\n");
    text.push_str(&"9".repeat(driftlab::trace::MAX_LINE_BYTES + 1));
    let e = csv_err(&text, &with_rate(1.0));
    assert!(matches!(e, TraceError::LineTooLong { line: 4, .. }), "{e}");
    // A line of exactly the limit is read (and here fails only as a number).
    let mut text = String::from("x\n1\n");
    text.push_str(&"9".repeat(driftlab::trace::MAX_LINE_BYTES - 1));
    text.push('x');
    let e = csv_err(&text, &with_rate(1.0));
    assert!(matches!(e, TraceError::NonNumeric { line: 3, .. }), "{e}");
    bounded_message(&e);
}

#[test]
fn too_many_columns_is_refused_with_a_short_message() {
    let limit = driftlab::trace::MAX_COLUMNS;
    // 10,000 columns, header and data.
    let header: Vec<String> = (0..10_000).map(|i| format!("c{i}")).collect();
    let row: Vec<String> = (0..10_000).map(|i| i.to_string()).collect();
    let text = format!("{}\n{}\n", header.join(","), row.join(","));
    let e = csv_err(&text, &with_rate(1.0));
    assert!(
        matches!(e, TraceError::TooManyColumns { line: 1, limit: l } if l == limit),
        "{e}"
    );
    assert_eq!(e.kind(), "too-many-columns");
    has(&e, &["line 1", "1024 columns"]);
    bounded_message(&e);
    let e = csv_err(&format!("{}\n", row.join(" ")), &with_rate(1.0));
    assert!(
        matches!(e, TraceError::TooManyColumns { line: 1, .. }),
        "{e}"
    );

    // Exactly the limit is read; the ambiguity error lists a bounded part of the columns.
    let header: Vec<String> = (0..limit)
        .map(|i| format!("long_column_name_{i:04}"))
        .collect();
    let row: Vec<String> = (0..limit).map(|i| i.to_string()).collect();
    let text = format!("{}\n{}\n", header.join(","), row.join(","));
    let e = csv_err(&text, &with_rate(1.0));
    assert!(
        matches!(e, TraceError::AmbiguousColumn { count, .. } if count == limit),
        "{e}"
    );
    has(
        &e,
        &["long_column_name_0000, long_column_name_0001", "more"],
    );
    bounded_message(&e);
    // So does the unknown-column error, and a long requested name is shortened.
    let o = ReadOptions {
        column: Some(ColumnSelector::Name("y".repeat(9600))),
        ..with_rate(1.0)
    };
    let e = err(text.as_bytes(), Format::Csv, &o);
    assert!(matches!(e, TraceError::UnknownColumn { .. }), "{e}");
    has(&e, &["long_column_name_0000", "more"]);
    bounded_message(&e);
    // Column names as long as a line: quoted short.
    let name = "n".repeat(100_000);
    let text = format!("{name},{name}_2\n1,2\n");
    let e = csv_err(&text, &with_rate(1.0));
    assert!(matches!(e, TraceError::AmbiguousColumn { .. }), "{e}");
    bounded_message(&e);
    let e = csv_err(&format!("x\n{}\n", "z".repeat(500_000)), &with_rate(1.0));
    assert!(matches!(e, TraceError::NonNumeric { line: 2, .. }), "{e}");
    bounded_message(&e);
    let e = csv_err(
        &format!("# unit: {}\nx\n1\n", "u".repeat(500_000)),
        &with_rate(1.0),
    );
    assert_eq!(e.kind(), "unknown-unit");
    bounded_message(&e);
    let e = err(
        format!(
            "{{\"rate_hz\": 1, \"samples\": [1, \"{}\"]}}",
            "s".repeat(500_000)
        )
        .as_bytes(),
        Format::Json,
        &opts(),
    );
    assert_eq!(e.kind(), "bad-json");
    bounded_message(&e);
}

#[test]
fn a_header_that_is_not_utf8_names_its_line_and_column() {
    let o = with_rate(1.0);
    let e = err(b"# made by hand\nt_s,z_\xb5m\n0,1\n1,2\n", Format::Csv, &o);
    assert!(
        matches!(e, TraceError::InvalidUtf8 { line: 2, column: 2 }),
        "{e}"
    );
    assert_eq!(e.kind(), "invalid-utf8");
    has(&e, &["line 2", "column 2", "UTF-8"]);
    // A comment in another encoding is still only a comment, even where a commented header
    // could stand.
    let t = read(
        &b"# Messung_\xb5m\n1\n2\n"[..],
        Format::Csv,
        &with_rate(1.0),
    )
    .expect("reads");
    assert_eq!(t.samples, vec![1.0, 2.0]);
    assert_eq!(t.source.column.as_deref(), Some("0"));
}

#[test]
fn samples_beyond_the_magnitude_limit_are_refused() {
    let e = csv_err("x\n1\n1e308\n", &with_rate(1.0));
    assert!(
        matches!(
            e,
            TraceError::SampleOutOfRange {
                index: 1,
                line: Some(3),
                ..
            }
        ),
        "{e}"
    );
    assert_eq!(e.kind(), "sample-out-of-range");
    has(&e, &["index 1", "line 3", "1e50 nm"]);
    let e = csv_err("x\n-1e308\n", &with_rate(1.0));
    assert_eq!(e.kind(), "sample-out-of-range");
    let raw: Vec<u8> = [1.0f64, -1e308]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let e = err(&raw, Format::F64, &with_rate(1.0));
    assert!(
        matches!(
            e,
            TraceError::SampleOutOfRange {
                index: 1,
                line: None,
                ..
            }
        ),
        "{e}"
    );
    let e = err(
        br#"{"rate_hz": 1, "samples": [0, 1e308]}"#,
        Format::Json,
        &opts(),
    );
    assert!(
        matches!(e, TraceError::SampleOutOfRange { index: 1, .. }),
        "{e}"
    );
    // A volt trace whose calibration pushes it over the limit.
    let o = ReadOptions {
        unit: Some(Unit::V),
        scale_nm_per_v: Some(1e45),
        ..with_rate(1.0)
    };
    let e = csv_err("x\n1\n1e6\n", &o);
    assert!(
        matches!(e, TraceError::SampleOutOfRange { index: 1, .. }),
        "{e}"
    );
    // At the limit itself the trace reads unchanged.
    let t = read(&b"x\n1e50\n-1e50\n"[..], Format::Csv, &with_rate(1.0)).expect("reads");
    assert_eq!(t.samples, vec![1e50, -1e50]);
}

#[test]
fn rates_outside_the_physical_range_are_refused() {
    for rate in [1e-300, 1e-4, 2e9, 1e308] {
        let e = csv_err("1\n", &with_rate(rate));
        assert!(
            matches!(
                e,
                TraceError::OutOfRange {
                    what: "rate_hz",
                    ..
                }
            ),
            "{rate}: {e}"
        );
        assert_eq!(e.kind(), "out-of-range");
        has(&e, &["rate_hz", "the options", "1e-3 to 1e9 Hz"]);
    }
    let e = csv_err("# rate_hz: 1e308\n1\n", &opts());
    has(&e, &["rate_hz", "line 1", "1e-3 to 1e9 Hz"]);
    let e = err(
        br#"{"rate_hz": 1e-300, "samples": [1]}"#,
        Format::Json,
        &opts(),
    );
    assert_eq!(e.kind(), "out-of-range");
    // A time column whose steps give 1e-300 Hz.
    let e = csv_err("t_s,x\n0,1\n1e300,2\n2e300,3\n", &opts());
    assert_eq!(e.kind(), "out-of-range");
    has(&e, &["rate_hz"]);
    for rate in [1e-3, 1e9] {
        let t = read(&b"1\n2\n"[..], Format::Csv, &with_rate(rate)).expect("reads");
        assert_eq!(t.rate_hz, rate);
    }
}

#[test]
fn long_names_are_refused() {
    let limit = driftlab::trace::MAX_NAME_CHARS;
    let e = driftlab::trace::check_name(&"n".repeat(9600)).unwrap_err();
    assert!(
        matches!(e, TraceError::NameTooLong { chars: 9600, limit: l } if l == limit),
        "{e}"
    );
    assert_eq!(e.kind(), "name-too-long");
    assert!(driftlab::trace::check_name(&"µ".repeat(limit)).is_ok());
}
