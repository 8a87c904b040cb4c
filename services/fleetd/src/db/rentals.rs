//! The rental lifecycle's transactions: reserve, unlock, acknowledge, cancel,
//! force-close, lock, sweep. Each transition is an `UPDATE … WHERE state = old`
//! inside a transaction, and the database trigger refuses any transition the
//! state machine does not allow.

use sqlx::AnyConnection;

use std::sync::LazyLock;

use sqlx::FromRow;

use super::bikes::{insert_event, insert_events, insert_report};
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
}

fn lock_read_sql(lock_clause: &str) -> String {
    let cols = RENTAL_COLS
        .split(',')
        .map(|c| format!("r.{}", c.trim()))
        .collect::<Vec<_>>()
        .join(", ");
    format!(
        "SELECT {cols}, d.rider_type, p.psi, p.version AS profile_version, b.soc AS bike_soc
         FROM rentals r JOIN riders d ON d.id = r.rider_id JOIN bikes b ON b.id = r.bike_id
         LEFT JOIN profiles p ON p.rider_id = r.rider_id
         WHERE r.id = $1{lock_clause}"
    )
}

/// SQLite serialises writers: no row lock needed.
static LOCK_READ_SQLITE: LazyLock<String> = LazyLock::new(|| lock_read_sql(""));
/// PostgreSQL: lock the rental row only (the profile is guarded by its version).
static LOCK_READ_POSTGRES: LazyLock<String> = LazyLock::new(|| lock_read_sql(" FOR UPDATE OF r"));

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

