//! Write, then read back: samples, rate and unit must come back. For nm in the f64-carrying
//! formats (CSV, f64, npy, JSON) the samples must be bit-identical; um and V go through a
//! division and a multiplication and must come back within one ulp; f32 must equal the
//! f32-rounded input.

use std::path::{Path, PathBuf};

use driftlab::trace::{
    Format, ReadOptions, Trace, Unit, WriteOptions, read, read_path, write, write_path,
};

/// Deterministic awkward values: wide magnitudes, both signs, values with 17 significant
/// digits, a negative zero and, where `subnormal`, a subnormal.
fn awkward(n: usize, subnormal: bool) -> Vec<f64> {
    let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut out: Vec<f64> = (0..n)
        .map(|i| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let mantissa = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            let exponent = ((i * 7) % 41) as i32 - 20;
            mantissa * 10f64.powi(exponent)
        })
        .collect();
    out[0] = 28.40786268266044;
    out[1] = -0.0;
    out[2] = 1e-300;
    // the largest magnitude the readers accept is 1e50 nm (src/trace/limits.rs)
    out[3] = -9.999999999999999e49;
    if subnormal {
        out[4] = 4.9e-324;
    }
    out
}

fn tmp(name: &str) -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("trace_rt_{}_{name}", std::process::id()))
}

fn roundtrip(
    samples: &[f64],
    rate: f64,
    format: Format,
    w: &WriteOptions,
    r: &ReadOptions,
) -> Trace {
    let mut bytes = Vec::new();
    write(&mut bytes, samples, rate, format, w).unwrap();
    read(&bytes[..], format, r).unwrap_or_else(|e| panic!("{format:?} {w:?}: {e}"))
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn within_ulp(a: &[f64], b: &[f64]) {
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        let ulp = (x.abs().max(y.abs()) * f64::EPSILON).max(f64::MIN_POSITIVE);
        assert!((x - y).abs() <= ulp, "sample {i}: {x} vs {y}");
    }
}

fn opts() -> ReadOptions {
    ReadOptions {
        min_samples: 1,
        ..ReadOptions::default()
    }
}

#[test]
fn nm_is_bit_exact_in_every_f64_format() {
    let samples = awkward(500, true);
    let rate = 123456.789;
    let with_rate = ReadOptions {
        rate_hz: Some(rate),
        ..opts()
    };
    let w = WriteOptions::default();
    // CSV and JSON carry the rate themselves; raw and npy need it given.
    for (format, r) in [
        (Format::Csv, &opts()),
        (Format::Json, &opts()),
        (Format::F64, &with_rate),
        (Format::Npy, &with_rate),
    ] {
        let t = roundtrip(&samples, rate, format, &w, r);
        assert_eq!(bits(&t.samples), bits(&samples), "{format:?}");
        assert_eq!(t.rate_hz, rate, "{format:?}");
        assert_eq!(t.unit, Unit::Nm, "{format:?}");
    }
}

#[test]
fn csv_with_time_column() {
    let samples = awkward(1000, true);
    for rate in [100000.0, 3000.0, 1.0 / 3.0, 44100.0, 1e9] {
        let w = WriteOptions {
            with_time_column: true,
            ..WriteOptions::default()
        };
        let mut bytes = Vec::new();
        write(&mut bytes, &samples, rate, Format::Csv, &w).unwrap();
        let text = String::from_utf8(bytes.clone()).unwrap();
        assert!(text.contains("\nt_s,x_nm\n"), "{}", &text[..80]);
        let t = read(&bytes[..], Format::Csv, &opts()).unwrap();
        assert_eq!(bits(&t.samples), bits(&samples), "rate {rate}");
        assert_eq!(t.rate_hz, rate);
        // Without the rate comment, the rate comes from the time column alone.
        let stripped: String = text
            .lines()
            .filter(|l| !l.starts_with("# rate_hz"))
            .map(|l| format!("{l}\n"))
            .collect();
        let t = read(stripped.as_bytes(), Format::Csv, &opts()).unwrap();
        assert!(
            (t.rate_hz / rate - 1.0).abs() < 1e-12,
            "rate {rate}: {}",
            t.rate_hz
        );
        assert_eq!(t.source.column.as_deref(), Some("x_nm"));
    }
}

