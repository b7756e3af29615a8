//! Equivalence of the streaming core with the batch numerics, and the running Allan deviation
//! against published Stable32 values and an exact integer reference.
//!
//! - Streaming a trace through `Corrector` in frames of random sizes (1 to 65,536 samples)
//!   gives the compensated samples of `analysis::kalman::filter` on the whole trace with the
//!   same state space (<= 1e-12 relative, f64 frames), for the paper and the Harvey forms.
//! - The running Allan deviations at the end equal `analysis::allan::overlapping_adev` at the
//!   same octave factors, before and after compensation.
//! - `RunningAllan` reproduces Stable32's overlapping ADEV tables (NBS14, pink FM noise;
//!   deviation 1e-4 relative as printed, term counts exact), and an exact integer-arithmetic
//!   result on a stream whose prefix sums exceed 2^53.

use driftlab::analysis::ArmaModel;
use driftlab::analysis::allan::{AllanOptions, DataKind, TauSpec, overlapping_adev};
use driftlab::analysis::kalman::{KalmanOptions, filter};
use driftlab::analysis::pipeline::CompensatedOutput;
use driftlab::analysis::state_space::{Form, MeasurementNoise};
use driftlab::stream::corrector::{Codec, Corrector, CorrectorSettings, state_space};
use driftlab::stream::protocol::{KalmanSettings, SampleFormat};
use driftlab::stream::running_allan::RunningAllan;
use driftlab::trace::Unit;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

const RATE_HZ: f64 = 100_000.0;

/// The paper's eq. 2 model: ARMA(2,1), "+" MA sign, sigma_a^2 = 66.5146 nm^2 (var 188.9).
fn paper_model() -> ArmaModel {
    ArmaModel {
        phi: vec![0.7358, 0.01263],
        theta: vec![0.1592],
        sigma2: 66.514_614_584_784,
    }
}

/// ARMA(2,1) plus white noise of variance 10 nm^2 around a level of 2.277 nm (the paper's
/// mean), seeded.
fn series(n: usize, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let m = paper_model();
    let sa = m.sigma2.sqrt();
    let (mut x1, mut x2, mut a1) = (0.0, 0.0, 0.0);
    (0..n + 1000)
        .map(|_| {
            let a: f64 = sa * rng.sample::<f64, _>(StandardNormal);
            let x = m.phi[0] * x1 + m.phi[1] * x2 + a + m.theta[0] * a1;
            (x2, x1, a1) = (x1, x, a);
            2.277 + x + 10f64.sqrt() * rng.sample::<f64, _>(StandardNormal)
        })
        .skip(1000)
        .collect()
}

fn f64_frame(x: &[f64]) -> Vec<u8> {
    x.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// Streams `x` in frames of random sizes 1..=65536 through the codec and a corrector.
fn stream_in_random_frames(
    x: &[f64],
    corrector: &mut Corrector,
    codec: &Codec,
    seed: u64,
) -> (Vec<f64>, usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut decoded, mut out_nm, mut out_bytes, mut back) = (vec![], vec![], vec![], vec![]);
    let mut all = Vec::with_capacity(x.len());
    let (mut i, mut frames) = (0, 0);
    while i < x.len() {
        let len: usize = rng.random_range(1..=65536usize).min(x.len() - i);
        let frame = match codec.format {
            SampleFormat::F64le => f64_frame(&x[i..i + len]),
            SampleFormat::F32le => x[i..i + len]
                .iter()
                .flat_map(|&v| (v as f32).to_le_bytes())
                .collect(),
        };
        codec.decode(&frame, &mut decoded).expect("valid frame");
        corrector
            .process_into(&decoded, &mut out_nm)
            .expect("processes");
        codec.encode(&out_nm, &mut out_bytes);
        codec.decode(&out_bytes, &mut back).expect("valid reply");
        assert_eq!(back.len(), len, "one reply of the same length per frame");
        all.extend_from_slice(&back);
        i += len;
        frames += 1;
    }
    (all, frames)
}

fn max_relative_error(got: &[f64], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len());
    let rms = (want.iter().map(|v| v * v).sum::<f64>() / want.len() as f64).sqrt();
    got.iter()
        .zip(want)
        .map(|(g, w)| (g - w).abs() / w.abs().max(rms))
        .fold(0.0, f64::max)
}

