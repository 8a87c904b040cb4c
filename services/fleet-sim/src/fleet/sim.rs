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
//! commands, receives the set-point, acknowledges; the EMS rides the trip;
//! at lock the report is queued in the bike's durable outbox and delivered.
//! A bike is a parallel or a series-hybrid one (`--series-share`,
//! [`super::bikes`]): it takes its unlock command's set-point in its own
//! type's form, rides it as its type on the same rider's trip, and sends
//! its type's lock report (a series one without ψ).
//!
//! The ride's physics runs on a worker pool ([`super::physics`]) from the
//! moment the bike unlocks, while the loop goes on with other events. Its
//! lock event is placed in the queue once the result is in; the loop waits
//! for a ride only when the next event is later than the earliest time that
//! ride can end (its trip's duration: a ride ends when the trip is over and
//! the bike stands still), so events are processed in exactly the order a
//! sequential run would process them, on any number of workers.
//!
//! Failures: every call goes through [`super::link::Link`] (real-time
//! retries with backoff, fleetd's clock kept on ours). A rider whose request
//! finds fleetd unreachable tries again minutes later in simulated time (up
//! to [`MAX_REQUEST_ATTEMPTS`] attempts); a bike whose lock report cannot be
//! delivered keeps it in its outbox and flushes again later, until
//! [`FLUSH_GRACE_S`] after the run's last day (what is still queued then is
//! reported as `lock_reports_pending`). A fleetd that stays unreachable ends
//! the run with an error ([`super::link::MAX_UNREACHABLE_CALLS`]).
//!
//! Riders: a rider has at most one rental open, as fleetd enforces (it
//! answers 409 to a second). Each rider's wishes to ride are drawn
//! independently over the day, so one can fall while the rider is still on
//! the ride before; that wish waits and is made just after the ride's lock
//! ([`RiderRides`]), instead of being sent, refused and counted as a
//! reservation conflict and an unserved request.

use super::api::{Api, HttpError};
use super::bikes::{ByType, FleetSession, Outcome, Setpoint, bike_type, series_count};
use super::city::{Place, Request, RiderHabits, day_requests, make_riders, ride_duration_s};
use super::cores::Cores;
use super::link::{CallError, Link, LinkStats, rfc3339};
use super::outage::Proxy;
use super::physics::{Done, Job, Pool, Ridden};
use anyhow::{Context, Result, anyhow};
use bike_agent::backoff::Backoff;
use bike_agent::client::{BikeType, FleetClient, IdleReport};
use bike_agent::hal::SimulatedBike;
use bike_agent::outbox::{Durability, Outbox};
use bike_agent::series_bike::SimulatedSeriesBike;
use bike_agent::session::{Assist, Session, Trip};
use ems_core::params::BikeParams;
use ems_core::series::SeriesParams;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::Serialize;
use serde_json::{Value, json};
use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap};
use std::path::Path;
use std::time::Duration;
use tokio::sync::oneshot;

/// Attempts a rider makes to ride before giving up on a wish.
pub const MAX_REQUEST_ATTEMPTS: u32 = 6;

/// Simulated seconds after the run's last day during which bikes still try
/// to deliver their lock reports. Rides under way at the end lock within 45
/// minutes (the longest trip) and deliver at once if fleetd answers; a
/// fleetd that stays unreachable or keeps failing on a report used to have
/// the flushes rescheduled without end, so the run never finished.
pub const FLUSH_GRACE_S: f64 = 2.0 * 3600.0;

/// Simulated seconds after a ride's lock at which a wish to ride that fell
/// during the ride is made (the rider has arrived and asks again).
pub const DEFER_AFTER_LOCK_S: f64 = 60.0;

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
    /// Share of the bikes that are series-hybrid ones (a fraction, rounded
    /// to whole bikes, spread evenly: [`super::bikes::bike_type`]).
    pub series_share: f64,
    /// Controller on the bikes (π_s or the battery alone on a series bike).
    pub assist: Assist,
    /// Plant rate of the rides, Hz (10 Hz: see the foundation's rate test).
    pub rate_hz: f64,
    /// Riders (default 1.5 per bike: commuters make about two rides a day).
    pub riders: Option<usize>,
    /// Share of riders who take the bike fleetd recommends (the rest take the nearest).
    pub recommended_share: f64,
    /// Hours between a parked bike's idle reports.
    pub idle_report_h: f64,
    /// What the bikes' outboxes survive (see `--outbox-fsync`).
    pub outbox: Durability,
    /// Worker threads for the ride physics.
    pub threads: usize,
    /// Where the event loop and the physics workers run.
    pub cores: Cores,
    /// How long (real time) a call is retried before the simulation treats
    /// fleetd as unreachable and moves simulated time on.
    pub retry_for: Duration,
    /// How long (real time) a call that must succeed is retried before the
    /// run fails (registration, a ride in progress, the final counts; default
    /// [`super::link::HARD_BUDGET`]).
    pub hard_retry_for: Duration,
    /// A network outage over `[start_s, end_s)` of simulated time.
    pub outage_s: Option<(f64, f64)>,
}

