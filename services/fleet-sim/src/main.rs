//! fleet-sim: simulated rides, the papers' experiments and whole fleets.
//!
//! Every subcommand prints exactly one JSON object on stdout with `--json`
//! (a short human summary otherwise); logs and progress go to stderr.
//! `main` only parses arguments and dispatches.

mod ems_cmd;
mod fleet;
mod plan_cmd;
mod plot;
mod ride_cmd;
mod series_cmd;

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
    /// Profiling over successive rentals (CS Fig. 13).
    Rentals(ems_cmd::RentalsArgs),
    /// Muscular vs EMS bike on the same trips (CS Fig. 16).
    Effort(ems_cmd::EffortArgs),
    /// One bike over many days: charge sustenance.
    Days(ems_cmd::DaysArgs),
    /// A steep trip with and without adaptive profiling (CS Figs. 14-15).
    Steep(ems_cmd::SteepArgs),
    /// Derive the default profiles of new riders from simulated rides.
    EmsProfiles(ems_cmd::ProfilesArgs),
    /// Plan the minimum-energy control of a ride along an elevation profile.
    Plan(plan_cmd::PlanArgs),
    /// Series-hybrid e-bike: π_1, π_2, π_s and π_b on a synthetic track (series paper, Tables 3-7).
    Series(series_cmd::SeriesArgs),
    /// A whole fleet through a real fleetd, in simulated time.
    Fleet(fleet::FleetArgs),
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Ride(args) => ride_cmd::run(&args),
        Command::Rentals(a) => ems_cmd::run_rentals(&a),
        Command::Effort(a) => ems_cmd::run_effort(&a),
        Command::Days(a) => ems_cmd::run_days(&a),
        Command::Steep(a) => ems_cmd::run_steep(&a),
        Command::EmsProfiles(a) => ems_cmd::run_profiles(&a),
        Command::Plan(a) => plan_cmd::run(a),
        Command::Series(a) => series_cmd::run(&a),
        Command::Fleet(a) => fleet::run(&a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fleet-sim: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
