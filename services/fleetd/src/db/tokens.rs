//! Bearer tokens: only SHA-256 hashes are stored, and a short-lived
//! per-process cache of looked-up tokens ([`TokenCache`]).

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use sqlx::AnyConnection;

use super::{Store, StoreResult, TokenRow, db};

/// Tokens this process looked up recently, by hash.
///
/// Every authenticated request needs its token row; without the cache that is
/// one database round trip per request, the largest single cost of a lock
/// report after the transaction itself. Staleness is bounded:
/// - a revocation through this process (`DELETE /v1/tokens/{id}`, retiring a
///   bike) empties the cache before it returns, so it takes effect at once here;
/// - a revocation through another replica or `fleetd token revoke` takes effect
///   here when the entry ages out: at most `ttl` (`TOKEN_CACHE_TTL_S`, 5 s by
///   default; 0 turns the cache off);
/// - expiry is checked against the cached `expires_at` on every request, so it
///   is exact.
///
/// Unknown tokens are not cached (random guesses would fill memory), and the
/// map is emptied when it reaches [`TokenCache::MAX_ENTRIES`].
///
/// "At once" holds against a lookup in flight too: a lookup that read the
/// row just before a revocation committed must not put that row back after
/// the revocation emptied the cache (the revoked token would then be taken
/// for another `ttl`). Every [`TokenCache::clear`] starts a new generation,
/// a lookup notes the generation before its read ([`TokenCache::generation`]),
/// and [`TokenCache::put`] stores nothing if a clear came in between.
#[derive(Debug)]
pub struct TokenCache {
    ttl: Mutex<Duration>,
    entries: Mutex<Entries>,
}

/// The cached rows and the generation they belong to (one lock for both, so a
/// clear and a put cannot interleave).
#[derive(Debug, Default)]
struct Entries {
    generation: u64,
    rows: HashMap<String, (Instant, TokenRow)>,
}

impl TokenCache {
    /// Most entries held (a few MB) before the cache starts over.
    pub const MAX_ENTRIES: usize = 50_000;

    /// An empty cache trusting entries for `ttl`.
    pub fn new(ttl: Duration) -> Self {
        Self {
            ttl: Mutex::new(ttl),
            entries: Mutex::new(Entries::default()),
        }
    }

    fn ttl(&self) -> Duration {
        *self.ttl.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Change how long entries are trusted (and forget the current ones).
    pub fn set_ttl(&self, ttl: Duration) {
        *self.ttl.lock().unwrap_or_else(|e| e.into_inner()) = ttl;
        self.clear();
    }

    /// The entry for `hash` if it was stored less than `ttl` before `now`.
    pub fn get(&self, hash: &str, now: Instant) -> Option<TokenRow> {
        let ttl = self.ttl();
        let map = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        map.rows
            .get(hash)
            .filter(|(at, _)| now.saturating_duration_since(*at) < ttl)
            .map(|(_, row)| row.clone())
    }

    /// The current generation: note it before reading a row from the
    /// database, and hand it to [`TokenCache::put`].
    pub fn generation(&self) -> u64 {
        self.entries
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .generation
    }

    /// Remember `row` as looked up at `now`, by a read that began in
    /// generation `read_in`; nothing if the cache was cleared since (the row
    /// may predate a revocation).
    pub fn put(&self, hash: &str, row: &TokenRow, now: Instant, read_in: u64) {
        if self.ttl().is_zero() {
            return;
        }
        let mut map = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        if map.generation != read_in {
            return;
        }
        if map.rows.len() >= Self::MAX_ENTRIES {
            map.rows.clear();
        }
        map.rows.insert(hash.to_owned(), (now, row.clone()));
    }

    /// Forget everything (after a revocation) and start a new generation.
    pub fn clear(&self) {
        let mut map = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        map.rows.clear();
        map.generation = map.generation.wrapping_add(1);
    }
}

/// A token to store: its id, the SHA-256 hash of its secret and whom it is for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NewToken {
    /// Token id (`tok_…`), for revocation.
    pub id: String,
    /// Hash of the secret (the secret itself is never stored).
    pub hash: String,
    /// `operator`, `rider` or `bike`.
    pub role: &'static str,
    /// The rider it acts as (rider tokens).
    pub rider_id: Option<String>,
    /// The bike it acts as (bike tokens).
    pub bike_id: Option<String>,
    /// Created, ms (real time).
    pub created_at: i64,
    /// Expires, ms (real time); None: never.
    pub expires_at: Option<i64>,
}

