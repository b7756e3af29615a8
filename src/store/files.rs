//! Sample objects: raw little-endian f64 in an object store, written whole, checksummed.
//!
//! Keys, under the store's root (the data directory by default, `s3://bucket/prefix` with
//! `--object-store-url`):
//! - `traces/<id>.f64`: an uploaded trace's samples in nm (its channel 0);
//! - `traces/<id>.<k>.f64`: its channel k > 0, for a multi-channel trace;
//! - `results/<id>.f64`: a finished job's compensated samples in nm (its first analysed
//!   channel; `results/<id>.<k>.f64` the further ones).
//!
//! The data directory's `tmp/` holds uploads being received, whatever the store (emptied at
//! start). In the default store an object is the file `<data dir>/<key>`, so
//! `sha256sum traces/<id>.f64` shows the same value as the API and directories written before
//! the object store existed keep working.
//!
//! An object appears whole or not at all. In a directory it is written to a staging file
//! beside its place, fsynced, renamed into place and the directory fsynced (the crate's
//! `LocalFileSystem` with fsync on). On S3 it is one PUT, or above [`PART_BYTES`] a multipart
//! upload that the store publishes only once it is completed. The SHA-256 (FIPS 180-4) of the
//! bytes is computed while writing and checked on every whole read.
//!
//! Several replicas may share one store (a network file system or a bucket, with PostgreSQL
//! as the database): [`SampleFiles::open_shared`] then leaves other replicas' files in `tmp/`
//! alone (only files untouched for [`SHARED_STALE_AFTER`] are removed), and the start-up sweep
//! of orphans spares objects as young as that, which another replica may be about to record.
//! Temp names carry a random part of the process, so replicas never pick the same one.
//!
//! Threads: [`SampleFiles::write`], [`SampleFiles::adopt`], [`SampleFiles::read`] and
//! [`SampleFiles::open_range`] wait for the store on the calling thread, so they are called
//! on a blocking thread of the tokio runtime (`spawn_blocking`, as every caller's conversion
//! or pipeline work is); [`SampleFiles::remove`] and the sweeps are async.
//!
//! Costs: O(n) time; memory besides the samples: a 1 MiB staging buffer, and on S3 up to
//! [`PART_BYTES`] times ([`UPLOADS_AT_ONCE`] + 1) of parts in flight while writing.

use std::collections::HashSet;
use std::fs::{self, File};
use std::io::{self, BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, SystemTime};

use bytes::Bytes;
use futures_util::StreamExt;
use futures_util::stream::BoxStream;
use object_store::aws::AmazonS3Builder;
use object_store::buffered::BufWriter;
use object_store::local::LocalFileSystem;
use object_store::prefix::PrefixStore;
use object_store::{GetOptions, GetRange, GetResultPayload, ObjectStore, ObjectStoreExt};
use sha2::{Digest, Sha256};
use thiserror::Error;
use tokio::io::AsyncWriteExt;
use uuid::Uuid;

/// An object's name in the store (`traces/<id>.f64`).
pub use object_store::path::Path as Key;

/// Bytes per stored sample.
pub const SAMPLE_BYTES: u64 = 8;

/// In a shared store, a file in `tmp/` or an unrecorded sample object this old belongs to no
/// upload or job still in progress (an upload that pauses this long has timed out).
pub const SHARED_STALE_AFTER: Duration = Duration::from_secs(24 * 3600);

/// Objects up to this size are one PUT; larger ones go up in parts of this size (S3 wants
/// parts of at least 5 MiB but the last).
pub const PART_BYTES: usize = 8 << 20;

/// Parts of one object uploaded at once.
pub const UPLOADS_AT_ONCE: usize = 2;

/// Size of the staging buffer for conversions.
const BUF_BYTES: usize = 1 << 20;

/// Why a sample object could not be read back. The key names the object inside the store,
/// never the store's own address.
#[derive(Debug, Error)]
pub enum FileError {
    #[error("I/O error on {key}: {source}")]
    Io {
        key: String,
        #[source]
        source: io::Error,
    },
    #[error("{key} is corrupted: SHA-256 {actual} differs from the recorded {expected}")]
    Checksum {
        key: String,
        expected: String,
        actual: String,
    },
    #[error("{key} is corrupted: {bytes} bytes is not a whole number of f64 samples")]
    Length { key: String, bytes: u64 },
}

