//! Riders, bikes, idle reports and the event log.

use sqlx::AnyConnection;

use super::registrations::{self, Kind, Registration};
use super::tokens::{NewToken, insert_token_on};
use super::{
    BikeRow, EventRow, FreeBikeRow, NewEvent, ReportRow, RiderRow, Store, StoreError, StoreResult,
    db,
};

/// The rentals whose ride ended without a lock report, as an SQL predicate on
/// the alias `l`: lost contact, or closed by an operator after the ride had
/// started (`force_closed` before the start had no ride, and the bike is
/// still where it was reserved). A macro so that `concat!` can use it.
macro_rules! ended_unreported {
    () => {
        "(l.state = 'lost_contact' OR (l.state = 'force_closed' AND l.started_at IS NOT NULL))"
    };
}

/// A bike whose ride ended without a lock report ([`ended_unreported!`]) and
/// that has not reported since: where it is and what charge it has are
/// unknown (a force-closed bike is still with its rider, somewhere), so it is
/// not offered to riders (nearby, GBFS, reservations) until it reports (an
/// idle report or the late lock report). The rental's `closed_at` is when it
/// was marked lost or closed; a report at that same instant or later counts
/// as a sign of life. (Until session 10 only `lost_contact` counted: a ride an
/// operator closed mid-way left its bike listed at the ride's start.)
pub(crate) const UNACCOUNTED: &str = concat!(
    "EXISTS (SELECT 1 FROM rentals l WHERE l.bike_id = b.id AND ",
    ended_unreported!(),
    " AND l.closed_at > b.last_reported)"
);

/// The states of an open rental, as the SQL list `(…)`. It is, to the letter, the
/// predicate of the partial unique indexes `rentals_one_open_per_bike` and
/// `…_per_rider` (migrations), so a query that filters on it can use them; a test
/// checks both migrations. A macro so that `concat!` can build constant queries.
macro_rules! open_rental_states {
    () => {
        "('reserved', 'unlocking', 'active')"
    };
}

/// [`open_rental_states!`] for `format!` queries.
pub(crate) const OPEN_RENTAL_STATES: &str = open_rental_states!();

