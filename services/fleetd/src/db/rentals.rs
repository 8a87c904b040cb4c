//! The rental lifecycle's transactions: reserve, unlock, acknowledge, cancel,
//! force-close, lock, sweep. Each transition is an `UPDATE … WHERE state = old`
//! inside a transaction, and the database trigger refuses any transition the
//! state machine does not allow.

use sqlx::AnyConnection;

use std::sync::LazyLock;

use sqlx::FromRow;

use super::bikes::{OPEN_RENTAL_STATES, bind_events, events_insert_sql, insert_event};
use super::{NewEvent, RentalRow, Store, StoreError, StoreResult, db};

const RENTAL_COLS: &str = "id, bike_id, rider_id, state, reserved_at, expires_at, unlock_requested_at, started_at,
    closed_at, request_json, route_json, setpoint_json, soc_start, lock_report_json, lock_response_json,
    ride_ended_at, duration_s, distance_m, soc_end, charged_wh, assist_wh";

/// The lock transaction's one read: the rental with what closing it needs.
#[derive(Debug, FromRow)]
struct LockRead {
    #[sqlx(flatten)]
    rental: RentalRow,
    rider_type: Option<String>,
    psi: Option<String>,
    profile_version: Option<i64>,
    bike_soc: f64,
    /// The bike's type: what the report must carry ([`LockRules::check`]).
    bike_type: String,
    /// The bike row as read, for [`bike_part_applies`] and the guard of
    /// [`BIKE_AT_LOCK`].
    bike_last_reported: i64,
    bike_public_id: String,
    /// Open rentals of the bike other than this one (a new ride after this
    /// one was closed without its report).
    bike_other_open: i64,
}

/// The lock report's one read: the rental joined with its rider's type and
/// profile, its bike's old SoC, last report and public id, and whether the
/// bike has another open rental (through the partial index
/// `rentals_one_open_per_bike`, whose predicate this is). No row lock on either backend: SQLite
/// serialises writers, and on PostgreSQL the writes are guarded by what was
/// read (the rental's state, the profile's version), see [`Store::lock_apply`].
static LOCK_READ: LazyLock<String> = LazyLock::new(|| {
    let cols = RENTAL_COLS
        .split(',')
        .map(|c| format!("r.{}", c.trim()))
        .collect::<Vec<_>>()
        .join(", ");
    format!(
        "SELECT {cols}, d.rider_type, p.psi, p.version AS profile_version, b.soc AS bike_soc,
                b.bike_type AS bike_type, b.last_reported AS bike_last_reported, b.public_id AS bike_public_id,
                (SELECT COUNT(*) FROM rentals o WHERE o.bike_id = r.bike_id
                   AND o.state IN {OPEN_RENTAL_STATES} AND o.id <> r.id) AS bike_other_open
         FROM rentals r JOIN riders d ON d.id = r.rider_id JOIN bikes b ON b.id = r.bike_id
         LEFT JOIN profiles p ON p.rider_id = r.rider_id
         WHERE r.id = $1"
    )
});

/// The reservation's read of its bike: SoC, status, fault, `'lost'` when
/// unaccounted, type.
type ReserveBike = (f64, String, Option<String>, Option<String>, String);

/// What the reservation transaction read that its set-point depends on
/// (a domain type: the set-point is a function of it).
pub use crate::domain::setpoint::ReserveRead;

/// What a reservation inserts.
#[derive(Debug, Clone)]
pub struct NewRental<'a> {
    /// New rental id.
    pub id: &'a str,
    /// Bike.
    pub bike_id: &'a str,
    /// Rider.
    pub rider_id: &'a str,
    /// Now.
    pub now: i64,
    /// Expiry of the reservation.
    pub expires_at: i64,
    /// Idempotency key of the request, if any.
    pub idempotency_key: Option<&'a str>,
    /// The request, canonical JSON.
    pub request_json: &'a str,
    /// The route, JSON.
    pub route_json: Option<&'a str>,
}

/// A reservation either created a rental or found the one an earlier try with
/// the same `Idempotency-Key` created.
#[derive(Debug, Clone)]
pub enum Reserved {
    /// New rental.
    Created(RentalRow),
    /// The earlier one.
    Replayed(RentalRow),
}

/// The lock report's effect.
#[derive(Debug, Clone)]
pub enum Locked {
    /// Applied now; the answer, JSON.
    Applied(String),
    /// The same report was applied before; the first answer, JSON.
    Replayed(String),
}

async fn event(
    conn: &mut AnyConnection,
    bike_id: &str,
    kind: &'static str,
    reason: Option<&'static str>,
    at: i64,
    rental: &str,
) -> StoreResult<()> {
    insert_event(
        conn,
        &NewEvent {
            bike_id,
            event_type: kind,
            reason,
            at,
            rental_id: Some(rental),
            battery_level: None,
            pos: None,
        },
    )
    .await
}

impl Store {
    async fn rental_in(
        &self,
        conn: &mut AnyConnection,
        id: &str,
        lock: bool,
    ) -> StoreResult<Option<RentalRow>> {
        let fu = if lock { self.for_update() } else { "" };
        sqlx::query_as::<_, RentalRow>(&format!(
            "SELECT {RENTAL_COLS} FROM rentals WHERE id = $1{fu}"
        ))
        .bind(id)
        .fetch_optional(&mut *conn)
        .await
        .map_err(db)
    }

    /// One rental.
    pub async fn rental(&self, id: &str) -> StoreResult<Option<RentalRow>> {
        sqlx::query_as::<_, RentalRow>(&format!("SELECT {RENTAL_COLS} FROM rentals WHERE id = $1"))
            .bind(id)
            .fetch_optional(&self.read)
            .await
            .map_err(db)
    }