/// Why the store could not be opened.
#[derive(Debug, Error)]
pub enum OpenError {
    #[error("{0}")]
    Io(#[from] io::Error),
    #[error("object store {url}: {reason}")]
    Url { url: String, reason: String },
}

/// What was written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Written {
    /// SHA-256 of the object, lower-case hex.
    pub checksum_sha256: String,
    /// Object size in bytes.
    pub bytes: u64,
}

/// The sample objects of one data directory or bucket.
#[derive(Debug)]
pub struct SampleFiles {
    store: Arc<dyn ObjectStore>,
    /// The data directory: `tmp/` for uploads, and the objects themselves when `local`.
    root: PathBuf,
    /// Whether the objects are files under `root` (uploads are then renamed into place).
    local: bool,
    /// Where the objects are, for the log (no credentials: those come from the environment).
    location: String,
    /// How long unrecorded objects and temp files are spared.
    spare: Duration,
    /// Makes temp names unique within the process.
    next_tmp: AtomicU64,
    /// Makes them unique among processes sharing the directory.
    process_tag: String,
}

impl SampleFiles {
    /// Opens (creating if needed) the layout under the data directory `root`, emptying `tmp/`.
    pub fn open(root: &Path) -> io::Result<SampleFiles> {
        Self::open_in(root, None, Duration::ZERO).map_err(OpenError::into_io)
    }

    /// Opens a data directory other replicas use too: only files in `tmp/` untouched for
    /// [`SHARED_STALE_AFTER`] are removed.
    pub fn open_shared(root: &Path) -> io::Result<SampleFiles> {
        Self::open_in(root, None, SHARED_STALE_AFTER).map_err(OpenError::into_io)
    }

    /// Opens the objects at `object_store_url` (`s3://bucket[/prefix]`, configured from the
    /// standard `AWS_*` variables), or in `root` when there is none; `root`'s `tmp/` holds the
    /// uploads being received either way. `shared`: other replicas use the store too.
    pub fn open_with(
        root: &Path,
        object_store_url: Option<&str>,
        shared: bool,
    ) -> Result<SampleFiles, OpenError> {
        let spare = if shared {
            SHARED_STALE_AFTER
        } else {
            Duration::ZERO
        };
        Self::open_in(root, object_store_url, spare)
    }

    fn open_in(root: &Path, url: Option<&str>, spare: Duration) -> Result<SampleFiles, OpenError> {
        fs::create_dir_all(root.join("tmp"))?;
        remove_stale(&root.join("tmp"), spare, |_| true)?;
        let (store, location, local): (Arc<dyn ObjectStore>, String, bool) = match url {
            None => {
                for dir in ["traces", "results"] {
                    fs::create_dir_all(root.join(dir))?;
                    // Writes interrupted by a crash leave the store's staging files
                    // (`<key>#<n>`), which it never lists.
                    remove_stale(&root.join(dir), spare, is_staging_name)?;
                }
                let store = LocalFileSystem::new_with_prefix(root)
                    .map_err(io::Error::from)?
                    .with_fsync(true);
                (Arc::new(store), root.display().to_string(), true)
            }
            Some(url) => {
                let store = s3_store(url).map_err(|reason| OpenError::Url {
                    url: url.to_string(),
                    reason,
                })?;
                (store, url.to_string(), false)
            }
        };
        let random = Uuid::new_v4().simple().to_string();
        Ok(SampleFiles {
            store,
            root: root.to_path_buf(),
            local,
            location,
            spare,
            next_tmp: AtomicU64::new(0),
            process_tag: format!("{}-{}", std::process::id(), &random[..8]),
        })
    }

    /// Where the objects are: the data directory or the `s3://` URL (for the log).
    pub fn location(&self) -> &str {
        &self.location
    }

    /// The key of a trace's samples.
    pub fn trace_key(&self, id: Uuid) -> Key {
        Key::from(format!("traces/{id}.f64"))
    }

    /// The key of a job's compensated samples.
    pub fn result_key(&self, id: Uuid) -> Key {
        Key::from(format!("results/{id}.f64"))
    }

    /// The key of channel `idx` of the samples at `base` (a [`SampleFiles::trace_key`] or
    /// [`SampleFiles::result_key`]): channel 0 is `base` itself, channel k `<id>.<k>.f64`
    /// beside it.
    pub fn channel_key(base: &Key, idx: u32) -> Key {
        if idx == 0 {
            return base.clone();
        }
        let name = base.as_ref();
        let stem = name.strip_suffix(".f64").unwrap_or(name);
        Key::from(format!("{stem}.{idx}.f64"))
    }