#[test]
fn um_and_volts_within_one_ulp() {
    let samples = awkward(400, false);
    let rate = 2000.0;
    let um = WriteOptions {
        unit: Unit::Um,
        ..WriteOptions::default()
    };
    let v = WriteOptions {
        unit: Unit::V,
        scale_nm_per_v: Some(47.3),
        ..WriteOptions::default()
    };
    let with_rate = ReadOptions {
        rate_hz: Some(rate),
        ..opts()
    };
    // Formats that store the unit read it back on their own.
    for format in [Format::Csv, Format::Json] {
        let t = roundtrip(&samples, rate, format, &um, &opts());
        assert_eq!(t.unit, Unit::Um);
        within_ulp(&t.samples, &samples);
        let t = roundtrip(&samples, rate, format, &v, &opts());
        assert_eq!((t.unit, t.scale_nm_per_v), (Unit::V, Some(47.3)));
        within_ulp(&t.samples, &samples);
    }
    // Raw and npy need unit (and scale) again.
    for format in [Format::F64, Format::Npy] {
        let r = ReadOptions {
            unit: Some(Unit::Um),
            ..with_rate.clone()
        };
        within_ulp(
            &roundtrip(&samples, rate, format, &um, &r).samples,
            &samples,
        );
        let r = ReadOptions {
            unit: Some(Unit::V),
            scale_nm_per_v: Some(47.3),
            ..with_rate.clone()
        };
        within_ulp(&roundtrip(&samples, rate, format, &v, &r).samples, &samples);
    }
    // Values checked by hand: 1500 nm written as um is 1.5.
    let mut bytes = Vec::new();
    write(&mut bytes, &[1500.0], 1.0, Format::Json, &um).unwrap();
    assert_eq!(
        String::from_utf8(bytes).unwrap(),
        "{\"rate_hz\":1.0,\"unit\":\"um\",\"samples\":[1.5]}\n"
    );
}

#[test]
fn f32_rounds_to_single_precision() {
    let samples: Vec<f64> = awkward(300, false)
        .iter()
        .map(|x| x.clamp(-1e30, 1e30))
        .collect();
    let r = ReadOptions {
        rate_hz: Some(10.0),
        ..opts()
    };
    let t = roundtrip(&samples, 10.0, Format::F32, &WriteOptions::default(), &r);
    let expected: Vec<f64> = samples.iter().map(|&x| x as f32 as f64).collect();
    assert_eq!(bits(&t.samples), bits(&expected));
    // f32 data is exact once it is f32.
    let t2 = roundtrip(&t.samples, 10.0, Format::F32, &WriteOptions::default(), &r);
    assert_eq!(bits(&t2.samples), bits(&t.samples));
}

#[test]
fn files_by_extension() {
    let samples = awkward(64, true);
    let rate = 50000.0;
    for (ext, needs_rate) in [
        ("csv", false),
        ("json", false),
        ("f64", true),
        ("npy", true),
        ("f32", true),
    ] {
        let path = tmp(&format!("trace.{ext}"));
        // f32 cannot hold the -1e50 of the awkward set; the others must.
        let samples: Vec<f64> = if ext == "f32" {
            samples.iter().map(|x| x.clamp(-1e30, 1e30)).collect()
        } else {
            samples.clone()
        };
        write_path(&path, &samples, rate, None, &WriteOptions::default()).unwrap();
        let r = ReadOptions {
            rate_hz: needs_rate.then_some(rate),
            ..opts()
        };
        let t = read_path(&path, &r).unwrap();
        assert_eq!(t.rate_hz, rate, "{ext}");
        assert_eq!(t.samples.len(), samples.len(), "{ext}");
        assert_eq!(
            t.source.name.as_deref(),
            path.file_name().and_then(|n| n.to_str())
        );
        if ext != "f32" {
            assert_eq!(bits(&t.samples), bits(&samples), "{ext}");
        }
    }
    let err = write_path(
        &tmp("trace.bin"),
        &samples,
        rate,
        None,
        &WriteOptions::default(),
    )
    .unwrap_err();
    assert_eq!(err.kind(), "unknown-format");
}

