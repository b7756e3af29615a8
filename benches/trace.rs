//! Trace I/O timings for 1e7 samples: raw f64, single-column CSV, the 4-column layout of
//! tests/data/ref_series.csv (k, t_s with 5 decimals, z_nm, x_nm with 17 digits), npy and
//! JSON, a 4-channel TDMS file (1e7 float64 samples per channel in 10 segments, the layout
//! LabVIEW streams; written here from NI's published format description), plus writing. Files are generated into a temporary directory (removed at the end)
//! and each read is timed as the best of three runs, so the page cache is warm and the figure
//! is the parser's, not the disk's. Wall and CPU seconds are both printed: on a shared
//! machine the wall figure includes waiting for a core. Targets: raw f64 <= 0.1 s,
//! single-column CSV <= 2 s, the four TDMS channels read one after the other <= 0.5 s.
//!
//! Run with `cargo bench --bench trace`; set DRIFTLAB_BENCH_N to change the sample count.
//!
//! The last line printed is the host's speed at the start and at the end and the steal
//! time in between (`common::HostWatch`), to tell a slow host from slow code.

mod common;

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use common::{HostWatch, thread_cpu_s};
use driftlab::trace::{ColumnSelector, Format, ReadOptions, WriteOptions, read_path, write_path};

fn samples(n: usize) -> Vec<f64> {
    // An AR(1)-like walk with full-precision values, cheap and deterministic.
    let mut state: u64 = 0x2545_F491_4F6C_DD1D;
    let mut x = 0.0f64;
    (0..n)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let u = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            x = 0.7 * x + 20.0 * u;
            x
        })
        .collect()
}

/// Best wall and on-CPU seconds of this thread over `runs` runs, and the last result. On a
/// shared machine wall time includes waiting for a core; CPU time does not.
fn best_of<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, f64, T) {
    let mut best = f64::INFINITY;
    let mut best_cpu = f64::INFINITY;
    let mut last = None;
    for _ in 0..runs {
        let c = thread_cpu_s();
        let t = Instant::now();
        let out = f();
        best = best.min(t.elapsed().as_secs_f64());
        if let (Some(c0), Some(c1)) = (c, thread_cpu_s()) {
            best_cpu = best_cpu.min(c1 - c0);
        }
        last = Some(out);
    }
    (best, best_cpu, last.expect("at least one run"))
}

fn size_mb(path: &Path) -> f64 {
    std::fs::metadata(path).map_or(0.0, |m| m.len() as f64 / 1e6)
}

