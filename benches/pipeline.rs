//! End-to-end benchmark: a 1e7-sample paper-preset trace written as raw f64, read back and
//! analysed with the default (paper) options. Prints wall-clock and process CPU seconds per
//! stage (CPU from /proc/self/stat at each stage's first progress report; 10 ms ticks) and the
//! peak resident memory of the process that reads and analyses (a child process, so the
//! simulation that made the file does not count).
//!
//! Run: `cargo bench --bench pipeline`. `DRIFTLAB_BENCH_SAMPLES` overrides N (default 1e7).
//!
//! The last line printed is the host's speed at the start and at the end and the steal
//! time in between (`common::HostWatch`), to tell a slow host from slow code.

mod common;

use std::path::Path;
use std::sync::Mutex;
use std::time::Instant;

use common::{HostWatch, process_cpu_s};
use driftlab::analysis::pipeline::{self, Control, Options, Stage};
use driftlab::analysis::simulate;
use driftlab::trace::{self, Format, ReadOptions, WriteOptions};

const CHILD: &str = "DRIFTLAB_BENCH_PIPELINE_FILE";

fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|status| {
            let line = status.lines().find(|l| l.starts_with("VmHWM:"))?.to_owned();
            line.split_whitespace().nth(1)?.parse::<f64>().ok()
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn analyse(path: &Path, samples: usize) {
    let cpu_start = process_cpu_s().unwrap_or(f64::NAN);
    let started = Instant::now();
    let options = ReadOptions {
        format: Some(Format::F64),
        rate_hz: Some(100_000.0),
        ..ReadOptions::default()
    };
    let trace = trace::read_path(path, &options).expect("read");
    let read_s = started.elapsed().as_secs_f64();
    let read_cpu = process_cpu_s().unwrap_or(f64::NAN) - cpu_start;
    // Process CPU time at the first progress report of each stage (stages 1-4).
    let marks: Mutex<Vec<(Stage, f64)>> = Mutex::new(Vec::new());
    let progress = |stage: Stage, _fraction: f64| {
        if let Ok(mut m) = marks.lock()
            && m.last().is_none_or(|(s, _)| *s != stage)
        {
            m.push((stage, process_cpu_s().unwrap_or(f64::NAN)));
        }
    };
    let control = Control {
        progress: &progress,
        cancelled: &|| false,
    };
    let output = pipeline::run(&trace, &Options::default(), &control).expect("pipeline");
    let total_s = started.elapsed().as_secs_f64();
    let end_cpu = process_cpu_s().unwrap_or(f64::NAN);
    let marks = marks.into_inner().unwrap_or_default();
    let cpu_of = |stage: Stage| {
        let i = marks.iter().position(|(s, _)| *s == stage)?;
        let next = marks.get(i + 1).map_or(end_cpu, |m| m.1);
        Some(next - marks[i].1)
    };
    let show = |c: Option<f64>| c.map_or("-".to_string(), |c| format!("{c:.2}"));
    let t = &output.report.timings;
    let samples_mb = samples as f64 * 8.0 / 1e6;
    println!("pipeline, {samples} samples (raw f64 file -> report), default options");
    println!("  stage                wall s   CPU s (process, all threads)");
    println!("  read              {read_s:8.3}   {read_cpu:.2}");
    let stages = [
        ("preprocessing", t.preprocessing_s, Stage::Preprocessing),
        ("identification", t.identification_s, Stage::Identification),
        ("compensation", t.compensation_s, Stage::Compensation),
        ("allan (after)", t.allan_s, Stage::Allan),
    ];
    for (name, wall, stage) in stages {
        println!("  {name:<16}  {wall:8.3}   {}", show(cpu_of(stage)));
    }
    println!(
        "  total             {total_s:8.3}   {:.2}  (the before curve runs during identification and compensation)",
        end_cpu - cpu_start
    );
    println!(
        "  peak RSS        {:8.1} MB  (samples are {samples_mb:.0} MB; 3x + 50 = {:.0} MB, 4x + 50 = {:.0} MB)",
        peak_rss_mb(),
        3.0 * samples_mb + 50.0,
        4.0 * samples_mb + 50.0
    );
    if let Some(comp) = &output.report.compensation {
        println!(
            "  selected {}, variance {:.2} -> {:.2} nm^2",
            output.report.identification.selected,
            comp.variance_before_nm2,
            comp.variance_after_nm2
        );
    }
}

fn main() {
    let samples: usize = std::env::var("DRIFTLAB_BENCH_SAMPLES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10_000_000);
    if let Some(path) = std::env::var_os(CHILD) {
        analyse(Path::new(&path), samples);
        return;
    }
    let params = simulate::paper_preset_with(samples, 7);
    let data = simulate::simulate_bead(&params).expect("simulate");
    let dir = std::env::temp_dir().join(format!("driftlab-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("paper.f64");
    trace::write_path(
        &path,
        &data,
        params.rate_hz,
        Some(Format::F64),
        &WriteOptions::default(),
    )
    .expect("write");
    drop(data);
    // The host is probed around the child, which does the timed work.
    let host = HostWatch::start();
    let status = std::process::Command::new(std::env::current_exe().expect("exe"))
        .env(CHILD, &path)
        .status()
        .expect("child");
    println!("{}", host.finish());
    let _ = std::fs::remove_dir_all(&dir);
    std::process::exit(status.code().unwrap_or(1));
}
