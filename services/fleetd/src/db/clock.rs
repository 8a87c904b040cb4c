//! The persisted reading of the manual clock (`CLOCK=manual`).

use super::{Store, StoreResult, db};

impl Store {
    /// The manual clock's last saved reading, ms (none before the first `PUT /v1/clock`).
    pub async fn saved_clock(&self) -> StoreResult<Option<i64>> {
        let row: Option<(i64,)> = sqlx::query_as("SELECT now_ms FROM manual_clock WHERE id = 1")
            .fetch_optional(&self.write)
            .await
            .map_err(db)?;
        Ok(row.map(|r| r.0))
    }

    /// Save the manual clock's reading `now_ms`. Only forward: two concurrent
    /// `PUT /v1/clock` whose writes arrive out of order leave the later time.
    pub async fn save_clock(&self, now_ms: i64) -> StoreResult<()> {
        sqlx::query(
            "INSERT INTO manual_clock (id, now_ms) VALUES (1, $1)
             ON CONFLICT (id) DO UPDATE SET now_ms = excluded.now_ms
             WHERE manual_clock.now_ms < excluded.now_ms",
        )
        .bind(now_ms)
        .execute(&self.write)
        .await
        .map_err(db)?;
        Ok(())
    }
}
