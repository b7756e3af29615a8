//! Assembling and running the service: data directory, store, job system, router, listener,
//! and the graceful shutdown, done once, here.
//!
//! Start: refuse a non-loopback address without a token (or the explicit opt-out); lock the
//! data directory (one server per directory); open the sample files (emptying `tmp/`) and the
//! database (migrations); remove orphan sample files; queue again the jobs a previous process
//! left queued or running; start the workers; bind.
//!
//! With a PostgreSQL [`Config::database_url`] the process is one of several replicas: the data
//! directory's lock is taken shared (replicas together, never beside a single-process server,
//! which takes it exclusively), `tmp/` and the orphan sweep spare young files (other replicas'
//! work in progress), there is no start-up recovery, and the database is the job queue
//! ([`JobManager::new_shared`]: leases, heartbeats, LISTEN/NOTIFY).
//!
//! Connections (hyper's HTTP/1.1 server, driven here): a client has [`Config::header_timeout`]
//! to send a request's header, on a new connection and between the requests of a kept-alive
//! one, so half-sent headers and idle connections are closed; at most
//! [`Config::max_connections`] are open at once (by default well below the process's file
//! descriptor limit), and a connection past it is closed at once, so exhaustion refuses new
//! clients instead of starving the ones being served. A WebSocket leaves this count when it is
//! upgraded; the streams have their own limit.
//!
//! Stop ([`Running::shutdown`], or SIGTERM/SIGINT through [`run`]): the listener stops
//! accepting and open requests finish (long waits such as `/v1/analyze` and WebSockets see the
//! [`Shutdown`] and end; sockets close with 1001 "going away"); at the same time workers take
//! no new job and running jobs get `shutdown_grace`, after which they are cancelled and
//! queued again for the next start; then the database is closed (WAL checkpoint).

use std::collections::HashSet;
use std::fs::File;
use std::net::{IpAddr, SocketAddr, ToSocketAddrs};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use thiserror::Error;
use tokio::net::TcpListener;
use tokio::sync::Semaphore;
use tokio::task::JoinHandle;

use crate::api::stream::{StoreJobModels, StreamConfig, StreamHub};
use crate::api::{self, Access, AppState, Auth, Limits, Shutdown};
use crate::jobs::{JobConfig, JobManager, SharedQueue};
use crate::store::files::{OpenError, SHARED_STALE_AFTER, SampleFiles};
use crate::store::postgres::PgStore;
use crate::store::sqlite::SqliteStore;
use crate::store::{Store, StoreError};

/// Everything the server is configured with (the CLI fills it from flags and `DRIFTLAB_*`).
#[derive(Debug, Clone)]
pub struct Config {
    /// Address to bind; anything but loopback needs `api_token` or `allow_unauthenticated`.
    pub host: String,
    /// Port; 0 picks a free one (see [`Running::addr`]).
    pub port: u16,
    /// Holds `driftlab.sqlite`, `traces/`, `results/`, `tmp/`.
    pub data_dir: PathBuf,
    /// Bearer token required on every route but the probes and docs.
    pub api_token: Option<String>,
    /// Allows a non-loopback bind without a token.
    pub allow_unauthenticated: bool,
    pub workers: usize,
    pub queue_capacity: usize,
    pub job_timeout: Duration,
    pub max_body_bytes: u64,
    pub max_samples: u64,
    pub request_timeout: Duration,
    pub max_concurrent_requests: usize,
    /// Origins allowed by CORS (`*` for any); empty disables CORS.
    pub cors_origins: Vec<String>,
    /// Time running jobs get to finish at shutdown.
    pub shutdown_grace: Duration,
    /// Crashes a job may survive before it is failed.
    pub max_job_attempts: u32,
    /// Limits of the live streams (`/v1/stream`).
    pub stream: StreamConfig,
    /// Time to send a request's header; also how long an idle connection stays open.
    pub header_timeout: Duration,
    /// Connections open at once, at most.
    pub max_connections: usize,
    /// A PostgreSQL URL (`postgres://...`): the database several replicas share, instead of
    /// `driftlab.sqlite` in the data directory.
    pub database_url: Option<String>,
    /// With a database URL: how long a job's claim holds without a heartbeat.
    pub job_lease: Duration,
    /// With a database URL: how often idle workers look for jobs.
    pub job_poll: Duration,
    /// Where the sample objects live (`s3://bucket/prefix`) instead of the data directory's
    /// `traces/` and `results/`; credentials and endpoint come from the `AWS_*` variables.
    pub object_store_url: Option<String>,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            host: "127.0.0.1".into(),
            port: 8080,
            data_dir: PathBuf::from("driftlab-data"),
            api_token: None,
            allow_unauthenticated: false,
            workers: default_workers(),
            queue_capacity: 1024,
            job_timeout: Duration::from_secs(600),
            max_body_bytes: 1 << 30,
            max_samples: 100_000_000,
            request_timeout: Duration::from_secs(30),
            max_concurrent_requests: 512,
            cors_origins: Vec::new(),
            shutdown_grace: Duration::from_secs(30),
            max_job_attempts: 3,
            stream: StreamConfig::default(),
            header_timeout: Duration::from_secs(10),
            max_connections: default_max_connections(),
            database_url: None,
            job_lease: Duration::from_secs(30),
            job_poll: Duration::from_secs(1),
            object_store_url: None,
        }
    }
}