    async fn rental_by_key(&self, rider_id: &str, key: &str) -> StoreResult<Option<RentalRow>> {
        sqlx::query_as::<_, RentalRow>(&format!(
            "SELECT {RENTAL_COLS} FROM rentals WHERE rider_id = $1 AND idempotency_key = $2"
        ))
        .bind(rider_id)
        .bind(key)
        .fetch_optional(&self.write)
        .await
        .map_err(db)
    }

    /// Expire the stale reservations of a bike or a rider (inside a transaction).
    /// Two updates rather than one with `OR`, so each uses its index.
    async fn expire_stale(
        &self,
        conn: &mut AnyConnection,
        bike_id: &str,
        rider_id: &str,
        now: i64,
    ) -> StoreResult<()> {
        for (col, key) in [("bike_id", bike_id), ("rider_id", rider_id)] {
            let expired: Vec<(String, String)> = sqlx::query_as(&format!(
                "UPDATE rentals SET state = 'expired', closed_at = $1
                 WHERE {col} = $2 AND state IN ('reserved', 'unlocking') AND expires_at <= $1
                 RETURNING id, bike_id"
            ))
            .bind(now)
            .bind(key)
            .fetch_all(&mut *conn)
            .await
            .map_err(db)?;
            for (id, bike) in expired {
                event(conn, &bike, "reservation_cancel", Some("expired"), now, &id).await?;
            }
        }
        Ok(())
    }

    /// The rental a reservation with this rider's Idempotency-Key already
    /// made, if any: `Ok(Some)` when `request_json` is the same request (its
    /// replay), a conflict (`idempotency_key_reused`) when it is another one.
    /// Asked before any costly work (a routed reservation's planning), so a
    /// retry is answered from the database alone.
    pub async fn reservation_replay(
        &self,
        rider_id: &str,
        key: &str,
        request_json: &str,
    ) -> StoreResult<Option<RentalRow>> {
        match self.rental_by_key(rider_id, key).await? {
            None => Ok(None),
            Some(found) => match replay(found, request_json)? {
                Reserved::Replayed(row) | Reserved::Created(row) => Ok(Some(row)),
            },
        }
    }

