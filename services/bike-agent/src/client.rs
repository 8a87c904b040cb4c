//! The sync client: the bike's side of fleetd's REST API.
//!
//! - `GET /v1/bikes/{id}/commands?wait_s=` long-polls for commands (cheap
//!   enough for the 0.3 W idle budget: one request per poll window);
//! - `POST /v1/rentals/{id}/unlocked` acknowledges an unlock (the ride
//!   starts at the acknowledgement);
//! - `POST /v1/rentals/{id}/lock` delivers the lock report (sent from the
//!   outbox; the server applies a report once per rental);
//! - `POST /v1/bikes/{id}/reports` reports SoC, position and faults while idle.
//!
//! Errors say whether a retry can help ([`ClientError::retryable`]): the
//! network, 5xx/429 answers and 2xx answers that are not the API's are
//! transient, other 4xx answers are not.
//! A `Retry-After` on an error answer is kept ([`ClientError::retry_after`])
//! so that the callers' backoff waits at least that long.

use ems_core::ems::RideSetpoint;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::sync::Arc;
use std::time::{Duration, SystemTime};
use thiserror::Error;

/// The longest `Retry-After` the bike obeys. A server (or a proxy in front
/// of it) that asks for an hour would otherwise keep a lock report, and the
/// rental it closes, waiting for an hour; past this the bike's own backoff
/// cap decides again. Five minutes is longer than any overload fleetd signals
/// (it asks for 1 s) and short against a reservation's lifetime.
pub const RETRY_AFTER_MAX: Duration = Duration::from_secs(300);

/// The longest answer body the bike reads, bytes. fleetd's answers are a
/// few kB (a set-point, a list of commands); a longer body is not one of
/// them (a proxy's page, a broken or hostile server) and reading it whole
/// took memory without bound (a bike has little) for as long as the
/// request's timeout let the bytes flow. Past this the answer is refused
/// unread: a [`ClientError::Decode`] on a 2xx, a detail cut short on an error.
pub const MAX_BODY_BYTES: usize = 1 << 20;

/// The longest long-poll window the bike asks for, s. A longer one is asked
/// as this: its timeout would not fit in a `Duration` (and no server holds a
/// poll for an hour anyway).
pub const POLL_WAIT_MAX_S: f64 = 3600.0;

/// What went wrong talking to the server.
#[derive(Debug, Error)]
pub enum ClientError {
    /// No answer: connection refused, reset, timed out.
    #[error("server unreachable: {0}")]
    Unreachable(String),
    /// The server answered with an error status.
    #[error("server answered {status}: {detail}")]
    Status {
        /// HTTP status.
        status: u16,
        /// The problem+json `detail` (or the body).
        detail: String,
        /// The problem+json `code` (fleetd's name for the cause, e.g.
        /// `poll_window_too_long`), empty when the body has none: a proxy's
        /// error page, a server of another kind.
        code: String,
        /// How long the server asked the client to wait (`Retry-After`),
        /// capped at [`RETRY_AFTER_MAX`].
        retry_after: Option<Duration>,
    },
    /// A 2xx answer that is not the API's (not JSON, or missing what it must
    /// carry): a captive portal's page, a proxy's, a truncated body.
    #[error("unexpected answer: {0}")]
    Decode(String),
}

impl ClientError {
    /// Whether trying again later can succeed.
    ///
    /// An answer that cannot be decoded is transient: it did not come from
    /// fleetd (a captive portal answers `200 text/html` to everything), so
    /// the server may never have seen the request. Taken for a refusal, it
    /// had the outbox drop every queued lock report in one flush, and the
    /// agent forget the rentals it had to ask about. Every request the bike
    /// makes is idempotent, so sending it again is safe.
    pub fn retryable(&self) -> bool {
        match self {
            ClientError::Unreachable(_) | ClientError::Decode(_) => true,
            ClientError::Status { status, .. } => {
                *status >= 500 || *status == 429 || *status == 408
            }
        }
    }

