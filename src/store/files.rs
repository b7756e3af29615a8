//! Sample files: raw little-endian f64 in the data directory, written atomically, checksummed.
//!
//! Layout under the data directory:
//! - `traces/<id>.f64`: an uploaded trace's samples in nm (its channel 0);
//! - `traces/<id>.<k>.f64`: its channel k > 0, for a multi-channel trace;
//! - `results/<id>.f64`: a finished job's compensated samples in nm (its first analysed
//!   channel; `results/<id>.<k>.f64` the further ones);
//! - `tmp/`: uploads being received and files being written (emptied at start).
//!
//! Several replicas may share one directory (a network file system, with PostgreSQL as the
//! database): [`SampleFiles::open_shared`] then leaves other replicas' files in `tmp/` alone
//! (only files untouched for [`SHARED_STALE_AFTER`] are removed), and the start-up sweep of
//! orphans spares files as young as that, which another replica may be about to record.
//! Temp names carry a random part of the process, so replicas never pick the same one.
//!
//! A file is written to `tmp/`, fsynced, renamed into place and its directory fsynced, so a
//! crash leaves either the whole file or none. The SHA-256 (FIPS 180-4) of its bytes is
//! computed while writing and checked on every read; `sha256sum traces/<id>.f64` shows the same
//! value as the API.
//!
//! Costs: O(n) time, one 1 MiB buffer of memory besides the samples.

use std::fs::{self, File, OpenOptions};
use std::io::{self, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use sha2::{Digest, Sha256};
use thiserror::Error;
use uuid::Uuid;

/// Bytes per stored sample.
pub const SAMPLE_BYTES: u64 = 8;

/// In a shared directory, a file in `tmp/` or an unrecorded sample file this old belongs to
/// no upload or job still in progress (an upload that pauses this long has timed out).
pub const SHARED_STALE_AFTER: std::time::Duration = std::time::Duration::from_secs(24 * 3600);

/// Size of the staging buffer for conversions.
const BUF_BYTES: usize = 1 << 20;

/// Why a sample file could not be read back.
#[derive(Debug, Error)]
pub enum FileError {
    #[error("I/O error on {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("{path} is corrupted: SHA-256 {actual} differs from the recorded {expected}")]
    Checksum {
        path: PathBuf,
        expected: String,
        actual: String,
    },
    #[error("{path} is corrupted: {bytes} bytes is not a whole number of f64 samples")]
    Length { path: PathBuf, bytes: u64 },
}

/// What was written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Written {
    /// SHA-256 of the file, lower-case hex.
    pub checksum_sha256: String,
    /// File size in bytes.
    pub bytes: u64,
}

/// The sample files of one data directory.
#[derive(Debug)]
pub struct SampleFiles {
    root: PathBuf,
    /// Makes temp names unique within the process.
    next_tmp: AtomicU64,
    /// Makes them unique among processes sharing the directory.
    process_tag: String,
}

impl SampleFiles {
    /// Opens (creating if needed) the file layout under `root`, emptying `tmp/`.
    pub fn open(root: &Path) -> io::Result<SampleFiles> {
        Self::open_keeping(root, std::time::Duration::ZERO)
    }

    /// Opens a directory other replicas use too: only files in `tmp/` untouched for
    /// [`SHARED_STALE_AFTER`] are removed.
    pub fn open_shared(root: &Path) -> io::Result<SampleFiles> {
        Self::open_keeping(root, SHARED_STALE_AFTER)
    }

    fn open_keeping(root: &Path, younger_than: std::time::Duration) -> io::Result<SampleFiles> {
        for dir in ["traces", "results", "tmp"] {
            fs::create_dir_all(root.join(dir))?;
        }
        for entry in fs::read_dir(root.join("tmp"))? {
            let entry = entry?;
            if entry.file_type()?.is_file() && !is_younger(&entry, younger_than) {
                // Another replica may have just finished with it.
                match fs::remove_file(entry.path()) {
                    Err(e) if e.kind() != io::ErrorKind::NotFound => return Err(e),
                    _ => {}
                }
            }
        }
        let random = Uuid::new_v4().simple().to_string();
        Ok(SampleFiles {
            root: root.to_path_buf(),
            next_tmp: AtomicU64::new(0),
            process_tag: format!("{}-{}", std::process::id(), &random[..8]),
        })
    }