    /// Reserve a bike. `setpoint(read)` gives the set-point JSON from the
    /// bike's SoC and type and the rider's stored ψ and type ([`ReserveRead`]),
    /// inside the transaction: a caller that computed it before from an
    /// earlier read of the same values hands that back, and computes only if
    /// the read differs (`domain::setpoint::precomputed_or`).
    pub async fn reserve(
        &self,
        r: &NewRental<'_>,
        setpoint: impl FnOnce(ReserveRead<'_>) -> Result<String, crate::domain::Invalid>,
    ) -> StoreResult<Reserved> {
        if let Some(key) = r.idempotency_key {
            if let Some(found) = self.rental_by_key(r.rider_id, key).await? {
                return replay(found, r.request_json);
            }
        }
        match self.reserve_tx(r, setpoint).await {
            Ok(row) => Ok(Reserved::Created(row)),
            // A concurrent try with the same key may have won the race: answer with its rental.
            Err(StoreError::Conflict(c)) => {
                if let Some(key) = r.idempotency_key {
                    if let Some(found) = self.rental_by_key(r.rider_id, key).await? {
                        return replay(found, r.request_json);
                    }
                }
                // An unnamed unique violation here can only be an open rental.
                Err(StoreError::Conflict(if c == "unique" {
                    "rentals_one_open_per_bike"
                } else {
                    c
                }))
            }
            Err(e) => Err(e),
        }
    }

    async fn reserve_tx(
        &self,
        r: &NewRental<'_>,
        setpoint: impl FnOnce(ReserveRead<'_>) -> Result<String, crate::domain::Invalid>,
    ) -> StoreResult<RentalRow> {
        let mut tx = self.write.begin().await.map_err(db)?;
        // The bike's row is locked (PostgreSQL) before its status is read, and
        // before any rental row is touched (the lock order of every
        // transaction here: bike, then rentals). Unlocked, a retirement
        // committed between this read and the insert went unseen under READ
        // COMMITTED and the new rental landed on a retired bike; locked, a
        // retirement in flight (`retire_bike` updates the bike row first) is
        // waited for and its status read. SQLite's one writer orders the two.
        let bike: Option<ReserveBike> = sqlx::query_as(&format!(
            "SELECT b.soc, b.status, b.fault, CASE WHEN {} THEN 'lost' END, b.bike_type FROM bikes b WHERE b.id = $1{}",
            super::bikes::UNACCOUNTED,
            self.for_update()
        ))
        .bind(r.bike_id)
        .fetch_optional(&mut *tx)
        .await
        .map_err(db)?;
        let Some((soc, status, fault, lost, bike_type)) = bike else {
            return Err(StoreError::NotFound("bike"));
        };
        if lost.is_some() {
            return Err(StoreError::Conflict("bike_unaccounted"));
        }
        if status != "in_service" {
            return Err(StoreError::Conflict("bike_retired"));
        }
        if fault.is_some() {
            return Err(StoreError::Conflict("bike_disabled"));
        }
        self.expire_stale(&mut tx, r.bike_id, r.rider_id, r.now)
            .await?;
        let rider: Option<(Option<i64>, Option<String>, Option<String>)> = sqlx::query_as(
            "SELECT r.retired_at, p.psi, r.rider_type FROM riders r LEFT JOIN profiles p ON p.rider_id = r.id WHERE r.id = $1",
        )
        .bind(r.rider_id)
        .fetch_optional(&mut *tx)
        .await
        .map_err(db)?;
        let Some((retired, psi, rider_type)) = rider else {
            return Err(StoreError::NotFound("rider"));
        };
        if retired.is_some() {
            return Err(StoreError::Conflict("rider_retired"));
        }
        let setpoint_json = setpoint(ReserveRead {
            soc,
            bike_type: &bike_type,
            psi: psi.as_deref(),
            rider_type: rider_type.as_deref(),
        })?;
        sqlx::query(
            "INSERT INTO rentals (id, bike_id, rider_id, state, reserved_at, expires_at, idempotency_key,
                                  request_json, route_json, setpoint_json, soc_start)
             VALUES ($1, $2, $3, 'reserved', $4, $5, $6, $7, $8, $9, $10)",
        )
        .bind(r.id)
        .bind(r.bike_id)
        .bind(r.rider_id)
        .bind(r.now)
        .bind(r.expires_at)
        .bind(r.idempotency_key)
        .bind(r.request_json)
        .bind(r.route_json)
        .bind(&setpoint_json)
        .bind(soc)
        .execute(&mut *tx)
        .await
        .map_err(db)?;
        event(&mut tx, r.bike_id, "reservation_start", None, r.now, r.id).await?;
        let row = self
            .rental_in(&mut tx, r.id, false)
            .await?
            .expect("just inserted");
        tx.commit().await.map_err(db)?;
        Ok(row)
    }

    /// Move a rental from one of `from` to `to`, with an event. Returns the new row.
    async fn transition(
        &self,
        id: &str,
        now: i64,
        decide: impl FnOnce(
            &RentalRow,
        )
            -> StoreResult<Option<(&'static str, &'static str, Option<&'static str>)>>,
    ) -> StoreResult<RentalRow> {
        self.transition_with(id, now, 0, decide).await
    }

    /// [`Store::transition`]; a move to `unlocking` also extends `expires_at`
    /// to at least `now + ack_window_ms`.
    async fn transition_with(
        &self,
        id: &str,
        now: i64,
        ack_window_ms: i64,
        decide: impl FnOnce(
            &RentalRow,
        )
            -> StoreResult<Option<(&'static str, &'static str, Option<&'static str>)>>,
    ) -> StoreResult<RentalRow> {
        let mut tx = self.write.begin().await.map_err(db)?;
        if self.backend == super::Backend::Postgres {
            // Lock order: the bike, then its rental, as `idle_report` and
            // `reserve_tx` take them. A move to `active` writes the bike row
            // (its public id) after locking the rental; taking the rental first
            // while an idle report held the bike and waited for the rental was
            // a deadlock (one of the two aborted with a 503). A rental's bike
            // never changes, so the join needs no lock of its own on the rental.
            sqlx::query(
                "SELECT b.id FROM bikes b JOIN rentals r ON r.bike_id = b.id WHERE r.id = $1
                 FOR UPDATE OF b",
            )
            .bind(id)
            .execute(&mut *tx)
            .await
            .map_err(db)?;
        }
        let Some(row) = self.rental_in(&mut tx, id, true).await? else {
            return Err(StoreError::NotFound("rental"));
        };
        let decision = match decide(&row) {
            Ok(d) => d,
            Err(StoreError::Gone) => {
                // Expire it now, so the answer and the state agree.
                if matches!(row.state.as_str(), "reserved" | "unlocking") {
                    sqlx::query(
                        "UPDATE rentals SET state = 'expired', closed_at = $1 WHERE id = $2",
                    )
                    .bind(now)
                    .bind(id)
                    .execute(&mut *tx)
                    .await
                    .map_err(db)?;
                    event(
                        &mut tx,
                        &row.bike_id,
                        "reservation_cancel",
                        Some("expired"),
                        now,
                        id,
                    )
                    .await?;
                    tx.commit().await.map_err(db)?;
                }
                return Err(StoreError::Gone);
            }
            Err(e) => return Err(e),
        };
        let Some((to, event_type, reason)) = decision else {
            // Already there: an idempotent retry.
            return Ok(row);
        };
        let col = match to {
            // CASE rather than GREATEST/MAX: the same SQL on both databases.
            "unlocking" => {
                ", unlock_requested_at = $1,
                 expires_at = CASE WHEN expires_at < $1 + CAST($5 AS BIGINT)
                                   THEN $1 + CAST($5 AS BIGINT) ELSE expires_at END"
            }
            "active" => ", started_at = $1",
            _ => ", closed_at = $1",
        };
        let sql = format!("UPDATE rentals SET state = $2{col} WHERE id = $3 AND state = $4");
        let mut update = sqlx::query(&sql)
            .bind(now)
            .bind(to)
            .bind(id)
            .bind(&row.state);
        if to == "unlocking" {
            update = update.bind(ack_window_ms);
        }
        let r = update.execute(&mut *tx).await.map_err(db)?;
        if r.rows_affected() != 1 {
            return Err(StoreError::Conflict("rentals_state_transition"));
        }
        if to == "active" {
            // GBFS: a vehicle_id must not link a trip's start to its end. The
            // bike leaves the feed now; it comes back under an id never shown
            // before the trip, however the trip ends (a lock report rotates it
            // again; a ride marked lost or force-closed by an operator does not).
            sqlx::query("UPDATE bikes SET public_id = $1 WHERE id = $2")
                .bind(crate::auth::new_id("v"))
                .bind(&row.bike_id)
                .execute(&mut *tx)
                .await
                .map_err(db)?;
        }
        event(&mut tx, &row.bike_id, event_type, reason, now, id).await?;
        let row = self.rental_in(&mut tx, id, false).await?.expect("exists");
        tx.commit().await.map_err(db)?;
        Ok(row)
    }

    /// The rider asks to unlock: reserved → unlocking (the bike's long poll picks it up).
    ///
    /// The deadline moves to at least `now + ack_window_ms`: the bike must
    /// see the command and acknowledge it before `expires_at`, and a rider
    /// who asks in the reservation's last seconds would otherwise leave it no
    /// time to. The deadline is then strict ([`Store::ack_unlocked`]).
    pub async fn request_unlock(
        &self,
        id: &str,
        now: i64,
        ack_window_ms: i64,
    ) -> StoreResult<RentalRow> {
        self.transition_with(id, now, ack_window_ms, |row| match row.state.as_str() {
            "reserved" | "unlocking" if row.expires_at <= now => Err(StoreError::Gone),
            "reserved" => Ok(Some((
                "unlocking",
                "reservation_start",
                Some("unlock_requested"),
            ))),
            "unlocking" | "active" => Ok(None),
            "expired" => Err(StoreError::Gone),
            _ => Err(StoreError::Conflict("rental_closed")),
        })
        .await
    }

    /// The bike acknowledges the unlock: unlocking → active; the ride starts now.
    ///
    /// Past `expires_at` the acknowledgement is refused (410) and the rental
    /// expired in the same transaction, whether or not the sweep has run yet:
    /// the answer must not depend on the sweep's timing, and the bike opens its
    /// lock only on a successful acknowledgement. A repeated acknowledgement of
    /// a ride that started is still a 200.
    ///
    /// A rental an operator closed while it was still `unlocking` (its
    /// `started_at` is NULL) never had a ride: the acknowledgement is a 409
    /// (`rental_closed_before_ride`), not the idempotent 200 a force-closed
    /// ride gets, because a 200 would make the bike open its lock for a ride
    /// no rental covers while the bike is listed as free.
    pub async fn ack_unlocked(&self, id: &str, now: i64) -> StoreResult<RentalRow> {
        self.transition(id, now, |row| match row.state.as_str() {
            "unlocking" if row.expires_at <= now => Err(StoreError::Gone),
            "unlocking" => Ok(Some(("active", "trip_start", None))),
            "force_closed" if row.started_at.is_none() => {
                Err(StoreError::Conflict("rental_closed_before_ride"))
            }
            "active" | "completed" | "lost_contact" | "force_closed" => Ok(None),
            "reserved" => Err(StoreError::Conflict("unlock_not_requested")),
            "expired" => Err(StoreError::Gone),
            _ => Err(StoreError::Conflict("rental_closed")),
        })
        .await
    }

    /// Cancel a reservation (rider or operator). Past `expires_at` it is a 410
    /// that expires the rental, as unlock and the acknowledgement are: the
    /// answer and the state must not depend on whether the sweep ran yet.
    pub async fn cancel(&self, id: &str, now: i64, reason: &'static str) -> StoreResult<RentalRow> {
        self.transition(id, now, |row| match row.state.as_str() {
            "reserved" | "unlocking" if row.expires_at <= now => Err(StoreError::Gone),
            "reserved" | "unlocking" => Ok(Some(("cancelled", "reservation_cancel", Some(reason)))),
            "cancelled" => Ok(None),
            "expired" => Err(StoreError::Gone),
            _ => Err(StoreError::Conflict("rental_started")),
        })
        .await
    }

    /// An operator closes an open rental.
    pub async fn force_close(&self, id: &str, now: i64) -> StoreResult<RentalRow> {
        self.transition(id, now, |row| match row.state.as_str() {
            "reserved" | "unlocking" => Ok(Some((
                "force_closed",
                "reservation_cancel",
                Some("operator"),
            ))),
            "active" => Ok(Some(("force_closed", "trip_end", Some("operator")))),
            "force_closed" => Ok(None),
            _ => Err(StoreError::Conflict("rental_closed")),
        })
        .await
    }

    /// Rentals waiting for this bike to unlock.
    pub async fn pending_unlocks(&self, bike_id: &str) -> StoreResult<Vec<RentalRow>> {
        sqlx::query_as::<_, RentalRow>(&format!(
            "SELECT {RENTAL_COLS} FROM rentals WHERE bike_id = $1 AND state = 'unlocking'"
        ))
        .bind(bike_id)
        .fetch_all(&self.read)
        .await
        .map_err(db)
    }

    /// Expire overdue reservations and mark rides without a lock report since
    /// `lost_before` as `lost_contact`. Returns (expired, lost).
    ///
    /// Most sweeps find nothing due, so one read asks first and only then is
    /// the write transaction opened: the background sweeper and every
    /// `PUT /v1/clock` then cost one statement instead of four, and SQLite's
    /// write lock is not taken for nothing. Nothing can become due for this
    /// `now` between the read and the write: a new reservation expires after
    /// `now`, a new ride started after `lost_before`.
    pub async fn sweep(&self, now: i64, lost_before: i64) -> StoreResult<(usize, usize)> {
        let (due,): (i64,) = sqlx::query_as(
            "SELECT (SELECT COUNT(*) FROM rentals
                     WHERE state IN ('reserved', 'unlocking') AND expires_at <= $1)
                  + (SELECT COUNT(*) FROM rentals WHERE state = 'active' AND started_at <= $2)",
        )
        .bind(now)
        .bind(lost_before)
        .fetch_one(&self.read)
        .await
        .map_err(db)?;
        if due == 0 {
            return Ok((0, 0));
        }
        let mut tx = self.write.begin().await.map_err(db)?;
        let expired: Vec<(String, String)> = sqlx::query_as(
            "UPDATE rentals SET state = 'expired', closed_at = $1
             WHERE state IN ('reserved', 'unlocking') AND expires_at <= $1 RETURNING id, bike_id",
        )
        .bind(now)
        .fetch_all(&mut *tx)
        .await
        .map_err(db)?;
        for (id, bike) in &expired {
            event(
                &mut tx,
                bike,
                "reservation_cancel",
                Some("expired"),
                now,
                id,
            )
            .await?;
        }
        let lost: Vec<(String, String)> = sqlx::query_as(
            "UPDATE rentals SET state = 'lost_contact', closed_at = $1
             WHERE state = 'active' AND started_at <= $2 RETURNING id, bike_id",
        )
        .bind(now)
        .bind(lost_before)
        .fetch_all(&mut *tx)
        .await
        .map_err(db)?;
        for (id, bike) in &lost {
            event(&mut tx, bike, "comms_lost", None, now, id).await?;
        }
        tx.commit().await.map_err(db)?;
        Ok((expired.len(), lost.len()))
    }

    /// A rider's rentals, newest first (by time, then id), after the cursor
    /// (`before` ms, `before_id`): reserved before `before`, or at `before`
    /// with an id below `before_id` (`""`: none).
    pub async fn rider_rentals(
        &self,
        rider_id: &str,
        before: i64,
        before_id: &str,
        limit: i64,
    ) -> StoreResult<Vec<RentalRow>> {
        sqlx::query_as::<_, RentalRow>(&format!(
            "SELECT {RENTAL_COLS} FROM rentals
             WHERE rider_id = $1 AND (reserved_at < $2 OR (reserved_at = $2 AND id < $3))
             ORDER BY reserved_at DESC, id DESC LIMIT $4"
        ))
        .bind(rider_id)
        .bind(before)
        .bind(before_id)
        .bind(limit)
        .fetch_all(&self.read)
        .await
        .map_err(db)
    }

    /// Rentals in the given states (open rentals, lost contacts), newest first.
    pub async fn rentals_in_states(
        &self,
        states: &[&str],
        limit: i64,
    ) -> StoreResult<Vec<RentalRow>> {
        // The states are fixed words from our own code, never user input.
        let list = states
            .iter()
            .filter(|s| crate::domain::rental::RentalState::parse(s).is_some())
            .map(|s| format!("'{s}'"))
            .collect::<Vec<_>>()
            .join(", ");
        if list.is_empty() {
            return Ok(Vec::new());
        }
        sqlx::query_as::<_, RentalRow>(&format!(
            "SELECT {RENTAL_COLS} FROM rentals WHERE state IN ({list}) ORDER BY reserved_at DESC LIMIT $1"
        ))
        .bind(limit)
        .fetch_all(&self.read)
        .await
        .map_err(db)
    }
}

/// A ride cannot end before it started. The bike's clock may lag fleetd's
/// (the bike agent corrects it from each answer's `Date`, but a report can be
/// from before the first answer), so the allowance is the same day that
/// `LockReport::validate` gives a clock running ahead. Without the bound a
/// report dated 1970 was stored as the ride's end, and receipts and the
/// statistics window read it.
fn check_ended_after_start(ended_at_ms: i64, started_at_ms: Option<i64>) -> StoreResult<()> {
    use crate::domain::rental::MAX_ENDED_AHEAD_S;
    let Some(started) = started_at_ms else {
        return Ok(());
    };
    if ended_at_ms < started - MAX_ENDED_AHEAD_S * 1000 {
        let at = |ms| crate::clock::rfc3339(crate::clock::from_ms(ms));
        return Err(StoreError::Domain(crate::domain::Invalid::new(
            "ended_at",
            format!(
                "{} is more than {MAX_ENDED_AHEAD_S} s before the ride started ({}): check the bike's clock",
                at(ended_at_ms),
                at(started)
            ),
        )));
    }
    Ok(())
}

fn replay(found: RentalRow, request_json: &str) -> StoreResult<Reserved> {
    if found.request_json == request_json {
        Ok(Reserved::Replayed(found))
    } else {
        Err(StoreError::Conflict("idempotency_key_reused"))
    }
}

/// What the lock transaction writes, prepared by the caller.
#[derive(Debug, Clone)]
pub struct LockWrite {
    /// The report, canonical JSON.
    pub report_json: String,
    /// Bike-reported end, ms.
    pub ended_at: i64,
    /// Duration, s.
    pub duration_s: f64,
    /// Distance, m.
    pub distance_m: f64,
    /// SoC at lock.
    pub soc: f64,
    /// Position.
    pub lat: f64,
    /// Position.
    pub lon: f64,
    /// Net energy into the battery, Wh.
    pub charged_wh: f64,
    /// Assistance, Wh.
    pub assist_wh: f64,
    /// The bike's next public id (GBFS ids rotate after every trip).
    pub new_public_id: String,
    /// Now (server clock), ms.
    pub now: i64,
}

/// The caller's part of the lock transaction: what it computes from the rows
/// read inside it. A trait object, so a report can wait in the SQLite writer's
/// queue ([`Store::lock`]) beside others.
pub trait LockRules: Send + Sync + std::fmt::Debug + 'static {
    /// Check the report against what depends on the bike's type (`parallel`
    /// or `series`, as read in the transaction); a refusal changes nothing.
    fn check(&self, bike_type: &str) -> Result<(), crate::domain::Invalid>;
    /// The rider's new ψ JSON from the stored one (if any) and the rider type;
    /// `None` leaves the profile as it is (no EMA, no version bump: a
    /// series-hybrid ride, which has no ψ).
    fn updated_psi(
        &self,
        old_psi: Option<&str>,
        rider_type: Option<&str>,
    ) -> Result<Option<String>, crate::domain::Invalid>;
    /// The answer stored with the report (a retry gets it back), from the closed rental.
    fn render(&self, done: &RentalRow) -> String;
    /// The battery event to log for this SoC change, if any.
    fn battery_event(&self, old_soc: f64, new_soc: f64) -> Option<&'static str>;
}

/// One lock report: rental `id`, sent by `bike_id`, what to write and how.
#[derive(Debug)]
pub struct LockRequest {
    /// Rental id.
    pub id: String,
    /// The bike that sent it (a bike closes only its own rental).
    pub bike_id: String,
    /// What the report writes.
    pub write: LockWrite,
    /// What the caller computes inside the transaction.
    pub rules: Box<dyn LockRules>,
}

/// Parameters of the lock report's writes, shared by the statements below
/// (numbered, so each statement picks its own): $1 rider, $2 new ψ, $3 now,
/// $4 profile version read, $5 report, $6 ride end, $7 duration, $8 distance,
/// $9 SoC, $10 charged Wh, $11 assist Wh, $12 answer, $13 rental, $14 its
/// state read, $15 lat, $16 lon, $17 new public id, $18 bike, $19 and $20 the
/// bike's `last_reported` and `public_id` as read; events follow.
const LOCK_PARAMS: usize = 20;

/// The profile EMA, written only if the row still has the version read.
const PROFILE_UPSERT: &str = "INSERT INTO profiles (rider_id, psi, ride_count, version, updated_at) VALUES ($1, $2, 1, 1, $3)
     ON CONFLICT (rider_id) DO UPDATE SET psi = excluded.psi, ride_count = profiles.ride_count + 1,
         version = profiles.version + 1, updated_at = excluded.updated_at
     WHERE profiles.version = $4";

/// The rental close, only from the state read.
const RENTAL_CLOSE: &str =
    "UPDATE rentals SET state = 'completed', closed_at = $3, lock_report_json = $5,
         ride_ended_at = $6, duration_s = $7, distance_m = $8, soc_end = $9, charged_wh = $10,
         assist_wh = $11, lock_response_json = $12
     WHERE id = $13 AND state = $14";

/// The bike where and as it was locked, with its next public id; only if
/// [`bike_part_applies`] said so at the read, and only if the bike row is
/// still as read then (PostgreSQL reads and writes in two round trips, with
/// no lock between them): a ride start rotates `public_id` and an idle
/// report moves `last_reported`, and either means the bike has news newer
/// than this report. Under READ COMMITTED the guard is checked again on the
/// row's latest version, so a change committed meanwhile is seen.
const BIKE_AT_LOCK: &str =
    "UPDATE bikes SET soc = $9, lat = $15, lon = $16, last_reported = $3, public_id = $17
     WHERE id = $18 AND last_reported = $19 AND public_id = $20";

/// The SoC sample of the lock, written with the bike update (SQLite: in the
/// same transaction, where the guard cannot fail).
const SAMPLE_AT_LOCK: &str = "INSERT INTO bike_reports (bike_id, at, soc, lat, lon, source) VALUES ($18, $3, $9, $15, $16, 'lock')";

/// [`SAMPLE_AT_LOCK`] inside the PostgreSQL statement: only if the bike
/// update `b` (`RETURNING 1`) hit its row.
const SAMPLE_AT_LOCK_IF_BIKE: &str = "INSERT INTO bike_reports (bike_id, at, soc, lat, lon, source)
     SELECT $18, $3, $9, $15, $16, 'lock' WHERE EXISTS (SELECT 1 FROM b)";

/// Whether a lock report may write the bike row (SoC, position, public id)
/// and its SoC sample, from the lock read.
///
/// A report for a rental closed without it (`lost_contact`, or force-closed
/// mid-ride) can arrive long after the ride: meanwhile the bike may have sent
/// idle reports, become rentable and be on a new ride. Its rental is still
/// completed (the rider's ψ and the receipt want it), but its SoC and
/// position are older than what the bike row holds, and written over a new
/// ride they moved the bike back to where the old ride ended. So the bike
/// part applies only when the bike has no other open rental and, for a late
/// report, the ride ended no earlier than the bike's last report. A report of
/// an `active` rental is the bike's latest news by construction (idle reports
/// are refused during a ride), whatever the bike's clock says.
fn bike_part_applies(found: &LockRead, ended_at: i64) -> bool {
    found.bike_other_open == 0
        && (found.rental.state == "active" || found.bike_last_reported <= ended_at)
}

/// A lock report waiting for the SQLite writer, with where its answer goes.
pub(super) type QueuedLock = (
    LockRequest,
    tokio::sync::oneshot::Sender<StoreResult<Locked>>,
);

/// Most lock reports the SQLite writer commits in one transaction. Bounded so
/// a burst does not keep the single write connection from reservations for long.
const LOCK_BATCH_MAX: usize = 64;

/// The read half of a lock report: either its answer is already known (a
/// replay) or the rows it closes, with the rider's new ψ.
enum Checked {
    Done(Locked),
    Apply(Box<LockRead>, Option<String>),
}

/// The SQLite writer: takes queued lock reports and commits all that are
/// waiting in one transaction (group commit), each answered on its own.
/// `store` has no queue of its own, so the task ends when the last handle of
/// the user-facing store is dropped.
pub(super) async fn lock_writer(
    store: Store,
    mut queue: tokio::sync::mpsc::UnboundedReceiver<QueuedLock>,
) {
    let mut batch = Vec::with_capacity(LOCK_BATCH_MAX);
    while let Some(first) = queue.recv().await {
        batch.push(first);
        while batch.len() < LOCK_BATCH_MAX {
            match queue.try_recv() {
                Ok(next) => batch.push(next),
                Err(_) => break,
            }
        }
        store.lock_batch(&mut batch).await;
    }
}

impl Store {
    /// Apply a lock report sent by `req.bike_id` (a bike closes only its own
    /// rental: 404 for an unknown rental, 403 for another bike's). The same
    /// report again gets the first answer back; a different one for a closed
    /// rental is a conflict.
    ///
    /// On SQLite the report goes to the single writer task, which commits every
    /// report waiting at that moment in one transaction (one BEGIN/COMMIT and
    /// one WAL append for the batch instead of one per report, and no queue of
    /// 32 requests on the one write connection). Each report keeps its own
    /// checks and answer; if any write of the batch fails, the whole batch is
    /// rolled back and every report is run again in its own transaction, so a
    /// rejected report never takes others down with it nor leaves a trace.
    pub async fn lock(&self, req: LockRequest) -> StoreResult<Locked> {
        let Some(queue) = &self.locks else {
            return self.lock_alone(&req).await;
        };
        let (tx, rx) = tokio::sync::oneshot::channel();
        match queue.send((req, tx)) {
            Ok(()) => rx
                .await
                .unwrap_or(Err(StoreError::Db(sqlx::Error::WorkerCrashed))),
            // The writer's runtime is gone (a store used from another runtime).
            Err(back) => self.lock_alone(&back.0.0).await,
        }
    }

