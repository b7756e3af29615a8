//! Timings of the preprocessing numerics on 1e7 samples (the paper's record: 100 s at
//! 100 kHz): moments + runs test + mean removal (target well under 0.05 s) and the Welch PSD
//! with L = 4096 (target under 0.1 s). Run with `cargo bench --bench preprocessing`.
//!
//! Each figure is the minimum over several runs of the wall time and, on Linux, of the
//! thread's CPU time (from `/proc/thread-self/schedstat`), which is the better figure on a
//! machine shared with other jobs.
//!
//! The last line printed is the host's speed at the start and at the end and the steal
//! time in between (`common::HostWatch`), to tell a slow host from slow code.

mod common;

use std::hint::black_box;
use std::time::{Duration, Instant};

use common::{HostWatch, thread_cpu_s};
use driftlab::analysis::interrupt::Interrupt;
use driftlab::analysis::moments::moments;
use driftlab::analysis::spectrum::welch;
use driftlab::analysis::stationarity::{SegmentStatistic, prepare, remove_mean, runs_test};

const N: usize = 10_000_000;
const RATE_HZ: f64 = 100_000.0;
const REPEATS: usize = 7;

/// An AR(1) trace with the paper's lag-1 correlation (0.8), innovation variance and mean,
/// from a small xorshift64* + Box-Muller generator.
fn trace() -> Vec<f64> {
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut uniform = move || {
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        ((state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    let sigma = 66.5f64.sqrt();
    let mut x = 0.0;
    (0..N)
        .map(|_| {
            let (u, v) = (uniform(), uniform());
            let e = sigma * (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos();
            x = 0.8 * x + e;
            2.277 + x
        })
        .collect()
}

/// Minimum wall time and minimum thread CPU time of `REPEATS` runs of `f`.
fn time<F: FnMut()>(mut f: F) -> (Duration, Option<Duration>) {
    let thread_cpu = || thread_cpu_s().map(Duration::from_secs_f64);
    let mut wall = Duration::MAX;
    let mut cpu: Option<Duration> = None;
    for _ in 0..REPEATS {
        let c0 = thread_cpu();
        let t = Instant::now();
        f();
        wall = wall.min(t.elapsed());
        if let (Some(c0), Some(c1)) = (c0, thread_cpu()) {
            let c = c1.saturating_sub(c0);
            cpu = Some(cpu.map_or(c, |best| best.min(c)));
        }
    }
    (wall, cpu)
}

fn report(name: &str, (wall, cpu): (Duration, Option<Duration>)) {
    let cpu = cpu.map_or("n/a".to_string(), |c| {
        format!("{:.2} ms", c.as_secs_f64() * 1e3)
    });
    println!(
        "{name:<44} wall {:>8.2} ms   cpu {cpu:>10}",
        wall.as_secs_f64() * 1e3
    );
}

fn main() {
    let host = HostWatch::start();
    let x = trace();
    let mut work = x.clone();
    println!("preprocessing on {N} samples ({REPEATS} runs each)");

    report(
        "moments",
        time(|| {
            black_box(moments(black_box(&x)).ok());
        }),
    );
    report(
        "runs test (20 segment means)",
        time(|| {
            black_box(runs_test(black_box(&x), 20, SegmentStatistic::Mean, 0.05).ok());
        }),
    );
    // remove_mean costs the same whatever the values, so `work` is not reset between runs
    // (after the first run it subtracts a mean of about 0).
    report(
        "remove_mean (in place)",
        time(|| {
            black_box(remove_mean(black_box(&mut work)));
        }),
    );
    report(
        "moments + runs test + remove_mean",
        time(|| {
            black_box(moments(black_box(&x)).ok());
            black_box(runs_test(black_box(&x), 20, SegmentStatistic::Mean, 0.05).ok());
            black_box(remove_mean(black_box(&mut work)));
        }),
    );
    report(
        "moments + mean + copy + 2 runs tests, seq.",
        time(|| {
            black_box(moments(black_box(&x)).ok());
            let mut copy = x.clone();
            black_box(remove_mean(&mut copy));
            black_box(runs_test(&copy, 20, SegmentStatistic::Mean, 0.05).ok());
            black_box(runs_test(&copy, 20, SegmentStatistic::MeanSquare, 0.05).ok());
        }),
    );
    // prepare() runs on two threads: its thread CPU time is only the calling thread's share.
    report(
        "the same by prepare() (2 threads)",
        time(|| {
            black_box(prepare(black_box(&x), 20, 0.05, Interrupt::NEVER).ok());
        }),
    );
    report(
        "Welch PSD, L = 4096, 50 % overlap",
        time(|| {
            black_box(welch(black_box(&x), RATE_HZ, 4096).ok());
        }),
    );
    println!("{}", host.finish());
}
