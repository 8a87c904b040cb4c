//! The simulation's link to fleetd: every call goes through [`Link::call`],
//! which keeps fleetd's manual clock on the simulation's time and retries
//! transient failures.
//!
//! Two kinds of retry, because two kinds of time pass:
//!
//! - **In real time, simulated time standing still.** A call that fails
//!   because fleetd is unreachable or answers 5xx/429 is retried after a
//!   backoff with full jitter (`bike_agent::backoff`), for up to the call's
//!   real-time budget. A fleetd restart takes a second or so of real time and
//!   no simulated time, so a run whose fleetd is killed and restarted gives
//!   the same simulated outcome as one whose fleetd is not (the idempotent
//!   API makes a retried call harmless: reservations carry an
//!   `Idempotency-Key`, unlock/unlocked/lock are idempotent).
//! - **In simulated time.** When the budget is spent (fleetd is down for
//!   longer than a blip), the caller gives up for now and the event loop
//!   tries again later in simulated time: a rider asks again a few minutes
//!   later, a bike keeps its lock report in its outbox and flushes again.
//!
//! fleetd's manual clock lives in its process: after a restart it reads
//! `CLOCK_START` again. So after any failure the link forgets what fleetd's
//! clock reads and moves it to the simulation's time (`PUT /v1/clock`) before
//! the next call; a restart that no call noticed shows in the reservation's
//! `reserved_at` (checked by the caller, which resynchronises and retries).

use super::api::{Api, HttpError};
use super::outage::Proxy;
use bike_agent::backoff::Backoff;
use bike_agent::client::ClientError;
use chrono::{DateTime, Utc};
use serde::Serialize;
use serde_json::json;
use std::time::{Duration, Instant};

/// Start of simulated time (a Monday).
pub const SIM_START: &str = "2026-01-05T00:00:00Z";

/// Simulated seconds since [`SIM_START`] as RFC 3339 (what fleetd writes).
pub fn rfc3339(t_s: f64) -> String {
    let start: DateTime<Utc> = SIM_START.parse().expect("a valid constant");
    let t = start + chrono::Duration::milliseconds((t_s * 1000.0).round() as i64);
    t.to_rfc3339_opts(chrono::SecondsFormat::Millis, true)
}

/// Whether an error may go away if the call is made again.
pub trait Transient: std::fmt::Display {
    /// True for "unreachable", 5xx, 429 and 408.
    fn transient(&self) -> bool;
    /// True when nothing answered at all (connection refused, reset, timed
    /// out): what a stopped fleetd gives, unlike a 5xx, which a fleetd that
    /// runs but fails on one request gives.
    fn no_answer(&self) -> bool;
}

impl Transient for HttpError {
    fn transient(&self) -> bool {
        self.status == 0 || self.status >= 500 || self.status == 429 || self.status == 408
    }
    fn no_answer(&self) -> bool {
        self.status == 0
    }
}

impl Transient for ClientError {
    fn transient(&self) -> bool {
        self.retryable()
    }
    fn no_answer(&self) -> bool {
        matches!(self, ClientError::Unreachable(_))
    }
}

/// Calls in a row, outside a simulated outage, that found no fleetd for
/// their whole real-time budget before the run stops with an error.
///
/// The event loop answers an unreachable fleetd by moving simulated time on
/// (riders ask again later, bikes flush later), which is right for a blip or
/// a restart, but a fleetd that is gone for good turned every later event
/// into one more budget spent waiting: the run went on for hours of real
/// time, and after its last day its bikes' flushes were rescheduled forever.
/// A restart takes a second or so, within one call's budget, so ten budgets
/// in a row without an answer mean fleetd is not coming back.
pub const MAX_UNREACHABLE_CALLS: u32 = 10;

/// Why a call did not succeed.
#[derive(Debug)]
pub enum CallError<E> {
    /// fleetd stayed unreachable (or failing transiently) for the whole budget.
    Unreachable(String),
    /// fleetd answered with a final refusal.
    Refused(E),
    /// Moving fleetd's clock was refused (a bug or a misconfigured fleetd).
    Clock(HttpError),
    /// [`MAX_UNREACHABLE_CALLS`] calls in a row found no fleetd: the run stops.
    Down(String),
}

impl<E: std::fmt::Display> std::fmt::Display for CallError<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CallError::Unreachable(e) => write!(f, "fleetd unreachable: {e}"),
            CallError::Refused(e) => write!(f, "{e}"),
            CallError::Clock(e) => write!(f, "moving fleetd's clock: {e}"),
            CallError::Down(e) => write!(
                f,
                "fleetd unreachable for {MAX_UNREACHABLE_CALLS} calls in a row, each \
                 retried for its whole budget; giving up (last error: {e})"
            ),
        }
    }
}

impl<E: std::fmt::Debug + std::fmt::Display> std::error::Error for CallError<E> {}

/// What the link counted.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct LinkStats {
    /// Calls that failed transiently and were made again in real time.
    pub retries_real_time: u64,
    /// Calls given up after their real-time budget (retried in simulated time by the caller).
    pub calls_given_up: u64,
    /// Times fleetd's clock was moved back onto the simulation's after a failure.
    pub clock_resyncs: u64,
    /// Clock moves (`PUT /v1/clock`).
    pub clock_moves: u64,
}

