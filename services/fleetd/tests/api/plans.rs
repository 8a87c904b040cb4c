//! `POST /v1/plans` over real HTTP: ems-core's planner behind fleetd's roles,
//! bounds and problem+json. Profiles stay short (100–150 m): the planner takes
//! about a second per kilometre today.

use reqwest::StatusCode;
use serde_json::{Value, json};

use super::common::{Db, Server};

/// 150 m with a 3 m rise, as points.
fn points() -> Value {
    json!([{"s_m": 0.0, "z_m": 100.0}, {"s_m": 75.0, "z_m": 101.5}, {"s_m": 150.0, "z_m": 103.0}])
}

/// About 150 m north with elevations, as GPX.
fn gpx(ele: [&str; 3]) -> String {
    format!(
        r#"<?xml version="1.0"?><gpx version="1.1" creator="t"><trk><trkseg>
<trkpt lat="45.00000" lon="7.0"><ele>{}</ele></trkpt>
<trkpt lat="45.00070" lon="7.0"><ele>{}</ele></trkpt>
<trkpt lat="45.00140" lon="7.0"><ele>{}</ele></trkpt>
</trkseg></trk></gpx>"#,
        ele[0], ele[1], ele[2]
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn riders_and_operators_get_ems_core_plans_and_bad_routes_get_a_clear_422() {
    let s = Server::start_with(Db::Sqlite, |c| {
        c.plan_max_distance_m = 1000.0;
        c.max_body_bytes = 16 * 1024;
    })
    .await;
    let (_, rider_tok) = s.rider("pia").await;
    let (_, bike_tok) = s.bike("b1", 0.5).await;

    // A rider plans 100 m in 30 s (12 km/h) on the fleet bike, with the exact reference.
    let body = json!({"points": points(), "duration_s": 30.0, "min_avg_speed_kmh": 12.0,
                      "bike": "fleet", "exact": true});
    let (st, v) = s.post("/v1/plans", Some(&rider_tok), body.clone()).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let direct = ems_core::plan::plan(
        &serde_json::from_value(body).unwrap(),
        ems_core::plan::Cancel::NEVER,
    )
    .unwrap();
    assert_eq!(
        v,
        serde_json::to_value(&direct).unwrap(),
        "the answer is ems-core's PlanReport"
    );
    assert!(v["distance_m"].as_f64().unwrap() >= 100.0 - 1e-3, "{v}");
    assert!(
        v["energy_wh"].as_f64().unwrap() > 0.0,
        "a climb from rest costs charge"
    );
    let exact = v["exact_energy_wh"].as_f64().unwrap();
    assert!(exact <= v["constant_energy_wh"].as_f64().unwrap() + 1e-9);
    assert_eq!(
        v["control"]["t_s"].as_array().unwrap().len(),
        v["speed_mps"].as_array().unwrap().len()
    );
    // An operator plans the same climb from GPX text, on the paper's bike.
    let (st, v) = s
        .post(
            "/v1/plans",
            Some(&s.op),
            json!({"gpx": gpx(["100", "101.5", "103"]), "duration_s": 30.0, "min_avg_speed_kmh": 12.0}),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["bike"], "paper");
    // Bikes may not plan; nobody anonymous either.
    let ok = json!({"points": points(), "duration_s": 30.0, "min_avg_speed_kmh": 12.0});
    let (st, _) = s.post("/v1/plans", Some(&bike_tok), ok.clone()).await;
    assert_eq!(st, StatusCode::FORBIDDEN);
    let (st, _) = s.post("/v1/plans", None, ok).await;
    assert_eq!(st, StatusCode::UNAUTHORIZED);

    // Each bad route: (body, status, a word the detail must contain).
    let bad: Vec<(Value, StatusCode, &str)> = vec![
        (
            json!({"points": [{"s_m": 0.0, "z_m": 1.0}, {"s_m": 50.0, "z_m": 1.0}, {"s_m": 50.0, "z_m": 1.0}],
                   "duration_s": 10.0, "min_avg_speed_kmh": 12.0}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "strictly increasing",
        ),
        (
            json!({"gpx": gpx(["100", "NaN", "103"]), "duration_s": 30.0, "min_avg_speed_kmh": 12.0}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "GPX",
        ),
        (
            json!({"gpx": "<gpx><trk><trkseg></trkseg></trk></gpx>", "duration_s": 30.0, "min_avg_speed_kmh": 12.0}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "profile",
        ),
        (
            json!({"points": points(), "duration_s": 120.0, "min_avg_speed_kmh": 12.0}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "needs 400.0 m",
        ),
        (
            json!({"points": points(), "duration_s": 2.0, "min_avg_speed_kmh": 200.0}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "cannot average",
        ),
        (
            json!({"points": points(), "gpx": gpx(["1", "2", "3"]), "duration_s": 30.0, "min_avg_speed_kmh": 12.0}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "not both",
        ),
        (
            json!({"duration_s": 30.0, "min_avg_speed_kmh": 12.0}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "neither",
        ),
        (
            json!({"points": points(), "duration_s": -5.0, "min_avg_speed_kmh": 12.0}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "duration_s",
        ),
        (
            json!({"points": points(), "duration_s": 600.0, "min_avg_speed_kmh": 12.0}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "PLAN_MAX_DISTANCE_M",
        ),
        // The exact optimum costs with the duration (here 700 s over the 600 s
        // default), whatever the distance: it took minutes of a core at 3 h.
        (
            json!({"points": points(), "duration_s": 700.0, "min_avg_speed_kmh": 0.5, "exact": true}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "PLAN_EXACT_MAX_DURATION_S",
        ),
        // The search runs to the route's end: a short ride on a long route
        // is refused too.
        (
            json!({"points": [{"s_m": 0.0, "z_m": 0.0}, {"s_m": 1500.0, "z_m": 0.0}],
                   "duration_s": 30.0, "min_avg_speed_kmh": 12.0}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "the route is 1500 m long",
        ),
        (
            json!({"points": points(), "duration_s": 30.0, "min_avg_speed_kmh": 12.0, "speed": 3}),
            StatusCode::BAD_REQUEST,
            "schema",
        ),
        (
            json!({"gpx": "<gpx>".repeat(4000), "duration_s": 30.0, "min_avg_speed_kmh": 12.0}),
            StatusCode::PAYLOAD_TOO_LARGE,
            "limit",
        ),
    ];
    for (body, status, word) in bad {
        let (st, ct, v) = s
            .call_full(
                reqwest::Method::POST,
                "/v1/plans",
                Some(&rider_tok),
                Some(body.clone()),
            )
            .await;
        assert_eq!(st, status, "{body}: {v}");
        assert_eq!(ct, "application/problem+json");
        let detail = v["detail"].as_str().unwrap();
        assert!(detail.contains(word), "{body}: {detail:?} lacks {word:?}");
    }
    // NaN is not JSON: a malformed body.
    let res = s
        .http
        .post(format!("{}/v1/plans", s.base))
        .bearer_auth(&rider_tok)
        .header("content-type", "application/json")
        .body(r#"{"points": [{"s_m": 0, "z_m": NaN}, {"s_m": 100, "z_m": 1}], "duration_s": 30, "min_avg_speed_kmh": 12}"#)
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), StatusCode::BAD_REQUEST);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_busy_planner_answers_503_with_retry_after_instead_of_queueing() {
    let s = Server::start_with(Db::Sqlite, |c| c.plan_concurrency = 1).await;
    let (_, rider_tok) = s.rider("quinn").await;
    // Hold the only permit, as a long plan in flight would.
    let held = s.state.planner.clone().try_acquire_owned().unwrap();
    let body = json!({"points": points(), "duration_s": 30.0, "min_avg_speed_kmh": 12.0});
    let res = s
        .http
        .post(format!("{}/v1/plans", s.base))
        .bearer_auth(&rider_tok)
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(res.headers()["retry-after"], "1");
    assert_eq!(res.headers()["content-type"], "application/problem+json");
    let v: Value = res.json().await.unwrap();
    assert_eq!(v["code"], "planner_busy", "{v}");
    // Released, the same request is planned.
    drop(held);
    let (st, v) = s.post("/v1/plans", Some(&rider_tok), body).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_routed_reservation_plans_within_the_planner_permits_and_only_for_a_real_bike() {
    let s = Server::start_with(Db::Sqlite, |c| c.plan_concurrency = 1).await;
    let (bike, _) = s.bike("b-hill", 0.6).await;
    let (_, rider_tok) = s.rider("rosa").await;
    let routed = |bike: &str| {
        json!({"bike_id": bike, "route": {"distance_m": 5000.0, "expected_duration_s": 1200.0,
                "elevation": [{"s_m": 0.0, "z_m": 240.0}, {"s_m": 5000.0, "z_m": 260.0}]}})
    };
    // No planning for a bike that does not exist, even with the planner free.
    let (st, v) = s
        .post("/v1/reservations", Some(&rider_tok), routed("b-none"))
        .await;
    assert_eq!(st, StatusCode::NOT_FOUND, "{v}");
    // A busy planner: 503 with Retry-After, and nothing reserved.
    let held = s.state.planner.clone().try_acquire_owned().unwrap();
    let before = s.dump().await;
    let res = s
        .http
        .post(format!("{}/v1/reservations", s.base))
        .bearer_auth(&rider_tok)
        .json(&routed(&bike))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(res.headers()["retry-after"], "1");
    assert_eq!(res.headers()["content-type"], "application/problem+json");
    let v: Value = res.json().await.unwrap();
    assert_eq!(v["code"], "planner_busy", "{v}");
    assert_eq!(s.dump().await, before, "a 503 reserved nothing");
    // A route without elevations needs no planning and is served at once.
    let (st, v) = s
        .post(
            "/v1/reservations",
            Some(&rider_tok),
            json!({"bike_id": bike, "route": {"distance_m": 5000.0, "expected_duration_s": 1200.0}}),
        )
        .await;
    assert_eq!(st, StatusCode::CREATED, "{v}");
    drop(held);
    s.stop().await;
}

/// A retried routed reservation (same Idempotency-Key) gets its rental back
/// from the database, even while the planner is busy: it plans nothing again.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_retried_routed_reservation_is_replayed_without_planning() {
    let s = Server::start_with(Db::Sqlite, |c| c.plan_concurrency = 1).await;
    let (bike, _) = s.bike("b-retry", 0.6).await;
    let (_, rider_tok) = s.rider("tess").await;
    let body = json!({"bike_id": bike, "route": {"distance_m": 5000.0, "expected_duration_s": 1200.0,
            "elevation": [{"s_m": 0.0, "z_m": 240.0}, {"s_m": 5000.0, "z_m": 260.0}]}});
    let reserve = || {
        s.http
            .post(format!("{}/v1/reservations", s.base))
            .bearer_auth(&rider_tok)
            .header("idempotency-key", "retry-1")
            .json(&body)
            .send()
    };
    let first = reserve().await.unwrap();
    assert_eq!(first.status(), StatusCode::CREATED);
    let first: Value = first.json().await.unwrap();
    // The planner is now busy with someone else's route.
    let held = s.state.planner.clone().try_acquire_owned().unwrap();
    let before = s.dump().await;
    let again = reserve().await.unwrap();
    assert_eq!(again.status(), StatusCode::OK);
    let again: Value = again.json().await.unwrap();
    assert_eq!(again["id"], first["id"]);
    assert_eq!(again["setpoint"], first["setpoint"]);
    assert_eq!(s.dump().await, before, "a replay writes nothing");
    drop(held);
    s.stop().await;
}

/// A plan whose request timed out is stopped, and gives its planner permit back:
/// the planner runs on a blocking thread the timeout cannot reach, so fleetd
/// raises ems-core's cancel flag when the request is dropped, and counts the
/// plan as abandoned in `/metrics`. (That the planner stops at the flag within
/// a thousand nodes is ems-core's test; uncancelled, this plan, 3 h at walking
/// pace with the exact optimum, is about 20 s of a core.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plan_whose_request_timed_out_is_stopped_and_frees_the_planner() {
    let s = Server::start_with(Db::Sqlite, |c| {
        c.plan_concurrency = 1;
        c.plan_max_distance_m = 20_000.0;
        c.plan_exact_max_duration = std::time::Duration::from_secs(3 * 3600);
        c.long_poll_max = std::time::Duration::from_millis(500);
        c.request_timeout = std::time::Duration::from_secs(1);
    })
    .await;
    let (_, rider_tok) = s.rider("tess").await;
    let long = json!({"points": [{"s_m": 0.0, "z_m": 100.0}, {"s_m": 5000.0, "z_m": 140.0},
                                 {"s_m": 10000.0, "z_m": 100.0}],
                      "duration_s": 10_800.0, "min_avg_speed_kmh": 3.3, "exact": true});
    let (st, v) = s.post("/v1/plans", Some(&rider_tok), long).await;
    assert_eq!(
        st,
        StatusCode::SERVICE_UNAVAILABLE,
        "the request timed out: {v}"
    );
    assert_eq!(v["code"], "timeout", "{v}");
    // Whenever the plan ends (a safety net of 5 min, not a speed requirement),
    // it must have ended abandoned.
    for _ in 0..6000 {
        if s.state.planner.available_permits() == 1 {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
    assert_eq!(
        s.state.planner.available_permits(),
        1,
        "the plan never ended"
    );
    let (_, _, metrics) = s.text("/metrics", None).await;
    assert!(
        metrics.contains("fleetd_plans_abandoned_total 1\n"),
        "the plan was not stopped by its request's end:\n{metrics}"
    );
    // The planner is free for the next rider.
    let body = json!({"points": points(), "duration_s": 30.0, "min_avg_speed_kmh": 12.0});
    let (st, v) = s.post("/v1/plans", Some(&rider_tok), body).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    s.stop().await;
}