    /// A fresh path in the data directory's `tmp/` (for an upload being received).
    pub fn tmp_path(&self, what: &str) -> PathBuf {
        let n = self.next_tmp.fetch_add(1, Ordering::Relaxed);
        self.root
            .join("tmp")
            .join(format!("{what}-{}-{n}", self.process_tag))
    }

    /// Writes `samples` as the object `dest`, whole or not at all; returns the checksum and
    /// size. Blocking.
    pub fn write(&self, dest: &Key, samples: &[f64]) -> io::Result<Written> {
        let mut hasher = Sha256::new();
        let chunks = samples.chunks(BUF_BYTES / 8).map(|chunk| {
            let mut buf = Vec::with_capacity(chunk.len() * 8);
            for x in chunk {
                buf.extend_from_slice(&x.to_le_bytes());
            }
            hasher.update(&buf);
            Ok(Bytes::from(buf))
        });
        self.upload(dest, chunks)?;
        Ok(Written {
            checksum_sha256: hex(&hasher.finalize()),
            bytes: samples.len() as u64 * SAMPLE_BYTES,
        })
    }

    /// Makes a complete file in `tmp/` (an upload received as raw f64) the object `dest`: in a
    /// directory fsync, rename, fsync of the directory; elsewhere an upload of the file, which
    /// is then removed. Blocking.
    pub fn adopt(&self, tmp: &Path, dest: &Key) -> io::Result<()> {
        if self.local {
            File::open(tmp)?.sync_all()?;
            let path = self.root.join(dest.as_ref());
            fs::rename(tmp, &path)?;
            return sync_dir(&path);
        }
        let mut file = File::open(tmp)?;
        let chunks = std::iter::from_fn(|| {
            let mut buf = vec![0u8; BUF_BYTES];
            match read_full(&mut file, &mut buf) {
                Ok(0) => None,
                Ok(n) => {
                    buf.truncate(n);
                    Some(Ok(Bytes::from(buf)))
                }
                Err(e) => Some(Err(e)),
            }
        });
        self.upload(dest, chunks)?;
        fs::remove_file(tmp)
    }

    /// Puts the chunks as one object: a single PUT up to [`PART_BYTES`], a multipart upload
    /// beyond (aborted on failure, so nothing appears).
    fn upload(
        &self,
        dest: &Key,
        chunks: impl Iterator<Item = io::Result<Bytes>>,
    ) -> io::Result<()> {
        async fn put_all(
            out: &mut BufWriter,
            chunks: impl Iterator<Item = io::Result<Bytes>>,
        ) -> io::Result<()> {
            for chunk in chunks {
                out.put(chunk?).await?;
            }
            out.shutdown().await
        }
        block_on(async {
            let mut out = BufWriter::with_capacity(self.store.clone(), dest.clone(), PART_BYTES)
                .with_max_concurrency(UPLOADS_AT_ONCE);
            let result = put_all(&mut out, chunks).await;
            if result.is_err() {
                let _ = out.abort().await;
            }
            result
        })
    }