/// The columns of [`BikeRow`], with the bike's open rental joined in.
pub(crate) const BIKE_SELECT: &str = concat!(
    "SELECT b.id, b.bike_type, b.soc, b.lat, b.lon, b.status, b.fault, b.public_id,
        b.last_reported, b.created_at, r.state AS rental_state, r.id AS rental_id,
        (SELECT MAX(l.closed_at) FROM rentals l WHERE l.bike_id = b.id AND ",
    ended_unreported!(),
    ") AS unreported_end_at
     FROM bikes b
     LEFT JOIN rentals r ON r.bike_id = b.id AND r.state IN ",
    open_rental_states!()
);

/// The columns of [`RiderRow`].
const RIDER_SELECT: &str = "SELECT r.id, r.name, r.rider_type, r.created_at, r.retired_at,
        p.psi, p.ride_count, p.version, p.updated_at
     FROM riders r LEFT JOIN profiles p ON p.rider_id = r.id";

/// The PostgreSQL event feed ([`Store::events`]): the events after the
/// cursor's position (xid, id), of transactions older than the horizon,
/// followed by `$bike` (empty for the whole feed, or the predicate of one
/// bike, see [`EVENTS_FEED_POSTGRES_BIKE`]). `$1` the cursor, `$2` the event
/// type or '', `$3` the page size, `$4` the bike.
///
/// The horizon is the oldest transaction running in the statement's snapshot
/// (its `pg_snapshot_xip`; the snapshot's `xmax` if none runs), leaving out
/// those `pg_stat_activity` shows running in another database: they cannot
/// write this database's events, and a long one elsewhere in the cluster
/// would otherwise hold the feed back. `pg_stat_activity` is read after the
/// snapshot was taken, so a transaction it shows running elsewhere was
/// running at the snapshot too (xids are never reused meanwhile;
/// `backend_xid` is the low 32 bits of the xid8). A transaction it does not
/// show (ended since, prepared, or of a role whose sessions fleetd's role may
/// not see) counts as this database's: the feed then waits, it never skips.
///
/// The cursor's xid is its event's, or (a cursor no event has, made by hand)
/// the nearest event's before it; '0' before the first.
macro_rules! events_feed_postgres {
    ($bike:literal) => {
        concat!(
            "WITH s AS (SELECT pg_current_snapshot() AS snap),
     h AS (SELECT COALESCE(
               (SELECT MIN(x) FROM s, pg_snapshot_xip(s.snap) AS x
                WHERE NOT EXISTS (
                    SELECT 1 FROM pg_stat_activity a
                    WHERE a.backend_xid IS NOT NULL
                      AND a.datname IS DISTINCT FROM current_database()
                      AND a.backend_xid::text::bigint = x::text::bigint % 4294967296)),
               (SELECT pg_snapshot_xmax(snap) FROM s)) AS horizon)
SELECT id, bike_id, event_type, reason, at, rental_id, battery_level, lat, lon FROM events, h
WHERE (xid, id) > (COALESCE((SELECT c.xid FROM events c WHERE c.id <= $1
                             ORDER BY c.id DESC LIMIT 1), '0'::xid8), $1)
  AND xid < h.horizon",
            $bike,
            " AND ($2 = '' OR event_type = $2)
ORDER BY xid, id LIMIT $3"
        )
    };
}

/// The whole PostgreSQL feed ([`events_feed_postgres!`]), read in (xid, id)
/// order through the index `events_feed` (migration 0009).
const EVENTS_FEED_POSTGRES: &str = events_feed_postgres!("");

/// One bike's PostgreSQL feed ([`events_feed_postgres!`]). A statement of its
/// own rather than `($4 = '' OR bike_id = $4)` in the one above: that
/// predicate is true for every row when no bike is asked for, so no plan
/// (and none of the generic plans PostgreSQL keeps for a prepared statement)
/// can look the bike up in an index. Here `bike_id = $4` and the cursor
/// are both conditions on `events_by_bike (bike_id, xid, id)` (migration
/// 0010): the bike's events are read from the cursor on, in the feed's order,
/// until the page is full. The horizon and the cursor are the whole feed's,
/// so a bike's page never passes an event that commits later either.
const EVENTS_FEED_POSTGRES_BIKE: &str = events_feed_postgres!(" AND bike_id = $4");

/// The SQLite feed, in id order (one writer: ids commit in order); `$1` the
/// cursor, `$2` the event type or '', `$3` the page size.
const EVENTS_FEED_SQLITE: &str =
    "SELECT id, bike_id, event_type, reason, at, rental_id, battery_level, lat, lon
     FROM events WHERE id > $1 AND ($2 = '' OR event_type = $2) ORDER BY id LIMIT $3";

/// One bike's SQLite feed, through `events_by_bike (bike_id, id)` (migration
/// 0010), for the reason given at [`EVENTS_FEED_POSTGRES_BIKE`]; `$4` the bike.
const EVENTS_FEED_SQLITE_BIKE: &str = "SELECT id, bike_id, event_type, reason, at, rental_id, battery_level, lat, lon
     FROM events WHERE bike_id = $4 AND id > $1 AND ($2 = '' OR event_type = $2) ORDER BY id LIMIT $3";

/// Filter of the bike list.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BikeStateFilter {
    /// In service, no fault, no open rental.
    Available,
    /// Reserved (or unlocking).
    Reserved,
    /// On a ride.
    InUse,
    /// Reporting a fault, with no open rental (a reserved bike that reports
    /// one is still `reserved`, as `views::bike_state` shows it).
    Disabled,
    /// Its ride ended without a lock report (lost contact, or force-closed
    /// mid-ride) and it has not reported since.
    LostContact,
    /// Retired.
    Retired,
}

