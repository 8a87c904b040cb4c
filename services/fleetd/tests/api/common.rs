//! The test harness: start fleetd on SQLite or PostgreSQL, talk to it.

use std::sync::Arc;

use chrono::{DateTime, Utc};
use fleetd::AppState;
use fleetd::clock::ManualClock;
use fleetd::config::Config;
use fleetd::db::Store;
use reqwest::{Method, StatusCode};
use serde_json::{Value, json};
use sqlx::Connection;

/// Which database a test runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Db {
    /// A temporary SQLite file.
    Sqlite,
    /// A temporary SQLite file, reads on the writer's connection (`readers=0`,
    /// fleet-sim's setting).
    SqliteOneConnection,
    /// A fresh PostgreSQL database.
    Postgres,
}

/// Run a test body on both databases (and SQLite with its reads on the
/// writer's connection), as three test functions.
#[macro_export]
macro_rules! on_both {
    ($name:ident, $body:ident) => {
        mod $name {
            #[tokio::test(flavor = "multi_thread", worker_threads = 4)]
            async fn sqlite() {
                super::$body($crate::api::common::Db::Sqlite).await
            }
            #[tokio::test(flavor = "multi_thread", worker_threads = 4)]
            async fn postgres() {
                super::$body($crate::api::common::Db::Postgres).await
            }
            #[tokio::test(flavor = "multi_thread", worker_threads = 4)]
            async fn sqlite_one_connection() {
                super::$body($crate::api::common::Db::SqliteOneConnection).await
            }
        }
    };
}

/// The admin URL of the test PostgreSQL.
pub fn pg_url() -> String {
    std::env::var("DATABASE_URL_PG")
        .unwrap_or_else(|_| "postgres://postgres@127.0.0.1:5432/test".into())
}

/// A database for one test, removed when dropped (SQLite) or by [`TestDb::drop_db`].
#[derive(Debug)]
pub struct TestDb {
    /// URL fleetd connects to.
    pub url: String,
    pg_name: Option<String>,
    _dir: Option<tempfile::TempDir>,
}

impl TestDb {
    /// A fresh database.
    pub async fn new(db: Db) -> Self {
        match db {
            Db::Sqlite | Db::SqliteOneConnection => {
                let dir = tempfile::tempdir().unwrap();
                let mut url = format!("sqlite://{}", dir.path().join("fleetd.db").display());
                if db == Db::SqliteOneConnection {
                    url.push_str("?readers=0");
                }
                Self {
                    url,
                    pg_name: None,
                    _dir: Some(dir),
                }
            }
            Db::Postgres => {
                let admin = pg_url();
                let name = format!("fleetd_t_{}", uuid::Uuid::new_v4().simple());
                let mut c = sqlx::PgConnection::connect(&admin)
                    .await
                    .expect("PostgreSQL at DATABASE_URL_PG must be reachable");
                sqlx::query(&format!("CREATE DATABASE {name}"))
                    .execute(&mut c)
                    .await
                    .unwrap();
                c.close().await.ok();
                let base = admin
                    .rsplit_once('/')
                    .map(|x| x.0)
                    .unwrap_or(&admin)
                    .to_owned();
                Self {
                    url: format!("{base}/{name}"),
                    pg_name: Some(name),
                    _dir: None,
                }
            }
        }
    }

    /// Drop a PostgreSQL database (SQLite files go with the temp dir).
    pub async fn drop_db(&self) {
        if let Some(name) = &self.pg_name {
            if let Ok(mut c) = sqlx::PgConnection::connect(&pg_url()).await {
                let _ = sqlx::query(&format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
                    .execute(&mut c)
                    .await;
                c.close().await.ok();
            }
        }
    }
}

/// A running fleetd with an operator token and a client.
#[derive(Debug)]
pub struct Server {
    /// `http://127.0.0.1:PORT`.
    pub base: String,
    /// HTTP client.
    pub http: reqwest::Client,
    /// The server's state (store, clock).
    pub state: AppState,
    /// Operator token.
    pub op: String,
    /// The manual clock (tests may also drive it in-process).
    #[allow(dead_code)]
    pub clock: Arc<ManualClock>,
    db: TestDb,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
}

/// Start time of every test's manual clock.
pub fn t0() -> DateTime<Utc> {
    DateTime::parse_from_rfc3339("2026-06-01T08:00:00Z")
        .unwrap()
        .to_utc()
}

impl Server {
    /// Start with default configuration on a manual clock.
    pub async fn start(db: Db) -> Self {
        Self::start_with(db, |_| {}).await
    }