    /// Reads the samples of `key`, checking them against the recorded checksum. Blocking.
    pub fn read(&self, key: &Key, expected_sha256: &str) -> Result<Vec<f64>, FileError> {
        let io_err = |source| FileError::Io {
            key: key.to_string(),
            source,
        };
        let (bytes, mut reader) = self.open_range(key, None).map_err(io_err)?;
        if bytes % SAMPLE_BYTES != 0 {
            return Err(FileError::Length {
                key: key.to_string(),
                bytes,
            });
        }
        let mut samples = Vec::with_capacity((bytes / SAMPLE_BYTES) as usize);
        let mut hasher = Sha256::new();
        let mut buf = vec![0u8; BUF_BYTES];
        let mut carry = 0usize;
        loop {
            let n = reader.read(&mut buf[carry..]).map_err(io_err)?;
            if n == 0 {
                break;
            }
            hasher.update(&buf[carry..carry + n]);
            let filled = carry + n;
            let whole = filled - filled % 8;
            samples.extend(
                buf[..whole]
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])),
            );
            buf.copy_within(whole..filled, 0);
            carry = filled - whole;
        }
        let actual = hex(&hasher.finalize());
        if actual != expected_sha256 {
            return Err(FileError::Checksum {
                key: key.to_string(),
                expected: expected_sha256.to_string(),
                actual,
            });
        }
        Ok(samples)
    }

    /// Opens `key` for reading the bytes `range` (all of it for `None`, which an empty
    /// object needs): the object's whole size and a reader of the range. In a directory the
    /// reader is the file itself; elsewhere it pulls the response body chunk by chunk.
    /// Blocking, and so is reading.
    pub fn open_range(
        &self,
        key: &Key,
        range: Option<std::ops::Range<u64>>,
    ) -> io::Result<(u64, ObjectReader)> {
        let options = GetOptions {
            range: range.map(GetRange::Bounded),
            ..GetOptions::default()
        };
        let got = block_on(self.store.get_opts(key, options))?;
        let (size, range) = (got.meta.size, got.range.clone());
        let reader = match got.payload {
            GetResultPayload::File(mut file, _) => {
                file.seek(SeekFrom::Start(range.start))?;
                ObjectReader::File(BufReader::with_capacity(
                    BUF_BYTES,
                    file.take(range.end - range.start),
                ))
            }
            GetResultPayload::Stream(stream) => ObjectReader::Stream {
                stream,
                chunk: Bytes::new(),
            },
        };
        Ok((size, reader))
    }

    /// Removes an object; a missing one is not an error.
    pub async fn remove(&self, key: &Key) -> io::Result<()> {
        match self.store.delete(key).await {
            Err(object_store::Error::NotFound { .. }) | Ok(()) => Ok(()),
            Err(e) => Err(e.into()),
        }
    }

    /// Removes objects under `traces/` and `results/` whose id is not in the given sets
    /// (written before a crash, never acknowledged), sparing those younger than the store's
    /// sharing allows (see [`SampleFiles::open_shared`]). Returns how many were removed.
    pub async fn sweep_orphans(
        &self,
        traces: &HashSet<Uuid>,
        results: &HashSet<Uuid>,
    ) -> io::Result<usize> {
        self.sweep_orphans_older_than(traces, results, self.spare)
            .await
    }

    /// [`SampleFiles::sweep_orphans`] sparing objects modified less than `age` ago (in a
    /// shared store another replica may be about to record them).
    pub async fn sweep_orphans_older_than(
        &self,
        traces: &HashSet<Uuid>,
        results: &HashSet<Uuid>,
        age: Duration,
    ) -> io::Result<usize> {
        let mut removed = 0;
        for (dir, keep) in [("traces", traces), ("results", results)] {
            let mut orphans = Vec::new();
            let mut listing = self.store.list(Some(&Key::from(dir)));
            while let Some(meta) = listing.next().await {
                let meta = meta?;
                let modified = SystemTime::from(meta.last_modified);
                if !age.is_zero() && modified.elapsed().is_ok_and(|e| e < age) {
                    continue;
                }
                let id = meta
                    .location
                    .filename()
                    .and_then(|name| name.strip_suffix(".f64"))
                    // `<id>.f64`, or `<id>.<k>.f64` for a further channel of `<id>`.
                    .and_then(|stem| Uuid::parse_str(stem.split('.').next().unwrap_or(stem)).ok());
                if id.is_none_or(|id| !keep.contains(&id)) {
                    orphans.push(meta.location);
                }
            }
            for key in orphans {
                self.remove(&key).await?;
                removed += 1;
            }
        }
        Ok(removed)
    }

    /// Computes the SHA-256 of a file as it is on disk now.
    pub fn checksum(path: &Path) -> io::Result<String> {
        let mut file = BufReader::with_capacity(BUF_BYTES, File::open(path)?);
        let mut hasher = Sha256::new();
        let mut buf = vec![0u8; BUF_BYTES];
        loop {
            let n = file.read(&mut buf)?;
            if n == 0 {
                return Ok(hex(&hasher.finalize()));
            }
            hasher.update(&buf[..n]);
        }
    }
}

impl OpenError {
    fn into_io(self) -> io::Error {
        match self {
            OpenError::Io(e) => e,
            other => io::Error::other(other.to_string()),
        }
    }
}

/// The bytes of an object being read (see [`SampleFiles::open_range`]).
pub enum ObjectReader {
    File(BufReader<io::Take<File>>),
    Stream {
        stream: BoxStream<'static, object_store::Result<Bytes>>,
        /// What is left of the last chunk received.
        chunk: Bytes,
    },
}

