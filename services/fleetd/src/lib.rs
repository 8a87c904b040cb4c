//! # fleetd: the fleet back-end of sustain
//!
//! Riders reserve, unlock and ride bikes; bikes fetch their ride's energy
//! set-point at unlock and report ψ and SoC at lock; operators watch the
//! fleet. DESIGN.md, "A rental, step by step", is what this crate implements.
//!
//! Code map:
//! - [`config`]: every environment variable and its default;
//! - [`clock`]: the injected clock (system or manual, for simulated time);
//! - [`auth`]: bearer tokens (hashed at rest) and roles;
//! - [`domain`]: pure rules (state machine, validation, set-point via ems-core, fleet statistics);
//! - [`db`]: the [`db::Store`] over SQLite and PostgreSQL, the only SQL in the crate;
//! - [`http`]: routes per resource, problem+json errors, extractors, middleware;
//! - [`gbfs`]: the GBFS v3.0 feeds; [`dashboard`]: the operator page;
//! - [`metrics`]: Prometheus counters and histograms.
//!
//! [`app`] builds the router and [`run`] serves it on a listener until a
//! shutdown future resolves, so tests start a real server on port 0.

pub mod auth;
pub mod clock;
pub mod config;
pub mod dashboard;
pub mod db;
pub mod domain;
pub mod gbfs;
pub mod http;
pub mod metrics;

use std::future::Future;
use std::ops::Deref;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use axum::Router;
use ems_core::fleet::{BikeCorrection, FleetStats};
use ems_core::params::BikeParams;
use tokio::net::TcpListener;

use crate::clock::{Clock, ManualClock, SystemClock, to_ms};
use crate::config::{ClockMode, Config};
use crate::db::Store;
use crate::domain::setpoint::StatsSource;

/// Shared state of one fleetd process. It holds nothing another replica
/// needs: the database is the only source of truth (the stats cache, the
/// bike types seen and the unlock notifier are per-process shortcuts).
#[derive(Debug, Clone)]
pub struct AppState(Arc<Inner>);

/// What [`AppState`] holds.
#[derive(Debug)]
pub struct Inner {
    /// Storage.
    pub store: Store,
    /// Configuration.
    pub config: Config,
    /// The clock.
    pub clock: Arc<dyn Clock>,
    /// The fleet bike's parameters (ems-core defaults).
    pub bike: BikeParams,
    /// Both vehicle types' parameters (`bikes.parallel` is [`Inner::bike`]):
    /// what a per-bike capacity, range or set-point takes by the bike's type.
    pub bikes: crate::domain::setpoint::Bikes,
    /// The per-bike correction of the fleet goal (ems-core defaults, K from `SOC_CORRECTION_GAIN`).
    pub correction: BikeCorrection,
    /// Request metrics.
    pub metrics: metrics::Metrics,
    /// Woken when a rental of this process asks to unlock (long polls wake at once;
    /// other replicas' unlocks are seen by polling the database).
    pub unlocks: tokio::sync::Notify,
    /// Set when the server shuts down (long polls return early).
    pub shutdown: tokio::sync::watch::Sender<bool>,
    /// Base of absolute URLs (GBFS).
    pub public_url: String,
    /// Permits of `POST /v1/plans` (`PLAN_CONCURRENCY`).
    pub planner: Arc<tokio::sync::Semaphore>,
    /// (fleetd-clock time in ms when computed, stats, source).
    stats_cache: Mutex<Option<(i64, FleetStats, StatsSource)>>,
    /// The rendered GBFS `vehicle_status` body (`gbfs::cache`).
    pub vehicle_status: gbfs::cache::FeedCache,
    /// The fleet gauges of `/metrics`, rendered the same way (`http::ops`).
    pub fleet_gauges: gbfs::cache::FeedCache,
    /// Counts the requests and sweeps of this process that may have written
    /// ([`Inner::note_write`]).
    writes: AtomicU64,
    /// The type of every bike this process has read a row of. A bike's type
    /// is set at registration and never changes, and bikes are never deleted,
    /// so an entry stays true on every replica; it holds one entry per real
    /// bike at most (only rows read are noted).
    bike_types: Mutex<std::collections::HashMap<String, crate::domain::setpoint::BikeType>>,
}