    /// Where a trace's samples live.
    pub fn trace_path(&self, id: Uuid) -> PathBuf {
        self.root.join("traces").join(format!("{id}.f64"))
    }

    /// Where channel `idx` of the samples at `base` (a [`SampleFiles::trace_path`] or
    /// [`SampleFiles::result_path`]) lives: channel 0 is `base` itself, channel k `<id>.<k>.f64`
    /// beside it.
    pub fn channel_path(base: &Path, idx: u32) -> PathBuf {
        if idx == 0 {
            return base.to_path_buf();
        }
        base.with_extension(format!("{idx}.f64"))
    }

    /// Where a job's compensated samples live.
    pub fn result_path(&self, id: Uuid) -> PathBuf {
        self.root.join("results").join(format!("{id}.f64"))
    }

    /// A fresh path in `tmp/` (for an upload being received).
    pub fn tmp_path(&self, what: &str) -> PathBuf {
        let n = self.next_tmp.fetch_add(1, Ordering::Relaxed);
        self.root
            .join("tmp")
            .join(format!("{what}-{}-{n}", self.process_tag))
    }

    /// Writes `samples` to `dest` atomically and durably; returns the checksum and size.
    pub fn write(&self, dest: &Path, samples: &[f64]) -> io::Result<Written> {
        let tmp = self.tmp_path("write");
        let result = write_new(&tmp, samples).and_then(|written| {
            fs::rename(&tmp, dest)?;
            sync_dir(dest)?;
            Ok(written)
        });
        if result.is_err() {
            let _ = fs::remove_file(&tmp);
        }
        result
    }

    /// Makes a complete file in `tmp/` (an upload received as raw f64) the file at `dest`:
    /// fsync, rename, fsync of the directory.
    pub fn adopt(&self, tmp: &Path, dest: &Path) -> io::Result<()> {
        File::open(tmp)?.sync_all()?;
        fs::rename(tmp, dest)?;
        sync_dir(dest)
    }

    /// Reads the samples of `path`, checking them against the recorded checksum.
    pub fn read(&self, path: &Path, expected_sha256: &str) -> Result<Vec<f64>, FileError> {
        let io_err = |source| FileError::Io {
            path: path.to_path_buf(),
            source,
        };
        let file = File::open(path).map_err(io_err)?;
        let bytes = file.metadata().map_err(io_err)?.len();
        if bytes % SAMPLE_BYTES != 0 {
            return Err(FileError::Length {
                path: path.to_path_buf(),
                bytes,
            });
        }
        let mut samples = Vec::with_capacity((bytes / SAMPLE_BYTES) as usize);
        let mut hasher = Sha256::new();
        let mut reader = BufReader::with_capacity(BUF_BYTES, file);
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
                path: path.to_path_buf(),
                expected: expected_sha256.to_string(),
                actual,
            });
        }
        Ok(samples)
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

    /// Removes a file; a missing file is not an error.
    pub fn remove(&self, path: &Path) -> io::Result<()> {
        match fs::remove_file(path) {
            Err(e) if e.kind() != io::ErrorKind::NotFound => Err(e),
            _ => Ok(()),
        }
    }

    /// Removes files in `traces/` and `results/` whose id is not in the given sets (written
    /// before a crash, never acknowledged). Returns how many were removed.
    pub fn sweep_orphans(
        &self,
        traces: &std::collections::HashSet<Uuid>,
        results: &std::collections::HashSet<Uuid>,
    ) -> io::Result<usize> {
        self.sweep_orphans_older_than(traces, results, std::time::Duration::ZERO)
    }

    /// [`SampleFiles::sweep_orphans`] sparing files modified less than `age` ago (in a
    /// shared directory another replica may be about to record them).
    pub fn sweep_orphans_older_than(
        &self,
        traces: &std::collections::HashSet<Uuid>,
        results: &std::collections::HashSet<Uuid>,
        age: std::time::Duration,
    ) -> io::Result<usize> {
        let mut removed = 0;
        for (dir, keep) in [("traces", traces), ("results", results)] {
            for entry in fs::read_dir(self.root.join(dir))? {
                let entry = entry?;
                if is_younger(&entry, age) {
                    continue;
                }
                let path = entry.path();
                // `<id>.f64`, or `<id>.<k>.f64` for a further channel of trace `<id>`.
                let id = path
                    .file_stem()
                    .and_then(|s| s.to_str())
                    .and_then(|s| Uuid::parse_str(s.split('.').next().unwrap_or(s)).ok());
                if id.is_none_or(|id| !keep.contains(&id)) {
                    self.remove(&path)?;
                    removed += 1;
                }
            }
        }
        Ok(removed)
    }
}

