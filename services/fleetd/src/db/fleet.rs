//! Fleet-wide aggregates: ride statistics, energy, the mean-SoC series,
//! rentals by state. Each is one query whose answer has a fixed size, however
//! many rows it reads: the windows of SoC samples hold millions of rows in a
//! large fleet (2 000 bikes reporting every 15 minutes leave about 6 million
//! in 30 days), and none of them is ever held in fleetd's memory.

use super::bikes::OPEN_RENTAL_STATES;
use super::{Store, StoreResult, db};
use crate::domain::fleet::{self, RideAggregate, SocBucketSums};

/// Each SoC sample of the window with the SoC of the same bike's previous
/// sample in the window (`prev_soc`, NULL for its first): the pairs of
/// consecutive samples that [`fleet::idle_drain_wh`] and
/// [`fleet::mean_soc_series`] walk, ordered as they order them (time, then id,
/// so two samples of one bike at the same millisecond follow their insertion).
/// `$1` is the window's start; only pairs inside the window are formed.
/// SQLite has window functions since 3.25, so one text serves both databases.
/// The database sorts the window by bike on its own terms (PostgreSQL within
/// `work_mem`, then on disk; SQLite's sorter spills to a temporary file too).
macro_rules! window_pairs {
    ($upper:literal) => {
        concat!(
            "(SELECT bike_id, at, soc, source,
                     LAG(soc) OVER (PARTITION BY bike_id ORDER BY at, id) AS prev_soc
              FROM bike_reports WHERE at >= $1",
            $upper,
            ") w"
        )
    };
}

impl Store {
    /// Completed rides whose bike-reported end lies within `window_ms` of the
    /// latest bike-reported end (never the server clock), and the bikes in service.
    ///
    /// Rides shorter than ems-core's `MIN_PROFILED_RIDE_S` (30 s) are not
    /// counted: a bike closes a ride the server started but its lock never
    /// opened for, or one cut short by a restart, with a report of 0 s, and an
    /// unlock followed by a lock within seconds is no ride either. None of
    /// them takes part in the fleet's energy budget (nothing was ridden, or
    /// what was is unknown), and each one counted lowered t̄_ride and raised
    /// ν, so P̄_goal asked more of every real ride. They do not anchor the
    /// window either (a bike closing an unopened ride stamps it with the
    /// server's present time, which may lie past every real ride's end).
    pub async fn ride_aggregate(&self, window_ms: i64) -> StoreResult<RideAggregate> {
        let (rides, mean, first, last): (i64, Option<f64>, Option<i64>, Option<i64>) = sqlx::query_as(
            "SELECT COUNT(*), AVG(duration_s), MIN(ride_ended_at - CAST(duration_s * 1000 AS BIGINT)), MAX(ride_ended_at)
             FROM rentals
             WHERE state = 'completed' AND duration_s >= $2
               AND ride_ended_at >= (SELECT MAX(ride_ended_at) FROM rentals
                                     WHERE state = 'completed' AND duration_s >= $2) - $1",
        )
        .bind(window_ms)
        .bind(ems_core::ems::profile::MIN_PROFILED_RIDE_S)
        .fetch_one(&self.read)
        .await
        .map_err(db)?;
        let (bikes,): (i64,) =
            sqlx::query_as("SELECT COUNT(*) FROM bikes WHERE status = 'in_service'")
                .fetch_one(&self.read)
                .await
                .map_err(db)?;
        Ok(RideAggregate {
            rides,
            mean_duration_s: mean.unwrap_or(0.0),
            first_start_ms: first.unwrap_or(0),
            last_end_ms: last.unwrap_or(0),
            bikes,
        })
    }

    /// Net energy put into batteries by rides that ended (bike-reported) since `from`, Wh,
    /// and the number of those rides.
    pub async fn harvested_since(&self, from: i64) -> StoreResult<(f64, i64)> {
        let (sum, n): (Option<f64>, i64) = sqlx::query_as(
            "SELECT SUM(charged_wh), COUNT(*) FROM rentals WHERE state = 'completed' AND ride_ended_at >= $1",
        )
        .bind(from)
        .fetch_one(&self.read)
        .await
        .map_err(db)?;
        Ok((sum.unwrap_or(0.0), n))
    }

    /// The bikes in service: how many, their mean SoC (`None` without any)
    /// and how many are below `low_soc`. One aggregate row, for `/metrics`:
    /// the scrape used to read every bike with its open rental and its last
    /// unreported ride ([`Store::bikes_in_service`]) to count them.
    pub async fn soc_gauges(&self, low_soc: f64) -> StoreResult<(i64, Option<f64>, i64)> {
        sqlx::query_as(
            "SELECT COUNT(*), AVG(soc), COALESCE(SUM(CASE WHEN soc < $1 THEN 1 ELSE 0 END), 0)
             FROM bikes WHERE status = 'in_service'",
        )
        .bind(low_soc)
        .fetch_one(&self.read)
        .await
        .map_err(db)
    }

    /// Energy drained while idle since `from`, Wh: [`fleet::idle_drain_wh`]
    /// (its specification) as one SQL aggregate. The drops between consecutive
    /// samples of each bike whose later sample is not a lock report (a lock
    /// report ends a ride: its drop was ridden, not idled), summed and times
    /// the capacity. Replaces reading every sample of the window into memory
    /// and folding them here; the answer is one number.
    pub async fn idle_drain_wh(&self, from: i64, capacity_wh: f64) -> StoreResult<f64> {
        self.idle_drain_wh_by_type(from, capacity_wh, capacity_wh)
            .await
    }