/// Open connections allowed by default: the file descriptor limit less a reserve for the
/// database, the sample files and the streams, at most 4096.
pub fn default_max_connections() -> usize {
    const RESERVE: u64 = 256;
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes the limits into the struct it is given and nothing else.
    let soft = if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut limit) } == 0 {
        // rlim_t is u64 on Linux but not on every system.
        #[allow(clippy::unnecessary_cast)]
        let soft = limit.rlim_cur as u64;
        soft
    } else {
        1024
    };
    usize::try_from(soft.saturating_sub(RESERVE).clamp(16, 4096)).unwrap_or(4096)
}

/// The connection side of [`Config`].
#[derive(Debug, Clone, Copy)]
struct Connections {
    header_timeout: Duration,
    max_connections: usize,
}

/// The number of cores (1 if unknown).
pub fn default_workers() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Why the server could not start or stopped badly.
#[derive(Debug, Error)]
pub enum ServerError {
    #[error("{0}")]
    Config(String),
    #[error("data directory {path}: {source}")]
    DataDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("data directory {0} is in use by another driftlab server (its driftlab.lock is held)")]
    Locked(PathBuf),
    #[error(
        "data directory {0} is in use by a driftlab server without --database-url (its \
         driftlab.lock is held exclusively); replicas need PostgreSQL and a directory of their \
         own"
    )]
    LockedBySingle(PathBuf),
    #[error("store: {0}")]
    Store(#[from] StoreError),
    #[error("{0}")]
    Objects(String),
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: String,
        #[source]
        source: std::io::Error,
    },
    #[error("server: {0}")]
    Serve(std::io::Error),
}

/// Whether every address `host` resolves to is a loopback address.
pub fn is_loopback(host: &str) -> bool {
    if let Ok(ip) = host.parse::<IpAddr>() {
        return ip.is_loopback();
    }
    match (host, 0).to_socket_addrs() {
        Ok(addrs) => {
            let addrs: Vec<_> = addrs.collect();
            !addrs.is_empty() && addrs.iter().all(|a| a.ip().is_loopback())
        }
        Err(_) => false,
    }
}

/// Refuses an exposed address without authentication, and nonsense limits.
pub fn check(config: &Config) -> Result<(), ServerError> {
    if !is_loopback(&config.host) && config.api_token.is_none() && !config.allow_unauthenticated {
        return Err(ServerError::Config(format!(
            "refusing to listen on {} without authentication: it is not a loopback address. \
             Set an API token (--api-token / DRIFTLAB_API_TOKEN), or pass \
             --allow-unauthenticated to accept anyone who can reach it",
            config.host
        )));
    }
    if config
        .api_token
        .as_deref()
        .is_some_and(|t| t.trim().len() < 8)
    {
        return Err(ServerError::Config(
            "the API token must be at least 8 characters".into(),
        ));
    }
    let positive = [
        ("--workers", config.workers as u64),
        ("--queue-capacity", config.queue_capacity as u64),
        ("--max-body-bytes", config.max_body_bytes),
        ("--max-samples", config.max_samples),
        (
            "--max-concurrent-requests",
            config.max_concurrent_requests as u64,
        ),
        ("--job-timeout-s", config.job_timeout.as_millis() as u64),
        (
            "--request-timeout-s",
            config.request_timeout.as_millis() as u64,
        ),
        (
            "--header-timeout-s",
            config.header_timeout.as_millis() as u64,
        ),
        ("--max-connections", config.max_connections as u64),
    ];
    if let Some((name, _)) = positive.iter().find(|(_, v)| *v == 0) {
        return Err(ServerError::Config(format!("{name} must be positive")));
    }
    if let Some(url) = &config.database_url
        && !is_postgres_url(url)
    {
        return Err(ServerError::Config(format!(
            "--database-url must be a postgres:// or postgresql:// URL, got '{}' (without it \
             the embedded SQLite database in the data directory is used)",
            redact_url(url)
        )));
    }
    if config.job_lease < Duration::from_millis(300) || config.job_poll.is_zero() {
        return Err(ServerError::Config(
            "--job-lease-s must be at least 0.3 and --job-poll-s positive".into(),
        ));
    }
    Ok(())
}