impl BikeStateFilter {
    fn sql(self) -> String {
        match self {
            Self::Available => format!(
                "b.status = 'in_service' AND b.fault IS NULL AND r.id IS NULL AND NOT {UNACCOUNTED}"
            ),
            Self::Reserved => "r.state IN ('reserved', 'unlocking')".into(),
            Self::InUse => "r.state = 'active'".into(),
            Self::Disabled => {
                "b.status = 'in_service' AND b.fault IS NOT NULL AND r.id IS NULL".into()
            }
            Self::LostContact => format!(
                "b.status = 'in_service' AND b.fault IS NULL AND r.id IS NULL AND {UNACCOUNTED}"
            ),
            Self::Retired => "b.status = 'retired'".into(),
        }
    }
}

/// Append one event (inside the caller's transaction): [`insert_events`] with one.
pub(crate) async fn insert_event(conn: &mut AnyConnection, e: &NewEvent<'_>) -> StoreResult<()> {
    insert_events(conn, core::slice::from_ref(e)).await
}

/// Append several events in one statement (one round trip inside the
/// caller's transaction).
pub(crate) async fn insert_events(
    conn: &mut AnyConnection,
    events: &[NewEvent<'_>],
) -> StoreResult<()> {
    if events.is_empty() {
        return Ok(());
    }
    let sql = events_insert_sql(events, 0);
    bind_events(sqlx::query(&sql), events)
        .execute(&mut *conn)
        .await
        .map_err(db)?;
    Ok(())
}

/// `INSERT INTO events … VALUES …` for `events` (at least one), numbering
/// its parameters from `$after + 1`, so it can follow other statements'
/// parameters (the lock report's). Absent numbers are written as SQL NULL
/// literals rather than bound: sqlx 0.8's Any driver binds a NULL double as a
/// PostgreSQL float4, which then clashes with the float8 the same cached
/// statement was prepared with.
pub(crate) fn events_insert_sql(events: &[NewEvent<'_>], after: usize) -> String {
    let mut sql = String::from(
        "INSERT INTO events (bike_id, event_type, reason, at, rental_id, battery_level, lat, lon) VALUES ",
    );
    let mut n = after;
    let mut next = || {
        n += 1;
        format!("${n}")
    };
    for (i, e) in events.iter().enumerate() {
        if i > 0 {
            sql.push_str(", ");
        }
        let fixed = [next(), next(), next(), next(), next()].join(", ");
        let level = if e.battery_level.is_some() {
            next()
        } else {
            "NULL".into()
        };
        let pos = if e.pos.is_some() {
            format!("{}, {}", next(), next())
        } else {
            "NULL, NULL".into()
        };
        sql.push_str(&format!("({fixed}, {level}, {pos})"));
    }
    sql
}

/// Bind `events` in the order [`events_insert_sql`] numbered them.
pub(crate) fn bind_events<'q>(
    mut q: sqlx::query::Query<'q, sqlx::Any, sqlx::any::AnyArguments<'q>>,
    events: &'q [NewEvent<'q>],
) -> sqlx::query::Query<'q, sqlx::Any, sqlx::any::AnyArguments<'q>> {
    for e in events {
        q = q
            .bind(e.bike_id)
            .bind(e.event_type)
            .bind(e.reason)
            .bind(e.at)
            .bind(e.rental_id);
        if let Some(l) = e.battery_level {
            q = q.bind(l);
        }
        if let Some((lat, lon)) = e.pos {
            q = q.bind(lat).bind(lon);
        }
    }
    q
}

/// Append one SoC sample (inside the caller's transaction).
pub(crate) async fn insert_report(
    conn: &mut AnyConnection,
    bike_id: &str,
    at: i64,
    soc: f64,
    lat: f64,
    lon: f64,
    source: &str,
) -> StoreResult<()> {
    sqlx::query("INSERT INTO bike_reports (bike_id, at, soc, lat, lon, source) VALUES ($1, $2, $3, $4, $5, $6)")
        .bind(bike_id)
        .bind(at)
        .bind(soc)
        .bind(lat)
        .bind(lon)
        .bind(source)
        .execute(&mut *conn)
        .await
        .map_err(db)?;
    Ok(())
}

