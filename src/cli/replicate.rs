//! `driftlab replicate`: the paper's procedure on `simulate --preset paper` data, written up
//! beside the paper's own numbers in `docs/paper-replication.md`.
//!
//! Every number in the document comes from this run; nothing is typed in by hand except the
//! paper's values (Wang et al. 2014, Table 1 and section 4, as restated in docs/method.md).

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use clap::Args;

use crate::analysis::allan::{self, AllanOptions, DataKind, TauSpec};
use crate::analysis::kalman::{self, KalmanOptions};
use crate::analysis::pipeline::{
    self, CompensatedOutput, Compensation, CompensationMethod, Control, Options, Report,
};
use crate::analysis::selection::{self, Identification};
use crate::analysis::simulate;
use crate::analysis::state_space::{Form, MeasurementNoise, StateSpace};
use crate::analysis::{AnalysisError, ArmaModel, stationarity};
use crate::trace::{Source, Trace, Unit};

/// The paper's Table 1: (name, phi, theta, AIC).
const PAPER_TABLE: [(&str, &[f64], &[f64], f64); 5] = [
    ("AR(1)", &[0.802], &[], 7048324.0),
    ("AR(2)", &[0.893, -0.1134], &[], 7035383.0),
    ("AR(3)", &[0.8951, -0.1301, 0.01876], &[], 7035033.0),
    ("ARMA(1,1)", &[0.7523], &[0.1440], 7035041.0),
    ("ARMA(2,1)", &[0.7358, 0.01263], &[0.1592], 7035040.0),
];
const PAPER_VARIANCE_BEFORE: f64 = 188.90;
const PAPER_VARIANCE_AFTER: f64 = 8.41;

/// Options of `driftlab replicate`.
#[derive(Debug, Clone, Args)]
pub struct ReplicateArgs {
    /// Where to write the document.
    #[arg(long, default_value = "docs/paper-replication.md")]
    pub output: PathBuf,
    /// Seed of the simulated record.
    #[arg(long, default_value_t = 2014)]
    pub seed: u64,
    /// Samples of the simulated record (the paper's is 1e7: 100 s at 100 kHz).
    #[arg(long, default_value_t = 10_000_000)]
    pub samples: usize,
    /// Samples of the excerpt Table 1 is refitted on (the paper's AIC values imply 1e6).
    #[arg(long, default_value_t = 1_000_000)]
    pub excerpt: usize,
}

/// Runs `driftlab replicate`.
pub fn run(args: ReplicateArgs) -> i32 {
    match replicate(&args) {
        Ok(()) => 0,
        Err(message) => super::fail(message),
    }
}

/// One Kalman configuration and what it gave.
struct Setting {
    label: String,
    measurement_variance: f64,
    variance_estimate: f64,
    variance_residual: f64,
    adev_1s_estimate: Option<f64>,
    adev_1s_residual: Option<f64>,
}