/// The link.
#[derive(Debug)]
pub struct Link {
    /// Operator and rider API.
    pub api: Api,
    operator: String,
    /// Simulated time of the event being processed, s.
    now_s: f64,
    /// What fleetd's clock reads as far as the link knows (`None`: unknown).
    synced_s: Option<f64>,
    jitter_seed: u64,
    outage: Option<(f64, f64, Proxy)>,
    /// Calls given up in a row with no answer at all, outside the outage.
    unreachable_streak: u32,
    /// Counters.
    pub stats: LinkStats,
}

/// How long (real time) a call of the ride in progress is retried before the
/// run gives up altogether: a rider standing at an unlocked bike waits.
pub const HARD_BUDGET: Duration = Duration::from_secs(600);

impl Link {
    /// A link to `api` as `operator`, optionally through an outage proxy
    /// that is down over `[start_s, end_s)` of simulated time.
    pub fn new(api: Api, operator: &str, seed: u64, outage: Option<(f64, f64, Proxy)>) -> Self {
        Self {
            api,
            operator: operator.to_string(),
            now_s: 0.0,
            synced_s: None,
            jitter_seed: seed,
            outage,
            unreachable_streak: 0,
            stats: LinkStats::default(),
        }
    }

    /// The operator token.
    pub fn operator(&self) -> &str {
        &self.operator
    }

    /// Simulated time moves to `t_s` (calls from now on happen then).
    pub fn advance(&mut self, t_s: f64) {
        self.now_s = self.now_s.max(t_s);
        if let Some((start, end, proxy)) = &self.outage {
            proxy.set_down((*start..*end).contains(&self.now_s));
        }
    }

    /// The outage is over for good (the final queries).
    ///
    /// The relay stays: every client's base URL is the relay's, and dropping
    /// the last handle stops its listener. The final queries then reached
    /// fleetd only over connections still pooled from before, so after an
    /// outage that ran past the run's end (every connection cut) they found
    /// nothing listening and the run failed.
    pub fn end_outage(&mut self) {
        if let Some((start, end, proxy)) = &mut self.outage {
            proxy.set_down(false);
            // An empty window: `advance` and `in_outage` see no outage from here.
            *start = f64::INFINITY;
            *end = f64::INFINITY;
        }
    }

    /// Whether the simulated outage is on now.
    pub fn in_outage(&self) -> bool {
        self.outage
            .as_ref()
            .is_some_and(|(start, end, _)| (*start..*end).contains(&self.now_s))
    }

    /// Forget what fleetd's clock reads (its answer contradicted ours).
    pub fn desync(&mut self) {
        self.synced_s = None;
    }

    async fn sync_clock(&mut self) -> Result<(), HttpError> {
        if self.synced_s == Some(self.now_s) {
            return Ok(());
        }
        if self.synced_s.is_none() {
            self.stats.clock_resyncs += 1;
        }
        self.api
            .put(
                &self.operator,
                "/v1/clock",
                &json!({"now": rfc3339(self.now_s)}),
            )
            .await?;
        self.stats.clock_moves += 1;
        self.synced_s = Some(self.now_s);
        Ok(())
    }

    /// Make a call at the current simulated time: move fleetd's clock first
    /// if needed, retry transient failures in real time for up to `budget`.
    pub async fn call<T, E, F>(&mut self, budget: Duration, mut op: F) -> Result<T, CallError<E>>
    where
        E: Transient,
        F: AsyncFnMut() -> Result<T, E>,
    {
        let started = Instant::now();
        self.jitter_seed = self.jitter_seed.wrapping_add(1);
        let mut backoff = Backoff::new(
            Duration::from_millis(20),
            Duration::from_secs(2),
            self.jitter_seed,
        );
        loop {
            let (failure, no_answer) = match self.sync_clock().await {
                Err(e) if e.transient() => (e.to_string(), e.no_answer()),
                Err(e) => {
                    self.unreachable_streak = 0;
                    return Err(CallError::Clock(e));
                }
                Ok(()) => match op().await {
                    Ok(v) => {
                        self.unreachable_streak = 0;
                        return Ok(v);
                    }
                    Err(e) if e.transient() => (e.to_string(), e.no_answer()),
                    Err(e) => {
                        self.unreachable_streak = 0;
                        return Err(CallError::Refused(e));
                    }
                },
            };
            // fleetd may have restarted: its clock is unknown from here on.
            self.synced_s = None;
            let wait = backoff.next_delay();
            if started.elapsed() + wait > budget {
                self.stats.calls_given_up += 1;
                // The injected outage ends at a known simulated time; and a
                // fleetd that answers (5xx) is there: neither is "gone".
                if no_answer && !self.in_outage() {
                    self.unreachable_streak += 1;
                    if self.unreachable_streak >= MAX_UNREACHABLE_CALLS {
                        return Err(CallError::Down(failure));
                    }
                } else {
                    self.unreachable_streak = 0;
                }
                return Err(CallError::Unreachable(failure));
            }
            self.stats.retries_real_time += 1;
            tracing::debug!(error = %failure, "fleetd call failed; retrying");
            tokio::time::sleep(wait).await;
        }
    }
}
