//! Support shared by the benches (`mod common;` in each): CPU time of this process, of this
//! thread or of another process, the load average, the machine's steal time, and two probes
//! of the host's speed, so that a reader can tell a slow host from slow code.
//!
//! The machine is a VM on a shared host whose speed varies by up to ~1.7x from hour to hour
//! for the same binary, and the kernel's steal counter does not always show it. One probe
//! times a chain of dependent f64 additions: its speed depends on nothing but the core's
//! clock and the share of it the VM gets, so it moves with the host and not with our code.
//! The other reads a 128 MB buffer: the engine's passes over 80 MB arrays run partly
//! from the host's shared 300 MB L3, and this rate shows how much of it is left to us (on
//! 2026-12-15 a read of 800 MB ranged from 6 to 17 GB/s while the add chain moved far less).
//! [`HostWatch`] runs both at the start and at the end of a bench and prints them, with the
//! steal time in between and the load average.
//!
//! Linux only (`/proc`); elsewhere the readers return `None` (or "?"). USER_HZ, the unit of
//! `/proc/<pid>/stat` and `/proc/stat`, is taken as 100: it is 100 on every Linux
//! architecture the project runs on, and reading it needs `sysconf`, which std does not offer.
//! The probes take about 0.05-0.1 s (5e7 adds) and 0.1 s (a 128 MB buffer, freed after)
//! here; everything else is one small file read, O(1) time and memory.
//!
//! Not a bench target: Cargo only takes `benches/*.rs` and `benches/*/main.rs` as such.

// Each bench uses a subset of these helpers.
#![allow(dead_code)]

pub mod server;

use std::hint::black_box;
use std::time::Instant;

/// Clock ticks per second of `/proc/<pid>/stat` and `/proc/stat` (USER_HZ; see the module doc).
pub const USER_HZ: f64 = 100.0;

/// Core cycles per dependent f64 add on this machine's Xeon (Emerald Rapids, CPU model 207):
/// a chain of dependent multiplies (4 cycles) takes twice as long per operation as a chain
/// of adds here, and the fastest add chains (0.8 ns) would mean 4.8 GHz at 4 cycles.
pub const ADD_LATENCY_CYCLES: f64 = 2.0;

/// User + system CPU seconds of process `pid` ("self" for this one) from `/proc/<pid>/stat`,
/// all its threads together; resolution one clock tick (10 ms).
fn stat_cpu_s(pid: &str) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The fields after the parenthesised command name (which may hold spaces and ')') start
    // at field 3, the state; utime and stime are fields 14 and 15, i.e. 11 and 12 from there.
    let rest = stat.rsplit_once(')')?.1;
    let mut fields = rest.split_whitespace().skip(11);
    let utime: f64 = fields.next()?.parse().ok()?;
    let stime: f64 = fields.next()?.parse().ok()?;
    Some((utime + stime) / USER_HZ)
}

/// User + system CPU seconds of this process (all threads) so far, from `/proc/self/stat`.
pub fn process_cpu_s() -> Option<f64> {
    stat_cpu_s("self")
}

/// User + system CPU seconds of process `pid` (all threads) so far, from `/proc/<pid>/stat`.
pub fn pid_cpu_s(pid: u32) -> Option<f64> {
    stat_cpu_s(&pid.to_string())
}

/// On-CPU seconds of the calling thread so far, from `/proc/thread-self/schedstat` (first
/// field, nanoseconds; the kernel updates it at scheduler events and ticks, not at the read).
pub fn thread_cpu_s() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = text.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}

/// Steal seconds of the whole machine (all CPUs summed) since boot: the time the hypervisor
/// ran something else while a virtual CPU wanted to run, the 8th number of the `cpu ` line
/// of `/proc/stat`.
pub fn steal_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let line = stat.lines().find(|l| l.starts_with("cpu "))?;
    let ticks: f64 = line.split_whitespace().nth(8)?.parse().ok()?;
    Some(ticks / USER_HZ)
}

/// The 1, 5 and 15 minute load averages, as "0.50 1.46 1.77" ("?" where unknown).
pub fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

