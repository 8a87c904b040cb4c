//! `fleet-sim fleet`: B bikes and R riders through a real fleetd's REST API,
//! day after day, in simulated time.
//!
//! Contract: `fleet-sim fleet --bikes N --days D --rides-per-day 3 --seed S
//! [--soc-start 0.6] [--assist ems|conventional] [--out DIR] --json` prints
//! one JSON object with `rides`, `lock_reports_applied` (counted by fleetd:
//! the riders' profile updates), `rides_per_bike_per_day`, `bikes_below_5pct`,
//! `bikes_below_20pct`, `bikes_ever_below_5pct`, `fleet_mean_soc_start`,
//! `fleet_mean_soc_end`, `soc_min`, `wall_s` and more. By default fleetd runs
//! in-process on a temporary SQLite file; `--server URL --operator-token T`
//! drives an external one started with `CLOCK=manual`.

mod api;
mod city;
mod server;
mod sim;

use crate::plot;
use anyhow::{Context, Result};
use bike_agent::session::Assist;
use clap::{Args, ValueEnum};
use serde_json::json;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

pub use sim::FleetConfig;

/// Controller on the fleet's bikes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum AssistArg {
    /// The charge-sustaining EMS.
    Ems,
    /// A plain assist that does not sustain charge.
    Conventional,
}

/// Arguments of `fleet-sim fleet`.
#[derive(Debug, Args)]
pub struct FleetArgs {
    /// Bikes in the fleet.
    #[arg(long, default_value_t = 100)]
    pub bikes: usize,
    /// Simulated days.
    #[arg(long, default_value_t = 14)]
    pub days: u32,
    /// ν: demand in rides per bike per day.
    #[arg(long, default_value_t = 3.0)]
    pub rides_per_day: f64,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// SoC of every bike at the start.
    #[arg(long, default_value_t = 0.6)]
    pub soc_start: f64,
    /// Controller on the bikes.
    #[arg(long, value_enum, default_value = "ems")]
    pub assist: AssistArg,
    /// Riders (default 1.5 per bike).
    #[arg(long)]
    pub riders: Option<usize>,
    /// Share of riders taking the bike fleetd recommends (the rest take the nearest).
    #[arg(long, default_value_t = 0.8)]
    pub recommended_share: f64,
    /// Plant rate of the rides, Hz.
    #[arg(long, default_value_t = 10.0)]
    pub rate_hz: f64,
    /// An external fleetd (started with CLOCK=manual).
    #[arg(long, requires = "operator_token")]
    pub server: Option<String>,
    /// Operator token of the external fleetd.
    #[arg(long, env = "FLEET_OPERATOR_TOKEN", hide_env_values = true)]
    pub operator_token: Option<String>,
    /// Directory for the report (JSON) and plots (SVG).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Run `fleet-sim fleet`.
pub fn run(args: &FleetArgs) -> Result<()> {
    anyhow::ensure!(
        (0.0..=1.0).contains(&args.recommended_share),
        "--recommended-share must be a fraction in 0..1"
    );
    anyhow::ensure!(
        args.rate_hz.is_finite() && (1.0..=1000.0).contains(&args.rate_hz),
        "--rate-hz must be in 1..1000"
    );
    let cfg = FleetConfig {
        bikes: args.bikes,
        days: args.days,
        rides_per_day: args.rides_per_day,
        seed: args.seed,
        soc_start: args.soc_start,
        assist: match args.assist {
            AssistArg::Ems => Assist::Ems,
            AssistArg::Conventional => Assist::Conventional,
        },
        rate_hz: args.rate_hz,
        riders: args.riders,
        recommended_share: args.recommended_share,
        idle_report_h: 6.0,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let report = runtime.block_on(run_async(&cfg, args))?;
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir)?;
        std::fs::write(dir.join("fleet.json"), serde_json::to_vec_pretty(&report)?)?;
    }
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    if args.json {
        serde_json::to_writer(&mut out, &report)?;
        writeln!(out)?;
    } else {
        writeln!(
            out,
            "{} bikes x {} days, assist {}: {} rides ({:.2} per bike per day), {} reports applied\n\
             fleet mean SoC {:.3} -> {:.3}, min {:.3}; below 5 %: {} now, {} ever; below 20 %: {}\n\
             {} requests unserved, {} errors; {:.1} s wall, {:.0} rides/s",
            cfg.bikes,
            cfg.days,
            report["assist"].as_str().unwrap_or(""),
            report["rides"],
            report["rides_per_bike_per_day"].as_f64().unwrap_or(0.0),
            report["lock_reports_applied"],
            report["fleet_mean_soc_start"].as_f64().unwrap_or(0.0),
            report["fleet_mean_soc_end"].as_f64().unwrap_or(0.0),
            report["soc_min"].as_f64().unwrap_or(0.0),
            report["bikes_below_5pct"],
            report["bikes_ever_below_5pct"],
            report["bikes_below_20pct"],
            report["unserved_requests"],
            report["errors"],
            report["wall_s"].as_f64().unwrap_or(0.0),
            report["rides_per_second"].as_f64().unwrap_or(0.0),
        )?;
    }
    Ok(())
}

