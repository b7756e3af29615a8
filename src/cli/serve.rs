//! `driftlab serve`: configuration of the HTTP service from flags and `DRIFTLAB_*` variables,
//! then [`crate::server::run`] on a multi-threaded tokio runtime until SIGINT/SIGTERM.
//!
//! Two side doors that need no server of their own: `--probe` asks a running server's
//! `/healthz` (for container health checks, with no curl in the image) and `--openapi` prints
//! the OpenAPI document (`driftlab serve --openapi > openapi/openapi.json`).

use std::io::{IsTerminal, Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, Parser};

use crate::server::{self, Config};

/// Options of `driftlab serve`. Every flag has a `DRIFTLAB_*` variable.
#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Address to listen on. Anything but loopback refuses to start unless --api-token or
    /// --allow-unauthenticated is given.
    #[arg(long, env = "DRIFTLAB_HOST", default_value = "127.0.0.1")]
    pub host: String,

    /// TCP port (0: any free port, printed at start).
    #[arg(long, env = "DRIFTLAB_PORT", default_value_t = 8080)]
    pub port: u16,

    /// Directory of the database (driftlab.sqlite) and the sample files. With
    /// --database-url only the sample files, and several replicas may share it.
    #[arg(long, env = "DRIFTLAB_DATA_DIR", default_value = "driftlab-data")]
    pub data_dir: PathBuf,

    /// PostgreSQL database shared by several replicas (postgres://user:password@host/db);
    /// without it the embedded SQLite database in the data directory is used.
    #[arg(long, env = "DRIFTLAB_DATABASE_URL", hide_env_values = true)]
    pub database_url: Option<String>,

    /// Keep the sample objects in S3 or an S3-compatible store (s3://bucket/prefix) instead
    /// of the data directory; endpoint, credentials and region come from AWS_ENDPOINT_URL,
    /// AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY, AWS_REGION (AWS_ALLOW_HTTP=true for http).
    #[arg(long, env = "DRIFTLAB_OBJECT_STORE_URL")]
    pub object_store_url: Option<String>,

    /// With --database-url: seconds a job's claim holds without a heartbeat (renewed every
    /// third of it); a dead replica's job is taken over after it.
    #[arg(long, env = "DRIFTLAB_JOB_LEASE_S", default_value_t = 30.0)]
    pub job_lease_s: f64,

    /// With --database-url: seconds between an idle worker's looks for jobs when no
    /// notification woke it.
    #[arg(long, env = "DRIFTLAB_JOB_POLL_S", default_value_t = 1.0)]
    pub job_poll_s: f64,

    /// Bearer token required on every route except /healthz, /readyz and the docs
    /// (at least 8 characters).
    #[arg(long, env = "DRIFTLAB_API_TOKEN", hide_env_values = true)]
    pub api_token: Option<String>,

    /// Allow a non-loopback address without a token (anyone who can reach it may use it).
    #[arg(long, env = "DRIFTLAB_ALLOW_UNAUTHENTICATED")]
    pub allow_unauthenticated: bool,

    /// Jobs running at once [default: the number of cores].
    #[arg(long, env = "DRIFTLAB_WORKERS")]
    pub workers: Option<usize>,

    /// Jobs that may wait; beyond it job submissions get 503 with Retry-After.
    #[arg(long, env = "DRIFTLAB_QUEUE_CAPACITY", default_value_t = 1024)]
    pub queue_capacity: usize,

    /// Wall-clock limit of one job, in seconds.
    #[arg(long, env = "DRIFTLAB_JOB_TIMEOUT_S", default_value_t = 600.0)]
    pub job_timeout_s: f64,

    /// Largest request body, in bytes (uploads included).
    #[arg(long, env = "DRIFTLAB_MAX_BODY_BYTES", default_value_t = 1 << 30)]
    pub max_body_bytes: u64,

    /// Largest trace, in samples.
    #[arg(long, env = "DRIFTLAB_MAX_SAMPLES", default_value_t = 100_000_000)]
    pub max_samples: u64,

    /// Handling time limit of ordinary requests, in seconds; for uploads, the longest pause
    /// between two chunks of the body (an upload that keeps sending is never cut).
    #[arg(long, env = "DRIFTLAB_REQUEST_TIMEOUT_S", default_value_t = 30.0)]
    pub request_timeout_s: f64,

    /// Requests in flight at most; beyond it 503 (probes and /metrics are exempt).
    #[arg(long, env = "DRIFTLAB_MAX_CONCURRENT_REQUESTS", default_value_t = 512)]
    pub max_concurrent_requests: usize,

    /// Time a client has to send a request's header, in seconds; an idle kept-alive
    /// connection is closed after it too.
    #[arg(long, env = "DRIFTLAB_HEADER_TIMEOUT_S", default_value_t = 10.0)]
    pub header_timeout_s: f64,

    /// Connections open at once, at most; past it new connections are closed at once
    /// [default: the file descriptor limit less 256, at most 4096].
    #[arg(long, env = "DRIFTLAB_MAX_CONNECTIONS")]
    pub max_connections: Option<usize>,

    /// Memory all live streams together may hold, in MiB; a stream start that does not fit
    /// is refused with `server_full` (close 1013)
    #[arg(long, env = "DRIFTLAB_STREAM_MEMORY_MB", default_value_t = 1024,
          value_parser = clap::value_parser!(u64).range(1..=1 << 24))]
    pub stream_memory_mb: u64,

    /// Origins allowed by CORS, comma-separated, or * for any. CORS is off when unset.
    /// Without a token, state-changing requests and WebSocket upgrades from pages of other
    /// origins are refused (403) unless their origin is listed here.
    #[arg(long, env = "DRIFTLAB_CORS_ORIGIN", value_delimiter = ',')]
    pub cors_origin: Vec<String>,

    /// At shutdown, seconds running jobs get to finish before they are queued again.
    #[arg(long, env = "DRIFTLAB_SHUTDOWN_GRACE_S", default_value_t = 30.0)]
    pub shutdown_grace_s: f64,

    /// Log level: error, warn, info, debug or trace.
    #[arg(long, env = "DRIFTLAB_LOG_LEVEL", default_value = "info")]
    pub log_level: String,

    /// Do not serve: ask the server configured by these options for /healthz and exit 0 if
    /// it answers 200 (a container health check that needs no curl).
    #[arg(long)]
    pub probe: bool,

    /// Do not serve: print the OpenAPI document and exit.
    #[arg(long)]
    pub openapi: bool,
}

