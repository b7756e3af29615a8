//! Reading every channel of a file at once (`read_channels`): the npTDMS and h5py fixtures of
//! tests/data/formats give, channel by channel, the samples those tools read back (the
//! `.npy` files, bit for bit); CSV and 2-D npy files give their data columns (time and index
//! columns left out) with the values written into them; a volt channel without a calibration
//! is kept in volts; and the errors: mixed rates, too many samples together, a reference
//! channel subtracted from each and left out.

use driftlab::trace::{
    ColumnSelector, Format, ReadOptions, Unit, is_position_channel, list_channels, read_channels,
};

use super::formats_support::{assert_bits, fixture, npy_f64, temp_file};

const NO_LIMIT: u64 = u64::MAX;

fn names(traces: &[driftlab::trace::Trace]) -> Vec<String> {
    traces
        .iter()
        .map(|t| t.source.column.clone().unwrap_or_default())
        .collect()
}

#[test]
fn every_tdms_channel_matches_nptdms_bit_for_bit() {
    let path = fixture("qpd.tdms");
    let all = read_channels(&path, Format::Tdms, &ReadOptions::default(), NO_LIMIT).unwrap();
    assert_eq!(
        names(&all),
        ["QPD/x", "QPD/y", "QPD/sum", "Reference/x"],
        "file order, full names"
    );
    for t in &all {
        let name = t.source.column.as_deref().unwrap();
        let want = npy_f64(&format!("qpd__{}.npy", name.replace('/', "__")));
        assert_bits(&t.samples, &want, name);
        assert_eq!(t.rate_hz, 1.0 / 1e-5, "{name}");
        assert_eq!(t.source.format, Some(Format::Tdms));
    }
    // QPD/sum is in volts and no calibration was given: it is kept in volts.
    assert_eq!((all[2].unit, all[2].scale_nm_per_v), (Unit::V, None));
    assert_eq!(all[0].unit, Unit::Nm);
    let scaled = ReadOptions {
        scale_nm_per_v: Some(2.0),
        ..ReadOptions::default()
    };
    let all = read_channels(&path, Format::Tdms, &scaled, NO_LIMIT).unwrap();
    let want: Vec<f64> = npy_f64("qpd__QPD__sum.npy")
        .iter()
        .map(|v| v * 2.0)
        .collect();
    assert_bits(&all[2].samples, &want, "QPD/sum at 2 nm/V");
    assert_eq!(all[2].scale_nm_per_v, Some(2.0));
}

#[test]
fn every_hdf5_dataset_matches_h5py_bit_for_bit() {
    for stem in ["bluelake", "bluelake_chunked"] {
        let path = fixture(&format!("{stem}.h5"));
        let all = read_channels(&path, Format::Hdf5, &ReadOptions::default(), NO_LIMIT).unwrap();
        assert_eq!(
            names(&all),
            [
                "Force HF/Force 1x",
                "Force HF/Force 1y",
                "Force HF/Force 2x"
            ],
            "{stem}"
        );
        for t in &all {
            let name = t.source.column.as_deref().unwrap();
            let want = npy_f64(&format!("{stem}__{}.npy", name.replace('/', "__")));
            assert_bits(&t.samples, &want, &format!("{stem} {name}"));
            assert_eq!(t.rate_hz, 78125.0);
        }
    }
}

#[test]
fn a_reference_channel_is_subtracted_from_each_and_left_out() {
    let opts = ReadOptions {
        reference_column: Some(ColumnSelector::Name("Reference/x".into())),
        // QPD/sum is in volts; a calibration of 1 nm/V keeps its values as npTDMS gives them.
        scale_nm_per_v: Some(1.0),
        ..ReadOptions::default()
    };
    let all = read_channels(&fixture("qpd.tdms"), Format::Tdms, &opts, NO_LIMIT).unwrap();
    assert_eq!(
        names(&all),
        [
            "QPD/x - Reference/x",
            "QPD/y - Reference/x",
            "QPD/sum - Reference/x"
        ]
    );
    let r = npy_f64("qpd__Reference__x.npy");
    for (t, stem) in all.iter().zip(["x", "y", "sum"]) {
        let s = npy_f64(&format!("qpd__QPD__{stem}.npy"));
        let want: Vec<f64> = s.iter().zip(&r).map(|(a, b)| a - b).collect();
        assert_bits(&t.samples, &want, stem);
    }
}

