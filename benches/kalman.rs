//! Timing of the Kalman filter and the exact Gaussian log-likelihood on 1e7 samples.
//! Plain `harness = false` main: `cargo bench --bench kalman` prints seconds per call.
//!
//! The last line printed is the host's speed at the start and at the end and the steal
//! time in between (`common::HostWatch`), to tell a slow host from slow code.

mod common;

use std::hint::black_box;
use std::time::Instant;

use common::{HostWatch, thread_cpu_s};

use driftlab::analysis::ArmaModel;
use driftlab::analysis::kalman::{KalmanFilter, KalmanOptions, filter, smooth};
use driftlab::analysis::likelihood::gaussian_loglik;
use driftlab::analysis::state_space::StateSpace;

const N: usize = 10_000_000;

/// The paper's ARMA(2,1) (eq. 2) plus white noise of variance 10 nm^2, from a small
/// self-contained generator (xorshift64* and Box-Muller) so the bench needs nothing else.
fn series(n: usize) -> Vec<f64> {
    let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut uniform = move || {
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        ((state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    let mut normal = move || {
        let (u, v) = (uniform(), uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    };
    let sa = 66.514_614_584_784_57_f64.sqrt();
    let (mut x1, mut x2, mut a1) = (0.0, 0.0, 0.0);
    (0..n)
        .map(|_| {
            let a = sa * normal();
            let x = 0.7358 * x1 + 0.01263 * x2 + a + 0.1592 * a1;
            (x2, x1, a1) = (x1, x, a);
            x + 10f64.sqrt() * normal()
        })
        .collect()
}

/// Best wall time and best on-CPU time of this thread (so figures stay meaningful on a
/// shared machine) of `reps` calls of `f`, printed on one line.
fn time<T>(label: &str, reps: usize, mut f: impl FnMut() -> T) {
    let mut best = f64::INFINITY;
    let mut best_cpu = f64::INFINITY;
    for _ in 0..reps {
        let c0 = thread_cpu_s();
        let t0 = Instant::now();
        black_box(f());
        best = best.min(t0.elapsed().as_secs_f64());
        if let (Some(a), Some(b)) = (c0, thread_cpu_s()) {
            best_cpu = best_cpu.min(b - a);
        }
    }
    let cpu = if best_cpu.is_finite() {
        format!(", on-CPU {best_cpu:.4} s")
    } else {
        String::new()
    };
    println!("{label:<52} {best:.4} s wall{cpu} (best of {reps}, N = {N})");
}

fn main() {
    let host = HostWatch::start();
    let y = series(N);
    let mut resid = Vec::with_capacity(N);
    let models = [
        ArmaModel {
            phi: vec![0.8],
            theta: vec![],
            sigma2: 66.5,
        },
        ArmaModel {
            phi: vec![0.7523],
            theta: vec![0.144],
            sigma2: 66.5,
        },
        ArmaModel {
            phi: vec![0.7358, 0.01263],
            theta: vec![0.1592],
            sigma2: 66.5,
        },
        ArmaModel {
            phi: vec![0.8951, -0.1301, 0.01876],
            theta: vec![],
            sigma2: 66.5,
        },
    ];
    let paper = &models[2];
    let opts = KalmanOptions::default();
    let harvey = StateSpace::harvey(paper, 10.0).expect("harvey");
    let paper_ss = StateSpace::paper(paper, 10.0, paper.sigma2).expect("paper");
    for (label, ss) in [("harvey", &harvey), ("paper", &paper_ss)] {
        time(
            &format!("filter ARMA(2,1) {label} (batch, allocates output)"),
            5,
            || filter(ss, &y, &opts, None).expect("filter").loglik,
        );
        let mut out = vec![0.0; N];
        time(
            &format!("KalmanFilter::process ARMA(2,1) {label}"),
            5,
            || {
                let mut kf = KalmanFilter::new(ss, &opts).expect("filter");
                kf.process(&y, &mut out).expect("process");
                out[N - 1]
            },
        );
        time(&format!("process, 4096-sample frames, {label}"), 5, || {
            let mut kf = KalmanFilter::new(ss, &opts).expect("filter");
            for (a, b) in y.chunks(4096).zip(out.chunks_mut(4096)) {
                kf.process(a, b).expect("process");
            }
            out[N - 1]
        });
    }
    // The same 1e7 samples through a cache-resident 4096-sample buffer: the loop's own cost
    // without main-memory traffic.
    for (label, ss) in [("harvey", &harvey), ("paper", &paper_ss)] {
        let mut out = vec![0.0; 4096];
        time(
            &format!("process from cache (4096 x 2441) {label}"),
            5,
            || {
                let mut kf = KalmanFilter::new(ss, &opts).expect("filter");
                for _ in 0..N / 4096 {
                    kf.process(&y[..4096], &mut out).expect("process");
                }
                out[0]
            },
        );
    }
    time("smooth ARMA(2,1) harvey (allocates output)", 3, || {
        smooth(&harvey, &y, &opts).expect("smooth")[N - 1]
    });
    let ar3 = StateSpace::harvey(&models[3], 10.0).expect("harvey");
    let arma = ArmaModel {
        phi: vec![0.5, 0.2, -0.1],
        theta: vec![0.3, 0.2, 0.1],
        sigma2: 66.5,
    };
    let m4 = StateSpace::harvey(&arma, 10.0).expect("harvey");
    let mut out = vec![0.0; N];
    for (label, ss) in [
        ("AR(3) harvey, m = 3", &ar3),
        ("ARMA(3,3) harvey, m = 4", &m4),
    ] {
        time(&format!("KalmanFilter::process {label}"), 3, || {
            let mut kf = KalmanFilter::new(ss, &opts).expect("filter");
            kf.process(&y, &mut out).expect("process");
            out[N - 1]
        });
    }
    for m in &models {
        time(&format!("gaussian_loglik {}", m.name()), 5, || {
            gaussian_loglik(&y, m, &mut resid).expect("loglik")
        });
    }
    println!("{}", host.finish());
}
