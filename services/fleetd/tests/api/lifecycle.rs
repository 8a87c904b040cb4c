//! The whole rental lifecycle over real HTTP, on SQLite and PostgreSQL.

use ems_core::ems::profile::{PROFILE_GAMMA, Profile};
use ems_core::rider::RiderType;
use reqwest::{Method, StatusCode};
use serde_json::{Value, json};

use super::common::{Db, Server, lock_report, psi};
use crate::on_both;

async fn vehicle_ids(s: &Server) -> Vec<Value> {
    let (st, v) = s.get("/gbfs/v3/vehicle_status.json", None).await;
    assert_eq!(st, StatusCode::OK);
    v["data"]["vehicles"].as_array().unwrap().clone()
}

async fn full_ride(db: Db) {
    let s = Server::start(db).await;
    let (bike, bike_tok) = s.bike("b1", 0.5).await;
    let (rider, rider_tok) = s.rider("alice").await;

    // Find: the bike is nearby with its assistance.
    let (st, v) = s
        .get("/v1/bikes/nearby?lat=45.0705&lon=7.6805", Some(&rider_tok))
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let first = &v["bikes"][0];
    assert_eq!(first["bike_id"], "b1");
    assert!(first["distance_m"].as_f64().unwrap() < 100.0);
    assert_eq!(first["assistance"]["assists"], true);
    let public_before = vehicle_ids(&s).await[0]["vehicle_id"].clone();

    // Reserve with a route: the set-point comes from ems-core.
    let (st, r) = s
        .post(
            "/v1/reservations",
            Some(&rider_tok),
            json!({"bike_id": bike, "route": {"distance_m": 5000.0, "expected_duration_s": 1200.0,
                    "elevation": [{"s_m": 0.0, "z_m": 240.0}, {"s_m": 5000.0, "z_m": 260.0}]}}),
        )
        .await;
    assert_eq!(st, StatusCode::CREATED, "{r}");
    assert_eq!(r["state"], "reserved");
    assert_eq!(r["rider_id"], rider);
    let sp = &r["setpoint"];
    let expected = ems_core::fleet::BikeCorrection::default()
        .apply(&ems_core::fleet::FleetStats::default(), 0.5, 160.0)
        .unwrap();
    assert!(
        (sp["goal"]["power_goal_w"].as_f64().unwrap() - expected.power_goal_w).abs() < 1e-9,
        "{sp}"
    );
    assert_eq!(sp["soc_reference"]["soc_init"], 0.5);
    // The route climbs 20 m: its terrain energy shapes the power model (offset > 0).
    assert!(sp["model_offset_w"].as_f64().unwrap() > 0.0, "{sp}");
    assert_eq!(sp["expected_duration_s"], 1200.0);
    let default = Profile::default_for(RiderType::Fit);
    assert_eq!(
        sp["profile"],
        serde_json::to_value(default).unwrap(),
        "a new rider rides with the default ψ"
    );
    assert_eq!(
        sp["initial_u"].as_array().unwrap().len(),
        4,
        "Algorithm 1 ran: {sp}"
    );
    let id = r["id"].as_str().unwrap().to_owned();

    // GBFS: a reserved bike is listed, with is_reserved.
    let vs = vehicle_ids(&s).await;
    assert_eq!(vs.len(), 1);
    assert_eq!(vs[0]["is_reserved"], true);
    // ...and it is not in the nearby list any more.
    let (_, v) = s
        .get("/v1/bikes/nearby?lat=45.0705&lon=7.6805", Some(&rider_tok))
        .await;
    assert_eq!(v["bikes"].as_array().unwrap().len(), 0);

    // Unlock: the bike's long poll has nothing yet...
    let (st, v) = s
        .get(
            &format!("/v1/bikes/{bike}/commands?wait_s=0"),
            Some(&bike_tok),
        )
        .await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(v["commands"], json!([]));
    // ...then a waiting poll receives the unlock the rider asks for.
    let poll = {
        let (http, url, tok) = (
            s.http.clone(),
            format!("{}/v1/bikes/{bike}/commands?wait_s=20", s.base),
            bike_tok.clone(),
        );
        tokio::spawn(async move {
            http.get(url)
                .bearer_auth(tok)
                .send()
                .await
                .unwrap()
                .json::<Value>()
                .await
                .unwrap()
        })
    };
    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    let (st, v) = s
        .post(
            &format!("/v1/rentals/{id}/unlock"),
            Some(&rider_tok),
            json!({}),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "unlocking");
    let cmds = poll.await.unwrap();
    assert_eq!(cmds["commands"][0]["type"], "unlock");
    assert_eq!(cmds["commands"][0]["rental_id"], id.as_str());
    assert_eq!(cmds["commands"][0]["setpoint"], *sp);

    // The bike acknowledges: the ride starts; the bike leaves the GBFS feed.
    s.advance(5.0).await;
    let (st, v) = s
        .post(
            &format!("/v1/rentals/{id}/unlocked"),
            Some(&bike_tok),
            json!({}),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "active");
    assert_eq!(v["started_at"], "2026-06-01T08:00:05.000Z");
    assert!(
        vehicle_ids(&s).await.is_empty(),
        "a bike on an active rental is not listed"
    );
    // A second acknowledgement is a harmless retry.
    let (st, _) = s
        .post(
            &format!("/v1/rentals/{id}/unlocked"),
            Some(&bike_tok),
            json!({}),
        )
        .await;
    assert_eq!(st, StatusCode::OK);

    // Lock: the rental completes with a receipt and the profile starts at ψ_j.
    s.advance(1200.0).await;
    let report = lock_report(0.52, "2026-06-01T08:20:05Z");
    let (st, first) = s
        .post(
            &format!("/v1/rentals/{id}/lock"),
            Some(&bike_tok),
            report.clone(),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{first}");
    assert_eq!(first["state"], "completed");
    assert_eq!(first["receipt"]["energy_returned_wh"], 2.3);
    assert_eq!(first["receipt"]["assistance_wh"], 11.5);
    assert_eq!(first["receipt"]["duration_s"], 1200.0);
    let (_, prof) = s.get("/v1/riders/me/profile", Some(&rider_tok)).await;
    assert_eq!(prof["ride_count"], 1);
    let ride1: Profile = serde_json::from_value(psi(20.0)).unwrap();
    let after1 = default.ema_update(&ride1, PROFILE_GAMMA);
    assert_eq!(prof["psi"], serde_json::to_value(after1).unwrap());

    // The same report again: the first answer, nothing changes.
    let before = s.dump().await;
    let (st, again) = s
        .post(
            &format!("/v1/rentals/{id}/lock"),
            Some(&bike_tok),
            report.clone(),
        )
        .await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(again, first);
    assert_eq!(s.dump().await, before);
    // A different report for the closed rental is a conflict.
    let (st, v) = s
        .post(
            &format!("/v1/rentals/{id}/lock"),
            Some(&bike_tok),
            lock_report(0.53, "2026-06-01T08:20:05Z"),
        )
        .await;
    assert_eq!(st, StatusCode::CONFLICT, "{v}");
    assert_eq!(v["code"], "lock_report_differs", "{v}");
    assert_eq!(s.dump().await, before);

    // GBFS: the bike is back, under a new public id, with its new charge.
    let vs = vehicle_ids(&s).await;
    assert_eq!(vs.len(), 1);
    assert_ne!(
        vs[0]["vehicle_id"], public_before,
        "vehicle_id rotates after every trip"
    );
    assert_eq!(vs[0]["current_fuel_percent"], 0.52);
    assert_eq!(vs[0]["is_reserved"], false);

    // A second ride: ψ follows the EMA of ems-core, and the set-point carries it.
    let id2 = s.ride(&rider_tok, &bike, &bike_tok).await;
    let (_, r2) = s.get(&format!("/v1/rentals/{id2}"), Some(&rider_tok)).await;
    assert_eq!(
        r2["setpoint"]["profile"],
        serde_json::to_value(after1).unwrap()
    );
    let mut rep2 = lock_report(0.55, "2026-06-01T09:00:00Z");
    rep2["psi"] = psi(50.0);
    let (st, v) = s
        .post(&format!("/v1/rentals/{id2}/lock"), Some(&bike_tok), rep2)
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let ride: Profile = serde_json::from_value(psi(50.0)).unwrap();
    let want = after1.ema_update(&ride, PROFILE_GAMMA);
    let (_, prof) = s.get("/v1/riders/me/profile", Some(&rider_tok)).await;
    assert_eq!(prof["ride_count"], 2);
    assert_eq!(prof["version"], 2);
    let got: Profile = serde_json::from_value(prof["psi"].clone()).unwrap();
    assert!((got.alpha_start_w - want.alpha_start_w).abs() < 1e-12);
    assert_eq!(got, want);

    // History with receipts, newest first; operators may read it too.
    let (st, h) = s.get("/v1/riders/me/rentals", Some(&rider_tok)).await;
    assert_eq!(st, StatusCode::OK);
    let list = h["rentals"].as_array().unwrap();
    assert_eq!(list.len(), 2);
    assert_eq!(list[0]["id"], id2.as_str());
    assert_eq!(list[1]["receipt"]["distance_m"], 5400.0);
    let (st, h2) = s
        .get(&format!("/v1/riders/{rider}/rentals"), Some(&s.op))
        .await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(h2["rentals"], h["rentals"]);

    // The event log tells the story in order.
    let (st, ev) = s.get("/v1/events?bike_id=b1", Some(&s.op)).await;
    assert_eq!(st, StatusCode::OK);
    let types: Vec<&str> = ev["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["event_type"].as_str().unwrap())
        .collect();
    assert_eq!(
        &types[..6],
        [
            "register",
            "reservation_start",
            "reservation_start",
            "trip_start",
            "trip_end",
            "reservation_start"
        ]
    );

    // Bike detail with SoC history; fleet summary.
    let (st, d) = s.get(&format!("/v1/bikes/{bike}"), Some(&s.op)).await;
    assert_eq!(st, StatusCode::OK);
    let hist: Vec<f64> = d["soc_history"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["soc"].as_f64().unwrap())
        .collect();
    assert_eq!(hist, [0.5, 0.52, 0.55]);
    let (st, sum) = s.get("/v1/fleet/summary", Some(&s.op)).await;
    assert_eq!(st, StatusCode::OK, "{sum}");
    assert_eq!(sum["bikes_in_service"], 1);
    assert_eq!(sum["soc"]["mean"], 0.55);
    assert!((sum["energy"]["harvested_wh"].as_f64().unwrap() - 4.6).abs() < 1e-9);
    assert_eq!(sum["rentals"]["completed"], 2);
    s.stop().await;
}
on_both!(a_full_ride_from_nearby_to_lock, full_ride);

async fn expiry_and_cancel(db: Db) {
    let s = Server::start(db).await;
    let (bike, bike_tok) = s.bike("b1", 0.6).await;
    let (_, rider_tok) = s.rider("bob").await;
    let r = s.reserve(&rider_tok, &bike).await;
    let id = r["id"].as_str().unwrap();
    assert_eq!(r["expires_at"], "2026-06-01T08:15:00.000Z");
    // 15 minutes later (manual clock) the reservation has expired.
    s.advance(901.0).await;
    let (st, v) = s.get(&format!("/v1/rentals/{id}"), Some(&rider_tok)).await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(v["state"], "expired");
    let (st, v) = s
        .post(
            &format!("/v1/rentals/{id}/unlock"),
            Some(&rider_tok),
            json!({}),
        )
        .await;
    assert_eq!(st, StatusCode::GONE, "{v}");
    assert_eq!(v["status"], 410);
    assert_eq!(v["code"], "reservation_expired");
    // The rider and the bike are free again; a rider may cancel.
    let r2 = s.reserve(&rider_tok, &bike).await;
    let id2 = r2["id"].as_str().unwrap();
    let (st, v) = s
        .post(
            &format!("/v1/rentals/{id2}/cancel"),
            Some(&rider_tok),
            json!({}),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "cancelled");
    let (st, _) = s
        .post(
            &format!("/v1/rentals/{id2}/cancel"),
            Some(&rider_tok),
            json!({}),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "cancelling twice is a harmless retry");
    // Idle reports: SoC and a fault; a faulty bike is disabled in GBFS, a low one is not.
    let (st, v) = s
        .post(
            &format!("/v1/bikes/{bike}/reports"),
            Some(&bike_tok),
            json!({"soc": 0.02, "lat": 45.0, "lon": 7.6}),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let (_, g) = s.get("/gbfs/v3/vehicle_status.json", None).await;
    assert_eq!(
        g["data"]["vehicles"][0]["is_disabled"], false,
        "low charge is not a fault"
    );
    let (_, n) = s
        .get("/v1/bikes/nearby?lat=45.0&lon=7.6", Some(&rider_tok))
        .await;
    assert_eq!(
        n["bikes"][0]["assistance"]["assists"], false,
        "below the reserve: no assistance, still rentable"
    );
    let (st, _) = s
        .post(
            &format!("/v1/bikes/{bike}/reports"),
            Some(&bike_tok),
            json!({"soc": 0.02, "lat": 45.0, "lon": 7.6, "fault": "motor_overheat"}),
        )
        .await;
    assert_eq!(st, StatusCode::OK);
    let (_, g) = s.get("/gbfs/v3/vehicle_status.json", None).await;
    assert_eq!(g["data"]["vehicles"][0]["is_disabled"], true);
    let (st, v) = s
        .post(
            "/v1/reservations",
            Some(&rider_tok),
            json!({"bike_id": bike}),
        )
        .await;
    assert_eq!(st, StatusCode::CONFLICT, "a faulty bike cannot be reserved");
    assert_eq!(v["code"], "bike_disabled", "{v}");
    let (_, ev) = s
        .get("/v1/events?event_type=battery_low", Some(&s.op))
        .await;
    assert_eq!(ev["events"].as_array().unwrap().len(), 1);
    s.stop().await;
}
on_both!(
    reservations_expire_by_the_injected_clock_and_can_be_cancelled,
    expiry_and_cancel
);

/// Ids of the bikes `GET /v1/bikes/nearby` offers the rider.
async fn nearby_ids(s: &Server, tok: &str) -> Vec<String> {
    let (st, v) = s
        .get("/v1/bikes/nearby?lat=45.0705&lon=7.6805", Some(tok))
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    v["bikes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["bike_id"].as_str().unwrap().to_owned())
        .collect()
}

/// How many vehicles GBFS lists.
async fn gbfs_count(s: &Server) -> usize {
    let (_, v) = s.get("/gbfs/v3/vehicle_status.json", None).await;
    v["data"]["vehicles"].as_array().unwrap().len()
}

async fn lost_contact(db: Db) {
    let s = Server::start_with(db, |c| {
        c.lost_contact_after = std::time::Duration::from_secs(3600)
    })
    .await;
    let (bike, bike_tok) = s.bike("b1", 0.6).await;
    let (bike2, _) = s.bike("b2", 0.6).await;
    let (_, rider_tok) = s.rider("carol").await;
    let id = s.ride(&rider_tok, &bike, &bike_tok).await;
    s.advance(3601.0).await;
    let (_, v) = s.get(&format!("/v1/rentals/{id}"), Some(&rider_tok)).await;
    assert_eq!(v["state"], "lost_contact");
    // The lost bike's whereabouts and charge are unknown: riders are not
    // offered it (nearby, GBFS, reservation) until it reports...
    assert_eq!(nearby_ids(&s, &rider_tok).await, ["b2"]);
    assert_eq!(gbfs_count(&s).await, 1, "only b2 is listed");
    let (_, v) = s.get("/v1/bikes?state=lost_contact", Some(&s.op)).await;
    assert_eq!(v["bikes"][0]["id"], "b1", "{v}");
    assert_eq!(v["bikes"][0]["state"], "lost_contact");
    let (_, other_tok) = s.rider("erin").await;
    let (st, v) = s
        .post(
            "/v1/reservations",
            Some(&other_tok),
            json!({"bike_id": bike}),
        )
        .await;
    assert_eq!(st, StatusCode::CONFLICT, "{v}");
    assert_eq!(v["code"], "bike_unaccounted", "{v}");
    // The rider is free to ride another bike...
    s.reserve(&rider_tok, &bike2).await;
    // ...and the late report still completes the lost rental and updates the profile.
    let (st, v) = s
        .post(
            &format!("/v1/rentals/{id}/lock"),
            Some(&bike_tok),
            lock_report(0.6, "2026-06-01T08:40:00Z"),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "completed");
    let (_, p) = s.get("/v1/riders/me/profile", Some(&rider_tok)).await;
    assert_eq!(p["ride_count"], 1);
    let (_, ev) = s.get("/v1/events?event_type=comms_lost", Some(&s.op)).await;
    assert_eq!(ev["events"].as_array().unwrap().len(), 1);
    // ...and once it has reported (here, the late lock) it is offered again.
    assert_eq!(nearby_ids(&s, &other_tok).await, ["b1"]);
    // A bike lost on a ride that answers with an idle report is offered again too.
    let (b4, b4_tok) = s.bike("b4", 0.5).await;
    let id4 = s.ride(&other_tok, &b4, &b4_tok).await;
    s.advance(3601.0).await;
    let (_, v) = s.get(&format!("/v1/rentals/{id4}"), Some(&s.op)).await;
    assert_eq!(v["state"], "lost_contact");
    assert!(!nearby_ids(&s, &rider_tok).await.contains(&b4));
    let (st, v) = s
        .post(
            &format!("/v1/bikes/{b4}/reports"),
            Some(&b4_tok),
            json!({"soc": 0.45, "lat": 45.0706, "lon": 7.6806}),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "available");
    assert!(nearby_ids(&s, &rider_tok).await.contains(&b4));
    // Operators force-close a rental; a late lock completes it too.
    let (_, bike3_tok) = s.bike("b3", 0.6).await;
    let (_, r2_tok) = s.rider("dave").await;
    let id3 = s.ride(&r2_tok, "b3", &bike3_tok).await;
    s.advance(60.0).await;
    let (st, v) = s
        .post(&format!("/v1/rentals/{id3}/close"), Some(&s.op), json!({}))
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "force_closed");
    // The ride was under way: the bike is still with its rider, somewhere, and
    // is not offered where the ride began until it reports.
    assert!(!nearby_ids(&s, &rider_tok).await.contains(&"b3".to_owned()));
    let (_, v) = s.get("/v1/bikes/b3", Some(&s.op)).await;
    assert_eq!(v["state"], "lost_contact", "{v}");
    let gbfs_before = gbfs_count(&s).await;
    let (st, _) = s
        .post(
            &format!("/v1/rentals/{id3}/lock"),
            Some(&bike3_tok),
            lock_report(0.6, "2026-06-01T09:40:00Z"),
        )
        .await;
    assert_eq!(st, StatusCode::OK);
    assert!(nearby_ids(&s, &rider_tok).await.contains(&"b3".to_owned()));
    assert_eq!(gbfs_count(&s).await, gbfs_before + 1, "b3 listed again");
    s.stop().await;
}
on_both!(
    a_ride_without_lock_becomes_lost_contact_and_a_late_report_completes_it,
    lost_contact
);

async fn tokens_and_roles(db: Db) {
    let s = Server::start(db).await;
    let (bike, bike_tok) = s.bike("b1", 0.6).await;
    // Operators issue and revoke tokens; a revoked bike credential stops working.
    let (st, t) = s
        .post(
            "/v1/tokens",
            Some(&s.op),
            json!({"role": "bike", "bike_id": bike}),
        )
        .await;
    assert_eq!(st, StatusCode::CREATED, "{t}");
    let extra = t["token"].as_str().unwrap();
    let (st, _) = s
        .get(&format!("/v1/bikes/{bike}/commands?wait_s=0"), Some(extra))
        .await;
    assert_eq!(st, StatusCode::OK);
    let (st, _) = s
        .call(
            Method::DELETE,
            &format!("/v1/tokens/{}", t["id"].as_str().unwrap()),
            Some(&s.op),
            None,
        )
        .await;
    assert_eq!(st, StatusCode::NO_CONTENT);
    let (st, v) = s
        .get(&format!("/v1/bikes/{bike}/commands?wait_s=0"), Some(extra))
        .await;
    assert_eq!(st, StatusCode::UNAUTHORIZED);
    assert_eq!(v["detail"], "the token was revoked");
    assert_eq!(v["code"], "token_revoked");
    // Only hashes are stored.
    let dump = s.dump().await.to_string();
    assert!(!dump.contains(&bike_tok) && !dump.contains(extra));
    // Retiring a bike revokes its credentials.
    let (st, _) = s
        .call(
            Method::DELETE,
            &format!("/v1/bikes/{bike}"),
            Some(&s.op),
            None,
        )
        .await;
    assert_eq!(st, StatusCode::NO_CONTENT);
    let (st, _) = s
        .get(
            &format!("/v1/bikes/{bike}/commands?wait_s=0"),
            Some(&bike_tok),
        )
        .await;
    assert_eq!(st, StatusCode::UNAUTHORIZED);
    // Retiring a rider revokes theirs at once, also on a replica that has
    // just used (and so cached) the token.
    let (rider, rider_tok) = s.rider("r1").await;
    let (st, _) = s.get("/v1/riders/me/profile", Some(&rider_tok)).await;
    assert_eq!(st, StatusCode::OK);
    let (st, _) = s
        .call(
            Method::DELETE,
            &format!("/v1/riders/{rider}"),
            Some(&s.op),
            None,
        )
        .await;
    assert_eq!(st, StatusCode::NO_CONTENT);
    let (st, _) = s.get("/v1/riders/me/profile", Some(&rider_tok)).await;
    assert_eq!(st, StatusCode::UNAUTHORIZED);
    // The fleet gauges count the bikes in service (b1 is retired).
    s.bike("b-full", 0.6).await;
    s.bike("b-low", 0.1).await;
    // Public endpoints need no token.
    for p in ["/healthz", "/readyz", "/gbfs/v3/gbfs.json", "/v1/clock"] {
        assert_eq!(s.get(p, None).await.0, StatusCode::OK, "{p}");
    }
    let (st, ct, text) = s.text("/metrics", None).await;
    assert_eq!(st, StatusCode::OK);
    assert!(ct.starts_with("text/plain"), "{ct}");
    assert!(
        text.contains(
            "fleetd_http_requests_total{method=\"GET\",route=\"/healthz\",status=\"200\"} 1"
        ),
        "{text}"
    );
    assert!(text.contains("fleetd_http_request_duration_seconds_bucket"));
    let gauge = |name: &str| -> f64 {
        let line = text
            .lines()
            .find(|l| l.starts_with(&format!("{name} ")))
            .unwrap_or_else(|| panic!("no {name}: {text}"));
        line[name.len() + 1..].parse().unwrap()
    };
    assert_eq!(gauge("fleetd_bikes_in_service"), 2.0);
    assert!(
        (gauge("fleetd_fleet_soc_mean") - 0.35).abs() < 1e-9,
        "{text}"
    );
    assert_eq!(gauge("fleetd_bikes_low_soc"), 1.0, "LOW_SOC is 0.2");
    s.stop().await;
}
on_both!(tokens_roles_and_public_endpoints, tokens_and_roles);

async fn idempotent_reservation(db: Db) {
    let s = Server::start(db).await;
    s.bike("b1", 0.6).await;
    let (_, rider_tok) = s.rider("erin").await;
    let send = |key: &'static str, bike: &'static str| {
        s.http
            .post(format!("{}/v1/reservations", s.base))
            .bearer_auth(&rider_tok)
            .header("Idempotency-Key", key)
            .json(&json!({"bike_id": bike}))
            .send()
    };
    let a = send("k1", "b1").await.unwrap();
    assert_eq!(a.status(), StatusCode::CREATED);
    let a: Value = a.json().await.unwrap();
    let b = send("k1", "b1").await.unwrap();
    assert_eq!(b.status(), StatusCode::OK, "a retry finds the first rental");
    let b: Value = b.json().await.unwrap();
    assert_eq!(a["id"], b["id"]);
    let c = send("k1", "b2").await.unwrap();
    assert_eq!(
        c.status(),
        StatusCode::UNPROCESSABLE_ENTITY,
        "same key, different request"
    );
    let c: Value = c.json().await.unwrap();
    assert_eq!(c["code"], "idempotency_key_reused", "{c}");
    s.stop().await;
}
on_both!(
    a_retried_reservation_with_the_same_key_is_applied_once,
    idempotent_reservation
);

/// A restarted fleetd on a manual clock resumes at the simulated time it had
/// (the reading `PUT /v1/clock` saved), not at `CLOCK_START`; a `CLOCK_START`
/// later than the saved reading wins (the clock never goes back).
async fn manual_clock_survives_restart(db: Db) {
    use fleetd::config::ClockMode;
    let s = Server::start(db).await;
    let t0 = super::common::t0();
    let restart = |start| {
        let mut config = s.state.config.clone();
        config.clock = ClockMode::Manual(start);
        fleetd::AppState::resume(s.state.store.clone(), config)
    };
    // Never moved: a restart starts at CLOCK_START.
    assert_eq!(restart(t0).await.unwrap().clock.now(), t0);
    s.advance(3_600.0).await;
    s.advance(60.0).await;
    let moved = t0 + chrono::Duration::seconds(3_660);
    let (st, v) = s.get("/v1/clock", None).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["now"], fleetd::clock::rfc3339(moved));
    // Restart = a new AppState on the same database, configured with the old start.
    let again = restart(t0).await.unwrap();
    assert_eq!(again.clock.now(), moved);
    assert!(again.clock.as_manual().is_some());
    let later = moved + chrono::Duration::days(1);
    assert_eq!(restart(later).await.unwrap().clock.now(), later);
    // The system clock ignores the saved reading.
    let mut config = s.state.config.clone();
    config.clock = ClockMode::System;
    let system = fleetd::AppState::resume(s.state.store.clone(), config)
        .await
        .unwrap();
    assert!(system.clock.as_manual().is_none());
    s.stop().await;
}
on_both!(
    a_restarted_fleetd_resumes_its_manual_clock,
    manual_clock_survives_restart
);

/// A rental an operator closed before its ride started (reserved or
/// unlocking → force_closed) never had a ride: a lock report for it is the
/// documented 409 "ended before a ride started", like one for a cancelled or
/// expired rental, and changes nothing. (It was a 422 naming the database
/// constraint `rentals_active_has_start` that refused the write.)
async fn lock_after_force_close_before_start(db: Db) {
    let s = Server::start(db).await;
    let (bike, bike_tok) = s.bike("b1", 0.6).await;
    let (_, rider_tok) = s.rider("fay").await;
    for unlock_first in [false, true] {
        let id = s.reserve(&rider_tok, &bike).await["id"]
            .as_str()
            .unwrap()
            .to_owned();
        if unlock_first {
            let (st, v) = s
                .post(
                    &format!("/v1/rentals/{id}/unlock"),
                    Some(&rider_tok),
                    json!({}),
                )
                .await;
            assert_eq!(st, StatusCode::OK, "{v}");
        }
        let (st, v) = s
            .post(&format!("/v1/rentals/{id}/close"), Some(&s.op), json!({}))
            .await;
        assert_eq!(st, StatusCode::OK, "{v}");
        assert_eq!(v["state"], "force_closed");
        // No ride happened: the bike is where it was reserved, offered at once.
        let (_, v) = s.get(&format!("/v1/bikes/{bike}"), Some(&s.op)).await;
        assert_eq!(v["state"], "available", "unlock first: {unlock_first}: {v}");
        let before = s.dump().await;
        let (st, ct, v) = s
            .call_full(
                Method::POST,
                &format!("/v1/rentals/{id}/lock"),
                Some(&bike_tok),
                Some(lock_report(0.6, "2026-06-01T08:20:00Z")),
            )
            .await;
        assert_eq!(
            st,
            StatusCode::CONFLICT,
            "unlock first: {unlock_first}: {v}"
        );
        assert_eq!(ct, "application/problem+json");
        assert!(
            v["detail"]
                .as_str()
                .unwrap()
                .contains("before a ride started"),
            "{v}"
        );
        assert_eq!(v["code"], "rental_never_started", "{v}");
        assert_eq!(
            s.dump().await,
            before,
            "a refused lock report changed state"
        );
    }
    s.stop().await;
}
on_both!(
    a_lock_report_for_a_rental_closed_before_its_ride_is_a_409,
    lock_after_force_close_before_start
);

/// The fleet statistics are measured over a window that ends at the latest
/// bike-reported `ended_at`, so one lock report from a bike whose clock says
/// year 9999 used to move that window past every other ride: the measured ν
/// and t̄_ride fell back to the defaults for the whole fleet, for good. A
/// ride end more than a day after fleetd's clock is refused (422) and
/// changes nothing; one a little ahead (a bike's clock runs early) is taken.
async fn lock_report_from_the_future(db: Db) {
    let s = Server::start_with(db, |c| {
        c.stats_min_rentals = 2;
        c.stats_cache = std::time::Duration::ZERO;
    })
    .await;
    let source = || async {
        let (st, v) = s.get("/v1/fleet/summary", Some(&s.op)).await;
        assert_eq!(st, StatusCode::OK, "{v}");
        v["stats"]["source"].as_str().unwrap().to_owned()
    };
    for (i, end) in ["2026-06-01T08:20:00Z", "2026-06-01T08:25:00Z"]
        .into_iter()
        .enumerate()
    {
        let (bike, bike_tok) = s.bike(&format!("b{i}"), 0.6).await;
        let (_, rider_tok) = s.rider(&format!("r{i}")).await;
        let id = s.ride(&rider_tok, &bike, &bike_tok).await;
        let (st, v) = s
            .post(
                &format!("/v1/rentals/{id}/lock"),
                Some(&bike_tok),
                lock_report(0.6, end),
            )
            .await;
        assert_eq!(st, StatusCode::OK, "{v}");
    }
    assert_eq!(source().await, "measured");
    let (bike, bike_tok) = s.bike("b9", 0.6).await;
    let (_, rider_tok) = s.rider("r9").await;
    let id = s.ride(&rider_tok, &bike, &bike_tok).await;
    let before = s.dump().await;
    for end in ["9999-12-31T00:00:00Z", "2026-06-03T08:00:00Z"] {
        let (st, ct, v) = s
            .call_full(
                Method::POST,
                &format!("/v1/rentals/{id}/lock"),
                Some(&bike_tok),
                Some(lock_report(0.6, end)),
            )
            .await;
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{end}: {v}");
        assert_eq!(ct, "application/problem+json");
        assert!(v["detail"].as_str().unwrap().contains("ended_at"), "{v}");
    }
    assert_eq!(
        s.dump().await,
        before,
        "a refused lock report changed state"
    );
    assert_eq!(source().await, "measured");
    // An hour ahead of fleetd's clock is a clock running early, not a broken one.
    let (st, v) = s
        .post(
            &format!("/v1/rentals/{id}/lock"),
            Some(&bike_tok),
            lock_report(0.6, "2026-06-01T09:00:00Z"),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(source().await, "measured");
    s.stop().await;
}
on_both!(
    a_lock_report_ending_far_in_the_future_is_refused,
    lock_report_from_the_future
);

/// A 0 s lock report (a bike closing a ride its lock never opened for, or one
/// a restart cut short) completes its rental but is no ride for the fleet
/// statistics: t̄_ride and ν are those of the real rides. Each such report
/// used to pull t̄_ride down and ν up, and P̄_goal with them.
async fn unridden_reports_are_not_statistics(db: Db) {
    let s = Server::start_with(db, |c| {
        c.stats_min_rentals = 2;
        c.stats_cache = std::time::Duration::ZERO;
    })
    .await;
    let stats = || async {
        let (st, v) = s.get("/v1/fleet/summary", Some(&s.op)).await;
        assert_eq!(st, StatusCode::OK, "{v}");
        v["stats"].clone()
    };
    let mut fleet = Vec::new();
    for i in 0..2 {
        let (bike, bike_tok) = s.bike(&format!("b{i}"), 0.6).await;
        let (_, rider_tok) = s.rider(&format!("r{i}")).await;
        fleet.push((bike, bike_tok, rider_tok));
    }
    let ride = |i: usize, duration_s: f64, end: &'static str| {
        let (s, (bike, bike_tok, rider_tok)) = (&s, &fleet[i]);
        async move {
            let id = s.ride(rider_tok, bike, bike_tok).await;
            let mut report = lock_report(0.6, end);
            report["duration_s"] = json!(duration_s);
            let (st, v) = s
                .post(&format!("/v1/rentals/{id}/lock"), Some(bike_tok), report)
                .await;
            assert_eq!(st, StatusCode::OK, "{v}");
            assert_eq!(v["state"], "completed");
        }
    };
    ride(0, 1200.0, "2026-06-01T08:20:00Z").await;
    ride(1, 600.0, "2026-06-01T08:25:00Z").await;
    let real = stats().await;
    assert_eq!(real["source"], "measured");
    assert_eq!(real["mean_ride_s"], 900.0);
    // On the same bikes, inside the same span of time.
    ride(0, 0.0, "2026-06-01T08:21:00Z").await;
    ride(1, 5.0, "2026-06-01T08:22:00Z").await;
    let after = stats().await;
    assert_eq!(after["mean_ride_s"], 900.0, "{after}");
    assert_eq!(after, real, "{after} against {real}");
    s.stop().await;
}
on_both!(
    a_lock_report_of_no_ride_is_not_counted_in_the_fleet_statistics,
    unridden_reports_are_not_statistics
);

/// Nearby bikes across the antimeridian: a rider at 179.999° W sees a bike
/// 200 m away at 179.999° E. The database pre-filter's longitude box used to
/// run past ±180° and match nothing on the other side.
async fn nearby_across_the_antimeridian(db: Db) {
    let s = Server::start(db).await;
    let (_, rider_tok) = s.rider("ana").await;
    for (id, lon) in [("east", 179.999), ("west", -179.999)] {
        let (st, v) = s
            .post(
                "/v1/bikes",
                Some(&s.op),
                json!({"id": id, "soc": 0.6, "lat": -16.8, "lon": lon}),
            )
            .await;
        assert_eq!(st, StatusCode::CREATED, "{v}");
    }
    for lon in [-179.9995, 179.9995] {
        let (st, v) = s
            .get(
                &format!("/v1/bikes/nearby?lat=-16.8&lon={lon}&radius_m=1000"),
                Some(&rider_tok),
            )
            .await;
        assert_eq!(st, StatusCode::OK, "{v}");
        let mut ids: Vec<&str> = v["bikes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|b| b["bike_id"].as_str().unwrap())
            .collect();
        ids.sort();
        assert_eq!(ids, ["east", "west"], "from {lon}: {v}");
        for b in v["bikes"].as_array().unwrap() {
            assert!(b["distance_m"].as_f64().unwrap() < 200.0, "{b}");
        }
    }
    s.stop().await;
}
on_both!(
    nearby_bikes_are_found_across_the_antimeridian,
    nearby_across_the_antimeridian
);

/// A rider's history, paged one rental at a time, lists every rental even
/// when several were reserved at the same instant (a manual clock that did not
/// move, or the same millisecond). The cursor was the time alone
/// (`reserved_at < before`), so the second of two rentals reserved together
/// was on no page.
async fn history_pages_with_equal_times(db: Db) {
    let s = Server::start(db).await;
    let (bike, _) = s.bike("b1", 0.6).await;
    let (_, rider_tok) = s.rider("gil").await;
    let mut made = Vec::new();
    for _ in 0..3 {
        let id = s.reserve(&rider_tok, &bike).await["id"]
            .as_str()
            .unwrap()
            .to_owned();
        let (st, v) = s
            .post(
                &format!("/v1/rentals/{id}/cancel"),
                Some(&rider_tok),
                json!({}),
            )
            .await;
        assert_eq!(st, StatusCode::OK, "{v}");
        made.push(id);
    }
    let mut seen = Vec::new();
    let mut query = "limit=1".to_owned();
    loop {
        let (st, v) = s
            .get(&format!("/v1/riders/me/rentals?{query}"), Some(&rider_tok))
            .await;
        assert_eq!(st, StatusCode::OK, "{v}");
        for r in v["rentals"].as_array().unwrap() {
            seen.push(r["id"].as_str().unwrap().to_owned());
        }
        if v["next_before"].is_null() || seen.len() > made.len() {
            break;
        }
        query = format!(
            "limit=1&before={}&before_id={}",
            v["next_before"].as_str().unwrap(),
            v["next_before_id"].as_str().unwrap()
        );
    }
    let mut sorted = seen.clone();
    sorted.sort();
    sorted.dedup();
    made.sort();
    assert_eq!(sorted, made, "every rental once: {seen:?}");
    assert_eq!(seen.len(), made.len(), "no rental twice: {seen:?}");
    // A `before` finer than a millisecond: the three rentals, reserved at
    // t0 exactly, are all before t0 + 0.5 ms (it was cut to t0, and none was).
    let (st, v) = s
        .get(
            "/v1/riders/me/rentals?before=2026-06-01T08:00:00.0005Z",
            Some(&rider_tok),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["rentals"].as_array().unwrap().len(), 3, "{v}");
    // A cursor id without its time is refused.
    let (st, v) = s
        .get("/v1/riders/me/rentals?before_id=rnt_x", Some(&rider_tok))
        .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    s.stop().await;
}
on_both!(
    a_paged_history_lists_rentals_reserved_at_the_same_instant,
    history_pages_with_equal_times
);

/// The manual clock stops at the last instant RFC 3339 can write: a move past
/// it is a 422 and leaves the clock (and the database) where they were.
async fn clock_stays_within_rfc3339(db: Db) {
    let s = Server::start(db).await;
    let last = "9999-12-31T23:59:00Z";
    let (st, v) = s
        .call(
            Method::PUT,
            "/v1/clock",
            Some(&s.op),
            Some(json!({"now": last})),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let before = s.dump().await;
    for body in [json!({"advance_s": 120}), json!({"advance_s": 1e9})] {
        let (st, v) = s
            .call(Method::PUT, "/v1/clock", Some(&s.op), Some(body.clone()))
            .await;
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{body}: {v}");
        assert!(v["detail"].as_str().unwrap().contains("9999-12-31"), "{v}");
    }
    let (_, v) = s.get("/v1/clock", None).await;
    assert_eq!(v["now"], "9999-12-31T23:59:00.000Z", "{v}");
    assert_eq!(s.dump().await, before, "a refused move changed nothing");
    s.stop().await;
}
on_both!(
    the_manual_clock_stays_within_rfc3339,
    clock_stays_within_rfc3339
);

/// Only a manual clock moves: `PUT /v1/clock` on a fleetd that runs on the
/// system clock is a 409 `clock_not_manual`. (The test servers all run on a
/// manual clock, so this one asks the router of a system-clock state.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_system_clock_cannot_be_moved() {
    use tower::ServiceExt;
    let s = Server::start(Db::Sqlite).await;
    let mut config = s.state.config.clone();
    config.clock = fleetd::config::ClockMode::System;
    let system = fleetd::AppState::new(s.state.store.clone(), config);
    let req = axum::http::Request::put("/v1/clock")
        .header("authorization", format!("Bearer {}", s.op))
        .header("content-type", "application/json")
        .body(axum::body::Body::from(r#"{"advance_s": 60}"#))
        .unwrap();
    let res = fleetd::app(system).oneshot(req).await.unwrap();
    assert_eq!(res.status(), StatusCode::CONFLICT);
    let body = axum::body::to_bytes(res.into_body(), 4096).await.unwrap();
    let v: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(v["code"], "clock_not_manual", "{v}");
    s.stop().await;
}

/// Retiring a bike or a rider revokes its tokens, and no new one is issued:
/// `POST /v1/tokens` for a retired bike or rider is a 409 that stores nothing.
async fn no_tokens_for_the_retired(db: Db) {
    let s = Server::start(db).await;
    let (bike, bike_tok) = s.bike("b-retired", 0.6).await;
    let (rider, rider_tok) = s.rider("r-retired").await;
    for path in [format!("/v1/bikes/{bike}"), format!("/v1/riders/{rider}")] {
        let (st, v) = s.call(Method::DELETE, &path, Some(&s.op), None).await;
        assert!(st.is_success(), "{path}: {st} {v}");
    }
    for tok in [&bike_tok, &rider_tok] {
        let (st, _) = s.get("/v1/riders/me", Some(tok)).await;
        assert_eq!(st, StatusCode::UNAUTHORIZED, "retiring revoked the token");
    }
    let before = s.dump().await;
    for body in [
        json!({"role": "bike", "bike_id": bike}),
        json!({"role": "rider", "rider_id": rider}),
    ] {
        let (st, v) = s.post("/v1/tokens", Some(&s.op), body.clone()).await;
        assert_eq!(st, StatusCode::CONFLICT, "{body}: {v}");
        assert!(v["detail"].as_str().unwrap().contains("retired"), "{v}");
        let code = format!("{}_retired", body["role"].as_str().unwrap());
        assert_eq!(v["code"], code.as_str(), "{v}");
    }
    // Nor through the CLI's path (`fleetd token create`, auth::create_token).
    use fleetd::auth::{Role, create_token};
    let by_cli = [
        create_token(&s.state.store, Role::Bike, None, Some(&bike), None).await,
        create_token(&s.state.store, Role::Rider, Some(&rider), None, None).await,
    ];
    for r in by_cli {
        assert!(
            matches!(r, Err(fleetd::db::StoreError::Conflict(c)) if c.ends_with("_retired")),
            "the CLI minted a token for a retired subject: {:?}",
            r.map(|t| t.id)
        );
    }
    assert_eq!(s.dump().await, before, "no token was stored");
    s.stop().await;
}
on_both!(
    no_tokens_are_issued_for_the_retired,
    no_tokens_for_the_retired
);

/// An unlock asked for in a reservation's last seconds still gives the bike
/// time to acknowledge it, and an acknowledgement after the deadline is a
/// 410 that expires the rental, whether or not the sweep has run.
async fn unlock_deadline(db: Db) {
    let s = Server::start(db).await;
    let (bike, bike_tok) = s.bike("b1", 0.6).await;
    let (_, rider_tok) = s.rider("ann").await;
    let r = s.reserve(&rider_tok, &bike).await;
    let id = r["id"].as_str().unwrap().to_owned();
    assert_eq!(r["expires_at"], "2026-06-01T08:15:00.000Z");
    s.advance(890.0).await;
    let (st, v) = s.act(&id, "unlock", &rider_tok).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    // 10 s were left; the bike gets the minute (2 × the 25 s long poll < 60 s).
    assert_eq!(v["expires_at"], "2026-06-01T08:15:50.000Z", "{v}");
    let (st, v) = s
        .get("/v1/bikes/b1/commands?wait_s=0", Some(&bike_tok))
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["commands"][0]["expires_at"], "2026-06-01T08:15:50.000Z");
    // Past the reservation's own 15 minutes, inside the window: the ride starts.
    s.advance(30.0).await;
    let (st, v) = s.act(&id, "unlocked", &bike_tok).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "active");
    // A repeated acknowledgement after the deadline is still the same ride.
    s.advance(60.0).await;
    let (st, v) = s.act(&id, "unlocked", &bike_tok).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "active");

    // A second bike whose acknowledgement comes late. The clock is moved in
    // process, so no sweep has expired the rental when the bike answers.
    let (bike2, bike2_tok) = s.bike("b2", 0.6).await;
    let (_, rider2_tok) = s.rider("bo").await;
    let r = s.reserve(&rider2_tok, &bike2).await;
    let id2 = r["id"].as_str().unwrap().to_owned();
    let (st, v) = s.act(&id2, "unlock", &rider2_tok).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    s.clock.advance(chrono::Duration::seconds(901)).unwrap();
    let (st, v) = s
        .get(&format!("/v1/rentals/{id2}"), Some(&rider2_tok))
        .await;
    assert_eq!(
        (st, v["state"].as_str()),
        (StatusCode::OK, Some("unlocking"))
    );
    let (st, v) = s.act(&id2, "unlocked", &bike2_tok).await;
    assert_eq!(st, StatusCode::GONE, "{v}");
    assert_eq!(v["code"], "reservation_expired", "{v}");
    let (_, v) = s
        .get(&format!("/v1/rentals/{id2}"), Some(&rider2_tok))
        .await;
    assert_eq!(v["state"], "expired", "the answer and the state agree");
    // The bike is free for the next rider.
    let (_, rider3_tok) = s.rider("cy").await;
    s.reserve(&rider3_tok, &bike2).await;
    s.stop().await;
}
on_both!(
    an_unlock_near_the_deadline_gets_time_and_a_late_acknowledgement_is_refused,
    unlock_deadline
);

/// A ride too short to profile (unlocked and locked again within seconds)
/// completes, but the rider's ψ stays what it was: here, on a first ride, the
/// default of their type, not a third of the way to a ψ_j with no cruise.
async fn short_ride_keeps_the_profile(db: Db) {
    let s = Server::start(db).await;
    let (bike, bike_tok) = s.bike("b1", 0.6).await;
    let (rider, rider_tok) = s.rider("al").await;
    let id = s.ride(&rider_tok, &bike, &bike_tok).await;
    let mut report = lock_report(0.6, "2026-06-01T08:00:20.000Z");
    report["duration_s"] = json!(20.0);
    report["distance_m"] = json!(0.0);
    report["psi"]["cruise_speed_mean_mps"] = json!(0.0);
    let (st, v) = s
        .post(&format!("/v1/rentals/{id}/lock"), Some(&bike_tok), report)
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "completed");
    let dump = s.dump().await;
    let row = dump["profiles"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["rider_id"] == rider.as_str())
        .cloned()
        .expect("the ride left a profile row");
    let psi: Profile = match &row["psi"] {
        Value::String(text) => serde_json::from_str(text).unwrap(),
        other => serde_json::from_value(other.clone()).unwrap(),
    };
    assert_eq!(psi, Profile::default_for(RiderType::Fit));
    s.stop().await;
}
on_both!(
    a_ride_too_short_to_profile_leaves_the_riders_profile_alone,
    short_ride_keeps_the_profile
);

/// A lock report dated more than a day before its ride started (a bike
/// clock reset to 1970) is a 422 that closes nothing; the same report with
/// a sane date then completes the ride.
async fn ended_before_start(db: Db) {
    let s = Server::start(db).await;
    let (bike, bike_tok) = s.bike("b-epoch", 0.6).await;
    let (_, rider_tok) = s.rider("eve").await;
    let id = s.ride(&rider_tok, &bike, &bike_tok).await;
    let before = s.dump().await;
    let (st, v) = s
        .post(
            &format!("/v1/rentals/{id}/lock"),
            Some(&bike_tok),
            lock_report(0.61, "1970-01-01T00:00:00Z"),
        )
        .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    let detail = v["detail"].as_str().unwrap();
    assert!(
        detail.contains("ended_at") && detail.contains("before the ride started"),
        "{detail}"
    );
    assert_eq!(s.dump().await, before, "a refused report wrote nothing");
    let (st, v) = s
        .post(
            &format!("/v1/rentals/{id}/lock"),
            Some(&bike_tok),
            lock_report(0.61, "2026-06-01T08:20:00Z"),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    s.stop().await;
}
on_both!(
    a_lock_report_dated_long_before_its_ride_is_refused,
    ended_before_start
);

/// `POST /v1/bikes` and `POST /v1/riders` retried with the same
/// Idempotency-Key: the same subject (200, nothing registered twice) with a
/// fresh token, the first one revoked; another body under the key is a 422;
/// a subject retired since is a 409.
async fn registration_retries(db: Db) {
    let s = Server::start(db).await;
    let register = |path, key, body| s.post_keyed(path, key, body);
    let bike_body = json!({"soc": 0.6, "lat": 45.07, "lon": 7.68});
    let (st, first) = register("/v1/bikes", "reg-b1", bike_body.clone()).await;
    assert_eq!(st, StatusCode::CREATED, "{first}");
    let id = first["bike"]["id"].as_str().unwrap().to_owned();
    let commands = format!("/v1/bikes/{id}/commands?wait_s=0");
    let bikes_before = s.dump().await["bikes"].clone();
    let (st, again) = register("/v1/bikes", "reg-b1", bike_body.clone()).await;
    assert_eq!(st, StatusCode::OK, "{again}");
    assert_eq!(again["bike"]["id"], first["bike"]["id"], "the same bike");
    assert_eq!(s.dump().await["bikes"], bikes_before, "no second bike");
    assert_ne!(again["token"], first["token"]);
    let (st, _) = s.get(&commands, first["token"].as_str()).await;
    assert_eq!(
        st,
        StatusCode::UNAUTHORIZED,
        "the unanswered token is revoked"
    );
    let (st, _) = s.get(&commands, again["token"].as_str()).await;
    assert_eq!(st, StatusCode::OK, "the replayed token works");
    // Another request under the same key changes nothing.
    let before = s.dump().await;
    let (st, v) = register(
        "/v1/bikes",
        "reg-b1",
        json!({"soc": 0.7, "lat": 45.07, "lon": 7.68}),
    )
    .await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert_eq!(v["code"], "idempotency_key_reused", "{v}");
    assert_eq!(s.dump().await, before);
    // Retired since: no more tokens for it.
    let (st, _) = s
        .call(
            Method::DELETE,
            &format!("/v1/bikes/{id}"),
            Some(&s.op),
            None,
        )
        .await;
    assert_eq!(st, StatusCode::NO_CONTENT);
    let before = s.dump().await;
    let (st, v) = register("/v1/bikes", "reg-b1", bike_body).await;
    assert_eq!(st, StatusCode::CONFLICT, "{v}");
    assert_eq!(v["code"], "bike_retired", "{v}");
    assert_eq!(s.dump().await, before);
    // Riders, with a chosen id: the retry is a 200, not "a rider with this id exists".
    let rider_body = json!({"id": "r-reg", "rider_type": "athletic"});
    let (st, first) = register("/v1/riders", "reg-r1", rider_body.clone()).await;
    assert_eq!(st, StatusCode::CREATED, "{first}");
    let (st, again) = register("/v1/riders", "reg-r1", rider_body.clone()).await;
    assert_eq!(st, StatusCode::OK, "{again}");
    assert_eq!(again["rider"]["id"], "r-reg");
    let (st, _) = s
        .get("/v1/riders/me/profile", first["token"].as_str())
        .await;
    assert_eq!(st, StatusCode::UNAUTHORIZED);
    let (st, _) = s
        .get("/v1/riders/me/profile", again["token"].as_str())
        .await;
    assert_eq!(st, StatusCode::OK);
    // Without a key a repeat is still a 409 (nothing to say it is a retry).
    let (st, v) = s.post("/v1/riders", Some(&s.op), rider_body).await;
    assert_eq!(st, StatusCode::CONFLICT);
    assert_eq!(v["code"], "riders_pkey", "{v}");
    s.stop().await;
}
on_both!(
    a_registration_retried_with_its_key_is_the_same_subject_with_a_fresh_token,
    registration_retries
);

/// `POST /v1/tokens` retried with the same Idempotency-Key: one live token
/// (the lost answer's is revoked, a fresh one of the same role and subject is
/// answered, 200); another body under the key is a 422 that issues nothing;
/// without a key every request is a new token. A retry used to leave a
/// second live token that nobody held the secret of.
async fn token_retries(db: Db) {
    let s = Server::start(db).await;
    let (bike, _) = s.bike("b1", 0.6).await;
    let issue = |key, body| s.post_keyed("/v1/tokens", key, body);
    async fn live(s: &Server) -> usize {
        s.dump().await["api_tokens"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|t| t["revoked_at"].is_null())
            .count()
    }
    let body = json!({"role": "bike", "bike_id": bike});
    let (st, first) = issue("tok-1", body.clone()).await;
    assert_eq!(st, StatusCode::CREATED, "{first}");
    let live_after_first = live(&s).await;
    let (st, again) = issue("tok-1", body.clone()).await;
    assert_eq!(st, StatusCode::OK, "{again}");
    assert_eq!(again["role"], "bike");
    assert_ne!(again["token"], first["token"]);
    assert_eq!(
        live(&s).await,
        live_after_first,
        "still one live token from the key"
    );
    let commands = format!("/v1/bikes/{bike}/commands?wait_s=0");
    let (st, _) = s.get(&commands, first["token"].as_str()).await;
    assert_eq!(
        st,
        StatusCode::UNAUTHORIZED,
        "the lost answer's token is revoked"
    );
    let (st, _) = s.get(&commands, again["token"].as_str()).await;
    assert_eq!(st, StatusCode::OK, "the replayed token works");
    // Another request under the key changes nothing.
    let before = s.dump().await;
    let (st, v) = issue("tok-1", json!({"role": "operator"})).await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert_eq!(v["code"], "idempotency_key_reused", "{v}");
    assert_eq!(s.dump().await, before);
    // Without a key each request is a token of its own.
    let (st, _) = s.post("/v1/tokens", Some(&s.op), body.clone()).await;
    assert_eq!(st, StatusCode::CREATED);
    let (st, _) = s.post("/v1/tokens", Some(&s.op), body).await;
    assert_eq!(st, StatusCode::CREATED);
    assert_eq!(live(&s).await, live_after_first + 2);
    s.stop().await;
}
on_both!(
    a_token_request_retried_with_its_key_leaves_one_live_token,
    token_retries
);

/// A registration whose token cannot be stored registers nothing: the bike
/// and its token are one transaction. The test makes the database refuse
/// every token with a trigger of its own.
async fn registration_is_atomic(db: Db) {
    use sqlx::Connection;
    let s = Server::start(db).await;
    match db {
        Db::Postgres => {
            let mut c = sqlx::PgConnection::connect(s.db_url()).await.unwrap();
            sqlx::query(
                "CREATE FUNCTION no_tokens() RETURNS trigger LANGUAGE plpgsql AS
                 $$ BEGIN RAISE EXCEPTION 'no tokens today'; END $$",
            )
            .execute(&mut c)
            .await
            .unwrap();
            sqlx::query(
                "CREATE TRIGGER no_tokens BEFORE INSERT ON api_tokens
                 FOR EACH ROW EXECUTE FUNCTION no_tokens()",
            )
            .execute(&mut c)
            .await
            .unwrap();
            c.close().await.ok();
        }
        Db::Sqlite | Db::SqliteOneConnection => {
            let mut c = sqlx::SqliteConnection::connect(s.db_url().split('?').next().unwrap())
                .await
                .unwrap();
            sqlx::query(
                "CREATE TRIGGER no_tokens BEFORE INSERT ON api_tokens
                 BEGIN SELECT RAISE(ABORT, 'no tokens today'); END",
            )
            .execute(&mut c)
            .await
            .unwrap();
            c.close().await.ok();
        }
    }
    let before = s.dump().await;
    let (st, v) = s
        .post(
            "/v1/bikes",
            Some(&s.op),
            json!({"id": "b-half", "soc": 0.6, "lat": 45.07, "lon": 7.68}),
        )
        .await;
    assert!(st.is_server_error(), "{st} {v}");
    assert_eq!(v["code"], "internal", "{v}");
    let (st, v) = s
        .post("/v1/riders", Some(&s.op), json!({"id": "r-half"}))
        .await;
    assert!(st.is_server_error(), "{st} {v}");
    assert_eq!(v["code"], "internal", "{v}");
    assert_eq!(s.dump().await, before, "no bike or rider without its token");
    s.stop().await;
}
on_both!(
    a_registration_whose_token_fails_registers_nothing,
    registration_is_atomic
);

/// Made-up HTTP methods do not mint metrics series (each used to add lines
/// to `/metrics` for good), and every answer says `nosniff`.
async fn metrics_labels(db: Db) {
    let s = Server::start(db).await;
    for i in 0..5 {
        let m = Method::from_bytes(format!("XYZ{i:04}").as_bytes()).unwrap();
        let res = s
            .http
            .request(m, format!("{}/healthz", s.base))
            .send()
            .await
            .unwrap();
        assert_eq!(res.status(), StatusCode::METHOD_NOT_ALLOWED);
        assert_eq!(res.headers()["x-content-type-options"], "nosniff");
        let v: Value = res.json().await.unwrap();
        assert_eq!(v["code"], "method_not_allowed", "{v}");
    }
    let res = s
        .http
        .get(format!("{}/metrics", s.base))
        .send()
        .await
        .unwrap();
    assert_eq!(res.headers()["x-content-type-options"], "nosniff");
    let text = res.text().await.unwrap();
    assert!(!text.contains("XYZ"), "a made-up method became a label");
    assert!(text.contains("method=\"other\""), "counted under other");
    s.stop().await;
}
on_both!(made_up_methods_do_not_mint_metrics_series, metrics_labels);

/// A ride that ends without a lock report (force-closed by an operator)
/// brings the bike back into the public feed under a vehicle_id it did not
/// have before the trip: the feed cannot link the trip's start to its end.
async fn vehicle_id_rotates(db: Db) {
    let s = Server::start(db).await;
    let (bike, bike_tok) = s.bike("b-gbfs", 0.6).await;
    let (_, rider_tok) = s.rider("gail").await;
    let before = vehicle_ids(&s).await[0]["vehicle_id"].clone();
    let id = s.ride(&rider_tok, &bike, &bike_tok).await;
    assert!(vehicle_ids(&s).await.is_empty(), "hidden during the ride");
    let (st, v) = s.act(&id, "close", &s.op).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let after = vehicle_ids(&s).await;
    assert_eq!(after.len(), 1, "back in the feed");
    assert_ne!(
        after[0]["vehicle_id"], before,
        "the same id links the trip's ends"
    );
    s.stop().await;
}
on_both!(
    a_force_closed_ride_does_not_keep_its_vehicle_id,
    vehicle_id_rotates
);

/// The `Date` header is fleetd's clock, not the machine's: bikes stamp their
/// lock reports by it, and fleetd checks `ended_at` against its own clock. On
/// a manual clock (simulated time, as here) the machine's date got a real
/// bike's report refused as from the future.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_date_header_is_fleetds_clock() {
    let s = Server::start(Db::Sqlite).await;
    let date = |res: &reqwest::Response| {
        let v = res.headers()[reqwest::header::DATE]
            .to_str()
            .unwrap()
            .to_owned();
        chrono::DateTime::parse_from_rfc2822(&v).unwrap().to_utc()
    };
    let res = s
        .http
        .get(format!("{}/healthz", s.base))
        .send()
        .await
        .unwrap();
    assert_eq!(date(&res), super::common::t0());
    s.clock.advance(chrono::Duration::days(3)).unwrap();
    // Errors carry it too.
    let res = s
        .http
        .get(format!("{}/v1/nothing", s.base))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), StatusCode::NOT_FOUND);
    assert_eq!(date(&res), super::common::t0() + chrono::Duration::days(3));
    s.stop().await;
}

