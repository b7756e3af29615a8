//! The TDMS reader against files written by npTDMS 1.14.0 (tests/data/formats, written by
//! scripts/reference/formats.py): every channel bit-identical to the samples npTDMS reads
//! back (after its NI linear scaling), the rate from `wf_increment`, and the errors for an
//! unknown channel, a missing rate, mixed rates, a truncated file and an unsupported type
//! (the last three on the fixture cut or patched byte-wise here).

use driftlab::trace::{ColumnSelector, Format, ReadOptions, read, read_path};

use super::formats_support::{assert_bits, bytes, fixture, npy_f64, patch_all, temp_file};

fn channel(name: &str) -> ReadOptions {
    ReadOptions {
        column: Some(ColumnSelector::Name(name.to_string())),
        // QPD/sum is in volts; a calibration of 1 nm/V keeps its values as npTDMS gives them.
        scale_nm_per_v: (name.ends_with("sum")).then_some(1.0),
        ..ReadOptions::default()
    }
}

#[test]
fn every_channel_matches_nptdms_bit_for_bit() {
    for (group, name) in [
        ("QPD", "x"),
        ("QPD", "y"),
        ("QPD", "sum"),
        ("Reference", "x"),
    ] {
        let full = format!("{group}/{name}");
        let t = read_path(&fixture("qpd.tdms"), &channel(&full)).expect(&full);
        let want = npy_f64(&format!("qpd__{group}__{name}.npy"));
        assert_bits(&t.samples, &want, &full);
        assert_eq!(t.source.format, Some(Format::Tdms));
        assert_eq!(t.source.column.as_deref(), Some(full.as_str()));
        assert_eq!(t.source.name.as_deref(), Some("qpd.tdms"));
    }
}

#[test]
fn unique_bare_names_and_in_memory_reads() {
    let want = npy_f64("qpd__QPD__y.npy");
    let t = read_path(&fixture("qpd.tdms"), &channel("y")).unwrap();
    assert_bits(&t.samples, &want, "bare y");
    let t = read(&bytes("qpd.tdms")[..], Format::Tdms, &channel("QPD/y")).unwrap();
    assert_bits(&t.samples, &want, "in memory");
}

#[test]
fn rate_comes_from_wf_increment() {
    let t = read_path(&fixture("qpd.tdms"), &channel("QPD/x")).unwrap();
    // wf_increment is 1e-5 s as npTDMS wrote it (the f64 nearest 1e-5).
    assert_eq!(t.rate_hz, 1.0 / 1e-5);
    assert!((t.rate_hz - 100_000.0).abs() < 1e-6);
    let e = read_path(
        &fixture("qpd.tdms"),
        &ReadOptions {
            rate_hz: Some(50_000.0),
            ..channel("QPD/x")
        },
    )
    .unwrap_err();
    assert_eq!(e.kind(), "rate-conflict", "{e}");
}

#[test]
fn unknown_channel_lists_the_channels() {
    let e = read_path(&fixture("qpd.tdms"), &channel("QPD/z")).unwrap_err();
    assert_eq!(e.kind(), "unknown-column");
    let msg = e.to_string();
    assert!(msg.contains("QPD/x, QPD/y, QPD/sum, Reference/x"), "{msg}");
    let e = read_path(&fixture("qpd.tdms"), &channel("x")).unwrap_err();
    assert_eq!(e.kind(), "ambiguous-column", "{e}");
    assert!(e.to_string().contains("QPD/x, Reference/x"), "{e}");
    let e = read_path(&fixture("qpd.tdms"), &ReadOptions::default()).unwrap_err();
    assert_eq!(e.kind(), "ambiguous-column", "{e}");
}

#[test]
fn a_file_without_wf_increment_needs_the_rate() {
    let patched = patch_all(&bytes("qpd.tdms"), b"wf_increment", b"wf_incremenX");
    let path = temp_file("no_rate.tdms", &patched);
    let e = read_path(&path, &channel("QPD/x")).unwrap_err();
    assert_eq!(e.kind(), "missing-rate", "{e}");
    assert!(e.to_string().contains("wf_increment"), "{e}");
    let t = read_path(
        &path,
        &ReadOptions {
            rate_hz: Some(1000.0),
            ..channel("QPD/x")
        },
    )
    .unwrap();
    assert_eq!(t.rate_hz, 1000.0);
    assert_bits(&t.samples, &npy_f64("qpd__QPD__x.npy"), "with a given rate");
}

