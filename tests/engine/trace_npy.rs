//! NumPy `.npy` reading, on files built byte by byte from the NPY format specification
//! (version 1.0: magic `\x93NUMPY`, version bytes 1 0, a little-endian u16 header length, an
//! ASCII dict padded with spaces and ended by `\n` so the data starts on a 64-byte boundary),
//! so the reader is checked against the spec and not against the crate's own writer.

use driftlab::trace::{ColumnSelector, Format, ReadOptions, TraceError, Unit, read};

/// An NPY v1.0 file with the given dtype descriptor, order, shape and raw data bytes.
fn npy(descr: &str, fortran: bool, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let shape_text = match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let fortran = if fortran { "True" } else { "False" };
    let mut dict =
        format!("{{'descr': '{descr}', 'fortran_order': {fortran}, 'shape': {shape_text}, }}");
    let unpadded = 10 + dict.len() + 1;
    dict.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    dict.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    assert_eq!(out.len() % 64, 0);
    out.extend_from_slice(data);
    out
}

fn opts() -> ReadOptions {
    ReadOptions {
        rate_hz: Some(1000.0),
        min_samples: 1,
        ..ReadOptions::default()
    }
}

fn le<T: Copy, const N: usize>(values: &[T], f: impl Fn(T) -> [u8; N]) -> Vec<u8> {
    values.iter().flat_map(|&v| f(v)).collect()
}

#[test]
fn one_dimensional_dtypes() {
    let f8 = npy(
        "<f8",
        false,
        &[3],
        &le(&[1.5f64, -2.0, 1e-12], f64::to_le_bytes),
    );
    let t = read(&f8[..], Format::Npy, &opts()).unwrap();
    assert_eq!(t.samples, vec![1.5, -2.0, 1e-12]);
    assert_eq!(t.source.format, Some(Format::Npy));
    assert_eq!(t.rate_hz, 1000.0);

    let f4 = npy("<f4", false, &[2], &le(&[0.1f32, 3.0], f32::to_le_bytes));
    let t = read(&f4[..], Format::Npy, &opts()).unwrap();
    assert_eq!(t.samples, vec![0.1f32 as f64, 3.0]);

    let i2 = npy(
        "<i2",
        false,
        &[3],
        &le(&[-32768i16, 7, 32767], i16::to_le_bytes),
    );
    let t = read(&i2[..], Format::Npy, &opts()).unwrap();
    assert_eq!(t.samples, vec![-32768.0, 7.0, 32767.0]);

    let i4 = npy(
        "<i4",
        false,
        &[2],
        &le(&[-2_000_000_000i32, 5], i32::to_le_bytes),
    );
    let t = read(&i4[..], Format::Npy, &opts()).unwrap();
    assert_eq!(t.samples, vec![-2e9, 5.0]);

    let u2 = npy("<u2", false, &[1], &le(&[65535u16], u16::to_le_bytes));
    assert_eq!(
        read(&u2[..], Format::Npy, &opts()).unwrap().samples,
        vec![65535.0]
    );
}

#[test]
fn big_endian_dtypes() {
    let f8 = npy(">f8", false, &[2], &le(&[1.25f64, -8.0], f64::to_be_bytes));
    assert_eq!(
        read(&f8[..], Format::Npy, &opts()).unwrap().samples,
        vec![1.25, -8.0]
    );
    let i2 = npy(">i2", false, &[2], &le(&[-3i16, 300], i16::to_be_bytes));
    assert_eq!(
        read(&i2[..], Format::Npy, &opts()).unwrap().samples,
        vec![-3.0, 300.0]
    );
}

#[test]
fn unit_conversion_applies() {
    let i2 = npy("<i2", false, &[2], &le(&[100i16, -50], i16::to_le_bytes));
    let o = ReadOptions {
        unit: Some(Unit::V),
        scale_nm_per_v: Some(0.5),
        ..opts()
    };
    let t = read(&i2[..], Format::Npy, &o).unwrap();
    assert_eq!(t.samples, vec![50.0, -25.0]);
    assert_eq!(t.unit, Unit::V);
}

#[test]
fn two_dimensional_column_choice() {
    // rows: (t, x, y) = (0, 10, 100), (0.5, 11, 101), (1.0, 12, 102), C order.
    let rows = [0.0f64, 10.0, 100.0, 0.5, 11.0, 101.0, 1.0, 12.0, 102.0];
    let c = npy("<f8", false, &[3, 3], &le(&rows, f64::to_le_bytes));
    let o = ReadOptions {
        column: Some(ColumnSelector::Index(2)),
        ..opts()
    };
    let t = read(&c[..], Format::Npy, &o).unwrap();
    assert_eq!(t.samples, vec![100.0, 101.0, 102.0]);
    assert_eq!(t.source.column.as_deref(), Some("2"));

    // The same array in Fortran order stores column after column.
    let cols = [0.0f64, 0.5, 1.0, 10.0, 11.0, 12.0, 100.0, 101.0, 102.0];
    let f = npy("<f8", true, &[3, 3], &le(&cols, f64::to_le_bytes));
    let o = ReadOptions {
        column: Some(ColumnSelector::Index(1)),
        time_column: Some(ColumnSelector::Index(0)),
        rate_hz: None,
        ..opts()
    };
    let t = read(&f[..], Format::Npy, &o).unwrap();
    assert_eq!(t.samples, vec![10.0, 11.0, 12.0]);
    assert_eq!(t.rate_hz, 2.0);
    let t = read(&c[..], Format::Npy, &o).unwrap();
    assert_eq!(t.samples, vec![10.0, 11.0, 12.0]);
    assert_eq!(t.rate_hz, 2.0);

    // Two columns and a time column: the other one is the signal.
    let two = npy(
        "<f8",
        false,
        &[2, 2],
        &le(&[0.0f64, 5.0, 0.1, 6.0], f64::to_le_bytes),
    );
    let o = ReadOptions {
        time_column: Some(ColumnSelector::Index(0)),
        rate_hz: None,
        ..opts()
    };
    let t = read(&two[..], Format::Npy, &o).unwrap();
    assert_eq!(t.samples, vec![5.0, 6.0]);
    assert_eq!(t.rate_hz, 10.0);
}