    /// How long the server asked to be left alone before a retry.
    pub fn retry_after(&self) -> Option<Duration> {
        match self {
            ClientError::Status { retry_after, .. } => *retry_after,
            _ => None,
        }
    }

    /// The HTTP status, if the server answered.
    pub fn status(&self) -> Option<u16> {
        match self {
            ClientError::Status { status, .. } => Some(*status),
            _ => None,
        }
    }
}

/// Which powertrain a bike has: fleetd's `bike_type` at registration and in
/// the unlock command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BikeType {
    /// The chain bike with a hub motor (the shared-bike paper's EMS).
    #[default]
    Parallel,
    /// The chainless series-hybrid bike (the series paper's π_s).
    Series,
}

impl BikeType {
    /// The wire name (`"parallel"`, `"series"`).
    pub fn name(self) -> &'static str {
        match self {
            BikeType::Parallel => "parallel",
            BikeType::Series => "series",
        }
    }
}

/// An unlock command from the server, its set-point decoded as `S`.
///
/// The wire form carries `bike_type` (absent from an older fleetd: taken as
/// [`BikeType::Parallel`]) and a set-point whose form depends on it: a
/// [`RideSetpoint`] for a parallel bike, an
/// [`ems_core::series::setpoint::SeriesSetpoint`] for a series bike.
/// [`FleetClient::poll_commands`] keeps the set-point as JSON
/// (`UnlockCommand<Value>`) so that one command a bike cannot use costs
/// that command only; [`UnlockCommand::decode_for`] turns it into the
/// bike's own form.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct UnlockCommand<S = RideSetpoint> {
    /// The rental to start.
    pub rental_id: String,
    /// When the reservation expires (RFC 3339).
    pub expires_at: String,
    /// The bike type the set-point is for.
    #[serde(default)]
    pub bike_type: BikeType,
    /// The ride's energy set-point, computed by fleetd with ems-core.
    pub setpoint: S,
}

/// Why a bike cannot take an unlock command (it keeps its lock closed).
#[derive(Debug, Error, PartialEq)]
pub enum CommandRefused {
    /// The command is for another kind of bike.
    #[error("the command is for a {command} bike and this is a {bike} bike")]
    WrongBikeType {
        /// The command's `bike_type`.
        command: &'static str,
        /// This bike's.
        bike: &'static str,
    },
    /// The set-point does not decode as this bike's form.
    #[error("the set-point does not decode: {0}")]
    Undecodable(String),
    /// The rental id is not a plain path segment.
    #[error("the rental id {0:?} is not a plain identifier")]
    BadRentalId(String),
}

/// Whether `id` is a single URL path segment that needs no escaping: letters,
/// digits and `- . _ ~`, not `.` or `..`. Every id the bike puts in a path
/// (its own, a rental's) must be one: an id with `/`, `?`, `#` or `..` names
/// another resource (`../../bikes/b2/reports`), and a lock report sent there
/// would be lost or, worse, accepted as something else.
pub fn path_segment_usable(id: &str) -> bool {
    !id.is_empty()
        && id != "."
        && id != ".."
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"-._~".contains(&b))
}

impl UnlockCommand<Value> {
    /// The command in the form of a `bike`-type bike's set-point `S`.
    pub fn decode_for<S: serde::de::DeserializeOwned>(
        &self,
        bike: BikeType,
    ) -> Result<UnlockCommand<S>, CommandRefused> {
        // The id goes into the paths of the acknowledgement and the lock
        // report (see `path_segment_usable`).
        if !path_segment_usable(&self.rental_id) {
            return Err(CommandRefused::BadRentalId(self.rental_id.clone()));
        }
        if self.bike_type != bike {
            return Err(CommandRefused::WrongBikeType {
                command: self.bike_type.name(),
                bike: bike.name(),
            });
        }
        let setpoint = S::deserialize(&self.setpoint)
            .map_err(|e| CommandRefused::Undecodable(e.to_string()))?;
        Ok(UnlockCommand {
            rental_id: self.rental_id.clone(),
            expires_at: self.expires_at.clone(),
            bike_type: self.bike_type,
            setpoint,
        })
    }
}