#[test]
fn mixed_rates_are_refused_when_read_together() {
    let path = fixture("mixed_rates.tdms");
    let one = |name: &str| ReadOptions {
        min_samples: 1,
        ..channel(name)
    };
    let x = read_path(&path, &one("QPD/x")).unwrap();
    let y = read_path(&path, &one("QPD/y")).unwrap();
    assert_eq!((x.samples.len(), y.samples.len()), (100, 50));
    assert_eq!(x.rate_hz, 1.0 / 1e-5);
    assert_eq!(y.rate_hz, 1.0 / 2e-5);
    let e = read_path(
        &path,
        &ReadOptions {
            reference_column: Some(ColumnSelector::Name("QPD/y".into())),
            ..one("QPD/x")
        },
    )
    .unwrap_err();
    assert_eq!(e.kind(), "mixed-rates", "{e}");
    assert!(
        e.to_string().contains("QPD/x") && e.to_string().contains("QPD/y"),
        "{e}"
    );
}

#[test]
fn a_truncated_file_is_an_error_at_every_cut() {
    let whole = bytes("qpd.tdms");
    let n = whole.len();
    for cut in [
        0,
        3,
        20,
        27,
        28,
        29,
        100,
        500,
        900,
        2000,
        n / 2,
        n - 8,
        n - 1,
    ] {
        let path = temp_file(&format!("cut_{cut}.tdms"), &whole[..cut]);
        let result = read_path(&path, &channel("QPD/x"));
        let e = result.expect_err(&format!("cut at {cut}"));
        assert!(
            matches!(e.kind(), "truncated" | "empty-input" | "bad-file"),
            "cut at {cut}: {} {e}",
            e.kind()
        );
        let in_memory = read(&whole[..cut], Format::Tdms, &channel("QPD/x"));
        assert!(in_memory.is_err(), "in memory, cut at {cut}");
    }
}

#[test]
fn an_unsupported_data_type_is_named() {
    // The raw data index of /'QPD'/'x' (length 20, type 10 = float64) in both segments, its
    // type changed to 4 = int64, which has the same size but does not convert exactly.
    let mut from = b"/'QPD'/'x'".to_vec();
    from.extend_from_slice(&[20, 0, 0, 0, 10, 0, 0, 0]);
    let mut to = b"/'QPD'/'x'".to_vec();
    to.extend_from_slice(&[20, 0, 0, 0, 4, 0, 0, 0]);
    let path = temp_file("int64.tdms", &patch_all(&bytes("qpd.tdms"), &from, &to));
    let e = read_path(&path, &channel("QPD/x")).unwrap_err();
    assert_eq!(e.kind(), "unsupported-data", "{e}");
    assert!(e.to_string().contains("int64"), "{e}");
    // The other channels of the file still read.
    let t = read_path(&path, &channel("QPD/y")).unwrap();
    assert_bits(
        &t.samples,
        &npy_f64("qpd__QPD__y.npy"),
        "QPD/y beside int64",
    );
}

#[test]
fn reference_channel_is_subtracted_sample_by_sample() {
    let t = read_path(
        &fixture("qpd.tdms"),
        &ReadOptions {
            reference_column: Some(ColumnSelector::Name("Reference/x".into())),
            ..channel("QPD/x")
        },
    )
    .unwrap();
    let (x, r) = (npy_f64("qpd__QPD__x.npy"), npy_f64("qpd__Reference__x.npy"));
    let want: Vec<f64> = x.iter().zip(&r).map(|(a, b)| a - b).collect();
    assert_bits(&t.samples, &want, "QPD/x - Reference/x");
    assert_eq!(t.source.column.as_deref(), Some("QPD/x - Reference/x"));
}