/// Whether `url` names a PostgreSQL database.
pub fn is_postgres_url(url: &str) -> bool {
    let lower = url.trim().to_ascii_lowercase();
    lower.starts_with("postgres://") || lower.starts_with("postgresql://")
}

/// `url` with any password replaced by `***` (for logs and messages).
pub fn redact_url(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_string();
    };
    let (authority, tail) = rest.split_at(rest.find('/').unwrap_or(rest.len()));
    match authority.rsplit_once('@') {
        Some((userinfo, host)) => match userinfo.split_once(':') {
            Some((user, _)) => format!("{scheme}://{user}:***@{host}{tail}"),
            None => url.to_string(),
        },
        None => url.to_string(),
    }
}

/// A started server.
pub struct Running {
    /// The address it listens on (with the real port when 0 was asked).
    pub addr: SocketAddr,
    shutdown: Shutdown,
    task: JoinHandle<Result<(), ServerError>>,
}

impl Running {
    /// Starts the graceful shutdown.
    pub fn shutdown(&self) {
        self.shutdown.trigger();
    }

    /// The shutdown signal (to hand to other long-lived parts).
    pub fn shutdown_signal(&self) -> Shutdown {
        self.shutdown.clone()
    }

    /// Waits until the server has stopped.
    pub async fn wait(self) -> Result<(), ServerError> {
        match self.task.await {
            Ok(r) => r,
            Err(e) => Err(ServerError::Serve(std::io::Error::other(e.to_string()))),
        }
    }
}