/// The ride's energy in the lock report.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RideEnergy {
    /// Net energy the ride put into the battery, Wh (negative if it drew).
    pub charged_wh: f64,
    /// Assistance, Wh: on a parallel bike the mechanical energy the motor
    /// gave; on a series bike the energy the battery gave the traction
    /// motor, ∫max(P_b, 0) dt.
    pub assist_wh: f64,
}

/// The lock report (fleetd's `LockReport`): ψ_j, SoC, ride summary, position, end time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LockReport {
    /// The ride's energy profile ψ_j (CS Eq. 15), versioned: a parallel
    /// bike's. A series bike has none, and the member is left out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub psi: Option<ems_core::ems::profile::Profile>,
    /// SoC at lock, fraction.
    pub soc: f64,
    /// Ride duration, s (bike-measured).
    pub duration_s: f64,
    /// Distance, m.
    pub distance_m: f64,
    /// Latitude at lock, WGS84 degrees.
    pub lat: f64,
    /// Longitude at lock, WGS84 degrees.
    pub lon: f64,
    /// When the ride ended (RFC 3339, UTC).
    pub ended_at: String,
    /// Energy summary.
    pub energy: RideEnergy,
}

/// How a rental stands, as far as the bike needs to know.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RentalState {
    /// fleetd's state (`active`, `force_closed`, …).
    pub state: String,
    /// Whether the ride started (fleetd has its `started_at`): an operator
    /// may force-close a rental before its ride began, and fleetd refuses a
    /// lock report for that one (409 `rental_never_started`).
    pub started: bool,
}

/// An idle report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IdleReport {
    /// SoC, fraction.
    pub soc: f64,
    /// Latitude, WGS84 degrees.
    pub lat: f64,
    /// Longitude, WGS84 degrees.
    pub lon: f64,
    /// A fault code, if the bike has one (disables it for rental).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fault: Option<String>,
}

/// A bike clock this close to the server's is left alone: the `Date` header
/// has whole seconds and the request's latency on top, so a smaller
/// "correction" would only add noise to an NTP-synced clock.
pub const CLOCK_TRUSTED_WITHIN: Duration = Duration::from_secs(5);

/// A client for one bike.
#[derive(Debug, Clone)]
pub struct FleetClient {
    http: reqwest::Client,
    base_url: String,
    token: String,
    bike_id: String,
    /// The server's clock as the last answer's `Date` header showed it.
    server_clock: Arc<ServerClock>,
}

/// The server's time as the bike can tell it, from `Date` headers.
///
/// Kept as the server's reading at an instant of the bike's *monotonic*
/// clock, not as an offset to its wall clock: a wall clock that NTP or GPS
/// steps after the last answer (a bike that lost days fixes its RTC during
/// a ride, when no request is made) would otherwise have the stale offset
/// added on top of the corrected clock, and the ride's `ended_at` refused
/// as days off. `None` while the bike's own clock agrees within
/// [`CLOCK_TRUSTED_WITHIN`]. (A monotonic clock does not run while the
/// system sleeps; every answer re-anchors it, and a ride keeps the agent awake.)
#[derive(Debug, Default)]
pub struct ServerClock {
    anchor: std::sync::Mutex<Option<(chrono::DateTime<chrono::Utc>, std::time::Instant)>>,
}

