//! Storage: the only module of fleetd that contains SQL.
//!
//! One [`Store`] serves SQLite and PostgreSQL through `sqlx::Any` with runtime
//! queries (`query_as` + `FromRow`): the SQL keeps to the portable subset
//! (`$n` placeholders, `RETURNING`, partial indexes, integer-millisecond times,
//! JSON as text), and the few dialect differences (`FOR UPDATE`) are picked by
//! [`Backend`]. The schemas live side by side in `migrations/sqlite/` and
//! `migrations/postgres/` with the same numbering.
//!
//! SQLite allows one writer at a time: the store keeps a single-connection
//! write pool (transactions queue in the pool instead of failing with
//! `SQLITE_BUSY` when a deferred transaction upgrades to a write) and a pool of
//! readers (WAL lets them run beside the writer). Lock reports, the hot write
//! path, go to one writer task that commits every report waiting in one
//! transaction ([`Store::lock`]). PostgreSQL uses one pool for both.

mod bikes;
mod clock;
mod fleet;
mod registrations;
mod rentals;
mod rows;
mod seed;
mod tokens;

pub use bikes::BikeStateFilter;
pub use registrations::{Kind as RegistrationKind, Registration};
pub use rentals::{LockRequest, LockRules, LockWrite, Locked, NewRental, ReserveRead, Reserved};
pub use rows::*;
pub use seed::{SEED_CITY, SeedSlot};
pub use tokens::{NewToken, TokenCache};

use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

use sqlx::any::{AnyConnectOptions, AnyPoolOptions};
use sqlx::{AnyPool, Executor};

/// Which database is behind the store.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// SQLite file.
    Sqlite,
    /// PostgreSQL.
    Postgres,
}

