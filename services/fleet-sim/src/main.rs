//! fleet-sim: single rides, the papers' experiments and whole fleets.

mod ems_cmd;

use clap::{Parser, Subcommand};

/// Command line of fleet-sim.
#[derive(Parser, Debug)]
#[command(name = "fleet-sim", about = "Simulated riders and bikes")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Profiling over successive rentals (CS Fig. 13).
    Rentals(ems_cmd::RentalsArgs),
    /// Muscular vs EMS bike on the same trips (CS Fig. 16).
    Effort(ems_cmd::EffortArgs),
    /// One bike over many days: charge sustenance.
    Days(ems_cmd::DaysArgs),
    /// A steep trip with and without adaptive profiling (CS Figs. 14-15).
    Steep(ems_cmd::SteepArgs),
    /// One ride on the EMS bike (the EMS side of `ride --assist ems`).
    RideEms(ems_cmd::RideEmsArgs),
    /// Derive the default profiles of new riders from simulated rides.
    EmsProfiles(ems_cmd::ProfilesArgs),
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Rentals(a) => ems_cmd::run_rentals(&a),
        Command::Effort(a) => ems_cmd::run_effort(&a),
        Command::Days(a) => ems_cmd::run_days(&a),
        Command::Steep(a) => ems_cmd::run_steep(&a),
        Command::EmsProfiles(a) => ems_cmd::run_profiles(&a),
        Command::RideEms(a) => ems_cmd::run_ride_ems(&a),
    }
}
