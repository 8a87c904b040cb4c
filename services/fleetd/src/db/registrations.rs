//! Registrations of bikes, riders and tokens that carry an `Idempotency-Key`.
//!
//! `POST /v1/bikes` and `POST /v1/riders` create a subject and its first
//! token. Both are written in one transaction, so a failure leaves neither
//! (before, the bike was committed and a failed token insert answered 503:
//! the retry then met "a bike with this id exists" and never got a token).
//! With a key the transaction also records the registration here, and a
//! retry finds it:
//!
//! - the same request: the same subject, answered again (200) with a fresh
//!   token. The first token's secret is not stored anywhere (only hashes
//!   are), so it cannot be sent again; its answer never arrived, so it is
//!   revoked rather than left valid and unknown.
//! - another request under the same key: refused (422), as for reservations.
//! - a subject retired since: refused (409), as `POST /v1/tokens` refuses.
//!
//! `POST /v1/tokens` (kind `token`, migration 0008) works the same way: the
//! "subject" is the first token issued under the key, and a replay answers a
//! fresh token of the same role and subject, revoking the one whose answer
//! was lost. A retried token request used to mint a second live token that
//! nobody held the secret of. Its rider or bike is checked by the handler
//! before the replay (the request is the same, so the same checks apply).

use sqlx::AnyConnection;

use super::tokens::{NewToken, insert_token_on};
use super::{Store, StoreError, StoreResult, db};

/// What a registration is of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// `POST /v1/bikes`.
    Bike,
    /// `POST /v1/riders`.
    Rider,
    /// `POST /v1/tokens`.
    Token,
}

impl Kind {
    fn as_str(self) -> &'static str {
        match self {
            Self::Bike => "bike",
            Self::Rider => "rider",
            Self::Token => "token",
        }
    }
}

/// A registration's key and its request as sent (canonical JSON, before any
/// id was generated for it), compared with a retry's.
#[derive(Debug, Clone, Copy)]
pub struct Registration<'a> {
    /// The `Idempotency-Key`.
    pub key: &'a str,
    /// The request body, canonical JSON.
    pub request_json: &'a str,
}

/// Record `reg` of `subject_id` with its first token, in the caller's transaction.
pub(super) async fn record(
    conn: &mut AnyConnection,
    kind: Kind,
    reg: &Registration<'_>,
    subject_id: &str,
    token_id: &str,
    now: i64,
) -> StoreResult<()> {
    sqlx::query(
        "INSERT INTO registrations (kind, idempotency_key, subject_id, request_json, token_id, created_at)
         VALUES ($1, $2, $3, $4, $5, $6)",
    )
    .bind(kind.as_str())
    .bind(reg.key)
    .bind(subject_id)
    .bind(reg.request_json)
    .bind(token_id)
    .bind(now)
    .execute(&mut *conn)
    .await
    .map_err(db)?;
    Ok(())
}

/// Refuse (409) a token of a retired rider or bike, inside the transaction
/// that stores it: retiring revokes every token of its subject, and one
/// stored after that would undo it. The handler checks first, for a clear
/// answer; this closes the window between its check and the write. On
/// PostgreSQL the subject's row is locked (`lock`), so a retirement at the
/// same time commits either before (and is seen) or after (and revokes this
/// token too); SQLite has one writer at a time.
async fn refuse_retired(conn: &mut AnyConnection, token: &NewToken, lock: &str) -> StoreResult<()> {
    if let Some(rider) = token.rider_id.as_deref() {
        let found: Option<(Option<i64>,)> = sqlx::query_as(&format!(
            "SELECT retired_at FROM riders WHERE id = $1{lock}"
        ))
        .bind(rider)
        .fetch_optional(&mut *conn)
        .await
        .map_err(db)?;
        if matches!(found, Some((Some(_),))) {
            return Err(StoreError::Conflict("rider_retired"));
        }
    }
    if let Some(bike) = token.bike_id.as_deref() {
        let found: Option<(String,)> =
            sqlx::query_as(&format!("SELECT status FROM bikes WHERE id = $1{lock}"))
                .bind(bike)
                .fetch_optional(&mut *conn)
                .await
                .map_err(db)?;
        if found.is_some_and(|(status,)| status == "retired") {
            return Err(StoreError::Conflict("bike_retired"));
        }
    }
    Ok(())
}

impl Store {
    /// Replay the registration made with `reg.key`, if there is one: revoke
    /// the token its earlier answer carried, store the one `mint(subject_id)`
    /// makes, and return the subject's id with what `mint` gave beside the
    /// row (the secret to answer with). `Ok(None)`: no registration has this
    /// key. Writes nothing unless it replays.
    pub async fn replay_registration<T>(
        &self,
        kind: Kind,
        reg: &Registration<'_>,
        now: i64,
        mint: impl FnOnce(&str) -> (T, NewToken),
    ) -> StoreResult<Option<(String, T)>> {
        let mut tx = self.write.begin().await.map_err(db)?;
        // PostgreSQL: two replays of one key take turns (SQLite has one writer).
        let lock = match self.backend {
            super::Backend::Postgres => " FOR UPDATE",
            super::Backend::Sqlite => "",
        };
        let found: Option<(String, String, String)> = sqlx::query_as(&format!(
            "SELECT subject_id, request_json, token_id FROM registrations
             WHERE kind = $1 AND idempotency_key = $2{lock}"
        ))
        .bind(kind.as_str())
        .bind(reg.key)
        .fetch_optional(&mut *tx)
        .await
        .map_err(db)?;
        let Some((subject, request_json, old_token)) = found else {
            return Ok(None);
        };
        if request_json != reg.request_json {
            return Err(StoreError::Conflict("idempotency_key_reused"));
        }
        let (out, token) = mint(&subject);
        refuse_retired(&mut tx, &token, self.for_update()).await?;
        sqlx::query("UPDATE api_tokens SET revoked_at = $1 WHERE id = $2 AND revoked_at IS NULL")
            .bind(now)
            .bind(&old_token)
            .execute(&mut *tx)
            .await
            .map_err(db)?;
        insert_token_on(&mut tx, &token).await?;
        sqlx::query(
            "UPDATE registrations SET token_id = $1 WHERE kind = $2 AND idempotency_key = $3",
        )
        .bind(&token.id)
        .bind(kind.as_str())
        .bind(reg.key)
        .execute(&mut *tx)
        .await
        .map_err(db)?;
        tx.commit().await.map_err(db)?;
        // The earlier token was revoked: stop trusting cached copies now.
        self.tokens.clear();
        Ok(Some((subject, out)))
    }

    /// Store `token`, and with a key the registration that lets a retry
    /// find it, in one transaction (`POST /v1/tokens`).
    pub async fn create_token(
        &self,
        token: &NewToken,
        reg: Option<&Registration<'_>>,
        now: i64,
    ) -> StoreResult<()> {
        let mut tx = self.write.begin().await.map_err(db)?;
        refuse_retired(&mut tx, token, self.for_update()).await?;
        insert_token_on(&mut tx, token).await?;
        if let Some(reg) = reg {
            record(&mut tx, Kind::Token, reg, &token.id, &token.id, now).await?;
        }
        tx.commit().await.map_err(db)
    }
}