/// A storage failure, already sorted into what the API needs to know.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// A uniqueness or state constraint refused the change (→ 409). Holds the constraint name.
    #[error("conflict: {0}")]
    Conflict(&'static str),
    /// A value constraint refused the change (→ 422). Holds the constraint name.
    #[error("invalid: {0}")]
    Invalid(&'static str),
    /// The row a request names does not exist (→ 404). Holds what was missing.
    #[error("not found: {0}")]
    NotFound(&'static str),
    /// The caller may not act on this row (→ 403). Holds why.
    #[error("forbidden: {0}")]
    Forbidden(&'static str),
    /// The rental expired before the request (→ 410).
    #[error("expired")]
    Gone,
    /// A domain rule refused a value computed inside the transaction (→ 422).
    #[error(transparent)]
    Domain(#[from] crate::domain::Invalid),
    /// The database could not serve the request now but may in a moment:
    /// no pooled connection in time, a lost connection, a lock or
    /// serialization conflict, too many clients (→ 503 with Retry-After).
    #[error("database busy: {0}")]
    Busy(sqlx::Error),
    /// Anything else: a query is wrong or the data is not what it should be (→ 500, logged).
    #[error("database: {0}")]
    Db(#[from] sqlx::Error),
}

/// Constraint names the API knows, with what a violation means.
const UNIQUE_CONSTRAINTS: &[(&str, &str)] = &[
    // SQLite reports a unique index by its columns, PostgreSQL by its name.
    (
        "rentals_idempotency_unique",
        "rentals.rider_id, rentals.idempotency_key",
    ),
    ("rentals_one_open_per_bike", "rentals.bike_id"),
    ("rentals_one_open_per_rider", "rentals.rider_id"),
    ("bikes_public_id_unique", "bikes.public_id"),
    ("api_tokens_hash_unique", "api_tokens.token_hash"),
    (
        "registrations_pkey",
        "registrations.kind, registrations.idempotency_key",
    ),
    ("bikes_pkey", "bikes.id"),
    ("riders_pkey", "riders.id"),
    ("profiles_pkey", "profiles.rider_id"),
    ("rentals_pkey", "rentals.id"),
];

/// State-machine and append-only guards (raised by triggers).
/// `lock_raced`: the lock report's writes found the rental or the profile no
/// longer as read (PostgreSQL raises it through `fleetd_refuse`).
const GUARDS: &[&str] = &[
    "rentals_state_transition",
    "events_append_only",
    "lock_raced",
];

/// Value constraints.
const CHECKS: &[&str] = &[
    "rentals_completed_has_report",
    "rentals_active_has_start",
    "api_tokens_subject",
];

impl StoreError {
    /// Sort a sqlx error by the constraint it names.
    pub fn classify(e: sqlx::Error) -> Self {
        let sqlx::Error::Database(db) = &e else {
            return match e {
                sqlx::Error::PoolTimedOut
                | sqlx::Error::PoolClosed
                | sqlx::Error::Io(_)
                | sqlx::Error::WorkerCrashed => Self::Busy(e),
                _ => Self::Db(e),
            };
        };
        if db.code().is_some_and(|c| transient_code(&c)) {
            return Self::Busy(e);
        }
        let msg = db.message().to_owned();
        let name = db.constraint().map(str::to_owned);
        for (pg, sqlite_cols) in UNIQUE_CONSTRAINTS {
            if name.as_deref() == Some(*pg)
                || msg.ends_with(&format!("UNIQUE constraint failed: {sqlite_cols}"))
            {
                return Self::Conflict(pg);
            }
        }
        for g in GUARDS {
            if name.as_deref() == Some(*g) || msg.contains(g) {
                return Self::Conflict(g);
            }
        }
        for c in CHECKS {
            if name.as_deref() == Some(*c) || msg.contains(c) {
                return Self::Invalid(c);
            }
        }
        match db.kind() {
            sqlx::error::ErrorKind::CheckViolation | sqlx::error::ErrorKind::NotNullViolation => {
                Self::Invalid("check")
            }
            sqlx::error::ErrorKind::ForeignKeyViolation => Self::Invalid("foreign_key"),
            sqlx::error::ErrorKind::UniqueViolation => Self::Conflict("unique"),
            _ if msg.contains("CHECK constraint failed") => Self::Invalid("check"),
            _ if msg.contains("FOREIGN KEY constraint failed") => Self::Invalid("foreign_key"),
            _ => Self::Db(e),
        }
    }
}

/// Whether a database error code means "try again": PostgreSQL SQLSTATEs of
/// serialization failure (40001), deadlock (40P01), too many connections
/// (53300), a server shutting down or restarting (57P01–57P03) and the
/// connection exceptions (class 08); SQLite's BUSY (5) and LOCKED (6), with
/// their extended codes (the low byte is the primary code). A SQLSTATE has
/// exactly five characters; SQLite's codes, extended ones included, have at
/// most four digits (the largest is 8458), which tells the two apart.
pub fn transient_code(code: &str) -> bool {
    if code.len() == 5 {
        return matches!(
            code,
            "40001" | "40P01" | "53300" | "57P01" | "57P02" | "57P03"
        ) || code.starts_with("08");
    }
    code.parse::<u32>()
        .is_ok_and(|sqlite| matches!(sqlite & 0xff, 5 | 6))
}

/// Result of a store call.
pub type StoreResult<T> = Result<T, StoreError>;

pub(crate) fn db<E: Into<sqlx::Error>>(e: E) -> StoreError {
    StoreError::classify(e.into())
}

/// The storage of fleetd.
#[derive(Debug, Clone)]
pub struct Store {
    write: AnyPool,
    read: AnyPool,
    backend: Backend,
    tokens: Arc<TokenCache>,
    /// SQLite: the queue of the lock-report writer task (group commit, see
    /// [`Store::lock`]); `None` on PostgreSQL and in the writer's own handle.
    locks: Option<tokio::sync::mpsc::UnboundedSender<rentals::QueuedLock>>,
}

/// How long a looked-up token is trusted by default (`TOKEN_CACHE_TTL_S`).
pub const DEFAULT_TOKEN_CACHE_TTL: Duration = Duration::from_secs(5);

static MIGRATE_SQLITE: sqlx::migrate::Migrator = sqlx::migrate!("../../migrations/sqlite");
static MIGRATE_POSTGRES: sqlx::migrate::Migrator = sqlx::migrate!("../../migrations/postgres");

impl Store {
    /// Connect to `url` (`sqlite://PATH` is created if missing and put in WAL
    /// mode; `postgres://…`). Does not migrate: call [`Store::migrate`].
    pub async fn connect(url: &str) -> Result<Self, sqlx::Error> {
        sqlx::any::install_default_drivers();
        if url.starts_with("sqlite:") {
            let (url, SqliteParams { sync, readers }) = take_sqlite_params(url)?;
            let url = if url.contains("mode=") {
                url.to_owned()
            } else if url.contains('?') {
                format!("{url}&mode=rwc")
            } else {
                format!("{url}?mode=rwc")
            };
            let opts = AnyConnectOptions::from_str(&url)?;
            let write = pool_options()
                .max_connections(1)
                .after_connect(move |c, _| sqlite_pragmas(c, sync))
                .connect_with(opts.clone())
                .await?;
            // WAL is a property of the file: set once, it stays.
            write.execute("PRAGMA journal_mode = WAL").await?;
            let read = if readers == 0 {
                write.clone()
            } else {
                pool_options()
                    .max_connections(readers)
                    .after_connect(move |c, _| sqlite_pragmas(c, sync))
                    .connect_with(opts)
                    .await?
            };
            let writer = Self {
                write,
                read,
                backend: Backend::Sqlite,
                tokens: Arc::new(TokenCache::new(DEFAULT_TOKEN_CACHE_TTL)),
                locks: None,
            };
            let (queue, reports) = tokio::sync::mpsc::unbounded_channel();
            tokio::spawn(rentals::lock_writer(writer.clone(), reports));
            Ok(Self {
                locks: Some(queue),
                ..writer
            })
        } else if url.starts_with("postgres:") || url.starts_with("postgresql:") {
            let pool = pool_options().max_connections(16).connect(url).await?;
            Ok(Self {
                write: pool.clone(),
                read: pool,
                backend: Backend::Postgres,
                tokens: Arc::new(TokenCache::new(DEFAULT_TOKEN_CACHE_TTL)),
                locks: None,
            })
        } else {
            Err(sqlx::Error::Configuration(
                format!("DATABASE_URL must start with sqlite:// or postgres://, got {url:?}")
                    .into(),
            ))
        }
    }

    /// Apply the migrations of this backend.
    pub async fn migrate(&self) -> Result<(), sqlx::migrate::MigrateError> {
        match self.backend {
            Backend::Sqlite => MIGRATE_SQLITE.run(&self.write).await,
            Backend::Postgres => MIGRATE_POSTGRES.run(&self.write).await,
        }
    }

    /// Which backend this is.
    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// Readiness: the database answers.
    pub async fn ping(&self) -> StoreResult<()> {
        sqlx::query("SELECT 1")
            .execute(&self.read)
            .await
            .map_err(db)?;
        Ok(())
    }

    /// Close the pools (graceful shutdown).
    pub async fn close(&self) {
        self.write.close().await;
        self.read.close().await;
    }

    /// ` FOR UPDATE` where the backend has row locks (SQLite serialises writers instead).
    fn for_update(&self) -> &'static str {
        match self.backend {
            Backend::Sqlite => "",
            Backend::Postgres => " FOR UPDATE",
        }
    }

    /// Every row of every table, as JSON, ordered by key: tests compare dumps
    /// to prove a rejected request changed nothing.
    pub async fn dump(&self) -> StoreResult<serde_json::Value> {
        use sqlx::{Column, Row};
        let tables = [
            ("riders", "id"),
            ("profiles", "rider_id"),
            ("bikes", "id"),
            ("rentals", "id"),
            ("bike_reports", "id"),
            ("events", "id"),
            ("api_tokens", "id"),
            ("manual_clock", "id"),
            ("registrations", "idempotency_key"),
            ("rental_state_counts", "state, shard"),
        ];
        let mut out = serde_json::Map::new();
        for (t, key) in tables {
            // sqlx's Any driver cannot decode PostgreSQL's xid8: the events'
            // transaction id (migration 0009) is dumped as text.
            let cols = match (self.backend, t) {
                (Backend::Postgres, "events") => {
                    "id, bike_id, event_type, reason, at, rental_id, battery_level, lat, lon, \
                     xid::text AS xid"
                }
                _ => "*",
            };
            let rows = sqlx::query(&format!("SELECT {cols} FROM {t} ORDER BY {key}"))
                .fetch_all(&self.read)
                .await
                .map_err(db)?;
            let mut list = Vec::new();
            for r in rows {
                let mut obj = serde_json::Map::new();
                for (i, c) in r.columns().iter().enumerate() {
                    let v = if let Ok(v) = r.try_get::<Option<i64>, _>(i) {
                        serde_json::json!(v)
                    } else if let Ok(v) = r.try_get::<Option<f64>, _>(i) {
                        serde_json::json!(v)
                    } else if let Ok(v) = r.try_get::<Option<String>, _>(i) {
                        serde_json::json!(v)
                    } else {
                        serde_json::json!("<undecodable>")
                    };
                    obj.insert(c.name().to_owned(), v);
                }
                list.push(serde_json::Value::Object(obj));
            }
            out.insert(t.to_owned(), serde_json::Value::Array(list));
        }
        Ok(serde_json::Value::Object(out))
    }
}

/// Pool settings shared by every pool. No ping before each acquire: it costs
/// a round trip per request (two on the lock path) and only catches a dead
/// connection one query earlier than the query itself does; idle connections
/// are closed after a minute instead, before a proxy or the server drops them.
fn pool_options() -> AnyPoolOptions {
    AnyPoolOptions::new()
        .acquire_timeout(Duration::from_secs(30))
        .test_before_acquire(false)
        .idle_timeout(Some(Duration::from_secs(60)))
}

/// SQLite's `synchronous` setting, from the `synchronous=full|normal` query
/// parameter of a `sqlite://` URL (fleetd's own; taken off before sqlx sees it).
///
/// FULL by default: WAL mode then syncs the log at every commit, so a lock report
/// fleetd has answered survives a power loss. That matters because the bike
/// deletes a report from its outbox once answered: with NORMAL the last
/// transactions before a power loss are gone, and nobody resends them. The lock
/// path's group commit shares one sync among every report waiting. NORMAL
/// (durable across a fleetd crash, not a power loss) is for throw-away
/// databases such as fleet-sim's in-process fleetd.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Synchronous {
    Full,
    Normal,
}

/// Reader connections by default (`readers=N` in a `sqlite://` URL).
pub const DEFAULT_SQLITE_READERS: u32 = 4;

/// fleetd's own parameters of a `sqlite://` URL.
///
/// `readers`: connections for reads beside the single writer (default
/// [`DEFAULT_SQLITE_READERS`]); they let reads run while a write commits, on
/// another core. `readers=0` sends reads through the writer's connection:
/// SQLite drops a connection's whole page cache when it sees that another
/// connection has written, so a reader re-reads every page after every write,
/// while the writer's cache stays warm. Where fleetd has one core to itself
/// anyway (fleet-sim's in-process fleetd), the readers buy no parallelism and
/// cost those re-reads: 1 000 bikes × 3 days ran at 247–258 rides/s with
/// `readers=0` against 219–226 with four (docs/BENCHMARKS.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct SqliteParams {
    sync: Synchronous,
    readers: u32,
}

/// Split fleetd's `synchronous` and `readers` parameters off a SQLite URL.
fn take_sqlite_params(url: &str) -> Result<(String, SqliteParams), sqlx::Error> {
    let mut params = SqliteParams {
        sync: Synchronous::Full,
        readers: DEFAULT_SQLITE_READERS,
    };
    let Some((base, query)) = url.split_once('?') else {
        return Ok((url.to_owned(), params));
    };
    let bad = |msg: String| Err(sqlx::Error::Configuration(msg.into()));
    let mut rest = Vec::new();
    for kv in query.split('&').filter(|kv| !kv.is_empty()) {
        match kv.split_once('=') {
            Some(("synchronous", v)) => {
                params.sync = match v.to_ascii_lowercase().as_str() {
                    "full" => Synchronous::Full,
                    "normal" => Synchronous::Normal,
                    _ => {
                        return bad(format!(
                            "synchronous must be full or normal in DATABASE_URL, got {v:?}"
                        ));
                    }
                }
            }
            Some(("readers", v)) => {
                params.readers = match v.parse::<u32>() {
                    Ok(n) if n <= 64 => n,
                    _ => {
                        return bad(format!(
                            "readers must be a whole number 0..64 in DATABASE_URL, got {v:?}"
                        ));
                    }
                }
            }
            _ => rest.push(kv),
        }
    }
    let url = if rest.is_empty() {
        base.to_owned()
    } else {
        format!("{base}?{}", rest.join("&"))
    };
    Ok((url, params))
}

/// Per-connection SQLite settings. busy_timeout: a reader that meets a
/// checkpoint waits instead of failing; synchronous: see [`Synchronous`].
fn sqlite_pragmas(
    conn: &mut sqlx::AnyConnection,
    sync: Synchronous,
) -> futures_core_box::BoxFuture<'_, Result<(), sqlx::Error>> {
    let sql = match sync {
        Synchronous::Full => {
            "PRAGMA busy_timeout = 5000; PRAGMA foreign_keys = ON; PRAGMA synchronous = FULL;"
        }
        Synchronous::Normal => {
            "PRAGMA busy_timeout = 5000; PRAGMA foreign_keys = ON; PRAGMA synchronous = NORMAL;"
        }
    };
    Box::pin(async move {
        conn.execute(sql).await?;
        Ok(())
    })
}

/// A boxed future without pulling in the `futures` crate.
mod futures_core_box {
    /// Same shape as `futures::future::BoxFuture`.
    pub type BoxFuture<'a, T> = std::pin::Pin<Box<dyn std::future::Future<Output = T> + Send + 'a>>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transient_codes_of_both_databases_are_told_from_the_rest() {
        for code in [
            "40001", "40P01", "53300", "57P01", "08006", "08001", "5", "6", "517", "261",
        ] {
            assert!(transient_code(code), "{code}");
        }
        // Unique and check violations, a syntax error; SQLite CONSTRAINT (19,
        // and its extended 2067), READONLY (8).
        for code in ["23505", "23514", "42601", "19", "2067", "8"] {
            assert!(!transient_code(code), "{code}");
        }
        assert!(matches!(
            StoreError::classify(sqlx::Error::PoolTimedOut),
            StoreError::Busy(_)
        ));
        assert!(matches!(
            StoreError::classify(sqlx::Error::RowNotFound),
            StoreError::Db(_)
        ));
    }

    #[tokio::test]
    async fn a_locked_sqlite_database_is_busy_not_broken() {
        use sqlx::Connection;
        sqlx::any::install_default_drivers();
        let dir = tempfile::tempdir().unwrap();
        let url = format!("sqlite://{}?mode=rwc", dir.path().join("b.db").display());
        let mut holder = sqlx::AnyConnection::connect(&url).await.unwrap();
        let mut other = sqlx::AnyConnection::connect(&url).await.unwrap();
        sqlx::query("PRAGMA busy_timeout = 0")
            .execute(&mut other)
            .await
            .unwrap();
        sqlx::query("BEGIN IMMEDIATE")
            .execute(&mut holder)
            .await
            .unwrap();
        let e = sqlx::query("BEGIN IMMEDIATE")
            .execute(&mut other)
            .await
            .unwrap_err();
        assert!(matches!(StoreError::classify(e), StoreError::Busy(_)));
    }

    #[test]
    fn fleetds_parameters_are_taken_off_the_url_with_their_defaults() {
        fn sync(url: &str) -> Result<(String, Synchronous), sqlx::Error> {
            take_sqlite_params(url).map(|(u, p)| (u, p.sync))
        }
        let (url, s) = sync("sqlite://a.db").unwrap();
        assert_eq!((url.as_str(), s), ("sqlite://a.db", Synchronous::Full));
        let (url, s) = sync("sqlite://a.db?synchronous=normal&mode=rwc").unwrap();
        assert_eq!(
            (url.as_str(), s),
            ("sqlite://a.db?mode=rwc", Synchronous::Normal)
        );
        let (url, s) = sync("sqlite://a.db?synchronous=FULL").unwrap();
        assert_eq!((url.as_str(), s), ("sqlite://a.db", Synchronous::Full));
        assert!(sync("sqlite://a.db?synchronous=off").is_err());
        fn readers(url: &str) -> Result<(String, u32), sqlx::Error> {
            take_sqlite_params(url).map(|(u, p)| (u, p.readers))
        }
        assert_eq!(readers("sqlite://a.db").unwrap().1, DEFAULT_SQLITE_READERS);
        let (url, n) = readers("sqlite://a.db?readers=0&synchronous=normal").unwrap();
        assert_eq!((url.as_str(), n), ("sqlite://a.db", 0));
        for bad in ["-1", "65", "two", ""] {
            let e = readers(&format!("sqlite://a.db?readers={bad}")).unwrap_err();
            assert!(e.to_string().contains("readers must be"), "{bad}: {e}");
        }
    }

    /// The setting reaches both pools' connections (2 = FULL, 1 = NORMAL).
    #[tokio::test]
    async fn sqlite_connections_run_with_the_synchronous_asked_for() {
        let dir = tempfile::tempdir().unwrap();
        for (query, want) in [("", 2i64), ("?synchronous=normal", 1)] {
            let url = format!("sqlite://{}{query}", dir.path().join("s.db").display());
            let store = Store::connect(&url).await.unwrap();
            for pool in [&store.write, &store.read] {
                let (got,): (i64,) = sqlx::query_as("PRAGMA synchronous")
                    .fetch_one(pool)
                    .await
                    .unwrap();
                assert_eq!(got, want, "{url}");
            }
        }
    }
}
