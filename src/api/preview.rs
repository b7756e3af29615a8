//! `GET /v1/jobs/{id}/preview`: min/max-decimated raw and compensated traces for plotting.
//!
//! A plot is a few thousand pixels wide, a trace up to 10^7 samples long, so the dashboard
//! asks for an envelope: the sample range `[start, end)` is cut into at most `points` buckets
//! of `bucket_samples` consecutive samples each (the last one may be shorter) and for each
//! bucket the minimum and the maximum are returned. Drawn as a band from min to max this shows
//! every excursion of the signal (nothing is averaged away), which is the usual "min/max"
//! or "peak" decimation of oscilloscopes. When the range has no more samples than `points`,
//! every bucket is one sample and min = max = the sample: zooming in ends at the raw data.
//!
//! The sample objects (little-endian f64, nm; see [`crate::store::files`]) are read in 1 MiB
//! blocks from the first sample of the range (one ranged read of the object), never whole into
//! memory, on the blocking pool.
//! A zoomed request reads only its range. The whole-file checksum is not verified here (that
//! would mean reading the whole file for a zoomed view); the downloads verify it.
//!
//! For a job of the drift method (`compensation.method: drift`) the envelope of the drift it
//! removed, `raw - compensated` sample by sample, comes with them: on the raw trace's scale
//! (the mean the analysis subtracted included), so it is drawn over the raw trace.
//!
//! Costs: O(end - start) time, O(points) memory besides one 1 MiB buffer per series.

use std::io::{self, Read};

use axum::extract::{Path, State};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;
use uuid::Uuid;

use super::AppState;
use super::error::{ApiError, ApiQuery};
use super::traces::parse_id;
use crate::analysis::pipeline::CompensationMethod;
use crate::store::JobStatus;
use crate::store::files::{Key, ObjectReader, SAMPLE_BYTES, SampleFiles};

/// Default number of buckets.
pub const DEFAULT_POINTS: u64 = 2000;
/// Largest number of buckets a client may ask for.
pub const MAX_POINTS: u64 = 20_000;
/// Read block, in bytes (a whole number of samples).
const BLOCK_BYTES: usize = 1 << 20;

/// The routes of this module.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(job_preview))
}

/// Which part of the trace, how finely.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct PreviewQuery {
    /// Buckets at most, 1 to 20000 (default 2000): about the plot's width in pixels.
    #[param(minimum = 1, maximum = 20000)]
    pub points: Option<u64>,
    /// First sample of the range (0-based, default 0).
    pub start: Option<u64>,
    /// One past the last sample of the range (default: the trace's length).
    pub end: Option<u64>,
    /// Which analysed channel of a multi-channel job, by its position in the report's
    /// `channels` (default 0, the first: the report's top level).
    pub channel: Option<u32>,
}

/// The minimum and maximum of each bucket of one series, in nm.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct Envelope {
    /// Mean of the samples in the range, nm (lets a plot overlay series with other levels).
    pub mean_nm: f64,
    /// Minimum of each bucket, nm.
    pub min_nm: Vec<f64>,
    /// Maximum of each bucket, nm.
    pub max_nm: Vec<f64>,
}

/// A decimated view of a job's raw and compensated traces.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct Preview {
    pub job_id: Uuid,
    /// Samples of the whole trace.
    pub samples: u64,
    pub rate_hz: f64,
    /// The range shown: samples `[start, end)`.
    pub start: u64,
    pub end: u64,
    /// Samples per bucket; bucket `i` starts at sample `start + i * bucket_samples`.
    pub bucket_samples: u64,
    /// Number of buckets (the length of every `min_nm`/`max_nm`).
    pub buckets: u64,
    /// The uploaded trace; null when the trace has been deleted since.
    pub raw: Option<Envelope>,
    /// The compensated trace; null until the job is done.
    pub compensated: Option<Envelope>,
    /// The drift removed, `raw - compensated`, for a done job of the drift method; null
    /// otherwise.
    pub drift: Option<Envelope>,
}