/// Starts the server (binding at once) and returns while it runs.
pub async fn start(config: Config) -> Result<Running, ServerError> {
    check(&config)?;
    let dir = config.data_dir.clone();
    let dir_err = |source| ServerError::DataDir {
        path: dir.clone(),
        source,
    };
    std::fs::create_dir_all(&dir).map_err(dir_err)?;
    let lock = File::create(dir.join("driftlab.lock")).map_err(dir_err)?;
    let replica = config.database_url.is_some();
    if replica {
        if lock.try_lock_shared().is_err() {
            return Err(ServerError::LockedBySingle(dir));
        }
    } else if lock.try_lock().is_err() {
        return Err(ServerError::Locked(dir));
    }
    let files = Arc::new(
        SampleFiles::open_with(&dir, config.object_store_url.as_deref(), replica).map_err(|e| {
            match e {
                OpenError::Io(e) => dir_err(e),
                other => ServerError::Objects(other.to_string()),
            }
        })?,
    );
    if config.object_store_url.is_some() {
        tracing::info!(
            objects = files.location(),
            "sample objects in an object store"
        );
    }
    let store: Arc<dyn Store> = match &config.database_url {
        Some(url) => {
            // Workers, heartbeats and requests share the pool; a few more than the workers
            // keep the API answering while every worker is busy.
            let connections = u32::try_from(config.workers)
                .unwrap_or(u32::MAX)
                .saturating_add(8);
            let store = PgStore::connect(url, connections).await?;
            tracing::info!(database = %redact_url(url), "PostgreSQL store");
            Arc::new(store)
        }
        None => Arc::new(SqliteStore::open(&dir.join("driftlab.sqlite")).await?),
    };

    let traces: HashSet<_> = store.trace_ids().await?.into_iter().collect();
    let results: HashSet<_> = store.result_ids().await?.into_iter().collect();
    let spare = if replica {
        SHARED_STALE_AFTER
    } else {
        Duration::ZERO
    };
    // Also the first request to the object store: a wrong bucket or credentials stop the
    // start here.
    let swept = files
        .sweep_orphans_older_than(&traces, &results, spare)
        .await
        .map_err(|e| {
            ServerError::Objects(format!("sample objects in {}: {e}", files.location()))
        })?;
    if swept > 0 {
        tracing::info!(files = swept, "removed sample files never acknowledged");
    }

    let job_config = JobConfig {
        workers: config.workers,
        queue_capacity: config.queue_capacity,
        job_timeout: config.job_timeout,
        max_attempts: config.max_job_attempts,
    };
    let jobs = if replica {
        let shared = SharedQueue {
            worker: SharedQueue::worker_name(),
            lease: config.job_lease,
            poll: config.job_poll,
        };
        tracing::info!(worker = %shared.worker, lease_s = shared.lease.as_secs_f64(), "shared job queue");
        JobManager::new_shared(store.clone(), files.clone(), job_config, shared)
    } else {
        let jobs = JobManager::new(store.clone(), files.clone(), job_config);
        let recovery = jobs.recover().await?;
        if !recovery.requeued.is_empty() || !recovery.abandoned.is_empty() {
            tracing::info!(
                queued = recovery.requeued.len(),
                interrupted = recovery.interrupted,
                abandoned = recovery.abandoned.len(),
                "recovered jobs from the previous run"
            );
        }
        jobs
    };
    jobs.start();

    let shutdown = Shutdown::new();
    let streams = StreamHub::new(
        config.stream.clone(),
        Some(Arc::new(StoreJobModels::new(store.clone()))),
    );
    streams.close_on(shutdown.clone());
    let state = AppState::new(
        store.clone(),
        files,
        jobs.clone(),
        Limits {
            max_body_bytes: config.max_body_bytes,
            max_samples: config.max_samples,
            request_timeout: config.request_timeout,
            max_concurrent_requests: config.max_concurrent_requests,
        },
        match &config.api_token {
            Some(t) => Auth::token(t.trim()),
            None => Auth::none(),
        },
        shutdown.clone(),
        streams,
    );
    let access = Access::new(
        &config.host,
        config.api_token.is_some(),
        is_loopback(&config.host),
        &config.cors_origins,
    );
    let app = api::router(state, &access);

    let bind = format!("{}:{}", bracket(&config.host), config.port);
    let listener = match TcpListener::bind(&bind).await {
        Ok(l) => l,
        Err(source) => {
            jobs.shutdown(Duration::ZERO).await;
            let _ = store.close().await;
            return Err(ServerError::Bind { addr: bind, source });
        }
    };
    let addr = listener.local_addr().map_err(ServerError::Serve)?;

    let grace = config.shutdown_grace;
    let connections = Connections {
        header_timeout: config.header_timeout,
        max_connections: config.max_connections,
    };
    let signal = shutdown.clone();
    let task = tokio::spawn(async move {
        let http = tokio::spawn(serve(listener, app, connections, signal.clone()));
        signal.wait().await;
        tracing::info!("shutting down: no new connections; draining requests and jobs");
        // Requests drain and jobs get their grace period at the same time.
        let drain = async {
            match tokio::time::timeout(grace + Duration::from_secs(5), http).await {
                Ok(Ok(Ok(()))) => Ok(()),
                Ok(Ok(Err(e))) => Err(ServerError::Serve(e)),
                Ok(Err(e)) => Err(ServerError::Serve(std::io::Error::other(e.to_string()))),
                Err(_) => {
                    tracing::warn!("requests still open after the grace period; closing");
                    Ok(())
                }
            }
        };
        let (served, ()) = tokio::join!(drain, jobs.shutdown(grace));
        store.close().await?;
        drop(lock);
        tracing::info!("stopped");
        served
    });
    Ok(Running {
        addr,
        shutdown,
        task,
    })
}

