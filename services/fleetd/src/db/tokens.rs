//! Bearer tokens: only SHA-256 hashes are stored.

use super::{Store, StoreResult, TokenRow, db};

impl Store {
    /// Store a new token's hash.
    #[allow(clippy::too_many_arguments)]
    pub async fn insert_token(
        &self,
        id: &str,
        hash: &str,
        role: &str,
        rider_id: Option<&str>,
        bike_id: Option<&str>,
        created_at: i64,
        expires_at: Option<i64>,
    ) -> StoreResult<()> {
        sqlx::query(
            "INSERT INTO api_tokens (id, token_hash, role, rider_id, bike_id, created_at, expires_at)
             VALUES ($1, $2, $3, $4, $5, $6, $7)",
        )
        .bind(id)
        .bind(hash)
        .bind(role)
        .bind(rider_id)
        .bind(bike_id)
        .bind(created_at)
        .bind(expires_at)
        .execute(&self.write)
        .await
        .map_err(db)?;
        Ok(())
    }

    /// The token with this hash, if any (revoked and expired ones included:
    /// the caller decides, so it can say why a token is refused).
    pub async fn find_token(&self, hash: &str) -> StoreResult<Option<TokenRow>> {
        sqlx::query_as::<_, TokenRow>(
            "SELECT id, role, rider_id, bike_id, created_at, expires_at, revoked_at
             FROM api_tokens WHERE token_hash = $1",
        )
        .bind(hash)
        .fetch_optional(&self.read)
        .await
        .map_err(db)
    }

    /// Revoke by token id or by hash; returns whether a live token was revoked.
    pub async fn revoke_token(&self, id_or_hash: &str, now: i64) -> StoreResult<bool> {
        let r = sqlx::query(
            "UPDATE api_tokens SET revoked_at = $1
             WHERE (id = $2 OR token_hash = $2) AND revoked_at IS NULL",
        )
        .bind(now)
        .bind(id_or_hash)
        .execute(&self.write)
        .await
        .map_err(db)?;
        Ok(r.rows_affected() > 0)
    }

    /// Revoke every live token of a bike (a retired or stolen bike).
    pub async fn revoke_bike_tokens(&self, bike_id: &str, now: i64) -> StoreResult<u64> {
        let r = sqlx::query(
            "UPDATE api_tokens SET revoked_at = $1 WHERE bike_id = $2 AND revoked_at IS NULL",
        )
        .bind(now)
        .bind(bike_id)
        .execute(&self.write)
        .await
        .map_err(db)?;
        Ok(r.rows_affected())
    }
}
