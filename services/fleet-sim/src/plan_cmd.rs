//! `fleet-sim plan`: the minimum-energy ride planner of ems-core on the command line.
//!
//! Reads an elevation profile (CSV `s_m,z_m` or GPX with `<ele>`), plans the voltage
//! that covers `v̄·T` in `T` seconds with the least battery energy, and prints one JSON
//! object on stdout (`--json`) or a short summary. Logs go to stderr. Every refusal
//! (unreadable file, bad profile, infeasible speed) exits non-zero with a message.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use ems_core::plan::{self, BikeKind, profile};

/// Arguments of `fleet-sim plan`.
#[derive(Debug, Args)]
pub struct PlanArgs {
    /// Elevation profile: CSV with columns `s_m,z_m`, or GPX with elevations.
    #[arg(long)]
    pub profile: PathBuf,
    /// Time budget T, s.
    #[arg(long)]
    pub duration_s: f64,
    /// Minimum average speed v̄, km/h (the ride covers at least v̄·T).
    #[arg(long)]
    pub min_avg_speed_kmh: f64,
    /// Also compute the exact optimum and the best constant voltage.
    #[arg(long)]
    pub exact: bool,
    /// Which bike: `paper` (A* paper, Tables 1–2) or `fleet`.
    #[arg(long, default_value = "paper", value_parser = parse_bike)]
    pub bike: BikeKind,
    /// A* time step Δt, s (default 2 s).
    #[arg(long)]
    pub dt_s: Option<f64>,
    /// Print the plan as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

fn parse_bike(s: &str) -> Result<BikeKind, String> {
    match s {
        "paper" => Ok(BikeKind::Paper),
        "fleet" => Ok(BikeKind::Fleet),
        other => Err(format!(
            "unknown bike `{other}` (expected `paper` or `fleet`)"
        )),
    }
}

/// Run the command.
pub fn run(args: PlanArgs) -> Result<()> {
    let meta = std::fs::metadata(&args.profile)
        .with_context(|| format!("cannot read profile {}", args.profile.display()))?;
    if meta.len() as usize > profile::MAX_TEXT_BYTES {
        bail!(
            "profile {} is {} bytes, more than the {} accepted",
            args.profile.display(),
            meta.len(),
            profile::MAX_TEXT_BYTES
        );
    }
    let text = std::fs::read_to_string(&args.profile)
        .with_context(|| format!("cannot read profile {}", args.profile.display()))?;
    let route = profile::parse_profile(&text)
        .map_err(plan::PlanError::from)
        .with_context(|| format!("profile {}", args.profile.display()))?;
    let model = plan::bike_model(args.bike);
    let mut settings = plan::default_settings(&model);
    if let Some(dt) = args.dt_s {
        if !(dt.is_finite() && dt > 0.0) {
            bail!("--dt-s must be a positive number of seconds, got {dt}");
        }
        settings.dt_s = dt;
    }
    eprintln!(
        "planning {:.0} m of a {:.0} m profile in {} s (dt {} s, bike {:?})",
        args.min_avg_speed_kmh / 3.6 * args.duration_s,
        route.length_m(),
        args.duration_s,
        settings.dt_s,
        args.bike
    );
    let t0 = Instant::now();
    let mut report = plan::plan_profile(
        &model,
        &route,
        args.duration_s,
        args.min_avg_speed_kmh,
        &settings,
        args.exact,
    )?;
    report.bike = args.bike;
    let elapsed_ms = t0.elapsed().as_secs_f64() * 1e3;
    eprintln!(
        "done in {elapsed_ms:.0} ms: {:.4} Wh, {} nodes expanded",
        report.energy_wh, report.nodes_expanded
    );
    if args.json {
        let mut v = serde_json::to_value(&report)?;
        v["elapsed_ms"] = serde_json::json!(elapsed_ms);
        println!("{}", serde_json::to_string(&v)?);
    } else {
        println!(
            "energy {:.4} Wh over {:.1} m at {:.2} km/h ({} nodes expanded)",
            report.energy_wh, report.distance_m, report.avg_speed_kmh, report.nodes_expanded
        );
        if let (Some(e), Some(c)) = (report.exact_energy_wh, report.constant_energy_wh) {
            println!("exact optimum {e:.4} Wh, best constant voltage {c:.4} Wh");
        }
    }
    Ok(())
}
