//! Welch PSD and its summary against analytic spectra: white noise (2 s2/fs, Parseval), AR(1)
//! (2 s2/fs / |1 - phi e^{-iw}|^2, flatness 1 - phi^2 by Kolmogorov's formula), sinusoids.

use driftlab::analysis::AnalysisError;
use driftlab::analysis::spectrum::{
    DEFAULT_SUMMARY_POINTS, Overlap, Psd, default_segment_len, residual_psd_summary, summarize,
    welch, welch_with_overlap,
};
use std::f64::consts::PI;

use crate::reference_support;
use reference_support::Rng;

fn white(n: usize, variance: f64, seed: u64) -> Vec<f64> {
    let mut rng = Rng(seed);
    let s = variance.sqrt();
    (0..n).map(|_| s * rng.normal()).collect()
}

fn ar1(n: usize, phi: f64, innovation_variance: f64, seed: u64) -> Vec<f64> {
    let e = white(n + 1000, innovation_variance, seed);
    let mut x = 0.0;
    let mut out = Vec::with_capacity(n);
    for (k, v) in e.into_iter().enumerate() {
        x = phi * x + v;
        if k >= 1000 {
            out.push(x);
        }
    }
    out
}

fn ar1_density(f: f64, fs: f64, phi: f64, s2: f64) -> f64 {
    let w = 2.0 * PI * f / fs;
    2.0 * s2 / fs / (1.0 - 2.0 * phi * w.cos() + phi * phi)
}

const FS: f64 = 100_000.0;
const N: usize = 1 << 20;
const L: usize = 1024;

#[test]
fn layout_of_the_result() {
    let x = white(10_000, 1.0, 1);
    let p = welch(&x, FS, 1000).unwrap();
    assert_eq!(p.segment_len, 1000);
    // step 500: floor((10000 - 1000) / 500) + 1 segments
    assert_eq!(p.segments, 19);
    assert_eq!(p.frequency_hz.len(), 501);
    assert_eq!(p.density_nm2_per_hz.len(), 501);
    assert_eq!(p.frequency_hz[0], 0.0);
    assert!((p.frequency_hz[500] - FS / 2.0).abs() < 1e-9);
    assert!((p.frequency_hz[1] - 100.0).abs() < 1e-12);
    assert_eq!(default_segment_len(10_000_000), 4096);
    assert_eq!(default_segment_len(3000), 2048);
    assert_eq!(default_segment_len(4096), 4096);
    assert_eq!(default_segment_len(1), 1);
}

#[test]
fn white_noise_level_and_parseval() {
    let s2 = 4.0;
    let x = white(N, s2, 2024);
    let p = welch(&x, FS, L).unwrap();
    assert_eq!(p.segments, 2047);
    let interior = &p.density_nm2_per_hz[1..L / 2];
    let level = interior.iter().sum::<f64>() / interior.len() as f64;
    let want = 2.0 * s2 / FS;
    assert!(
        (level / want - 1.0).abs() < 0.02,
        "level {level:e} vs {want:e}"
    );
    // Every band of 64 bins (away from the mean-removal bins 0, 1) is at the white level.
    for band in p.density_nm2_per_hz[2..L / 2].chunks(64) {
        let m = band.iter().sum::<f64>() / band.len() as f64;
        assert!(
            (m / want - 1.0).abs() < 0.03,
            "band level {m:e} vs {want:e}"
        );
    }
    // Integral of the one-sided density over all bins = variance.
    let df = FS / L as f64;
    let integral: f64 = p.density_nm2_per_hz.iter().sum::<f64>() * df;
    assert!(
        (integral / s2 - 1.0).abs() < 0.01,
        "integral {integral} vs {s2}"
    );
}

