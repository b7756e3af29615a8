//! Reading every supported layout into a `Trace`, checked against values written by hand
//! into the inputs (or, for the reference series, against the file's own text and the rate
//! documented in tests/data/README.md).

use std::path::{Path, PathBuf};

use driftlab::trace::{
    ColumnSelector, Format, ReadOptions, Trace, TraceError, Unit, format_from_extension, read,
    read_path, sniff_format,
};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

fn tmp(name: &str) -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("trace_read_{}_{name}", std::process::id()))
}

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

fn csv(text: &str, o: &ReadOptions) -> Result<Trace, TraceError> {
    read(text.as_bytes(), Format::Csv, o)
}

#[test]
// The literals are the file's own text (17 significant digits), kept as written there.
#[allow(clippy::excessive_precision)]
fn reference_series_column_z_nm() {
    let o = ReadOptions {
        column: Some("z_nm".parse().unwrap()),
        ..ReadOptions::default()
    };
    let t = read_path(&data("ref_series.csv"), &o).unwrap();
    assert_eq!(t.samples.len(), 20000);
    // 100 kHz per tests/data/README.md, from the t_s column printed with 5 decimals.
    assert_eq!(t.rate_hz, 100000.0);
    assert_eq!(t.samples[0], 28.40786268266044);
    // The file's last line: 19999,0.19999,-6.6061544958248621,-6.1405091859936842
    assert_eq!(t.samples[19999], -6.6061544958248621);
    assert_eq!(t.unit, Unit::Nm);
    assert_eq!(t.source.format, Some(Format::Csv));
    assert_eq!(t.source.column.as_deref(), Some("z_nm"));
    assert_eq!(t.source.name.as_deref(), Some("ref_series.csv"));
    assert!((t.duration_s() - 0.2).abs() < 1e-12);
}

#[test]
fn reference_series_by_index_and_with_agreeing_rate() {
    let by_name = read_path(
        &data("ref_series.csv"),
        &ReadOptions {
            column: Some(ColumnSelector::Name("x_nm".into())),
            ..ReadOptions::default()
        },
    )
    .unwrap();
    let by_index = read_path(
        &data("ref_series.csv"),
        &ReadOptions {
            column: Some(ColumnSelector::Index(3)),
            rate_hz: Some(1e5),
            ..ReadOptions::default()
        },
    )
    .unwrap();
    assert_eq!(by_name.samples, by_index.samples);
    assert_eq!(by_index.samples[0], 23.184928398594558);
    assert_eq!(by_index.rate_hz, 1e5);
}

#[test]
fn column_selector_parsing_and_display() {
    assert_eq!(
        "2".parse::<ColumnSelector>().unwrap(),
        ColumnSelector::Index(2)
    );
    assert_eq!(
        "z_nm".parse::<ColumnSelector>().unwrap(),
        ColumnSelector::Name("z_nm".into())
    );
    assert_eq!(
        "2a".parse::<ColumnSelector>().unwrap(),
        ColumnSelector::Name("2a".into())
    );
    assert_eq!(ColumnSelector::Index(7).to_string(), "7");
    assert_eq!(ColumnSelector::Name("t_s".into()).to_string(), "t_s");
    assert_eq!(ReadOptions::default().min_samples, 20);
}

#[test]
fn separators_are_detected() {
    let expected = vec![1.5, -2.25, 3.0, 4e-3];
    let layouts = [
        "t,x\n0,1.5\n0.5,-2.25\n1.0,3.0\n1.5,4e-3\n",
        "t;x\n0;1.5\n0.5;-2.25\n1.0;3.0\n1.5;4e-3\n",
        "t\tx\n0\t1.5\n0.5\t-2.25\n1.0\t3.0\n1.5\t4e-3\n",
        "t   x\n0  1.5\n 0.5 -2.25\n1.0\t 3.0\n1.5   4e-3  \n",
        "t, x\n0 , 1.5\n0.5, -2.25\n1.0 ,3.0\n1.5,4e-3\n",
        "\"t\",\"x\"\n\"0\",\"1.5\"\n0.5,-2.25\n1.0,3.0\n1.5,4e-3\n",
    ];
    for text in layouts {
        let t = csv(text, &opts()).unwrap_or_else(|e| panic!("{text:?}: {e}"));
        assert_eq!(t.samples, expected, "{text:?}");
        assert_eq!(t.rate_hz, 2.0, "{text:?}");
        assert_eq!(t.source.column.as_deref(), Some("x"));
    }
}