#[derive(Parser)]
#[command(name = "driftlab")]
struct Defaults {
    #[command(flatten)]
    args: ServeArgs,
}

impl Default for ServeArgs {
    /// The flags' defaults with any `DRIFTLAB_*` variables applied (what `driftlab` with no
    /// arguments runs with).
    fn default() -> Self {
        match Defaults::try_parse_from(["driftlab"]) {
            Ok(d) => d.args,
            Err(e) => {
                eprintln!("driftlab: ignoring the DRIFTLAB_* environment: {e}");
                ServeArgs {
                    host: "127.0.0.1".into(),
                    port: 8080,
                    data_dir: PathBuf::from("driftlab-data"),
                    database_url: None,
                    object_store_url: None,
                    job_lease_s: 30.0,
                    job_poll_s: 1.0,
                    api_token: None,
                    allow_unauthenticated: false,
                    workers: None,
                    queue_capacity: 1024,
                    job_timeout_s: 600.0,
                    max_body_bytes: 1 << 30,
                    max_samples: 100_000_000,
                    request_timeout_s: 30.0,
                    max_concurrent_requests: 512,
                    header_timeout_s: 10.0,
                    max_connections: None,
                    stream_memory_mb: 1024,
                    cors_origin: Vec::new(),
                    shutdown_grace_s: 30.0,
                    log_level: "info".into(),
                    probe: false,
                    openapi: false,
                }
            }
        }
    }
}