#[test]
fn disjoint_segments_layout() {
    let x = white(10_000, 1.0, 1);
    let p = welch_with_overlap(&x, FS, 1000, Overlap::None).unwrap();
    assert_eq!((p.segments, p.overlap), (10, Overlap::None));
    let p = welch_with_overlap(&x[..9_999], FS, 1000, Overlap::None).unwrap();
    assert_eq!(p.segments, 9);
    assert_eq!(welch(&x, FS, 1000).unwrap().overlap, Overlap::Half);
}

/// The degrees of freedom the module doc states, from the spread of the interior bins of
/// white Gaussian noise around their level. Bins 2..L/2-2 of a Hann periodogram are exactly
/// level x chi2(2)/2 (the window's square has no component at twice their frequency), so:
/// - disjoint segments, K of them: each bin is level x chi2(2K)/(2K), variance 1/K;
/// - half overlap, K' segments: neighbours' periodograms are correlated 1/36 (the squared
///   overlap sum of the Hann window, (L/16)^2 / (3L/8)^2), variance (1 + 2/36 (1 - 1/K'))/K'.
#[test]
fn bin_spread_matches_the_degrees_of_freedom() {
    let (n, l) = (1usize << 22, 4096usize);
    let x = white(n, 1.0, 99);
    let k = (n / l) as f64;
    let k_half = (2 * n / l - 1) as f64;
    for (overlap, segments, want) in [
        (Overlap::None, k, 1.0 / k),
        (
            Overlap::Half,
            k_half,
            (1.0 + 2.0 / 36.0 * (1.0 - 1.0 / k_half)) / k_half,
        ),
    ] {
        let p = welch_with_overlap(&x, FS, l, overlap).unwrap();
        assert_eq!(p.segments as f64, segments);
        let level = 2.0 / FS;
        let r: Vec<f64> = p.density_nm2_per_hz[2..l / 2 - 1]
            .iter()
            .map(|d| d / level)
            .collect();
        let mean = r.iter().sum::<f64>() / r.len() as f64;
        let var = r.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (r.len() - 1) as f64;
        // 2045 bins, neighbours correlated 4/9: each variance is estimated to about 4 %, so
        // this tells the two overlaps' degrees of freedom (a factor 1.9) apart, not the 1/36.
        assert!((mean - 1.0).abs() < 0.005, "{overlap:?}: mean {mean}");
        assert!(
            (var / want - 1.0).abs() < 0.15,
            "{overlap:?}: bin variance {var:e}, want {want:e}"
        );
    }
}

/// Welch's density by its definition (module doc of `spectrum.rs`, scipy's conventions),
/// each segment's DFT summed term by term: O(L^2), for short segments only.
fn welch_by_definition(x: &[f64], fs: f64, l: usize, step: usize) -> Vec<f64> {
    let w: Vec<f64> = (0..l)
        .map(|j| 0.5 - 0.5 * (2.0 * PI * j as f64 / l as f64).cos())
        .collect();
    let w2: f64 = w.iter().map(|v| v * v).sum();
    let segments = (x.len() - l) / step + 1;
    let mut power = vec![0.0; l / 2 + 1];
    for s in 0..segments {
        let seg = &x[s * step..s * step + l];
        let mean = seg.iter().sum::<f64>() / l as f64;
        for (k, p) in power.iter_mut().enumerate() {
            let (mut re, mut im) = (0.0, 0.0);
            for (j, (&v, &wj)) in seg.iter().zip(&w).enumerate() {
                let angle = -2.0 * PI * (j * k % l) as f64 / l as f64;
                re += (v - mean) * wj * angle.cos();
                im += (v - mean) * wj * angle.sin();
            }
            *p += re * re + im * im;
        }
    }
    power
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let one_sided = if (1..=(l - 1) / 2).contains(&k) {
                2.0
            } else {
                1.0
            };
            one_sided * p / (fs * w2 * segments as f64)
        })
        .collect()
}