    /// One lock report on its own. A write refused because another report
    /// got in between since the read (the same report sent twice at once, or
    /// two late reports of one rider racing for the profile version) is run
    /// again from the read, which then sees the winner.
    async fn lock_alone(&self, req: &LockRequest) -> StoreResult<Locked> {
        for _ in 0..5 {
            match self.lock_once(req).await {
                Err(StoreError::Conflict("profile_version" | "lock_raced")) => continue,
                other => return other,
            }
        }
        Err(StoreError::Conflict("profile_version"))
    }

    /// The read and the writes of one report. SQLite: in one transaction on
    /// the single writer connection. PostgreSQL: the read, then the writes
    /// as one statement (its own transaction) that aborts as a whole unless
    /// the rental and the profile were still as read: two round trips and
    /// no row lock held between them, instead of BEGIN, a locking read, the
    /// writes and COMMIT.
    async fn lock_once(&self, req: &LockRequest) -> StoreResult<Locked> {
        match self.backend {
            super::Backend::Postgres => {
                let mut conn = self.write.acquire().await.map_err(db)?;
                match self.lock_check(&mut conn, req).await? {
                    Checked::Done(answer) => Ok(answer),
                    Checked::Apply(found, psi) => {
                        self.lock_apply(&mut conn, req, &found, psi).await
                    }
                }
            }
            super::Backend::Sqlite => {
                let mut tx = self.write.begin().await.map_err(db)?;
                let out = match self.lock_check(&mut tx, req).await? {
                    Checked::Done(answer) => return Ok(answer),
                    Checked::Apply(found, psi) => {
                        self.lock_apply(&mut tx, req, &found, psi).await?
                    }
                };
                tx.commit().await.map_err(db)?;
                Ok(out)
            }
        }
    }

