//! Shared helpers of the service tests: servers on ephemeral loopback ports (in-process, or the
//! built binary), a problem+json assertion, independent encoders for test inputs.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use driftlab::api::{self, AppState, Auth, Limits, Shutdown};
use driftlab::jobs::{JobConfig, JobManager};
use driftlab::server::{self, Config, Running};
use driftlab::store::Store;
use driftlab::store::files::SampleFiles;
use driftlab::store::sqlite::SqliteStore;
use serde_json::Value;
use sha2::{Digest, Sha256};

static NEXT_DIR: AtomicU64 = AtomicU64::new(0);

/// A fresh, empty directory under the system temp dir.
pub fn temp_dir(tag: &str) -> PathBuf {
    let n = NEXT_DIR.fetch_add(1, Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!(
        "driftlab-{tag}-{}-{n}-{}",
        std::process::id(),
        uuid::Uuid::now_v7().simple()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// A server configuration on 127.0.0.1:0 with its own data directory.
pub fn test_config(tag: &str) -> Config {
    Config {
        host: "127.0.0.1".into(),
        port: 0,
        data_dir: temp_dir(tag),
        workers: 2,
        shutdown_grace: Duration::from_secs(5),
        ..Config::default()
    }
}

/// Set: the PostgreSQL tests must run, and every [`TestServer`] runs on PostgreSQL.
pub const URL_VAR: &str = "DRIFTLAB_TEST_POSTGRES_URL";
/// Where the PostgreSQL tests look when [`URL_VAR`] is not set.
pub const DEFAULT_URL: &str = "postgres://postgres@127.0.0.1:5432/test";

/// A schema of its own in the test database; dropped when this is dropped.
pub struct TestSchema {
    base_url: String,
    name: String,
    /// A pool on the schema, to read the rows the replicas wrote.
    pub pool: sqlx::PgPool,
}

impl TestSchema {
    /// A fresh schema, or `None` (after the "not run" line) when no server answers and the
    /// variable is not set.
    pub async fn create() -> Option<TestSchema> {
        let (base_url, required) = match std::env::var(URL_VAR) {
            Ok(u) if !u.trim().is_empty() => (u.trim().to_string(), true),
            _ => (DEFAULT_URL.to_string(), false),
        };
        let admin = match sqlx::postgres::PgPoolOptions::new()
            .max_connections(1)
            .acquire_timeout(Duration::from_secs(5))
            .connect(&base_url)
            .await
        {
            Ok(p) => p,
            Err(e) if required => {
                panic!("{URL_VAR}={base_url} is set but no PostgreSQL answers there: {e}")
            }
            Err(_) => {
                eprintln!("not run: no PostgreSQL at {base_url} (set {URL_VAR} to require it)");
                return None;
            }
        };
        let name = format!("driftlab_replicas_{}", uuid::Uuid::now_v7().simple());
        sqlx::query(sqlx::AssertSqlSafe(format!("CREATE SCHEMA {name}")))
            .execute(&admin)
            .await
            .expect("create schema");
        admin.close().await;
        let pool = sqlx::postgres::PgPoolOptions::new()
            .max_connections(2)
            .connect(&schema_url(&base_url, &name))
            .await
            .expect("pool on the test schema");
        Some(TestSchema {
            base_url,
            name,
            pool,
        })
    }

    /// The URL the replicas get: the test database with this schema as the search path.
    pub fn url(&self) -> String {
        schema_url(&self.base_url, &self.name)
    }
}

/// `base` with `schema` as the search path of every connection.
fn schema_url(base: &str, schema: &str) -> String {
    let sep = if base.contains('?') { '&' } else { '?' };
    format!("{base}{sep}options[search_path]={schema}")
}

impl Drop for TestSchema {
    fn drop(&mut self) {
        let (url, name) = (self.base_url.clone(), self.name.clone());
        // Drop runs outside any runtime's async context: a thread of its own with a small one.
        let dropped = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("runtime");
            rt.block_on(async move {
                let admin = sqlx::PgPool::connect(&url).await.ok()?;
                sqlx::query(sqlx::AssertSqlSafe(format!("DROP SCHEMA {name} CASCADE")))
                    .execute(&admin)
                    .await
                    .ok()
            })
        })
        .join();
        if !matches!(dropped, Ok(Some(_))) {
            eprintln!("could not drop test schema {}", self.name);
        }
    }
}

/// An HTTP client (no TLS, no proxies).
pub fn client() -> reqwest::Client {
    reqwest::Client::builder()
        .no_proxy()
        .timeout(Duration::from_secs(300))
        .build()
        .expect("client")
}

/// A server started in-process from the library.
pub struct TestServer {
    pub base: String,
    pub client: reqwest::Client,
    pub dir: PathBuf,
    running: Option<Running>,
    /// For servers assembled by [`TestServer::paused`]: the job system, to start by hand.
    pub jobs: Option<Arc<JobManager>>,
    shutdown: Option<Shutdown>,
    /// The PostgreSQL schema of a server started with [`URL_VAR`] set.
    schema: Option<TestSchema>,
}

impl TestServer {
    /// A server with the default test configuration.
    pub async fn start() -> TestServer {
        TestServer::with(|_| {}).await
    }

    /// A server with a modified test configuration; on PostgreSQL (a fresh schema) when
    /// [`URL_VAR`] is set.
    pub async fn with(edit: impl FnOnce(&mut Config)) -> TestServer {
        let mut config = test_config("srv");
        let schema = if std::env::var(URL_VAR).is_ok_and(|u| !u.trim().is_empty()) {
            TestSchema::create().await
        } else {
            None
        };
        if let Some(s) = &schema {
            config.database_url = Some(s.url());
            config.job_poll = Duration::from_millis(100);
        }
        edit(&mut config);
        let dir = config.data_dir.clone();
        let running = server::start(config).await.expect("server starts");
        TestServer {
            base: format!("http://{}", running.addr),
            client: client(),
            dir,
            running: Some(running),
            jobs: None,
            shutdown: None,
            schema,
        }
    }

    /// The same API, but its workers are not started: jobs stay queued until
    /// `server.jobs.as_ref().unwrap().start()`. Makes queue-full, cancel-while-queued and
    /// not-finished answers deterministic.
    pub async fn paused(queue_capacity: usize, max_body_bytes: u64) -> TestServer {
        let dir = temp_dir("paused");
        let files = Arc::new(SampleFiles::open(&dir).expect("files"));
        let store: Arc<dyn Store> = Arc::new(
            SqliteStore::open(&dir.join("driftlab.sqlite"))
                .await
                .expect("db"),
        );
        let jobs = JobManager::new(
            store.clone(),
            files.clone(),
            JobConfig {
                workers: 1,
                queue_capacity,
                job_timeout: Duration::from_secs(60),
                max_attempts: 3,
            },
        );
        let shutdown = Shutdown::new();
        let state = AppState::new(
            store,
            files,
            jobs.clone(),
            Limits {
                max_body_bytes,
                max_samples: 1_000_000,
                request_timeout: Duration::from_secs(30),
                max_concurrent_requests: 64,
            },
            Auth::none(),
            shutdown.clone(),
            driftlab::api::stream::StreamHub::new(Default::default(), None),
        );
        let app = api::router(state, &api::Access::new("127.0.0.1", false, true, &[]));
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind");
        let addr = listener.local_addr().expect("addr");
        let until = shutdown.clone();
        tokio::spawn(async move {
            let _ = axum::serve(listener, app)
                .with_graceful_shutdown(async move { until.wait().await })
                .await;
        });
        TestServer {
            base: format!("http://{addr}"),
            client: client(),
            dir,
            running: None,
            jobs: Some(jobs),
            shutdown: Some(shutdown),
            schema: None,
        }
    }

    /// An absolute URL for a path.
    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    /// `GET path`; panics if the request cannot be sent.
    pub async fn get(&self, path: &str) -> reqwest::Response {
        let url = self.url(path);
        self.client.get(&url).send().await.expect(&url)
    }

    /// `DELETE path`; panics if the request cannot be sent.
    pub async fn delete(&self, path: &str) -> reqwest::Response {
        let url = self.url(path);
        self.client.delete(&url).send().await.expect(&url)
    }

    /// The address (host:port).
    pub fn addr(&self) -> String {
        self.base.trim_start_matches("http://").to_string()
    }

    /// Stops the server and waits for it.
    pub async fn stop(mut self) {
        if let Some(r) = self.running.take() {
            r.shutdown();
            r.wait().await.expect("clean stop");
        }
        if let Some(s) = self.shutdown.take() {
            s.trigger();
        }
        if let Some(j) = self.jobs.take() {
            j.shutdown(Duration::from_secs(5)).await;
        }
    }

    /// Uploads a raw f64 trace and returns its JSON.
    pub async fn upload_f64(&self, samples: &[f64], rate_hz: f64, name: &str) -> Value {
        let resp = self
            .client
            .post(self.url(&format!("/v1/traces?rate_hz={rate_hz}&name={name}")))
            .header("content-type", "application/octet-stream")
            .body(f64_bytes(samples))
            .send()
            .await
            .expect("upload");
        assert_eq!(
            resp.status(),
            201,
            "upload refused: {:?}",
            resp.text().await
        );
        resp.json().await.expect("json")
    }

    /// Creates a job and returns its JSON.
    pub async fn submit(&self, trace_id: &str) -> Value {
        let resp = self
            .client
            .post(self.url("/v1/jobs"))
            .json(&serde_json::json!({ "trace_id": trace_id }))
            .send()
            .await
            .expect("submit");
        assert_eq!(resp.status(), 202, "job refused: {:?}", resp.text().await);
        resp.json().await.expect("json")
    }

    /// Polls a job until it is no longer queued or running.
    pub async fn wait_job(&self, id: &str) -> Value {
        wait_job(&self.client, &self.base, id, Duration::from_secs(300)).await
    }
}

impl Drop for TestServer {
    fn drop(&mut self) {
        if let Some(r) = &self.running {
            r.shutdown();
        }
        if let Some(s) = &self.shutdown {
            s.trigger();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Polls `GET /v1/jobs/{id}` until the job has finished; panics after `limit`.
pub async fn wait_job(client: &reqwest::Client, base: &str, id: &str, limit: Duration) -> Value {
    let start = Instant::now();
    loop {
        let resp = client
            .get(format!("{base}/v1/jobs/{id}"))
            .send()
            .await
            .expect("poll");
        assert_eq!(resp.status(), 200);
        let job: Value = resp.json().await.expect("json");
        let status = job["status"].as_str().unwrap_or("").to_string();
        if status != "queued" && status != "running" {
            return job;
        }
        assert!(start.elapsed() < limit, "job {id} stuck in {status}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Checks an error response: status, `application/problem+json`, the RFC 9457 members, and a
/// detail containing every `needles` entry. Returns the problem.
pub async fn assert_problem(resp: reqwest::Response, status: u16, needles: &[&str]) -> Value {
    let got = resp.status().as_u16();
    let ct = resp
        .headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string();
    let request_id = resp
        .headers()
        .get("x-request-id")
        .and_then(|v| v.to_str().ok())
        .map(str::to_string);
    let body = resp.text().await.expect("body");
    assert_eq!(got, status, "status; body: {body}");
    assert_eq!(ct, "application/problem+json", "content type; body: {body}");
    let p: Value = serde_json::from_str(&body).expect("problem is JSON");
    assert_eq!(p["status"], status, "{p}");
    // Every problem names its request, as the response header does.
    let request_id = request_id.expect("x-request-id header");
    assert_eq!(p["request_id"], request_id.as_str(), "{p}");
    assert!(
        p["type"]
            .as_str()
            .is_some_and(|t| t.starts_with("urn:driftlab:problem:")),
        "{p}"
    );
    assert!(p["title"].as_str().is_some_and(|t| !t.is_empty()), "{p}");
    let detail = p["detail"].as_str().expect("detail");
    for needle in needles {
        assert!(
            detail.contains(needle),
            "detail {detail:?} should mention {needle:?}"
        );
    }
    p
}

/// Little-endian f64 bytes.
pub fn f64_bytes(samples: &[f64]) -> Vec<u8> {
    samples.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Little-endian f32 bytes.
pub fn f32_bytes(samples: &[f32]) -> Vec<u8> {
    samples.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Parses little-endian f64 bytes.
pub fn parse_f64(bytes: &[u8]) -> Vec<f64> {
    assert_eq!(bytes.len() % 8, 0);
    bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect()
}

/// SHA-256 hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// A `.npy` (format 1.0) file of a 1-D array, written by hand after the NumPy format spec
/// (magic, version, little-endian u16 header length, a Python-dict header padded with spaces
/// to a multiple of 64 bytes and ended by a newline, then the raw data).
pub fn npy(descr: &str, shape: &str, data: &[u8]) -> Vec<u8> {
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

/// A deterministic AR(1) series (phi 0.8, unit-variance innovations from a xorshift
/// generator and the Box-Muller transform), in nm. Only needs to be non-degenerate.
pub fn ar1(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed | 1;
    let mut uniform = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        ((s >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    let mut x = 0.0;
    (0..n)
        .map(|_| {
            let (u1, u2) = (uniform(), uniform());
            let e = (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos();
            x = 0.8 * x + 10.0 * e;
            x
        })
        .collect()
}

/// The built `driftlab` binary.
pub fn binary() -> &'static str {
    env!("CARGO_BIN_EXE_driftlab")
}

/// A `driftlab serve` child process; killed when dropped.
pub struct Spawned {
    pub child: Child,
    pub base: String,
    pub stderr_log: PathBuf,
}

impl Spawned {
    /// Starts `driftlab serve --port 0 --data-dir DIR ARGS...` (no `DRIFTLAB_*` variables
    /// inherited) and waits for its "listening" line.
    pub fn start(dir: &Path, args: &[&str]) -> Spawned {
        Spawned::start_env(dir, args, &[])
    }

    /// [`Spawned::start`] with environment variables.
    pub fn start_env(dir: &Path, args: &[&str], env: &[(&str, &str)]) -> Spawned {
        let stderr_log = dir.with_extension(format!("stderr-{}.log", uuid::Uuid::now_v7()));
        let err = std::fs::File::create(&stderr_log).expect("log");
        let mut cmd = Command::new(binary());
        cmd.args(["serve", "--port", "0", "--data-dir"])
            .arg(dir)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(err);
        for (k, _) in std::env::vars() {
            if k.starts_with("DRIFTLAB_") {
                cmd.env_remove(k);
            }
        }
        cmd.envs(env.iter().copied());
        let mut child = cmd.spawn().expect("spawn driftlab");
        let stdout = child.stdout.take().expect("stdout");
        let mut line = String::new();
        let mut reader = BufReader::new(stdout);
        let n = reader.read_line(&mut line).expect("read stdout");
        let log = std::fs::read_to_string(&stderr_log).unwrap_or_default();
        assert!(n > 0, "driftlab exited before listening; stderr:\n{log}");
        let base = line
            .trim()
            .rsplit_once("listening on ")
            .map(|(_, url)| url.to_string())
            .unwrap_or_else(|| panic!("unexpected first line {line:?}; stderr:\n{log}"));
        // Keep draining stdout so the child never blocks on a full pipe.
        std::thread::spawn(move || {
            let mut sink = String::new();
            while reader.read_line(&mut sink).map(|n| n > 0).unwrap_or(false) {
                sink.clear();
            }
        });
        Spawned {
            child,
            base,
            stderr_log,
        }
    }

    /// Sends a signal (by pid) to the child.
    pub fn signal(&self, sig: &str) {
        let status = Command::new("kill")
            .args([&format!("-{sig}"), &self.child.id().to_string()])
            .status()
            .expect("kill");
        assert!(status.success());
    }

    /// Waits for the child to exit; panics after `limit`.
    pub fn wait(&mut self, limit: Duration) -> std::process::ExitStatus {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().expect("wait") {
                return status;
            }
            assert!(
                start.elapsed() < limit,
                "driftlab did not exit in {limit:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The child's stderr so far.
    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr_log).unwrap_or_default()
    }
}

impl Drop for Spawned {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_file(&self.stderr_log);
    }
}

/// A committed format fixture (`tests/data/formats/`, written by
/// `scripts/reference/formats.py`).
pub fn fixture(name: &str) -> Vec<u8> {
    std::fs::read(format!("tests/data/formats/{name}")).expect("fixture")
}

/// The `<f8` data of a NumPy 1.0 `.npy` fixture (header parsed from its own length field).
pub fn npy_f64(name: &str) -> Vec<f64> {
    let raw = fixture(name);
    assert_eq!(&raw[..8], b"\x93NUMPY\x01\x00");
    let len = u16::from_le_bytes([raw[8], raw[9]]) as usize;
    assert!(
        std::str::from_utf8(&raw[10..10 + len])
            .unwrap()
            .contains("'<f8'")
    );
    parse_f64(&raw[10 + len..])
}

/// `POST /v1/traces{query}` with `body` as `content_type`.
pub async fn post_trace(
    srv: &TestServer,
    query: &str,
    content_type: &str,
    body: Vec<u8>,
) -> reqwest::Response {
    srv.client
        .post(srv.url(&format!("/v1/traces{query}")))
        .header("content-type", content_type)
        .body(body)
        .send()
        .await
        .expect("upload")
}
