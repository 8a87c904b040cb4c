//! `fleet-sim fleet`: B bikes and R riders through a real fleetd's REST API,
//! day after day, in simulated time.
//!
//! Contract: `fleet-sim fleet --bikes N --days D --rides-per-day 3 --seed S
//! [--soc-start 0.6] [--assist ems|conventional] [--series-share F]
//! [--out DIR] --json` prints one JSON object with `rides`,
//! `rentals_completed` (counted by fleetd), `lock_reports_applied` (counted
//! by fleetd: the riders' profile updates, which only a parallel bike's ψ
//! makes), `rides_per_bike_per_day`, `bikes_below_5pct`, `bikes_below_20pct`,
//! `bikes_ever_below_5pct`, `fleet_mean_soc_start`, `fleet_mean_soc_end`,
//! `soc_min`, `by_bike_type` (`parallel` and `series`, each with `bikes`,
//! `rides` and the SoC figures above), `wall_s` and more. A share F of the
//! bikes (rounded, spread evenly) are series-hybrid bikes ([`bikes`]),
//! registered, ridden and locked as such; F = 0 (the default) is the
//! all-parallel fleet, the same run for a seed as before F existed. By
//! default fleetd runs in-process on a temporary SQLite file; `--server URL
//! --operator-token T` drives an external one started with `CLOCK=manual`.

mod api;
mod bikes;
mod city;
mod cores;
mod link;
mod open_files;
mod outage;
mod physics;
mod server;
mod sim;

use crate::plot;
use anyhow::{Context, Result};
use bike_agent::client::BikeType;
use bike_agent::outbox::Durability;
use bike_agent::session::Assist;
use bikes::ByType;
use clap::{Args, ValueEnum};
use serde::Serialize;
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
    /// Share of the bikes that are series-hybrid (chainless) bikes, 0..=1:
    /// rounded to whole bikes and spread evenly over the fleet.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub series_share: f64,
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
    /// Worker threads for the ride physics (default: one per core, the one
    /// on the event loop's core under SCHED_IDLE; see `fleet::cores`). The
    /// results do not depend on it, only the wall time does.
    #[arg(long)]
    pub threads: Option<usize>,
    /// K of fleetd's per-bike correction (its `SOC_CORRECTION_GAIN`; 0
    /// turns the correction off). In-process fleetd only.
    #[arg(long, conflicts_with = "server")]
    pub soc_correction_gain: Option<f64>,
    /// Metres of walking a fully needy bike is worth in fleetd's nearby
    /// ranking (its `NEARBY_NEED_BONUS_M`; 0 ranks by distance alone).
    /// In-process fleetd only.
    #[arg(long, conflicts_with = "server")]
    pub nearby_need_bonus_m: Option<f64>,
    /// Fault injection: fleetd becomes unreachable at this simulated hour.
    #[arg(long, hide = true, requires = "outage_h")]
    pub outage_at_h: Option<f64>,
    /// Fault injection: for this many simulated hours.
    #[arg(long, hide = true, requires = "outage_at_h")]
    pub outage_h: Option<f64>,
    /// Real seconds a failing call is retried before the simulation treats
    /// fleetd as unreachable and retries later in simulated time.
    #[arg(long, hide = true, default_value_t = 30.0)]
    pub retry_for_s: f64,
    /// Real seconds a call that must succeed (registration, the steps of a
    /// ride under way, the final counts) is retried before the run fails.
    /// Tests that take fleetd away for good shorten it.
    #[arg(long, hide = true, default_value_t = link::HARD_BUDGET.as_secs_f64())]
    pub hard_retry_for_s: f64,
    /// fsync the simulated bikes' outboxes as a real bike does. Off by
    /// default: the outboxes live in a temporary directory of this process,
    /// whose crash is the only "power cut" they can meet, and an fsync per
    /// ride costs about a tenth of the run's wall time (docs/BENCHMARKS.md).
    #[arg(long)]
    pub outbox_fsync: bool,
    /// Directory for the report (JSON) and plots (SVG).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Run `fleet-sim fleet`.