/// An operator closes a rental while it is `unlocking` (the unlock command may
/// already be on its way to the bike): its acknowledgement is a 409 with a
/// detail saying the lock stays closed, and changes nothing: no `trip_start`,
/// the rental stays `force_closed` and the bike free. (It was the idempotent
/// 200 of a force-closed ride, and the bike opened its lock for a ride no
/// rental covered.) A force-closed ride that did start still gets its 200.
async fn ack_after_force_close_before_start(db: Db) {
    let s = Server::start(db).await;
    let (bike, bike_tok) = s.bike("b1", 0.6).await;
    let (_, rider_tok) = s.rider("gil").await;
    let id = s.reserve(&rider_tok, &bike).await["id"]
        .as_str()
        .unwrap()
        .to_owned();
    let (st, v) = s.act(&id, "unlock", &rider_tok).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let (st, v) = s.act(&id, "close", &s.op).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "force_closed");
    let before = s.dump().await;
    let (st, ct, v) = s
        .call_full(
            Method::POST,
            &format!("/v1/rentals/{id}/unlocked"),
            Some(&bike_tok),
            Some(json!({})),
        )
        .await;
    assert_eq!(st, StatusCode::CONFLICT, "{v}");
    assert_eq!(ct, "application/problem+json");
    let detail = v["detail"].as_str().unwrap();
    assert!(
        detail.contains("before the ride started") && detail.contains("keep the lock closed"),
        "{v}"
    );
    assert_eq!(v["code"], "rental_closed_before_ride", "{v}");
    let after = s.dump().await;
    assert_eq!(after, before, "a refused acknowledgement changed state");
    assert!(
        !after["events"]
            .as_array()
            .unwrap()
            .iter()
            .any(|e| e["event_type"] == "trip_start"),
        "{after}"
    );
    let (_, v) = s.get(&format!("/v1/bikes/{bike}"), Some(&s.op)).await;
    assert_eq!(v["state"], "available", "{v}");

    // A ride that started and was then force-closed: a repeated
    // acknowledgement is still the harmless 200.
    let id2 = s.ride(&rider_tok, &bike, &bike_tok).await;
    let (st, v) = s.act(&id2, "close", &s.op).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let (st, v) = s.act(&id2, "unlocked", &bike_tok).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "force_closed");
    s.stop().await;
}
on_both!(
    an_acknowledgement_of_a_rental_closed_while_unlocking_is_a_409,
    ack_after_force_close_before_start
);