#[test]
fn comments_blank_lines_crlf_and_bom() {
    let text = "\u{feff}# recorded by the QPD\r\n\r\n# second comment\r\nx_nm\r\n1.0 # first\r\n\r\n2.0\r\n# mid comment\r\n3.0#trailing\r\n";
    let t = csv(text, &with_rate(10.0)).unwrap();
    assert_eq!(t.samples, vec![1.0, 2.0, 3.0]);
    assert_eq!(t.source.column.as_deref(), Some("x_nm"));
}

#[test]
fn no_header_single_column_and_by_index() {
    let t = csv("1\n2\n3\n", &with_rate(1.0)).unwrap();
    assert_eq!(t.samples, vec![1.0, 2.0, 3.0]);
    assert_eq!(t.source.column.as_deref(), Some("0"));
    // The only column is the signal even when its name looks like an index.
    let t = csv("n\n4\n5\n", &with_rate(1.0)).unwrap();
    assert_eq!(t.samples, vec![4.0, 5.0]);

    let o = ReadOptions {
        column: Some(ColumnSelector::Index(1)),
        time_column: Some(ColumnSelector::Index(0)),
        ..opts()
    };
    let t = csv("0.000 10\n0.001 20\n0.002 30\n", &o).unwrap();
    assert_eq!(t.samples, vec![10.0, 20.0, 30.0]);
    assert_eq!(t.rate_hz, 1000.0);
}

#[test]
fn numpy_savetxt_commented_header_is_used() {
    // np.savetxt(f, a, delimiter=",", header="t_s,z_nm") writes the header as a comment.
    let text = "# t_s,z_nm\n0.0e+00,1.0e+00\n1.0e-03,2.0e+00\n2.0e-03,3.0e+00\n";
    let t = csv(text, &opts()).unwrap();
    assert_eq!(t.samples, vec![1.0, 2.0, 3.0]);
    assert_eq!(t.rate_hz, 1000.0);
    assert_eq!(t.source.column.as_deref(), Some("z_nm"));
}

#[test]
fn pandas_index_column_is_skipped() {
    let text = ",t_s,z_nm\n0,0.0,5.0\n1,0.25,6.0\n2,0.5,7.0\n";
    let t = csv(text, &opts()).unwrap();
    assert_eq!(t.samples, vec![5.0, 6.0, 7.0]);
    assert_eq!(t.rate_hz, 4.0);
}

#[test]
fn time_units_in_header() {
    let t = csv("time [ms],x\n0,1\n0.1,2\n0.2,3\n", &opts()).unwrap();
    assert_eq!(t.rate_hz, 10000.0);
    let t = csv("t_us,x\n0,1\n10,2\n20,3\n", &opts()).unwrap();
    assert_eq!(t.rate_hz, 100000.0);
    let o = ReadOptions {
        time_column: Some(ColumnSelector::Name("clock_ms".into())),
        ..opts()
    };
    let t = csv("clock_ms,x\n0,1\n0.5,2\n1.0,3\n", &o).unwrap();
    assert_eq!(t.rate_hz, 2000.0);
}

#[test]
fn rate_from_a_time_column_printed_coarsely() {
    // 3 kHz printed with 5 decimals: steps alternate between 0.00033 and 0.00034 s.
    let mut text = String::from("t_s,x_nm\n");
    for i in 0..3000 {
        text.push_str(&format!("{:.5},{}\n", i as f64 / 3000.0, i));
    }
    let t = csv(&text, &opts()).unwrap();
    assert_eq!(t.rate_hz, 3000.0);
    assert_eq!(t.samples.len(), 3000);
}