impl Read for ObjectReader {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self {
            ObjectReader::File(file) => file.read(buf),
            ObjectReader::Stream { stream, chunk } => {
                while chunk.is_empty() {
                    match block_on(stream.next()) {
                        None => return Ok(0),
                        Some(next) => *chunk = next?,
                    }
                }
                let n = buf.len().min(chunk.len());
                buf[..n].copy_from_slice(&chunk.split_to(n));
                Ok(n)
            }
        }
    }
}

/// The store of `s3://bucket[/prefix]`: endpoint, credentials, region and plain HTTP from the
/// standard `AWS_*` variables (`AWS_ENDPOINT_URL` for a store other than Amazon's).
fn s3_store(url: &str) -> Result<Arc<dyn ObjectStore>, String> {
    let rest = url
        .strip_prefix("s3://")
        .ok_or("only s3://bucket/prefix is supported (leave it out for the data directory)")?;
    let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
    if bucket.is_empty() {
        return Err("the URL names no bucket (s3://bucket/prefix)".into());
    }
    let s3 = AmazonS3Builder::from_env()
        .with_bucket_name(bucket)
        .build()
        .map_err(|e| e.to_string())?;
    let prefix = prefix.trim_matches('/');
    Ok(if prefix.is_empty() {
        Arc::new(s3)
    } else {
        Arc::new(PrefixStore::new(s3, prefix))
    })
}

/// Runs a store call to completion on this (blocking) thread.
fn block_on<F: std::future::Future>(f: F) -> F::Output {
    tokio::runtime::Handle::current().block_on(f)
}