impl ServerClock {
    /// The server said `server` when the bike's wall clock read `bike_now`
    /// and its monotonic clock `at`. Returns whether the bike's clock is
    /// now corrected.
    ///
    /// A reading past the year 9999 is no clock's (an HTTP date has four
    /// digits of year, RFC 9110 §5.6.7, but the parser takes any number) and
    /// is ignored: one of year 262142, near the end of what a `DateTime`
    /// holds, made [`ServerClock::now`] overflow and panic a second later,
    /// when the agent dated the ride it had just made.
    pub fn observe(
        &self,
        server: chrono::DateTime<chrono::Utc>,
        bike_now: chrono::DateTime<chrono::Utc>,
        at: std::time::Instant,
    ) -> bool {
        let mut anchor = self.anchor.lock().unwrap_or_else(|e| e.into_inner());
        if chrono::Datelike::year(&server) > 9999 {
            tracing::warn!(%server, "ignoring a server date past the year 9999");
            return anchor.is_some();
        }
        let trusted = chrono::Duration::from_std(CLOCK_TRUSTED_WITHIN).unwrap_or_default();
        let off = (server - bike_now).abs() >= trusted;
        let was = anchor.is_some();
        *anchor = off.then_some((server, at));
        if off && !was {
            tracing::warn!(
                offset_ms = (server - bike_now).num_milliseconds(),
                "the bike clock is off the server's; the times it reports are corrected"
            );
        } else if !off && was {
            tracing::info!("the bike clock agrees with the server's again");
        }
        off
    }

    /// The server's time when the bike's wall clock reads `bike_now` and
    /// its monotonic clock `at`.
    pub fn now(
        &self,
        bike_now: chrono::DateTime<chrono::Utc>,
        at: std::time::Instant,
    ) -> chrono::DateTime<chrono::Utc> {
        match *self.anchor.lock().unwrap_or_else(|e| e.into_inner()) {
            // Checked, as a last line: saturates rather than panics.
            Some((server, then)) => chrono::Duration::from_std(at.saturating_duration_since(then))
                .ok()
                .and_then(|d| server.checked_add_signed(d))
                .unwrap_or(chrono::DateTime::<chrono::Utc>::MAX_UTC),
            None => bike_now,
        }
    }
}

impl FleetClient {
    /// A client for `bike_id` at `base_url` (e.g. `http://127.0.0.1:8080`) with its bearer token.
    pub fn new(base_url: &str, bike_id: &str, token: &str) -> Self {
        Self::with_http(Self::http_client(), base_url, bike_id, token)
    }

    /// The HTTP client settings a bike uses (one connection pool).
    pub fn http_client() -> reqwest::Client {
        reqwest::Client::builder()
            .connect_timeout(Duration::from_secs(5))
            .pool_idle_timeout(Duration::from_secs(90))
            .build()
            .expect("a reqwest client builds with static settings")
    }

    /// A client for `bike_id` over an existing HTTP client: a simulator
    /// driving many bikes shares one connection pool instead of opening one
    /// per bike.
    pub fn with_http(http: reqwest::Client, base_url: &str, bike_id: &str, token: &str) -> Self {
        Self {
            http,
            base_url: base_url.trim_end_matches('/').to_string(),
            token: token.to_string(),
            bike_id: bike_id.to_string(),
            server_clock: Arc::default(),
        }
    }

    /// The time on the server's clock, as far as the bike can tell: its own
    /// clock corrected by the offset the server's `Date` headers show.
    ///
    /// Why: the times the bike reports (a ride's `ended_at`) and the deadlines
    /// it obeys (a reservation's `expires_at`) are the server's. A bike whose
    /// real-time clock was reset (a drained backup cell) or drifted would have
    /// its lock reports refused (fleetd refuses an `ended_at` more than a day
    /// ahead) or dated wrongly in the fleet statistics.
    pub fn server_now(&self) -> chrono::DateTime<chrono::Utc> {
        self.server_clock
            .now(chrono::Utc::now(), std::time::Instant::now())
    }

