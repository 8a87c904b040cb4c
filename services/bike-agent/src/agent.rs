//! The standalone agent: one simulated bike against a real server, in real
//! time, built from the [`Session`] steps.
//!
//! Loop: deliver the outbox (backing off on failure, without blocking new
//! rentals), long-poll for commands, and for an unlock: acknowledge it
//! (retrying transient failures until the reservation expires), ride, queue
//! the lock report durably, deliver it. Idle drain and periodic idle reports
//! in between. The simulated ride is computed as fast as the CPU allows
//! (a 20-minute ride takes milliseconds); `--realtime` paces it instead.

use crate::backoff::Backoff;
use crate::client::{ClientError, IdleReport, LockReport, UnlockCommand, lock_path, unlocked_path};
use crate::session::{AgentBike, Assist, Session, SessionError, Trip, lock_key};
use crate::unconfirmed::Unconfirmed;
use ems_core::rider::RiderType;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde_json::Value;
use std::collections::VecDeque;
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// Settings of the standalone agent.
#[derive(Debug, Clone)]
pub struct AgentConfig {
    /// Long-poll window, s.
    pub poll_wait_s: f64,
    /// Period of idle reports.
    pub idle_report_every: Duration,
    /// Control rate of the simulated ride, Hz.
    pub rate_hz: f64,
    /// Seed of the simulated riders.
    pub seed: u64,
    /// Which controller rides.
    pub assist: Assist,
    /// Pace the simulated ride in real time instead of computing it at once.
    pub realtime: bool,
    /// Fault injection for tests: exit with status 3 right after the lock
    /// report is queued, before it is sent (a crash between lock and
    /// acknowledgement).
    pub crash_after_queue: bool,
    /// Attempts of each retried POST: the unlock acknowledgement and a lock
    /// report sent without the outbox (12: about a minute with the 5 s
    /// backoff cap).
    pub retry_attempts: u32,
    /// Shortest command-poll cycle when the server has nothing to say (1 s).
    /// A long poll normally takes `poll_wait_s`; a server or proxy that
    /// answers at once, a window of 0 (`--poll-wait-s 0`, or shortened to 0
    /// by a server's 422s) would otherwise have the bike poll as fast as the
    /// network allows: the idle budget spent on the radio, the server hammered.
    pub min_poll_interval: Duration,
    /// How long after a server's 422 shortened the long-poll window the agent
    /// asks for twice the window again, up to `poll_wait_s` (10 min). A
    /// server's limit can rise (a replica restarted with a longer
    /// `LONG_POLL_MAX_S`, a proxy replaced); without this a bike that once met
    /// a short limit polled at the shortest window for the rest of its life.
    /// A limit that stays costs one refused poll per period.
    pub poll_regrow_after: Duration,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            poll_wait_s: 25.0,
            idle_report_every: Duration::from_secs(15 * 60),
            rate_hz: 10.0,
            seed: 1,
            assist: Assist::Ems,
            realtime: false,
            crash_after_queue: false,
            retry_attempts: 12,
            min_poll_interval: Duration::from_secs(1),
            poll_regrow_after: Duration::from_secs(600),
        }
    }
}

