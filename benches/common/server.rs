//! A `driftlab serve` child process for the benches that measure the service over loopback:
//! started on a free port in its own data directory, killed when dropped, and its memory read
//! from `/proc/<pid>/status` (Linux; NaN elsewhere).

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};

/// A running server: the child and its `host:port`.
pub struct Server {
    pub child: Child,
    pub addr: String,
}

impl Server {
    /// `driftlab serve --port 0 --log-level warn --data-dir DIR` plus `extra` arguments, once it
    /// prints its listening line.
    pub fn start(dir: &Path, extra: &[&str]) -> Server {
        let mut child = Command::new(env!("CARGO_BIN_EXE_driftlab"))
            .args(["serve", "--port", "0", "--log-level", "warn"])
            .args(extra)
            .arg("--data-dir")
            .arg(dir)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn driftlab");
        let mut reader = BufReader::new(child.stdout.take().expect("stdout"));
        let mut line = String::new();
        reader.read_line(&mut line).expect("listening line");
        let addr = line
            .trim()
            .rsplit_once("listening on http://")
            .expect("listening")
            .1
            .to_string();
        // Keep draining stdout so the child never blocks on a full pipe.
        std::thread::spawn(move || {
            let mut sink = String::new();
            while reader.read_line(&mut sink).map(|n| n > 0).unwrap_or(false) {
                sink.clear();
            }
        });
        Server { child, addr }
    }

    /// `http://host:port`.
    pub fn base(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// A memory field of the child's `/proc/<pid>/status` in MB (`"VmRSS:"`, `"VmHWM:"`).
    pub fn status_mb(&self, field: &str) -> f64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id()))
            .unwrap_or_default();
        status
            .lines()
            .find_map(|l| l.strip_prefix(field))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
            .map_or(f64::NAN, |kb| kb / 1024.0)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