    /// Learn the clock offset from an answer's `Date` header.
    fn observe_date(&self, headers: &reqwest::header::HeaderMap) {
        let Some(server) = headers
            .get(reqwest::header::DATE)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| chrono::DateTime::parse_from_rfc2822(v).ok())
        else {
            return;
        };
        self.server_clock.observe(
            server.with_timezone(&chrono::Utc),
            chrono::Utc::now(),
            std::time::Instant::now(),
        );
    }

    /// The bike this client speaks for.
    pub fn bike_id(&self) -> &str {
        &self.bike_id
    }

    async fn send(
        &self,
        req: reqwest::RequestBuilder,
        timeout: Duration,
    ) -> Result<Value, ClientError> {
        let res = req
            .bearer_auth(&self.token)
            .timeout(timeout)
            .send()
            .await
            .map_err(|e| ClientError::Unreachable(e.to_string()))?;
        let status = res.status();
        if speaks_json(res.headers()) {
            self.observe_date(res.headers());
        }
        let retry_after = res
            .headers()
            .get(reqwest::header::RETRY_AFTER)
            .and_then(|v| v.to_str().ok())
            // An HTTP date is the server's: measured from its clock, as
            // the bike knows it (the Date header was just read).
            .and_then(|v| parse_retry_after(v, SystemTime::from(self.server_now())));
        let (body, complete) = read_body(res, MAX_BODY_BYTES).await?;
        if !status.is_success() {
            let problem = serde_json::from_slice::<Value>(&body).ok();
            let member = |name: &str| {
                problem
                    .as_ref()
                    .and_then(|v| v.get(name).and_then(Value::as_str).map(String::from))
            };
            // A page that is not problem+json is logged with every retry:
            // its first kilobyte says what it is.
            let detail = member("detail").unwrap_or_else(|| {
                String::from_utf8_lossy(&body[..body.len().min(1024)]).into_owned()
            });
            return Err(ClientError::Status {
                status: status.as_u16(),
                detail,
                code: member("code").unwrap_or_default(),
                retry_after,
            });
        }
        if !complete {
            return Err(ClientError::Decode(format!(
                "answer longer than {MAX_BODY_BYTES} bytes"
            )));
        }
        if body.is_empty() {
            return Ok(Value::Null);
        }
        serde_json::from_slice(&body).map_err(|e| ClientError::Decode(e.to_string()))
    }

    /// POST a JSON body to `path` (relative to the base URL).
    pub async fn post(&self, path: &str, body: &Value) -> Result<Value, ClientError> {
        let url = format!("{}{}", self.base_url, path);
        self.send(self.http.post(url).json(body), Duration::from_secs(20))
            .await
    }

    /// How a rental of this bike stands (`GET /v1/rentals/{id}`).
    pub async fn rental_state(&self, rental_id: &str) -> Result<RentalState, ClientError> {
        let url = format!("{}/v1/rentals/{rental_id}", self.base_url);
        let v = self
            .send(self.http.get(url), Duration::from_secs(20))
            .await?;
        let state = v
            .get("state")
            .and_then(Value::as_str)
            .map(String::from)
            .ok_or_else(|| ClientError::Decode("no `state` in the rental".into()))?;
        let started = v.get("started_at").and_then(Value::as_str).is_some();
        Ok(RentalState { state, started })
    }

    /// Long-poll for commands for up to `wait_s` seconds; unknown command
    /// types are skipped (a newer server may send more). The set-points stay
    /// JSON: each bike decodes them for its own type
    /// ([`UnlockCommand::decode_for`]), so a command it cannot use is refused
    /// on its own and the others still run.
    pub async fn poll_commands(
        &self,
        wait_s: f64,
    ) -> Result<Vec<UnlockCommand<Value>>, ClientError> {
        // Bounded (NaN and negative windows are 0): the timeout of a longer
        // window does not fit in a `Duration`, and building it panicked.
        let wait_s = if wait_s >= 0.0 {
            wait_s.min(POLL_WAIT_MAX_S)
        } else {
            0.0
        };
        let url = format!(
            "{}/v1/bikes/{}/commands?wait_s={}",
            self.base_url, self.bike_id, wait_s
        );
        let timeout = Duration::from_secs_f64(wait_s + 15.0);
        let v = self.send(self.http.get(url), timeout).await?;
        let list = v
            .get("commands")
            .and_then(Value::as_array)
            .ok_or_else(|| ClientError::Decode("no `commands` array".into()))?;
        let mut out = Vec::new();
        for c in list {
            if c.get("type").and_then(Value::as_str) == Some("unlock") {
                out.push(
                    serde_json::from_value(c.clone())
                        .map_err(|e| ClientError::Decode(e.to_string()))?,
                );
            }
        }
        Ok(out)
    }

    /// [`Self::poll_commands`] for a parallel bike driven by hand (tests,
    /// tools): its unlock commands with their [`RideSetpoint`]s; commands
    /// for another bike type are skipped, and a set-point that does not
    /// decode is an error.
    pub async fn commands(&self, wait_s: f64) -> Result<Vec<UnlockCommand>, ClientError> {
        let mut out = Vec::new();
        for c in self.poll_commands(wait_s).await? {
            match c.decode_for(BikeType::Parallel) {
                Ok(c) => out.push(c),
                Err(CommandRefused::WrongBikeType { .. }) => {}
                Err(e) => return Err(ClientError::Decode(e.to_string())),
            }
        }
        Ok(out)
    }

    /// Acknowledge that the lock opened: the ride starts now.
    pub async fn ack_unlocked(&self, rental_id: &str) -> Result<(), ClientError> {
        self.post(
            &unlocked_path(rental_id),
            &Value::Object(Default::default()),
        )
        .await
        .map(|_| ())
    }

    /// Report SoC, position and faults while idle.
    pub async fn idle_report(&self, report: &IdleReport) -> Result<(), ClientError> {
        let body = serde_json::to_value(report).map_err(|e| ClientError::Decode(e.to_string()))?;
        self.post(&format!("/v1/bikes/{}/reports", self.bike_id), &body)
            .await
            .map(|_| ())
    }
}