    /// [`Store::idle_drain_wh`] with each bike's drop times its own battery's
    /// energy: `parallel_wh` for parallel bikes, `series_wh` for series-hybrid
    /// ones (the bike's `bike_type`; a sample of a bike row that is gone
    /// counts as parallel). With both equal it is [`fleet::idle_drain_wh`].
    pub async fn idle_drain_wh_by_type(
        &self,
        from: i64,
        parallel_wh: f64,
        series_wh: f64,
    ) -> StoreResult<f64> {
        let (drained,): (Option<f64>,) = sqlx::query_as(concat!(
            "SELECT SUM((w.prev_soc - w.soc) * CASE WHEN b.bike_type = 'series' THEN $2 ELSE $3 END) FROM ",
            window_pairs!(""),
            " LEFT JOIN bikes b ON b.id = w.bike_id",
            " WHERE w.source <> 'lock' AND w.soc < w.prev_soc"
        ))
        .bind(from)
        .bind(series_wh)
        .bind(parallel_wh)
        .fetch_one(&self.read)
        .await
        .map_err(db)?;
        Ok(drained.unwrap_or(0.0))
    }

    /// The fleet's mean SoC at the end of each of `buckets` steps from `from`
    /// to `to`: [`fleet::mean_soc_series`] (its specification), from one SQL
    /// aggregate of at most `buckets` rows.
    ///
    /// The mean at a bucket's end is the sum of every bike's latest SoC over
    /// the bikes seen so far. Each sample adds its SoC less its bike's previous
    /// one (its whole SoC if it is the bike's first in the window), so these
    /// additions summed per bucket ([`SocBucketSums`], the bucket computed in
    /// integers as [`fleet::series_bucket_of`] does, except that a sample at
    /// `from` itself gets 0 here, which the running totals count in the
    /// first bucket as that function does) and then run through the
    /// buckets in order give every bike's latest SoC without holding one row
    /// per bike or per sample anywhere in fleetd. Chosen over streaming the
    /// window's rows into a map of the latest SoC per bike (also bounded, by
    /// the bikes): that reads every sample over the connection and through
    /// sqlx's row conversion (about 200 000 a day at 2 000 bikes), and needs a
    /// stream consumer fleetd does not depend on; here the database reads them
    /// where they lie and hands over 48 rows.
    pub async fn mean_soc_series(
        &self,
        from: i64,
        to: i64,
        buckets: usize,
    ) -> StoreResult<Vec<(i64, Option<f64>)>> {
        let n = buckets.max(1) as i64;
        let span = (to - from).max(1);
        let rows: Vec<(i64, f64, i64)> = sqlx::query_as(concat!(
            "SELECT ((at - $1) * $3 + $4 - 1) / $4 AS bucket,
                    SUM(soc - COALESCE(prev_soc, 0)) AS soc_change,
                    SUM(CASE WHEN prev_soc IS NULL THEN 1 ELSE 0 END) AS new_bikes
             FROM ",
            window_pairs!(" AND at <= $2"),
            " GROUP BY 1 ORDER BY 1"
        ))
        .bind(from)
        .bind(from + span)
        .bind(n)
        .bind(span)
        .fetch_all(&self.read)
        .await
        .map_err(db)?;
        let sums: Vec<SocBucketSums> = rows
            .into_iter()
            .map(|(bucket, soc_change, new_bikes)| SocBucketSums {
                bucket,
                soc_change,
                new_bikes,
            })
            .collect();
        Ok(fleet::mean_soc_from_bucket_sums(&sums, from, to, buckets))
    }

    /// Number of rentals in each state that has any, ordered by state: the
    /// same rows as `SELECT state, COUNT(*) FROM rentals GROUP BY state`, for
    /// `/metrics` and the fleet summary, without reading every rental ever made.
    ///
    /// Open rentals (at most one per bike) are counted from the table through
    /// the state index (`rentals_by_state`, whose leading column is the state).
    /// Closed ones grow without bound, so their counts are kept in
    /// `rental_state_counts` by triggers on `rentals` (migration 0010) rather
    /// than by the Rust code of each transition: every statement that changes
    /// a state (the lock report, written differently per backend, the sweep's
    /// bulk updates, transitions, seeds) moves the count in its own
    /// transaction, with nothing to forget in a new code path. On PostgreSQL
    /// the counts are spread over shards so that concurrent lock reports do not
    /// queue on one counter row; here they are summed. One statement, so one
    /// snapshot: the two halves always agree with each other.
    pub async fn rentals_by_state(&self) -> StoreResult<Vec<(String, i64)>> {
        sqlx::query_as(&format!(
            "SELECT state, COUNT(*) AS n FROM rentals WHERE state IN {OPEN_RENTAL_STATES} GROUP BY state
             UNION ALL
             SELECT state, CAST(SUM(n) AS BIGINT) AS n FROM rental_state_counts
             GROUP BY state HAVING SUM(n) <> 0
             ORDER BY state"
        ))
        .fetch_all(&self.read)
        .await
        .map_err(db)
    }
}
