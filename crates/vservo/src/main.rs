//! `vservo`: image-based visual servoing with phase-only correlation.
//!
//! One binary with subcommands; each lives in its own module under `cmd/`.

mod cmd;

use clap::{Parser, Subcommand};

/// Image-based visual servoing that makes a robot follow a teaching video.
#[derive(Debug, Parser)]
#[command(name = "vservo", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Register a current image against a key image (phase-only correlation).
    Register(cmd::register::Args),
    /// Time the registration stages on this machine.
    Bench(cmd::bench::Args),
    /// Run one of the paper's simulations.
    Sim(cmd::sim::Args),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Register(args) => cmd::register::run(args),
        Command::Bench(args) => cmd::bench::run(args),
        Command::Sim(args) => cmd::sim::run(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("vservo: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