fn main() {
    let host = HostWatch::start();
    let n: usize = std::env::var("DRIFTLAB_BENCH_N")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10_000_000);
    let rate = 100_000.0;
    let dir: PathBuf =
        std::env::temp_dir().join(format!("driftlab-bench-trace-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let x = samples(n);
    println!("trace I/O, n = {n} samples");

    println!(
        "  {:<34} {:>8} {:>8} {:>9} {:>10}",
        "", "wall s", "cpu s", "MB", "ns/sample"
    );
    let line = |label: &str, wall: f64, cpu: f64, mb: f64| {
        println!(
            "  {label:<34} {wall:>8.3} {cpu:>8.3} {mb:>9.1} {:>10.1}",
            cpu.min(wall) * 1e9 / n as f64
        );
    };
    let report = |label: &str, path: &Path, opts: &ReadOptions| {
        let (wall, cpu, trace) = best_of(3, || read_path(path, opts).expect("read"));
        assert_eq!(trace.samples.len(), n);
        line(&format!("read {label}"), wall, cpu, size_mb(path));
    };

    // Raw f64.
    let raw = dir.join("trace.f64");
    let (w, wc, ()) = best_of(1, || {
        write_path(&raw, &x, rate, None, &WriteOptions::default()).expect("write f64")
    });
    let with_rate = ReadOptions {
        rate_hz: Some(rate),
        ..ReadOptions::default()
    };
    report("raw f64", &raw, &with_rate);
    line("write raw f64", w, wc, size_mb(&raw));

    // npy.
    let npy = dir.join("trace.npy");
    write_path(&npy, &x, rate, None, &WriteOptions::default()).expect("write npy");
    report("npy f8", &npy, &with_rate);

    // Single-column CSV, as driftlab writes it (17-digit values, rate comment, header).
    let csv1 = dir.join("single.csv");
    let (w, wc, ()) = best_of(1, || {
        write_path(&csv1, &x, rate, None, &WriteOptions::default()).expect("write csv")
    });
    report("csv, 1 column", &csv1, &ReadOptions::default());
    line("write csv, 1 column", w, wc, size_mb(&csv1));

    // The reference layout: k,t_s,z_nm,x_nm with t_s printed with 5 decimals.
    let csv4 = dir.join("ref_layout.csv");
    {
        let mut out = BufWriter::new(File::create(&csv4).expect("create"));
        writeln!(out, "k,t_s,z_nm,x_nm").expect("write");
        for (k, v) in x.iter().enumerate() {
            writeln!(out, "{k},{:.5},{:?},{:?}", k as f64 / rate, v + 1.0, v).expect("write");
        }
    }
    let z = ReadOptions {
        column: Some(ColumnSelector::Name("z_nm".into())),
        ..ReadOptions::default()
    };
    report("csv, ref layout (4 columns)", &csv4, &z);

    // JSON.
    let json = dir.join("trace.json");
    write_path(
        &json,
        &x,
        rate,
        Some(Format::Json),
        &WriteOptions::default(),
    )
    .expect("write json");
    report("json", &json, &ReadOptions::default());

    // TDMS: four float64 channels in two groups, 10 segments.
    let tdms = dir.join("qpd.tdms");
    let names = [
        ("QPD", "x"),
        ("QPD", "y"),
        ("QPD", "sum"),
        ("Reference", "x"),
    ];
    write_tdms(&tdms, &x, &names, rate, 10);
    let channel = |g: &str, c: &str| ReadOptions {
        column: Some(ColumnSelector::Name(format!("{g}/{c}"))),
        ..ReadOptions::default()
    };
    report("tdms, 1 of 4 channels", &tdms, &channel("QPD", "x"));
    let (wall, cpu, total) = best_of(3, || {
        names
            .iter()
            .map(|(g, c)| {
                read_path(&tdms, &channel(g, c))
                    .expect("read")
                    .samples
                    .len()
            })
            .sum::<usize>()
    });
    assert_eq!(total, 4 * n);
    line("read tdms, all 4 channels", wall, cpu, size_mb(&tdms));
    let minus_reference = ReadOptions {
        reference_column: Some(ColumnSelector::Name("Reference/x".into())),
        ..channel("QPD", "x")
    };
    report("tdms, QPD/x - Reference/x", &tdms, &minus_reference);

    let _ = std::fs::remove_dir_all(&dir);
    println!("{}", host.finish());
}

/// A TDMS file (NI, "TDMS File Format Internal Structure"): `segments` segments, each with a
/// lead-in (ToC: metadata, new object list, raw data), the metadata of every channel
/// (float64, `wf_increment`, `unit_string`) and the channels' next values one after the other.
/// Every channel holds the samples `x` (offset by its index, so they differ).
fn write_tdms(path: &Path, x: &[f64], names: &[(&str, &str)], rate: f64, segments: usize) {
    fn string(out: &mut Vec<u8>, s: &str) {
        out.extend_from_slice(&(s.len() as u32).to_le_bytes());
        out.extend_from_slice(s.as_bytes());
    }
    let mut out = BufWriter::with_capacity(1 << 20, File::create(path).expect("create tdms"));
    let per = x.len().div_ceil(segments);
    for part in x.chunks(per) {
        let mut meta = Vec::new();
        meta.extend_from_slice(&(names.len() as u32).to_le_bytes());
        for (g, c) in names {
            string(&mut meta, &format!("/'{g}'/'{c}'"));
            meta.extend_from_slice(&20u32.to_le_bytes());
            meta.extend_from_slice(&10u32.to_le_bytes()); // tdsTypeDoubleFloat
            meta.extend_from_slice(&1u32.to_le_bytes());
            meta.extend_from_slice(&(part.len() as u64).to_le_bytes());
            meta.extend_from_slice(&2u32.to_le_bytes());
            string(&mut meta, "wf_increment");
            meta.extend_from_slice(&10u32.to_le_bytes());
            meta.extend_from_slice(&(1.0 / rate).to_le_bytes());
            string(&mut meta, "unit_string");
            meta.extend_from_slice(&0x20u32.to_le_bytes());
            string(&mut meta, "nm");
        }
        let raw = (names.len() * part.len() * 8) as u64;
        out.write_all(b"TDSm").expect("write");
        out.write_all(&0x0Eu32.to_le_bytes()).expect("write");
        out.write_all(&4713u32.to_le_bytes()).expect("write");
        out.write_all(&(meta.len() as u64 + raw).to_le_bytes())
            .expect("write");
        out.write_all(&(meta.len() as u64).to_le_bytes())
            .expect("write");
        out.write_all(&meta).expect("write");
        for k in 0..names.len() {
            for v in part {
                out.write_all(&(v + k as f64).to_le_bytes()).expect("write");
            }
        }
    }
    out.flush().expect("flush");
}