/// Run until `shutdown` turns true. The bike's type (`B`: a parallel
/// [`crate::hal::SimulatedBike`] or a [`crate::series_bike::SimulatedSeriesBike`])
/// decides which unlock commands it takes and how it rides them.
pub async fn run<B: AgentBike>(
    session: &mut Session<B>,
    cfg: &AgentConfig,
    mut shutdown: watch::Receiver<bool>,
) -> Result<(), SessionError> {
    let mut rng = Pcg64Mcg::seed_from_u64(cfg.seed);
    let mut outbox_backoff = Backoff::new(
        Duration::from_millis(200),
        Duration::from_secs(60),
        cfg.seed ^ 1,
    );
    let mut poll_backoff = Backoff::new(
        Duration::from_millis(200),
        Duration::from_secs(30),
        cfg.seed ^ 2,
    );
    let mut idle_backoff = Backoff::new(
        Duration::from_secs(1),
        Duration::from_secs(300),
        cfg.seed ^ 3,
    );
    let mut next_outbox_try = Instant::now();
    let mut next_idle_try = Instant::now();
    let mut last_idle = Instant::now();
    // None: the first idle report is due at once. (An instant one period
    // back panicked for a period longer than the time since boot.)
    let mut last_report: Option<Instant> = None;
    let mut ridden = VecDeque::new();
    // Left by an earlier run that could not ask the server in time.
    let mut unconfirmed = Unconfirmed::<B::Setpoint>::open_for(session.outbox.path());
    let mut poll_wait_s = cfg.poll_wait_s;
    // When a 422 last shortened `poll_wait_s`, or it was last grown back.
    let mut window_changed = Instant::now();
    while !*shutdown.borrow() {
        if !unconfirmed.is_empty() {
            reconcile(session, &mut rng, cfg, &mut unconfirmed, &shutdown).await;
        }
        if !session.outbox.is_empty() && Instant::now() >= next_outbox_try {
            match session.flush_outbox().await {
                Ok(stats) => {
                    outbox_backoff.reset();
                    if stats.delivered > 0 {
                        tracing::info!(delivered = stats.delivered, "outbox delivered");
                    }
                }
                Err(e) => {
                    let wait =
                        outbox_backoff.next_delay_at_least(e.retry_after().unwrap_or_default());
                    tracing::warn!(error = %e, retry_in_ms = wait.as_millis() as u64, pending = session.outbox.len(), "outbox delivery failed");
                    next_outbox_try = Instant::now() + wait;
                }
            }
        }
        // Idle drain by wall time.
        session.bike.idle(last_idle.elapsed().as_secs_f64());
        last_idle = Instant::now();
        if last_report.is_none_or(|t| t.elapsed() >= cfg.idle_report_every)
            && Instant::now() >= next_idle_try
        {
            let report = IdleReport {
                soc: session.bike.soc(),
                lat: session.lat,
                lon: session.lon,
                fault: None,
            };
            match session.client.idle_report(&report).await {
                Ok(()) => {
                    last_report = Some(Instant::now());
                    idle_backoff.reset();
                }
                Err(e) => {
                    // Backed off, not retried on every turn of the loop.
                    let wait =
                        idle_backoff.next_delay_at_least(e.retry_after().unwrap_or_default());
                    tracing::warn!(error = %e, retry_in_ms = wait.as_millis() as u64, "idle report failed");
                    next_idle_try = Instant::now() + wait;
                }
            }
        }
        // A report waits in the outbox: the poll ends in time for its next
        // try (but lasts 2 s at least). Cut to 2 s for as long as a report was
        // held (a 403, a server failing on it), it polled 12 times as often
        // as the 25 s window while the outbox tried once a minute.
        let wait_s = if session.outbox.is_empty() {
            poll_wait_s
        } else {
            let until_retry = next_outbox_try.saturating_duration_since(Instant::now());
            poll_wait_s.min(until_retry.as_secs_f64().max(2.0))
        };
        let poll_started = Instant::now();
        let polled = tokio::select! {
            r = session.client.poll_commands(wait_s) => r,
            _ = shutdown.changed() => break,
        };
        match polled {
            Ok(cmds) => {
                if poll_wait_s < cfg.poll_wait_s
                    && window_changed.elapsed() >= cfg.poll_regrow_after
                {
                    poll_wait_s = (poll_wait_s * 2.0).max(1.0).min(cfg.poll_wait_s);
                    window_changed = Instant::now();
                    tracing::info!(wait_s = poll_wait_s, "long poll window grown back");
                }
                let mut taken = cmds.is_empty();
                for cmd in &cmds {
                    taken |= handle_unlock(
                        session,
                        cfg,
                        &mut rng,
                        &mut ridden,
                        &mut unconfirmed,
                        cmd,
                        &shutdown,
                    )
                    .await?;
                }
                if taken {
                    poll_backoff.reset();
                    let early = cfg.min_poll_interval.saturating_sub(poll_started.elapsed());
                    if cmds.is_empty() && !early.is_zero() {
                        tokio::select! {
                            _ = tokio::time::sleep(early) => {}
                            _ = shutdown.changed() => break,
                        }
                    }
                } else {
                    // Every command was refused, and the server offers it again
                    // at once until the reservation expires: without a pause the
                    // bike would poll as fast as the network allows.
                    tokio::select! {
                        _ = tokio::time::sleep(poll_backoff.next_delay()) => {}
                        _ = shutdown.changed() => break,
                    }
                }
            }
            Err(ClientError::Status {
                status: 422,
                detail,
                code,
                ..
            }) if wait_s > 0.0 && code == POLL_WINDOW_TOO_LONG => {
                // The server allows shorter polls than asked (its LONG_POLL_MAX_S):
                // halve the window, down to a plain poll, rather than be refused
                // forever and never see an unlock. Only for that cause: any
                // other 422 (a server that refuses the query for a reason of its
                // own) leaves the window alone and backs off like other errors.
                poll_wait_s = if wait_s > 1.0 { wait_s / 2.0 } else { 0.0 };
                window_changed = Instant::now();
                tracing::warn!(%detail, wait_s = poll_wait_s, "long poll refused; shortening it");
            }
            Err(e) => {
                let wait = poll_backoff.next_delay_at_least(e.retry_after().unwrap_or_default());
                tracing::warn!(error = %e, retry_in_ms = wait.as_millis() as u64, "command poll failed");
                tokio::select! {
                    _ = tokio::time::sleep(wait) => {}
                    _ = shutdown.changed() => break,
                }
            }
        }
    }
    Ok(())
}

