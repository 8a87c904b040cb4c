//! A series-hybrid bike through a real fleetd over HTTP: registered as
//! `series`, reserved and unlocked by a rider, the bike decodes its series
//! set-point, rides it with π_s and reports the lock without ψ; fleetd
//! completes the rental, takes the bike's SoC and leaves the rider's profile
//! alone. The two sides were written to one protocol (docs/FLEETD.md,
//! "Series-hybrid bikes"); this is the test that they meet.

use bike_agent::client::{BikeType, FleetClient};
use bike_agent::outbox::Outbox;
use bike_agent::series_bike::SimulatedSeriesBike;
use bike_agent::session::{Assist, Session};
use ems_core::rider::RiderType;
use ems_core::series::SeriesParams;
use ems_core::series::ride::SeriesRideConfig;
use ems_core::series::setpoint::SeriesSetpoint;
use reqwest::Method;
use serde_json::{Value, json};

use crate::agent_crash::{call, start_fleetd};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_series_bike_rides_its_own_setpoint_through_fleetd() {
    let f = start_fleetd().await;
    let post = Method::POST;
    let op = f.operator.clone();
    call(
        post.clone(),
        &f.base,
        &op,
        "/v1/bikes",
        json!({"id": "s1", "soc": 0.6, "lat": 45.46, "lon": 9.19, "bike_type": "series"}),
    )
    .await;
    call(
        post.clone(),
        &f.base,
        &op,
        "/v1/riders",
        json!({"id": "r1", "rider_type": "fit"}),
    )
    .await;
    let token = |body: Value| {
        let (base, op) = (f.base.clone(), op.clone());
        async move {
            call(Method::POST, &base, &op, "/v1/tokens", body).await["token"]
                .as_str()
                .unwrap()
                .to_string()
        }
    };
    let bike_token = token(json!({"role": "bike", "bike_id": "s1"})).await;
    let rider_token = token(json!({"role": "rider", "rider_id": "r1"})).await;
    let profile_before = call(
        Method::GET,
        &f.base,
        &op,
        "/v1/riders/r1/profile",
        Value::Null,
    )
    .await;
    let rental = call(
        post.clone(),
        &f.base,
        &rider_token,
        "/v1/reservations",
        json!({"bike_id": "s1"}),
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
    let mut bike = Session {
        client: FleetClient::new(&f.base, "s1", &bike_token),
        outbox: Outbox::open(dir.path().join("s1.outbox")).unwrap(),
        bike: SimulatedSeriesBike::new(SeriesParams::default(), 0.6).unwrap(),
        lat: 45.47,
        lon: 9.2,
    };
    let polled = bike.client.poll_commands(0.0).await.unwrap();
    let cmd = polled
        .iter()
        .find(|c| c.rental_id == rental_id)
        .expect("the unlock command");
    assert_eq!(cmd.bike_type, BikeType::Series);
    // A parallel bike would refuse it; this one decodes its own form.
    assert!(
        cmd.decode_for::<ems_core::ems::RideSetpoint>(BikeType::Parallel)
            .is_err()
    );
    let cmd = cmd.decode_for::<SeriesSetpoint>(BikeType::Series).unwrap();
    cmd.setpoint.validate().unwrap();
    bike.client.ack_unlocked(&rental_id).await.unwrap();

    let mut ride = SeriesRideConfig::new(RiderType::Fit, 600.0, 3);
    ride.soc_start = 0.6;
    let outcome = bike.ride(&cmd.setpoint, ride, Assist::Ems).unwrap();
    let target = outcome.soc_target.expect("π_s rode");
    // π_s ends near its target; the ride may be shorter or longer than the
    // set-point expected (its reference is held at the target beyond d̂).
    assert!(
        (outcome.ride.soc_end - target).abs() < 0.02,
        "ended {} target {target}",
        outcome.ride.soc_end
    );
    let ended_at = bike
        .client
        .server_now()
        .to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
    let report = bike.lock_report(&outcome, &ended_at);
    assert!(report.psi.is_none());
    assert!(bike.queue_lock(&rental_id, &report).unwrap());
    assert_eq!(bike.flush_outbox().await.unwrap().delivered, 1);

    let done = call(
        Method::GET,
        &f.base,
        &op,
        &format!("/v1/rentals/{rental_id}"),
        Value::Null,
    )
    .await;
    assert_eq!(done["state"], "completed", "{done}");
    let b = call(Method::GET, &f.base, &op, "/v1/bikes/s1", Value::Null).await;
    assert_eq!(b["bike_type"], "series", "{b}");
    let soc = b["soc"].as_f64().unwrap();
    assert!((soc - outcome.ride.soc_end).abs() < 1e-9, "{b}");
    let profile_after = call(
        Method::GET,
        &f.base,
        &op,
        "/v1/riders/r1/profile",
        Value::Null,
    )
    .await;
    assert_eq!(
        profile_after, profile_before,
        "a series ride leaves ψ alone"
    );
    let _ = f.stop.map(|tx| tx.send(()));
}
