//! Where `{"model": {"from_job": "<id>"}}` finds its model: [`JobModels`], and
//! [`StoreJobModels`] over the service's store, which reads a finished job's report as the
//! typed identification section of [`crate::analysis::pipeline::Report`] and takes its selected
//! candidate; with `"method": "drift"`, the report's `drift` section and its fitted
//! structural model ([`drift_fit_from_report`]).
//!
//! Contract: only a `done` job has a model; only a drift-method job has a drift model; every
//! refusal is a sentence shown to the client.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;

use serde::Deserialize;
use uuid::Uuid;

use crate::analysis::ArmaModel;
use crate::analysis::drift::Fit;
use crate::analysis::selection::Identification;
use crate::store::{JobStatus, Store};

/// The future of a [`JobModels`] lookup.
pub type JobModelFuture<'a> = Pin<Box<dyn Future<Output = Result<ArmaModel, String>> + Send + 'a>>;

/// The future of a [`JobModels::drift_model`] lookup.
pub type JobDriftFuture<'a> = Pin<Box<dyn Future<Output = Result<Fit, String>> + Send + 'a>>;

/// Where `{"model": {"from_job": id}}` finds a finished job's selected model.
pub trait JobModels: Send + Sync {
    /// The model selected by the finished job `job_id`, or, as `Err`, why there is none (the
    /// text is shown to the client).
    fn selected_model<'a>(&'a self, job_id: &'a str) -> JobModelFuture<'a>;

    /// The structural drift model fitted by the finished drift-method job `job_id`, or, as
    /// `Err`, why there is none. Default: none (a store of ARMA models only).
    fn drift_model<'a>(&'a self, job_id: &'a str) -> JobDriftFuture<'a> {
        Box::pin(async move {
            Err(format!(
                "job {job_id}: this server's job store holds no drift models"
            ))
        })
    }
}

/// [`JobModels`] over the service's store: a finished (`done`) job's report, its selected
/// model.
pub struct StoreJobModels {
    store: Arc<dyn Store>,
}

impl StoreJobModels {
    /// Looks models up in `store`.
    pub fn new(store: Arc<dyn Store>) -> StoreJobModels {
        StoreJobModels { store }
    }
}

impl JobModels for StoreJobModels {
    fn selected_model<'a>(&'a self, job_id: &'a str) -> JobModelFuture<'a> {
        Box::pin(async move {
            let report = self.done_report(job_id).await?;
            model_from_report(&report)
        })
    }

    fn drift_model<'a>(&'a self, job_id: &'a str) -> JobDriftFuture<'a> {
        Box::pin(async move {
            let report = self.done_report(job_id).await?;
            drift_fit_from_report(&report)
        })
    }
}

impl StoreJobModels {
    /// The report of the finished job `job_id`.
    async fn done_report(&self, job_id: &str) -> Result<String, String> {
        let id =
            Uuid::parse_str(job_id.trim()).map_err(|_| "is not a job id (a UUID)".to_string())?;
        let job = self
            .store
            .get_job(id)
            .await
            .map_err(|e| format!("the store failed: {e}"))?
            .ok_or_else(|| "no such job".to_string())?;
        if job.status != JobStatus::Done {
            return Err(format!("the job is {}, not done", job.status.as_str()));
        }
        self.store
            .get_job_result(id)
            .await
            .map_err(|e| format!("the store failed: {e}"))?
            .ok_or_else(|| "the job has no report".to_string())
    }
}

/// The part of a report a drift stream needs.
#[derive(Deserialize)]
struct ReportDrift {
    #[serde(default)]
    drift: Option<DriftSection>,
}

#[derive(Deserialize)]
struct DriftSection {
    fit: Fit,
}

/// The fitted structural drift model of a pipeline report (its JSON text): the `drift`
/// section's fit. A report without one (a Kalman-method job) is refused with a sentence that
/// says what to use instead.
pub fn drift_fit_from_report(report: &str) -> Result<Fit, String> {
    let report: ReportDrift = serde_json::from_str(report)
        .map_err(|e| format!("the job's report cannot be read: {e}"))?;
    report.drift.map(|d| d.fit).ok_or_else(|| {
        "the job ran compensation method \"kalman\", so its report has no drift model; \
         use \"method\": \"kalman\" with this job, or a job run with \
         compensation.method \"drift\""
            .to_string()
    })
}

/// The part of a report a stream needs (the other sections are not read).
#[derive(Deserialize)]
struct ReportIdentification {
    identification: Identification,
}

/// The selected model of a pipeline report (its JSON text): the candidate that
/// `identification.selected` names.
pub fn model_from_report(report: &str) -> Result<ArmaModel, String> {
    let report: ReportIdentification = serde_json::from_str(report)
        .map_err(|e| format!("the job's report cannot be read: {e}"))?;
    let id = report.identification;
    id.selected_model()
        .ok_or_else(|| format!("the job's report has no parameters for {}", id.selected))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::pipeline::{self, Control, Options};
    use crate::trace::{Source, Trace, Unit};

    /// An AR(1) series on an offset (SplitMix64 uniforms, summed to near-normal noise).
    fn ar1(n: usize) -> Vec<f64> {
        let mut state = 3u64;
        let mut uniform = move || {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut x = 0.0;
        (0..n)
            .map(|_| {
                let e: f64 = (0..12).map(|_| uniform()).sum::<f64>() - 6.0;
                x = 0.7 * x + e;
                40.0 + x
            })
            .collect()
    }

    #[test]
    fn the_selected_candidate_of_a_report_is_the_model() {
        let trace = Trace {
            samples: ar1(4000),
            rate_hz: 1000.0,
            unit: Unit::Nm,
            scale_nm_per_v: None,
            source: Source::default(),
        };
        let report = pipeline::run(&trace, &Options::default(), &Control::none())
            .expect("pipeline")
            .report;
        let text = serde_json::to_string(&report).expect("json");
        let model = model_from_report(&text).expect("model");
        let selected = report
            .identification
            .candidates
            .iter()
            .find(|c| c.name == report.identification.selected)
            .expect("selected candidate");
        assert_eq!(model.phi, selected.phi);
        assert_eq!(model.theta, selected.theta);
        assert_eq!(model.sigma2, selected.sigma2_nm2);

        let missing = text.replacen(
            &format!("\"selected\":\"{}\"", report.identification.selected),
            "\"selected\":\"ARMA(40,40)\"",
            1,
        );
        assert!(
            model_from_report(&missing)
                .unwrap_err()
                .contains("ARMA(40,40)")
        );
        let none = model_from_report("{\"trace\": {}}").unwrap_err();
        assert!(none.contains("identification"), "{none}");
    }
}