/// fleetd's problem code for a long-poll window above its `LONG_POLL_MAX_S`.
const POLL_WINDOW_TOO_LONG: &str = "poll_window_too_long";

/// How many rentals the agent remembers having ridden.
const RIDDEN_KEPT: usize = 16;

/// Acknowledge, ride, queue and deliver one rental; false if the lock stayed
/// closed.
///
/// A command for another bike type, or whose set-point does not decode as
/// this bike's, keeps the lock closed (and is not acknowledged), as one whose
/// set-point fails validation does.
///
/// The set-point is checked before the acknowledgement: once acknowledged the
/// server counts the ride as started, and a ride that then cannot run leaves
/// the rider at an open bike with no EMS and the rental without a lock report.
/// A command for a rental in `ridden` (a stale read listing it again; fleetd
/// answers a repeated acknowledgement with 200) is ignored: the lock must not
/// open again for a ride that is over. So is one whose lock report is still
/// queued: `ridden` is empty after a restart, and a ride `reconcile` closed
/// is in no `ridden`; riding it again, the bike found its report already
/// queued and threw away the one of the ride it had just made.
async fn handle_unlock<B: AgentBike>(
    session: &mut Session<B>,
    cfg: &AgentConfig,
    rng: &mut Pcg64Mcg,
    ridden: &mut VecDeque<String>,
    unconfirmed: &mut Unconfirmed<B::Setpoint>,
    cmd: &UnlockCommand<Value>,
    stop: &watch::Receiver<bool>,
) -> Result<bool, SessionError> {
    if ridden.contains(&cmd.rental_id) || session.outbox.contains(&lock_key(&cmd.rental_id)) {
        tracing::warn!(rental = %cmd.rental_id, "unlock command for a rental already ridden; ignored");
        return Ok(false);
    }
    let cmd: UnlockCommand<B::Setpoint> = match cmd.decode_for(B::BIKE_TYPE) {
        Ok(cmd) => cmd,
        Err(e) => {
            tracing::error!(rental = %cmd.rental_id, error = %e, "unusable unlock command; staying locked");
            return Ok(false);
        }
    };
    if let Err(e) = session.bike.check_setpoint(&cmd.setpoint) {
        tracing::error!(rental = %cmd.rental_id, error = %e, "unusable set-point; staying locked");
        return Ok(false);
    }
    // Remembered on disk from before the acknowledgement until the lock
    // report is queued: an agent that dies in between (mid-ride, or with the
    // acknowledgement unanswered) asks the server at its next start
    // (`reconcile`) and closes a ride the server started, instead of leaving
    // the rental open and the bike unlisted for `LOST_CONTACT_AFTER_S`.
    unconfirmed.add(&cmd.rental_id, cmd.setpoint.clone());
    let settled = |u: &mut Unconfirmed<B::Setpoint>| u.retain(|e| e.rental_id != cmd.rental_id);
    // Retried, across the reservation's expiry too: fleetd's answer decides
    // (after `expires_at` it refuses an acknowledgement that was not applied,
    // 410, and repeats the 200 of one that was). A bike that stopped at its
    // own reading of the deadline would stay locked on a ride the server had
    // started, when the first answer was lost on the way back.
    let ack = retry_post(
        session,
        rng,
        &unlocked_path(&cmd.rental_id),
        &Value::Object(Default::default()),
        cfg.retry_attempts,
        stop,
    )
    .await;
    match ack {
        // Only an answer that says the ride is on opens the lock. fleetd
        // repeats its 200 for a rental that was closed meanwhile (an operator
        // force-closed it between the poll and the acknowledgement; a stale
        // command after a restart, when `ridden` is empty): riding then would
        // be a ride without a rental, whose lock report is refused.
        Ok(answer) if answer.get("state").and_then(Value::as_str) != Some("active") => {
            match answer.get("state").and_then(Value::as_str) {
                // Started, then closed without this bike's report (an
                // operator force-closed it, or the server gave up on it while
                // the acknowledgement was retried): the server waits for a
                // lock report, and lists the bike nowhere until one comes.
                // Kept for `reconcile`, which closes it as unopened (if the
                // ride had started).
                Some(state @ ("force_closed" | "lost_contact")) => {
                    tracing::warn!(rental = %cmd.rental_id, state, "acknowledged, but the rental was closed; staying locked, will close it as unopened");
                }
                Some(state) => {
                    tracing::warn!(rental = %cmd.rental_id, state, "acknowledged, but the rental is not active; staying locked");
                    settled(unconfirmed);
                }
                None => {
                    // A 2xx without a rental in it (a proxy's page): the
                    // server may have started the ride; ask it (`reconcile`).
                    tracing::warn!(rental = %cmd.rental_id, "acknowledgement answered without a rental state; staying locked, will ask the server");
                }
            }
            return Ok(false);
        }
        Ok(_) => {}
        // Unanswered, or answered with a body that is not JSON (a truncated
        // or foreign answer): the acknowledgement may have been applied.
        Err(e) if e.retryable() => {
            // No answer got through: the server may have started the ride.
            // The lock stays closed, and the bike asks once it can (`reconcile`).
            tracing::warn!(rental = %cmd.rental_id, error = %e, "unlock acknowledgement unanswered; staying locked, will ask the server");
            return Ok(false);
        }
        Err(e) => {
            // Expired, cancelled or taken: the lock stays closed.
            tracing::warn!(rental = %cmd.rental_id, error = %e, "unlock not acknowledged; staying locked");
            settled(unconfirmed);
            return Ok(false);
        }
    }
    tracing::info!(rental = %cmd.rental_id, "unlocked; ride starts");
    if ridden.len() == RIDDEN_KEPT {
        ridden.pop_front();
    }
    ridden.push_back(cmd.rental_id.clone());
    let rider = RiderType::ALL[rng.random_range(0..3)];
    let trip = Trip {
        rider,
        duration_s: B::trip_duration_s(&cmd.setpoint),
        seed: rng.random(),
        rate_hz: cfg.rate_hz,
    };
    let started = Instant::now();
    let outcome = B::ride_trip(session, &cmd.setpoint, trip, cfg.assist)?;
    let (ride_duration_s, ride_distance_m) = B::ridden(&outcome);
    if cfg.realtime {
        let remaining = Duration::try_from_secs_f64(ride_duration_s)
            .unwrap_or_default()
            .saturating_sub(started.elapsed());
        // A shutdown ends the ride: its report is queued at once. Sleeping
        // through it held a Ctrl-C for up to the whole ride, until a
        // supervisor killed the agent and the ride was lost.
        let mut stop = stop.clone();
        tokio::select! {
            _ = tokio::time::sleep(remaining) => {}
            _ = stop.wait_for(|stopped| *stopped) => {}
        }
    }
    // Move the bike by the ride's distance in a random direction (≈111 km per degree).
    let bearing: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let d_deg = ride_distance_m / 111_000.0 * 0.5;
    if d_deg.is_finite() {
        (session.lat, session.lon) = moved(session.lat, session.lon, d_deg, bearing);
    }
    // In the server's time: a bike clock that is wrong would have the report
    // refused, or counted in the wrong window of the fleet statistics.
    let ended_at = session
        .client
        .server_now()
        .to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
    let report = B::lock_report(session, &cmd.setpoint, &outcome, &ended_at);
    if let Err(e) = session.queue_lock(&cmd.rental_id, &report) {
        // A full disk or a read-only outbox: the report cannot be made
        // durable, but the server may well be reachable. Ending the agent
        // here lost the report (it was only in memory) and took the bike
        // off the network; send it from memory instead.
        tracing::error!(rental = %cmd.rental_id, error = %e, "lock report not queued; sending it without the outbox");
        if send_unqueued(session, rng, cfg, &cmd.rental_id, &report, stop).await {
            settled(unconfirmed);
        }
        // Otherwise the report is lost, but the rental stays listed for
        // `reconcile`, which closes it as unopened once it can.
        return Ok(true);
    }
    // The outbox holds the report now (a restart before this line finds it
    // queued there, and `reconcile` leaves a queued report as it is).
    settled(unconfirmed);
    tracing::info!(rental = %cmd.rental_id, soc = report.soc, "locked; report queued");
    if cfg.crash_after_queue {
        tracing::error!("fault injection: exiting between lock and acknowledgement");
        std::process::exit(3);
    }
    if *stop.borrow() {
        // Durable already: delivered at the next start, not at the cost of
        // holding up the shutdown for a server that may not answer.
        return Ok(true);
    }
    if let Err(e) = session.flush_outbox().await {
        tracing::warn!(error = %e, "lock report not delivered yet; it stays in the outbox");
    }
    Ok(true)
}