#[test]
fn density_equals_its_definition_for_odd_and_even_segment_counts() {
    // 9 half-overlapping or 5 disjoint segments of 16 (the last FFT has no partner), 10 or
    // 6 of 15 (every segment paired), and an AR(1) on an offset for some structure.
    let x: Vec<f64> = ar1(80, 0.7, 1.0, 5).iter().map(|v| 40.0 + v).collect();
    let y: Vec<f64> = ar1(90, -0.4, 1.0, 6);
    for (series, l) in [(&x, 16), (&y, 15)] {
        for overlap in [Overlap::Half, Overlap::None] {
            let step = overlap.step(l);
            let got = welch_with_overlap(series, FS, l, overlap).unwrap();
            let want = welch_by_definition(series, FS, l, step);
            assert_eq!(got.segments, (series.len() - l) / step + 1);
            let top = want.iter().cloned().fold(0.0, f64::max);
            for (k, (g, w)) in got.density_nm2_per_hz.iter().zip(&want).enumerate() {
                assert!(
                    (g - w).abs() <= 1e-12 * top,
                    "L {l} {overlap:?} bin {k}: {g:e} vs {w:e}"
                );
            }
        }
    }
}

#[test]
fn odd_segment_length_has_the_same_scaling() {
    let s2 = 2.0;
    let x = white(500_000, s2, 77);
    let p = welch(&x, FS, 1001).unwrap();
    assert_eq!(p.density_nm2_per_hz.len(), 501);
    let interior = &p.density_nm2_per_hz[1..];
    let level = interior.iter().sum::<f64>() / interior.len() as f64;
    assert!(
        (level / (2.0 * s2 / FS) - 1.0).abs() < 0.02,
        "level {level:e}"
    );
}

#[test]
fn ar1_matches_its_analytic_spectrum() {
    for phi in [0.5, 0.9, -0.6] {
        let s2 = 66.5;
        let x = ar1(N, phi, s2, 31 + (phi * 10.0) as u64);
        let p = welch(&x, FS, L).unwrap();
        for start in (2..L / 2).step_by(16) {
            let end = (start + 16).min(L / 2);
            let est: f64 = p.density_nm2_per_hz[start..end].iter().sum();
            let want: f64 = p.frequency_hz[start..end]
                .iter()
                .map(|&f| ar1_density(f, FS, phi, s2))
                .sum();
            let rel = est / want - 1.0;
            assert!(
                rel.abs() < 0.03,
                "phi {phi}, bins {start}..{end}: relative error {rel}"
            );
        }
    }
}

#[test]
fn sine_power_sits_at_its_bin() {
    let amplitude = 3.0;
    let k0 = 100;
    let f0 = k0 as f64 * FS / L as f64;
    let x: Vec<f64> = (0..200_000)
        .map(|i| amplitude * (2.0 * PI * f0 * i as f64 / FS + 0.3).sin())
        .collect();
    let p = welch(&x, FS, L).unwrap();
    let peak = argmax(&p.density_nm2_per_hz);
    assert_eq!(peak, k0);
    // A whole number of periods per segment: the Hann main lobe (bins k0-1..=k0+1) holds all
    // of the power A^2/2.
    let df = FS / L as f64;
    let lobe: f64 = p.density_nm2_per_hz[k0 - 1..=k0 + 1].iter().sum::<f64>() * df;
    let want = amplitude * amplitude / 2.0;
    assert!(
        (lobe / want - 1.0).abs() < 1e-9,
        "main-lobe power {lobe} vs {want}"
    );
    let total: f64 = p.density_nm2_per_hz.iter().sum::<f64>() * df;
    assert!(
        (total / want - 1.0).abs() < 1e-9,
        "total power {total} vs {want}"
    );

    // Off-bin (k = 257.3): the peak is at the nearest bin.
    let f1 = 257.3 * FS / L as f64;
    let y: Vec<f64> = (0..200_000)
        .map(|i| (2.0 * PI * f1 * i as f64 / FS).sin())
        .collect();
    assert_eq!(argmax(&welch(&y, FS, L).unwrap().density_nm2_per_hz), 257);
}