    /// Answer every report of `batch` (emptied) from one transaction, or, if
    /// a write fails or the commit does, each from its own.
    async fn lock_batch(&self, batch: &mut Vec<QueuedLock>) {
        let answers = if batch.len() > 1 {
            self.lock_batch_tx(batch).await.ok()
        } else {
            None
        };
        match answers {
            Some(answers) => {
                for ((_, reply), answer) in batch.drain(..).zip(answers) {
                    let _ = reply.send(answer);
                }
            }
            None => {
                for (req, reply) in batch.drain(..) {
                    let _ = reply.send(self.lock_alone(&req).await);
                }
            }
        }
    }

    /// The group commit: checks and writes of every report in one
    /// transaction. A report refused by its checks wrote nothing and gets its
    /// error; any other failure abandons the transaction (`Err`).
    async fn lock_batch_tx(&self, batch: &[QueuedLock]) -> StoreResult<Vec<StoreResult<Locked>>> {
        let mut tx = self.write.begin().await.map_err(db)?;
        let mut answers = Vec::with_capacity(batch.len());
        for (req, _) in batch {
            answers.push(match self.lock_check(&mut tx, req).await {
                Ok(Checked::Done(answer)) => Ok(answer),
                Ok(Checked::Apply(found, psi)) => {
                    Ok(self.lock_apply(&mut tx, req, &found, psi).await?)
                }
                Err(e @ (StoreError::Db(_) | StoreError::Busy(_))) => return Err(e),
                Err(refused) => Err(refused),
            });
        }
        tx.commit().await.map_err(db)?;
        Ok(answers)
    }