/// `(lat, lon)` moved `d_deg` degrees towards `bearing` (radians from north),
/// kept in WGS84 range: across a pole down the other side, across the
/// antimeridian into [-180, 180). fleetd refuses (422) a report out of range,
/// and a refused lock report is dropped for good.
fn moved(lat: f64, lon: f64, d_deg: f64, bearing: f64) -> (f64, f64) {
    let mut lat = lat + d_deg * bearing.cos();
    let mut lon = lon + d_deg * bearing.sin() / lat.to_radians().cos().max(0.1);
    if lat.abs() > 90.0 {
        lat = 180f64.copysign(lat) - lat;
        lon += 180.0;
    }
    (lat, (lon + 180.0).rem_euclid(360.0) - 180.0)
}

/// Deliver a lock report the outbox could not hold, retrying transient
/// failures as the acknowledgement does; it is lost only if the server stays
/// unreachable for that long (or the agent stops meanwhile). Whether it got
/// through.
async fn send_unqueued<B>(
    session: &Session<B>,
    rng: &mut Pcg64Mcg,
    cfg: &AgentConfig,
    rental_id: &str,
    report: &LockReport,
    stop: &watch::Receiver<bool>,
) -> bool {
    let sent = match serde_json::to_value(report) {
        Ok(body) => {
            retry_post(
                session,
                rng,
                &lock_path(rental_id),
                &body,
                cfg.retry_attempts,
                stop,
            )
            .await
        }
        Err(e) => Err(ClientError::Decode(e.to_string())),
    };
    match sent {
        Ok(_) => {
            tracing::info!(rental = %rental_id, "lock report delivered without the outbox");
            true
        }
        Err(e) => {
            tracing::error!(rental = %rental_id, error = %e, "lock report lost");
            false
        }
    }
}

