//! The fleet simulation's event loop, in simulated time.
//!
//! Events (ride requests, locks, idle reports) are processed one at a time
//! in simulated-time order (ties by insertion order), and fleetd's manual
//! clock is moved to each event's time before its requests are sent, so
//! contention between riders is resolved in simulated-time order and a seed
//! gives the same run whatever the machine.
//!
//! A ride is what a real one is, over real HTTP: the rider lists nearby
//! bikes (mostly taking the one fleetd recommends, sometimes simply the
//! nearest) and reserves it, asks to unlock; the bike's agent polls its
//! commands, receives the set-point, acknowledges; the EMS (inside
//! `bike_agent::session::Session`) rides the trip; at lock the report is
//! queued in the bike's durable outbox and delivered.

use super::api::{Api, HttpError};
use super::city::{Place, RiderHabits, day_requests, make_riders, ride_duration_s};
use super::server::SIM_START;
use anyhow::{Context, Result, anyhow};
use bike_agent::client::{FleetClient, IdleReport};
use bike_agent::hal::SimulatedBike;
use bike_agent::outbox::Outbox;
use bike_agent::session::{Assist, RideOutcome, Session};
use chrono::{DateTime, Utc};
use ems_core::ems::RideSetpoint;
use ems_core::params::BikeParams;
use ems_core::ride::RideConfig;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde_json::{Value, json};
use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap};
use std::path::Path;

/// Settings of one fleet run.
#[derive(Debug, Clone)]
pub struct FleetConfig {
    /// Bikes.
    pub bikes: usize,
    /// Simulated days.
    pub days: u32,
    /// ν: rides per bike per day (demand).
    pub rides_per_day: f64,
    /// Seed of everything random.
    pub seed: u64,
    /// SoC of every bike at the start.
    pub soc_start: f64,
    /// Controller on the bikes.
    pub assist: Assist,
    /// Plant rate of the rides, Hz (10 Hz: see the foundation's rate test).
    pub rate_hz: f64,
    /// Riders (default 1.5 per bike: commuters make about two rides a day).
    pub riders: Option<usize>,
    /// Share of riders who take the bike fleetd recommends (the rest take the nearest).
    pub recommended_share: f64,
    /// Hours between a parked bike's idle reports.
    pub idle_report_h: f64,
}

/// What a run measured.
#[derive(Debug, Clone, Default)]
pub struct FleetOutcome {
    /// Rides completed (locked and reported).
    pub rides: u64,
    /// Requests that found no bike.
    pub unserved: u64,
    /// Reservations refused because another rider took the bike first.
    pub reservation_conflicts: u64,
    /// Requests that failed for another reason (should be 0).
    pub errors: u64,
    /// SoC of every bike at the end.
    pub final_soc: Vec<f64>,
    /// Lowest SoC each bike reached.
    pub min_soc: Vec<f64>,
    /// Fleet mean SoC sampled every hour.
    pub hourly_mean_soc: Vec<f64>,
    /// Lock reports still queued at the end.
    pub pending_reports: usize,
}

#[derive(Debug)]
enum Kind {
    Request(super::city::Request),
    Lock {
        bike: usize,
        rental: String,
        setpoint: Box<RideSetpoint>,
        outcome: Box<RideOutcome>,
        to: Place,
    },
    Flush {
        bike: usize,
    },
    IdleReport {
        bike: usize,
    },
    Sample,
    Day(u32),
}

struct Event {
    t_s: f64,
    seq: u64,
    kind: Kind,
}

impl PartialEq for Event {
    fn eq(&self, o: &Self) -> bool {
        self.t_s == o.t_s && self.seq == o.seq
    }
}
impl Eq for Event {}
impl PartialOrd for Event {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Event {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        self.t_s.total_cmp(&o.t_s).then(self.seq.cmp(&o.seq))
    }
}

struct SimBike {
    id: String,
    session: Session,
    last_t_s: f64,
    busy: bool,
    min_soc: f64,
}

impl SimBike {
    /// Drain the idle load up to `t_s`.
    fn idle_to(&mut self, t_s: f64) {
        if !self.busy && t_s > self.last_t_s {
            self.session.bike.idle(t_s - self.last_t_s);
            self.last_t_s = t_s;
        }
        self.min_soc = self.min_soc.min(self.session.bike.soc());
    }
}

struct SimRider {
    id: String,
    token: String,
    habits: RiderHabits,
}