/// Whether an answer is in one of fleetd's forms (`application/json`, or
/// `application/problem+json` for its errors), and so whether its `Date`
/// is fleetd's clock. A captive portal's or a proxy's page (HTML, plain text,
/// nothing) carries that box's clock, which may be anything: learnt from it,
/// a wrong clock moved the `ended_at` of the next lock report, which fleetd
/// may then refuse as ending before the ride started.
fn speaks_json(headers: &reqwest::header::HeaderMap) -> bool {
    headers
        .get(reqwest::header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .map(|t| t.trim().to_ascii_lowercase())
        .is_some_and(|t| t == "application/json" || t == "application/problem+json")
}

/// The body of `res`, at most `limit` bytes of it, and whether that is all
/// of it (a longer one is not read further; see [`MAX_BODY_BYTES`]).
async fn read_body(
    mut res: reqwest::Response,
    limit: usize,
) -> Result<(Vec<u8>, bool), ClientError> {
    if res.content_length().is_some_and(|n| n > limit as u64) {
        return Ok((Vec::new(), false));
    }
    let mut body = Vec::new();
    while let Some(chunk) = res
        .chunk()
        .await
        .map_err(|e| ClientError::Unreachable(e.to_string()))?
    {
        if chunk.len() > limit - body.len() {
            body.extend_from_slice(&chunk[..limit - body.len()]);
            return Ok((body, false));
        }
        body.extend_from_slice(&chunk);
    }
    Ok((body, true))
}

/// A `Retry-After` value (RFC 9110 §10.2.3): delay-seconds or an HTTP date,
/// as a wait from `now`, capped at [`RETRY_AFTER_MAX`]. A date in the past is
/// no wait; a value that is neither form is ignored (None), as the RFC asks
/// of a malformed header.
pub fn parse_retry_after(value: &str, now: SystemTime) -> Option<Duration> {
    let value = value.trim();
    let wait = if !value.is_empty() && value.bytes().all(|b| b.is_ascii_digit()) {
        // Saturates rather than fails on absurdly long digit strings.
        Duration::from_secs(value.parse::<u64>().unwrap_or(u64::MAX))
    } else {
        let at = chrono::DateTime::parse_from_rfc2822(value).ok()?;
        let now = chrono::DateTime::<chrono::Utc>::from(now);
        (at.with_timezone(&chrono::Utc) - now)
            .to_std()
            .unwrap_or(Duration::ZERO)
    };
    Some(wait.min(RETRY_AFTER_MAX))
}

/// The server path of a rental's unlock acknowledgement.
pub fn unlocked_path(rental_id: &str) -> String {
    format!("/v1/rentals/{rental_id}/unlocked")
}

/// The server path of a rental's lock report.
pub fn lock_path(rental_id: &str) -> String {
    format!("/v1/rentals/{rental_id}/lock")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bike's RTC lost three days; the server's `Date` says so. Then,
    /// ten seconds later by the monotonic clock, NTP fixes the RTC. The
    /// server's time is still ten seconds after the answer, not three days
    /// more (an offset to the wall clock gave six days ahead).
    #[test]
    fn a_wall_clock_stepped_after_the_answer_does_not_move_the_servers_time() {
        let clock = ServerClock::default();
        let server = chrono::DateTime::parse_from_rfc3339("2026-12-13T12:00:00Z")
            .unwrap()
            .to_utc();
        let bike = server - chrono::Duration::days(3);
        let t0 = std::time::Instant::now();
        assert!(clock.observe(server, bike, t0));
        let later = t0 + Duration::from_secs(10);
        let fixed_rtc = server + chrono::Duration::seconds(10);
        assert_eq!(
            clock.now(fixed_rtc, later),
            server + chrono::Duration::seconds(10)
        );
        // The next answer finds the clocks agreeing: the bike's own is used.
        assert!(!clock.observe(fixed_rtc, fixed_rtc, later));
        let own = fixed_rtc + chrono::Duration::seconds(1);
        assert_eq!(clock.now(own, later + Duration::from_secs(1)), own);
    }

    /// A `Date` near the end of what a `DateTime` holds (year 262142; the
    /// RFC 2822 parser takes years of any length): the server's time a
    /// second later overflowed and panicked. It is ignored instead.
    #[test]
    fn a_date_header_past_the_year_9999_is_ignored_and_does_not_panic() {
        let client = FleetClient::new("http://127.0.0.1:9", "b1", "t");
        let max = chrono::DateTime::<chrono::Utc>::MAX_UTC;
        // `%Y` would sign a year past 9999, which the parser refuses.
        let year = chrono::Datelike::year(&max);
        let end = format!("{} {year} 23:59:59 GMT", max.format("%a, %d %b"));
        assert!(
            chrono::DateTime::parse_from_rfc2822(&end).is_ok(),
            "{end} does not parse: the test would prove nothing"
        );
        let mut headers = reqwest::header::HeaderMap::new();
        headers.insert(reqwest::header::DATE, end.parse().unwrap());
        client.observe_date(&headers);
        let bike = chrono::Utc::now();
        let t0 = std::time::Instant::now();
        let later = t0 + Duration::from_secs(2);
        let now = client.server_clock.now(bike, later);
        assert_eq!(now, bike, "the bike's own clock is used");
        // A reading in range still corrects the clock.
        let server = chrono::DateTime::parse_from_rfc3339("2030-01-01T00:00:00Z")
            .unwrap()
            .to_utc();
        assert!(client.server_clock.observe(server, bike, t0));
        assert_eq!(
            client.server_clock.now(bike, later),
            server + chrono::Duration::seconds(2)
        );
    }

    #[test]
    fn a_clock_within_five_seconds_is_left_alone() {
        let clock = ServerClock::default();
        let server = chrono::Utc::now();
        let t0 = std::time::Instant::now();
        assert!(!clock.observe(server, server - chrono::Duration::seconds(4), t0));
        let bike = server + chrono::Duration::seconds(30);
        assert_eq!(clock.now(bike, t0), bike);
    }

    /// The type check stands on its own: with a set-point form that takes
    /// anything (JSON), only `bike_type` decides.
    #[test]
    fn a_command_is_decoded_only_for_its_own_bike_type_and_parallel_by_default() {
        let cmd = |extra: Value| -> UnlockCommand<Value> {
            let mut c = serde_json::json!({
                "type": "unlock",
                "rental_id": "r1",
                "expires_at": "2030-01-01T00:00:00Z",
                "setpoint": {"anything": 1},
            });
            c.as_object_mut()
                .unwrap()
                .extend(extra.as_object().unwrap().clone());
            serde_json::from_value(c).unwrap()
        };
        let old = cmd(serde_json::json!({}));
        assert_eq!(old.bike_type, BikeType::Parallel);
        assert!(old.decode_for::<Value>(BikeType::Parallel).is_ok());
        assert_eq!(
            old.decode_for::<Value>(BikeType::Series),
            Err(CommandRefused::WrongBikeType {
                command: "parallel",
                bike: "series"
            })
        );
        let series = cmd(serde_json::json!({"bike_type": "series"}));
        assert!(series.decode_for::<Value>(BikeType::Series).is_ok());
        assert!(matches!(
            series.decode_for::<Value>(BikeType::Parallel),
            Err(CommandRefused::WrongBikeType { .. })
        ));
        // The right type, a set-point of the wrong form.
        assert!(matches!(
            series.decode_for::<RideSetpoint>(BikeType::Series),
            Err(CommandRefused::Undecodable(_))
        ));
        // A rental id that is not one path segment would send the
        // acknowledgement and the lock report somewhere else.
        for bad in ["../bikes/b2/reports", "r1?x=1", "r1#f", "..", "", "r 1"] {
            let c = cmd(serde_json::json!({ "rental_id": bad }));
            assert_eq!(
                c.decode_for::<Value>(BikeType::Parallel),
                Err(CommandRefused::BadRentalId(bad.into())),
                "{bad:?}"
            );
        }
        assert!(
            cmd(serde_json::json!({"rental_id": "rnt_Ab-9.x~"}))
                .decode_for::<Value>(BikeType::Parallel)
                .is_ok()
        );
    }

    #[test]
    fn transient_errors_are_retryable_and_refusals_are_not() {
        assert!(ClientError::Unreachable("refused".into()).retryable());
        assert!(ClientError::Decode("a captive portal's page".into()).retryable());
        for (status, retry) in [
            (500, true),
            (503, true),
            (429, true),
            (400, false),
            (401, false),
            (409, false),
            (422, false),
        ] {
            let e = ClientError::Status {
                status,
                detail: String::new(),
                code: String::new(),
                retry_after: None,
            };
            assert_eq!(e.retryable(), retry, "{status}");
        }
    }

    #[test]
    fn retry_after_reads_seconds_and_http_dates_and_is_capped() {
        let now = SystemTime::UNIX_EPOCH + Duration::from_secs(784_111_777); // Sun, 06 Nov 1994 08:49:37 GMT
        assert_eq!(parse_retry_after("1", now), Some(Duration::from_secs(1)));
        assert_eq!(
            parse_retry_after(" 120 ", now),
            Some(Duration::from_secs(120))
        );
        assert_eq!(parse_retry_after("0", now), Some(Duration::ZERO));
        assert_eq!(
            parse_retry_after("Sun, 06 Nov 1994 08:50:07 GMT", now),
            Some(Duration::from_secs(30))
        );
        // A date already past: retry at once.
        assert_eq!(
            parse_retry_after("Sun, 06 Nov 1994 08:00:00 GMT", now),
            Some(Duration::ZERO)
        );
        // An hour, or a number that does not fit in u64: the cap.
        assert_eq!(parse_retry_after("3600", now), Some(RETRY_AFTER_MAX));
        assert_eq!(
            parse_retry_after("99999999999999999999999", now),
            Some(RETRY_AFTER_MAX)
        );
        // Malformed: ignored.
        for bad in ["", "-1", "1.5", "soon", "5 s"] {
            assert_eq!(parse_retry_after(bad, now), None, "{bad:?}");
        }
    }
}