impl Inner {
    /// The type of bike `id` if this process has read its row before.
    pub fn known_bike_type(&self, id: &str) -> Option<crate::domain::setpoint::BikeType> {
        self.bike_types
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(id)
            .copied()
    }

    /// Remember the type of a bike whose row was read.
    pub fn note_bike_type(&self, id: &str, t: crate::domain::setpoint::BikeType) {
        let mut types = self.bike_types.lock().unwrap_or_else(|e| e.into_inner());
        if !types.contains_key(id) {
            types.insert(id.to_string(), t);
        }
    }

    /// Note that something may have changed the fleet: a request with a
    /// method other than GET, HEAD or OPTIONS has been answered, or a sweep
    /// changed rentals. Caches of rendered fleet views compare
    /// [`Inner::write_generation`] to know they are still true.
    pub fn note_write(&self) {
        self.writes.fetch_add(1, Ordering::SeqCst);
    }

    /// How many possible writes [`Inner::note_write`] has counted.
    pub fn write_generation(&self) -> u64 {
        self.writes.load(Ordering::SeqCst)
    }
}

impl Deref for AppState {
    type Target = Inner;
    fn deref(&self) -> &Inner {
        &self.0
    }
}

impl AppState {
    /// State over a migrated store, with the clock `config.clock` names.
    pub fn new(store: Store, config: Config) -> Self {
        let clock: Arc<dyn Clock> = match config.clock {
            ClockMode::System => Arc::new(SystemClock),
            ClockMode::Manual(t) => Arc::new(ManualClock::new(t)),
        };
        Self::with_clock(store, config, clock)
    }

    /// State over a migrated store, resuming a manual clock where the database
    /// says it was: with `CLOCK=manual` the clock starts at the later of
    /// `CLOCK_START` and the reading `PUT /v1/clock` last saved, so a restarted
    /// fleetd goes on at the simulated time it had (never back in time, which
    /// would un-expire reservations and reorder the event log). `fleetd serve`
    /// starts this way; [`AppState::new`] ignores the saved reading.
    pub async fn resume(store: Store, mut config: Config) -> Result<Self, db::StoreError> {
        if let ClockMode::Manual(start) = config.clock {
            if let Some(saved) = store.saved_clock().await? {
                config.clock = ClockMode::Manual(start.max(clock::from_ms(saved)));
            }
        }
        Ok(Self::new(store, config))
    }

    /// State with an explicit clock (the simulator passes its own).
    pub fn with_clock(store: Store, config: Config, clock: Arc<dyn Clock>) -> Self {
        let public_url = config
            .public_url
            .clone()
            .unwrap_or_else(|| format!("http://{}", config.bind));
        store.token_cache().set_ttl(config.token_cache_ttl);
        let planner = Arc::new(tokio::sync::Semaphore::new(config.plan_concurrency));
        let correction = BikeCorrection {
            gain: config.soc_correction_gain,
            ..BikeCorrection::default()
        };
        Self(Arc::new(Inner {
            store,
            config,
            clock,
            bike: BikeParams::default(),
            bikes: crate::domain::setpoint::Bikes::new(BikeParams::default()),
            correction,
            metrics: metrics::Metrics::default(),
            unlocks: tokio::sync::Notify::new(),
            shutdown: tokio::sync::watch::channel(false).0,
            public_url,
            planner,
            stats_cache: Mutex::new(None),
            vehicle_status: gbfs::cache::FeedCache::default(),
            fleet_gauges: gbfs::cache::FeedCache::default(),
            writes: AtomicU64::new(0),
            bike_types: Mutex::new(std::collections::HashMap::new()),
        }))
    }

    /// Now, by the injected clock, in storage form.
    pub fn now_ms(&self) -> i64 {
        to_ms(self.clock.now())
    }