/// Whether a directory entry was modified less than `age` ago (never, for a zero age).
fn is_younger(entry: &fs::DirEntry, age: std::time::Duration) -> bool {
    !age.is_zero()
        && entry
            .metadata()
            .and_then(|m| m.modified())
            .is_ok_and(|t| t.elapsed().is_ok_and(|e| e < age))
}

/// Creates `path` (which must not exist), writes the samples, fsyncs it.
fn write_new(path: &Path, samples: &[f64]) -> io::Result<Written> {
    let mut file = OpenOptions::new().write(true).create_new(true).open(path)?;
    let mut hasher = Sha256::new();
    let mut buf = Vec::with_capacity(BUF_BYTES);
    for chunk in samples.chunks(BUF_BYTES / 8) {
        buf.clear();
        for x in chunk {
            buf.extend_from_slice(&x.to_le_bytes());
        }
        hasher.update(&buf);
        file.write_all(&buf)?;
    }
    file.sync_all()?;
    Ok(Written {
        checksum_sha256: hex(&hasher.finalize()),
        bytes: samples.len() as u64 * SAMPLE_BYTES,
    })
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
    use super::*;

    #[test]
    fn sha256_of_abc_is_the_fips_180_example() {
        // FIPS 180-4 / NIST example: SHA-256("abc").
        assert_eq!(
            hex(&Sha256::digest(b"abc")),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn write_then_read_round_trips_and_detects_corruption() {
        let dir = std::env::temp_dir().join(format!("driftlab-files-{}", std::process::id()));
        let files = SampleFiles::open(&dir).expect("open");
        let samples: Vec<f64> = (0..300_000).map(|i| (i as f64).sin() * 1e3).collect();
        let path = files.trace_path(Uuid::now_v7());
        let written = files.write(&path, &samples).expect("write");
        assert_eq!(written.bytes, 2_400_000);
        assert_eq!(
            SampleFiles::checksum(&path).expect("sum"),
            written.checksum_sha256
        );
        let back = files.read(&path, &written.checksum_sha256).expect("read");
        assert_eq!(back, samples);
        // Flip one byte: the read must refuse it.
        let mut raw = fs::read(&path).expect("raw");
        raw[12345] ^= 1;
        fs::write(&path, raw).expect("rewrite");
        assert!(matches!(
            files.read(&path, &written.checksum_sha256),
            Err(FileError::Checksum { .. })
        ));
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_sweep_keeps_the_channel_files_of_known_traces() {
        let dir = std::env::temp_dir().join(format!("driftlab-sweep-{}", std::process::id()));
        let files = SampleFiles::open(&dir).expect("open");
        let (kept, orphan) = (Uuid::now_v7(), Uuid::now_v7());
        for id in [kept, orphan] {
            for idx in [0, 1, 2] {
                let path = SampleFiles::channel_path(&files.trace_path(id), idx);
                files.write(&path, &[1.0]).expect("write");
            }
        }
        assert_eq!(
            SampleFiles::channel_path(&files.trace_path(kept), 0),
            files.trace_path(kept)
        );
        let keep = std::collections::HashSet::from([kept]);
        let removed = files
            .sweep_orphans(&keep, &std::collections::HashSet::new())
            .expect("sweep");
        assert_eq!(removed, 3);
        for idx in [0, 1, 2] {
            assert!(SampleFiles::channel_path(&files.trace_path(kept), idx).exists());
            assert!(!SampleFiles::channel_path(&files.trace_path(orphan), idx).exists());
        }
        let _ = fs::remove_dir_all(&dir);
    }
}