#[test]
fn metadata_comments() {
    let text = "# rate_hz: 2500\n# unit: um\nx\n1\n2\n";
    let t = csv(text, &opts()).unwrap();
    assert_eq!(t.rate_hz, 2500.0);
    assert_eq!(t.unit, Unit::Um);
    assert_eq!(t.samples, vec![1000.0, 2000.0]);
    let text = "# rate_hz = 10\n# unit = V\n# scale_nm_per_v = 20\n0.5\n-0.25\n";
    let t = csv(text, &opts()).unwrap();
    assert_eq!(
        (t.rate_hz, t.unit, t.scale_nm_per_v),
        (10.0, Unit::V, Some(20.0))
    );
    assert_eq!(t.samples, vec![10.0, -5.0]);
}

#[test]
fn unit_conversion_um_and_volts() {
    let t = csv("x_um\n0.001\n-2.5\n", &with_rate(1.0)).unwrap();
    assert_eq!(t.unit, Unit::Um);
    assert_eq!(t.samples, vec![1.0, -2500.0]);

    let o = ReadOptions {
        unit: Some(Unit::Um),
        ..with_rate(1.0)
    };
    let t = csv("x\n0.5\n", &o).unwrap();
    assert_eq!(t.samples, vec![500.0]);

    let o = ReadOptions {
        unit: Some(Unit::V),
        scale_nm_per_v: Some(125.0),
        ..with_rate(1.0)
    };
    let t = csv("qpd\n0.5\n-0.004\n", &o).unwrap();
    assert_eq!(t.unit, Unit::V);
    assert_eq!(t.scale_nm_per_v, Some(125.0));
    assert_eq!(t.samples, vec![62.5, -0.5]);

    // A scale without V is ignored for the conversion and not reported.
    let o = ReadOptions {
        scale_nm_per_v: Some(3.0),
        ..with_rate(1.0)
    };
    let t = csv("x_nm\n2\n", &o).unwrap();
    assert_eq!((t.samples[0], t.scale_nm_per_v), (2.0, None));
}

#[test]
fn json_object_and_bare_array() {
    let text = r#"{"rate_hz": 1000, "unit": "nm", "samples": [1, 2.5, -3e2], "note": {"x": [1]}}"#;
    let t = read(text.as_bytes(), Format::Json, &opts()).unwrap();
    assert_eq!((t.rate_hz, t.unit), (1000.0, Unit::Nm));
    assert_eq!(t.samples, vec![1.0, 2.5, -300.0]);
    assert_eq!(t.source.format, Some(Format::Json));

    let t = read(&b"[0.25, 0.5]"[..], Format::Json, &with_rate(8.0)).unwrap();
    assert_eq!(t.samples, vec![0.25, 0.5]);
    assert_eq!(t.rate_hz, 8.0);

    let text = r#"{"samples": [1, 2], "unit": "V", "scale_nm_per_v": 40.0, "rate_hz": null}"#;
    let t = read(text.as_bytes(), Format::Json, &with_rate(5.0)).unwrap();
    assert_eq!(
        (t.unit, t.scale_nm_per_v, t.rate_hz),
        (Unit::V, Some(40.0), 5.0)
    );
    assert_eq!(t.samples, vec![40.0, 80.0]);

    // The same value stated twice is not a conflict.
    let text = r#"{"rate_hz": 5, "unit": "um", "samples": [1]}"#;
    let o = ReadOptions {
        unit: Some(Unit::Um),
        ..with_rate(5.0)
    };
    let t = read(text.as_bytes(), Format::Json, &o).unwrap();
    assert_eq!(t.samples, vec![1000.0]);
}