    /// Fleet statistics for set-points: measured from bike-reported ride
    /// times once there are enough rides, ems-core's defaults before. Cached
    /// per process for `STATS_CACHE_S` (default 5 minutes), measured on
    /// fleetd's own clock, not the wall clock: with `CLOCK=manual` a simulated
    /// fleet running faster than real time then gets the same set-points however
    /// fast the machine is (a wall-clock TTL made them depend on the run's speed).
    ///
    /// Why minutes: P̄_goal is a daily-level quantity (CS paper IV-C: the idle
    /// loss of all bikes spread over all rides of a day) taken over a 7-day
    /// window, so five minutes of rides move it by a few parts in ten
    /// thousand, while the aggregate reads every ride in the window: with a
    /// 5 s cache it ran at nearly every reservation and nearby query of a
    /// 1 000-bike fleet and was what made its cost per ride grow with the days
    /// (docs/BENCHMARKS.md).
    pub async fn fleet_stats(&self) -> Result<(FleetStats, StatsSource), db::StoreError> {
        let ttl_ms = self.config.stats_cache.as_millis() as i64;
        let now = self.now_ms();
        if let Some((at, s, src)) = *self.stats_cache.lock().unwrap_or_else(|e| e.into_inner()) {
            if (0..ttl_ms).contains(&(now - at)) {
                return Ok((s, src));
            }
        }
        let window = self.config.stats_window.as_secs_f64();
        let agg = self.store.ride_aggregate((window * 1000.0) as i64).await?;
        let (s, src) =
            domain::fleet::stats_from(&agg, self.config.stats_min_rentals, window, &self.bike);
        *self.stats_cache.lock().unwrap_or_else(|e| e.into_inner()) = Some((now, s, src));
        Ok((s, src))
    }

    /// Run the expiry / lost-contact sweep once, at the clock's now.
    pub async fn sweep(&self) -> Result<(usize, usize), db::StoreError> {
        let now = self.now_ms();
        let lost_before = now - self.config.lost_contact_after.as_millis() as i64;
        let swept = self.store.sweep(now, lost_before).await?;
        if swept != (0, 0) {
            self.note_write();
        }
        Ok(swept)
    }
}

/// The whole router over `state`.
pub fn app(state: AppState) -> Router {
    http::router(state)
}

/// Serve `app(state)` on `listener` until `shutdown` resolves, sweeping
/// expiries in the background; in-flight requests finish, long polls return early.
pub async fn run(
    listener: TcpListener,
    state: AppState,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let sweeper = {
        let state = state.clone();
        let mut stop = state.shutdown.subscribe();
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(state.config.sweep_interval);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                tokio::select! {
                    _ = tick.tick() => {
                        if let Err(e) = state.sweep().await {
                            tracing::warn!(error = %e, "sweep failed; will retry");
                        }
                    }
                    _ = stop.changed() => break,
                }
            }
        })
    };
    let trigger = state.shutdown.clone();
    let result = axum::serve(listener, app(state.clone()))
        .with_graceful_shutdown(async move {
            shutdown.await;
            tracing::info!("shutting down: finishing in-flight requests");
            let _ = trigger.send(true);
        })
        .await;
    let _ = state.shutdown.send(true);
    let _ = sweeper.await;
    result
}

/// Connect, migrate, bind and serve with `config` until `shutdown`. Logs the bound address.
pub async fn serve(
    mut config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    use anyhow::Context;
    let store = Store::connect(&config.database_url)
        .await
        .with_context(|| format!("connecting to {}", redact(&config.database_url)))?;
    store.migrate().await.context("migrating the database")?;
    let listener = TcpListener::bind(config.bind)
        .await
        .with_context(|| format!("binding {}", config.bind))?;
    let addr = listener.local_addr()?;
    config.bind = addr;
    tracing::info!(%addr, database = %redact(&config.database_url), "fleetd listening");
    let state = AppState::resume(store.clone(), config)
        .await
        .context("reading the saved manual clock")?;
    run(listener, state, shutdown).await?;
    store.close().await;
    Ok(())
}

/// A database URL without its password, for logs.
pub fn redact(url: &str) -> String {
    match (url.find("://"), url.rfind('@')) {
        (Some(s), Some(at)) if at > s => {
            let creds = &url[s + 3..at];
            match creds.split_once(':') {
                Some((user, _)) => format!("{}{}:***{}", &url[..s + 3], user, &url[at..]),
                None => url.to_owned(),
            }
        }
        _ => url.to_owned(),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn passwords_are_redacted() {
        assert_eq!(
            super::redact("postgres://u:secret@h/db"),
            "postgres://u:***@h/db"
        );
        assert_eq!(super::redact("sqlite://x.db"), "sqlite://x.db");
    }
}
