//! The service guide's quick start works as written: `docs/service.md`'s first command is the
//! binary with no arguments (what `cargo run --release` runs), and every `sh` block with a
//! `curl` is run, in order, by bash against it, from a directory that looks like the
//! repository root. The README's `curl` examples are run the same way.
//! If port 8080 is taken on this machine, the server runs on a free port and the examples'
//! URL is rewritten to it (the only change).

use crate::service_support as support;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

use support::*;

const GUIDE: &str = "docs/service.md";
const DOC_URL: &str = "http://127.0.0.1:8080";

/// The fenced `sh` blocks of a markdown file.
fn sh_blocks(markdown: &str) -> Vec<String> {
    let mut blocks = Vec::new();
    let mut current: Option<String> = None;
    for line in markdown.lines() {
        match (&mut current, line.trim_start().strip_prefix("```")) {
            (None, Some(info)) if info.trim() == "sh" => current = Some(String::new()),
            (Some(_), Some(_)) => blocks.extend(current.take()),
            (Some(block), None) => {
                block.push_str(line);
                block.push('\n');
            }
            _ => {}
        }
    }
    blocks
}

/// Starts the binary in `cwd` with `args`; returns the child and its URL, or `None` if it
/// exited (port taken).
fn serve(cwd: &Path, args: &[&str]) -> Option<(std::process::Child, String)> {
    let mut cmd = Command::new(binary());
    cmd.args(args)
        .current_dir(cwd)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null());
    for (k, _) in std::env::vars() {
        if k.starts_with("DRIFTLAB_") {
            cmd.env_remove(k);
        }
    }
    let mut child = cmd.spawn().expect("spawn");
    let mut line = String::new();
    let mut out = BufReader::new(child.stdout.take().expect("stdout"));
    if out.read_line(&mut line).unwrap_or(0) == 0 {
        let _ = child.wait();
        return None;
    }
    let Some((_, url)) = line.trim().rsplit_once("listening on ") else {
        let _ = child.kill();
        let _ = child.wait();
        return None;
    };
    let url = url.to_string();
    std::thread::spawn(move || {
        let mut sink = String::new();
        while out.read_line(&mut sink).map(|n| n > 0).unwrap_or(false) {
            sink.clear();
        }
    });
    Some((child, url))
}

/// Runs every `sh` block of `guide` that has a `curl`, in order, in one bash script against a
/// fresh server; returns the directory it ran in, or `None` when the guide has no such block.
fn run_curl_examples(guide: &str) -> Option<std::path::PathBuf> {
    let text = std::fs::read_to_string(guide).ok()?;
    let script: Vec<String> = sh_blocks(&text)
        .into_iter()
        .filter(|b| b.contains("curl"))
        .collect();
    if script.is_empty() {
        return None;
    }
    // A directory that looks like the repository root to the examples.
    let cwd = temp_dir("docs");
    let repo = std::env::current_dir().expect("cwd");
    std::os::unix::fs::symlink(repo.join("tests"), cwd.join("tests")).expect("symlink");

    let (mut child, url) = serve(&cwd, &[])
        .or_else(|| {
            eprintln!("port 8080 is taken here; serving {guide}'s examples on a free port");
            serve(&cwd, &["serve", "--port", "0"])
        })
        .expect("driftlab starts");
    let mut text = String::from("set -euo pipefail\n");
    for block in &script {
        text.push_str(&block.replace(DOC_URL, &url));
    }
    let out = Command::new("bash")
        .arg("-c")
        .arg(&text)
        .current_dir(&cwd)
        .output()
        .expect("bash");
    let _ = child.kill();
    let _ = child.wait();
    assert!(
        out.status.success(),
        "{guide}'s examples failed:\n{}\n--- stderr:\n{}",
        text,
        String::from_utf8_lossy(&out.stderr)
    );
    // With no arguments the data went to ./driftlab-data.
    assert!(cwd.join("driftlab-data/driftlab.sqlite").exists());
    Some(cwd)
}

/// `name` in `cwd` is a report of the reference trace (20 000 samples).
fn assert_report(cwd: &Path, name: &str) {
    let bytes = std::fs::read(cwd.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    let report: serde_json::Value =
        serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("{name} is not JSON: {e}"));
    assert_eq!(report["trace"]["samples"], 20_000, "{name}: {report}");
    assert!(report["identification"]["selected"].is_string(), "{name}");
}

/// The compensated samples of a CSV written by driftlab (its last column).
fn csv_values(csv: &str) -> Vec<f64> {
    csv.lines()
        .filter(|l| !l.starts_with('#'))
        .skip(1)
        .filter_map(|l| l.rsplit(',').next()?.trim().parse::<f64>().ok())
        .collect()
}

/// `name` in `cwd` is the compensated reference trace (column `z_nm`) as CSV: the header
/// `t_s,z_nm`, then 20 000 rows.
fn assert_corrected_csv(cwd: &Path, name: &str) {
    let csv = std::fs::read_to_string(cwd.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    let header = csv.lines().find(|l| !l.starts_with('#'));
    assert_eq!(
        header,
        Some("t_s,z_nm"),
        "{name}: the analysed channel and a time column"
    );
    assert_eq!(csv_values(&csv).len(), 20_000, "{name}");
}

#[test]
fn the_service_guide_works_as_written() {
    let guide = std::fs::read_to_string(GUIDE).expect("docs/service.md");
    assert_eq!(
        sh_blocks(&guide).first().map(|b| b.trim()),
        Some("cargo run --release"),
        "the guide starts with the one command that starts the server"
    );
    let cwd = run_curl_examples(GUIDE).expect("the guide has curl examples");
    assert_report(&cwd, "report.json");
    assert_corrected_csv(&cwd, "corrected.csv");
    let npy = std::fs::read(cwd.join("corrected.npy")).expect("corrected.npy");
    assert_eq!(&npy[..6], b"\x93NUMPY");
    let _ = std::fs::remove_dir_all(&cwd);
}

#[test]
fn the_readme_curl_examples_work_as_written() {
    let cwd = run_curl_examples("README.md").expect("the README has curl examples");
    assert_report(&cwd, "report.json");
    assert_report(&cwd, "analyzed.json");
    assert_corrected_csv(&cwd, "corrected.csv");
    let raw = std::fs::read(cwd.join("corrected.f64")).expect("corrected.f64");
    assert_eq!(raw.len(), 20_000 * 8, "raw f64 samples");
    let csv = std::fs::read_to_string(cwd.join("corrected.csv")).expect("corrected.csv");
    let from_csv = csv_values(&csv);
    let from_raw = parse_f64(&raw);
    let worst = from_csv
        .iter()
        .zip(&from_raw)
        .map(|(a, b)| (a - b).abs() / b.abs().max(1e-300))
        .fold(0.0, f64::max);
    assert!(
        worst <= 1e-12,
        "CSV and f64 downloads differ by {worst:e} (relative)"
    );
    let _ = std::fs::remove_dir_all(&cwd);
}
