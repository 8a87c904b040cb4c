//! The fleetd the simulation drives: by default an in-process fleetd on a
//! temporary SQLite file with a manual clock, served over real HTTP on
//! loopback; or an external one (`--server URL --operator-token T`), which
//! must run with `CLOCK=manual` so simulated time can be driven.

use super::link::SIM_START;
use anyhow::{Context, Result};
use fleetd::auth::{Role, create_token};
use fleetd::config::Config;
use fleetd::db::Store;
use std::collections::HashMap;
use tokio::sync::oneshot;

/// A running fleetd the simulation talks to.
#[derive(Debug)]
pub struct Server {
    /// Base URL.
    pub base_url: String,
    /// An operator token.
    pub operator_token: String,
    stop: Option<oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
    _dir: Option<tempfile::TempDir>,
}

impl Server {
    /// Start fleetd in-process on a temporary SQLite database.
    pub async fn in_process(extra_env: &[(&str, &str)]) -> Result<Self> {
        let dir = tempfile::tempdir().context("temporary directory for the fleet database")?;
        // A throw-away database: durable across a crash of fleetd, not a power
        // loss (fleetd's `synchronous=normal`), which saves a log sync per commit.
        // Reads on the writer's connection (`readers=0`): fleetd shares the event
        // loop's core, so separate readers would only re-read the pages every
        // write invalidates in their caches (fleetd's `db::SqliteParams`).
        let db_url = format!(
            "sqlite://{}?synchronous=normal&readers=0",
            dir.path().join("fleet.db").display()
        );
        let mut env: HashMap<String, String> = [
            ("DATABASE_URL", db_url.as_str()),
            ("BIND", "127.0.0.1:0"),
            ("CLOCK", "manual"),
            ("CLOCK_START", SIM_START),
            // A simulated rental whose lock is late by hours of simulated
            // time is a real lost contact; in real seconds the sweep is rare.
            ("SWEEP_INTERVAL_S", "3600"),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
        for (k, v) in extra_env {
            env.insert(k.to_string(), v.to_string());
        }
        let config =
            Config::from_lookup(|k| env.get(k).cloned()).map_err(|e| anyhow::anyhow!("{e}"))?;
        let store = Store::connect(&config.database_url)
            .await
            .context("opening the SQLite database")?;
        store.migrate().await.context("migrating")?;
        let operator = create_token(&store, Role::Operator, None, None, None)
            .await
            .context("creating the operator token")?;
        let listener = tokio::net::TcpListener::bind(config.bind).await?;
        let addr = listener.local_addr()?;
        let mut config = config;
        config.bind = addr;
        let state = fleetd::AppState::new(store, config);
        let (tx, rx) = oneshot::channel::<()>();
        let task = tokio::spawn(fleetd::run(listener, state, async move {
            let _ = rx.await;
        }));
        Ok(Self {
            base_url: format!("http://{addr}"),
            operator_token: operator.token,
            stop: Some(tx),
            task: Some(task),
            _dir: Some(dir),
        })
    }

    /// An external fleetd.
    pub fn external(base_url: &str, operator_token: &str) -> Self {
        Self {
            base_url: base_url.trim_end_matches('/').to_string(),
            operator_token: operator_token.to_string(),
            stop: None,
            task: None,
            _dir: None,
        }
    }

    /// Stop an in-process server (no-op for an external one).
    pub async fn shutdown(mut self) -> Result<()> {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(task) = self.task.take() {
            task.await.context("fleetd task")??;
        }
        Ok(())
    }
}
