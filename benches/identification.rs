//! Identification timings on a 1e7-sample ARMA(2,1) (the paper's model): autocovariance to
//! the long-AR lag 259, the correlogram to lag 50, the long-AR residuals, Hannan-Rissanen
//! ARMA(2,1), one likelihood pass of ARMA(2,1) and of AR(3), Ljung-Box, and identify() with the paper's five
//! candidates, then preprocessing + identify() on the paper preset (the issue-2 acceptance
//! stage). Prints the best wall time of a few runs and the mean process CPU time (user +
//! system, all threads), in seconds.
//!
//! Run: `cargo bench --bench identification`.
//!
//! The last line printed is the host's speed at the start and at the end and the steal
//! time in between (`common::HostWatch`), to tell a slow host from slow code.

mod common;
#[path = "../tests/engine/identification_support.rs"]
mod identification_support;

use std::hint::black_box;
use std::time::Instant;

use common::{HostWatch, load_average, process_cpu_s};
use driftlab::analysis::ArmaModel;
use driftlab::analysis::ar::yule_walker;
use driftlab::analysis::arma::{HannanRissanenOptions, hannan_rissanen, long_ar_residuals};
use driftlab::analysis::correlation::{autocovariance, correlogram};
use driftlab::analysis::likelihood::gaussian_loglik;
use driftlab::analysis::selection::{SelectionOptions, identify, ljung_box};
use driftlab::analysis::spectrum::{Overlap, residual_psd_summary};