/// A late lock report (its rental closed mid-ride by an operator, or marked
/// lost) still completes its rental, but leaves the bike row alone when the
/// bike has news since: here the bike sent an idle report and went on a new
/// ride before the old report arrived. Before, the report wrote its old SoC,
/// position and a fresh public id over the bike on its new ride (and a lock
/// SoC sample at the current time). A second bike, lost and then reporting
/// idle without a new ride, keeps its newer idle report too.
async fn late_lock_report_after_a_new_ride(db: Db) {
    let s = Server::start_with(db, |c| {
        c.lost_contact_after = std::time::Duration::from_secs(3600)
    })
    .await;
    let (bike, bike_tok) = s.bike("b1", 0.6).await;
    let (_, first_tok) = s.rider("hal").await;
    let (_, second_tok) = s.rider("ida").await;
    let old = s.ride(&first_tok, &bike, &bike_tok).await;
    s.advance(600.0).await;
    let (st, v) = s.act(&old, "close", &s.op).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    s.advance(120.0).await;
    let (st, v) = s
        .post(
            &format!("/v1/bikes/{bike}/reports"),
            Some(&bike_tok),
            json!({"soc": 0.55, "lat": 45.08, "lon": 7.69}),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "available", "{v}");
    let new = s.ride(&second_tok, &bike, &bike_tok).await;
    s.advance(60.0).await;
    let bike_row = |d: &Value, id: &str| {
        d["bikes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|b| b["id"] == id)
            .cloned()
            .unwrap()
    };
    let before = s.dump().await;
    let (st, v) = s
        .post(
            &format!("/v1/rentals/{old}/lock"),
            Some(&bike_tok),
            lock_report(0.6, "2026-06-01T08:09:00Z"),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(
        v["state"], "completed",
        "the late report completes its rental"
    );
    let after = s.dump().await;
    assert_eq!(
        bike_row(&after, &bike),
        bike_row(&before, &bike),
        "the late report wrote over the bike on its new ride"
    );
    assert_eq!(after["bike_reports"], before["bike_reports"]);
    let (_, v) = s.get(&format!("/v1/rentals/{new}"), Some(&s.op)).await;
    assert_eq!(v["state"], "active", "{v}");
    let (_, p) = s.get("/v1/riders/me/profile", Some(&first_tok)).await;
    assert_eq!(
        p["ride_count"], 1,
        "the late report still updates the profile"
    );

    // Lost on a ride, then an idle report, no new ride: the idle report is
    // newer than the ride's end, and stays.
    let (b2, b2_tok) = s.bike("b2", 0.6).await;
    let (_, third_tok) = s.rider("jo").await;
    let lost = s.ride(&third_tok, &b2, &b2_tok).await;
    s.advance(3601.0).await;
    let (_, v) = s.get(&format!("/v1/rentals/{lost}"), Some(&s.op)).await;
    assert_eq!(v["state"], "lost_contact");
    let (st, v) = s
        .post(
            &format!("/v1/bikes/{b2}/reports"),
            Some(&b2_tok),
            json!({"soc": 0.4, "lat": 45.09, "lon": 7.7}),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let before = s.dump().await;
    let (st, v) = s
        .post(
            &format!("/v1/rentals/{lost}/lock"),
            Some(&b2_tok),
            lock_report(0.5, "2026-06-01T08:33:00Z"),
        )
        .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let after = s.dump().await;
    assert_eq!(bike_row(&after, &b2), bike_row(&before, &b2));
    assert_eq!(after["bike_reports"], before["bike_reports"]);
    s.stop().await;
}
on_both!(
    a_late_lock_report_leaves_a_bike_with_newer_news_alone,
    late_lock_report_after_a_new_ride
);

/// `GET /v1/bikes?state=S` lists exactly the bikes whose `state` is S: a
/// reserved bike that reports a fault is `reserved` (its rental comes
/// first), so it is under `reserved` and not also under `disabled`.
async fn bike_list_filters(db: Db) {
    let s = Server::start(db).await;
    let (b1, b1_tok) = s.bike("b1", 0.6).await;
    let (b2, b2_tok) = s.bike("b2", 0.6).await;
    s.bike("b3", 0.6).await;
    let (_, rider) = s.rider("fay").await;
    s.reserve(&rider, &b1).await;
    for (bike, tok) in [(&b1, &b1_tok), (&b2, &b2_tok)] {
        let (st, v) = s
            .post(
                &format!("/v1/bikes/{bike}/reports"),
                Some(tok),
                json!({"soc": 0.6, "lat": 45.07, "lon": 7.68, "fault": "E1"}),
            )
            .await;
        assert_eq!(st, StatusCode::OK, "{v}");
    }
    let mut seen = Vec::new();
    for state in [
        "available",
        "reserved",
        "in_use",
        "disabled",
        "lost_contact",
        "retired",
    ] {
        let (st, v) = s
            .get(&format!("/v1/bikes?state={state}"), Some(&s.op))
            .await;
        assert_eq!(st, StatusCode::OK, "{v}");
        for b in v["bikes"].as_array().unwrap() {
            assert_eq!(b["state"], state, "listed under {state}: {b}");
            seen.push(b["id"].as_str().unwrap().to_owned());
        }
    }
    seen.sort();
    assert_eq!(
        seen,
        ["b1", "b2", "b3"],
        "every bike under exactly one state"
    );
    s.stop().await;
}
on_both!(
    the_bike_list_filter_agrees_with_each_bikes_state,
    bike_list_filters
);

/// Cancelling a reservation past its deadline is a 410 that expires it,
/// whether or not the sweep has run (the clock is moved here in-process,
/// which runs no sweep), as an unlock is.
async fn cancel_after_deadline(db: Db) {
    let s = Server::start(db).await;
    let (bike, _) = s.bike("b1", 0.6).await;
    let (_, rider) = s.rider("gus").await;
    let id = s.reserve(&rider, &bike).await["id"]
        .as_str()
        .unwrap()
        .to_owned();
    s.clock.advance(chrono::Duration::minutes(16)).unwrap();
    let (st, v) = s.act(&id, "cancel", &rider).await;
    assert_eq!(st, StatusCode::GONE, "{v}");
    assert_eq!(v["code"], "reservation_expired", "{v}");
    let (_, v) = s.get(&format!("/v1/rentals/{id}"), Some(&rider)).await;
    assert_eq!(v["state"], "expired", "{v}");
    s.stop().await;
}
on_both!(
    a_cancel_past_the_deadline_is_a_410_that_expires_the_reservation,
    cancel_after_deadline
);
