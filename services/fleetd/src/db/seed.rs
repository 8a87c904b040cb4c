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