/// What a network outage did.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct OutageStats {
    /// Rides that ended during the outage (their lock reports queued).
    pub rides_ended: u64,
    /// Ride requests that found fleetd unreachable.
    pub requests_failed: u64,
    /// Most lock reports queued in the outboxes at once during the outage.
    pub max_pending_reports: u64,
    /// Simulated hour at which the outboxes were empty again after the outage.
    pub drained_at_h: Option<f64>,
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
    /// Wishes to ride drawn from the demand (each counted once, however
    /// often it is retried or put off).
    pub requests_drawn: u64,
    /// Times a wish to ride fell while its rider was on a ride and was put
    /// off to just after the lock (not a conflict, not unserved; a wish put
    /// off again behind the next ride counts again).
    pub requests_deferred: u64,
    /// Reservations fleetd refused because it still had the rider's last
    /// rental open (its lock report not delivered yet): asked again later.
    pub rider_busy: u64,
    /// Wishes to ride retried or deferred to after the run's end, so never
    /// made (neither served nor unserved).
    pub requests_after_end: u64,
    /// Requests that failed for another reason (should be 0).
    pub errors: u64,
    /// Ride requests tried again later in simulated time (fleetd unreachable).
    pub request_retries: u64,
    /// Ride requests given up after [`MAX_REQUEST_ATTEMPTS`].
    pub requests_abandoned: u64,
    /// Outbox flushes tried again later in simulated time.
    pub flush_retries: u64,
    /// Flushes not tried again because the next try would fall more than
    /// [`FLUSH_GRACE_S`] after the run's end (their reports stay pending).
    pub flushes_abandoned: u64,
    /// Lock reports fleetd refused for good (dropped from the outbox; should be 0).
    pub lock_reports_dropped: u64,
    /// Idle reports that could not be delivered (not retried: the next one follows).
    pub idle_reports_failed: u64,
    /// Answers whose time was not the simulation's (fleetd restarted unnoticed).
    pub clock_mismatches: u64,
    /// What the link counted.
    pub link: LinkStats,
    /// What the outage did (if there was one).
    pub outage: OutageStats,
    /// SoC of every bike at the end.
    pub final_soc: Vec<f64>,
    /// Lowest SoC each bike reached.
    pub min_soc: Vec<f64>,
    /// Each bike's type.
    pub bike_types: Vec<BikeType>,
    /// Rides each bike completed (locked and reported).
    pub rides_per_bike: Vec<u64>,
    /// Fleet mean SoC sampled every hour.
    pub hourly_mean_soc: Vec<f64>,
    /// The same, over each type's bikes (empty for a type without bikes).
    pub hourly_mean_soc_by_type: ByType<Vec<f64>>,
    /// Lock reports still queued at the end.
    pub pending_reports: usize,
    /// Real time the event loop spent waiting for ride physics, s: what the
    /// physics workers hold the loop back (the rest of the run's wall time is
    /// the loop's own requests).
    pub physics_wait_s: f64,
}

#[derive(Debug)]
enum Kind {
    Request {
        req: Request,
        attempt: u32,
    },
    Lock {
        bike: usize,
        rider: usize,
        rental: String,
        setpoint: Box<Setpoint>,
        outcome: Box<Outcome>,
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

/// A ride whose physics is running on the pool.
struct InFlight {
    /// Earliest simulated time the ride can end.
    earliest_end_s: f64,
    /// The sequence number its lock event takes (reserved at unlock, so ties
    /// break as if the event had been queued then).
    seq: u64,
    t_start_s: f64,
    bike: usize,
    rider: usize,
    rental: String,
    setpoint: Box<Setpoint>,
    to: Place,
    result: oneshot::Receiver<Done>,
}

impl PartialEq for InFlight {
    fn eq(&self, o: &Self) -> bool {
        self.seq == o.seq
    }
}
impl Eq for InFlight {}
impl PartialOrd for InFlight {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for InFlight {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        self.earliest_end_s
            .total_cmp(&o.earliest_end_s)
            .then(self.seq.cmp(&o.seq))
    }
}

struct SimBike {
    id: String,
    session: FleetSession,
    /// Rides locked.
    rides: u64,
    last_t_s: f64,
    busy: bool,
    min_soc: f64,
    flush_attempts: u32,
    flush_scheduled: bool,
}

impl SimBike {
    /// Drain the idle load up to `t_s`.
    fn idle_to(&mut self, t_s: f64) {
        if !self.busy && t_s > self.last_t_s {
            self.session.idle(t_s - self.last_t_s);
            self.last_t_s = t_s;
        }
        self.min_soc = self.min_soc.min(self.session.soc());
    }
}

/// Mean SoC of `bikes` (`None` for none); a bike on a ride counts with its
/// charge at unlock.
fn mean_soc<'a>(bikes: impl Iterator<Item = &'a SimBike>) -> Option<f64> {
    let (n, sum) = bikes.fold((0usize, 0.0), |(n, sum), b| (n + 1, sum + b.session.soc()));
    (n > 0).then(|| sum / n as f64)
}

struct SimRider {
    id: String,
    token: String,
    habits: RiderHabits,
    rides: RiderRides,
}

/// A rider's open ride, as the simulation knows it, and the wishes to ride
/// that came while it was under way.
///
/// fleetd allows one open rental per rider. A wish made during the rider's
/// own ride used to be sent anyway: fleetd answered 409, the simulation took
/// it for another rider having taken the bike, tried two more bikes (409
/// again) and counted the rider unserved, though no bike was missing.
#[derive(Debug, Default)]
struct RiderRides {
    on_ride: bool,
    waiting: Vec<(Request, u32)>,
}

impl RiderRides {
    /// A wish to ride (its attempt number): returned to be made now, or kept
    /// (`None`) if the rider is on a ride.
    fn wish(&mut self, req: Request, attempt: u32) -> Option<(Request, u32)> {
        if self.on_ride {
            self.waiting.push((req, attempt));
            None
        } else {
            Some((req, attempt))
        }
    }

    /// The rider's ride started.
    fn started(&mut self) {
        self.on_ride = true;
    }