impl Store {
    /// Register a rider with their first token (and, with an Idempotency-Key,
    /// the registration: `db/registrations.rs`), in one transaction.
    pub async fn create_rider(
        &self,
        id: &str,
        name: &str,
        rider_type: Option<&str>,
        token: &NewToken,
        reg: Option<&Registration<'_>>,
        now: i64,
    ) -> StoreResult<RiderRow> {
        let mut tx = self.write.begin().await.map_err(db)?;
        sqlx::query(
            "INSERT INTO riders (id, name, rider_type, created_at) VALUES ($1, $2, $3, $4)",
        )
        .bind(id)
        .bind(name)
        .bind(rider_type)
        .bind(now)
        .execute(&mut *tx)
        .await
        .map_err(db)?;
        insert_token_on(&mut tx, token).await?;
        if let Some(reg) = reg {
            registrations::record(&mut tx, Kind::Rider, reg, id, &token.id, now).await?;
        }
        tx.commit().await.map_err(db)?;
        self.rider(id)
            .await?
            .ok_or(StoreError::NotFound("rider just registered"))
    }

    /// A rider with their profile.
    pub async fn rider(&self, id: &str) -> StoreResult<Option<RiderRow>> {
        sqlx::query_as::<_, RiderRow>(&format!("{RIDER_SELECT} WHERE r.id = $1"))
            .bind(id)
            .fetch_optional(&self.read)
            .await
            .map_err(db)
    }

    /// Retire a rider (their history stays) and revoke their tokens; whether they
    /// existed and were active.
    pub async fn retire_rider(&self, id: &str, now: i64) -> StoreResult<bool> {
        let mut tx = self.write.begin().await.map_err(db)?;
        let r =
            sqlx::query("UPDATE riders SET retired_at = $1 WHERE id = $2 AND retired_at IS NULL")
                .bind(now)
                .bind(id)
                .execute(&mut *tx)
                .await
                .map_err(db)?;
        if r.rows_affected() == 0 {
            return Ok(false);
        }
        // As for a bike: a retired rider's credentials stop working at once
        // (their rentals and profile stay, for the history).
        sqlx::query(
            "UPDATE api_tokens SET revoked_at = $1 WHERE rider_id = $2 AND revoked_at IS NULL",
        )
        .bind(now)
        .bind(id)
        .execute(&mut *tx)
        .await
        .map_err(db)?;
        tx.commit().await.map_err(db)?;
        // Its credentials were revoked: stop trusting cached copies now.
        self.tokens.clear();
        Ok(true)
    }

    /// Register a bike, with its first SoC sample, a `register` event and its
    /// first token (and, with an Idempotency-Key, the registration:
    /// `db/registrations.rs`), in one transaction.
    #[allow(clippy::too_many_arguments)]
    pub async fn create_bike(
        &self,
        id: &str,
        bike_type: &str,
        soc: f64,
        lat: f64,
        lon: f64,
        public_id: &str,
        token: &NewToken,
        reg: Option<&Registration<'_>>,
        now: i64,
    ) -> StoreResult<BikeRow> {
        let mut tx = self.write.begin().await.map_err(db)?;
        sqlx::query(
            "INSERT INTO bikes (id, bike_type, soc, lat, lon, status, public_id, last_reported, created_at)
             VALUES ($1, $2, $3, $4, $5, 'in_service', $6, $7, $7)",
        )
        .bind(id)
        .bind(bike_type)
        .bind(soc)
        .bind(lat)
        .bind(lon)
        .bind(public_id)
        .bind(now)
        .execute(&mut *tx)
        .await
        .map_err(db)?;
        insert_report(&mut tx, id, now, soc, lat, lon, "register").await?;
        insert_event(
            &mut tx,
            &NewEvent {
                bike_id: id,
                event_type: "register",
                reason: None,
                at: now,
                rental_id: None,
                battery_level: Some(soc),
                pos: Some((lat, lon)),
            },
        )
        .await?;
        insert_token_on(&mut tx, token).await?;
        if let Some(reg) = reg {
            registrations::record(&mut tx, Kind::Bike, reg, id, &token.id, now).await?;
        }
        tx.commit().await.map_err(db)?;
        self.bike(id)
            .await?
            .ok_or(StoreError::NotFound("bike just registered"))
    }

