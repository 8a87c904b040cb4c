//! A bike agent that dies between lock and acknowledgement resends its lock
//! report from the outbox when it restarts, and the server applies it once,
//! even when the first delivery had already been applied.

use bike_agent::client::FleetClient;
use bike_agent::hal::SimulatedBike;
use bike_agent::outbox::Outbox;
use bike_agent::session::{Assist, Session};
use ems_core::params::BikeParams;
use ems_core::ride::RideConfig;
use ems_core::rider::RiderType;
use fleetd::auth::{Role, create_token};
use serde_json::{Value, json};
use std::collections::HashMap;

/// A fleetd on a temporary SQLite file, served on an ephemeral port (also
/// used by the series bike's test).
pub(crate) struct Fleetd {
    pub(crate) base: String,
    pub(crate) operator: String,
    pub(crate) stop: Option<tokio::sync::oneshot::Sender<()>>,
    _dir: tempfile::TempDir,
}

pub(crate) async fn start_fleetd() -> Fleetd {
    let dir = tempfile::tempdir().unwrap();
    let env: HashMap<&str, String> = [
        (
            "DATABASE_URL",
            format!("sqlite://{}", dir.path().join("f.db").display()),
        ),
        ("BIND", "127.0.0.1:0".to_string()),
    ]
    .into_iter()
    .collect();
    let config = fleetd::config::Config::from_lookup(|k| env.get(k).cloned()).unwrap();
    let store = fleetd::db::Store::connect(&config.database_url)
        .await
        .unwrap();
    store.migrate().await.unwrap();
    let operator = create_token(&store, Role::Operator, None, None, None)
        .await
        .unwrap()
        .token;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let state = fleetd::AppState::new(store, config);
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    tokio::spawn(fleetd::run(listener, state, async move {
        let _ = rx.await;
    }));
    Fleetd {
        base: format!("http://{addr}"),
        operator,
        stop: Some(tx),
        _dir: dir,
    }
}

pub(crate) async fn call(
    method: reqwest::Method,
    base: &str,
    token: &str,
    path: &str,
    body: Value,
) -> Value {
    let res = reqwest::Client::new()
        .request(method, format!("{base}{path}"))
        .bearer_auth(token)
        .json(&body)
        .send()
        .await
        .unwrap();
    let status = res.status();
    let v: Value = res.json().await.unwrap_or(Value::Null);
    assert!(status.is_success(), "{path}: {status} {v}");
    v
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_agent_killed_between_lock_and_acknowledgement_resends_and_is_applied_once() {
    let f = start_fleetd().await;
    let post = reqwest::Method::POST;
    call(
        post.clone(),
        &f.base,
        &f.operator,
        "/v1/bikes",
        json!({"id": "b1", "soc": 0.6, "lat": 45.46, "lon": 9.19}),
    )
    .await;
    call(
        post.clone(),
        &f.base,
        &f.operator,
        "/v1/riders",
        json!({"id": "r1", "rider_type": "fit"}),
    )
    .await;
    let bike_token = call(
        post.clone(),
        &f.base,
        &f.operator,
        "/v1/tokens",
        json!({"role": "bike", "bike_id": "b1"}),
    )
    .await["token"]
        .as_str()
        .unwrap()
        .to_string();
    let rider_token = call(
        post.clone(),
        &f.base,
        &f.operator,
        "/v1/tokens",
        json!({"role": "rider", "rider_id": "r1"}),
    )
    .await["token"]
        .as_str()
        .unwrap()
        .to_string();
    let rental = call(
        post.clone(),
        &f.base,
        &rider_token,
        "/v1/reservations",
        json!({"bike_id": "b1"}),
    )
    .await;
    let rental_id = rental["id"].as_str().unwrap().to_string();
    call(
        post.clone(),
        &f.base,
        &rider_token,
        &format!("/v1/rentals/{rental_id}/unlock"),
        json!({}),
    )
    .await;

    let dir = tempfile::tempdir().unwrap();
    let outbox_path = dir.path().join("b1.outbox");
    let session = |outbox: Outbox| Session {
        client: FleetClient::new(&f.base, "b1", &bike_token),
        outbox,
        bike: SimulatedBike::new(BikeParams::default(), 0.6).unwrap(),
        lat: 45.47,
        lon: 9.2,
    };

    // First life: unlock, ride, queue the report, then die before sending it.
    let mut a = session(Outbox::open(&outbox_path).unwrap());
    let cmd = a
        .client
        .commands(0.0)
        .await
        .unwrap()
        .into_iter()
        .find(|c| c.rental_id == rental_id)
        .unwrap();
    a.client.ack_unlocked(&rental_id).await.unwrap();
    let mut ride = RideConfig::new(RiderType::Fit, 180.0, 4);
    ride.rate_hz = 10.0;
    let outcome = a.ride(&cmd.setpoint, ride, Assist::Ems).unwrap();
    // fleetd runs on the system clock here: the ride ends now in its time
    // (a fixed date falls more than a day before the ride's start some day).
    let ended_at = a
        .client
        .server_now()
        .to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
    let report = a.lock_report(&cmd.setpoint, &outcome, &ended_at);
    assert!(a.queue_lock(&rental_id, &report).unwrap());
    drop(a);
    let snapshot = dir.path().join("snapshot.outbox");
    std::fs::copy(&outbox_path, &snapshot).unwrap();

    // Second life: the outbox still holds the report; it is delivered.
    let mut b = session(Outbox::open(&outbox_path).unwrap());
    assert_eq!(b.outbox.len(), 1);
    assert_eq!(b.flush_outbox().await.unwrap().delivered, 1);
    assert!(b.outbox.is_empty());
    drop(b);
    assert!(
        Outbox::open(&outbox_path).unwrap().is_empty(),
        "the acknowledgement is durable"
    );

    // A crash after the server applied it but before the ack reached the
    // disk: the old outbox resends; the server answers as before, changes nothing.
    let mut c = session(Outbox::open(&snapshot).unwrap());
    assert_eq!(c.flush_outbox().await.unwrap().delivered, 1);

    let get = reqwest::Method::GET;
    let done = call(
        get.clone(),
        &f.base,
        &f.operator,
        &format!("/v1/rentals/{rental_id}"),
        Value::Null,
    )
    .await;
    assert_eq!(done["state"], "completed");
    let profile = call(
        get,
        &f.base,
        &f.operator,
        "/v1/riders/r1/profile",
        Value::Null,
    )
    .await;
    assert_eq!(profile["ride_count"], 1, "{profile}");
    let _ = f.stop.map(|tx| tx.send(()));
}