#[test]
fn column_and_row_vectors_read_as_one_dimension() {
    let data = le(&[1.0f64, 2.0, 3.0], f64::to_le_bytes);
    for (shape, fortran) in [([3usize, 1usize], false), ([1, 3], false), ([1, 3], true)] {
        let bytes = npy("<f8", fortran, &shape, &data);
        let t = read(&bytes[..], Format::Npy, &opts()).unwrap();
        assert_eq!(
            t.samples,
            vec![1.0, 2.0, 3.0],
            "{shape:?} fortran={fortran}"
        );
    }
}

fn err(bytes: &[u8], o: &ReadOptions) -> TraceError {
    match read(bytes, Format::Npy, o) {
        Ok(t) => panic!("expected an error, got {} samples", t.samples.len()),
        Err(e) => e,
    }
}

#[test]
fn unsupported_dtypes_shapes_and_bad_files() {
    for descr in ["<i8", "<c16", "|b1", "<f2", "<U3"] {
        let size = match descr {
            "<c16" => 16,
            "<U3" => 12,
            "<f2" => 2,
            "|b1" => 1,
            _ => 8,
        };
        let bytes = npy(descr, false, &[2], &vec![0u8; 2 * size]);
        let e = err(&bytes, &opts());
        assert!(
            matches!(e, TraceError::UnsupportedNpy { what: "dtype", .. }),
            "{descr}: {e}"
        );
        assert_eq!(e.kind(), "unsupported-npy");
        assert!(e.to_string().contains(&descr[1..]), "{descr}: {e}");
    }

    let three = npy("<f8", false, &[2, 2, 2], &[0u8; 64]);
    let e = err(&three, &opts());
    assert!(
        matches!(e, TraceError::UnsupportedNpy { what: "shape", .. }),
        "{e}"
    );
    assert!(e.to_string().contains("(2, 2, 2)"), "{e}");
    let scalar = npy("<f8", false, &[], &[0u8; 8]);
    let e = err(&scalar, &opts());
    assert!(
        matches!(e, TraceError::UnsupportedNpy { what: "shape", .. }),
        "{e}"
    );

    let e = err(b"\x93NUMPY\x01\x00\x10\x00{'descr': nonsense", &opts());
    assert!(
        matches!(e, TraceError::BadNpy { .. } | TraceError::Truncated { .. }),
        "{e}"
    );
    let mut bad = npy("<f8", false, &[1], &[0u8; 8]);
    bad[12] = b'?';
    let e = err(&bad, &opts());
    assert!(matches!(e, TraceError::BadNpy { .. }), "{e}");
    assert_eq!(e.kind(), "bad-npy");

    let short = npy("<f8", false, &[4], &le(&[1.0f64, 2.0], f64::to_le_bytes));
    let e = err(&short, &opts());
    assert!(matches!(e, TraceError::Truncated { .. }), "{e}");
    assert!(
        e.to_string().contains("declares 4 elements") && e.to_string().contains("after 2"),
        "{e}"
    );

    // A header claiming a huge array must not make the reader reserve it.
    let huge = npy(
        "<f8",
        false,
        &[1usize << 50],
        &le(&[1.0f64], f64::to_le_bytes),
    );
    assert!(matches!(err(&huge, &opts()), TraceError::Truncated { .. }));
}

#[test]
fn column_errors() {
    let two = npy("<f8", false, &[2, 3], &[0u8; 48]);
    let e = err(&two, &opts());
    assert!(
        matches!(e, TraceError::AmbiguousColumn { count: 3, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("0..=2"), "{e}");
    let o = ReadOptions {
        column: Some(ColumnSelector::Index(3)),
        ..opts()
    };
    let e = err(&two, &o);
    assert!(matches!(e, TraceError::UnknownColumn { .. }), "{e}");
    assert!(
        e.to_string().contains("index 3") && e.to_string().contains("0..=2"),
        "{e}"
    );
    let o = ReadOptions {
        column: Some(ColumnSelector::Name("z_nm".into())),
        ..opts()
    };
    let e = err(&two, &o);
    assert!(e.to_string().contains("no names"), "{e}");
}

#[test]
fn nan_and_missing_rate() {
    let bytes = npy(
        "<f8",
        false,
        &[3],
        &le(&[1.0f64, 2.0, f64::NAN], f64::to_le_bytes),
    );
    let e = err(&bytes, &opts());
    assert!(matches!(e, TraceError::NonFinite { index: 2, .. }), "{e}");
    assert!(e.to_string().contains("index 2"), "{e}");
    let ok = npy("<f8", false, &[1], &le(&[1.0f64], f64::to_le_bytes));
    let o = ReadOptions {
        rate_hz: None,
        ..opts()
    };
    let e = err(&ok, &o);
    assert!(matches!(e, TraceError::MissingRate { .. }), "{e}");
}