    /// One bike.
    pub async fn bike(&self, id: &str) -> StoreResult<Option<BikeRow>> {
        sqlx::query_as::<_, BikeRow>(&format!("{BIKE_SELECT} WHERE b.id = $1"))
            .bind(id)
            .fetch_optional(&self.read)
            .await
            .map_err(db)
    }

    /// A page of bikes ordered by id, after the cursor `after`.
    pub async fn bikes(
        &self,
        state: Option<BikeStateFilter>,
        soc_min: f64,
        soc_max: f64,
        after: Option<&str>,
        limit: i64,
    ) -> StoreResult<Vec<BikeRow>> {
        let filter = state
            .map(|s| format!(" AND {}", s.sql()))
            .unwrap_or_default();
        sqlx::query_as::<_, BikeRow>(&format!(
            "{BIKE_SELECT} WHERE b.soc >= $1 AND b.soc <= $2 AND b.id > $3{filter} ORDER BY b.id LIMIT $4"
        ))
        .bind(soc_min)
        .bind(soc_max)
        .bind(after.unwrap_or(""))
        .bind(limit)
        .fetch_all(&self.read)
        .await
        .map_err(db)
    }

    /// Every bike in service (for GBFS, the summary and the dashboard).
    pub async fn bikes_in_service(&self) -> StoreResult<Vec<BikeRow>> {
        sqlx::query_as::<_, BikeRow>(&format!(
            "{BIKE_SELECT} WHERE b.status = 'in_service' ORDER BY b.id"
        ))
        .fetch_all(&self.read)
        .await
        .map_err(db)
    }

    /// Free bikes (in service, no fault, no open rental, not unaccounted for)
    /// inside a lat/lon box.
    pub async fn free_bikes_in_box(
        &self,
        lat: (f64, f64),
        lon: (f64, f64),
    ) -> StoreResult<Vec<FreeBikeRow>> {
        sqlx::query_as::<_, FreeBikeRow>(&format!(
            "SELECT b.id, b.bike_type, b.soc, b.lat, b.lon FROM bikes b
             WHERE b.lat BETWEEN $1 AND $2 AND b.lon BETWEEN $3 AND $4
               AND b.status = 'in_service' AND b.fault IS NULL
               AND NOT EXISTS (SELECT 1 FROM rentals r WHERE r.bike_id = b.id
                               AND r.state IN {OPEN_RENTAL_STATES})
               AND NOT {UNACCOUNTED}"
        ))
        .bind(lat.0)
        .bind(lat.1)
        .bind(lon.0)
        .bind(lon.1)
        .fetch_all(&self.read)
        .await
        .map_err(db)
    }

