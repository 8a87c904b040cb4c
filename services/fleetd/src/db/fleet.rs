//! Fleet-wide aggregates: ride statistics, energy, rentals by state.

use super::{Store, StoreResult, db};
use crate::domain::fleet::RideAggregate;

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

    /// Number of rentals in each state.
    pub async fn rentals_by_state(&self) -> StoreResult<Vec<(String, i64)>> {
        sqlx::query_as("SELECT state, COUNT(*) FROM rentals GROUP BY state ORDER BY state")
            .fetch_all(&self.read)
            .await
            .map_err(db)
    }
}