    /// The ride locked at `t_s`: the wishes kept meanwhile, each with the
    /// simulated time it is made again (in the order they came).
    fn locked(&mut self, t_s: f64) -> Vec<(f64, Request, u32)> {
        self.on_ride = false;
        self.waiting
            .drain(..)
            .map(|(req, attempt)| (t_s + DEFER_AFTER_LOCK_S, req, attempt))
            .collect()
    }
}

/// Whether a 409 to a reservation is fleetd's "one open rental per rider"
/// (the rider's last rental is still open there), not another rider's
/// reservation of the bike (`rentals_one_open_per_bike`). The problem's
/// `code` tells the two apart; its `detail` is for people and may change.
fn rider_has_open_rental(e: &HttpError) -> bool {
    e.code.as_deref() == Some("rentals_one_open_per_rider")
}

/// Why a wish to ride is made again later.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Again {
    /// fleetd was unreachable.
    Unreachable,
    /// fleetd still had the rider's previous rental open.
    RiderBusy,
}

/// The run.
pub struct FleetSim<'a> {
    cfg: &'a FleetConfig,
    api: Api,
    link: Link,
    bikes: Vec<SimBike>,
    bike_index: HashMap<String, usize>,
    riders: Vec<SimRider>,
    queue: BinaryHeap<Reverse<Event>>,
    in_flight: BinaryHeap<Reverse<InFlight>>,
    pool: Pool,
    seq: u64,
    requests_served: u64,
    run_id: String,
    pending_reports: u64,
    rng: Pcg64Mcg,
    out: FleetOutcome,
    progress: indicatif::ProgressBar,
}

/// Where the simulation talks to fleetd.
#[derive(Debug)]
pub struct Endpoints<'a> {
    /// Base URL of the clients (the outage relay's, if there is one).
    pub base_url: &'a str,
    /// Operator token.
    pub operator: &'a str,
    /// The outage relay.
    pub proxy: Option<Proxy>,
}

