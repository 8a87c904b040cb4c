//! The injected clock. Everything in fleetd that asks "what time is it"
//! (reservation expiry, lost contact, event times, rental timestamps) asks a
//! [`Clock`], so the simulator can run fleetd in simulated time.
//!
//! [`ManualClock`] only moves forward, when told: by `PUT /v1/clock` (operator
//! role, only with `CLOCK=manual`) or by [`ManualClock::set`] in-process. A
//! manual clock lives in one process: run a single replica in simulated time.
//! Its reading is saved in the database at every `PUT /v1/clock`, and
//! [`crate::AppState::resume`] starts from it, so a restart does not go back in time.
//!
//! Token expiry is the exception: credentials expire in real time
//! ([`Clock`] is not consulted), so a simulation cannot keep a stolen token alive.

use std::sync::Mutex;

use chrono::{DateTime, Utc};

/// A source of the current time.
pub trait Clock: Send + Sync + std::fmt::Debug + 'static {
    /// Now, UTC.
    fn now(&self) -> DateTime<Utc>;
    /// The manual clock behind this one, if it can be driven.
    fn as_manual(&self) -> Option<&ManualClock> {
        None
    }
}

/// The system's wall clock.
#[derive(Debug, Default, Clone, Copy)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now(&self) -> DateTime<Utc> {
        Utc::now()
    }
}

/// A clock that moves only when set, and only forward.
#[derive(Debug)]
pub struct ManualClock {
    now: Mutex<DateTime<Utc>>,
    /// Held by `PUT /v1/clock` from computing a move to applying it, so that
    /// the move is saved before the clock shows it (a refused save leaves
    /// the clock where it was) and two moves cannot both start from the same
    /// reading (each `advance_s` counts once).
    pub moving: tokio::sync::Mutex<()>,
}

/// The manual clock refused a move.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ClockMoveError {
    /// Asked to go back in time.
    #[error("the clock only moves forward: it reads {current}, asked for {requested}")]
    Backwards {
        /// Current reading.
        current: DateTime<Utc>,
        /// Requested time.
        requested: DateTime<Utc>,
    },
    /// Asked to go past the last instant RFC 3339 can write.
    #[error(
        "the clock cannot go past {}: asked for {requested}",
        rfc3339(latest())
    )]
    BeyondRange {
        /// The requested time (or the step that would overshoot), as given.
        requested: String,
    },
}

/// The last instant the manual clock may read, 9999-12-31T23:59:59.999Z.
///
/// Why a bound: every time fleetd writes is RFC 3339, whose year has four
/// digits; past it chrono writes `+10000-…`, which no client parses, and a
/// step far enough beyond would overflow chrono's range.
pub fn latest() -> DateTime<Utc> {
    DateTime::from_timestamp_millis(253_402_300_799_999).unwrap_or(DateTime::<Utc>::MAX_UTC)
}

impl ManualClock {
    /// A clock reading `start`.
    pub fn new(start: DateTime<Utc>) -> Self {
        Self {
            now: Mutex::new(start),
            moving: tokio::sync::Mutex::new(()),
        }
    }

    /// Move the clock to `t` (not backwards: time-ordered data such as expiries
    /// and the event log assume a monotonic clock; not past [`latest`]).
    pub fn set(&self, t: DateTime<Utc>) -> Result<DateTime<Utc>, ClockMoveError> {
        let mut now = self.now.lock().unwrap_or_else(|e| e.into_inner());
        *now = Self::to(*now, t)?;
        Ok(t)
    }

    /// Move the clock forward by `d` (a negative `d` does not move it), not past
    /// [`latest`]; a refused step leaves the clock where it was.
    pub fn advance(&self, d: chrono::Duration) -> Result<DateTime<Utc>, ClockMoveError> {
        let mut now = self.now.lock().unwrap_or_else(|e| e.into_inner());
        *now = Self::by(*now, d)?;
        Ok(*now)
    }

    /// Where [`ManualClock::set`] would take the clock, without moving it.
    pub fn would_set(&self, t: DateTime<Utc>) -> Result<DateTime<Utc>, ClockMoveError> {
        Self::to(self.now(), t)
    }

    /// Where [`ManualClock::advance`] would take the clock, without moving it.
    pub fn would_advance(&self, d: chrono::Duration) -> Result<DateTime<Utc>, ClockMoveError> {
        Self::by(self.now(), d)
    }

    fn to(now: DateTime<Utc>, t: DateTime<Utc>) -> Result<DateTime<Utc>, ClockMoveError> {
        if t < now {
            return Err(ClockMoveError::Backwards {
                current: now,
                requested: t,
            });
        }
        if t > latest() {
            return Err(ClockMoveError::BeyondRange {
                requested: t.to_rfc3339(),
            });
        }
        Ok(t)
    }

    fn by(now: DateTime<Utc>, d: chrono::Duration) -> Result<DateTime<Utc>, ClockMoveError> {
        now.checked_add_signed(d.max(chrono::Duration::zero()))
            .filter(|t| *t <= latest())
            .ok_or_else(|| ClockMoveError::BeyondRange {
                requested: format!("{} + {} s", now.to_rfc3339(), d.num_seconds()),
            })
    }
}

impl Clock for ManualClock {
    fn now(&self) -> DateTime<Utc> {
        *self.now.lock().unwrap_or_else(|e| e.into_inner())
    }
    fn as_manual(&self) -> Option<&ManualClock> {
        Some(self)
    }
}

/// Milliseconds since the epoch, the storage form of a time.
pub fn to_ms(t: DateTime<Utc>) -> i64 {
    t.timestamp_millis()
}

/// Back from storage form.
pub fn from_ms(ms: i64) -> DateTime<Utc> {
    DateTime::from_timestamp_millis(ms).unwrap_or(DateTime::UNIX_EPOCH)
}

/// RFC 3339 with a `Z`, as the API writes every time.
pub fn rfc3339(t: DateTime<Utc>) -> String {
    t.to_rfc3339_opts(chrono::SecondsFormat::Millis, true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manual_clock_moves_only_forward() {
        let t0 = DateTime::parse_from_rfc3339("2026-01-01T00:00:00Z")
            .unwrap()
            .to_utc();
        let c = ManualClock::new(t0);
        assert_eq!(c.now(), t0);
        let t1 = c.advance(chrono::Duration::seconds(60)).unwrap();
        assert_eq!(c.now(), t1);
        assert!(c.set(t0).is_err());
        assert_eq!(c.now(), t1);
    }

    #[test]
    fn manual_clock_stays_within_what_rfc3339_can_write() {
        let c = ManualClock::new(from_ms(0));
        assert_eq!(rfc3339(latest()), "9999-12-31T23:59:59.999Z");
        c.set(latest()).unwrap();
        assert!(matches!(
            c.advance(chrono::Duration::milliseconds(1)),
            Err(ClockMoveError::BeyondRange { .. })
        ));
        assert!(c.set(latest() + chrono::Duration::milliseconds(1)).is_err());
        assert_eq!(c.now(), latest(), "a refused move leaves the clock");
        let c = ManualClock::new(from_ms(0));
        assert!(c.advance(chrono::Duration::MAX).is_err());
        assert_eq!(c.now(), from_ms(0));
    }

    #[test]
    fn storage_form_round_trips() {
        let t = DateTime::parse_from_rfc3339("2026-12-12T14:45:00.123Z")
            .unwrap()
            .to_utc();
        assert_eq!(from_ms(to_ms(t)), t);
        assert_eq!(rfc3339(t), "2026-12-12T14:45:00.123Z");
    }
}