fn seconds(name: &str, v: f64) -> Result<Duration, String> {
    Duration::try_from_secs_f64(v)
        .ok()
        .filter(|d| !d.is_zero())
        .ok_or_else(|| format!("{name} must be a positive number of seconds, got {v}"))
}

impl ServeArgs {
    /// The server configuration these options describe.
    pub fn config(&self) -> Result<Config, String> {
        Ok(Config {
            host: self.host.trim().to_string(),
            port: self.port,
            data_dir: self.data_dir.clone(),
            api_token: self.api_token.clone().filter(|t| !t.is_empty()),
            allow_unauthenticated: self.allow_unauthenticated,
            workers: self.workers.unwrap_or_else(server::default_workers),
            queue_capacity: self.queue_capacity,
            job_timeout: seconds("--job-timeout-s", self.job_timeout_s)?,
            max_body_bytes: self.max_body_bytes,
            max_samples: self.max_samples,
            request_timeout: seconds("--request-timeout-s", self.request_timeout_s)?,
            max_concurrent_requests: self.max_concurrent_requests,
            cors_origins: self
                .cors_origin
                .iter()
                .map(|o| o.trim().to_string())
                .filter(|o| !o.is_empty())
                .collect(),
            shutdown_grace: Duration::try_from_secs_f64(self.shutdown_grace_s).map_err(|_| {
                format!(
                    "--shutdown-grace-s must be a non-negative number of seconds, got {}",
                    self.shutdown_grace_s
                )
            })?,
            max_job_attempts: 3,
            stream: crate::api::stream::StreamConfig {
                memory_budget_bytes: usize::try_from(self.stream_memory_mb << 20)
                    .unwrap_or(usize::MAX),
                ..Default::default()
            },
            header_timeout: seconds("--header-timeout-s", self.header_timeout_s)?,
            max_connections: self
                .max_connections
                .unwrap_or_else(server::default_max_connections),
            database_url: self
                .database_url
                .clone()
                .map(|u| u.trim().to_string())
                .filter(|u| !u.is_empty()),
            job_lease: seconds("--job-lease-s", self.job_lease_s)?,
            job_poll: seconds("--job-poll-s", self.job_poll_s)?,
            object_store_url: self
                .object_store_url
                .clone()
                .map(|u| u.trim().to_string())
                .filter(|u| !u.is_empty()),
        })
    }
}

/// The configuration as printed at start, the token redacted.
pub fn describe(c: &Config) -> String {
    let token = if c.api_token.is_some() {
        "<redacted>"
    } else {
        "(none)"
    };
    let database = match &c.database_url {
        Some(url) => format!(
            "{} job_lease_s={} job_poll_s={}",
            server::redact_url(url),
            c.job_lease.as_secs_f64(),
            c.job_poll.as_secs_f64()
        ),
        None => "sqlite".to_string(),
    };
    let objects = c.object_store_url.as_deref().unwrap_or("data_dir");
    let cors = if c.cors_origins.is_empty() {
        "(off)".to_string()
    } else {
        c.cors_origins.join(",")
    };
    format!(
        "driftlab {} serve: host={} port={} data_dir={} api_token={token} \
         allow_unauthenticated={} workers={} queue_capacity={} job_timeout_s={} \
         max_body_bytes={} max_samples={} request_timeout_s={} max_concurrent_requests={} \
         header_timeout_s={} max_connections={} cors_origin={cors} shutdown_grace_s={} \
         database={database} objects={objects}",
        env!("CARGO_PKG_VERSION"),
        c.host,
        c.port,
        c.data_dir.display(),
        c.allow_unauthenticated,
        c.workers,
        c.queue_capacity,
        c.job_timeout.as_secs_f64(),
        c.max_body_bytes,
        c.max_samples,
        c.request_timeout.as_secs_f64(),
        c.max_concurrent_requests,
        c.header_timeout.as_secs_f64(),
        c.max_connections,
        c.shutdown_grace.as_secs_f64(),
    )
}