/// Rentals whose unlock acknowledgement never got an answer, or whose ride
/// the agent stopped in the middle of (a crash, a power loss: the list is
/// written before the acknowledgement and cleared once the lock report is
/// queued): ask the server how each one stands. A ride it started and has
/// no report of is closed by a lock report of an unopened ride (no time, no
/// distance: what the ride did was lost with the process), through
/// the outbox, so the rider is not charged for a ride that never happened
/// and the bike is not held "on a ride" until the server gives up on it
/// (`LOST_CONTACT_AFTER_S`). Any other state needs nothing: an unlock still
/// pending comes back with the next poll. A transient failure keeps the
/// rental for the next turn of the loop; the list is on disk
/// ([`Unconfirmed`]), so a restart keeps it too.
async fn reconcile<B: AgentBike>(
    session: &mut Session<B>,
    rng: &mut Pcg64Mcg,
    cfg: &AgentConfig,
    unconfirmed: &mut Unconfirmed<B::Setpoint>,
    stop: &watch::Receiver<bool>,
) {
    let mut settled = Vec::new();
    for entry in unconfirmed.entries().to_vec() {
        match session.client.rental_state(&entry.rental_id).await {
            // A ride the server started and has not closed with a report:
            // still on, marked lost (the bike was offline for longer than
            // LOST_CONTACT_AFTER_S), or closed by an operator after it
            // started. All three take a (late) lock report. One an operator
            // closed before it started has no ride: fleetd refuses a report
            // for it (409), as it would every time it was sent again.
            Ok(r)
                if matches!(r.state.as_str(), "active" | "lost_contact")
                    || (r.state == "force_closed" && r.started) =>
            {
                tracing::warn!(rental = %entry.rental_id, state = %r.state, "the server started a ride this bike has no report of (never opened, or cut short by a restart); closing it");
                let ended_at = session
                    .client
                    .server_now()
                    .to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
                let report = B::unopened_lock_report(session, &entry.setpoint, &ended_at);
                let closed = session.queue_lock(&entry.rental_id, &report).is_ok()
                    || send_unqueued(session, rng, cfg, &entry.rental_id, &report, stop).await;
                // Neither queued nor delivered: asked about again later.
                if closed {
                    settled.push(entry.rental_id);
                }
            }
            Ok(_) => settled.push(entry.rental_id),
            // Transient (a captive portal's page among them), or credentials
            // an operator may yet fix (as the outbox keeps its reports on
            // 401/403): asked again later.
            Err(e) if e.retryable() || matches!(e.status(), Some(401 | 403)) => {}
            Err(e) => {
                tracing::warn!(rental = %entry.rental_id, error = %e, "could not ask for a rental; forgetting it");
                settled.push(entry.rental_id);
            }
        }
    }
    unconfirmed.retain(|e| !settled.contains(&e.rental_id));
}