fn check_equivalence(settings: KalmanSettings, r_nm2: f64, seed: u64) {
    let x = series(1_000_000, seed);
    let ss = state_space(&paper_model(), &settings, r_nm2).expect("state space");
    let opts = settings.kalman_options();
    let mean = x.iter().sum::<f64>() / x.len() as f64;
    // The batch pipeline filters the demeaned record.
    let demeaned: Vec<f64> = x.iter().map(|v| v - mean).collect();
    let batch = filter(&ss, &demeaned, &opts, None).expect("batch filter");
    let codec = Codec::new(SampleFormat::F64le, Unit::Nm, None, 65536).expect("codec");
    let cs = CorrectorSettings {
        rate_hz: RATE_HZ,
        offset_nm: mean,
        restore_offset: false,
        allan_max_m: 1 << 14,
        ..CorrectorSettings::default()
    };
    let mut corrector = Corrector::new(&ss, &opts, cs).expect("corrector");
    let (streamed, frames) = stream_in_random_frames(&x, &mut corrector, &codec, seed + 1);
    assert!(frames > 20, "only {frames} frames");
    let err = max_relative_error(&streamed, &batch.filtered);
    eprintln!(
        "{:?}: {frames} frames, max relative error {err:e}",
        settings.form
    );
    assert!(
        err <= 1e-12,
        "{:?}: streamed vs batch {err:e}",
        settings.form
    );
    assert_eq!(corrector.converged_at(), batch.converged_at);

    // Running Allan at the end equals the batch overlapping ADEV at the same factors.
    let aopts = AllanOptions {
        taus: TauSpec::Octave,
        ..AllanOptions::default()
    };
    let before = overlapping_adev(&demeaned, RATE_HZ, DataKind::Frequency, &aopts).expect("adev");
    let after =
        overlapping_adev(&batch.filtered, RATE_HZ, DataKind::Frequency, &aopts).expect("adev");
    let running = corrector.allan();
    assert_eq!(running.len(), 15, "octaves 1 .. 2^14");
    let mut worst = 0.0f64;
    for p in &running {
        let b = before
            .points
            .iter()
            .find(|q| q.m == p.m)
            .expect("same factor in batch");
        let a = after
            .points
            .iter()
            .find(|q| q.m == p.m)
            .expect("same factor in batch");
        assert_eq!(p.terms as usize, b.terms, "m = {}", p.m);
        let eb = (p.deviation_in_nm - b.deviation).abs() / b.deviation;
        let ea = (p.deviation_out_nm - a.deviation).abs() / a.deviation;
        worst = worst.max(eb).max(ea);
        assert!(eb < 1e-11 && ea < 1e-11, "m = {}: {eb:e} {ea:e}", p.m);
        assert!((p.tau_s - b.tau_s).abs() <= 1e-15 * b.tau_s);
    }
    eprintln!(
        "{:?}: running vs batch Allan, worst relative difference {worst:e}",
        settings.form
    );
    // The live intervals are the batch ones at white noise (alpha = 0, 68.3 %).
    let white = AllanOptions {
        alpha: Some(0),
        ..aopts.clone()
    };
    let wb = overlapping_adev(&demeaned, RATE_HZ, DataKind::Frequency, &white).expect("adev");
    let wa = overlapping_adev(&batch.filtered, RATE_HZ, DataKind::Frequency, &white).expect("adev");
    for p in &running {
        let b = wb.points.iter().find(|q| q.m == p.m).expect("factor");
        let a = wa.points.iter().find(|q| q.m == p.m).expect("factor");
        let close = |got: Option<f64>, want: f64| {
            let g = got.unwrap_or_else(|| panic!("m = {}: no interval", p.m));
            (g - want).abs() <= 1e-9 * want
        };
        assert!(
            close(p.edf, b.edf),
            "m = {}: edf {:?} vs {}",
            p.m,
            p.edf,
            b.edf
        );
        assert!(
            close(p.lower_in_nm, b.lower) && close(p.upper_in_nm, b.upper),
            "m = {}",
            p.m
        );
        assert!(
            close(p.lower_out_nm, a.lower) && close(p.upper_out_nm, a.upper),
            "m = {}",
            p.m
        );
        assert!(p.lower_in_nm < Some(p.deviation_in_nm) && Some(p.deviation_in_nm) < p.upper_in_nm);
    }
    // Variances: population variance of the demeaned input and of the batch output.
    let var = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64
    };
    let (vi, vo) = (var(&demeaned), var(&batch.filtered));
    let gi = corrector.variance_in_nm2().expect("variance");
    let go = corrector.variance_out_nm2().expect("variance");
    assert!((gi - vi).abs() <= 1e-12 * vi && (go - vo).abs() <= 1e-12 * vo);
}

#[test]
fn random_frames_equal_the_batch_filter_paper_form() {
    check_equivalence(KalmanSettings::default(), paper_model().sigma2, 11);
}

#[test]
fn random_frames_equal_the_batch_filter_harvey_form() {
    let settings = KalmanSettings {
        form: Form::Harvey,
        measurement_noise: MeasurementNoise::Value(10.0),
        ..KalmanSettings::default()
    };
    check_equivalence(settings, 10.0, 23);
}

