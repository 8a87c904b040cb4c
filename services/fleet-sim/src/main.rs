//! fleet-sim: simulated rides, the papers' experiments and whole fleets.
//!
//! Every subcommand prints exactly one JSON object on stdout with `--json`
//! (a short human summary otherwise); logs and progress go to stderr.
//! `main` only parses arguments and dispatches.

mod plot;
mod ride_cmd;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Simulated riders and bikes for the sustain fleet.
#[derive(Debug, Parser)]
#[command(name = "fleet-sim", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Simulate one ride: trip generator, cyclist, plant and motor controller.
    Ride(ride_cmd::RideArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Ride(args) => ride_cmd::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fleet-sim: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