pub fn run(args: &FleetArgs) -> Result<()> {
    // NaN is outside every range, so it is refused here too.
    anyhow::ensure!(
        (0.0..=1.0).contains(&args.series_share),
        "--series-share must be a fraction in [0, 1], got {}",
        args.series_share
    );
    anyhow::ensure!(
        (0.0..=1.0).contains(&args.recommended_share),
        "--recommended-share must be a fraction in 0..1"
    );
    anyhow::ensure!(
        args.rate_hz.is_finite() && (1.0..=1000.0).contains(&args.rate_hz),
        "--rate-hz must be in 1..1000"
    );
    // Before anything is opened: every bike holds its outbox open all run.
    open_files::ensure_for(args.bikes)?;
    // Before fleetd starts, so its SQLite threads share the loop's core.
    let cores = cores::Cores::pin_event_loop();
    let cfg = FleetConfig {
        bikes: args.bikes,
        days: args.days,
        rides_per_day: args.rides_per_day,
        seed: args.seed,
        soc_start: args.soc_start,
        series_share: args.series_share,
        assist: match args.assist {
            AssistArg::Ems => Assist::Ems,
            AssistArg::Conventional => Assist::Conventional,
        },
        rate_hz: args.rate_hz,
        riders: args.riders,
        recommended_share: args.recommended_share,
        idle_report_h: 6.0,
        outbox: if args.outbox_fsync {
            Durability::PowerCut
        } else {
            Durability::ProcessCrash
        },
        threads: args.threads.unwrap_or_else(|| cores.default_workers()),
        cores,
        retry_for: std::time::Duration::try_from_secs_f64(args.retry_for_s)
            .context("--retry-for-s must be a number of seconds")?,
        hard_retry_for: std::time::Duration::try_from_secs_f64(args.hard_retry_for_s)
            .context("--hard-retry-for-s must be a number of seconds")?,
        outage_s: match (args.outage_at_h, args.outage_h) {
            (Some(at), Some(h)) => Some((at * 3600.0, (at + h) * 3600.0)),
            _ => None,
        },
    };
    anyhow::ensure!(cfg.threads >= 1, "--threads must be at least 1");
    anyhow::ensure!(
        args.retry_for_s.is_finite() && args.retry_for_s >= 0.0,
        "--retry-for-s must be a number of seconds"
    );
    if let Some((a, b)) = cfg.outage_s {
        anyhow::ensure!(
            a.is_finite() && b.is_finite() && a >= 0.0 && b > a,
            "--outage-at-h and --outage-h must give a window forward in time"
        );
    }
    for (flag, v) in [
        ("--soc-correction-gain", args.soc_correction_gain),
        ("--nearby-need-bonus-m", args.nearby_need_bonus_m),
    ] {
        if let Some(v) = v {
            anyhow::ensure!(v.is_finite() && v >= 0.0, "{flag} must be a number >= 0");
        }
    }
    let runtime = tokio::runtime::Builder::new_current_thread()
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
            "{} bikes x {} days, assist {}: {} rides ({:.2} per bike per day), {} rentals completed\n\
             fleet mean SoC {:.3} -> {:.3}, min {:.3}; below 5 %: {} now, {} ever; below 20 %: {}\n\
             {} requests unserved, {} errors; {:.1} s wall, {:.0} rides/s",
            cfg.bikes,
            cfg.days,
            report["assist"].as_str().unwrap_or(""),
            report["rides"],
            report["rides_per_bike_per_day"].as_f64().unwrap_or(0.0),
            report["rentals_completed"],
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
        if report["by_bike_type"]["series"]["bikes"].as_u64() > Some(0) {
            for t in ["parallel", "series"] {
                let v = &report["by_bike_type"][t];
                // A type with no bikes (an all-series fleet) has no SoC figures.
                if v["bikes"].as_u64() == Some(0) {
                    writeln!(out, "{t}: no bikes")?;
                    continue;
                }
                writeln!(
                    out,
                    "{t}: {} bikes, {} rides, mean SoC {:.3} -> {:.3}, min {:.3}",
                    v["bikes"],
                    v["rides"],
                    v["fleet_mean_soc_start"].as_f64().unwrap_or(f64::NAN),
                    v["fleet_mean_soc_end"].as_f64().unwrap_or(f64::NAN),
                    v["soc_min"].as_f64().unwrap_or(f64::NAN),
                )?;
            }
        }
    }
    Ok(())
}