#[test]
fn raw_f32_and_f64() {
    let values = [1.5f64, -2.0, 1e-300, 12345.678];
    let bytes64: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    let t = read(&bytes64[..], Format::F64, &with_rate(50.0)).unwrap();
    assert_eq!(t.samples, values);
    assert_eq!(t.source.format, Some(Format::F64));

    let values32 = [1.5f32, -2.0, 0.1, 3.4e38];
    let bytes32: Vec<u8> = values32.iter().flat_map(|v| v.to_le_bytes()).collect();
    let o = ReadOptions {
        unit: Some(Unit::Um),
        ..with_rate(50.0)
    };
    let t = read(&bytes32[..], Format::F32, &o).unwrap();
    let expected: Vec<f64> = values32.iter().map(|&v| v as f64 * 1000.0).collect();
    assert_eq!(t.samples, expected);
}

/// A reader that hands out one byte per call, to exercise samples split across reads.
struct Trickle<'a>(&'a [u8]);

impl std::io::Read for Trickle<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.0.is_empty() || buf.is_empty() {
            return Ok(0);
        }
        buf[0] = self.0[0];
        self.0 = &self.0[1..];
        Ok(1)
    }
}

#[test]
fn raw_samples_split_across_reads() {
    let values: Vec<f64> = (0..100).map(|i| i as f64 * 0.5 - 7.0).collect();
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    let t = read(Trickle(&bytes), Format::F64, &with_rate(1.0)).unwrap();
    assert_eq!(t.samples, values);
    let t = read(Trickle(b"x\n1\n2\n"), Format::Csv, &with_rate(1.0)).unwrap();
    assert_eq!(t.samples, vec![1.0, 2.0]);
}

#[test]
fn extensions_and_sniffing() {
    assert_eq!(format_from_extension("a.CSV"), Some(Format::Csv));
    assert_eq!(format_from_extension("a.tsv"), Some(Format::Csv));
    assert_eq!(format_from_extension("a.txt"), Some(Format::Csv));
    assert_eq!(format_from_extension("a.dat"), Some(Format::Csv));
    assert_eq!(format_from_extension("a.f32"), Some(Format::F32));
    assert_eq!(format_from_extension("a.f64"), Some(Format::F64));
    assert_eq!(format_from_extension("a.npy"), Some(Format::Npy));
    assert_eq!(format_from_extension("a.json"), Some(Format::Json));
    assert_eq!(format_from_extension("a.bin"), None);
    assert_eq!(format_from_extension("noext"), None);
    assert_eq!(sniff_format(b"\x93NUMPY\x01\x00"), Some(Format::Npy));
    assert_eq!(sniff_format(b"  {\"samples\": []}"), Some(Format::Json));
    assert_eq!(sniff_format(b"t,x\n0,1\n"), Some(Format::Csv));
    assert_eq!(sniff_format(&1.5f64.to_le_bytes()), None);
    assert_eq!("tsv".parse::<Format>().unwrap(), Format::Csv);
    assert_eq!(Format::F64.to_string(), "f64");
    assert_eq!("µm".parse::<Unit>().unwrap(), Unit::Um);
    assert_eq!(Unit::V.to_string(), "V");

    // A file without a known extension is sniffed.
    let path = tmp("sniffed_trace");
    std::fs::write(&path, "# rate_hz: 4\nx\n1\n2\n").unwrap();
    let t = read_path(&path, &opts()).unwrap();
    assert_eq!(t.samples, vec![1.0, 2.0]);
    let path = tmp("sniffed.data");
    std::fs::write(&path, r#"{"rate_hz": 2, "samples": [3]}"#).unwrap();
    let t = read_path(&path, &opts()).unwrap();
    assert_eq!(t.samples, vec![3.0]);
    // An explicit format beats the extension.
    let path = tmp("raw.bin");
    std::fs::write(&path, 2.5f64.to_le_bytes()).unwrap();
    let o = ReadOptions {
        format: Some(Format::F64),
        ..with_rate(1.0)
    };
    assert_eq!(read_path(&path, &o).unwrap().samples, vec![2.5]);
}

#[test]
fn unit_serde_names() {
    assert_eq!(serde_json::to_string(&Unit::V).unwrap(), "\"V\"");
    assert_eq!(serde_json::to_string(&Unit::Um).unwrap(), "\"um\"");
    assert_eq!(serde_json::from_str::<Unit>("\"v\"").unwrap(), Unit::V);
}
