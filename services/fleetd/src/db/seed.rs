//! Bulk seeding for load tests and simulations: many bikes, riders, tokens and
//! (optionally) active rentals in a few large transactions, far faster than
//! the API's one-transaction-per-step path. The rows are the same rows the API
//! would write; tokens are supplied by the caller (only hashes are stored).

use super::{Store, StoreResult, db};

/// One seeded rental slot.
#[derive(Debug, Clone)]
pub struct SeedSlot {
    /// Bike id.
    pub bike_id: String,
    /// Rider id.
    pub rider_id: String,
    /// Rental id (used when `active`).
    pub rental_id: String,
    /// Hash of the bike's token.
    pub bike_token_hash: String,
    /// Hash of the rider's token.
    pub rider_token_hash: String,
}

impl Store {
    /// Insert `slots`: a bike and a rider each with a token, and, when
    /// `active`, an active rental of the rider on the bike started at `now`
    /// with `setpoint_json`. Batches of 250 slots per transaction.
    pub async fn seed(
        &self,
        slots: &[SeedSlot],
        active: bool,
        now: i64,
        setpoint_json: &str,
    ) -> StoreResult<()> {
        for chunk in slots.chunks(250) {
            let mut tx = self.write.begin().await.map_err(db)?;
            for s in chunk {
                sqlx::query(
                    "INSERT INTO bikes (id, bike_type, soc, lat, lon, status, public_id, last_reported, created_at)
                     VALUES ($1, 'parallel', 0.6, 45.07, 7.68, 'in_service', $2, $3, $3)",
                )
                .bind(&s.bike_id)
                .bind(format!("v_{}", s.bike_id))
                .bind(now)
                .execute(&mut *tx)
                .await
                .map_err(db)?;
                sqlx::query("INSERT INTO riders (id, name, created_at) VALUES ($1, $1, $2)")
                    .bind(&s.rider_id)
                    .bind(now)
                    .execute(&mut *tx)
                    .await
                    .map_err(db)?;
                for (id, hash, role, rider, bike) in [
                    (
                        format!("tok_{}", s.bike_id),
                        &s.bike_token_hash,
                        "bike",
                        None,
                        Some(&s.bike_id),
                    ),
                    (
                        format!("tok_{}", s.rider_id),
                        &s.rider_token_hash,
                        "rider",
                        Some(&s.rider_id),
                        None,
                    ),
                ] {
                    sqlx::query(
                        "INSERT INTO api_tokens (id, token_hash, role, rider_id, bike_id, created_at) VALUES ($1, $2, $3, $4, $5, $6)",
                    )
                    .bind(id)
                    .bind(hash)
                    .bind(role)
                    .bind(rider)
                    .bind(bike)
                    .bind(now)
                    .execute(&mut *tx)
                    .await
                    .map_err(db)?;
                }
                if active {
                    sqlx::query(
                        "INSERT INTO rentals (id, bike_id, rider_id, state, reserved_at, expires_at, unlock_requested_at,
                                              started_at, request_json, setpoint_json, soc_start)
                         VALUES ($1, $2, $3, 'active', $4, $5, $4, $4, '{}', $6, 0.6)",
                    )
                    .bind(&s.rental_id)
                    .bind(&s.bike_id)
                    .bind(&s.rider_id)
                    .bind(now)
                    .bind(now + 900_000)
                    .bind(setpoint_json)
                    .execute(&mut *tx)
                    .await
                    .map_err(db)?;
                }
            }
            tx.commit().await.map_err(db)?;
        }
        Ok(())
    }
}

/// The city box of [`Store::seed_fleet`]: latitude and longitude ranges,
/// degrees (about 15 km × 12 km around Turin).
pub const SEED_CITY: ((f64, f64), (f64, f64)) = ((45.00, 45.14), (7.60, 7.76));

impl Store {
    /// A fleet for scale measurements: `bikes` bikes (ids `{prefix}f{i}`) on a
    /// grid over [`SEED_CITY`], one rider `{prefix}rider`, and `completed`
    /// completed 20-minute rentals spread evenly over the `span_ms` before
    /// `now`, round-robin over the bikes (the rows a lock report leaves).
    pub async fn seed_fleet(
        &self,
        prefix: &str,
        bikes: usize,
        completed: usize,
        now: i64,
        span_ms: i64,
    ) -> StoreResult<()> {
        let ((lat0, lat1), (lon0, lon1)) = SEED_CITY;
        let side = (bikes as f64).sqrt().ceil().max(1.0) as usize;
        let mut tx = self.write.begin().await.map_err(db)?;
        sqlx::query("INSERT INTO riders (id, name, created_at) VALUES ($1, $1, $2)")
            .bind(format!("{prefix}rider"))
            .bind(now)
            .execute(&mut *tx)
            .await
            .map_err(db)?;
        for i in 0..bikes {
            let (row, col) = ((i / side) as f64, (i % side) as f64);
            let step = |a: f64, b: f64| (b - a) / side as f64;
            sqlx::query(
                "INSERT INTO bikes (id, bike_type, soc, lat, lon, status, public_id, last_reported, created_at)
                 VALUES ($1, 'parallel', $2, $3, $4, 'in_service', $5, $6, $6)",
            )
            .bind(format!("{prefix}f{i}"))
            .bind(0.3 + 0.5 * (i % 7) as f64 / 6.0)
            .bind(lat0 + (row + 0.5) * step(lat0, lat1))
            .bind(lon0 + (col + 0.5) * step(lon0, lon1))
            .bind(format!("v_{prefix}f{i}"))
            .bind(now)
            .execute(&mut *tx)
            .await
            .map_err(db)?;
        }
        for k in 0..completed {
            let end = now - span_ms + (k as i64 + 1) * span_ms / completed.max(1) as i64;
            let start = end - 1_200_000;
            sqlx::query(
                "INSERT INTO rentals (id, bike_id, rider_id, state, reserved_at, expires_at, unlock_requested_at,
                     started_at, closed_at, request_json, setpoint_json, soc_start, lock_report_json,
                     lock_response_json, ride_ended_at, duration_s, distance_m, soc_end, charged_wh, assist_wh)
                 VALUES ($1, $2, $3, 'completed', $4, $5, $4, $4, $6, '{}', '{}', 0.6, '{}', '{}', $6,
                     1200.0, 5000.0, 0.61, 2.3, 10.0)",
            )
            .bind(format!("{prefix}c{k}"))
            .bind(format!("{prefix}f{}", k % bikes.max(1)))
            .bind(format!("{prefix}rider"))
            .bind(start)
            .bind(start + 900_000)
            .bind(end)
            .execute(&mut *tx)
            .await
            .map_err(db)?;
        }
        tx.commit().await.map_err(db)?;
        Ok(())
    }
}