    /// Start with a tweaked configuration.
    pub async fn start_with(db: Db, tweak: impl FnOnce(&mut Config)) -> Self {
        let _ = tracing_subscriber::fmt()
            .with_env_filter(tracing_subscriber::EnvFilter::new("warn,fleetd=info"))
            .with_test_writer()
            .try_init();
        let db = TestDb::new(db).await;
        let store = Store::connect(&db.url).await.unwrap();
        store.migrate().await.unwrap();
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let mut config = Config::default();
        config.database_url = db.url.clone();
        config.bind = addr;
        config.public_url = Some(format!("http://{addr}"));
        config.clock = fleetd::config::ClockMode::Manual(t0());
        tweak(&mut config);
        let clock = Arc::new(ManualClock::new(t0()));
        let state = AppState::with_clock(store.clone(), config, clock.clone());
        let op = fleetd::auth::create_token(&store, fleetd::auth::Role::Operator, None, None, None)
            .await
            .unwrap()
            .token;
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(fleetd::run(listener, state.clone(), async move {
            let _ = rx.await;
        }));
        Self {
            base: format!("http://{addr}"),
            http: reqwest::Client::new(),
            state,
            op,
            clock,
            db,
            stop: Some(tx),
            task: Some(task),
        }
    }

    /// The URL of the server's database, for tests that must hold a lock of
    /// their own in it.
    #[allow(dead_code)]
    pub fn db_url(&self) -> &str {
        &self.db.url
    }

    /// Shut down gracefully and drop the database.
    pub async fn stop(mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(t) = self.task.take() {
            t.await.unwrap().unwrap();
        }
        self.state.store.close().await;
        self.db.drop_db().await;
    }

    /// Send a request; returns status, content type and JSON body (Null when not JSON).
    pub async fn call(
        &self,
        method: Method,
        path: &str,
        token: Option<&str>,
        body: Option<Value>,
    ) -> (StatusCode, Value) {
        let (s, _, v) = self.call_full(method, path, token, body).await;
        (s, v)
    }

    /// As [`Server::call`], with the content type.
    pub async fn call_full(
        &self,
        method: Method,
        path: &str,
        token: Option<&str>,
        body: Option<Value>,
    ) -> (StatusCode, String, Value) {
        let mut req = self.http.request(method, format!("{}{}", self.base, path));
        if let Some(t) = token {
            req = req.bearer_auth(t);
        }
        if let Some(b) = body {
            req = req.json(&b);
        }
        let (status, ct, text) = read(req.send().await.unwrap()).await;
        (
            status,
            ct,
            serde_json::from_str(&text).unwrap_or(Value::Null),
        )
    }

    /// GET.
    pub async fn get(&self, path: &str, token: Option<&str>) -> (StatusCode, Value) {
        self.call(Method::GET, path, token, None).await
    }

    /// GET a text answer (`/metrics`, the dashboard's HTML): status, content
    /// type and the body as it came.
    pub async fn text(&self, path: &str, token: Option<&str>) -> (StatusCode, String, String) {
        let mut req = self.http.get(format!("{}{path}", self.base));
        if let Some(t) = token {
            req = req.bearer_auth(t);
        }
        read(req.send().await.unwrap()).await
    }

    /// POST JSON.
    pub async fn post(&self, path: &str, token: Option<&str>, body: Value) -> (StatusCode, Value) {
        self.call(Method::POST, path, token, Some(body)).await
    }

    /// POST JSON as the operator with an `Idempotency-Key`.
    pub async fn post_keyed(&self, path: &str, key: &str, body: Value) -> (StatusCode, Value) {
        let res = self
            .http
            .post(format!("{}{path}", self.base))
            .bearer_auth(&self.op)
            .header("idempotency-key", key)
            .json(&body)
            .send()
            .await
            .unwrap();
        let st = res.status();
        (st, res.json::<Value>().await.unwrap())
    }