#[test]
fn f32_frames_equal_the_batch_filter_on_f32_samples_to_f32_precision() {
    let x: Vec<f64> = series(200_000, 5)
        .iter()
        .map(|&v| v as f32 as f64)
        .collect();
    let settings = KalmanSettings::default();
    let ss = state_space(&paper_model(), &settings, paper_model().sigma2).expect("ss");
    let opts = KalmanOptions::default();
    let batch = filter(&ss, &x, &opts, None).expect("batch");
    let codec = Codec::new(SampleFormat::F32le, Unit::Nm, None, 65536).expect("codec");
    let cs = CorrectorSettings {
        rate_hz: RATE_HZ,
        ..CorrectorSettings::default()
    };
    let mut corrector = Corrector::new(&ss, &opts, cs).expect("corrector");
    let (streamed, _) = stream_in_random_frames(&x, &mut corrector, &codec, 6);
    let want: Vec<f64> = batch.filtered.iter().map(|&v| v as f32 as f64).collect();
    assert_eq!(
        streamed, want,
        "the f32 reply is the batch output rounded to f32"
    );
}

#[test]
fn restored_offset_is_added_back() {
    let x = series(10_000, 9);
    let settings = KalmanSettings::default();
    let ss = state_space(&paper_model(), &settings, paper_model().sigma2).expect("ss");
    let opts = KalmanOptions::default();
    let shifted: Vec<f64> = x.iter().map(|v| v - 2.0).collect();
    let batch = filter(&ss, &shifted, &opts, None).expect("batch");
    let cs = CorrectorSettings {
        rate_hz: RATE_HZ,
        offset_nm: 2.0,
        restore_offset: true,
        allan_max_m: 4,
        ..CorrectorSettings::default()
    };
    let mut c = Corrector::new(&ss, &opts, cs).expect("corrector");
    let mut out = Vec::new();
    c.process_into(&x, &mut out).expect("processes");
    for (o, b) in out.iter().zip(&batch.filtered) {
        assert!((o - (b + 2.0)).abs() <= 1e-12 * (b.abs() + 2.0));
    }
}

#[test]
fn residual_output_is_the_measurement_minus_the_batch_estimate() {
    // The pipeline's `compensation.output = "residual"`: y - C s(k|k), and the running
    // statistics of the output are those of the residual.
    let x = series(50_000, 13);
    let settings = KalmanSettings {
        output: CompensatedOutput::Residual,
        ..KalmanSettings::default()
    };
    let ss = state_space(&paper_model(), &settings, paper_model().sigma2).expect("ss");
    let opts = settings.kalman_options();
    let batch = filter(&ss, &x, &opts, None).expect("batch");
    let residual: Vec<f64> = x.iter().zip(&batch.filtered).map(|(y, e)| y - e).collect();
    let cs = CorrectorSettings {
        rate_hz: RATE_HZ,
        output: settings.output,
        allan_max_m: 1 << 10,
        ..CorrectorSettings::default()
    };
    let mut c = Corrector::new(&ss, &opts, cs).expect("corrector");
    let codec = Codec::new(SampleFormat::F64le, Unit::Nm, None, 65536).expect("codec");
    let (streamed, _) = stream_in_random_frames(&x, &mut c, &codec, 14);
    let rms = (residual.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt();
    let worst = streamed
        .iter()
        .zip(&residual)
        .map(|(a, b)| (a - b).abs() / rms)
        .fold(0.0, f64::max);
    assert!(worst <= 1e-12, "residual vs batch {worst:e}");
    let aopts = AllanOptions {
        taus: TauSpec::Octave,
        ..AllanOptions::default()
    };
    let after = overlapping_adev(&residual, RATE_HZ, DataKind::Frequency, &aopts).expect("adev");
    for p in c.allan() {
        let a = after.points.iter().find(|q| q.m == p.m).expect("factor");
        let e = (p.deviation_out_nm - a.deviation).abs() / a.deviation;
        assert!(e < 1e-11, "m = {}: {e:e}", p.m);
    }
    // A residual carries no offset to restore.
    let both = CorrectorSettings {
        restore_offset: true,
        ..cs
    };
    assert!(Corrector::new(&ss, &opts, both).is_err());
}

/// Reads a Stable32 table: rows `AF Tau # Alpha Min Sigma Max`.
fn stable32(path: &str) -> Vec<(usize, u64, f64)> {
    std::fs::read_to_string(path)
        .expect("table")
        .lines()
        .filter(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let c: Vec<&str> = l.split_whitespace().collect();
            (
                c[0].parse().expect("AF"),
                c[2].parse().expect("#"),
                c[5].parse().expect("sigma"),
            )
        })
        .collect()
}