fn argmax(v: &[f64]) -> usize {
    let mut best = 0;
    for (i, &d) in v.iter().enumerate() {
        if d > v[best] {
            best = i;
        }
    }
    best
}

#[test]
fn large_offset_does_not_change_the_spectrum() {
    let x = white(1 << 17, 1.0, 5);
    let shifted: Vec<f64> = x.iter().map(|v| v + 1e9).collect();
    let a = welch(&x, FS, L).unwrap();
    let b = welch(&shifted, FS, L).unwrap();
    // Bins >= 2: the per-segment mean removal takes the offset out; what is left is the
    // quantisation of the shifted samples (ulp(1e9) = 1.2e-7 against a unit deviation).
    for (k, (da, db)) in a
        .density_nm2_per_hz
        .iter()
        .zip(&b.density_nm2_per_hz)
        .enumerate()
        .skip(2)
    {
        assert!((db / da - 1.0).abs() < 1e-5, "bin {k}: {da:e} vs {db:e}");
    }
}

#[test]
fn flatness_and_low_high_ratio() {
    let s2 = 1.0;
    let w = summarize(
        &welch(&white(N, s2, 8), FS, L).unwrap(),
        DEFAULT_SUMMARY_POINTS,
    );
    assert!(
        w.flatness > 0.99 && w.flatness <= 1.0,
        "white flatness {}",
        w.flatness
    );
    assert!(
        (w.low_high_ratio - 1.0).abs() < 0.05,
        "white ratio {}",
        w.low_high_ratio
    );

    let phi = 0.9;
    let p = welch(&ar1(N, phi, s2, 9), FS, L).unwrap();
    let a = summarize(&p, DEFAULT_SUMMARY_POINTS);
    // Kolmogorov: the geometric mean of 1/|1 - phi e^{-iw}|^2 is 1 and its arithmetic mean
    // 1/(1 - phi^2), so the flatness is 1 - phi^2 = 0.19.
    let want = 1.0 - phi * phi;
    assert!(
        (a.flatness / want - 1.0).abs() < 0.05,
        "AR(1) flatness {} vs {want}",
        a.flatness
    );
    // Low/high ratio from the analytic density over the same tenths of the interior bins.
    let m = L / 2 - 1;
    let t = m / 10;
    let mean_density = |bins: std::ops::Range<usize>| {
        let len = bins.len() as f64;
        bins.map(|k| ar1_density(p.frequency_hz[k], FS, phi, s2))
            .sum::<f64>()
            / len
    };
    let ratio = mean_density(1..1 + t) / mean_density(m + 1 - t..m + 1);
    assert!(
        (a.low_high_ratio / ratio - 1.0).abs() < 0.05,
        "AR(1) low/high {} vs {ratio}",
        a.low_high_ratio
    );
}