async fn run_async(cfg: &FleetConfig, args: &FleetArgs) -> Result<serde_json::Value> {
    let started = Instant::now();
    let gain = args.soc_correction_gain.map(|v| v.to_string());
    let bonus = args.nearby_need_bonus_m.map(|v| v.to_string());
    let mut env: Vec<(&str, &str)> = vec![];
    if let Some(v) = &gain {
        env.push(("SOC_CORRECTION_GAIN", v));
    }
    if let Some(v) = &bonus {
        env.push(("NEARBY_NEED_BONUS_M", v));
    }
    let server = match (&args.server, &args.operator_token) {
        (Some(url), Some(token)) => server::Server::external(url, token),
        _ => server::Server::in_process(&env).await?,
    };
    let proxy = match cfg.outage_s {
        Some(_) => {
            let hostport = server
                .base_url
                .trim_start_matches("http://")
                .trim_end_matches('/');
            let upstream = tokio::net::lookup_host(hostport)
                .await
                .with_context(|| format!("resolving {hostport}"))?
                .next()
                .context("fleetd's address resolves to nothing")?;
            Some(outage::Proxy::start(upstream).await?)
        }
        None => None,
    };
    let client_url = proxy
        .as_ref()
        .map(|p| p.url())
        .unwrap_or_else(|| server.base_url.clone());
    let outboxes = tempfile::tempdir().context("outbox directory")?;
    let mut sim = sim::FleetSim::setup(
        cfg,
        sim::Endpoints {
            base_url: &client_url,
            operator: &server.operator_token,
            proxy,
        },
        outboxes.path(),
    )
    .await?;
    let riders = sim.riders();
    let setup_s = started.elapsed().as_secs_f64();
    let ran = Instant::now();
    let outcome = sim.run().await?;
    let run_s = ran.elapsed().as_secs_f64();
    let counts = sim.server_counts().await?;
    drop(sim);
    server.shutdown().await?;
    let n = outcome.final_soc.len() as f64;
    let fleet = SocFigures::of(
        cfg.soc_start,
        &outcome.final_soc,
        &outcome.min_soc,
        &outcome.rides_per_bike,
    );
    let mean_end = fleet.fleet_mean_soc_end.context("a fleet without bikes")?;
    let std_end = (outcome
        .final_soc
        .iter()
        .map(|s| (s - mean_end).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    let mut sorted = outcome.final_soc.clone();
    sorted.sort_by(f64::total_cmp);
    let pct =
        |p: f64| sorted[((p * (sorted.len() - 1) as f64).round() as usize).min(sorted.len() - 1)];
    let mut report = json!({
        "bikes": cfg.bikes,
        "days": cfg.days,
        "riders": riders,
        "assist": match cfg.assist { Assist::Ems => "ems", Assist::Conventional => "conventional" },
        "seed": cfg.seed,
        "threads": cfg.threads,
        "soc_correction_gain": args.soc_correction_gain,
        "nearby_need_bonus_m": args.nearby_need_bonus_m,
        "rides": outcome.rides,
        "lock_reports_applied": counts.lock_reports_applied,
        "rentals_completed": counts.rentals_completed,
        "lock_reports_pending": outcome.pending_reports,
        "lock_reports_dropped": outcome.lock_reports_dropped,
        "rides_per_bike_per_day": outcome.rides as f64 / (n * cfg.days as f64),
        "unserved_requests": outcome.unserved,
        "reservation_conflicts": outcome.reservation_conflicts,
        "request_retries": outcome.request_retries,
        "requests_abandoned": outcome.requests_abandoned,
        "flush_retries": outcome.flush_retries,
        "idle_reports_failed": outcome.idle_reports_failed,
        "clock_mismatches": outcome.clock_mismatches,
        "link": outcome.link,
        "errors": outcome.errors,
        "server_5xx": counts.server_5xx,
        "bikes_below_5pct": fleet.bikes_below_5pct,
        "bikes_below_20pct": fleet.bikes_below_20pct,
        "bikes_ever_below_5pct": fleet.bikes_ever_below_5pct,
        "bikes_ever_below_20pct": fleet.bikes_ever_below_20pct,
        "fleet_mean_soc_start": fleet.fleet_mean_soc_start,
        "fleet_mean_soc_end": fleet.fleet_mean_soc_end,
        "soc_min": fleet.soc_min,
        "final_soc_std": std_end,
        "final_soc_p5": pct(0.05),
        "final_soc_p95": pct(0.95),
        "hourly_mean_soc": outcome.hourly_mean_soc,
        "final_soc": outcome.final_soc,
        "setup_s": setup_s,
        "run_s": run_s,
        "physics_wait_s": outcome.physics_wait_s,
        "wall_s": started.elapsed().as_secs_f64(),
        "rides_per_second": outcome.rides as f64 / run_s.max(1e-9),
    });
    // Apart from the literal above: one more field in it and `json!` passes
    // the compiler's default recursion limit.
    for (key, n) in [
        ("requests_drawn", outcome.requests_drawn),
        ("requests_deferred", outcome.requests_deferred),
        ("rider_busy", outcome.rider_busy),
        ("requests_after_end", outcome.requests_after_end),
        ("flushes_abandoned", outcome.flushes_abandoned),
    ] {
        report[key] = json!(n);
    }
    report["series_share"] = json!(cfg.series_share);
    report["by_bike_type"] = serde_json::to_value(by_bike_type(cfg.soc_start, &outcome))?;
    if let Some((a, b)) = cfg.outage_s {
        report["outage"] = json!({
            "start_h": a / 3600.0,
            "end_h": b / 3600.0,
            "rides_ended": outcome.outage.rides_ended,
            "requests_failed": outcome.outage.requests_failed,
            "max_pending_reports": outcome.outage.max_pending_reports,
            "drained_at_h": outcome.outage.drained_at_h,
        });
    }
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir)?;
        let hourly: Vec<f64> = report["hourly_mean_soc"]
            .as_array()
            .map(|a| a.iter().filter_map(serde_json::Value::as_f64).collect())
            .unwrap_or_default();
        let hours: Vec<f64> = (0..hourly.len()).map(|h| h as f64 / 24.0).collect();
        let percent = |v: &[f64]| v.iter().map(|s| s * 100.0).collect::<Vec<f64>>();
        let pct = percent(&hourly);
        let by_type = &outcome.hourly_mean_soc_by_type;
        let by_type_pct = ByType {
            parallel: percent(&by_type.parallel),
            series: percent(&by_type.series),
        };
        let mut series = vec![("fleet mean", &pct[..])];
        // A mixed fleet: one more line per type that has bikes (an
        // all-parallel fleet's plot is the one it always was).
        if !by_type.series.is_empty() {
            for (t, v) in by_type_pct.each() {
                if !v.is_empty() {
                    series.push((
                        match t {
                            BikeType::Parallel => "parallel bikes",
                            BikeType::Series => "series bikes",
                        },
                        &v[..],
                    ));
                }
            }
        }
        plot::time_series(
            &dir.join("fleet_soc.svg"),
            "Fleet mean state of charge",
            &hours,
            "time [days]",
            &[plot::Panel {
                y_label: "mean SoC [%]",
                series,
            }],
        )?;
    }
    Ok(report)
}