impl<'a> FleetSim<'a> {
    /// Register the fleet and the riders on the server.
    pub async fn setup(cfg: &'a FleetConfig, at: Endpoints<'_>, outbox_dir: &Path) -> Result<Self> {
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
        let base_url = at.base_url;
        let operator = at.operator;
        let api = Api::new(base_url);
        let outage = match (cfg.outage_s, at.proxy) {
            (Some((start, end)), Some(p)) => Some((start, end, p)),
            _ => None,
        };
        let mut link = Link::new(api.clone(), operator, cfg.seed, outage);
        let http = FleetClient::http_client();
        let mut rng = Pcg64Mcg::seed_from_u64(cfg.seed);
        // Idempotency keys (registrations, reservations) must not collide
        // with an earlier run's on the same (external) fleetd; they never
        // reach the results.
        let run_id = format!(
            "sim{:x}{:x}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos())
                .unwrap_or(0)
        );
        let mut bikes = Vec::with_capacity(cfg.bikes);
        let mut bike_index = HashMap::new();
        let series = series_count(cfg.bikes, cfg.series_share);
        for b in 0..cfg.bikes {
            let id = format!("sim-bike-{b:05}");
            let place = Place::random(&mut rng);
            let kind = bike_type(b, cfg.bikes, series);
            let mut body =
                json!({"id": id, "soc": cfg.soc_start, "lat": place.lat, "lon": place.lon});
            if kind == BikeType::Series {
                // Left out for a parallel bike: fleetd's default, and the
                // registration an all-parallel fleet always sent.
                body["bike_type"] = json!(kind.name());
            }
            let key = format!("{run_id}-bike-{b}");
            let token = register(&mut link, cfg.hard_retry_for, "/v1/bikes", &body, &key)
                .await
                .with_context(|| format!("registering {id}"))?;
            let outbox = Outbox::open_with(outbox_dir.join(format!("{id}.outbox")), cfg.outbox)?;
            let client = FleetClient::with_http(http.clone(), base_url, &id, &token);
            let (lat, lon) = (place.lat, place.lon);
            let session = match kind {
                BikeType::Parallel => FleetSession::Parallel(Session {
                    client,
                    outbox,
                    bike: SimulatedBike::new(BikeParams::default(), cfg.soc_start)?,
                    lat,
                    lon,
                }),
                BikeType::Series => FleetSession::Series(Session {
                    client,
                    outbox,
                    bike: SimulatedSeriesBike::new(SeriesParams::default(), cfg.soc_start)?,
                    lat,
                    lon,
                }),
            };
            bike_index.insert(id.clone(), b);
            bikes.push(SimBike {
                id,
                session,
                rides: 0,
                last_t_s: 0.0,
                busy: false,
                min_soc: cfg.soc_start,
                flush_attempts: 0,
                flush_scheduled: false,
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
            let body = json!({"id": id, "rider_type": h.kind.name()});
            let key = format!("{run_id}-rider-{i}");
            let token = register(&mut link, cfg.hard_retry_for, "/v1/riders", &body, &key)
                .await
                .with_context(|| format!("registering {id}"))?;
            riders.push(SimRider {
                id,
                token,
                habits: h,
                rides: RiderRides::default(),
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
            link,
            bikes,
            bike_index,
            riders,
            queue: BinaryHeap::new(),
            in_flight: BinaryHeap::new(),
            pool: Pool::new(cfg.threads, &cfg.cores),
            seq: 0,
            requests_served: 0,
            run_id,
            pending_reports: 0,
            rng,
            out: FleetOutcome::default(),
            progress,
        })
    }

    fn next_seq(&mut self) -> u64 {
        self.seq += 1;
        self.seq
    }

    fn push(&mut self, t_s: f64, kind: Kind) {
        let seq = self.next_seq();
        self.queue.push(Reverse(Event { t_s, seq, kind }));
    }

    /// Wait for every ride that can end before the next queued event and
    /// queue its lock event.
    async fn land_rides(&mut self) -> Result<()> {
        loop {
            let next_t = self.queue.peek().map(|Reverse(e)| e.t_s);
            let due = match (self.in_flight.peek(), next_t) {
                (Some(Reverse(r)), Some(t)) => r.earliest_end_s <= t,
                (Some(_), None) => true,
                (None, _) => false,
            };
            if !due {
                return Ok(());
            }
            let Some(Reverse(r)) = self.in_flight.pop() else {
                return Ok(());
            };
            let waiting = std::time::Instant::now();
            let done = r.result.await;
            self.out.physics_wait_s += waiting.elapsed().as_secs_f64();
            let Ridden {
                bike: bike_state,
                outcome,
            } = done
                .map_err(|_| anyhow!("a physics worker died"))?
                .map_err(|e| anyhow!("ride of {}: {e}", self.bikes[r.bike].id))?;
            let t_end = r.t_start_s + outcome.duration_s();
            anyhow::ensure!(
                t_end >= r.earliest_end_s,
                "a ride ended before its trip ({t_end} s < {} s)",
                r.earliest_end_s
            );
            let b = &mut self.bikes[r.bike];
            b.session
                .ridden(bike_state)
                .with_context(|| format!("ride of {}", b.id))?;
            // The ride's lowest charge, not only its ends' (a climb can dip
            // below both): `soc_min` and "ever below 5 %" count it.
            b.min_soc = b.min_soc.min(outcome.soc_min());
            self.queue.push(Reverse(Event {
                t_s: t_end,
                seq: r.seq,
                kind: Kind::Lock {
                    bike: r.bike,
                    rider: r.rider,
                    rental: r.rental,
                    setpoint: r.setpoint,
                    outcome: Box::new(outcome),
                    to: r.to,
                },
            }));
        }
    }

    /// Run every day; returns what was measured.
    pub async fn run(&mut self) -> Result<FleetOutcome> {
        let end_s = self.end_s();
        self.push(0.0, Kind::Day(0));
        self.push(0.0, Kind::Sample);
        let every = self.cfg.idle_report_h * 3600.0;
        for b in 0..self.bikes.len() {
            let offset = self.rng.random_range(0.0..every);
            self.push(offset, Kind::IdleReport { bike: b });
        }
        let mut outage_seen = false;
        loop {
            self.land_rides().await?;
            let Some(Reverse(ev)) = self.queue.pop() else {
                break;
            };
            if ev.t_s > end_s {
                // Rides under way at the end still lock (their reports count).
                match ev.kind {
                    Kind::Lock { .. } | Kind::Flush { .. } => {}
                    // A wish retried or deferred past the end is never made:
                    // counted, so every wish is accounted for.
                    Kind::Request { .. } => {
                        self.out.requests_after_end += 1;
                        continue;
                    }
                    _ => continue,
                }
            }
            self.link.advance(ev.t_s);
            outage_seen |= self.link.in_outage();
            match ev.kind {
                Kind::Day(d) => {
                    let mut rng = Pcg64Mcg::seed_from_u64(
                        self.cfg.seed.wrapping_mul(1_000_003).wrapping_add(d as u64),
                    );
                    let habits: Vec<RiderHabits> =
                        self.riders.iter().map(|r| r.habits.clone()).collect();
                    for r in day_requests(&habits, d, &mut rng) {
                        self.out.requests_drawn += 1;
                        self.push(r.t_s, Kind::Request { req: r, attempt: 0 });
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
                    // A bike on a ride counts with its charge at unlock.
                    let mean = mean_soc(self.bikes.iter()).context("a fleet without bikes")?;
                    self.out.hourly_mean_soc.push(mean);
                    for t in [BikeType::Parallel, BikeType::Series] {
                        let of_type = self.bikes.iter().filter(|b| b.session.bike_type() == t);
                        if let Some(m) = mean_soc(of_type) {
                            self.out.hourly_mean_soc_by_type.get_mut(t).push(m);
                        }
                    }
                    self.progress.set_position((t / 3600.0) as u64);
                    self.progress
                        .set_message(format!("{} rides, mean SoC {:.3}", self.out.rides, mean));
                    if t + 3600.0 <= end_s {
                        self.push(t + 3600.0, Kind::Sample);
                    }
                }
                Kind::Request { req, attempt } => {
                    match self.riders[req.rider].rides.wish(req, attempt) {
                        Some((req, attempt)) => self.serve(ev.t_s, req, attempt).await?,
                        None => self.out.requests_deferred += 1,
                    }
                }
                Kind::Lock {
                    bike,
                    rider,
                    rental,
                    setpoint,
                    outcome,
                    to,
                } => {
                    for (t, req, attempt) in self.riders[rider].rides.locked(ev.t_s) {
                        self.push(t, Kind::Request { req, attempt });
                    }
                    let b = &mut self.bikes[bike];
                    b.session.move_to(to.lat, to.lon);
                    let report = b
                        .session
                        .lock_report(&setpoint, &outcome, &rfc3339(ev.t_s))
                        .with_context(|| format!("lock of {}", b.id))?;
                    let queued_before = b.session.queued();
                    b.session.queue_lock(&rental, &report)?;
                    b.busy = false;
                    b.last_t_s = ev.t_s;
                    b.rides += 1;
                    self.outbox_changed(bike, queued_before);
                    self.out.rides += 1;
                    if !self.bikes[bike].flush_scheduled {
                        self.flush(bike, ev.t_s).await?;
                    }
                    if self.link.in_outage() {
                        self.out.outage.rides_ended += 1;
                        self.out.outage.max_pending_reports = self
                            .out
                            .outage
                            .max_pending_reports
                            .max(self.pending_reports);
                    }
                }
                Kind::Flush { bike } => {
                    self.bikes[bike].flush_scheduled = false;
                    self.flush(bike, ev.t_s).await?;
                }
                Kind::IdleReport { bike } => {
                    let t = ev.t_s;
                    self.idle_report(bike, t).await?;
                    if t + every <= end_s {
                        self.push(t + every, Kind::IdleReport { bike });
                    }
                }
            }
            if outage_seen
                && !self.link.in_outage()
                && self.pending_reports == 0
                && self.out.outage.drained_at_h.is_none()
            {
                self.out.outage.drained_at_h = Some(ev.t_s / 3600.0);
            }
        }
        self.progress.finish_and_clear();
        for b in &mut self.bikes {
            b.idle_to(end_s);
        }
        self.out.final_soc = self.bikes.iter().map(|b| b.session.soc()).collect();
        self.out.min_soc = self.bikes.iter().map(|b| b.min_soc).collect();
        self.out.bike_types = self.bikes.iter().map(|b| b.session.bike_type()).collect();
        self.out.rides_per_bike = self.bikes.iter().map(|b| b.rides).collect();
        self.out.pending_reports = self.bikes.iter().map(|b| b.session.queued()).sum();
        self.out.link = self.link.stats;
        Ok(self.out.clone())
    }

    async fn idle_report(&mut self, bike: usize, t: f64) -> Result<()> {
        let b = &mut self.bikes[bike];
        if b.busy {
            return Ok(());
        }
        b.idle_to(t);
        let (lat, lon) = b.session.position();
        let report = IdleReport {
            soc: b.session.soc(),
            lat,
            lon,
            fault: None,
        };
        let client = self.bikes[bike].session.client();
        match self
            .link
            .call(self.cfg.retry_for, async || {
                client.idle_report(&report).await
            })
            .await
        {
            Ok(()) => {}
            Err(CallError::Unreachable(_)) => self.out.idle_reports_failed += 1,
            Err(CallError::Refused(e)) => {
                tracing::warn!(bike = %self.bikes[bike].id, error = %e, "idle report refused");
                self.out.errors += 1;
            }
            Err(e @ (CallError::Clock(_) | CallError::Down(_))) => return Err(e.into()),
        }
        Ok(())
    }

    /// Bike `bike`'s outbox held `before` reports and may hold another
    /// number now: keep the fleet's count of queued reports on the outboxes.
    ///
    /// The count follows the outbox itself, not a flush's statistics: a flush
    /// that delivered some reports and then failed (a held report behind
    /// them, or fleetd gone mid-flush and the call retried) returns an error
    /// or the last try's statistics only, so counting deliveries from them
    /// missed some and could leave the outage's `drained_at_h` unset.
    fn outbox_changed(&mut self, bike: usize, before: usize) {
        let now = self.bikes[bike].session.queued();
        self.pending_reports = (self.pending_reports + now as u64).saturating_sub(before as u64);
    }

    /// Deliver a bike's outbox; while fleetd is unreachable try again later
    /// in simulated time, with backoff, until [`FLUSH_GRACE_S`] after the
    /// run's end.
    async fn flush(&mut self, bike: usize, t_s: f64) -> Result<()> {
        let before = self.bikes[bike].session.queued();
        let session = &mut self.bikes[bike].session;
        let res = self
            .link
            .call(self.cfg.retry_for, async || session.flush_outbox().await)
            .await;
        self.outbox_changed(bike, before);
        let end_s = self.end_s();
        match res {
            Ok(stats) => {
                let b = &mut self.bikes[bike];
                b.flush_attempts = 0;
                self.out.lock_reports_dropped += stats.dropped as u64;
                Ok(())
            }
            Err(CallError::Unreachable(e)) => {
                let b = &mut self.bikes[bike];
                tracing::debug!(bike = %b.id, error = %e, "lock report not delivered; retrying later");
                let delay = sim_backoff(
                    30.0,
                    600.0,
                    self.cfg.seed ^ (bike as u64).wrapping_mul(0x9e37_79b9),
                    b.flush_attempts,
                );
                if t_s + delay > end_s + FLUSH_GRACE_S {
                    // The run and its grace period are over: what is still
                    // queued stays in the outbox and is reported as pending.
                    tracing::warn!(bike = %b.id, pending = b.session.queued(), "lock reports not delivered by the end of the grace period");
                    self.out.flushes_abandoned += 1;
                    return Ok(());
                }
                b.flush_attempts += 1;
                b.flush_scheduled = true;
                self.out.flush_retries += 1;
                self.push(t_s + delay, Kind::Flush { bike });
                Ok(())
            }
            Err(e) => Err(anyhow!("delivering {}'s outbox: {e}", self.bikes[bike].id)),
        }
    }

    /// End of the run's last day, simulated seconds.
    fn end_s(&self) -> f64 {
        self.cfg.days as f64 * 86_400.0
    }

    /// This request could not be made now (`why`): the rider asks again later.
    fn retry_request(&mut self, t_s: f64, req: Request, attempt: u32, why: Again) {
        if why == Again::Unreachable && self.link.in_outage() {
            self.out.outage.requests_failed += 1;
        }
        if attempt + 1 >= MAX_REQUEST_ATTEMPTS {
            self.out.requests_abandoned += 1;
            return;
        }
        let delay = sim_backoff(
            120.0,
            900.0,
            self.cfg.seed ^ (req.rider as u64).wrapping_mul(0x2545_f491) ^ req.t_s.to_bits(),
            attempt,
        );
        match why {
            Again::Unreachable => self.out.request_retries += 1,
            Again::RiderBusy => self.out.rider_busy += 1,
        }
        self.push(
            t_s + delay,
            Kind::Request {
                req,
                attempt: attempt + 1,
            },
        );
    }

    /// One rider's wish to ride: find, reserve, unlock, ride.
    async fn serve(&mut self, t_s: f64, r: Request, attempt: u32) -> Result<()> {
        self.requests_served += 1;
        let serial = self.requests_served;
        let token = self.riders[r.rider].token.clone();
        let budget = self.cfg.retry_for;
        let mut mismatches = 0;
        let (rental_id, b) = 'reserve: loop {
            let path = format!(
                "/v1/bikes/nearby?lat={}&lon={}&radius_m=1500&limit=10",
                r.from.lat, r.from.lon
            );
            let api = &self.api;
            let list = match self
                .link
                .call(budget, async || api.get(&token, &path).await)
                .await
            {
                Ok(v) => v,
                Err(CallError::Unreachable(_)) => {
                    self.retry_request(t_s, r, attempt, Again::Unreachable);
                    return Ok(());
                }
                Err(CallError::Refused(e)) => {
                    tracing::warn!(error = %e, "nearby failed");
                    self.out.errors += 1;
                    return Ok(());
                }
                Err(e) => return Err(e.into()),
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
            for (i, (bike_id, _)) in candidates.iter().take(3).enumerate() {
                let key = format!("{}-{serial}-{mismatches}-{i}", self.run_id);
                let body = json!({"bike_id": bike_id});
                let api = &self.api;
                let rental = match self
                    .link
                    .call(budget, async || {
                        api.post_idempotent(&token, "/v1/reservations", &body, &key)
                            .await
                    })
                    .await
                {
                    Ok(v) => v,
                    Err(CallError::Refused(e)) if rider_has_open_rental(&e) => {
                        // Not the bike: the rider's last rental is still open
                        // at fleetd. Any bike would be refused; ask later.
                        self.retry_request(t_s, r, attempt, Again::RiderBusy);
                        return Ok(());
                    }
                    Err(CallError::Refused(HttpError { status: 409, .. })) => {
                        self.out.reservation_conflicts += 1;
                        continue;
                    }
                    Err(CallError::Unreachable(_)) => {
                        self.retry_request(t_s, r, attempt, Again::Unreachable);
                        return Ok(());
                    }
                    Err(CallError::Refused(e)) => {
                        tracing::warn!(error = %e, "reservation failed");
                        self.out.errors += 1;
                        return Ok(());
                    }
                    Err(e) => return Err(e.into()),
                };
                let rental_id = rental["id"]
                    .as_str()
                    .ok_or_else(|| anyhow!("rental without id: {rental}"))?
                    .to_string();
                if !same_time(&rental["reserved_at"], t_s) {
                    // fleetd restarted after our last clock move and no call
                    // noticed: it reserved at its start time. Undo, resync, redo.
                    self.out.clock_mismatches += 1;
                    mismatches += 1;
                    anyhow::ensure!(
                        mismatches < 5,
                        "fleetd's clock keeps disagreeing with the simulation's"
                    );
                    self.link.desync();
                    let api = &self.api;
                    let path = format!("/v1/rentals/{rental_id}/cancel");
                    match self
                        .link
                        .call(self.cfg.hard_retry_for, async || {
                            api.post(&token, &path, &json!({})).await
                        })
                        .await
                    {
                        Ok(_) | Err(CallError::Refused(_)) => {}
                        Err(e) => return Err(e.into()),
                    }
                    continue 'reserve;
                }
                let bike_id = rental["bike_id"].as_str().unwrap_or_default().to_string();
                let Some(&b) = self.bike_index.get(&bike_id) else {
                    return Err(anyhow!(
                        "fleetd reserved a bike the simulation does not know: {bike_id}"
                    ));
                };
                break 'reserve (rental_id, b);
            }
            self.out.unserved += 1;
            return Ok(());
        };
        // From here the rider stands at the reserved bike: calls are retried
        // until fleetd answers (or the run gives up after `hard_retry_for`).
        let api = &self.api;
        let path = format!("/v1/rentals/{rental_id}/unlock");
        let unlocked = self
            .link
            .call(self.cfg.hard_retry_for, async || {
                api.post(&token, &path, &json!({})).await
            })
            .await;
        match unlocked {
            Ok(v) => {
                if !same_time(&v["unlock_requested_at"], t_s) {
                    self.out.clock_mismatches += 1;
                    self.link.desync();
                }
            }
            Err(CallError::Refused(e)) => {
                tracing::warn!(error = %e, "unlock request failed");
                self.out.errors += 1;
                return Ok(());
            }
            Err(e) => return Err(anyhow!("unlocking {rental_id}: {e}")),
        }
        let kind = self.riders[r.rider].habits.kind;
        self.bikes[b].idle_to(t_s);
        // The bike learns of the unlock by polling its commands, and takes
        // the set-point in its own type's form.
        let client = self.bikes[b].session.client();
        let cmds = self
            .link
            .call(self.cfg.hard_retry_for, async || {
                client.poll_commands(0.0).await
            })
            .await
            .map_err(|e| anyhow!("command poll: {e}"))?;
        let Some(cmd) = cmds.into_iter().find(|c| c.rental_id == rental_id) else {
            return Err(anyhow!(
                "bike {} got no unlock command for {rental_id}",
                self.bikes[b].id
            ));
        };
        let setpoint = self.bikes[b]
            .session
            .setpoint_of(&cmd)
            .with_context(|| format!("the unlock command of {}", self.bikes[b].id))?;
        let started = self
            .link
            .call(self.cfg.hard_retry_for, async || {
                client.ack_unlocked(&rental_id).await
            })
            .await;
        if let Err(e) = started {
            return Err(anyhow!("unlock ack: {e}"));
        }
        let seed = self.rng.random::<u64>();
        let trip_s = ride_duration_s(kind, &r.from, &r.to);
        let trip = Trip {
            rider: kind,
            duration_s: trip_s,
            seed,
            rate_hz: self.cfg.rate_hz,
        };
        let bike = &mut self.bikes[b];
        bike.busy = true;
        // The bike rides on a worker; a parked copy at its unlock charge stays here.
        let riding = bike.session.take_for_ride();
        let result = self.pool.submit(Job {
            bike: riding,
            setpoint,
            trip,
            assist: self.cfg.assist,
        });
        let setpoint = Box::new(setpoint);
        self.riders[r.rider].rides.started();
        let seq = self.next_seq();
        self.in_flight.push(Reverse(InFlight {
            // A ride ends once its trip is over and the bike stands still; a
            // step of slack for the trip's own rounding.
            earliest_end_s: t_s + trip_s - 1.0,
            seq,
            t_start_s: t_s,
            bike: b,
            rider: r.rider,
            rental: rental_id,
            setpoint,
            to: r.to,
            result,
        }));
        Ok(())
    }

    /// Profile updates fleetd applied (the sum of the riders' ride counts),
    /// completed rentals and 5xx answers from its metrics.
    pub async fn server_counts(&mut self) -> Result<ServerCounts> {
        self.link.end_outage();
        let mut applied = 0;
        let api = &self.api;
        let operator = self.link.operator().to_string();
        for r in &self.riders {
            let path = format!("/v1/riders/{}/profile", r.id);
            let v = self
                .link
                .call(self.cfg.hard_retry_for, async || {
                    api.get(&operator, &path).await
                })
                .await
                .map_err(|e| anyhow!("{e}"))?;
            applied += v.get("ride_count").and_then(Value::as_u64).unwrap_or(0);
        }
        let metrics = self
            .link
            .call(self.cfg.hard_retry_for, async || {
                api.get(&operator, "/metrics").await
            })
            .await
            .map(|v| v.as_str().unwrap_or_default().to_string())
            .unwrap_or_default();
        let server_5xx: u64 = metrics
            .lines()
            .filter(|l| l.starts_with("fleetd_http_requests_total") && l.contains("status=\"5"))
            .filter_map(|l| l.rsplit(' ').next()?.parse::<u64>().ok())
            .sum();
        let rentals_completed: u64 = metrics
            .lines()
            .find(|l| l.starts_with("fleetd_rentals{state=\"completed\"}"))
            .and_then(|l| l.rsplit(' ').next()?.parse().ok())
            .unwrap_or(0);
        Ok(ServerCounts {
            lock_reports_applied: applied,
            rentals_completed,
            server_5xx,
        })
    }

    /// Number of simulated riders.
    pub fn riders(&self) -> usize {
        self.riders.len()
    }
}

/// What fleetd counted at the end.
#[derive(Debug, Clone, Copy)]
pub struct ServerCounts {
    /// Profile updates applied (sum of the riders' ride counts).
    pub lock_reports_applied: u64,
    /// Completed rentals.
    pub rentals_completed: u64,
    /// 5xx answers (since fleetd's last start).
    pub server_5xx: u64,
}

/// Register a bike or a rider (`POST path` with `body`) under the
/// `Idempotency-Key` `key`; its token.
///
/// The call is retried when an answer is lost (fleetd restarting, say).
/// Without a key the retry met "a bike with this id exists" (409) and the run
/// failed although the bike was there; with one, fleetd answers the retry as
/// the first request (200, the same subject) with a fresh token, revoking the
/// token of the answer that was lost. The registration's answer carries the
/// subject's first token, so no separate `POST /v1/tokens` is made (its
/// retries left a live token nobody held).
async fn register(
    link: &mut Link,
    budget: Duration,
    path: &str,
    body: &Value,
    key: &str,
) -> Result<String> {
    let api = link.api.clone();
    let operator = link.operator().to_string();
    let v = link
        .call(budget, async || {
            api.post_idempotent(&operator, path, body, key).await
        })
        .await
        .map_err(|e| anyhow!("{e}"))?;
    v.get("token")
        .and_then(Value::as_str)
        .map(String::from)
        .ok_or_else(|| anyhow!("registration answer without `token`: {v}"))
}

/// Whether an RFC 3339 time in an answer is simulated time `t_s`.
fn same_time(v: &Value, t_s: f64) -> bool {
    let want = (t_s * 1000.0).round() as i64;
    let start: chrono::DateTime<chrono::Utc> =
        super::link::SIM_START.parse().expect("a valid constant");
    v.as_str()
        .and_then(|s| chrono::DateTime::parse_from_rfc3339(s).ok())
        .is_some_and(|t| (t.to_utc() - start).num_milliseconds() == want)
}

/// The `attempt`-th delay of a full-jitter backoff in simulated seconds
/// (seeded: the run replays exactly).
fn sim_backoff(base_s: f64, cap_s: f64, seed: u64, attempt: u32) -> f64 {
    let mut b = Backoff::new(
        Duration::from_secs_f64(base_s),
        Duration::from_secs_f64(cap_s),
        seed,
    );
    let mut d = b.next_delay();
    for _ in 0..attempt {
        d = b.next_delay();
    }
    // Never zero: the retry must come after the failure.
    d.as_secs_f64().max(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fleet::server::Server;

    fn request(rider: usize, t_s: f64) -> Request {
        let at = Place {
            lat: 45.47,
            lon: 9.19,
        };
        Request {
            t_s,
            rider,
            from: at,
            to: at,
        }
    }

    #[test]
    fn a_wish_made_during_the_riders_own_ride_waits_for_its_lock() {
        let mut r = RiderRides::default();
        assert!(r.wish(request(0, 100.0), 0).is_some(), "free: made now");
        r.started();
        assert!(r.wish(request(0, 400.0), 0).is_none(), "on a ride: kept");
        assert!(r.wish(request(0, 500.0), 2).is_none());
        let again = r.locked(1_000.0);
        let times: Vec<(f64, f64, u32)> = again.iter().map(|(t, q, a)| (*t, q.t_s, *a)).collect();
        assert_eq!(
            times,
            [
                (1_000.0 + DEFER_AFTER_LOCK_S, 400.0, 0),
                (1_000.0 + DEFER_AFTER_LOCK_S, 500.0, 2)
            ]
        );
        assert!(r.locked(2_000.0).is_empty(), "each wish is made again once");
        assert!(r.wish(request(0, 2_100.0), 0).is_some(), "free again");
    }

    fn block_on<F: std::future::Future>(f: F) -> F::Output {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
            .block_on(f)
    }

    fn bike_body(id: &str) -> Value {
        json!({"id": id, "soc": 0.6, "lat": 45.47, "lon": 9.19})
    }

    /// A registration whose answer was lost is sent again with the same key:
    /// fleetd answers it as the first (the same bike, a working token)
    /// instead of "a bike with this id exists", which failed the run.
    #[test]
    fn a_registration_sent_again_is_the_same_registration() {
        block_on(async {
            let server = Server::in_process(&[]).await.unwrap();
            let api = Api::new(&server.base_url);
            let mut link = Link::new(api.clone(), &server.operator_token, 1, None);
            let budget = Duration::from_secs(10);
            let body = bike_body("sim-bike-00000");
            let first = register(&mut link, budget, "/v1/bikes", &body, "run1-bike-0")
                .await
                .unwrap();
            let again = register(&mut link, budget, "/v1/bikes", &body, "run1-bike-0")
                .await
                .unwrap();
            assert_ne!(first, again, "a fresh token for the retry");
            let bikes = api.get(&server.operator_token, "/v1/bikes").await.unwrap();
            let n = bikes
                .as_array()
                .or_else(|| bikes.get("bikes").and_then(Value::as_array))
                .map(Vec::len);
            assert_eq!(n, Some(1), "{bikes}");
            let body = json!({"id": "sim-rider-00000", "rider_type": "fit"});
            register(&mut link, budget, "/v1/riders", &body, "run1-rider-0")
                .await
                .unwrap();
            let token = register(&mut link, budget, "/v1/riders", &body, "run1-rider-0")
                .await
                .unwrap();
            // The retry's token is the rider's: it reserves.
            api.post_idempotent(
                &token,
                "/v1/reservations",
                &json!({"bike_id": "sim-bike-00000"}),
                "k1",
            )
            .await
            .unwrap();
            drop(link);
            server.shutdown().await.unwrap();
        });
    }

    /// fleetd's two 409s to a reservation, told apart as the simulation does
    /// (by the problem's code, which is fleetd's, so a real fleetd is asked).
    #[test]
    fn the_riders_open_rental_is_told_from_a_taken_bike() {
        block_on(async {
            let server = Server::in_process(&[]).await.unwrap();
            let api = Api::new(&server.base_url);
            let mut link = Link::new(api.clone(), &server.operator_token, 1, None);
            let budget = Duration::from_secs(10);
            for (i, id) in ["b0", "b1"].iter().enumerate() {
                register(
                    &mut link,
                    budget,
                    "/v1/bikes",
                    &bike_body(id),
                    &format!("b{i}"),
                )
                .await
                .unwrap();
            }
            let mut riders = vec![];
            for i in 0..2 {
                let body = json!({"id": format!("r{i}"), "rider_type": "fit"});
                riders.push(
                    register(&mut link, budget, "/v1/riders", &body, &format!("r{i}"))
                        .await
                        .unwrap(),
                );
            }
            let reserve = async |token: &str, bike: &str, key: &str| {
                api.post_idempotent(token, "/v1/reservations", &json!({"bike_id": bike}), key)
                    .await
            };
            reserve(&riders[0], "b0", "k0").await.unwrap();
            let busy = reserve(&riders[0], "b1", "k1").await.unwrap_err();
            assert!(rider_has_open_rental(&busy), "{busy}");
            let taken = reserve(&riders[1], "b0", "k2").await.unwrap_err();
            assert_eq!(taken.status, 409, "{taken}");
            assert_eq!(
                taken.code.as_deref(),
                Some("rentals_one_open_per_bike"),
                "{taken}"
            );
            assert!(!rider_has_open_rental(&taken), "{taken}");
            drop(link);
            server.shutdown().await.unwrap();
        });
    }
}