    /// Retire a bike: it leaves service and its credentials are revoked.
    /// `Ok(false)`: unknown or already retired. A bike on an open rental cannot be retired.
    ///
    /// The bike row is updated (and so locked) first and the open rentals
    /// looked for after: a reservation locks the same row before it reads the
    /// bike's status (`reserve_tx`), so on PostgreSQL one of the two waits for
    /// the other. Checking first, as before, let a reservation commit between
    /// the check and the update, and under READ COMMITTED both went through:
    /// an open rental on a retired bike. Now the check runs after any
    /// reservation in flight has committed and sees its rental; the refusal
    /// rolls the update back.
    pub async fn retire_bike(&self, id: &str, now: i64) -> StoreResult<bool> {
        let mut tx = self.write.begin().await.map_err(db)?;
        let r = sqlx::query(
            "UPDATE bikes SET status = 'retired' WHERE id = $1 AND status = 'in_service'",
        )
        .bind(id)
        .execute(&mut *tx)
        .await
        .map_err(db)?;
        if r.rows_affected() == 0 {
            return Ok(false);
        }
        let open: Option<(String,)> = sqlx::query_as(&format!(
            "SELECT id FROM rentals WHERE bike_id = $1 AND state IN {OPEN_RENTAL_STATES}"
        ))
        .bind(id)
        .fetch_optional(&mut *tx)
        .await
        .map_err(db)?;
        if open.is_some() {
            // Dropping the transaction rolls the update back.
            return Err(super::StoreError::Conflict("bike_has_open_rental"));
        }
        sqlx::query(
            "UPDATE api_tokens SET revoked_at = $1 WHERE bike_id = $2 AND revoked_at IS NULL",
        )
        .bind(now)
        .bind(id)
        .execute(&mut *tx)
        .await
        .map_err(db)?;
        insert_event(
            &mut tx,
            &NewEvent {
                bike_id: id,
                event_type: "retire",
                reason: None,
                at: now,
                rental_id: None,
                battery_level: None,
                pos: None,
            },
        )
        .await?;
        tx.commit().await.map_err(db)?;
        // Its credentials were revoked: stop trusting cached copies now.
        self.tokens.clear();
        Ok(true)
    }

    /// An idle report: SoC, position and fault. Appends a SoC sample and any
    /// battery event `battery_event` decides from (old SoC, new SoC).
    /// `Ok(None)`: no such bike; a bike on a ride is a conflict (`bike_on_ride`).
    #[allow(clippy::too_many_arguments)]
    pub async fn idle_report(
        &self,
        bike_id: &str,
        soc: f64,
        lat: f64,
        lon: f64,
        fault: Option<&str>,
        now: i64,
        battery_event: impl Fn(f64, f64) -> Option<&'static str>,
    ) -> StoreResult<Option<BikeRow>> {
        let mut tx = self.write.begin().await.map_err(db)?;
        let old: Option<(f64,)> = sqlx::query_as(&format!(
            "SELECT soc FROM bikes WHERE id = $1{}",
            self.for_update()
        ))
        .bind(bike_id)
        .fetch_optional(&mut *tx)
        .await
        .map_err(db)?;
        let Some((old_soc,)) = old else {
            return Ok(None);
        };
        // A bike on a ride reports through its lock report. The check is made
        // here, inside the write, not before it: an unlock acknowledged between
        // an earlier check and this write would let an idle report land in the
        // ride. On PostgreSQL, locking the bike's unlocking or active rental waits
        // for an acknowledgement in flight to commit, and READ COMMITTED then
        // re-reads the row's new state; on SQLite the one writer orders the two.
        let ride: Option<(String,)> = sqlx::query_as(&format!(
            "SELECT state FROM rentals WHERE bike_id = $1 AND state IN ('unlocking', 'active'){}",
            self.for_update()
        ))
        .bind(bike_id)
        .fetch_optional(&mut *tx)
        .await
        .map_err(db)?;
        if ride.is_some_and(|(state,)| state == "active") {
            return Err(super::StoreError::Conflict("bike_on_ride"));
        }
        sqlx::query("UPDATE bikes SET soc = $1, lat = $2, lon = $3, fault = $4, last_reported = $5 WHERE id = $6")
            .bind(soc)
            .bind(lat)
            .bind(lon)
            .bind(fault)
            .bind(now)
            .bind(bike_id)
            .execute(&mut *tx)
            .await
            .map_err(db)?;
        insert_report(&mut tx, bike_id, now, soc, lat, lon, "idle").await?;
        if let Some(kind) = battery_event(old_soc, soc) {
            insert_event(
                &mut tx,
                &NewEvent {
                    bike_id,
                    event_type: kind,
                    reason: None,
                    at: now,
                    rental_id: None,
                    battery_level: Some(soc),
                    pos: Some((lat, lon)),
                },
            )
            .await?;
        }
        tx.commit().await.map_err(db)?;
        self.bike(bike_id).await
    }

