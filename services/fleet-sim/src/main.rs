//! fleet-sim: single rides, the papers' experiments and whole fleets.

mod plan_cmd;

use clap::{Parser, Subcommand};

/// Simulated riders and bikes.
#[derive(Debug, Parser)]
#[command(name = "fleet-sim", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Plan the minimum-energy control of a ride along an elevation profile.
    Plan(plan_cmd::PlanArgs),
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Plan(args) => plan_cmd::run(args),
    }
}
