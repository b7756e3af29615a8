//! The HDF5 reader (Bluelake layout) against files written by h5py 3.16.0
//! (tests/data/formats, written by scripts/reference/formats.py), contiguous and chunked:
//! every channel bit-identical to the samples h5py reads back, the rate from the "Sample rate
//! (Hz)" attribute, and the errors for an unknown channel, a missing rate, mixed rates, a
//! truncated file and an unsupported Kind (on the fixture cut or patched byte-wise here; the
//! files have version-1 object headers, which carry no checksum).

use driftlab::trace::{ColumnSelector, Format, ReadOptions, read, read_path};

use super::formats_support::{assert_bits, bytes, fixture, npy_f64, patch_all, temp_file};

const CHANNELS: [&str; 3] = ["Force 1x", "Force 1y", "Force 2x"];

fn channel(name: &str) -> ReadOptions {
    ReadOptions {
        column: Some(ColumnSelector::Name(name.to_string())),
        ..ReadOptions::default()
    }
}

#[test]
fn every_channel_matches_h5py_bit_for_bit() {
    for stem in ["bluelake", "bluelake_chunked"] {
        for name in CHANNELS {
            let full = format!("Force HF/{name}");
            let t = read_path(&fixture(&format!("{stem}.h5")), &channel(&full)).expect(&full);
            let want = npy_f64(&format!("{stem}__Force HF__{name}.npy"));
            assert_bits(&t.samples, &want, &format!("{stem} {full}"));
            assert_eq!(t.rate_hz, 78125.0, "{stem} {full}");
            assert_eq!(t.source.format, Some(Format::Hdf5));
            assert_eq!(t.source.column.as_deref(), Some(full.as_str()));
        }
    }
}

#[test]
fn bare_names_and_in_memory_reads() {
    let want = npy_f64("bluelake_chunked__Force HF__Force 2x.npy");
    let t = read_path(&fixture("bluelake_chunked.h5"), &channel("Force 2x")).unwrap();
    assert_bits(&t.samples, &want, "bare name");
    let t = read(
        &bytes("bluelake_chunked.h5")[..],
        Format::Hdf5,
        &channel("Force HF/Force 2x"),
    )
    .unwrap();
    assert_bits(&t.samples, &want, "in memory");
}

#[test]
fn unknown_channel_lists_the_channels() {
    let e = read_path(&fixture("bluelake.h5"), &channel("Force 3x")).unwrap_err();
    assert_eq!(e.kind(), "unknown-column");
    let msg = e.to_string();
    assert!(
        msg.contains("Force HF/Force 1x, Force HF/Force 1y, Force HF/Force 2x"),
        "{msg}"
    );
}

#[test]
fn a_file_without_a_rate_needs_one() {
    let patched = patch_all(
        &bytes("bluelake.h5"),
        b"Sample rate (Hz)",
        b"Sample ratX (Hz)",
    );
    let path = temp_file("no_rate.h5", &patched);
    let e = read_path(&path, &channel("Force 1x")).unwrap_err();
    assert_eq!(e.kind(), "missing-rate", "{e}");
    let t = read_path(
        &path,
        &ReadOptions {
            rate_hz: Some(78125.0),
            ..channel("Force 1x")
        },
    )
    .unwrap();
    assert_bits(
        &t.samples,
        &npy_f64("bluelake__Force HF__Force 1x.npy"),
        "given rate",
    );
}

#[test]
fn mixed_rates_are_refused_when_read_together() {
    // The first "Sample rate (Hz)" value (int64 78125) set to 50000, for one dataset only.
    let mut data = bytes("bluelake.h5");
    let old = 78125i64.to_le_bytes();
    let at = data.windows(8).position(|w| w == old).expect("rate value");
    data[at..at + 8].copy_from_slice(&50_000i64.to_le_bytes());
    let path = temp_file("mixed.h5", &data);
    let rates: Vec<f64> = CHANNELS
        .iter()
        .map(|c| read_path(&path, &channel(c)).unwrap().rate_hz)
        .collect();
    assert_eq!(
        rates.iter().filter(|&&r| r == 50_000.0).count(),
        1,
        "{rates:?}"
    );
    let slow = CHANNELS[rates.iter().position(|&r| r == 50_000.0).unwrap()];
    let fast = CHANNELS.iter().find(|&&c| c != slow).unwrap();
    let e = read_path(
        &path,
        &ReadOptions {
            reference_column: Some(ColumnSelector::Name(slow.into())),
            ..channel(fast)
        },
    )
    .unwrap_err();
    assert_eq!(e.kind(), "mixed-rates", "{e}");
}

#[test]
fn a_truncated_file_is_an_error_at_every_cut() {
    for stem in ["bluelake", "bluelake_chunked"] {
        let whole = bytes(&format!("{stem}.h5"));
        let n = whole.len();
        for cut in [
            0,
            4,
            8,
            100,
            500,
            1000,
            2200,
            4000,
            6400,
            8000,
            n / 2,
            n - 100,
            n - 1,
        ] {
            let path = temp_file(&format!("{stem}_cut_{cut}.h5"), &whole[..cut]);
            let e = read_path(&path, &channel("Force HF/Force 2x"))
                .expect_err(&format!("{stem} cut at {cut}"));
            assert!(e.is_input_error(), "{stem} cut at {cut}: {e}");
        }
    }
}

#[test]
fn a_time_series_kind_is_unsupported() {
    let patched = patch_all(&bytes("bluelake.h5"), b"Continuous", b"TimeSeries");
    let path = temp_file("timeseries.h5", &patched);
    let e = read_path(&path, &channel("Force 1x")).unwrap_err();
    assert_eq!(e.kind(), "unsupported-data", "{e}");
    assert!(e.to_string().contains("TimeSeries"), "{e}");
}

#[test]
fn reference_channel_is_subtracted() {
    let t = read_path(
        &fixture("bluelake_chunked.h5"),
        &ReadOptions {
            reference_column: Some(ColumnSelector::Name("Force 2x".into())),
            ..channel("Force 1x")
        },
    )
    .unwrap();
    let a = npy_f64("bluelake_chunked__Force HF__Force 1x.npy");
    let b = npy_f64("bluelake_chunked__Force HF__Force 2x.npy");
    let want: Vec<f64> = a.iter().zip(&b).map(|(x, y)| x - y).collect();
    assert_bits(&t.samples, &want, "Force 1x - Force 2x");
}