/// Nanoseconds per f64 add in a chain of dependent adds: the median over 10 chunks of 5e6
/// adds (5e7 in all, 0.05-0.1 s here), so that one chunk preempted by another process of
/// this machine does not count. Each add waits for the one before, so the compiler can
/// neither vectorise nor reorder the chain (f64 addition is not associative) and the time
/// is the add's latency over the effective clock: `ADD_LATENCY_CYCLES / ns` is in GHz.
pub fn add_chain_ns() -> f64 {
    const CHUNKS: usize = 10;
    const ADDS: usize = 5_000_000;
    let mut per_add: Vec<f64> = (0..CHUNKS)
        .map(|_| {
            // black_box hides the values, so the chain cannot be folded at compile time.
            let step = black_box(1e-9_f64);
            let mut x = black_box(1.0_f64);
            let t0 = Instant::now();
            for _ in 0..ADDS / 8 {
                x += step;
                x += step;
                x += step;
                x += step;
                x += step;
                x += step;
                x += step;
                x += step;
            }
            let ns = t0.elapsed().as_secs_f64() * 1e9;
            black_box(x);
            ns / ADDS as f64
        })
        .collect();
    per_add.sort_by(f64::total_cmp);
    per_add[CHUNKS / 2]
}

/// Read bandwidth in GB/s over a 128 MB buffer, the best of 3 passes (about 0.1 s with the
/// fill). The size is that of the engine's working sets (an 80 MB trace, an 80 MB phase
/// store) and below the host's 300 MB L3, which the VM shares with other tenants: this rate
/// moves with how much of that cache the neighbours leave us, which the add chain cannot
/// see, and memory-bound passes slow down with it.
pub fn read_bandwidth_gbs() -> f64 {
    const LEN: usize = 16 << 20;
    let buf = vec![1.0_f64; LEN];
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        let t0 = Instant::now();
        // Eight independent sums, so the pass is bound by the reads, not by add latency.
        let mut acc = [0.0_f64; 8];
        for c in black_box(&buf).chunks_exact(8) {
            for (a, v) in acc.iter_mut().zip(c) {
                *a += v;
            }
        }
        black_box(acc);
        best = best.min(t0.elapsed().as_secs_f64());
    }
    (LEN * 8) as f64 / best / 1e9
}

/// The host's speed at the start and end of a bench, and the steal time in between.
pub struct HostWatch {
    start_ns: f64,
    start_gbs: f64,
    steal0: Option<f64>,
    started: Instant,
}

impl HostWatch {
    /// Runs the probe and records the steal counter; call it before the timed work.
    pub fn start() -> Self {
        let steal0 = steal_s();
        let started = Instant::now();
        Self {
            start_ns: add_chain_ns(),
            start_gbs: read_bandwidth_gbs(),
            steal0,
            started,
        }
    }

    /// Runs the probes again and returns the line to print, e.g. `host: dependent f64 add
    /// 0.84 ns at start, 0.86 ns at end (about 2.38 and 2.33 GHz at 2 cycles per add); read
    /// 128 MB at 14.1 and 13.2 GB/s; steal 0.42 s during the bench (71 s, all CPUs); load
    /// average 0.50 1.46 1.77`.
    pub fn finish(&self) -> String {
        let end_ns = add_chain_ns();
        let end_gbs = read_bandwidth_gbs();
        let wall = self.started.elapsed().as_secs_f64();
        let steal = match (self.steal0, steal_s()) {
            (Some(a), Some(b)) => format!("{:.2} s", b - a),
            _ => "n/a".into(),
        };
        format!(
            "host: dependent f64 add {:.2} ns at start, {end_ns:.2} ns at end (about {:.2} and \
             {:.2} GHz at {ADD_LATENCY_CYCLES} cycles per add); read 128 MB at {:.1} and \
             {end_gbs:.1} GB/s; steal {steal} during the bench ({wall:.0} s, all CPUs); load \
             average {}",
            self.start_ns,
            ADD_LATENCY_CYCLES / self.start_ns,
            ADD_LATENCY_CYCLES / end_ns,
            self.start_gbs,
            load_average()
        )
    }
}

/// Best wall time of `runs` calls of `f` and the mean process CPU time per call (the machine
/// is shared, so wall time includes waiting for a core; CPU time does not).
pub fn best_wall_and_mean_cpu<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, Option<f64>) {
    let cpu0 = process_cpu_s();
    let best = (0..runs)
        .map(|_| {
            let t0 = std::time::Instant::now();
            std::hint::black_box(f());
            t0.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min);
    let cpu = cpu0
        .zip(process_cpu_s())
        .map(|(a, b)| (b - a) / runs as f64);
    (best, cpu)
}