/// What the lock transaction writes, prepared by the caller.
#[derive(Debug, Clone)]
pub struct LockWrite<'a> {
    /// The report, canonical JSON.
    pub report_json: &'a str,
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
    pub new_public_id: &'a str,
    /// Now (server clock), ms.
    pub now: i64,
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

    /// Reserve a bike. `setpoint(soc, psi_json, rider_type)` computes the set-point
    /// JSON from the bike's SoC and the rider's stored ψ and type, inside the transaction.
    pub async fn reserve(
        &self,
        r: &NewRental<'_>,
        setpoint: impl FnOnce(f64, Option<&str>, Option<&str>) -> Result<String, crate::domain::Invalid>,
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
        setpoint: impl FnOnce(f64, Option<&str>, Option<&str>) -> Result<String, crate::domain::Invalid>,
    ) -> StoreResult<RentalRow> {
        let mut tx = self.write.begin().await.map_err(db)?;
        self.expire_stale(&mut tx, r.bike_id, r.rider_id, r.now)
            .await?;
        let bike: Option<(f64, String, Option<String>, Option<String>)> = sqlx::query_as(&format!(
            "SELECT b.soc, b.status, b.fault, CASE WHEN {} THEN 'lost' END FROM bikes b WHERE b.id = $1",
            super::bikes::UNACCOUNTED
        ))
        .bind(r.bike_id)
        .fetch_optional(&mut *tx)
        .await
        .map_err(db)?;
        let Some((soc, status, fault, lost)) = bike else {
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
        let setpoint_json = setpoint(soc, psi.as_deref(), rider_type.as_deref())?;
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
    #[allow(clippy::too_many_arguments)]
    async fn transition(
        &self,
        id: &str,
        now: i64,
        decide: impl FnOnce(
            &RentalRow,
        )
            -> StoreResult<Option<(&'static str, &'static str, Option<&'static str>)>>,
    ) -> StoreResult<RentalRow> {
        let mut tx = self.write.begin().await.map_err(db)?;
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
            "unlocking" => ", unlock_requested_at = $1",
            "active" => ", started_at = $1",
            _ => ", closed_at = $1",
        };
        let r = sqlx::query(&format!(
            "UPDATE rentals SET state = $2{col} WHERE id = $3 AND state = $4"
        ))
        .bind(now)
        .bind(to)
        .bind(id)
        .bind(&row.state)
        .execute(&mut *tx)
        .await
        .map_err(db)?;
        if r.rows_affected() != 1 {
            return Err(StoreError::Conflict("rentals_state_transition"));
        }
        event(&mut tx, &row.bike_id, event_type, reason, now, id).await?;
        let row = self.rental_in(&mut tx, id, false).await?.expect("exists");
        tx.commit().await.map_err(db)?;
        Ok(row)
    }

    /// The rider asks to unlock: reserved → unlocking (the bike's long poll picks it up).
    pub async fn request_unlock(&self, id: &str, now: i64) -> StoreResult<RentalRow> {
        self.transition(id, now, |row| match row.state.as_str() {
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
    pub async fn ack_unlocked(&self, id: &str, now: i64) -> StoreResult<RentalRow> {
        self.transition(id, now, |row| match row.state.as_str() {
            "unlocking" => Ok(Some(("active", "trip_start", None))),
            "active" | "completed" | "lost_contact" | "force_closed" => Ok(None),
            "reserved" => Err(StoreError::Conflict("unlock_not_requested")),
            "expired" => Err(StoreError::Gone),
            _ => Err(StoreError::Conflict("rental_closed")),
        })
        .await
    }

    /// Cancel a reservation (rider or operator).
    pub async fn cancel(&self, id: &str, now: i64, reason: &'static str) -> StoreResult<RentalRow> {
        self.transition(id, now, |row| match row.state.as_str() {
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

    /// Apply a lock report sent by `bike_id` (a bike closes only its own
    /// rental: 404 for an unknown rental, 403 for another bike's).
    /// `update_psi(old_psi_json, rider_type)` returns the new ψ JSON;
    /// `render(row)` the answer stored with the report (a retry gets it back).
    /// `battery_event(old_soc, new_soc)` names a battery event to log, if any.
    pub async fn lock(
        &self,
        id: &str,
        bike_id: &str,
        w: &LockWrite<'_>,
        update_psi: impl Fn(Option<&str>, Option<&str>) -> Result<String, crate::domain::Invalid>,
        render: impl Fn(&RentalRow) -> String,
        battery_event: impl Fn(f64, f64) -> Option<&'static str>,
    ) -> StoreResult<Locked> {
        // A lost profile-version race (two late reports of one rider) is retried.
        for _ in 0..5 {
            match self
                .lock_tx(id, bike_id, w, &update_psi, &render, &battery_event)
                .await
            {
                Err(StoreError::Conflict("profile_version")) => continue,
                Err(StoreError::Conflict("profiles_pkey")) => continue,
                other => return other,
            }
        }
        Err(StoreError::Conflict("profile_version"))
    }

    /// The lock transaction, in six statements between BEGIN and COMMIT (it
    /// was twelve, plus three reads before it): one read of the rental joined
    /// with its rider's type and profile and its bike's old SoC (locking only
    /// the rental row), one profile upsert guarded by the row version, the
    /// rental close, the bike update, the SoC sample, and every event in one
    /// multi-row insert. The answer is rendered from the row as it will be, so
    /// nothing is read back.
    async fn lock_tx(
        &self,
        id: &str,
        bike_id: &str,
        w: &LockWrite<'_>,
        update_psi: &impl Fn(Option<&str>, Option<&str>) -> Result<String, crate::domain::Invalid>,
        render: &impl Fn(&RentalRow) -> String,
        battery_event: &impl Fn(f64, f64) -> Option<&'static str>,
    ) -> StoreResult<Locked> {
        let mut tx = self.write.begin().await.map_err(db)?;
        let sql = match self.backend {
            super::Backend::Sqlite => &*LOCK_READ_SQLITE,
            super::Backend::Postgres => &*LOCK_READ_POSTGRES,
        };
        let Some(found) = sqlx::query_as::<_, LockRead>(sql)
            .bind(id)
            .fetch_optional(&mut *tx)
            .await
            .map_err(db)?
        else {
            return Err(StoreError::NotFound("rental"));
        };
        let row = found.rental;
        if row.bike_id != bike_id {
            return Err(StoreError::Forbidden("this rental belongs to another bike"));
        }
        match row.state.as_str() {
            "completed" => {
                return if row.lock_report_json.as_deref() == Some(w.report_json) {
                    Ok(Locked::Replayed(row.lock_response_json.unwrap_or_default()))
                } else {
                    Err(StoreError::Conflict("lock_report_differs"))
                };
            }
            "active" | "lost_contact" | "force_closed" => {}
            "reserved" | "unlocking" => return Err(StoreError::Conflict("rental_not_started")),
            _ => return Err(StoreError::Conflict("rental_never_started")),
        }
        // The profile: written only if it still has the version read above
        // (0 = there was none, so only the insert may happen). Otherwise
        // another report of this rider got in between: retry from the read.
        let psi = update_psi(found.psi.as_deref(), found.rider_type.as_deref())?;
        let r = sqlx::query(
            "INSERT INTO profiles (rider_id, psi, ride_count, version, updated_at) VALUES ($1, $2, 1, 1, $3)
             ON CONFLICT (rider_id) DO UPDATE SET psi = excluded.psi, ride_count = profiles.ride_count + 1,
                 version = profiles.version + 1, updated_at = excluded.updated_at
             WHERE profiles.version = $4",
        )
        .bind(&row.rider_id)
        .bind(psi)
        .bind(w.now)
        .bind(found.profile_version.unwrap_or(0))
        .execute(&mut *tx)
        .await
        .map_err(db)?;
        if r.rows_affected() != 1 {
            return Err(StoreError::Conflict("profile_version"));
        }
        let mut done = row.clone();
        done.state = "completed".into();
        done.closed_at = Some(w.now);
        done.lock_report_json = Some(w.report_json.to_owned());
        done.ride_ended_at = Some(w.ended_at);
        done.duration_s = Some(w.duration_s);
        done.distance_m = Some(w.distance_m);
        done.soc_end = Some(w.soc);
        done.charged_wh = Some(w.charged_wh);
        done.assist_wh = Some(w.assist_wh);
        let answer = render(&done);
        let r = sqlx::query(
            "UPDATE rentals SET state = 'completed', closed_at = $1, lock_report_json = $2, ride_ended_at = $3,
                 duration_s = $4, distance_m = $5, soc_end = $6, charged_wh = $7, assist_wh = $8,
                 lock_response_json = $11
             WHERE id = $9 AND state = $10",
        )
        .bind(w.now)
        .bind(w.report_json)
        .bind(w.ended_at)
        .bind(w.duration_s)
        .bind(w.distance_m)
        .bind(w.soc)
        .bind(w.charged_wh)
        .bind(w.assist_wh)
        .bind(id)
        .bind(&row.state)
        .bind(&answer)
        .execute(&mut *tx)
        .await
        .map_err(db)?;
        if r.rows_affected() != 1 {
            return Err(StoreError::Conflict("rentals_state_transition"));
        }
        sqlx::query("UPDATE bikes SET soc = $1, lat = $2, lon = $3, last_reported = $4, public_id = $5 WHERE id = $6")
            .bind(w.soc)
            .bind(w.lat)
            .bind(w.lon)
            .bind(w.now)
            .bind(w.new_public_id)
            .bind(&row.bike_id)
            .execute(&mut *tx)
            .await
            .map_err(db)?;
        insert_report(&mut tx, &row.bike_id, w.now, w.soc, w.lat, w.lon, "lock").await?;
        let at = |event_type, reason, battery_level, pos| NewEvent {
            bike_id: &row.bike_id,
            event_type,
            reason,
            at: w.now,
            rental_id: Some(id),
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
        if let Some(kind) = battery_event(found.bike_soc, w.soc) {
            events.push(at(kind, None, Some(w.soc), here));
        }
        insert_events(&mut tx, &events).await?;
        tx.commit().await.map_err(db)?;
        Ok(Locked::Applied(answer))
    }

    /// Expire overdue reservations and mark rides without a lock report since
    /// `lost_before` as `lost_contact`. Returns (expired, lost).
    pub async fn sweep(&self, now: i64, lost_before: i64) -> StoreResult<(usize, usize)> {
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

    /// A rider's rentals, newest first, reserved before the cursor `before` (ms).
    pub async fn rider_rentals(
        &self,
        rider_id: &str,
        before: i64,
        limit: i64,
    ) -> StoreResult<Vec<RentalRow>> {
        sqlx::query_as::<_, RentalRow>(&format!(
            "SELECT {RENTAL_COLS} FROM rentals WHERE rider_id = $1 AND reserved_at < $2
             ORDER BY reserved_at DESC, id DESC LIMIT $3"
        ))
        .bind(rider_id)
        .bind(before)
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

fn replay(found: RentalRow, request_json: &str) -> StoreResult<Reserved> {
    if found.request_json == request_json {
        Ok(Reserved::Replayed(found))
    } else {
        Err(StoreError::Conflict("idempotency_key_reused"))
    }
}