#[test]
fn mixed_rates_and_the_sample_limit_are_errors() {
    let one = ReadOptions {
        min_samples: 1,
        ..ReadOptions::default()
    };
    let e = read_channels(&fixture("mixed_rates.tdms"), Format::Tdms, &one, NO_LIMIT).unwrap_err();
    assert_eq!(e.kind(), "mixed-rates", "{e}");
    assert!(e.to_string().contains("QPD/y"), "{e}");
    let path = fixture("qpd.tdms");
    let n = npy_f64("qpd__QPD__x.npy").len() as u64;
    assert_eq!(
        read_channels(&path, Format::Tdms, &one, 4 * n)
            .unwrap()
            .len(),
        4
    );
    let e = read_channels(&path, Format::Tdms, &one, 4 * n - 1).unwrap_err();
    assert_eq!(e.kind(), "too-many-samples", "{e}");
}

#[test]
fn csv_data_columns_leave_out_time_and_index() {
    let mut text = String::from("k,t_s,x_nm,y_um,label,sum_V\n");
    for k in 0..30 {
        let t = k as f64 * 1e-3;
        text.push_str(&format!("{k},{t},{}.5,{}.25,a,{}\n", k, k * 2, k * 3));
    }
    let path = temp_file("channels.csv", text.as_bytes());
    let opts = ReadOptions {
        scale_nm_per_v: Some(100.0),
        ..ReadOptions::default()
    };
    let listed = list_channels(&path, Format::Csv, &opts).unwrap();
    let listed: Vec<&str> = listed.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(listed, ["x_nm", "y_um", "sum_V"]);
    let all = read_channels(&path, Format::Csv, &opts, NO_LIMIT).unwrap();
    assert_eq!(names(&all), ["x_nm", "y_um", "sum_V"]);
    for k in 0..30 {
        assert_eq!(all[0].samples[k], k as f64 + 0.5);
        assert_eq!(all[1].samples[k], (k as f64 * 2.0 + 0.25) * 1000.0);
        assert_eq!(all[2].samples[k], k as f64 * 3.0 * 100.0);
    }
    assert!((all[0].rate_hz - 1000.0).abs() < 1e-6);
    let positions: Vec<&str> = listed
        .iter()
        .copied()
        .filter(|n| is_position_channel(n))
        .collect();
    assert_eq!(positions, ["x_nm", "y_um"]);
}

#[test]
fn headerless_csv_and_2d_npy_columns_are_named_by_index() {
    let text: String = (0..25).map(|k| format!("{k} {}\n", 2 * k)).collect();
    let path = temp_file("headerless.txt", text.as_bytes());
    let opts = ReadOptions {
        rate_hz: Some(10.0),
        ..ReadOptions::default()
    };
    let all = read_channels(&path, Format::Csv, &opts, NO_LIMIT).unwrap();
    assert_eq!(names(&all), ["0", "1"]);
    assert_eq!(all[1].samples[3], 6.0);

    // A (25, 3) C-order f8 array: column 0 a time axis, columns 1 and 2 signals.
    let mut dict = "{'descr': '<f8', 'fortran_order': False, 'shape': (25, 3), }".to_string();
    let unpadded = 10 + dict.len() + 1;
    dict.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    dict.push('\n');
    let mut npy = b"\x93NUMPY\x01\x00".to_vec();
    npy.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    npy.extend_from_slice(dict.as_bytes());
    for k in 0..25 {
        for v in [k as f64 * 0.01, k as f64, -(k as f64)] {
            npy.extend_from_slice(&v.to_le_bytes());
        }
    }
    let path = temp_file("channels.npy", &npy);
    let opts = ReadOptions {
        time_column: Some(ColumnSelector::Index(0)),
        ..ReadOptions::default()
    };
    let all = read_channels(&path, Format::Npy, &opts, NO_LIMIT).unwrap();
    assert_eq!(names(&all), ["1", "2"]);
    assert_eq!(all[1].samples[7], -7.0);
    assert!((all[0].rate_hz - 100.0).abs() < 1e-6);
}