async fn run_async(cfg: &FleetConfig, args: &FleetArgs) -> Result<serde_json::Value> {
    let started = Instant::now();
    let server = match (&args.server, &args.operator_token) {
        (Some(url), Some(token)) => server::Server::external(url, token),
        _ => server::Server::in_process(&[]).await?,
    };
    let outboxes = tempfile::tempdir().context("outbox directory")?;
    let sim = sim::FleetSim::setup(
        cfg,
        &server.base_url,
        &server.operator_token,
        outboxes.path(),
    )
    .await?;
    let rider_ids = sim.rider_ids();
    let (api, operator) = sim.api();
    let setup_s = started.elapsed().as_secs_f64();
    let ran = Instant::now();
    let outcome = sim.run().await?;
    let run_s = ran.elapsed().as_secs_f64();
    let applied = sim::FleetSim::profile_updates(&api, &operator, &rider_ids).await?;
    let metrics = api
        .get(&operator, "/metrics")
        .await
        .map(|v| v.as_str().unwrap_or_default().to_string())
        .unwrap_or_default();
    let server_errors: u64 = metrics
        .lines()
        .filter(|l| l.starts_with("fleetd_http_requests_total") && l.contains("status=\"5"))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<u64>().ok())
        .sum();
    let rentals_completed: u64 = metrics
        .lines()
        .find(|l| l.starts_with("fleetd_rentals{state=\"completed\"}"))
        .and_then(|l| l.rsplit(' ').next()?.parse().ok())
        .unwrap_or(0);
    server.shutdown().await?;
    let n = outcome.final_soc.len() as f64;
    let mean_end = outcome.final_soc.iter().sum::<f64>() / n;
    let soc_min = outcome.min_soc.iter().copied().fold(1.0, f64::min);
    let report = json!({
        "bikes": cfg.bikes,
        "days": cfg.days,
        "riders": rider_ids.len(),
        "assist": match cfg.assist { Assist::Ems => "ems", Assist::Conventional => "conventional" },
        "seed": cfg.seed,
        "rides": outcome.rides,
        "lock_reports_applied": applied,
        "rentals_completed": rentals_completed,
        "lock_reports_pending": outcome.pending_reports,
        "rides_per_bike_per_day": outcome.rides as f64 / (n * cfg.days as f64),
        "unserved_requests": outcome.unserved,
        "reservation_conflicts": outcome.reservation_conflicts,
        "errors": outcome.errors,
        "server_5xx": server_errors,
        "bikes_below_5pct": outcome.final_soc.iter().filter(|s| **s < 0.05).count(),
        "bikes_below_20pct": outcome.final_soc.iter().filter(|s| **s < 0.20).count(),
        "bikes_ever_below_5pct": outcome.min_soc.iter().filter(|s| **s < 0.05).count(),
        "fleet_mean_soc_start": cfg.soc_start,
        "fleet_mean_soc_end": mean_end,
        "soc_min": soc_min,
        "hourly_mean_soc": outcome.hourly_mean_soc,
        "final_soc": outcome.final_soc,
        "setup_s": setup_s,
        "wall_s": started.elapsed().as_secs_f64(),
        "rides_per_second": outcome.rides as f64 / run_s.max(1e-9),
    });
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir)?;
        let hours: Vec<f64> = (0..outcome.hourly_mean_soc.len())
            .map(|h| h as f64 / 24.0)
            .collect();
        let pct: Vec<f64> = outcome.hourly_mean_soc.iter().map(|s| s * 100.0).collect();
        plot::time_series(
            &dir.join("fleet_soc.svg"),
            "Fleet mean state of charge",
            &hours,
            "time [days]",
            &[plot::Panel {
                y_label: "mean SoC [%]",
                series: vec![("fleet mean", &pct)],
            }],
        )?;
    }
    Ok(report)
}
