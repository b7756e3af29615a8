//! TDMS layouts npTDMS's writer does not produce, on files built byte by byte here from NI's
//! "TDMS File Format Internal Structure": interleaved raw data, big-endian segments
//! (`kTocBigEndian`, which also orders the lead-in's offsets), a segment without metadata
//! that repeats the previous one's layout, and DAQmx raw data (refused).

use driftlab::trace::{ColumnSelector, Format, ReadOptions, read};

const META: u32 = 1 << 1;
const NEW_LIST: u32 = 1 << 2;
const RAW: u32 = 1 << 3;
const INTERLEAVED: u32 = 1 << 5;
const BIG_ENDIAN: u32 = 1 << 6;

struct Writer {
    big: bool,
    out: Vec<u8>,
}

impl Writer {
    fn u32(&mut self, v: u32) {
        let b = if self.big {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        };
        self.out.extend_from_slice(&b);
    }
    fn u64(&mut self, v: u64) {
        let b = if self.big {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        };
        self.out.extend_from_slice(&b);
    }
    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32);
        self.out.extend_from_slice(s.as_bytes());
    }
}

/// One segment: `meta` (already encoded, may be empty) and `raw` bytes.
fn segment(toc: u32, meta: &[u8], raw: &[u8]) -> Vec<u8> {
    let big = toc & BIG_ENDIAN != 0;
    let mut w = Writer {
        big,
        out: b"TDSm".to_vec(),
    };
    w.out.extend_from_slice(&toc.to_le_bytes());
    w.u32(4713);
    w.u64((meta.len() + raw.len()) as u64);
    w.u64(meta.len() as u64);
    w.out.extend_from_slice(meta);
    w.out.extend_from_slice(raw);
    w.out
}

/// Metadata for channels /'g'/'a' (int16) and /'g'/'b' (float32), `n` values each, rate
/// 1 kHz; `index` overrides the raw data index word (0 repeats the previous one).
fn metadata(big: bool, n: u64, index: Option<u32>) -> Vec<u8> {
    let mut w = Writer {
        big,
        out: Vec::new(),
    };
    w.u32(2);
    for (path, ty) in [("/'g'/'a'", 2u32), ("/'g'/'b'", 9u32)] {
        w.string(path);
        match index {
            Some(word) => w.u32(word),
            None => {
                w.u32(20);
                w.u32(ty);
                w.u32(1);
                w.u64(n);
            }
        }
        w.u32(1);
        w.string("wf_increment");
        w.u32(10);
        let b = if big {
            1e-3f64.to_be_bytes()
        } else {
            1e-3f64.to_le_bytes()
        };
        w.out.extend_from_slice(&b);
    }
    w.out
}

fn values(n: usize) -> (Vec<i16>, Vec<f32>) {
    let a = (0..n).map(|i| (i as i16) * 37 - 500).collect();
    let b = (0..n).map(|i| i as f32 * 0.25 - 3.0).collect();
    (a, b)
}

fn channel(name: &str) -> ReadOptions {
    ReadOptions {
        column: Some(ColumnSelector::Name(name.into())),
        min_samples: 1,
        ..ReadOptions::default()
    }
}

fn check(file: &[u8], a: &[i16], b: &[f32]) {
    let ta = read(file, Format::Tdms, &channel("g/a")).unwrap();
    let tb = read(file, Format::Tdms, &channel("b")).unwrap();
    assert_eq!(
        ta.samples,
        a.iter().map(|&v| f64::from(v)).collect::<Vec<_>>()
    );
    assert_eq!(
        tb.samples,
        b.iter().map(|&v| f64::from(v)).collect::<Vec<_>>()
    );
    assert_eq!(ta.rate_hz, 1.0 / 1e-3);
}

#[test]
fn interleaved_little_and_big_endian() {
    let n = 30;
    let (a, b) = values(n);
    for big in [false, true] {
        let mut raw = Vec::new();
        for i in 0..n {
            if big {
                raw.extend_from_slice(&a[i].to_be_bytes());
                raw.extend_from_slice(&b[i].to_be_bytes());
            } else {
                raw.extend_from_slice(&a[i].to_le_bytes());
                raw.extend_from_slice(&b[i].to_le_bytes());
            }
        }
        let toc = META | NEW_LIST | RAW | INTERLEAVED | if big { BIG_ENDIAN } else { 0 };
        let file = segment(toc, &metadata(big, n as u64, None), &raw);
        check(&file, &a, &b);
    }
}

#[test]
fn contiguous_chunks_and_segments_that_repeat_the_layout() {
    // Segment 1: two chunks of 10 values per channel; segment 2: no metadata (same layout),
    // one chunk; segment 3: metadata whose indexes say "same as before", one chunk.
    let (a, b) = values(40);
    let chunk = |from: usize| {
        let mut raw = Vec::new();
        for v in &a[from..from + 10] {
            raw.extend_from_slice(&v.to_le_bytes());
        }
        for v in &b[from..from + 10] {
            raw.extend_from_slice(&v.to_le_bytes());
        }
        raw
    };
    let mut first = chunk(0);
    first.extend(chunk(10));
    let mut file = segment(META | NEW_LIST | RAW, &metadata(false, 10, None), &first);
    file.extend(segment(RAW, &[], &chunk(20)));
    file.extend(segment(
        META | RAW,
        &metadata(false, 10, Some(0)),
        &chunk(30),
    ));
    check(&file, &a, &b);
}

#[test]
fn daqmx_raw_data_is_refused() {
    let file = segment(
        META | NEW_LIST | RAW,
        &metadata(false, 10, Some(0x6912_0000)),
        &[0u8; 60],
    );
    let e = read(&file[..], Format::Tdms, &channel("g/a")).unwrap_err();
    assert_eq!(e.kind(), "unsupported-data", "{e}");
    assert!(e.to_string().contains("DAQmx"), "{e}");
}