/// Asks `/healthz` of the server at `host:port` over plain HTTP/1.1; `true` on 200.
pub fn probe(host: &str, port: u16, timeout: Duration) -> Result<bool, String> {
    let target = match host {
        "0.0.0.0" | "" => "127.0.0.1",
        "::" | "[::]" => "::1",
        h => h,
    };
    let addr = (target, port)
        .to_socket_addrs()
        .map_err(|e| format!("cannot resolve {target}: {e}"))?
        .next()
        .ok_or_else(|| format!("{target} resolves to no address"))?;
    let mut stream = TcpStream::connect_timeout(&addr, timeout)
        .map_err(|e| format!("cannot connect to {addr}: {e}"))?;
    stream
        .set_read_timeout(Some(timeout))
        .and_then(|()| stream.set_write_timeout(Some(timeout)))
        .map_err(|e| e.to_string())?;
    write!(
        stream,
        "GET /healthz HTTP/1.1\r\nHost: {target}:{port}\r\nConnection: close\r\n\r\n"
    )
    .map_err(|e| format!("cannot send the probe: {e}"))?;
    let mut head = [0u8; 32];
    let n = stream
        .read(&mut head)
        .map_err(|e| format!("no answer: {e}"))?;
    let line = String::from_utf8_lossy(&head[..n]);
    Ok(line.starts_with("HTTP/1.1 200") || line.starts_with("HTTP/1.0 200"))
}

fn init_logging(level: &str) -> Result<(), String> {
    let level: tracing::Level = level.parse().map_err(|_| {
        format!("--log-level must be error, warn, info, debug or trace, got {level}")
    })?;
    let _ = tracing_subscriber::fmt()
        .with_max_level(level)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(false)
        .try_init();
    Ok(())
}

/// Starts the service and returns the exit code when it stops.
pub fn run(args: ServeArgs) -> i32 {
    if args.openapi {
        print!("{}", crate::api::openapi_json());
        return 0;
    }
    if args.probe {
        return match probe(&args.host, args.port, Duration::from_secs(3)) {
            Ok(true) => 0,
            Ok(false) => super::fail("the server answered /healthz with an error"),
            Err(e) => super::fail(e),
        };
    }
    if let Err(e) = init_logging(&args.log_level) {
        return super::fail(e);
    }
    let config = match args.config().and_then(|c| {
        server::check(&c).map_err(|e| e.to_string())?;
        Ok(c)
    }) {
        Ok(c) => c,
        Err(e) => {
            super::fail(e);
            return 2;
        }
    };
    eprintln!("{}", describe(&config));
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("driftlab-rt")
        .build()
    {
        Ok(rt) => rt,
        Err(e) => return super::fail(format!("cannot start the async runtime: {e}")),
    };
    match runtime.block_on(server::run(config)) {
        Ok(()) => 0,
        Err(e) => super::fail(e),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_match_the_documented_ones() {
        let args = Defaults::try_parse_from(["driftlab"]).expect("parse").args;
        let c = args.config().expect("config");
        assert_eq!((c.host.as_str(), c.port), ("127.0.0.1", 8080));
        assert_eq!(c.data_dir, PathBuf::from("driftlab-data"));
        assert_eq!(c.max_body_bytes, 1 << 30);
        assert!(c.cors_origins.is_empty());
    }

    #[test]
    fn the_token_is_never_printed() {
        let args = Defaults::try_parse_from(["driftlab", "--api-token", "hunter2-secret-value"])
            .expect("parse")
            .args;
        let text = describe(&args.config().expect("config"));
        assert!(!text.contains("hunter2"), "{text}");
        assert!(text.contains("api_token=<redacted>"), "{text}");
    }

    #[test]
    fn bad_durations_are_refused_with_the_flag_name() {
        let args = Defaults::try_parse_from(["driftlab", "--job-timeout-s=-1"])
            .expect("parse")
            .args;
        let err = args.config().expect_err("refused");
        assert!(err.contains("--job-timeout-s"), "{err}");
    }
}