fn numbers(path: &str) -> Vec<f64> {
    std::fs::read_to_string(path)
        .expect("data")
        .lines()
        .filter(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty())
        .map(|l| l.trim().parse().expect("number"))
        .collect()
}

#[test]
fn running_allan_matches_stable32_pink_frequency_octaves() {
    let x = numbers("tests/data/allan/pink_frequency/pink_frequency.txt");
    assert_eq!(x.len(), 10_000);
    let table = stable32("tests/data/allan/pink_frequency/s32_oadev_octave.txt");
    let mut ra = RunningAllan::octave(1.0, 4096).expect("valid");
    // Streamed in uneven pieces.
    let mut i = 0;
    for len in [1usize, 2, 3, 4096, 5000, 7].iter().cycle() {
        if i >= x.len() {
            break;
        }
        let j = (i + len).min(x.len());
        ra.push(&x[i..j]);
        i = j;
    }
    let pts = ra.points();
    assert_eq!(
        pts.len(),
        table.len(),
        "same octave factors as Stable32 (m <= N/4)"
    );
    for ((m, terms, sigma), p) in table.iter().zip(&pts) {
        assert_eq!(p.m, *m);
        assert_eq!(p.terms, *terms, "m = {m}");
        assert!(
            ((p.deviation_nm - sigma) / sigma).abs() < 1e-4,
            "m = {m}: {}",
            p.deviation_nm
        );
    }
}

#[test]
fn running_allan_matches_nbs14_published_values() {
    let x = numbers("tests/data/allan/nbs14/nbs14_1000point_frequency.txt");
    assert_eq!(x.len(), 1000);
    let mut ra = RunningAllan::with_factors(1.0, &[1, 10, 100]).expect("valid");
    for piece in x.chunks(37) {
        ra.push(piece);
    }
    // OADEV at tau = 1, 10, 100 (NIST SP 1065, p. 108).
    let published = [2.922319e-01, 9.159953e-02, 3.241343e-02];
    let pts = ra.points();
    assert_eq!(pts.len(), 3);
    for (p, want) in pts.iter().zip(published) {
        assert!(((p.deviation_nm - want) / want).abs() < 1e-6, "m = {}", p.m);
        assert_eq!(p.terms, 1000 - 2 * p.m as u64 + 1);
    }
    // The 10-point set (frequency form, 9 values): OADEV 91.22945 (tau 1), 85.95287 (tau 2).
    let y = [
        892.0, 809.0, 823.0, 798.0, 671.0, 644.0, 883.0, 903.0, 677.0,
    ];
    let mut ra = RunningAllan::octave(1.0, 2).expect("valid");
    for v in y {
        ra.push(&[v]);
    }
    let pts = ra.points();
    assert!(((pts[0].deviation_nm - 91.22945) / 91.22945).abs() < 1e-6);
    assert!(((pts[1].deviation_nm - 85.95287) / 85.95287).abs() < 1e-6);
}

#[test]
fn running_allan_is_exact_when_prefix_sums_exceed_2_pow_53() {
    // Integer samples at a level of 1e12 with a drift of 10^4 per sample: the prefix sums of
    // the offset-free samples reach ~2e16 > 2^53, where a plain f64 running sum is no longer
    // exact (ulp 4). The exact overlapping Allan sum is computed in i128.
    let n: usize = 2_000_000;
    let xi: Vec<i64> = (0..n as i64)
        .map(|k| 1_000_000_000_000 + 10_000 * k + (k * k) % 7 - 3 * (k % 3))
        .collect();
    let x: Vec<f64> = xi.iter().map(|&v| v as f64).collect();
    assert!(
        xi.iter()
            .zip(&x)
            .all(|(&a, &b)| a as f64 == b && b as i64 == a)
    );
    let max_m = 1 << 10;
    let mut ra = RunningAllan::octave(1.0, max_m).expect("valid");
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut i = 0;
    while i < n {
        let len = rng.random_range(1..=65536usize).min(n - i);
        ra.push(&x[i..i + len]);
        i += len;
    }
    let mut z = vec![0i128; n + 1];
    for k in 0..n {
        z[k + 1] = z[k] + (xi[k] - xi[0]) as i128;
    }
    assert!(z[n] > 1i128 << 54);
    for p in ra.points() {
        let m = p.m;
        let s: i128 = (2 * m..=n)
            .map(|j| {
                let d = z[j] - 2 * z[j - m] + z[j - 2 * m];
                d * d
            })
            .sum();
        let terms = (n - 2 * m + 1) as f64;
        let want = (s as f64 / (2.0 * (m * m) as f64 * terms)).sqrt();
        let err = ((p.deviation_nm - want) / want).abs();
        eprintln!("m = {m}: relative error {err:e}");
        assert!(
            err < 1e-13,
            "m = {m}: {} vs {want} ({err:e})",
            p.deviation_nm
        );
    }
}