/// The SoC figures of a set of bikes, as the report gives them: the whole
/// fleet's top-level fields and each type's in `by_bike_type` are computed
/// here, so they mean the same.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
struct SocFigures {
    /// Bikes in the set.
    bikes: usize,
    /// Rides they completed (locked and reported).
    rides: u64,
    /// Mean SoC at the start (every bike starts at `--soc-start`); `None`
    /// (null in the JSON) for a set without bikes, as the other means.
    fleet_mean_soc_start: Option<f64>,
    /// Mean SoC at the end.
    fleet_mean_soc_end: Option<f64>,
    /// Lowest SoC any of them reached, rides included.
    soc_min: Option<f64>,
    /// Bikes below 5 % at the end.
    bikes_below_5pct: usize,
    /// Bikes below 20 % at the end.
    bikes_below_20pct: usize,
    /// Bikes whose SoC was below 5 % at some time.
    bikes_ever_below_5pct: usize,
    /// Bikes whose SoC was below 20 % at some time.
    bikes_ever_below_20pct: usize,
}

impl SocFigures {
    /// The figures of the bikes whose SoC at the end, lowest SoC and rides
    /// are `final_soc`, `min_soc` and `rides` (one entry per bike each).
    fn of(soc_start: f64, final_soc: &[f64], min_soc: &[f64], rides: &[u64]) -> Self {
        let n = final_soc.len();
        let any = n > 0;
        let below = |v: &[f64], limit: f64| v.iter().filter(|s| **s < limit).count();
        Self {
            bikes: n,
            rides: rides.iter().sum(),
            fleet_mean_soc_start: any.then_some(soc_start),
            fleet_mean_soc_end: any.then(|| final_soc.iter().sum::<f64>() / n as f64),
            soc_min: any.then(|| min_soc.iter().copied().fold(1.0, f64::min)),
            bikes_below_5pct: below(final_soc, 0.05),
            bikes_below_20pct: below(final_soc, 0.20),
            bikes_ever_below_5pct: below(min_soc, 0.05),
            bikes_ever_below_20pct: below(min_soc, 0.20),
        }
    }
}