#[test]
fn npy_output_follows_the_spec() {
    let mut bytes = Vec::new();
    write(
        &mut bytes,
        &[1.0, -2.5],
        1.0,
        Format::Npy,
        &WriteOptions::default(),
    )
    .unwrap();
    assert_eq!(&bytes[..6], b"\x93NUMPY");
    let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(&bytes[10..10 + header_len]).unwrap();
    assert!(header.contains("'descr': '<f8'"), "{header}");
    assert!(header.contains("'fortran_order': False"), "{header}");
    assert!(header.contains("'shape': (2,"), "{header}");
    let data = &bytes[10 + header_len..];
    assert_eq!(data.len(), 16);
    assert_eq!(f64::from_le_bytes(data[8..16].try_into().unwrap()), -2.5);
}

#[test]
fn reference_series_survives_a_round_trip() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/ref_series.csv");
    let o = ReadOptions {
        column: Some("z_nm".parse().unwrap()),
        ..ReadOptions::default()
    };
    let t = read_path(&path, &o).unwrap();
    let w = WriteOptions {
        with_time_column: true,
        ..WriteOptions::default()
    };
    for format in [Format::Csv, Format::Json, Format::F64, Format::Npy] {
        let r = ReadOptions {
            rate_hz: Some(t.rate_hz),
            ..ReadOptions::default()
        };
        let back = roundtrip(&t.samples, t.rate_hz, format, &w, &r);
        assert_eq!(bits(&back.samples), bits(&t.samples), "{format:?}");
        assert_eq!(back.rate_hz, 100000.0);
    }
}

/// The CSV header names the channel the samples came from, with the output's unit, and the
/// file reads back as that channel at the same rate; names the reader would take for a time,
/// an index or a number, or that would break the row, fall back to `x`.
#[test]
fn csv_header_names_the_channel() {
    let samples = awkward(300, false);
    let rate = 5000.0;
    for (channel, unit, header) in [
        (Some("z_nm"), Unit::Nm, "t_s,z_nm"),
        (Some("z_nm"), Unit::Um, "t_s,z_um"),
        (Some("x (um)"), Unit::Nm, "t_s,x_nm"),
        (Some("QPD/x"), Unit::Nm, "t_s,QPD/x_nm"),
        (
            Some("Force HF/Force 1x"),
            Unit::Nm,
            "t_s,Force HF/Force 1x_nm",
        ),
        (Some("bead_2_nm"), Unit::Nm, "t_s,bead_2_nm"),
        (None, Unit::Nm, "t_s,x_nm"),
        (Some("t"), Unit::Nm, "t_s,x_nm"),
        (Some("time_ms"), Unit::Nm, "t_s,x_nm"),
        (Some("index"), Unit::Nm, "t_s,x_nm"),
        (Some("3"), Unit::Nm, "t_s,x_nm"),
        (Some("a,b"), Unit::Nm, "t_s,x_nm"),
        (Some("#z"), Unit::Nm, "t_s,x_nm"),
    ] {
        let w = WriteOptions {
            unit,
            with_time_column: true,
            channel: channel.map(str::to_string),
            ..WriteOptions::default()
        };
        let mut bytes = Vec::new();
        write(&mut bytes, &samples, rate, Format::Csv, &w).unwrap();
        let text = String::from_utf8(bytes.clone()).unwrap();
        let first = text.lines().find(|l| !l.starts_with('#')).unwrap();
        assert_eq!(first, header, "{channel:?} in {unit}");
        // Read back with nothing given: the time column is found, the channel is the only
        // other column, and the rate is the file's.
        let t = read(&bytes[..], Format::Csv, &opts()).unwrap();
        assert_eq!(t.source.column.as_deref(), header.strip_prefix("t_s,"));
        assert_eq!(t.unit, unit, "{channel:?}");
        assert_eq!(t.rate_hz, rate);
        assert_eq!(t.samples.len(), samples.len());
        if unit == Unit::Nm {
            assert_eq!(bits(&t.samples), bits(&samples), "{channel:?}");
        }
    }
}
