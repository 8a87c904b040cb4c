//! Load driver for fleetd (used by scripts/load_fleetd.sh).
//!
//! Seeds distinct slots straight into the server's database (bikes, riders,
//! tokens and, for `--mode lock`, active rentals), then drives the chosen path
//! over HTTP at a fixed concurrency for a fixed time, every request on its own
//! slot so each does the real transaction:
//!
//! - `lock`: `POST /v1/rentals/{id}/lock` (closes the rental, EMA on the profile);
//! - `reserve`: `POST /v1/reservations` (expiry sweep, set-point via ems-core, insert);
//! - `fleet`: fleet-scale costs. Seeds `--bikes` bikes over a city box and
//!   `--completed` completed rentals over the last 7 days, times the two
//!   queries whose cost grows with the fleet, straight on the store (the
//!   fleet-statistics aggregate that a reservation runs whenever the stats
//!   cache was invalidated, as fleet-sim does after every lock, and the
//!   nearby-bikes box query), then drives `GET /v1/bikes/nearby` over HTTP;
//! - `gbfs`: seeds `--bikes` bikes as `fleet` does and drives the public
//!   `GET /gbfs/v3/vehicle_status.json` (run fleetd with `GBFS_CACHE_S=0` to
//!   see the feed's cost without its cache).
//!
//! Prints one JSON object on stdout: requests, errors, req/s, p50 and p99 (ms).
//!
//! ```text
//! cargo run --release -p fleetd --example load -- --url http://127.0.0.1:18080 \
//!     --database-url sqlite:///tmp/load.db --mode lock --concurrency 32 --duration-s 20 --slots 80000
//! ```

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use clap::Parser;
use ems_core::params::BikeParams;
use ems_core::rider::RiderType;
use fleetd::auth::hash_token;
use fleetd::db::{SeedSlot, Store};
use fleetd::domain::setpoint;
use serde_json::json;

#[derive(Debug, Parser)]
struct Args {
    /// fleetd base URL.
    #[arg(long)]
    url: String,
    /// The server's database (seeded directly).
    #[arg(long)]
    database_url: String,
    /// `lock`, `reserve`, `fleet` or `gbfs`.
    #[arg(long)]
    mode: String,
    /// Simultaneous requests.
    #[arg(long, default_value_t = 32)]
    concurrency: usize,
    /// How long to drive, s.
    #[arg(long, default_value_t = 20.0)]
    duration_s: f64,
    /// Slots to seed (the run stops early if they run out).
    #[arg(long, default_value_t = 60_000)]
    slots: usize,
    /// `fleet`: bikes in the city box.
    #[arg(long, default_value_t = 1_000)]
    bikes: usize,
    /// `fleet`: completed rentals in the 7-day stats window.
    #[arg(long, default_value_t = 20_000)]
    completed: usize,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let a = Args::parse();
    let lock = match a.mode.as_str() {
        "lock" => true,
        "reserve" => false,
        "fleet" => return fleet(&a).await,
        "gbfs" => return gbfs(&a).await,
        m => anyhow::bail!("--mode must be lock, reserve, fleet or gbfs, got {m}"),
    };
    let prefix = format!("{}{}", a.mode, std::process::id());
    let store = Store::connect(&a.database_url).await?;
    let slots: Vec<SeedSlot> = (0..a.slots)
        .map(|i| SeedSlot {
            bike_id: format!("{prefix}b{i}"),
            rider_id: format!("{prefix}r{i}"),
            rental_id: format!("{prefix}x{i}"),
            bike_token_hash: hash_token(&format!("sus_{prefix}b{i}")),
            rider_token_hash: hash_token(&format!("sus_{prefix}r{i}")),
        })
        .collect();
    let bike = BikeParams::default();
    let sp = setpoint::ride_setpoint(
        setpoint::profile_or_default(None, RiderType::Fit),
        0.6,
        setpoint::default_stats(&bike),
        &ems_core::fleet::BikeCorrection::default(),
        &bike,
        None,
    )?;
    let seed_started = Instant::now();
    let now = chrono::Utc::now().timestamp_millis();
    store
        .seed(&slots, lock, now, &serde_json::to_string(&sp)?)
        .await?;
    eprintln!(
        "seeded {} slots in {:.1} s",
        slots.len(),
        seed_started.elapsed().as_secs_f64()
    );
    store.close().await;