/// [`SocFigures`] of the parallel and of the series bikes of a run.
fn by_bike_type(soc_start: f64, outcome: &sim::FleetOutcome) -> ByType<SocFigures> {
    let of = |t: BikeType| {
        let mine = |i: &usize| outcome.bike_types[*i] == t;
        let bikes: Vec<usize> = (0..outcome.bike_types.len()).filter(mine).collect();
        let pick = |v: &[f64]| bikes.iter().map(|&i| v[i]).collect::<Vec<f64>>();
        let rides: Vec<u64> = bikes.iter().map(|&i| outcome.rides_per_bike[i]).collect();
        SocFigures::of(
            soc_start,
            &pick(&outcome.final_soc),
            &pick(&outcome.min_soc),
            &rides,
        )
    };
    ByType {
        parallel: of(BikeType::Parallel),
        series: of(BikeType::Series),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_types_figures_are_the_fleets_over_its_own_bikes() {
        let outcome = sim::FleetOutcome {
            final_soc: vec![0.5, 0.15, 0.7, 0.04],
            min_soc: vec![0.45, 0.03, 0.6, 0.04],
            bike_types: vec![
                BikeType::Parallel,
                BikeType::Series,
                BikeType::Parallel,
                BikeType::Series,
            ],
            rides_per_bike: vec![3, 1, 2, 4],
            ..Default::default()
        };
        let t = by_bike_type(0.6, &outcome);
        assert_eq!(
            t.parallel,
            SocFigures::of(0.6, &[0.5, 0.7], &[0.45, 0.6], &[3, 2])
        );
        assert_eq!(t.parallel.rides, 5);
        assert_eq!(t.parallel.fleet_mean_soc_end, Some(0.6));
        assert_eq!(t.parallel.bikes_below_20pct, 0);
        let s = t.series;
        assert_eq!((s.bikes, s.rides), (2, 5));
        assert_eq!(s.soc_min, Some(0.03));
        assert_eq!((s.bikes_below_5pct, s.bikes_below_20pct), (1, 2));
        assert_eq!((s.bikes_ever_below_5pct, s.bikes_ever_below_20pct), (2, 2));
    }

    #[test]
    fn a_type_without_bikes_has_no_means() {
        let none = SocFigures::of(0.6, &[], &[], &[]);
        assert_eq!((none.bikes, none.rides, none.bikes_below_20pct), (0, 0, 0));
        assert_eq!(
            (
                none.fleet_mean_soc_start,
                none.fleet_mean_soc_end,
                none.soc_min
            ),
            (None, None, None)
        );
        let v = serde_json::to_value(none).unwrap();
        assert!(v["fleet_mean_soc_end"].is_null(), "{v}");
    }
}