    /// The latest `limit` SoC samples of a bike, oldest first.
    pub async fn soc_history(&self, bike_id: &str, limit: i64) -> StoreResult<Vec<ReportRow>> {
        let mut rows = sqlx::query_as::<_, ReportRow>(
            "SELECT bike_id, at, soc, lat, lon, source FROM bike_reports WHERE bike_id = $1
             ORDER BY at DESC, id DESC LIMIT $2",
        )
        .bind(bike_id)
        .bind(limit)
        .fetch_all(&self.read)
        .await
        .map_err(db)?;
        rows.reverse();
        Ok(rows)
    }

    /// Events after the cursor `after_id` (the last event of the previous
    /// page, 0 for the start), oldest first, optionally of one bike or type.
    ///
    /// A consumer that pages on with the last id it got must never pass an
    /// event that commits later. SQLite commits one writer at a time, so ids
    /// commit in order and the feed is in id order. PostgreSQL hands out
    /// BIGSERIAL ids at insert: a transaction holding id 10 can commit after
    /// one holding 11, and a page `id > 11` never showed 10. So there the feed
    /// serves only events whose transaction (`xid`, migration 0009) is older
    /// than every transaction still running (`pg_snapshot_xmin`): that set is
    /// final, no later commit adds to it. It is served in (xid, id) order,
    /// and the cursor stands for the position (xid of event `after_id`,
    /// `after_id`). Id order with the same filter is not enough: a
    /// transaction that took its xid early (its first write) but its event id
    /// late passes the filter while one with a lower event id and a later xid
    /// is still running. An event of a transaction still running, and every
    /// event after it, is served by a later page once it ended; a transaction
    /// left open therefore holds the feed back (not the writes) until it ends.
    /// Transactions of other databases of the cluster do not: see
    /// [`events_feed_postgres!`]. One bike's feed is a statement of its own,
    /// so that it reads that bike's rows through an index
    /// ([`EVENTS_FEED_POSTGRES_BIKE`]).
    pub async fn events(
        &self,
        after_id: i64,
        bike_id: Option<&str>,
        event_type: Option<&str>,
        limit: i64,
    ) -> StoreResult<Vec<EventRow>> {
        let sql = match (self.backend, bike_id) {
            (super::Backend::Sqlite, None) => EVENTS_FEED_SQLITE,
            (super::Backend::Sqlite, Some(_)) => EVENTS_FEED_SQLITE_BIKE,
            (super::Backend::Postgres, None) => EVENTS_FEED_POSTGRES,
            (super::Backend::Postgres, Some(_)) => EVENTS_FEED_POSTGRES_BIKE,
        };
        let mut q = sqlx::query_as::<_, EventRow>(sql)
            .bind(after_id)
            .bind(event_type.unwrap_or(""))
            .bind(limit);
        if let Some(bike) = bike_id {
            q = q.bind(bike);
        }
        q.fetch_all(&self.read).await.map_err(db)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plan of `sql` with the parameters of one bike's first page, as the
    /// lines SQLite's `EXPLAIN QUERY PLAN` prints.
    async fn sqlite_plan(store: &Store, sql: &str) -> String {
        use sqlx::Row;
        let rows = sqlx::query(&format!("EXPLAIN QUERY PLAN {sql}"))
            .bind(0i64)
            .bind("")
            .bind(100i64)
            .bind("b7")
            .fetch_all(&store.read)
            .await
            .unwrap();
        rows.iter()
            .map(|r| r.get::<String, _>("detail"))
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// One bike's event feed looks the bike up in `events_by_bike` (migration
    /// 0010) instead of walking the whole log. SQLite: its plan for the
    /// statement. PostgreSQL: on 20 000 events of 200 bikes, analysed, the
    /// generic plan, which is the one a prepared statement may settle on
    /// (sqlx prepares every query) and which cannot fold a `$4 = ''` away
    /// as a plan for given values can.
    #[tokio::test]
    async fn one_bikes_event_feed_is_read_through_its_index() {
        use sqlx::{Connection, Row};
        let dir = tempfile::tempdir().unwrap();
        let url = format!("sqlite://{}", dir.path().join("feed.db").display());
        let store = Store::connect(&url).await.unwrap();
        store.migrate().await.unwrap();
        let plan = sqlite_plan(&store, EVENTS_FEED_SQLITE_BIKE).await;
        assert!(
            plan.contains("INDEX events_by_bike (bike_id=? AND id>?)"),
            "{plan}"
        );
        store.close().await;

        let admin = std::env::var("DATABASE_URL_PG")
            .unwrap_or_else(|_| "postgres://postgres@127.0.0.1:5432/test".into());
        let name = format!("fleetd_u_{}", uuid::Uuid::new_v4().simple());
        let mut c = sqlx::PgConnection::connect(&admin).await.unwrap();
        sqlx::query(&format!("CREATE DATABASE {name}"))
            .execute(&mut c)
            .await
            .unwrap();
        let url = format!("{}/{name}", admin.rsplit_once('/').unwrap().0);
        let store = Store::connect(&url).await.unwrap();
        store.migrate().await.unwrap();
        let mut conn = store.read.acquire().await.unwrap();
        for sql in [
            "INSERT INTO bikes (id, bike_type, soc, lat, lon, status, public_id, last_reported, created_at)
             SELECT 'b' || i, 'parallel', 0.5, 45.0, 7.0, 'in_service', 'v' || i, 0, 0
             FROM generate_series(1, 200) AS i",
            "INSERT INTO events (bike_id, event_type, at)
             SELECT 'b' || (i % 200 + 1), 'trip_end', i FROM generate_series(1, 20000) AS i",
            "ANALYZE events",
            "SET plan_cache_mode = force_generic_plan",
        ] {
            sqlx::query(sql).execute(&mut *conn).await.unwrap();
        }
        sqlx::raw_sql(&format!(
            "PREPARE feed (bigint, text, bigint, text) AS {EVENTS_FEED_POSTGRES_BIKE}"
        ))
        .execute(&mut *conn)
        .await
        .unwrap();
        let rows = sqlx::query("EXPLAIN EXECUTE feed (0, '', 100, 'b7')")
            .fetch_all(&mut *conn)
            .await
            .unwrap();
        let plan: Vec<String> = rows.iter().map(|r| r.get::<String, _>(0)).collect();
        let plan = plan.join("\n");
        drop(conn);
        store.close().await;
        sqlx::query(&format!("DROP DATABASE {name} WITH (FORCE)"))
            .execute(&mut c)
            .await
            .unwrap();
        assert!(
            plan.contains("Index Cond: ((bike_id = $4)") && plan.contains(" events_by_bike "),
            "{plan}"
        );
    }

    /// The queries' open-rental predicate is the partial indexes' own, on both backends.
    #[test]
    fn the_open_rental_predicate_is_the_partial_indexes_one() {
        for (backend, sql) in [
            (
                "sqlite",
                include_str!("../../../../migrations/sqlite/0001_init.sql"),
            ),
            (
                "postgres",
                include_str!("../../../../migrations/postgres/0001_init.sql"),
            ),
        ] {
            for index in ["rentals_one_open_per_bike", "rentals_one_open_per_rider"] {
                let at = sql
                    .find(index)
                    .unwrap_or_else(|| panic!("{backend}: no {index}"));
                let stmt = &sql[at..at + sql[at..].find(';').expect("a statement")];
                assert!(
                    stmt.ends_with(&format!("WHERE state IN {OPEN_RENTAL_STATES}")),
                    "{backend}: {index} is `{stmt}`"
                );
            }
        }
    }
}