/// A synthetic PSD whose density equals its frequency: every band's mean density must equal
/// its mean frequency, the bands must tile the interior bins, and there must be exactly
/// `points` of them.
#[test]
fn summary_bands_tile_the_interior() {
    let l = 4096;
    let freq: Vec<f64> = (0..=l / 2).map(|k| k as f64 * 10.0).collect();
    let psd = Psd {
        frequency_hz: freq.clone(),
        density_nm2_per_hz: freq.clone(),
        segment_len: l,
        segments: 1,
        overlap: Overlap::Half,
    };
    let s = summarize(&psd, 128);
    assert_eq!(s.frequency_hz.len(), 128);
    assert_eq!(s.density_nm2_per_hz.len(), 128);
    assert_eq!(s.frequency_hz[0], 10.0); // the lowest band is bin 1 alone
    for (f, d) in s.frequency_hz.iter().zip(&s.density_nm2_per_hz) {
        assert!((f - d).abs() <= 1e-9 * f, "{f} vs {d}");
    }
    assert!(s.frequency_hz.windows(2).all(|w| w[1] > w[0]));
    // The highest band ends at the last interior bin, (l - 1)/2 = 2047, below Nyquist.
    assert!(*s.frequency_hz.last().unwrap() < 2047.0 * 10.0);
    // Log spacing: band-centre ratios at the top are roughly constant, wider than one bin.
    let r1 = s.frequency_hz[127] / s.frequency_hz[126];
    let r2 = s.frequency_hz[100] / s.frequency_hz[99];
    assert!((r1 / r2 - 1.0).abs() < 0.05 && r1 > 1.01, "{r1} {r2}");

    let flat = Psd {
        density_nm2_per_hz: vec![2.0; l / 2 + 1],
        ..psd.clone()
    };
    let f = summarize(&flat, 128);
    assert!((f.flatness - 1.0).abs() < 1e-12);
    assert!((f.low_high_ratio - 1.0).abs() < 1e-12);
    assert!(
        f.density_nm2_per_hz
            .iter()
            .all(|&d| (d - 2.0).abs() < 1e-12)
    );

    // Fewer interior bins than points: one band per bin. Zero points: one band.
    let small = Psd {
        frequency_hz: (0..=8).map(f64::from).collect(),
        density_nm2_per_hz: (0..=8).map(f64::from).collect(),
        segment_len: 16,
        segments: 1,
        overlap: Overlap::Half,
    };
    assert_eq!(
        summarize(&small, 128).frequency_hz,
        (1..=7).map(f64::from).collect::<Vec<_>>()
    );
    let one = summarize(&small, 0);
    assert_eq!(one.density_nm2_per_hz, vec![4.0]);
    // A degenerate hand-made PSD does not panic.
    let empty = Psd {
        frequency_hz: vec![],
        density_nm2_per_hz: vec![],
        segment_len: 0,
        segments: 0,
        overlap: Overlap::Half,
    };
    let e = summarize(&empty, 10);
    assert!(e.frequency_hz.is_empty() && e.flatness.is_nan());
}

#[test]
fn residual_summary_of_white_residuals() {
    let s = residual_psd_summary(&white(1 << 18, 3.0, 11), FS, 4096, Overlap::None).unwrap();
    assert_eq!(
        (s.segment_len, s.segments, s.overlap),
        (4096, 64, Overlap::None)
    );
    assert!(s.frequency_hz.len() <= DEFAULT_SUMMARY_POINTS);
    assert!(s.flatness > 0.95, "flatness {}", s.flatness);
    let level = 2.0 * 3.0 / FS;
    let top = s.density_nm2_per_hz.last().unwrap();
    assert!(
        (top / level - 1.0).abs() < 0.1,
        "top band {top:e} vs {level:e}"
    );
}

#[test]
fn bad_input_gives_errors() {
    let x = white(5000, 1.0, 3);
    for rate in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            welch(&x, rate, 1024),
            Err(AnalysisError::InvalidOption {
                name: "rate_hz",
                ..
            })
        ));
    }
    assert!(matches!(
        welch(&x, FS, 2),
        Err(AnalysisError::InvalidOption {
            name: "segment_len",
            ..
        })
    ));
    assert!(matches!(
        welch(&x, FS, 8192),
        Err(AnalysisError::TooFewSamples {
            needed: 8192,
            got: 5000,
            ..
        })
    ));
    let mut bad = x.clone();
    bad[1234] = f64::INFINITY;
    match welch(&bad, FS, 1024) {
        Err(AnalysisError::InvalidOption { reason, .. }) => assert!(reason.contains("1234")),
        other => panic!("expected an error naming sample 1234, got {other:?}"),
    }
    let constant = vec![7.0; 5000];
    let p = welch(&constant, FS, 1024).unwrap();
    assert!(p.density_nm2_per_hz.iter().all(|&d| d == 0.0));
    assert_eq!(
        residual_psd_summary(&constant, FS, 1024, Overlap::None),
        Err(AnalysisError::ZeroVariance)
    );
}