    /// Register a bike; returns (id, token).
    pub async fn bike(&self, id: &str, soc: f64) -> (String, String) {
        let (s, v) = self
            .post(
                "/v1/bikes",
                Some(&self.op),
                json!({"id": id, "soc": soc, "lat": 45.07, "lon": 7.68}),
            )
            .await;
        assert_eq!(s, StatusCode::CREATED, "{v}");
        (
            v["bike"]["id"].as_str().unwrap().to_owned(),
            v["token"].as_str().unwrap().to_owned(),
        )
    }

    /// Register a rider; returns (id, token).
    pub async fn rider(&self, id: &str) -> (String, String) {
        let (s, v) = self
            .post("/v1/riders", Some(&self.op), json!({"id": id, "name": id}))
            .await;
        assert_eq!(s, StatusCode::CREATED, "{v}");
        (
            v["rider"]["id"].as_str().unwrap().to_owned(),
            v["token"].as_str().unwrap().to_owned(),
        )
    }

    /// Reserve; returns the rental.
    pub async fn reserve(&self, rider_token: &str, bike: &str) -> Value {
        let (s, v) = self
            .post(
                "/v1/reservations",
                Some(rider_token),
                json!({"bike_id": bike}),
            )
            .await;
        assert_eq!(s, StatusCode::CREATED, "{v}");
        v
    }

    /// Reserve, unlock and acknowledge: an active rental id.
    pub async fn ride(&self, rider_token: &str, bike: &str, bike_token: &str) -> String {
        let r = self.reserve(rider_token, bike).await;
        let id = r["id"].as_str().unwrap().to_owned();
        let (s, v) = self.act(&id, "unlock", rider_token).await;
        assert_eq!(s, StatusCode::OK, "{v}");
        let (s, v) = self.act(&id, "unlocked", bike_token).await;
        assert_eq!(s, StatusCode::OK, "{v}");
        assert_eq!(v["state"], "active");
        id
    }

    /// `POST /v1/rentals/{id}/{action}` with an empty body (unlock, unlocked,
    /// cancel, close) as the holder of `token`.
    pub async fn act(&self, id: &str, action: &str, token: &str) -> (StatusCode, Value) {
        self.post(
            &format!("/v1/rentals/{id}/{action}"),
            Some(token),
            json!({}),
        )
        .await
    }

    /// Move the manual clock forward.
    pub async fn advance(&self, seconds: f64) {
        let (s, v) = self
            .call(
                Method::PUT,
                "/v1/clock",
                Some(&self.op),
                Some(json!({"advance_s": seconds})),
            )
            .await;
        assert_eq!(s, StatusCode::OK, "{v}");
    }

    /// Every table, for before/after comparisons.
    pub async fn dump(&self) -> Value {
        self.state.store.dump().await.unwrap()
    }
}

/// Status, content type and body text of an answer.
async fn read(res: reqwest::Response) -> (StatusCode, String, String) {
    let status = res.status();
    let ct = res
        .headers()
        .get("content-type")
        .map(|v| v.to_str().unwrap().to_owned())
        .unwrap_or_default();
    (status, ct, res.text().await.unwrap())
}

/// A valid ψ.
pub fn psi(alpha_start_w: f64) -> Value {
    json!({
        "version": 1,
        "cruise_speed_mean_mps": 5.2,
        "cruise_speed_var_m2ps2": 0.8,
        "cruise_fraction": 0.55,
        "cruise_efficiency": 1.3,
        "alpha_start_w": alpha_start_w,
        "alpha_uphill_w": 12.0,
        "beta_braking_w": -4.0,
        "beta_downhill_w": -2.5
    })
}

/// A valid lock report.
pub fn lock_report(soc: f64, ended_at: &str) -> Value {
    json!({
        "psi": psi(20.0),
        "soc": soc,
        "duration_s": 1200.0,
        "distance_m": 5400.0,
        "lat": 45.071,
        "lon": 7.685,
        "ended_at": ended_at,
        "energy": {"charged_wh": 2.3, "assist_wh": 11.5}
    })
}
