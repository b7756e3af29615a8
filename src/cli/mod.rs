//! The `driftlab` command line: `serve` (the default), `analyze`, `simulate`.
//!
//! Each subcommand lives in its own file and returns a process exit code; errors are printed
//! as one line on stderr (`driftlab: <message>`) and give a non-zero exit.

use clap::{Parser, Subcommand};

pub mod analyze;
pub mod input;
pub mod replicate;
pub mod serve;
pub mod simulate;
pub mod stream;

/// Drift modelling and Kalman compensation for optical-tweezer traces.
#[derive(Debug, Parser)]
#[command(name = "driftlab", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Serve the HTTP API, the live stream and the dashboard (the default with no arguments).
    Serve(Box<serve::ServeArgs>),
    /// Analyse one trace file: preprocessing, identification, Kalman compensation, Allan
    /// deviation; prints the JSON report on stdout.
    Analyze(Box<analyze::AnalyzeArgs>),
    /// Write a seeded synthetic trace (the paper-like preset, a physical bead, or an ARMA).
    Simulate(Box<simulate::SimulateArgs>),
    /// Run the paper's procedure on simulated data and write docs/paper-replication.md.
    Replicate(replicate::ReplicateArgs),
    /// Stream a trace file to a running server's /v1/stream and write the compensated output.
    Stream(Box<stream::StreamArgs>),
}

/// Runs the command line and returns the process exit code.
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(err) if !err.use_stderr() => {
            // --help and --version are rendered by clap and exit 0.
            let _ = err.print();
            return 0;
        }
        Err(err) => {
            // A usage error is one line like every other error, with a pointer to --help.
            let rendered = err.render().to_string();
            let first = rendered.lines().next().unwrap_or("invalid arguments");
            let message = first.strip_prefix("error: ").unwrap_or(first);
            eprintln!("driftlab: {message} (see driftlab --help)");
            return 2;
        }
    };
    match cli.command {
        Some(Command::Serve(args)) => serve::run(*args),
        Some(Command::Analyze(args)) => analyze::run(*args),
        Some(Command::Simulate(args)) => simulate::run(*args),
        Some(Command::Replicate(args)) => replicate::run(args),
        Some(Command::Stream(args)) => stream::run(*args),
        None => serve::run(serve::ServeArgs::default()),
    }
}

/// Prints a one-line error for the user and returns the exit code for it.
pub fn fail(message: impl std::fmt::Display) -> i32 {
    eprintln!("driftlab: {message}");
    1
}