/// Best wall time of `reps` runs, and the mean process CPU time (user + system, all threads;
/// NaN where /proc is missing) per run: on a shared, loaded machine it shows the work done
/// better than the wall clock.
fn best_of<T>(reps: usize, mut f: impl FnMut() -> T) -> String {
    let cpu0 = process_cpu_s().unwrap_or(f64::NAN);
    let wall = (0..reps)
        .map(|_| {
            let t = Instant::now();
            black_box(f());
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min);
    let cpu = (process_cpu_s().unwrap_or(f64::NAN) - cpu0) / reps as f64;
    format!("wall {wall:.4} s  cpu {cpu:.3} s")
}

fn main() {
    let host = HostWatch::start();
    let n = 10_000_000;
    let mut x = identification_support::arma(n, &[0.7358, 0.01263], &[0.1592], 66.5146, 5);
    identification_support::demean(&mut x);
    let reps = 3;
    println!(
        "identification benchmark, N = {n}, best of {reps} (load average: {})",
        load_average()
    );

    let t = best_of(reps, || autocovariance(&x, 259, true));
    println!("autocovariance to lag 259       {t}");
    let t = best_of(reps, || autocovariance(&x, 20, true));
    println!("autocovariance to lag 20        {t}");
    let t = best_of(reps, || correlogram(&x, 50).unwrap());
    println!("correlogram to lag 50           {t}");

    let acov = autocovariance(&x, 259, true);
    let long = yule_walker(&acov, 259).unwrap();
    let mut resid = Vec::new();
    let t = best_of(reps, || {
        long_ar_residuals(&x, &long.phi, &mut resid).unwrap()
    });
    println!("long-AR(259) residuals          {t}");
    let opts = HannanRissanenOptions::default();
    let t = best_of(reps, || hannan_rissanen(&x, 2, 1, &opts).unwrap());
    println!("hannan_rissanen ARMA(2,1)       {t}  (incl. autocovariance and residuals)");

    let model = ArmaModel {
        phi: vec![0.7358, 0.01263],
        theta: vec![0.1592],
        sigma2: 66.5146,
    };
    let t = best_of(reps, || gaussian_loglik(&x, &model, &mut resid).unwrap());
    println!("gaussian_loglik ARMA(2,1)       {t}");
    let ar3 = ArmaModel {
        phi: vec![0.8938, -0.1394, 0.0195],
        theta: vec![],
        sigma2: 66.6,
    };
    let t = best_of(reps, || gaussian_loglik(&x, &ar3, &mut resid).unwrap());
    println!("gaussian_loglik AR(3)           {t}  (filter for 4096 samples, then FIR)");
    gaussian_loglik(&x, &model, &mut resid).unwrap();
    let t = best_of(reps, || ljung_box(&resid, &[10, 20], 3));
    println!("ljung_box lags 10, 20           {t}");
    let t = best_of(reps, || {
        residual_psd_summary(&resid, 1e5, 4096, Overlap::None).unwrap()
    });
    println!("residual_psd_summary (4096)     {t}  (disjoint segments, the default)");
    let t = best_of(reps, || {
        residual_psd_summary(&resid, 1e5, 4096, Overlap::Half).unwrap()
    });
    println!("  the same at 50 % overlap      {t}");
    drop(resid);

    let sel = SelectionOptions::default();
    let t = best_of(reps, || {
        identify(&x, 1e5, &sel, &mut |_, _| Ok(())).unwrap()
    });
    println!("identify, 5 candidates + ACF50  {t}");
    let id = identify(&x, 1e5, &sel, &mut |_, _| Ok(())).unwrap();
    println!("selected {}: {}", id.selected, id.reason);
    for c in &id.candidates {
        let q: Vec<String> = c
            .ljung_box
            .iter()
            .map(|l| format!("{:.10e}", l.q))
            .collect();
        let psd = c.residual_psd.as_ref();
        println!(
            "  {:<10} llf {:.10e}  Q {}  flatness {:.12}  low/high {:.12}",
            c.name,
            c.loglik,
            q.join(" "),
            psd.map_or(f64::NAN, |p| p.flatness),
            psd.map_or(f64::NAN, |p| p.low_high_ratio)
        );
    }
    preprocessing_and_identification();
    println!("{}", host.finish());
}

/// The issue-2 acceptance stage on the paper preset: preprocessing as the pipeline does it
/// (moments, normality, demeaned copy, two runs tests) followed by identify(), then the same
/// with the fused preprocessing `stationarity::prepare`.
fn preprocessing_and_identification() {
    use driftlab::analysis::moments::{moments, normality};
    use driftlab::analysis::simulate::{paper_preset_with, simulate_bead};
    use driftlab::analysis::stationarity::{SegmentStatistic, remove_mean, runs_test};
    let params = paper_preset_with(10_000_000, 7);
    let raw = simulate_bead(&params).expect("simulate");
    let sel = SelectionOptions::default();
    println!("paper preset, N = {}, load {}", raw.len(), load_average());
    for _ in 0..3 {
        let (c0, t0) = (process_cpu_s().unwrap_or(f64::NAN), Instant::now());
        let m = moments(&raw).unwrap();
        black_box(normality(&m, 0.05).unwrap());
        let mut demeaned = raw.clone();
        remove_mean(&mut demeaned);
        black_box(runs_test(&demeaned, 20, SegmentStatistic::Mean, 0.05).unwrap());
        black_box(runs_test(&demeaned, 20, SegmentStatistic::MeanSquare, 0.05).unwrap());
        let (c1, t1) = (
            process_cpu_s().unwrap_or(f64::NAN),
            t0.elapsed().as_secs_f64(),
        );
        let id = identify(&demeaned, params.rate_hz, &sel, &mut |_, _| Ok(())).unwrap();
        let (c2, t2) = (
            process_cpu_s().unwrap_or(f64::NAN),
            t0.elapsed().as_secs_f64(),
        );
        println!(
            "  preprocessing wall {t1:.3} s cpu {:.2} s | identify wall {:.3} s cpu {:.2} s | \
             total wall {t2:.3} s cpu {:.2} s  ({})",
            c1 - c0,
            t2 - t1,
            c2 - c1,
            c2 - c0,
            id.selected
        );
    }
    // The same stage with the fused two-thread preprocessing (`stationarity::prepare`).
    for _ in 0..3 {
        let (c0, t0) = (process_cpu_s().unwrap_or(f64::NAN), Instant::now());
        let p = driftlab::analysis::stationarity::prepare(
            &raw,
            20,
            0.05,
            driftlab::analysis::interrupt::Interrupt::NEVER,
        )
        .unwrap();
        black_box(normality(&p.moments, 0.05).unwrap());
        let (c1, t1) = (
            process_cpu_s().unwrap_or(f64::NAN),
            t0.elapsed().as_secs_f64(),
        );
        let id = identify(&p.demeaned, params.rate_hz, &sel, &mut |_, _| Ok(())).unwrap();
        let (c2, t2) = (
            process_cpu_s().unwrap_or(f64::NAN),
            t0.elapsed().as_secs_f64(),
        );
        println!(
            "  prepare() wall {t1:.3} s cpu {:.2} s | identify wall {:.3} s cpu {:.2} s | \
             total wall {t2:.3} s cpu {:.2} s  ({})",
            c1 - c0,
            t2 - t1,
            c2 - c1,
            c2 - c0,
            id.selected
        );
    }
}