/// Insert `t` on `conn` (a pool connection or the caller's transaction, so a
/// registration writes its subject and first token together).
pub(super) async fn insert_token_on(conn: &mut AnyConnection, t: &NewToken) -> StoreResult<()> {
    sqlx::query(
        "INSERT INTO api_tokens (id, token_hash, role, rider_id, bike_id, created_at, expires_at)
         VALUES ($1, $2, $3, $4, $5, $6, $7)",
    )
    .bind(&t.id)
    .bind(&t.hash)
    .bind(t.role)
    .bind(t.rider_id.as_deref())
    .bind(t.bike_id.as_deref())
    .bind(t.created_at)
    .bind(t.expires_at)
    .execute(&mut *conn)
    .await
    .map_err(db)?;
    Ok(())
}

impl Store {
    /// The token with this hash, if any (revoked and expired ones included:
    /// the caller decides, so it can say why a token is refused).
    pub async fn find_token(&self, hash: &str) -> StoreResult<Option<TokenRow>> {
        if let Some(row) = self.tokens.get(hash, Instant::now()) {
            return Ok(Some(row));
        }
        let generation = self.tokens.generation();
        let row = sqlx::query_as::<_, TokenRow>(
            "SELECT id, role, rider_id, bike_id, created_at, expires_at, revoked_at
             FROM api_tokens WHERE token_hash = $1",
        )
        .bind(hash)
        .fetch_optional(&self.read)
        .await
        .map_err(db)?;
        if let Some(r) = &row {
            self.tokens.put(hash, r, Instant::now(), generation);
        }
        Ok(row)
    }

    /// The token cache of this store (shared by its clones).
    pub fn token_cache(&self) -> &TokenCache {
        &self.tokens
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
        self.tokens.clear();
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
        self.tokens.clear();
        Ok(r.rows_affected())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row() -> TokenRow {
        TokenRow {
            id: "tok_1".into(),
            role: "bike".into(),
            rider_id: None,
            bike_id: Some("b1".into()),
            created_at: 0,
            expires_at: None,
            revoked_at: None,
        }
    }

    #[test]
    fn entries_age_out_after_the_ttl() {
        let c = TokenCache::new(Duration::from_secs(5));
        let t0 = Instant::now();
        c.put("h", &row(), t0, c.generation());
        assert!(c.get("h", t0 + Duration::from_millis(4_999)).is_some());
        assert!(c.get("h", t0 + Duration::from_secs(5)).is_none());
        assert!(c.get("other", t0).is_none());
    }

    #[test]
    fn clearing_forgets_and_zero_ttl_caches_nothing() {
        let c = TokenCache::new(Duration::from_secs(5));
        let t0 = Instant::now();
        c.put("h", &row(), t0, c.generation());
        c.clear();
        assert!(c.get("h", t0).is_none());
        c.set_ttl(Duration::ZERO);
        c.put("h", &row(), t0, c.generation());
        assert!(c.get("h", t0).is_none());
    }

    /// A lookup that read the row before a revocation committed (and so
    /// before the revocation's clear) puts nothing back after the clear: the
    /// revoked token is not taken from the cache for another ttl.
    #[test]
    fn a_row_read_before_a_clear_is_not_cached_after_it() {
        let c = TokenCache::new(Duration::from_secs(5));
        let t0 = Instant::now();
        let read_in = c.generation();
        // ... the database read, then a revocation commits and clears ...
        c.clear();
        c.put("h", &row(), t0, read_in);
        assert!(c.get("h", t0).is_none(), "a stale row came back");
        // A read that began after the clear is cached as usual.
        c.put("h", &row(), t0, c.generation());
        assert!(c.get("h", t0).is_some());
    }
}
