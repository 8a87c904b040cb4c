//! The series-hybrid (chainless) bike as fleetd's second vehicle type:
//! registration, the `SeriesSetpoint` at reservation (with and without a
//! route), the unlock command's `bike_type`, the lock report without ψ (and
//! the profile it leaves alone), per-type capacities and GBFS.

use ems_core::ems::profile::Profile;
use ems_core::fleet::{BikeCorrection, FleetStats};
use ems_core::params::BikeParams;
use ems_core::series::SeriesParams;
use ems_core::series::setpoint::SeriesSetpoint;
use std::sync::Arc;

use fleetd::db::{NewRental, RentalRow, ReserveRead, Reserved};
use fleetd::domain::rental::Route;
use fleetd::domain::setpoint::{ReservationSetpoint, precomputed_or, series_route};
use fleetd::http::rentals::precompute_series;
use reqwest::StatusCode;
use serde_json::{Value, json};

use super::common::{Db, Server, lock_report};
use super::openapi::{spec, valid};
use crate::on_both;

/// Register a series bike; returns (id, token).
async fn series_bike(s: &Server, id: &str, soc: f64) -> (String, String) {
    let (st, v) = s
        .post(
            "/v1/bikes",
            Some(&s.op),
            json!({"id": id, "bike_type": "series", "soc": soc, "lat": 45.07, "lon": 7.68}),
        )
        .await;
    assert_eq!(st, StatusCode::CREATED, "{v}");
    assert_eq!(v["bike"]["bike_type"], "series", "{v}");
    (
        v["bike"]["id"].as_str().unwrap().to_owned(),
        v["token"].as_str().unwrap().to_owned(),
    )
}

/// The per-bike goal fleetd should give a series bike at `soc` with the
/// default fleet statistics (fewer rentals than `STATS_MIN_RENTALS`), from
/// ems-core directly: E = Q_b·v_oc(0.5).
fn expected_goal_w(soc: f64) -> f64 {
    let p = SeriesParams::default();
    let stats = FleetStats {
        idle_load_w: BikeParams::default().loads.idle_w,
        ..FleetStats::default()
    };
    let correction = BikeCorrection {
        gain: fleetd::config::Config::default().soc_correction_gain,
        ..BikeCorrection::default()
    };
    correction
        .apply(&stats, soc, p.capacity_ah * p.ocv_v(0.5))
        .unwrap()
        .power_goal_w
}

/// ΔSoC = −goal·T̂/(Q_b·v_oc), v_oc at the bike's SoC (the protocol's check).
fn expected_soc_change(soc: f64, duration_s: f64) -> f64 {
    let p = SeriesParams::default();
    -expected_goal_w(soc) * duration_s / (p.capacity_c() * p.ocv_v(soc))
}

fn decode(v: &Value) -> SeriesSetpoint {
    let sp: SeriesSetpoint = serde_json::from_value(v.clone())
        .unwrap_or_else(|e| panic!("not a SeriesSetpoint ({e}): {v}"));
    sp.validate().unwrap();
    sp
}

fn assert_soc_change(sp: &SeriesSetpoint, soc: f64) {
    let want = expected_soc_change(soc, sp.expected_duration_s);
    assert!(want.abs() > 1e-4, "a goal worth testing: {want}");
    assert!(
        (sp.soc_change() - want).abs() <= 0.02 * want.abs() + 1e-5,
        "ΔSoC {} vs −goal·T̂/(Q_b·v_oc) {want}",
        sp.soc_change()
    );
}

async fn profile(s: &Server, rider_tok: &str) -> Value {
    let (st, p) = s.get("/v1/riders/me/profile", Some(rider_tok)).await;
    assert_eq!(st, StatusCode::OK, "{p}");
    p
}

async fn lock(s: &Server, id: &str, tok: &str, body: &Value) -> (StatusCode, Value) {
    s.post(&format!("/v1/rentals/{id}/lock"), Some(tok), body.clone())
        .await
}

/// A series report: no ψ, and 200 Wh drawn (beyond the parallel battery's
/// 160 Wh, within the series one's 395 Wh).
fn series_report(soc: f64) -> Value {
    let mut r = lock_report(soc, "2026-06-01T08:25:00Z");
    r.as_object_mut().unwrap().remove("psi");
    r["energy"] = json!({"charged_wh": -200.0, "assist_wh": 250.0});
    r
}