/// Reads until `buf` is full or the end of the input; returns the bytes read.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> io::Result<usize> {
    let mut filled = 0;
    while filled < buf.len() {
        match r.read(&mut buf[filled..]) {
            Ok(0) => break,
            Ok(n) => filled += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(filled)
}

/// Whether a file name is the local store's staging name of an object (`<name>#<digits>`).
fn is_staging_name(name: &str) -> bool {
    name.rsplit_once('#')
        .is_some_and(|(_, n)| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
}

/// Removes the files of `dir` whose name `matches`, but for those modified less than `age`
/// ago (none are spared for a zero age; another replica may have just removed one).
fn remove_stale(dir: &Path, age: Duration, matches: impl Fn(&str) -> bool) -> io::Result<()> {
    for entry in fs::read_dir(dir)? {
        let entry = entry?;
        let young = !age.is_zero()
            && entry
                .metadata()
                .and_then(|m| m.modified())
                .is_ok_and(|t| t.elapsed().is_ok_and(|e| e < age));
        if entry.file_type()?.is_file() && !young && matches(&entry.file_name().to_string_lossy()) {
            match fs::remove_file(entry.path()) {
                Err(e) if e.kind() != io::ErrorKind::NotFound => return Err(e),
                _ => {}
            }
        }
    }
    Ok(())
}

/// Fsyncs the directory holding `path`, so that a rename into it survives a crash.
fn sync_dir(path: &Path) -> io::Result<()> {
    match path.parent() {
        Some(dir) => File::open(dir)?.sync_all(),
        None => Ok(()),
    }
}

/// Lower-case hex of bytes.
pub fn hex(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut out = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        out.push(DIGITS[usize::from(b >> 4)] as char);
        out.push(DIGITS[usize::from(b & 15)] as char);
    }
    out
}

#[cfg(test)]
mod tests {
    //! The store contract, run on a data directory and, when `DRIFTLAB_TEST_S3_URL` names a
    //! bucket (`s3://bucket/prefix`, reached through the `AWS_*` variables), on S3: each run
    //! works under a prefix of its own. Without the variable the S3 run prints
    //! `not run: ...` and passes; with it, an unreachable store fails.
    use super::*;

    /// The variable that makes the S3 contract run (and a missing store a failure).
    pub const S3_URL_VAR: &str = "DRIFTLAB_TEST_S3_URL";

    fn samples(n: usize, seed: f64) -> Vec<f64> {
        (0..n)
            .map(|i| ((i as f64) * 0.37 + seed).sin() * 1e3)
            .collect()
    }

    fn le_bytes(xs: &[f64]) -> Vec<u8> {
        xs.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    fn temp_root(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "driftlab-files-{tag}-{}-{}",
            std::process::id(),
            Uuid::now_v7().simple()
        ));
        fs::create_dir_all(&dir).expect("dir");
        dir
    }

    /// Runs `contract` on a blocking thread of a fresh runtime, as the service calls the
    /// store.
    fn on_runtime(contract: impl FnOnce() + Send + 'static) {
        let rt = tokio::runtime::Runtime::new().expect("runtime");
        rt.block_on(rt.spawn_blocking(contract)).expect("contract");
    }

    /// What every store does: whole writes (one PUT and multipart) read back with their
    /// checksum, ranges, corruption refused, uploads adopted, orphans swept, objects removed.
    fn contract(files: &SampleFiles) {
        // 300 000 samples fit one PUT; 1 200 000 (9.6 MB) need two parts.
        for n in [0usize, 300_000, 1_200_000] {
            let xs = samples(n, n as f64);
            let key = files.trace_key(Uuid::now_v7());
            let written = files.write(&key, &xs).expect("write");
            assert_eq!(written.bytes, 8 * n as u64);
            assert_eq!(written.checksum_sha256, hex(&Sha256::digest(le_bytes(&xs))));
            assert_eq!(
                files.read(&key, &written.checksum_sha256).expect("read"),
                xs
            );
        }

        let xs = samples(300_000, 0.5);
        let key = files.result_key(Uuid::now_v7());
        let written = files.write(&key, &xs).expect("write");
        let (size, mut reader) = files.open_range(&key, Some(8000..16_000)).expect("range");
        assert_eq!(size, 2_400_000);
        let mut part = Vec::new();
        reader.read_to_end(&mut part).expect("read range");
        assert_eq!(part, le_bytes(&xs[1000..2000]));

        // One flipped byte, then a length that is no whole number of samples.
        let mut raw = le_bytes(&xs);
        raw[12345] ^= 1;
        block_on(files.store.put(&key, raw.into())).expect("corrupt");
        assert!(matches!(
            files.read(&key, &written.checksum_sha256),
            Err(FileError::Checksum { .. })
        ));
        block_on(files.store.put(&key, vec![0u8; 7].into())).expect("truncate");
        assert!(matches!(
            files.read(&key, &written.checksum_sha256),
            Err(FileError::Length { bytes: 7, .. })
        ));

        // An upload received in tmp/ becomes the object; the temp file is gone.
        let tmp = files.tmp_path("upload");
        let ys = samples(1_100_000, 2.0);
        fs::write(&tmp, le_bytes(&ys)).expect("spool");
        let kept = Uuid::now_v7();
        let kept_key = files.trace_key(kept);
        files.adopt(&tmp, &kept_key).expect("adopt");
        assert!(!tmp.exists());
        let sha = hex(&Sha256::digest(le_bytes(&ys)));
        assert_eq!(files.read(&kept_key, &sha).expect("adopted"), ys);

        // The sweep keeps what the database knows, removes the rest (a stray name too),
        // and spares everything when asked to spare what is younger than an hour.
        let stray = Key::from("traces/notes.txt");
        block_on(files.store.put(&stray, b"x".to_vec().into())).expect("stray");
        let keep: HashSet<Uuid> = [kept].into();
        let none = HashSet::new();
        let spared =
            block_on(files.sweep_orphans_older_than(&keep, &none, Duration::from_secs(3600)))
                .expect("sweep");
        assert_eq!(spared, 0);
        // Three traces written first, the stray and the result.
        assert_eq!(
            block_on(files.sweep_orphans(&keep, &none)).expect("sweep"),
            5
        );
        assert_eq!(
            block_on(files.sweep_orphans(&keep, &none)).expect("again"),
            0
        );
        assert_eq!(files.read(&kept_key, &sha).expect("kept"), ys);

        // Removing is idempotent; a missing object is an I/O error that names its key.
        block_on(files.remove(&kept_key)).expect("remove");
        block_on(files.remove(&kept_key)).expect("remove again");
        match files.read(&kept_key, &sha) {
            Err(FileError::Io { key, source }) => {
                assert_eq!(key, kept_key.to_string());
                assert_eq!(source.kind(), io::ErrorKind::NotFound);
            }
            other => panic!("a removed object must not read: {other:?}"),
        }
    }

    #[test]
    fn sha256_of_abc_is_the_fips_180_example() {
        // FIPS 180-4 / NIST example: SHA-256("abc").
        assert_eq!(
            hex(&Sha256::digest(b"abc")),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn a_data_directory_keeps_the_store_contract_and_its_file_layout() {
        let root = temp_root("local");
        let files = SampleFiles::open(&root).expect("open");
        on_runtime(move || {
            // The object is the file `<root>/traces/<id>.f64`, its sha256sum the API's.
            let xs = samples(10_000, 1.0);
            let id = Uuid::now_v7();
            let written = files.write(&files.trace_key(id), &xs).expect("write");
            let path = root.join("traces").join(format!("{id}.f64"));
            assert_eq!(fs::read(&path).expect("file"), le_bytes(&xs));
            assert_eq!(
                SampleFiles::checksum(&path).expect("sum"),
                written.checksum_sha256
            );
            block_on(files.remove(&files.trace_key(id))).expect("remove");
            contract(&files);
            let _ = fs::remove_dir_all(&root);
        });
    }

    #[test]
    fn opening_a_data_directory_clears_tmp_and_staging_files() {
        let root = temp_root("reopen");
        drop(SampleFiles::open(&root).expect("open"));
        let staged = root.join("traces").join("x.f64#3");
        fs::write(root.join("tmp").join("upload-1"), b"partial").expect("tmp");
        fs::write(&staged, b"partial").expect("staged");
        fs::write(root.join("traces").join("keep#a"), b"x").expect("not staging");
        // Shared: both are too young to be another replica's leftovers.
        drop(SampleFiles::open_shared(&root).expect("shared"));
        assert!(staged.exists() && root.join("tmp").join("upload-1").exists());
        drop(SampleFiles::open(&root).expect("reopen"));
        assert!(!staged.exists());
        assert!(!root.join("tmp").join("upload-1").exists());
        assert!(root.join("traces").join("keep#a").exists());
        let _ = fs::remove_dir_all(&root);
    }

    #[test]
    fn the_sweep_keeps_the_channel_objects_of_known_traces() {
        let root = temp_root("channels");
        let files = SampleFiles::open(&root).expect("open");
        on_runtime(move || {
            let (kept, orphan) = (Uuid::now_v7(), Uuid::now_v7());
            let key = |id, idx| SampleFiles::channel_key(&files.trace_key(id), idx);
            for id in [kept, orphan] {
                for idx in [0, 1, 2] {
                    files.write(&key(id, idx), &[1.0]).expect("write");
                }
            }
            assert_eq!(key(kept, 0), files.trace_key(kept));
            assert_eq!(
                root.join("traces").join(format!("{kept}.2.f64")),
                root.join(key(kept, 2).as_ref())
            );
            let keep = HashSet::from([kept]);
            let removed = block_on(files.sweep_orphans(&keep, &HashSet::new())).expect("sweep");
            assert_eq!(removed, 3);
            for idx in [0, 1, 2] {
                assert!(root.join(key(kept, idx).as_ref()).exists());
                assert!(!root.join(key(orphan, idx).as_ref()).exists());
            }
            let _ = fs::remove_dir_all(&root);
        });
    }

    #[test]
    fn urls_other_than_s3_are_refused() {
        let root = temp_root("url");
        for url in ["gs://bucket/x", "s3://", "/data/objects"] {
            match SampleFiles::open_with(&root, Some(url), false) {
                Err(OpenError::Url { .. }) => {}
                other => panic!("{url} must be refused, got {other:?}"),
            }
        }
        let _ = fs::remove_dir_all(&root);
    }

    #[test]
    fn an_s3_bucket_keeps_the_store_contract() {
        let Some(base) = std::env::var(S3_URL_VAR)
            .ok()
            .filter(|u| !u.trim().is_empty())
        else {
            eprintln!(
                "not run: no S3 store ({S3_URL_VAR}=s3://bucket/prefix and the AWS_* \
                 variables name one)"
            );
            return;
        };
        let root = temp_root("s3");
        let url = format!("{}/files-{}", base.trim_end_matches('/'), Uuid::now_v7());
        let files = SampleFiles::open_with(&root, Some(&url), false).expect("open the bucket");
        assert!(!root.join("traces").exists(), "objects go to the bucket");
        on_runtime(move || {
            contract(&files);
            let _ = fs::remove_dir_all(&root);
        });
    }
}