    let (url, n) = (a.url.clone(), a.slots);
    let driven = drive(&a, move |http, i| {
        if i >= n {
            return None;
        }
        Some(if lock {
            let body = json!({
                "psi": ems_core::ems::profile::Profile::default_for(RiderType::Fit),
                "soc": 0.61, "duration_s": 1200.0, "distance_m": 5000.0,
                "lat": 45.071, "lon": 7.681, "ended_at": chrono::Utc::now().to_rfc3339(),
                "energy": {"charged_wh": 2.3, "assist_wh": 10.0}
            });
            http.post(format!("{url}/v1/rentals/{prefix}x{i}/lock"))
                .bearer_auth(format!("sus_{prefix}b{i}"))
                .json(&body)
        } else {
            http.post(format!("{url}/v1/reservations"))
                .bearer_auth(format!("sus_{prefix}r{i}"))
                .json(&json!({"bike_id": format!("{prefix}b{i}")}))
        })
    })
    .await?;
    let mut out = json!({"mode": a.mode, "concurrency": a.concurrency});
    out.as_object_mut().unwrap().extend(driven);
    println!("{out}");
    Ok(())
}

/// Send the requests `make(client, i)` builds (i = 0, 1, …; `None` ends the
/// run) from `--concurrency` workers until `--duration-s` is up. Returns
/// requests, errors, elapsed_s, req_per_s, p50_ms and p99_ms.
async fn drive(
    a: &Args,
    make: impl Fn(&reqwest::Client, usize) -> Option<reqwest::RequestBuilder> + Send + Sync + 'static,
) -> anyhow::Result<serde_json::Map<String, serde_json::Value>> {
    let http = reqwest::Client::builder()
        .pool_max_idle_per_host(a.concurrency)
        .build()?;
    let (next, make) = (Arc::new(AtomicUsize::new(0)), Arc::new(make));
    let deadline = Instant::now() + Duration::from_secs_f64(a.duration_s);
    let started = Instant::now();
    let mut workers = Vec::new();
    for _ in 0..a.concurrency {
        let (http, next, make) = (http.clone(), next.clone(), make.clone());
        workers.push(tokio::spawn(async move {
            let mut lat = Vec::new();
            let mut errors = 0u64;
            while Instant::now() < deadline {
                let Some(req) = make(&http, next.fetch_add(1, Ordering::Relaxed)) else {
                    break;
                };
                let t = Instant::now();
                match req.send().await {
                    Ok(r) if r.status().is_success() => {
                        let _ = r.bytes().await;
                        lat.push(t.elapsed());
                    }
                    Ok(r) => {
                        errors += 1;
                        if errors <= 3 {
                            eprintln!("{}: {}", r.status(), r.text().await.unwrap_or_default());
                        }
                    }
                    Err(e) => {
                        errors += 1;
                        if errors <= 3 {
                            eprintln!("{e}");
                        }
                    }
                }
            }
            (lat, errors)
        }));
    }
    let mut lat = Vec::new();
    let mut errors = 0;
    for w in workers {
        let (l, e) = w.await?;
        lat.extend(l);
        errors += e;
    }
    let elapsed = started.elapsed().as_secs_f64();
    lat.sort();
    let pct = |p: f64| {
        lat.get(((lat.len() as f64 * p) as usize).min(lat.len().saturating_sub(1)))
            .map(|d| d.as_secs_f64() * 1000.0)
            .unwrap_or(0.0)
    };
    let out = json!({
        "requests": lat.len(),
        "errors": errors,
        "elapsed_s": elapsed,
        "req_per_s": lat.len() as f64 / elapsed,
        "p50_ms": pct(0.50),
        "p99_ms": pct(0.99),
    });
    Ok(out.as_object().cloned().unwrap_or_default())
}

