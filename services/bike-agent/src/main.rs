//! bike-agent: one simulated bike against a fleetd server.
//!
//! `bike-agent --server URL --bike-id ID --token T --outbox PATH
//! [--bike-type parallel|series]` (the token may also come from
//! `BIKE_TOKEN`; the bike type must be the one the bike is registered with). `main` only boots: parse, set up logs,
//! open the outbox, run until Ctrl-C.

use anyhow::{Context, Result};
use bike_agent::agent::{self, AgentConfig};
use bike_agent::client::{FleetClient, POLL_WAIT_MAX_S};
use bike_agent::hal::SimulatedBike;
use bike_agent::outbox::Outbox;
use bike_agent::series_bike::SimulatedSeriesBike;
use bike_agent::session::{AgentBike, Assist, Session};
use clap::{Parser, ValueEnum};
use ems_core::params::BikeParams;
use ems_core::series::SeriesParams;
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, ValueEnum)]
enum BikeTypeArg {
    /// The chain bike with a hub motor.
    Parallel,
    /// The chainless series-hybrid bike (Table 1 of the series paper).
    Series,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum AssistArg {
    Ems,
    Conventional,
}

/// One simulated bike running the EMS against a fleetd server.
#[derive(Debug, Parser)]
#[command(name = "bike-agent", version, about)]
struct Args {
    /// Base URL of fleetd, e.g. http://127.0.0.1:8080.
    #[arg(long)]
    server: String,
    /// This bike's id.
    #[arg(long)]
    bike_id: String,
    /// The bike's bearer token.
    #[arg(long, env = "BIKE_TOKEN", hide_env_values = true)]
    token: String,
    /// The durable outbox file.
    #[arg(long)]
    outbox: PathBuf,
    /// SoC of the simulated battery at start.
    #[arg(long, default_value_t = 0.6)]
    soc: f64,
    /// Position, WGS84 latitude.
    #[arg(long, default_value_t = 45.4642)]
    lat: f64,
    /// Position, WGS84 longitude.
    #[arg(long, default_value_t = 9.19)]
    lon: f64,
    /// Seed of the simulated riders.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The bike's powertrain: it takes unlock commands for this type only.
    #[arg(long, value_enum, default_value = "parallel")]
    bike_type: BikeTypeArg,
    /// Controller on the bike.
    #[arg(long, value_enum, default_value = "ems")]
    assist: AssistArg,
    /// Long-poll window, s.
    #[arg(long, default_value_t = 25.0)]
    poll_wait_s: f64,
    /// Pace simulated rides in real time.
    #[arg(long)]
    realtime: bool,
    /// Fault injection (tests): exit right after queuing a lock report.
    #[arg(long, hide = true)]
    crash_after_queue: bool,
}

#[tokio::main]
async fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .init();
    let args = Args::parse();
    anyhow::ensure!(
        (0.0..=1.0).contains(&args.soc),
        "--soc must be a fraction in 0..1"
    );
    // Bounded: a window of 1e20 s has a timeout no `Duration` holds.
    anyhow::ensure!(
        (0.0..=POLL_WAIT_MAX_S).contains(&args.poll_wait_s),
        "--poll-wait-s must be in 0..{POLL_WAIT_MAX_S} s"
    );
    // Every idle and lock report carries the position: a bad one would have
    // every report refused (422) and dropped.
    anyhow::ensure!(
        (-90.0..=90.0).contains(&args.lat) && (-180.0..=180.0).contains(&args.lon),
        "--lat must be in -90..90 and --lon in -180..180 (WGS84 degrees)"
    );
    // Checked here, not met at the first request: a base URL reqwest cannot
    // use (no scheme, `127.0.0.1:8080`; another scheme) failed every request
    // as "unreachable", and the agent backed off and retried for ever, with
    // its lock reports piling up and nothing said but a warning per retry.
    anyhow::ensure!(
        server_url_usable(&args.server),
        "--server must be an http:// or https:// URL with a host and no query, e.g. http://127.0.0.1:8080 (got {:?})",
        args.server
    );
    // The bike id is one segment of every path the bike asks for: one with
    // `/`, `?`, `#` or `..` asks for another resource (another bike's).
    anyhow::ensure!(
        bike_agent::client::path_segment_usable(&args.bike_id),
        "--bike-id must be letters, digits and - . _ ~ only, and not . or .. (got {:?})",
        args.bike_id
    );
    let outbox = Outbox::open(&args.outbox)
        .with_context(|| format!("opening outbox {}", args.outbox.display()))?;
    if !outbox.is_empty() {
        tracing::info!(
            pending = outbox.len(),
            "outbox has reports from before; delivering them first"
        );
    }
    let client = FleetClient::new(&args.server, &args.bike_id, &args.token);
    let cfg = AgentConfig {
        poll_wait_s: args.poll_wait_s,
        seed: args.seed,
        assist: match args.assist {
            AssistArg::Ems => Assist::Ems,
            AssistArg::Conventional => Assist::Conventional,
        },
        realtime: args.realtime,
        crash_after_queue: args.crash_after_queue,
        ..AgentConfig::default()
    };
    let (tx, rx) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        let _ = tokio::signal::ctrl_c().await;
        let _ = tx.send(true);
    });
    match args.bike_type {
        BikeTypeArg::Parallel => {
            let bike = SimulatedBike::new(BikeParams::default(), args.soc)?;
            run(client, outbox, bike, &args, &cfg, rx).await
        }
        BikeTypeArg::Series => {
            let bike = SimulatedSeriesBike::new(SeriesParams::default(), args.soc)?;
            run(client, outbox, bike, &args, &cfg, rx).await
        }
    }
}

/// Whether `server` is a base URL the client can use (see `main`).
fn server_url_usable(server: &str) -> bool {
    reqwest::Url::parse(server).is_ok_and(|u| {
        matches!(u.scheme(), "http" | "https")
            && u.host().is_some()
            && u.query().is_none()
            && u.fragment().is_none()
    })
}

/// The agent's loop on `bike` until Ctrl-C.
async fn run<B: AgentBike>(
    client: FleetClient,
    outbox: Outbox,
    bike: B,
    args: &Args,
    cfg: &AgentConfig,
    rx: tokio::sync::watch::Receiver<bool>,
) -> Result<()> {
    let mut session = Session {
        client,
        outbox,
        bike,
        lat: args.lat,
        lon: args.lon,
    };
    agent::run(&mut session, cfg, rx).await?;
    tracing::info!(pending = session.outbox.len(), "stopped");
    Ok(())
}