/// Accepts connections until `stop` fires, then lets every open one finish its request.
async fn serve(
    listener: TcpListener,
    app: axum::Router,
    limits: Connections,
    stop: Shutdown,
) -> std::io::Result<()> {
    let slots = Arc::new(Semaphore::new(limits.max_connections));
    let mut http = hyper::server::conn::http1::Builder::new();
    http.timer(TokioTimer::new())
        .header_read_timeout(limits.header_timeout)
        .keep_alive(true);
    loop {
        let accepted = tokio::select! {
            a = listener.accept() => a,
            () = stop.wait() => break,
        };
        let tcp = match accepted {
            Ok((tcp, _)) => tcp,
            Err(e) => {
                // Out of file descriptors or a connection reset before it was taken: wait a
                // little rather than spin.
                tracing::warn!(error = %e, "accepting a connection failed");
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
        };
        let Ok(slot) = slots.clone().try_acquire_owned() else {
            tracing::warn!(
                limit = limits.max_connections,
                "connection refused: too many open"
            );
            drop(tcp);
            continue;
        };
        let mut tcp = tcp;
        crate::api::stream::set_nodelay(&mut tcp);
        let service = TowerToHyperService::new(app.clone());
        let conn = http
            .serve_connection(TokioIo::new(tcp), service)
            .with_upgrades();
        let stop = stop.clone();
        tokio::spawn(async move {
            tokio::pin!(conn);
            tokio::select! {
                _ = conn.as_mut() => {}
                () = stop.wait() => {
                    conn.as_mut().graceful_shutdown();
                    let _ = conn.await;
                }
            }
            drop(slot);
        });
    }
    drop(listener);
    // Every connection returns its slot when it ends.
    let all = u32::try_from(limits.max_connections).unwrap_or(u32::MAX);
    let _ = slots.acquire_many(all).await;
    Ok(())
}

/// `::1` -> `[::1]` for a socket address string.
fn bracket(host: &str) -> String {
    if host.contains(':') && !host.starts_with('[') {
        format!("[{host}]")
    } else {
        host.to_string()
    }
}

/// Registers the SIGINT (Ctrl-C) and SIGTERM handlers now and returns a future that resolves
/// on the first of them. Registering before the listening line matters: a signal that
/// arrives after it but before a lazily polled handler exists would kill the process with
/// the default action instead of shutting it down.
pub fn shutdown_signal() -> impl std::future::Future<Output = ()> + Send + 'static {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let term = signal(SignalKind::terminate());
        let int = signal(SignalKind::interrupt());
        async move {
            let wait = |s: std::io::Result<tokio::signal::unix::Signal>| async move {
                match s {
                    Ok(mut s) => {
                        s.recv().await;
                    }
                    Err(_) => std::future::pending::<()>().await,
                }
            };
            tokio::select! {
                _ = wait(term) => {},
                _ = wait(int) => {},
            }
        }
    }
    #[cfg(not(unix))]
    async {
        if tokio::signal::ctrl_c().await.is_err() {
            std::future::pending::<()>().await;
        }
    }
}

/// Starts the server, announces the address, and runs until SIGINT/SIGTERM.
pub async fn run(config: Config) -> Result<(), ServerError> {
    let running = start(config).await?;
    let on_signal = shutdown_signal();
    // One line on stdout that scripts and tests can wait for.
    println!("driftlab: listening on http://{}", running.addr);
    tracing::info!(addr = %running.addr, "listening");
    let signal = running.shutdown_signal();
    tokio::spawn(async move {
        on_signal.await;
        signal.trigger();
    });
    running.wait().await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loopback_detection() {
        assert!(is_loopback("127.0.0.1"));
        assert!(is_loopback("::1"));
        assert!(is_loopback("localhost"));
        assert!(!is_loopback("0.0.0.0"));
        assert!(!is_loopback("::"));
        assert!(!is_loopback("192.168.1.10"));
    }

    #[test]
    fn database_urls_are_checked_and_redacted() {
        assert!(is_postgres_url("postgres://u@h/db"));
        assert!(is_postgres_url("PostgreSQL://u@h/db"));
        assert!(!is_postgres_url("sqlite://x.db"));
        assert_eq!(
            redact_url("postgres://u:secret@h:5432/db?sslmode=require"),
            "postgres://u:***@h:5432/db?sslmode=require"
        );
        assert_eq!(redact_url("postgres://u@h/db"), "postgres://u@h/db");
        let c = Config {
            database_url: Some("mysql://u:pw@h/db".into()),
            ..Config::default()
        };
        let err = check(&c).expect_err("refused").to_string();
        assert!(err.contains("postgres://") && !err.contains("pw"), "{err}");
    }

    #[test]
    fn exposure_needs_a_token_or_the_opt_out() {
        let mut c = Config {
            host: "0.0.0.0".into(),
            ..Config::default()
        };
        let err = check(&c).expect_err("refused").to_string();
        assert!(err.contains("--api-token"), "{err}");
        c.api_token = Some("long-enough-token".into());
        assert!(check(&c).is_ok());
        c.api_token = None;
        c.allow_unauthenticated = true;
        assert!(check(&c).is_ok());
    }
}