/// `--mode fleet`: what grows with the fleet (see the module doc).
async fn fleet(a: &Args) -> anyhow::Result<()> {
    const WEEK_MS: i64 = 7 * 86_400_000;
    const RUNS: u32 = 200;
    let prefix = format!("fleet{}", std::process::id());
    let store = Store::connect(&a.database_url).await?;
    let now = chrono::Utc::now().timestamp_millis();
    let seed_started = Instant::now();
    store
        .seed_fleet(&prefix, a.bikes, a.completed, now, WEEK_MS)
        .await?;
    let token = format!("sus_{prefix}rider");
    store
        .create_token(
            &fleetd::db::NewToken {
                id: format!("tok_{prefix}"),
                hash: hash_token(&token),
                role: "rider",
                rider_id: Some(format!("{prefix}rider")),
                bike_id: None,
                created_at: now,
                expires_at: None,
            },
            None,
            now,
        )
        .await?;
    eprintln!(
        "seeded {} bikes and {} completed rentals in {:.1} s",
        a.bikes,
        a.completed,
        seed_started.elapsed().as_secs_f64()
    );
    // The rider stands in the middle of the city and looks 1 km around.
    let ((lat0, lat1), (lon0, lon1)) = fleetd::db::SEED_CITY;
    let (lat, lon) = ((lat0 + lat1) / 2.0, (lon0 + lon1) / 2.0);
    let (dlat, dlon) = fleetd::domain::nearby::bounding_box(lat, 1000.0);
    let mean_us = |t: Instant| t.elapsed().as_secs_f64() * 1e6 / f64::from(RUNS);
    let t = Instant::now();
    let mut rides = 0;
    for _ in 0..RUNS {
        rides = store.ride_aggregate(WEEK_MS).await?.rides;
    }
    let aggregate_us = mean_us(t);
    let t = Instant::now();
    let mut in_box = 0;
    for _ in 0..RUNS {
        in_box = store
            .free_bikes_in_box((lat - dlat, lat + dlat), (lon - dlon, lon + dlon))
            .await?
            .len();
    }
    let box_us = mean_us(t);
    store.close().await;

    let url = format!("{}/v1/bikes/nearby?lat={lat}&lon={lon}", a.url);
    let driven = drive(a, move |http, _| Some(http.get(&url).bearer_auth(&token))).await?;
    let mut out = json!({
        "mode": "fleet",
        "bikes": a.bikes,
        "completed": a.completed,
        "rides_in_window": rides,
        "stats_aggregate_us": aggregate_us,
        "bikes_in_box": in_box,
        "nearby_query_us": box_us,
    });
    // The HTTP figures, as `nearby_…`.
    let nearby = out.as_object_mut().unwrap();
    for (k, v) in driven {
        nearby.insert(format!("nearby_{k}"), v);
    }
    println!("{out}");
    Ok(())
}

/// `--mode gbfs`: the public vehicle_status feed over a seeded fleet.
async fn gbfs(a: &Args) -> anyhow::Result<()> {
    const WEEK_MS: i64 = 7 * 86_400_000;
    let prefix = format!("gbfs{}", std::process::id());
    let store = Store::connect(&a.database_url).await?;
    let now = chrono::Utc::now().timestamp_millis();
    store
        .seed_fleet(&prefix, a.bikes, a.completed, now, WEEK_MS)
        .await?;
    store.close().await;
    let url = format!("{}/gbfs/v3/vehicle_status.json", a.url);
    let driven = drive(a, move |http, _| Some(http.get(&url))).await?;
    let mut out = json!({"mode": "gbfs", "bikes": a.bikes});
    out.as_object_mut().unwrap().extend(driven);
    println!("{out}");
    Ok(())
}
