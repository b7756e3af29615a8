//! Timing of the simulators on 1e7 samples (`cargo bench --bench simulate`).
//!
//! A plain `harness = false` main: each case runs a few times and the best and median wall
//! times are printed, with a checksum so the work cannot be optimised away. On Linux the
//! process CPU time per run is printed too (from /proc/self/stat, USER_HZ = 100), which is
//! the better figure on a machine shared with other jobs.
//!
//! The last line printed is the host's speed at the start and at the end and the steal
//! time in between (`common::HostWatch`), to tell a slow host from slow code.

mod common;

use std::hint::black_box;
use std::time::Instant;

use common::{HostWatch, process_cpu_s};

use driftlab::analysis::ArmaModel;
use driftlab::analysis::simulate::{BeadParams, paper_preset, simulate_arma, simulate_bead};

const RUNS: usize = 5;

fn time<F: FnMut() -> Vec<f64>>(name: &str, mut f: F) {
    let mut secs = Vec::with_capacity(RUNS);
    let cpu_start = process_cpu_s();
    let mut check = 0.0;
    for _ in 0..RUNS {
        let t = Instant::now();
        let x = black_box(f());
        secs.push(t.elapsed().as_secs_f64());
        check += x.iter().step_by(1000).sum::<f64>();
    }
    let cpu = match (cpu_start, process_cpu_s()) {
        (Some(a), Some(b)) => format!("cpu {:.3} s/run", (b - a) / RUNS as f64),
        _ => "cpu n/a".to_string(),
    };
    secs.sort_by(f64::total_cmp);
    println!(
        "{name:<46} wall best {:.3} s  median {:.3} s  {cpu}  (checksum {check:.3e})",
        secs[0],
        secs[RUNS / 2]
    );
}

fn main() {
    let host = HostWatch::start();
    let preset = paper_preset();
    println!("samples: {}", preset.samples);
    time("simulate_bead(paper_preset())", || {
        simulate_bead(&preset).expect("preset is valid")
    });
    let no_drift = BeadParams {
        drift_flicker_nm: 0.0,
        drift_random_walk_nm2_per_s: 0.0,
        ..preset.clone()
    };
    time("simulate_bead(preset, no drift)", || {
        simulate_bead(&no_drift).expect("valid")
    });
    let point = BeadParams {
        detector_averaging: false,
        ..no_drift.clone()
    };
    time("simulate_bead(preset, no drift, no averaging)", || {
        simulate_bead(&point).expect("valid")
    });
    let model = ArmaModel {
        phi: vec![0.7358, 0.01263],
        theta: vec![0.1592],
        sigma2: 66.514614584784,
    };
    time("simulate_arma(ARMA(2,1), 1e7)", || {
        simulate_arma(&model, 10_000_000, 1, 1000).expect("valid")
    });
    println!("{}", host.finish());
}