    /// The lock report's one read, and every decision that needs no write:
    /// unknown rental, another bike's, a replay or a conflicting report, a
    /// rental not started, the rider's new ψ. Writes nothing.
    async fn lock_check(
        &self,
        conn: &mut AnyConnection,
        req: &LockRequest,
    ) -> StoreResult<Checked> {
        let Some(found) = sqlx::query_as::<_, LockRead>(&LOCK_READ)
            .bind(&req.id)
            .fetch_optional(&mut *conn)
            .await
            .map_err(db)?
        else {
            return Err(StoreError::NotFound("rental"));
        };
        let row = &found.rental;
        if row.bike_id != req.bike_id {
            return Err(StoreError::Forbidden("this rental belongs to another bike"));
        }
        // Before the state: an invalid report is a 422 whatever the rental's
        // state, as the type-independent checks before the transaction are.
        req.rules.check(&found.bike_type)?;
        match row.state.as_str() {
            "completed" => {
                return if row.lock_report_json.as_deref() == Some(req.write.report_json.as_str()) {
                    Ok(Checked::Done(Locked::Replayed(
                        row.lock_response_json.clone().unwrap_or_default(),
                    )))
                } else {
                    Err(StoreError::Conflict("lock_report_differs"))
                };
            }
            "active" | "lost_contact" => {}
            // An operator may close a rental before its ride started (reserved
            // or unlocking → force_closed): there was no ride to report, and
            // completing it would break `rentals_active_has_start`.
            "force_closed" if row.started_at.is_some() => {}
            "reserved" | "unlocking" => return Err(StoreError::Conflict("rental_not_started")),
            _ => return Err(StoreError::Conflict("rental_never_started")),
        }
        check_ended_after_start(req.write.ended_at, row.started_at)?;
        let psi = req
            .rules
            .updated_psi(found.psi.as_deref(), found.rider_type.as_deref())?;
        Ok(Checked::Apply(Box::new(found), psi))
    }