/// How `[start, end)` is cut: (samples per bucket, buckets).
pub fn bucketing(len: u64, points: u64) -> (u64, u64) {
    if len == 0 {
        return (1, 0);
    }
    let points = points.max(1);
    let per = len.div_ceil(points);
    (per, len.div_ceil(per))
}

/// Min/max envelope of samples `[start, end)` of a little-endian f64 object, read in blocks.
/// Blocking.
pub fn envelope(
    files: &SampleFiles,
    key: &Key,
    start: u64,
    end: u64,
    per: u64,
) -> io::Result<Envelope> {
    let mut reader = RangeReader::open(files, key, start, end)?;
    let mut buckets = Buckets::new(end - start, per);
    while let Some(block) = reader.next_block()? {
        buckets.add_block(block.iter().copied());
    }
    Ok(buckets.finish())
}

/// Min/max envelope of `a - b` over samples `[start, end)` of two sample objects of the same
/// length, read in lockstep. Blocking.
pub fn difference_envelope(
    files: &SampleFiles,
    a: &Key,
    b: &Key,
    start: u64,
    end: u64,
    per: u64,
) -> io::Result<Envelope> {
    let (mut ra, mut rb) = (
        RangeReader::open(files, a, start, end)?,
        RangeReader::open(files, b, start, end)?,
    );
    let mut buckets = Buckets::new(end - start, per);
    while let (Some(x), Some(y)) = (ra.next_block()?, rb.next_block()?) {
        buckets.add_block(x.iter().zip(y).map(|(p, q)| p - q));
    }
    Ok(buckets.finish())
}

/// Samples `[start, end)` of a little-endian f64 object, one block at a time.
struct RangeReader {
    file: ObjectReader,
    left: u64,
    bytes: Vec<u8>,
    values: Vec<f64>,
}

impl RangeReader {
    fn open(files: &SampleFiles, key: &Key, start: u64, end: u64) -> io::Result<Self> {
        let (size, file) = files.open_range(key, Some(start * SAMPLE_BYTES..end * SAMPLE_BYTES))?;
        let have = size / SAMPLE_BYTES;
        if have < end {
            return Err(io::Error::new(
                io::ErrorKind::UnexpectedEof,
                format!("{key} holds {have} samples, fewer than {end}"),
            ));
        }
        Ok(Self {
            file,
            left: end - start,
            bytes: vec![0u8; BLOCK_BYTES],
            values: Vec::with_capacity(BLOCK_BYTES / SAMPLE_BYTES as usize),
        })
    }

    /// The next block of samples, or None at the range's end.
    fn next_block(&mut self) -> io::Result<Option<&[f64]>> {
        if self.left == 0 {
            return Ok(None);
        }
        let want = (self.left * SAMPLE_BYTES).min(BLOCK_BYTES as u64) as usize;
        self.file.read_exact(&mut self.bytes[..want])?;
        self.left -= (want as u64) / SAMPLE_BYTES;
        self.values.clear();
        self.values.extend(
            self.bytes[..want]
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])),
        );
        Ok(Some(&self.values))
    }
}

/// The buckets being filled: each one's minimum and maximum, and the range's sum.
struct Buckets {
    per: u64,
    len: u64,
    min_nm: Vec<f64>,
    max_nm: Vec<f64>,
    lo: f64,
    hi: f64,
    in_bucket: u64,
    sum: f64,
}

impl Buckets {
    fn new(len: u64, per: u64) -> Self {
        let buckets = len.div_ceil(per) as usize;
        Self {
            per,
            len,
            min_nm: Vec::with_capacity(buckets),
            max_nm: Vec::with_capacity(buckets),
            lo: f64::INFINITY,
            hi: f64::NEG_INFINITY,
            in_bucket: 0,
            sum: 0.0,
        }
    }