/// POST `body` to `path`, retrying transient failures ([`ClientError::retryable`])
/// with jittered backoff, never sooner than the server's `Retry-After`, for
/// up to `attempts` attempts, and not past a shutdown (`stop`): with a
/// 5-minute `Retry-After` twelve attempts would hold a Ctrl-C for an hour.
/// The last error if none got through.
async fn retry_post<B>(
    session: &Session<B>,
    rng: &mut Pcg64Mcg,
    path: &str,
    body: &Value,
    attempts: u32,
    stop: &watch::Receiver<bool>,
) -> Result<Value, ClientError> {
    let mut stop = stop.clone();
    let mut backoff = Backoff::new(
        Duration::from_millis(100),
        Duration::from_secs(5),
        rng.random(),
    );
    loop {
        match session.client.post(path, body).await {
            Err(e) if e.retryable() && backoff.attempts() + 1 < attempts => {
                if *stop.borrow() {
                    return Err(e);
                }
                let wait = backoff.next_delay_at_least(e.retry_after().unwrap_or_default());
                tokio::select! {
                    _ = tokio::time::sleep(wait) => {}
                    _ = stop.changed() => return Err(e),
                }
            }
            answer => return answer,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::moved;
    use std::f64::consts::{FRAC_PI_2, PI};

    #[test]
    fn a_ride_across_the_antimeridian_or_a_pole_stays_in_wgs84_range() {
        // East across 180°: on the other side, at -179.99.
        let (lat, lon) = moved(0.0, 179.99, 0.02, FRAC_PI_2);
        assert!(lat.abs() < 1e-9 && (lon + 179.99).abs() < 1e-9);
        // North across the pole: 0.01° down the other side, half-way round.
        let (lat, lon) = moved(89.99, 10.0, 0.02, 0.0);
        assert!((lat - 89.99).abs() < 1e-9 && (lon + 170.0).abs() < 1e-9);
        // South across the pole, near the antimeridian.
        let (lat, lon) = moved(-89.99, -170.0, 0.02, PI);
        assert!((lat + 89.99).abs() < 1e-9 && (lon - 10.0).abs() < 1e-9);
    }
}