async fn a_series_ride_runs_end_to_end(db: Db) {
    let s = Server::start(db).await;
    let spec = spec();
    // Registration: series is a type; anything else is refused.
    let (st, v) = s
        .post(
            "/v1/bikes",
            Some(&s.op),
            json!({"bike_type": "tandem", "soc": 0.5, "lat": 45.0, "lon": 7.0}),
        )
        .await;
    assert_eq!(
        (st, v["code"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("invalid"))
    );
    assert!(v["detail"].as_str().unwrap().contains("bike_type"), "{v}");
    let (sb, sb_tok) = series_bike(&s, "s1", 0.6).await;
    let (pb, pb_tok) = s.bike("p1", 0.6).await;
    let (_, rider_tok) = s.rider("r1").await;

    // A parallel ride first, so the rider has a stored ψ with a version. Its
    // report without ψ is refused and changes nothing.
    let ride = s.ride(&rider_tok, &pb, &pb_tok).await;
    let mut no_psi = lock_report(0.61, "2026-06-01T08:20:00Z");
    no_psi.as_object_mut().unwrap().remove("psi");
    let before = s.dump().await;
    let (st, v) = lock(&s, &ride, &pb_tok, &no_psi).await;
    assert_eq!(
        (st, v["code"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("invalid")),
        "{v}"
    );
    assert!(v["detail"].as_str().unwrap().contains("psi"), "{v}");
    assert_eq!(s.dump().await, before, "a refused report changes nothing");
    let (st, v) = lock(
        &s,
        &ride,
        &pb_tok,
        &lock_report(0.61, "2026-06-01T08:20:00Z"),
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let prof = profile(&s, &rider_tok).await;
    assert_eq!(prof["version"], 1, "{prof}");

    // Reserve the series bike without a route: a SeriesSetpoint on a flat plan
    // of T̂ = the fleet's mean ride time and d̂ = T̂ × ψ's cruise speed.
    let (st, r) = s
        .post("/v1/reservations", Some(&rider_tok), json!({"bike_id": sb}))
        .await;
    assert_eq!(st, StatusCode::CREATED, "{r}");
    assert!(valid(&spec, "Rental", &r), "the Rental schema takes {r}");
    let sp = decode(&r["setpoint"]);
    assert!(!sp.elevation_known);
    let mean_ride_s = FleetStats::default().mean_ride_s;
    assert!(
        (sp.expected_duration_s - mean_ride_s).abs() < 1e-6,
        "{sp:?}"
    );
    let psi: Profile = serde_json::from_value(prof["psi"].clone()).unwrap();
    let d_hat = mean_ride_s * psi.cruise_speed_mean_mps;
    assert!(
        (sp.expected_distance_m - d_hat).abs() < 1e-6 * d_hat,
        "d̂ {} vs T̂·v_cruise {d_hat}",
        sp.expected_distance_m
    );
    assert_soc_change(&sp, 0.6);

    // Unlock: the command carries the bike's type and the same set-point.
    let id = r["id"].as_str().unwrap().to_owned();
    let (st, v) = s.act(&id, "unlock", &rider_tok).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let (st, cmds) = s
        .get(&format!("/v1/bikes/{sb}/commands?wait_s=0"), Some(&sb_tok))
        .await;
    assert_eq!(st, StatusCode::OK, "{cmds}");
    assert!(
        valid(&spec, "Commands", &cmds),
        "the Commands schema takes {cmds}"
    );
    let cmd = &cmds["commands"][0];
    assert_eq!(cmd["bike_type"], "series", "{cmd}");
    assert_eq!(decode(&cmd["setpoint"]), sp);
    let (st, v) = s.act(&id, "unlocked", &sb_tok).await;
    assert_eq!(st, StatusCode::OK, "{v}");

    // A series report with ψ is refused, and nothing changed: still active.
    let before = s.dump().await;
    let mut with_psi = series_report(0.62);
    with_psi["psi"] = super::common::psi(20.0);
    let (st, v) = lock(&s, &id, &sb_tok, &with_psi).await;
    assert_eq!(
        (st, v["code"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("invalid")),
        "{v}"
    );
    assert!(v["detail"].as_str().unwrap().contains("psi"), "{v}");
    assert_eq!(s.dump().await, before, "a refused report changes nothing");
    let (_, got) = s.get(&format!("/v1/rentals/{id}"), Some(&rider_tok)).await;
    assert_eq!(got["state"], "active");

    // Without ψ it completes the rental and leaves the profile as it was.
    let good = series_report(0.62);
    let (st, done) = lock(&s, &id, &sb_tok, &good).await;
    assert_eq!(st, StatusCode::OK, "{done}");
    assert_eq!(done["state"], "completed");
    assert_eq!(done["receipt"]["soc_end"], 0.62);
    assert_eq!(
        profile(&s, &rider_tok).await,
        prof,
        "no EMA, no version bump"
    );

    // The same report again is applied once; a different one is a conflict.
    let after = s.dump().await;
    let (st, again) = lock(&s, &id, &sb_tok, &good).await;
    assert_eq!(st, StatusCode::OK, "{again}");
    assert_eq!(again, done);
    assert_eq!(s.dump().await, after, "a replay changes nothing");
    let (st, v) = lock(&s, &id, &sb_tok, &series_report(0.63)).await;
    assert_eq!(
        (st, v["code"].as_str()),
        (StatusCode::CONFLICT, Some("lock_report_differs")),
        "{v}"
    );
    assert_eq!(profile(&s, &rider_tok).await, prof);
    s.stop().await;
}
on_both!(a_series_ride_runs_end_to_end, a_series_ride_runs_end_to_end);

/// A 3 km route climbing 60 m over its first 2 km, then flat.
fn hilly_route() -> Value {
    json!({
        "distance_m": 3000.0,
        "expected_duration_s": 720.0,
        "elevation": [
            {"s_m": 0.0, "z_m": 200.0},
            {"s_m": 1000.0, "z_m": 230.0},
            {"s_m": 2000.0, "z_m": 260.0},
            {"s_m": 3000.0, "z_m": 260.0}
        ]
    })
}

async fn a_routed_series_reservation_plans_on_the_grades(db: Db) {
    let s = Server::start(db).await;
    let (sb, _) = series_bike(&s, "s1", 0.5).await;
    let (_, rider_tok) = s.rider("r1").await;

    // A grade the route reader refuses (45°, over its 0.35) is a 422 naming
    // it, and reserves nothing (ems-core's own 0.5 rad bound lies beyond).
    let before = s.dump().await;
    let steep = json!({
        "distance_m": 200.0,
        "expected_duration_s": 120.0,
        "elevation": [{"s_m": 0.0, "z_m": 0.0}, {"s_m": 100.0, "z_m": 100.0}, {"s_m": 200.0, "z_m": 100.0}]
    });
    let (st, v) = s
        .post(
            "/v1/reservations",
            Some(&rider_tok),
            json!({"bike_id": sb, "route": steep}),
        )
        .await;
    assert_eq!(
        (st, v["code"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("invalid")),
        "{v}"
    );
    assert!(v["detail"].as_str().unwrap().contains("grade"), "{v}");
    assert_eq!(s.dump().await, before);
    // The planner's distance limit holds for series bikes too.
    let long = json!({
        "distance_m": 6000.0,
        "expected_duration_s": 1200.0,
        "elevation": [{"s_m": 0.0, "z_m": 0.0}, {"s_m": 6000.0, "z_m": 10.0}]
    });
    let (st, v) = s
        .post(
            "/v1/reservations",
            Some(&rider_tok),
            json!({"bike_id": sb, "route": long}),
        )
        .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert!(
        v["detail"]
            .as_str()
            .unwrap()
            .contains("PLAN_MAX_DISTANCE_M"),
        "{v}"
    );

    let (st, r) = s
        .post(
            "/v1/reservations",
            Some(&rider_tok),
            json!({"bike_id": sb, "route": hilly_route()}),
        )
        .await;
    assert_eq!(st, StatusCode::CREATED, "{r}");
    let sp = decode(&r["setpoint"]);
    assert!(sp.elevation_known, "{sp:?}");
    assert!((sp.expected_distance_m - 3000.0).abs() < 1e-6, "{sp:?}");
    assert!((sp.expected_duration_s - 720.0).abs() < 1.0, "{sp:?}");
    assert_soc_change(&sp, 0.5);
    s.stop().await;
}
on_both!(
    a_routed_series_reservation_plans_on_the_grades,
    a_routed_series_reservation_plans_on_the_grades
);

/// Reserve `bike` for `rider` through the store, with `setpoint` as the
/// set-point of the transaction's read (what the handler's closure does).
async fn reserve_in_store(
    s: &Server,
    bike: &str,
    rider: &str,
    setpoint: impl FnOnce(ReserveRead<'_>) -> Result<String, fleetd::domain::Invalid>,
) -> RentalRow {
    let now = s.state.now_ms();
    let id = fleetd::auth::new_id("rnt");
    let request_json = json!({ "bike_id": bike }).to_string();
    let new = NewRental {
        id: &id,
        bike_id: bike,
        rider_id: rider,
        now,
        expires_at: now + 900_000,
        idempotency_key: None,
        request_json: &request_json,
        route_json: None,
    };
    match s.state.store.reserve(&new, setpoint).await.unwrap() {
        Reserved::Created(row) => row,
        Reserved::Replayed(row) => panic!("a new reservation was a replay: {row:?}"),
    }
}

/// A series bike's set-point is computed before the reservation's
/// transaction (`precompute_series`) and taken by the transaction only if it
/// reads the same bike and rider: over HTTP the rental carries exactly the
/// set-point of what the transaction read, with and without a route; the
/// reads before and inside the transaction agree (ψ's text included), so the
/// precomputed one is what is taken; and when a report moves the SoC between
/// the two, the transaction computes it again on the SoC it read.
async fn a_series_setpoint_is_computed_before_the_transaction_on_what_it_reads(db: Db) {
    let s = Server::start(db).await;
    let (sb, sb_tok) = series_bike(&s, "s1", 0.6).await;
    let (pb, pb_tok) = s.bike("p1", 0.6).await;
    let (rider, rider_tok) = s.rider("r1").await;
    // A stored ψ (after a parallel ride), so both reads have its text to agree on.
    let ride = s.ride(&rider_tok, &pb, &pb_tok).await;
    let (st, v) = lock(
        &s,
        &ride,
        &pb_tok,
        &lock_report(0.61, "2026-06-01T08:20:00Z"),
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let stored = s.state.store.rider(&rider).await.unwrap().unwrap();
    assert!(stored.psi.is_some());
    let read = |soc: f64| ReserveRead {
        soc,
        bike_type: "series",
        psi: stored.psi.as_deref(),
        rider_type: stored.rider_type.as_deref(),
    };
    let (stats, _) = s.state.fleet_stats().await.unwrap();
    let plan = |route: Option<&Value>| {
        Arc::new(ReservationSetpoint {
            bikes: s.state.bikes,
            correction: s.state.correction,
            stats,
            terrain: None,
            series_route: route.map(|r| {
                series_route(&serde_json::from_value::<Route>(r.clone()).unwrap()).unwrap()
            }),
        })
    };
    let cancel = |id: String| {
        let (s, tok) = (&s, &rider_tok);
        async move {
            let (st, v) = s.act(&id, "cancel", tok).await;
            assert_eq!(st, StatusCode::OK, "{v}");
        }
    };

    // Over HTTP: the set-point of the bike at 0.6 and this rider's ψ.
    let route = hilly_route();
    for (body, route) in [
        (json!({ "bike_id": sb }), None),
        (json!({ "bike_id": sb, "route": route }), Some(&route)),
    ] {
        let (st, r) = s
            .post("/v1/reservations", Some(&rider_tok), body.clone())
            .await;
        assert_eq!(st, StatusCode::CREATED, "{r}");
        let want: Value = serde_json::from_str(&plan(route).json(read(0.6)).unwrap()).unwrap();
        assert_eq!(r["setpoint"], want, "{body}");
        cancel(r["id"].as_str().unwrap().to_owned()).await;
    }

    // What the handler precomputes, the transaction takes: its reads agree.
    let flat = plan(None);
    let pre = precompute_series(&s.state, None, &sb, &rider, &flat)
        .await
        .unwrap()
        .expect("a free series bike gets its set-point before the transaction");
    let mut same = None;
    let row = reserve_in_store(&s, &sb, &rider, |r| {
        same = Some(pre.computed_from(&r));
        precomputed_or(Some(pre), r, |r| flat.json(r))
    })
    .await;
    assert_eq!(
        same,
        Some(true),
        "the transaction read what was precomputed on"
    );
    assert_eq!(row.setpoint_json, flat.json(read(0.6)).unwrap());
    cancel(row.id).await;

    // The race: the bike reports 0.4 after the set-point was computed on 0.6.
    let pre = precompute_series(&s.state, None, &sb, &rider, &flat)
        .await
        .unwrap()
        .unwrap();
    let (st, v) = s
        .post(
            &format!("/v1/bikes/{sb}/reports"),
            Some(&sb_tok),
            json!({"soc": 0.4, "lat": 45.07, "lon": 7.68}),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let mut same = None;
    let row = reserve_in_store(&s, &sb, &rider, |r| {
        same = Some(pre.computed_from(&r));
        precomputed_or(Some(pre), r, |r| flat.json(r))
    })
    .await;
    assert_eq!(same, Some(false));
    assert_eq!(row.soc_start, 0.4);
    assert_eq!(row.setpoint_json, flat.json(read(0.4)).unwrap());
    assert_ne!(row.setpoint_json, flat.json(read(0.6)).unwrap());
    cancel(row.id).await;

    // Nothing is precomputed for a parallel bike, nor for a bike or rider
    // that does not exist (the transaction answers those as it always did).
    for (bike, rider) in [
        (&pb, &rider),
        (&"nope".to_owned(), &rider),
        (&sb, &"nope".to_owned()),
    ] {
        assert!(
            precompute_series(&s.state, None, bike, rider, &flat)
                .await
                .unwrap()
                .is_none(),
            "{bike} {rider}"
        );
    }
    // The types read are remembered (a parallel bike's next reservation
    // skips the read), and a known series bike still gets its set-point.
    use fleetd::domain::setpoint::BikeType;
    assert_eq!(s.state.known_bike_type(&pb), Some(BikeType::Parallel));
    assert_eq!(s.state.known_bike_type(&sb), Some(BikeType::Series));
    assert_eq!(s.state.known_bike_type("nope"), None);
    assert!(
        precompute_series(&s.state, None, &pb, &rider, &flat)
            .await
            .unwrap()
            .is_none()
    );
    assert!(
        precompute_series(&s.state, None, &sb, &rider, &flat)
            .await
            .unwrap()
            .is_some()
    );
    s.stop().await;
}
on_both!(
    a_series_setpoint_is_computed_before_the_transaction_on_what_it_reads,
    a_series_setpoint_is_computed_before_the_transaction_on_what_it_reads
);

async fn capacities_follow_each_bikes_type(db: Db) {
    let s = Server::start(db).await;
    let (sb, sb_tok) = series_bike(&s, "s1", 0.6).await;
    let (pb, pb_tok) = s.bike("p1", 0.6).await;
    // Each bike idles 0.02 of its charge away.
    for (b, tok) in [(&sb, &sb_tok), (&pb, &pb_tok)] {
        let (st, v) = s
            .post(
                &format!("/v1/bikes/{b}/reports"),
                Some(tok),
                json!({"soc": 0.58, "lat": 45.07, "lon": 7.68}),
            )
            .await;
        assert_eq!(st, StatusCode::OK, "{v}");
    }
    let (st, sum) = s.get("/v1/fleet/summary", Some(&s.op)).await;
    assert_eq!(st, StatusCode::OK, "{sum}");
    let p = SeriesParams::default();
    let want =
        0.02 * (p.capacity_ah * p.ocv_v(0.5)) + 0.02 * BikeParams::default().battery.capacity_wh;
    let got = sum["energy"]["idle_drained_wh"].as_f64().unwrap();
    assert!(
        (got - want).abs() < 1e-6,
        "idle drain {got} Wh vs {want} Wh"
    );
    // The nearby list: each bike's goal with its own E (a series battery is
    // 2.5 parallel ones, so the correction below the target asks more charge:
    // −12.8 W against −9.3 W at SoC 0.58, both inside the −18 W saturation).
    let (_, r) = s.rider("r1").await;
    let (st, near) = s.get("/v1/bikes/nearby?lat=45.07&lon=7.68", Some(&r)).await;
    assert_eq!(st, StatusCode::OK, "{near}");
    let goal = |id: &str| {
        near["bikes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|b| b["bike_id"] == id)
            .unwrap()["assistance"]["power_goal_w"]
            .as_f64()
            .unwrap()
    };
    assert!((goal(&sb) - expected_goal_w(0.58)).abs() < 1e-9, "{near}");
    assert!(goal(&sb) < goal(&pb) - 1.0, "{near}");
    s.stop().await;
}
on_both!(
    capacities_follow_each_bikes_type,
    capacities_follow_each_bikes_type
);