/// The run.
pub struct FleetSim<'a> {
    cfg: &'a FleetConfig,
    api: Api,
    operator: String,
    bikes: Vec<SimBike>,
    bike_index: HashMap<String, usize>,
    riders: Vec<SimRider>,
    queue: BinaryHeap<Reverse<Event>>,
    seq: u64,
    clock_s: f64,
    rng: Pcg64Mcg,
    out: FleetOutcome,
    progress: indicatif::ProgressBar,
}

fn rfc3339(t_s: f64) -> String {
    let start: DateTime<Utc> = SIM_START.parse().expect("a valid constant");
    let t = start + chrono::Duration::milliseconds((t_s * 1000.0).round() as i64);
    t.to_rfc3339_opts(chrono::SecondsFormat::Millis, true)
}

impl<'a> FleetSim<'a> {
    /// Register the fleet and the riders on the server.
    pub async fn setup(
        cfg: &'a FleetConfig,
        base_url: &str,
        operator: &str,
        outbox_dir: &Path,
    ) -> Result<Self> {
        anyhow::ensure!(cfg.bikes > 0, "--bikes must be at least 1");
        anyhow::ensure!(cfg.days > 0, "--days must be at least 1");
        anyhow::ensure!(
            cfg.rides_per_day.is_finite() && cfg.rides_per_day > 0.0 && cfg.rides_per_day <= 50.0,
            "--rides-per-day must be in (0, 50]"
        );
        anyhow::ensure!(
            (0.0..=1.0).contains(&cfg.soc_start),
            "--soc-start must be a fraction in 0..1"
        );
        let api = Api::new(base_url);
        let mut rng = Pcg64Mcg::seed_from_u64(cfg.seed);
        let mut bikes = Vec::with_capacity(cfg.bikes);
        let mut bike_index = HashMap::new();
        for b in 0..cfg.bikes {
            let id = format!("sim-bike-{b:05}");
            let place = Place::random(&mut rng);
            api.post(
                operator,
                "/v1/bikes",
                &json!({"id": id, "soc": cfg.soc_start, "lat": place.lat, "lon": place.lon}),
            )
            .await
            .with_context(|| format!("registering {id}"))?;
            let token = api
                .token(operator, json!({"role": "bike", "bike_id": id}))
                .await?;
            let outbox = Outbox::open(outbox_dir.join(format!("{id}.outbox")))?;
            let session = Session {
                client: FleetClient::new(base_url, &id, &token),
                outbox,
                bike: SimulatedBike::new(BikeParams::default(), cfg.soc_start)?,
                lat: place.lat,
                lon: place.lon,
            };
            bike_index.insert(id.clone(), b);
            bikes.push(SimBike {
                id,
                session,
                last_t_s: 0.0,
                busy: false,
                min_soc: cfg.soc_start,
            });
        }
        let n_riders = cfg
            .riders
            .unwrap_or(((cfg.bikes as f64) * 1.5).ceil() as usize)
            .max(1);
        let habits = make_riders(n_riders, cfg.bikes as f64 * cfg.rides_per_day, &mut rng);
        let mut riders = Vec::with_capacity(n_riders);
        for (i, h) in habits.into_iter().enumerate() {
            let id = format!("sim-rider-{i:05}");
            api.post(
                operator,
                "/v1/riders",
                &json!({"id": id, "rider_type": h.kind.name()}),
            )
            .await
            .with_context(|| format!("registering {id}"))?;
            let token = api
                .token(operator, json!({"role": "rider", "rider_id": id}))
                .await?;
            riders.push(SimRider {
                id,
                token,
                habits: h,
            });
        }
        let progress = indicatif::ProgressBar::new(cfg.days as u64 * 24);
        progress.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:40} simulated hour {pos}/{len} {msg} ({elapsed})",
            )
            .expect("a valid template"),
        );
        Ok(Self {
            cfg,
            api,
            operator: operator.to_string(),
            bikes,
            bike_index,
            riders,
            queue: BinaryHeap::new(),
            seq: 0,
            clock_s: 0.0,
            rng,
            out: FleetOutcome::default(),
            progress,
        })
    }

    fn push(&mut self, t_s: f64, kind: Kind) {
        self.seq += 1;
        self.queue.push(Reverse(Event {
            t_s,
            seq: self.seq,
            kind,
        }));
    }

    async fn set_clock(&mut self, t_s: f64) -> Result<()> {
        if t_s > self.clock_s {
            self.api
                .put(&self.operator, "/v1/clock", &json!({"now": rfc3339(t_s)}))
                .await
                .map_err(|e| anyhow!("moving fleetd's clock: {e}"))?;
            self.clock_s = t_s;
        }
        Ok(())
    }

    /// Run every day; returns what was measured.
    pub async fn run(mut self) -> Result<FleetOutcome> {
        let end_s = self.cfg.days as f64 * 86_400.0;
        self.push(0.0, Kind::Day(0));
        self.push(0.0, Kind::Sample);
        let every = self.cfg.idle_report_h * 3600.0;
        for b in 0..self.bikes.len() {
            let offset = self.rng.random_range(0.0..every);
            self.push(offset, Kind::IdleReport { bike: b });
        }
        while let Some(Reverse(ev)) = self.queue.pop() {
            if ev.t_s > end_s {
                // Rides under way at the end still lock (their reports count).
                if !matches!(ev.kind, Kind::Lock { .. } | Kind::Flush { .. }) {
                    continue;
                }
            }
            self.set_clock(ev.t_s).await?;
            match ev.kind {
                Kind::Day(d) => {
                    let mut rng = Pcg64Mcg::seed_from_u64(
                        self.cfg.seed.wrapping_mul(1_000_003).wrapping_add(d as u64),
                    );
                    let habits: Vec<RiderHabits> =
                        self.riders.iter().map(|r| r.habits.clone()).collect();
                    for r in day_requests(&habits, d, &mut rng) {
                        self.push(r.t_s, Kind::Request(r));
                    }
                    if d + 1 < self.cfg.days {
                        self.push((d + 1) as f64 * 86_400.0, Kind::Day(d + 1));
                    }
                }
                Kind::Sample => {
                    let t = ev.t_s;
                    for b in &mut self.bikes {
                        b.idle_to(t);
                    }
                    let mean = self.bikes.iter().map(|b| b.session.bike.soc()).sum::<f64>()
                        / self.bikes.len() as f64;
                    self.out.hourly_mean_soc.push(mean);
                    self.progress.set_position((t / 3600.0) as u64);
                    self.progress
                        .set_message(format!("{} rides, mean SoC {:.3}", self.out.rides, mean));
                    if t + 3600.0 <= end_s {
                        self.push(t + 3600.0, Kind::Sample);
                    }
                }
                Kind::Request(r) => self.serve(ev.t_s, r).await?,
                Kind::Lock {
                    bike,
                    rental,
                    setpoint,
                    outcome,
                    to,
                } => {
                    let b = &mut self.bikes[bike];
                    b.session.lat = to.lat;
                    b.session.lon = to.lon;
                    let report = b.session.lock_report(&setpoint, &outcome, &rfc3339(ev.t_s));
                    b.session.queue_lock(&rental, &report)?;
                    b.busy = false;
                    b.last_t_s = ev.t_s;
                    b.min_soc = b.min_soc.min(outcome.ride.soc_end);
                    self.out.rides += 1;
                    self.flush(bike, ev.t_s).await;
                }
                Kind::Flush { bike } => self.flush(bike, ev.t_s).await,
                Kind::IdleReport { bike } => {
                    let t = ev.t_s;
                    let b = &mut self.bikes[bike];
                    if !b.busy {
                        b.idle_to(t);
                        let report = IdleReport {
                            soc: b.session.bike.soc(),
                            lat: b.session.lat,
                            lon: b.session.lon,
                            fault: None,
                        };
                        if let Err(e) = b.session.client.idle_report(&report).await {
                            tracing::warn!(bike = %b.id, error = %e, "idle report failed");
                        }
                    }
                    if t + every <= end_s {
                        self.push(t + every, Kind::IdleReport { bike });
                    }
                }
            }
        }
        self.progress.finish_and_clear();
        for b in &mut self.bikes {
            b.idle_to(end_s);
        }
        self.out.final_soc = self.bikes.iter().map(|b| b.session.bike.soc()).collect();
        self.out.min_soc = self.bikes.iter().map(|b| b.min_soc).collect();
        self.out.pending_reports = self.bikes.iter().map(|b| b.session.outbox.len()).sum();
        Ok(self.out)
    }

    /// Deliver a bike's outbox; on a transient failure try again a simulated minute later.
    async fn flush(&mut self, bike: usize, t_s: f64) {
        if let Err(e) = self.bikes[bike].session.flush_outbox().await {
            tracing::warn!(bike = %self.bikes[bike].id, error = %e, "lock report not delivered; retrying");
            self.push(t_s + 60.0, Kind::Flush { bike });
        }
    }

    /// One rider's wish to ride: find, reserve, unlock, ride.
    async fn serve(&mut self, t_s: f64, r: super::city::Request) -> Result<()> {
        let rider = &self.riders[r.rider];
        let path = format!(
            "/v1/bikes/nearby?lat={}&lon={}&radius_m=1500&limit=10",
            r.from.lat, r.from.lon
        );
        let list = match self.api.get(&rider.token, &path).await {
            Ok(v) => v,
            Err(e) => {
                tracing::warn!(error = %e, "nearby failed");
                self.out.errors += 1;
                return Ok(());
            }
        };
        let mut candidates: Vec<(String, f64)> = list
            .as_array()
            .or_else(|| list.get("bikes").and_then(Value::as_array))
            .map(|a| {
                a.iter()
                    .filter_map(|b| {
                        Some((
                            b.get("bike_id")?.as_str()?.to_string(),
                            b.get("distance_m")?.as_f64()?,
                        ))
                    })
                    .collect()
            })
            .unwrap_or_default();
        if candidates.is_empty() {
            self.out.unserved += 1;
            return Ok(());
        }
        if !self.rng.random_bool(self.cfg.recommended_share) {
            candidates.sort_by(|a, b| a.1.total_cmp(&b.1));
        }
        let mut rental = None;
        for (bike_id, _) in candidates.iter().take(3) {
            match self
                .api
                .post(
                    &rider.token,
                    "/v1/reservations",
                    &json!({"bike_id": bike_id}),
                )
                .await
            {
                Ok(v) => {
                    rental = Some(v);
                    break;
                }
                Err(HttpError { status: 409, .. }) => self.out.reservation_conflicts += 1,
                Err(e) => {
                    tracing::warn!(error = %e, "reservation failed");
                    self.out.errors += 1;
                    return Ok(());
                }
            }
        }
        let Some(rental) = rental else {
            self.out.unserved += 1;
            return Ok(());
        };
        let rental_id = rental["id"]
            .as_str()
            .ok_or_else(|| anyhow!("rental without id: {rental}"))?
            .to_string();
        let bike_id = rental["bike_id"].as_str().unwrap_or_default().to_string();
        let Some(&b) = self.bike_index.get(&bike_id) else {
            return Err(anyhow!(
                "fleetd reserved a bike the simulation does not know: {bike_id}"
            ));
        };
        if let Err(e) = self
            .api
            .post(
                &rider.token,
                &format!("/v1/rentals/{rental_id}/unlock"),
                &json!({}),
            )
            .await
        {
            tracing::warn!(error = %e, "unlock request failed");
            self.out.errors += 1;
            return Ok(());
        }
        let kind = rider.habits.kind;
        let bike = &mut self.bikes[b];
        bike.idle_to(t_s);
        // The bike learns of the unlock by polling its commands.
        let cmds = bike
            .session
            .client
            .commands(0.0)
            .await
            .map_err(|e| anyhow!("command poll: {e}"))?;
        let Some(cmd) = cmds.into_iter().find(|c| c.rental_id == rental_id) else {
            return Err(anyhow!(
                "bike {bike_id} got no unlock command for {rental_id}"
            ));
        };
        bike.session
            .client
            .ack_unlocked(&rental_id)
            .await
            .map_err(|e| anyhow!("unlock ack: {e}"))?;
        let seed = self.rng.random::<u64>();
        let mut ride = RideConfig::new(kind, ride_duration_s(kind, &r.from, &r.to), seed);
        ride.rate_hz = self.cfg.rate_hz;
        let outcome = bike.session.ride(&cmd.setpoint, ride, self.cfg.assist)?;
        bike.busy = true;
        bike.min_soc = bike
            .min_soc
            .min(outcome.ride.soc_start.min(outcome.ride.soc_end));
        let t_end = t_s + outcome.ride.duration_s;
        self.push(
            t_end,
            Kind::Lock {
                bike: b,
                rental: rental_id,
                setpoint: Box::new(cmd.setpoint),
                outcome: Box::new(outcome),
                to: r.to,
            },
        );
        Ok(())
    }

    /// Profile updates fleetd applied: the sum of the riders' ride counts.
    pub async fn profile_updates(api: &Api, operator: &str, rider_ids: &[String]) -> Result<u64> {
        let mut n = 0;
        for id in rider_ids {
            let v = api
                .get(operator, &format!("/v1/riders/{id}/profile"))
                .await
                .map_err(|e| anyhow!("{e}"))?;
            n += v.get("ride_count").and_then(Value::as_u64).unwrap_or(0);
        }
        Ok(n)
    }

    /// Ids of the simulated riders.
    pub fn rider_ids(&self) -> Vec<String> {
        self.riders.iter().map(|r| r.id.clone()).collect()
    }

    /// The API client and operator token (for the final queries).
    pub fn api(&self) -> (Api, String) {
        (self.api.clone(), self.operator.clone())
    }
}
