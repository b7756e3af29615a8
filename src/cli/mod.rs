//! The `driftlab` command line: `serve` (the default), `analyze`, `simulate`.
//!
//! Each subcommand lives in its own file and returns a process exit code; errors are printed
//! as one line on stderr (`driftlab: <message>`) and give a non-zero exit.

use clap::{Parser, Subcommand};

pub mod serve;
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
    Serve(serve::ServeArgs),
}

/// Runs the command line and returns the process exit code.
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(err) => {
            // clap renders help and version as "errors" that should exit 0.
            let code = if err.use_stderr() { 2 } else { 0 };
            let _ = err.print();
            return code;
        }
    };
    match cli.command {
        Some(Command::Serve(args)) => serve::run(args),
        None => serve::run(serve::ServeArgs::default()),
    }
}

/// Prints a one-line error for the user and returns the exit code for it.
pub fn fail(message: impl std::fmt::Display) -> i32 {
    eprintln!("driftlab: {message}");
    1
}