    fn add_block(&mut self, values: impl Iterator<Item = f64>) {
        let mut block_sum = 0.0;
        for x in values {
            block_sum += x;
            self.lo = self.lo.min(x);
            self.hi = self.hi.max(x);
            self.in_bucket += 1;
            if self.in_bucket == self.per {
                self.min_nm.push(self.lo);
                self.max_nm.push(self.hi);
                (self.lo, self.hi, self.in_bucket) = (f64::INFINITY, f64::NEG_INFINITY, 0);
            }
        }
        // Summing per block keeps the rounding error of the mean at O(block) terms.
        self.sum += block_sum;
    }

    fn finish(mut self) -> Envelope {
        if self.in_bucket > 0 {
            self.min_nm.push(self.lo);
            self.max_nm.push(self.hi);
        }
        Envelope {
            mean_nm: self.sum / self.len as f64,
            min_nm: self.min_nm,
            max_nm: self.max_nm,
        }
    }
}

/// A job's raw and compensated traces, min/max-decimated for a plot.
///
/// Cut `[start, end)` into at most `points` buckets and answer each bucket's minimum and
/// maximum (see the module doc); a range no longer than `points` comes back sample by sample.
#[utoipa::path(
    get,
    path = "/v1/jobs/{id}/preview",
    tag = "jobs",
    params(("id" = String, Path, description = "Job id"), PreviewQuery),
    responses((status = 200, description = "The decimated traces", body = Preview))
)]
pub async fn job_preview(
    State(state): State<AppState>,
    Path(id): Path<String>,
    ApiQuery(query): ApiQuery<PreviewQuery>,
) -> Result<axum::Json<Preview>, ApiError> {
    let uuid = parse_id(&id, "job")?;
    let job = state
        .store
        .get_job(uuid)
        .await?
        .ok_or_else(|| ApiError::not_found("job", &id))?;
    let points = query.points.unwrap_or(DEFAULT_POINTS);
    if !(1..=MAX_POINTS).contains(&points) {
        return Err(ApiError::bad_request(
            "invalid-query",
            format!("points must be between 1 and {MAX_POINTS}, got {points}"),
        ));
    }
    let n = job.samples;
    let start = query.start.unwrap_or(0);
    let end = query.end.unwrap_or(n);
    if end > n || start >= end {
        return Err(ApiError::bad_request(
            "invalid-range",
            format!(
                "the range must satisfy 0 <= start < end <= {n} (the trace's samples), got \
                 start={start}, end={end}"
            ),
        ));
    }
    let (per, buckets) = bucketing(end - start, points);
    // The trace row may be gone (deleted after the job); then there is no raw series.
    let options = serde_json::from_str::<crate::analysis::pipeline::Options>(&job.options_json);
    let j = query.channel.unwrap_or(0);
    // The trace row may be gone (deleted after the job); then there is no raw series, and
    // only the first analysed channel is known to exist.
    let (raw_path, analysed) = match state.store.get_trace(job.trace_id).await? {
        Some(trace) => {
            // The stored channel the job's `j`-th analysed channel was read from.
            let plan = options
                .as_ref()
                .ok()
                .and_then(|o| crate::jobs::channels::plan(&trace, o).ok());
            let stored = match &plan {
                Some(p) => p.analysed.get(j as usize).map(|&i| trace.channels[i].idx),
                None => (j == 0).then_some(0),
            };
            let Some(idx) = stored else {
                return Err(ApiError::bad_request(
                    "invalid-query",
                    format!("job {} analysed no channel at position {j}", job.id),
                ));
            };
            let key = SampleFiles::channel_key(&state.files.trace_key(job.trace_id), idx);
            (Some(key), plan.map_or(1, |p| p.analysed.len()))
        }
        None => (None, 1),
    };
    let done = job.status == JobStatus::Done && job.corrected_checksum_sha256.is_some();
    let comp_path = (done && (j as usize) < analysed)
        .then(|| SampleFiles::channel_key(&state.files.result_key(job.id), j));
    let read = |path: Option<Key>| {
        let files = state.files.clone();
        async move {
            match path {
                None => Ok(None),
                Some(p) => {
                    tokio::task::spawn_blocking(move || envelope(&files, &p, start, end, per))
                        .await
                        .map_err(|e| ApiError::internal("decimating the trace", e))?
                        .map(Some)
                        .map_err(|e| ApiError::internal("reading the sample file", e))
                }
            }
        }
    };
    let drift_method = options.is_ok_and(|o| o.compensation.method == CompensationMethod::Drift);
    let drift_paths = match (&raw_path, &comp_path) {
        (Some(r), Some(c)) if drift_method => Some((r.clone(), c.clone())),
        _ => None,
    };
    let files = state.files.clone();
    let drift = async move {
        match drift_paths {
            None => Ok(None),
            Some((r, c)) => tokio::task::spawn_blocking(move || {
                difference_envelope(&files, &r, &c, start, end, per)
            })
            .await
            .map_err(|e| ApiError::internal("decimating the drift", e))?
            .map(Some)
            .map_err(|e| ApiError::internal("reading the sample files", e)),
        }
    };
    let (raw, compensated, drift) = tokio::join!(read(raw_path), read(comp_path), drift);
    Ok(axum::Json(Preview {
        job_id: job.id,
        samples: n,
        rate_hz: job.rate_hz,
        start,
        end,
        bucket_samples: per,
        buckets,
        raw: raw?,
        compensated: compensated?,
        drift: drift?,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bucketing_covers_the_range_with_at_most_points_buckets() {
        assert_eq!(bucketing(10, 20), (1, 10));
        assert_eq!(bucketing(10, 3), (4, 3));
        assert_eq!(bucketing(10_000_000, 2000), (5000, 2000));
        assert_eq!(bucketing(10_000_001, 2000), (5001, 2000));
        assert_eq!(bucketing(0, 5), (1, 0));
        for len in 1..200u64 {
            for points in 1..40u64 {
                let (per, b) = bucketing(len, points);
                assert!(b <= points && b * per >= len && (b - 1) * per < len);
            }
        }
    }

    #[test]
    fn envelope_matches_a_direct_computation() {
        let dir = std::env::temp_dir().join(format!("driftlab-preview-{}", std::process::id()));
        let files = SampleFiles::open(&dir).expect("store");
        let path = files.trace_key(Uuid::now_v7());
        // Enough samples to span several read blocks (131072 samples each).
        let xs: Vec<f64> = (0..300_001)
            .map(|i| ((i as f64) * 0.37).sin() * 10.0 + (i % 7) as f64)
            .collect();
        // The store is called from a blocking thread of a runtime, as in the service.
        let rt = tokio::runtime::Runtime::new().expect("runtime");
        rt.block_on(rt.spawn_blocking(move || {
            files.write(&path, &xs).expect("write");
            check_envelopes(&files, &path, &xs);
        }))
        .expect("checks");
        let _ = std::fs::remove_dir_all(&dir);
    }

    fn check_envelopes(files: &SampleFiles, path: &Key, xs: &[f64]) {
        for (start, end, points) in [(0, 300_001, 1000), (12_345, 250_000, 777), (5, 25, 100)] {
            let (per, buckets) = bucketing(end - start, points);
            let e = envelope(files, path, start, end, per).expect("envelope");
            let slice = &xs[start as usize..end as usize];
            let chunks: Vec<&[f64]> = slice.chunks(per as usize).collect();
            assert_eq!(chunks.len() as u64, buckets);
            assert_eq!(e.min_nm.len(), chunks.len());
            for (i, c) in chunks.iter().enumerate() {
                assert_eq!(e.min_nm[i], c.iter().copied().fold(f64::INFINITY, f64::min));
                assert_eq!(
                    e.max_nm[i],
                    c.iter().copied().fold(f64::NEG_INFINITY, f64::max)
                );
            }
            let mean = slice.iter().sum::<f64>() / slice.len() as f64;
            assert!((e.mean_nm - mean).abs() <= 1e-12 * mean.abs().max(1.0));
        }
        // Asking past the end of the file is an error, not a short answer.
        assert!(envelope(files, path, 0, 300_002, 1).is_err());
    }
}