    /// The lock report's writes, after [`Store::lock_check`] on the same
    /// connection: the profile upsert guarded by the row version read there
    /// (0 = there was none, so only the insert may happen; otherwise another
    /// report of this rider got in between: `profile_version`, retry from the
    /// read), the rental close carrying its stored answer, the bike update and
    /// the SoC sample (only where [`bike_part_applies`]) and every event. The
    /// answer is rendered from the row as it will be, so nothing is read
    /// back. SQLite runs them as statements in one call; PostgreSQL as one
    /// statement of data-modifying CTEs.
    async fn lock_apply(
        &self,
        conn: &mut AnyConnection,
        req: &LockRequest,
        found: &LockRead,
        psi: Option<String>,
    ) -> StoreResult<Locked> {
        let (w, row) = (&req.write, &found.rental);
        let mut done = row.clone();
        done.state = "completed".into();
        done.closed_at = Some(w.now);
        done.lock_report_json = Some(w.report_json.clone());
        done.ride_ended_at = Some(w.ended_at);
        done.duration_s = Some(w.duration_s);
        done.distance_m = Some(w.distance_m);
        done.soc_end = Some(w.soc);
        done.charged_wh = Some(w.charged_wh);
        done.assist_wh = Some(w.assist_wh);
        let answer = req.rules.render(&done);
        let at = |event_type, reason, battery_level, pos| NewEvent {
            bike_id: &row.bike_id,
            event_type,
            reason,
            at: w.now,
            rental_id: Some(&req.id),
            battery_level,
            pos,
        };
        let here = Some((w.lat, w.lon));
        let mut events = vec![at(
            "trip_end",
            (row.state != "active").then_some("late_report"),
            Some(w.soc),
            here,
        )];
        if row.state == "lost_contact" {
            events.push(at("comms_restored", None, None, None));
        }
        let bike_part = bike_part_applies(found, w.ended_at);
        // A battery event reports the bike's SoC crossing a level: a report
        // that leaves the bike's SoC alone crosses none.
        if let Some(kind) = bike_part
            .then(|| req.rules.battery_event(found.bike_soc, w.soc))
            .flatten()
        {
            events.push(at(kind, None, Some(w.soc), here));
        }
        let version = found.profile_version.unwrap_or(0);
        let bind = |sql| {
            let q = sqlx::query(sql)
                .bind(&row.rider_id)
                .bind(&psi)
                .bind(w.now)
                .bind(version)
                .bind(&w.report_json)
                .bind(w.ended_at)
                .bind(w.duration_s)
                .bind(w.distance_m)
                .bind(w.soc)
                .bind(w.charged_wh)
                .bind(w.assist_wh)
                .bind(&answer)
                .bind(&req.id)
                .bind(&row.state)
                .bind(w.lat)
                .bind(w.lon)
                .bind(&w.new_public_id)
                .bind(&row.bike_id)
                .bind(found.bike_last_reported)
                .bind(&found.bike_public_id);
            bind_events(q, &events)
        };
        let events_sql = events_insert_sql(&events, LOCK_PARAMS);
        match self.backend {
            super::Backend::Postgres => {
                // Every part runs; the final SELECT raises (and so undoes the
                // whole statement) unless both guarded writes hit their row.
                // The bike update is not among the guarded writes: when it
                // finds the row changed since the read, the bike has newer
                // news and the rest of the report still applies.
                let bike = if bike_part {
                    format!("b AS ({BIKE_AT_LOCK} RETURNING 1), s AS ({SAMPLE_AT_LOCK_IF_BIKE}), ")
                } else {
                    String::new()
                };
                // `k` locks the bike before the rental close `r` locks the
                // rental (r's one-time filter runs it first): the lock order
                // of every transaction on a bike and its rental, so a lock
                // report and a transition of the same rental (a force-close,
                // a repeated acknowledgement) cannot deadlock.
                // No new ψ (a series ride): the profile is not written, and
                // `p` stands in with its one row.
                let profile = if psi.is_some() {
                    format!("{PROFILE_UPSERT} RETURNING 1")
                } else {
                    "SELECT 1".to_owned()
                };
                let sql = format!(
                    "WITH k AS (SELECT 1 FROM bikes WHERE id = $18 FOR UPDATE),
                          p AS ({profile}),
                          r AS ({RENTAL_CLOSE} AND EXISTS (SELECT 1 FROM k) RETURNING 1),
                          {bike}e AS ({events_sql})
                     SELECT CASE WHEN (SELECT COUNT(*) FROM p) = 1 AND (SELECT COUNT(*) FROM r) = 1
                                 THEN 1 ELSE fleetd_refuse('lock_raced') END"
                );
                bind(&sql).execute(&mut *conn).await.map_err(db)?;
            }
            super::Backend::Sqlite => {
                // One call for the statements; SQLite sums their changes.
                // The bike update and the sample (when the bike part
                // applies) change one row each and the
                // events one row each, so anything short of that total is the
                // profile guard or the rental close refusing (inside the
                // caller's transaction, which then goes no further).
                let (bike, bike_rows) = if bike_part {
                    (format!("{BIKE_AT_LOCK}; {SAMPLE_AT_LOCK}; "), 2)
                } else {
                    (String::new(), 0)
                };
                let (profile, profile_rows) = if psi.is_some() {
                    (format!("{PROFILE_UPSERT}; "), 1)
                } else {
                    (String::new(), 0)
                };
                let sql = format!("{profile}{RENTAL_CLOSE}; {bike}{events_sql}");
                let changed = bind(&sql)
                    .execute(&mut *conn)
                    .await
                    .map_err(db)?
                    .rows_affected();
                if changed != profile_rows + 1 + bike_rows + events.len() as u64 {
                    return Err(StoreError::Conflict("lock_raced"));
                }
            }
        }
        Ok(Locked::Applied(answer))
    }
}