fn replicate(args: &ReplicateArgs) -> Result<(), String> {
    let started = Instant::now();
    let params = simulate::paper_preset_with(args.samples, args.seed);
    let samples = simulate::simulate_bead(&params).map_err(|e| e.to_string())?;
    let trace = Trace {
        samples,
        rate_hz: params.rate_hz,
        unit: Unit::Nm,
        scale_nm_per_v: None,
        source: Source {
            name: Some(format!("simulate --preset paper --seed {}", args.seed)),
            ..Source::default()
        },
    };
    let report = pipeline::run(&trace, &Options::default(), &Control::none())
        .map_err(|e| e.to_string())?
        .report;

    let mut series = trace.samples.clone();
    stationarity::remove_mean(&mut series);
    let excerpt_len = args.excerpt.min(series.len());
    let excerpt = &series[..excerpt_len];
    let table = selection::identify(
        excerpt,
        trace.rate_hz,
        &Options::default().identification,
        &mut |_, _| Ok(()),
    )
    .map_err(|e| e.to_string())?;

    let kalman_section = |r: &Report| {
        r.compensation
            .clone()
            .ok_or_else(|| "the run has no Kalman compensation".to_string())
    };
    let comp = kalman_section(&report)?;
    let model = comp.model.clone();
    let settings = r_scan(&series, trace.rate_hz, &model).map_err(|e| e.to_string())?;
    let reproducing = reproducing_r(&series, &model).map_err(|e| e.to_string())?;
    let harvey = harvey_run(&trace).map_err(|e| e.to_string())?;
    let harvey_comp = kalman_section(&harvey)?;
    let mut drift_options = Options::default();
    drift_options.compensation.method = CompensationMethod::Drift;
    let drift_run = pipeline::run(&trace, &drift_options, &Control::none())
        .map_err(|e| e.to_string())?
        .report;

    let text = document(
        args,
        (&report, &comp),
        &table,
        excerpt_len,
        &settings,
        &reproducing,
        (&harvey, &harvey_comp),
    );
    let text = text + &drift_section(&drift_run)?;
    if let Some(dir) = args.output.parent() {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    std::fs::write(&args.output, text).map_err(|e| format!("{}: {e}", args.output.display()))?;
    eprintln!(
        "wrote {} in {:.1} s",
        args.output.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

fn adev_at_1s(x: &[f64], rate_hz: f64) -> Result<Option<f64>, AnalysisError> {
    let m = rate_hz.round() as usize;
    if m == 0 || 2 * m >= x.len() {
        return Ok(None);
    }
    let options = AllanOptions {
        taus: TauSpec::Explicit(vec![m]),
        ..AllanOptions::default()
    };
    let curve = allan::overlapping_adev(x, rate_hz, DataKind::Frequency, &options)?;
    Ok(curve.points.first().map(|p| p.deviation))
}

fn paper_filter(
    series: &[f64],
    model: &ArmaModel,
    measurement_variance: f64,
) -> Result<Vec<f64>, AnalysisError> {
    let ss = StateSpace::paper(model, 10.0, measurement_variance)?;
    Ok(kalman::filter(&ss, series, &KalmanOptions::default(), None)?.filtered)
}

fn variance(x: &[f64]) -> f64 {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n
}

/// The paper form at several R = c sigma_a^2: variance and ADEV(1 s) of both readings of
/// "the compensated trace".
fn r_scan(series: &[f64], rate_hz: f64, model: &ArmaModel) -> Result<Vec<Setting>, AnalysisError> {
    let mut settings = Vec::new();
    for c in [1.0, 3.0, 6.0, 9.0, 30.0, 100.0] {
        let r = c * model.sigma2;
        let estimate = paper_filter(series, model, r)?;
        let residual: Vec<f64> = series.iter().zip(&estimate).map(|(y, e)| y - e).collect();
        settings.push(Setting {
            label: format!("{c} sigma_a^2"),
            measurement_variance: r,
            variance_estimate: variance(&estimate),
            variance_residual: variance(&residual),
            adev_1s_estimate: adev_at_1s(&estimate, rate_hz)?,
            adev_1s_residual: adev_at_1s(&residual, rate_hz)?,
        });
    }
    Ok(settings)
}

/// For each reading of the output, the R (as a multiple of sigma_a^2) that gives the paper's
/// 188.90/8.41 reduction, found by bisection on log R; None when no R in 1e-3..1e4 does.
fn reproducing_r(
    series: &[f64],
    model: &ArmaModel,
) -> Result<[(CompensatedOutput, Option<f64>); 2], AnalysisError> {
    let target = PAPER_VARIANCE_BEFORE / PAPER_VARIANCE_AFTER;
    let before = variance(series);
    let ratio = |c: f64, output: CompensatedOutput| -> Result<f64, AnalysisError> {
        let estimate = paper_filter(series, model, c * model.sigma2)?;
        let after = match output {
            CompensatedOutput::Estimate => variance(&estimate),
            CompensatedOutput::Residual => {
                let n = series.len() as f64;
                let mean = series
                    .iter()
                    .zip(&estimate)
                    .map(|(y, e)| y - e)
                    .sum::<f64>()
                    / n;
                series
                    .iter()
                    .zip(&estimate)
                    .map(|(y, e)| (y - e - mean).powi(2))
                    .sum::<f64>()
                    / n
            }
        };
        Ok(before / after)
    };
    let mut found = [
        (CompensatedOutput::Estimate, None),
        (CompensatedOutput::Residual, None),
    ];
    for (output, result) in found.iter_mut() {
        let (mut lo, mut hi) = (1e-3_f64.ln(), 1e4_f64.ln());
        let f = |log_c: f64| ratio(log_c.exp(), *output).map(|r| r - target);
        let (f_lo, f_hi) = (f(lo)?, f(hi)?);
        if f_lo.signum() == f_hi.signum() {
            continue;
        }
        for _ in 0..30 {
            let mid = 0.5 * (lo + hi);
            if f(mid)?.signum() == f_lo.signum() {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        *result = Some((0.5 * (lo + hi)).exp());
    }
    Ok(found)
}

/// The correct ARMA state space with R = sigma_a^2, as the paper reads R. (R estimated from
/// the data is zero here: the estimator assumes the model describes the clean signal, and a
/// model fitted to the recorded series itself leaves no room for measurement noise; with R = 0
/// the filtered estimate equals the input.)
fn harvey_run(trace: &Trace) -> Result<Report, AnalysisError> {
    let mut options = Options::default();
    options.compensation.form = Form::Harvey;
    options.compensation.measurement_noise = MeasurementNoise::SigmaA2;
    options.compensation.output = CompensatedOutput::Estimate;
    Ok(pipeline::run(trace, &options, &Control::none())?.report)
}

fn fmt_opt(value: Option<f64>, digits: usize) -> String {
    value.map_or("-".into(), |v| format!("{v:.digits$}"))
}

fn coefficient_list(values: &[f64]) -> String {
    if values.is_empty() {
        return "-".into();
    }
    values
        .iter()
        .map(|v| format!("{v:.4}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn document(
    args: &ReplicateArgs,
    (report, comp): (&Report, &Compensation),
    table: &Identification,
    excerpt_len: usize,
    settings: &[Setting],
    reproducing: &[(CompensatedOutput, Option<f64>); 2],
    (harvey, hc): (&Report, &Compensation),
) -> String {
    let mut md = String::new();
    let pre = &report.preprocessing;
    let _ = writeln!(md, "# Replicating Wang et al. (2014) on simulated data\n");
    let _ = writeln!(
        md,
        "Produced by `driftlab replicate --seed {} --samples {} --excerpt {}` (driftlab {}). \
         Every number below comes from that run; the paper's numbers are from its Table 1 and \
         section 4 (see docs/method.md). Re-run the command to regenerate this file.\n",
        args.seed, args.samples, args.excerpt, report.software_version
    );
    let _ = writeln!(
        md,
        "The record is `driftlab simulate --preset paper --seed {}`: {} samples at {} Hz \
         ({:.0} s), an overdamped bead in a harmonic trap recorded by a detector that averages \
         over each sample interval, plus slow drift (random walk and a 1/f-like component) and \
         white detector noise.\n",
        args.seed, report.trace.samples, report.trace.rate_hz, report.trace.duration_s
    );

    let _ = writeln!(md, "## Step 1: preprocessing\n");
    let _ = writeln!(md, "| | paper | driftlab |\n|---|---|---|");
    let _ = writeln!(md, "| mean (nm) | 2.2770 | {:.4} |", pre.moments.mean_nm);
    let _ = writeln!(
        md,
        "| variance (nm^2) | 188.90 | {:.2} |",
        pre.moments.variance_population_nm2
    );
    let _ = writeln!(md, "| skewness | -0.0353 | {:.4} |", pre.moments.skewness);
    let _ = writeln!(
        md,
        "| kurtosis (Pearson) | 2.9365 | {:.4} |",
        pre.moments.kurtosis
    );
    let _ = writeln!(
        md,
        "| runs test, 20 segment means | stationary | {} runs, {} |",
        pre.runs_mean.runs,
        if pre.runs_mean.stationary {
            "stationary"
        } else {
            "non-stationary"
        }
    );
    let _ = writeln!(
        md,
        "| runs test, 20 segment mean squares | - | {} runs, {} |\n",
        pre.runs_mean_square.runs,
        if pre.runs_mean_square.stationary {
            "stationary"
        } else {
            "non-stationary"
        }
    );

    let _ = writeln!(md, "## Steps 2-4: Table 1\n");
    let _ = writeln!(
        md,
        "The paper's AIC values (about 7.035e6) equal -2 ln L + 2k of the exact Gaussian \
         likelihood for N = 1e6, not for the 1e7 samples of the full record, so the table is \
         refitted here on the first {excerpt_len} samples. AR(p) by Yule-Walker, ARMA by \
         Hannan-Rissanen; AIC from the exact likelihood at those estimates.\n"
    );
    let _ = writeln!(
        md,
        "| model | paper phi | paper theta | paper AIC | driftlab phi | driftlab theta | driftlab AIC | Ljung-Box p (lag 20) |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|");
    for (name, phi, theta, aic) in PAPER_TABLE {
        let ours = table.candidates.iter().find(|c| c.name == name);
        let (our_phi, our_theta, our_aic, lb) = match ours {
            Some(c) => (
                coefficient_list(&c.phi),
                coefficient_list(&c.theta),
                format!("{:.0}", c.aic),
                fmt_opt(c.ljung_box.last().and_then(|l| l.p_value), 3),
            ),
            None => ("-".into(), "-".into(), "-".into(), "-".into()),
        };
        let _ = writeln!(
            md,
            "| {name} | {} | {} | {aic:.0} | {our_phi} | {our_theta} | {our_aic} | {lb} |",
            coefficient_list(phi),
            coefficient_list(theta)
        );
    }
    let _ = writeln!(
        md,
        "\nSelected by AIC on the excerpt: **{}**; on the full record: **{}** ({}).\n",
        table.selected, report.identification.selected, report.identification.reason
    );

    let _ = writeln!(
        md,
        "## Step 5: Kalman compensation, the paper's state space\n"
    );
    let _ = writeln!(
        md,
        "Model {} with phi = [{}], theta = [{}], sigma_a^2 = {:.3} nm^2; Q = 10 sigma_a^2, \
         P(0) = I. The paper reports the variance falling from {PAPER_VARIANCE_BEFORE} to \
         {PAPER_VARIANCE_AFTER} nm^2 (23x) and the Allan deviation at 1 s from 0.7 to 0.1 nm.\n",
        comp.model.name(),
        coefficient_list(&comp.model.phi),
        coefficient_list(&comp.model.theta),
        comp.model.sigma2
    );
    let _ = writeln!(
        md,
        "| R | variance of Y_hat (nm^2) | ratio | ADEV(1 s) of Y_hat (nm) | variance of y - Y_hat (nm^2) | ratio | ADEV(1 s) of y - Y_hat (nm) |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|");
    let before = comp.variance_before_nm2;
    for s in settings {
        let _ = writeln!(
            md,
            "| {} ({:.1} nm^2) | {:.2} | {:.1}x | {} | {:.2} | {:.1}x | {} |",
            s.label,
            s.measurement_variance,
            s.variance_estimate,
            before / s.variance_estimate,
            fmt_opt(s.adev_1s_estimate, 3),
            s.variance_residual,
            before / s.variance_residual,
            fmt_opt(s.adev_1s_residual, 3)
        );
    }
    let _ = writeln!(
        md,
        "\nVariance of the filter input: {before:.2} nm^2; its Allan deviation at 1 s: {} nm.\n",
        fmt_opt(report.allan.at_1s_before_nm, 3)
    );
    for (output, c) in reproducing {
        let what = match output {
            CompensatedOutput::Estimate => "the filtered estimate Y_hat",
            CompensatedOutput::Residual => "the residual y - Y_hat",
        };
        let _ = match c {
            Some(c) => writeln!(
                md,
                "- Reading the compensated trace as {what}, the paper's 22.5x reduction \
                 (188.90/8.41) is reproduced at R = {c:.2} sigma_a^2."
            ),
            None => writeln!(
                md,
                "- Reading the compensated trace as {what}, no R between 1e-3 and 1e4 sigma_a^2 \
                 reproduces the paper's 22.5x reduction."
            ),
        };
    }

    let _ = writeln!(md, "\n## The correct ARMA state space\n");
    let _ = writeln!(
        md,
        "Harvey form (transition with phi in the first column, noise loading [1, theta]^T, \
         observation [1, 0]), R = sigma_a^2 = {:.3} nm^2. The compensated trace is the filtered \
         estimate Y_hat. Variance {:.2} -> {:.2} nm^2 ({:.1}x); Allan deviation at 1 s \
         {} -> {} nm; minimum of the compensated curve {} nm at {} s.\n",
        hc.measurement_variance_nm2,
        hc.variance_before_nm2,
        hc.variance_after_nm2,
        hc.reduction_ratio,
        fmt_opt(harvey.allan.at_1s_before_nm, 3),
        fmt_opt(harvey.allan.at_1s_after_nm, 3),
        fmt_opt(
            harvey.allan.minimum_after.as_ref().map(|m| m.deviation_nm),
            3
        ),
        fmt_opt(harvey.allan.minimum_after.as_ref().map(|m| m.tau_s), 5),
    );

    let _ = writeln!(md, "## Why the numbers differ\n");
    md.push_str(EXPLANATION);
    md
}

/// The structural drift model on the same record: the fit, and the Allan tail from 1 s on
/// before and after the smoothed drift is removed, beside the paper's figures at 1 s.
fn drift_section(report: &Report) -> Result<String, String> {
    let drift = report
        .drift
        .as_ref()
        .ok_or_else(|| "the drift run has no drift section".to_string())?;
    let p = &drift.fit.params;
    let mut md = String::new();
    let _ = writeln!(md, "\n## Drift removed as a component of its own\n");
    let _ = writeln!(
        md,
        "`compensation.method: drift` on the same record: the bead as AR(1), the drift as a \
         random walk (local level), white detector noise, fitted by exact maximum likelihood \
         (docs/method.md, section 7); the compensated trace is y minus the smoothed drift.\n"
    );
    let _ = writeln!(
        md,
        "Fitted: sigma2.level = {:.4e} nm^2 per sample (diffusion {:.3} nm^2/s, {:.3} nm/sqrt(s)), \
         sigma2.ar = {:.3} nm^2, phi = {:.5}, sigma2.irregular = {:.3e} nm^2; {}. The drift holds \
         {:.2} % of the variance; variance {:.2} -> {:.2} nm^2.\n",
        p.sigma2_level,
        drift.diffusion_nm2_per_s,
        drift.diffusion_nm_per_sqrt_s,
        p.sigma2_ar,
        p.ar.first().copied().unwrap_or(f64::NAN),
        p.sigma2_irregular,
        drift.verdict,
        100.0 * drift.drift_variance_share,
        drift.variance_before_nm2,
        drift.variance_after_nm2,
    );
    let _ = writeln!(
        md,
        "| tau (s) | ADEV before (nm) | 68 % interval | ADEV after (nm) | 68 % interval |\n|---|---|---|---|---|"
    );
    let allan = &report.allan;
    for (b, a) in allan.before.points.iter().zip(&allan.after.points) {
        if b.tau_s < 1.0 - 1e-9 {
            continue;
        }
        let _ = writeln!(
            md,
            "| {:.5} | {:.3} | {:.3} - {:.3} | {:.3} | {:.3} - {:.3} |",
            b.tau_s, b.deviation, b.lower, b.upper, a.deviation, a.lower, a.upper
        );
    }
    let _ = writeln!(
        md,
        "\nThe paper: 0.7 -> 0.1 nm at 1 s. Here at 1 s: {} -> {} nm; minimum after {} nm at {} s.\n",
        fmt_opt(allan.at_1s_before_nm, 3),
        fmt_opt(allan.at_1s_after_nm, 3),
        fmt_opt(allan.minimum_after.as_ref().map(|m| m.deviation_nm), 3),
        fmt_opt(allan.minimum_after.as_ref().map(|m| m.tau_s), 5),
    );
    let _ = writeln!(
        md,
        "The variance falls only by the drift's share, so the bead's motion, which carries the \
         calibration, stays. The tail after removal is not the bead's Allan deviation, though: a \
         stationary AR(1) bead of this variance has about 0.1 nm at 1 s, falling as \
         tau^-1/2, and y - d falls faster and lower. The smoothed drift is the drift's \
         minimum-mean-square estimate, a low-pass of y whose gain tends to 1 at frequencies \
         where the random walk's spectrum exceeds the bead's, so it takes the bead's motion \
         there too, and y - d is a high-pass of the record. The Allan deviation of y - d at long \
         tau therefore shows how completely the drift is gone, not how stable the bead is; \
         the bead's own long-tau stability is the fitted AR part's (`drift.ar_after`)."
    );
    Ok(md)
}

const EXPLANATION: &str = "\
- **The 23x reduction is a tuning result.** In the paper's form the filter has no model of a \
measurement error separate from the process, so its output follows its input more or less \
closely depending only on R relative to Q = 10 sigma_a^2. With R = sigma_a^2 (the paper's \
reading of R) the estimate tracks the input and the variance hardly falls; the table above \
shows which R gives the paper's ratio under each reading of \"compensated\". Neither is a \
drop in measurement error: the variance removed is the bead's own Brownian motion.\n\
- **The MA sign.** Eq. 1 writes -theta, eq. 2 and Table 1 are consistent only with +theta; \
driftlab uses the + form throughout (`conventions.ma_sign` in every report).\n\
- **The paper's B matrix.** With V(k) = [a(k), 0]^T the theta column of B never acts; in the \
Q = B (10 sigma_a^2 I) B^T reading used here theta only scales the process-noise variance. \
The Harvey form puts theta where the ARMA model has it.\n\
- **Table 1's AIC values** match N = 1e6 (a 10 s excerpt), not the full 1e7 record.\n\
- **Allan deviation at 1 s.** A stationary ARMA with variance 189 nm^2 at 100 kHz has an \
Allan deviation of only about 0.11 nm at 1 s; the paper's 0.7 nm means its record held slow \
drift the ARMA model does not describe, which is why the simulated record carries a \
random-walk and a 1/f-like drift. A filter whose output follows its input cannot remove \
that drift, and one that removes it would also remove the signal a tweezer measures.\n\
- **Estimates differ in the third decimal** from the paper's because the record is a \
simulation with the paper's statistics, not the paper's data.\n";
