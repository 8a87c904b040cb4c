//! Malformed and unauthorised requests: each gets the status openapi.yaml
//! documents and the `code` that names its cause, as problem+json valid by
//! the spec's Problem schema, never a 5xx, and the database is unchanged.

use reqwest::{Method, StatusCode};
use serde_json::{Value, json};

use super::common::{Db, Server, lock_report, psi};
use super::openapi::{spec, statuses, valid};
use crate::on_both;

/// Which credential a case sends.
#[derive(Debug, Clone, Copy)]
enum Tok {
    NoToken,
    Garbage,
    BasicScheme,
    Revoked,
    Expired,
    Operator,
    Rider1,
    Rider2,
    Rider3,
    Bike1,
    Bike2,
    Bike4,
    Bike5,
}

struct Case {
    name: &'static str,
    method: Method,
    template: &'static str,
    path: String,
    tok: Tok,
    content_type: Option<&'static str>,
    body: Option<String>,
    /// The status and the problem's `code`.
    expect: (u16, &'static str),
}

fn case(
    name: &'static str,
    method: Method,
    template: &'static str,
    path: impl Into<String>,
    tok: Tok,
    body: Option<Value>,
    expect: (u16, &'static str),
) -> Case {
    Case {
        name,
        method,
        template,
        path: path.into(),
        tok,
        content_type: body.as_ref().map(|_| "application/json"),
        body: body.map(|b| b.to_string()),
        expect,
    }
}

#[allow(clippy::too_many_arguments)]
fn raw(
    name: &'static str,
    method: Method,
    template: &'static str,
    path: impl Into<String>,
    tok: Tok,
    ct: Option<&'static str>,
    body: &str,
    expect: (u16, &'static str),
) -> Case {
    Case {
        name,
        method,
        template,
        path: path.into(),
        tok,
        content_type: ct,
        body: Some(body.to_owned()),
        expect,
    }
}

fn with(mut v: Value, ptr: &str, x: Value) -> Value {
    *v.pointer_mut(ptr).unwrap_or_else(|| panic!("{ptr}")) = x;
    v
}

fn without(mut v: Value, parent: &str, key: &str) -> Value {
    v.pointer_mut(parent)
        .unwrap()
        .as_object_mut()
        .unwrap()
        .remove(key);
    v
}

async fn table(db: Db) {
    let s = Server::start(db).await;
    let (b1, b1t) = s.bike("b1", 0.6).await;
    let (_b2, b2t) = s.bike("b2", 0.6).await;
    let (b3, _) = s.bike("b3", 0.6).await;
    let (b4, b4t) = s.bike("b4", 0.6).await;
    let (b5, b5t) = s.bike("b5", 0.6).await;
    let (r1, r1t) = s.rider("r1").await;
    let (_, r2t) = s.rider("r2").await;
    let (_, r3t) = s.rider("r3").await;
    let (_, r4t) = s.rider("r4").await;
    let (_, r5t) = s.rider("r5").await;
    // r3's reservation of b3 expires; r1 rides b1; r4 has completed a ride on b4; r5 holds b5.
    let expired = s.reserve(&r3t, &b3).await["id"]
        .as_str()
        .unwrap()
        .to_owned();
    s.advance(901.0).await;
    let active = s.ride(&r1t, &b1, &b1t).await;
    let done = s.ride(&r4t, &b4, &b4t).await;
    let (st, _) = s
        .post(
            &format!("/v1/rentals/{done}/lock"),
            Some(&b4t),
            lock_report(0.6, "2026-06-01T08:40:00Z"),
        )
        .await;
    assert_eq!(st, StatusCode::OK);
    let reserved = s.reserve(&r5t, &b5).await["id"]
        .as_str()
        .unwrap()
        .to_owned();
    // A revoked and an expired credential.
    let (_, t) = s
        .post(
            "/v1/tokens",
            Some(&s.op),
            json!({"role": "rider", "rider_id": r1}),
        )
        .await;
    let revoked = t["token"].as_str().unwrap().to_owned();
    s.call(
        Method::DELETE,
        &format!("/v1/tokens/{}", t["id"].as_str().unwrap()),
        Some(&s.op),
        None,
    )
    .await;
    let expired_tok = "sus_expired_token_for_tests".to_owned();
    let past = chrono::Utc::now().timestamp_millis() - 1000;
    s.state
        .store
        .create_token(
            &fleetd::db::NewToken {
                id: "tok_expired".into(),
                hash: fleetd::auth::hash_token(&expired_tok),
                role: "operator",
                rider_id: None,
                bike_id: None,
                created_at: past - 1000,
                expires_at: Some(past),
            },
            None,
            past - 1000,
        )
        .await
        .unwrap();

    let res = "/v1/reservations";
    let lock = format!("/v1/rentals/{active}/lock");
    let lk = "/v1/rentals/{id}/lock";
    let good = lock_report(0.61, "2026-06-01T09:00:00Z");
    let route =
        json!({"bike_id": "b2", "route": {"distance_m": 3000.0, "expected_duration_s": 600.0}});
    let big = format!(
        "{{\"bike_id\": \"b2\", \"pad\": \"{}\"}}",
        "x".repeat(300_000)
    );
    use Method as M;
    use Tok::*;
    let cases = vec![
        case(
            "no token",
            M::POST,
            "/v1/reservations",
            res,
            NoToken,
            Some(json!({"bike_id": "b2"})),
            (401, "token_missing"),
        ),
        case(
            "garbage token",
            M::POST,
            "/v1/reservations",
            res,
            Garbage,
            Some(json!({"bike_id": "b2"})),
            (401, "token_unknown"),
        ),
        case(
            "basic auth scheme",
            M::POST,
            "/v1/reservations",
            res,
            BasicScheme,
            Some(json!({"bike_id": "b2"})),
            (401, "token_missing"),
        ),
        case(
            "revoked token",
            M::POST,
            "/v1/reservations",
            res,
            Revoked,
            Some(json!({"bike_id": "b2"})),
            (401, "token_revoked"),
        ),
        case(
            "expired token",
            M::GET,
            "/v1/fleet/summary",
            "/v1/fleet/summary",
            Expired,
            None,
            (401, "token_expired"),
        ),
        case(
            "bike reserves",
            M::POST,
            "/v1/reservations",
            res,
            Bike1,
            Some(json!({"bike_id": "b2"})),
            (403, "wrong_role"),
        ),
        raw(
            "reservation as text/plain",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            Some("text/plain"),
            r#"{"bike_id":"b2"}"#,
            (415, "unsupported_media_type"),
        ),
        raw(
            "reservation without content type",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            None,
            r#"{"bike_id":"b2"}"#,
            (415, "unsupported_media_type"),
        ),
        raw(
            "reservation not JSON",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            Some("application/json"),
            "{bike_id: b2",
            (400, "bad_request"),
        ),
        case(
            "bike_id of the wrong type",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            Some(json!({"bike_id": 5})),
            (400, "bad_request"),
        ),
        case(
            "unknown field",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            Some(json!({"bike_id": "b2", "bogus": 1})),
            (400, "bad_request"),
        ),
        case(
            "missing bike_id",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            Some(json!({})),
            (400, "bad_request"),
        ),
        case(
            "bike_id with bad characters",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            Some(json!({"bike_id": "b 2; drop"})),
            (422, "invalid"),
        ),
        case(
            "unknown bike",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            Some(json!({"bike_id": "nobike"})),
            (404, "not_found"),
        ),
        case(
            "bike already rented",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            Some(json!({"bike_id": b1})),
            (409, "rentals_one_open_per_bike"),
        ),
        case(
            "rider already renting",
            M::POST,
            "/v1/reservations",
            res,
            Rider1,
            Some(json!({"bike_id": "b2"})),
            (409, "rentals_one_open_per_rider"),
        ),
        raw(
            "route distance NaN",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            Some("application/json"),
            r#"{"bike_id":"b2","route":{"distance_m":NaN,"expected_duration_s":600}}"#,
            (400, "bad_request"),
        ),
        raw(
            "route distance Infinity",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            Some("application/json"),
            r#"{"bike_id":"b2","route":{"distance_m":1e999,"expected_duration_s":600}}"#,
            (400, "bad_request"),
        ),
        case(
            "negative expected duration",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            Some(with(
                route.clone(),
                "/route/expected_duration_s",
                json!(-5.0),
            )),
            (422, "invalid"),
        ),
        case(
            "elevation not increasing",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            Some(
                json!({"bike_id": "b2", "route": {"distance_m": 3000.0, "expected_duration_s": 600.0,
                          "elevation": [{"s_m": 0.0, "z_m": 1.0}, {"s_m": 0.0, "z_m": 2.0}]}}),
            ),
            (422, "invalid"),
        ),
        case(
            "distance past the elevation profile's end",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            Some(
                json!({"bike_id": "b2", "route": {"distance_m": 3000.0, "expected_duration_s": 600.0,
                          "elevation": [{"s_m": 0.0, "z_m": 1.0}, {"s_m": 1000.0, "z_m": 2.0}]}}),
            ),
            (422, "invalid"),
        ),
        case(
            "elevation and gpx",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            Some(
                json!({"bike_id": "b2", "route": {"distance_m": 3000.0, "expected_duration_s": 600.0,
                          "elevation": [{"s_m": 0.0, "z_m": 1.0}, {"s_m": 9.0, "z_m": 2.0}], "gpx": "<gpx></gpx>"}}),
            ),
            (422, "invalid"),
        ),
        case(
            "gpx that is not GPX",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            Some(
                json!({"bike_id": "b2", "route": {"distance_m": 3000.0, "expected_duration_s": 600.0, "gpx": "hello"}}),
            ),
            (422, "invalid"),
        ),
        raw(
            "oversized body",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            Some("application/json"),
            &big,
            (413, "payload_too_large"),
        ),
        case(
            "rider reserves for another",
            M::POST,
            "/v1/reservations",
            res,
            Rider2,
            Some(json!({"bike_id": "b2", "rider_id": "r3"})),
            (403, "not_yours"),
        ),
        case(
            "operator reserves for nobody",
            M::POST,
            "/v1/reservations",
            res,
            Operator,
            Some(json!({"bike_id": "b2"})),
            (422, "invalid"),
        ),
        case(
            "lock without token",
            M::POST,
            lk,
            lock.clone(),
            NoToken,
            Some(good.clone()),
            (401, "token_missing"),
        ),
        case(
            "rider sends a lock report",
            M::POST,
            lk,
            lock.clone(),
            Rider1,
            Some(good.clone()),
            (403, "wrong_role"),
        ),
        case(
            "another bike's rental",
            M::POST,
            lk,
            lock.clone(),
            Bike2,
            Some(good.clone()),
            (403, "not_yours"),
        ),
        case(
            "unknown rental",
            M::POST,
            lk,
            "/v1/rentals/rnt_nope/lock",
            Bike1,
            Some(good.clone()),
            (404, "not_found"),
        ),
        // A bike learns the same of another bike's rental whatever it sends:
        // a report that is out of range, not of the schema, or not JSON is
        // refused as a good one is (403), not by what is wrong with it.
        case(
            "another bike's rental, SoC above one",
            M::POST,
            lk,
            lock.clone(),
            Bike2,
            Some(with(good.clone(), "/soc", json!(1.5))),
            (403, "not_yours"),
        ),
        case(
            "another bike's rental, ψ missing a value",
            M::POST,
            lk,
            lock.clone(),
            Bike2,
            Some(without(good.clone(), "/psi", "alpha_uphill_w")),
            (403, "not_yours"),
        ),
        raw(
            "another bike's rental, not JSON",
            M::POST,
            lk,
            lock.clone(),
            Bike2,
            Some("application/json"),
            "{soc",
            (403, "not_yours"),
        ),
        case(
            "unknown rental, SoC above one",
            M::POST,
            lk,
            "/v1/rentals/rnt_nope/lock",
            Bike1,
            Some(with(good.clone(), "/soc", json!(1.5))),
            (422, "invalid"),
        ),
        case(
            "SoC above one",
            M::POST,
            lk,
            lock.clone(),
            Bike1,
            Some(with(good.clone(), "/soc", json!(1.5))),
            (422, "invalid"),
        ),
        case(
            "SoC below zero",
            M::POST,
            lk,
            lock.clone(),
            Bike1,
            Some(with(good.clone(), "/soc", json!(-0.1))),
            (422, "invalid"),
        ),
        case(
            "negative duration",
            M::POST,
            lk,
            lock.clone(),
            Bike1,
            Some(with(good.clone(), "/duration_s", json!(-1.0))),
            (422, "invalid"),
        ),
        case(
            "ψ of the wrong version",
            M::POST,
            lk,
            lock.clone(),
            Bike1,
            Some(with(good.clone(), "/psi/version", json!(2))),
            (422, "invalid"),
        ),
        case(
            "ψ missing a value",
            M::POST,
            lk,
            lock.clone(),
            Bike1,
            Some(without(good.clone(), "/psi", "alpha_uphill_w")),
            (400, "bad_request"),
        ),
        case(
            "ψ with an extra value",
            M::POST,
            lk,
            lock.clone(),
            Bike1,
            Some(with(good.clone(), "/psi", {
                let mut p = psi(1.0);
                p["extra"] = json!(1);
                p
            })),
            (400, "bad_request"),
        ),
        case(
            "ψ as an array",
            M::POST,
            lk,
            lock.clone(),
            Bike1,
            Some(with(good.clone(), "/psi", json!([1, 2, 3, 4, 5, 6, 7, 8]))),
            (400, "bad_request"),
        ),
        case(
            "ψ regeneration of the wrong sign",
            M::POST,
            lk,
            lock.clone(),
            Bike1,
            Some(with(good.clone(), "/psi/beta_braking_w", json!(5.0))),
            (422, "invalid"),
        ),
        case(
            "SoC as a string",
            M::POST,
            lk,
            lock.clone(),
            Bike1,
            Some(with(good.clone(), "/soc", json!("0.5"))),
            (400, "bad_request"),
        ),
        case(
            "latitude out of range",
            M::POST,
            lk,
            lock.clone(),
            Bike1,
            Some(with(good.clone(), "/lat", json!(91.0))),
            (422, "invalid"),
        ),
        case(
            "end time not a time",
            M::POST,
            lk,
            lock.clone(),
            Bike1,
            Some(with(good.clone(), "/ended_at", json!("yesterday"))),
            (400, "bad_request"),
        ),
        case(
            "negative assistance energy",
            M::POST,
            lk,
            lock.clone(),
            Bike1,
            Some(with(good.clone(), "/energy/assist_wh", json!(-3.0))),
            (422, "invalid"),
        ),
        raw(
            "lock report as text/plain",
            M::POST,
            lk,
            lock.clone(),
            Bike1,
            Some("text/plain"),
            &good.to_string(),
            (415, "unsupported_media_type"),
        ),
        case(
            "a different report for a completed rental",
            M::POST,
            lk,
            format!("/v1/rentals/{done}/lock"),
            Bike4,
            Some(good.clone()),
            (409, "lock_report_differs"),
        ),
        case(
            "a completed rental of another bike",
            M::POST,
            lk,
            format!("/v1/rentals/{done}/lock"),
            Bike1,
            Some(good.clone()),
            (403, "not_yours"),
        ),
        case(
            "lock before the ride started",
            M::POST,
            lk,
            format!("/v1/rentals/{reserved}/lock"),
            Bike5,
            Some(good.clone()),
            (409, "rental_not_started"),
        ),
        case(
            "unlock an expired reservation",
            M::POST,
            "/v1/rentals/{id}/unlock",
            format!("/v1/rentals/{expired}/unlock"),
            Rider3,
            None,
            (410, "reservation_expired"),
        ),
        case(
            "unlock another rider's rental",
            M::POST,
            "/v1/rentals/{id}/unlock",
            format!("/v1/rentals/{active}/unlock"),
            Rider2,
            None,
            (404, "not_found"),
        ),
        case(
            "acknowledge another bike's unlock",
            M::POST,
            "/v1/rentals/{id}/unlocked",
            format!("/v1/rentals/{active}/unlocked"),
            Bike2,
            None,
            (403, "not_yours"),
        ),
        case(
            "acknowledge an unlock never asked",
            M::POST,
            "/v1/rentals/{id}/unlocked",
            format!("/v1/rentals/{reserved}/unlocked"),
            Bike5,
            None,
            (409, "unlock_not_requested"),
        ),
        case(
            "cancel a started ride",
            M::POST,
            "/v1/rentals/{id}/cancel",
            format!("/v1/rentals/{active}/cancel"),
            Rider1,
            None,
            (409, "rental_started"),
        ),
        case(
            "cancel an expired reservation",
            M::POST,
            "/v1/rentals/{id}/cancel",
            format!("/v1/rentals/{expired}/cancel"),
            Rider3,
            None,
            (410, "reservation_expired"),
        ),
        case(
            "close a completed rental",
            M::POST,
            "/v1/rentals/{id}/close",
            format!("/v1/rentals/{done}/close"),
            Operator,
            None,
            (409, "rental_closed"),
        ),
        case(
            "rider force-closes",
            M::POST,
            "/v1/rentals/{id}/close",
            format!("/v1/rentals/{active}/close"),
            Rider1,
            None,
            (403, "wrong_role"),
        ),
        case(
            "another rider's rental",
            M::GET,
            "/v1/rentals/{id}",
            format!("/v1/rentals/{active}"),
            Rider2,
            None,
            (404, "not_found"),
        ),
        case(
            "rider reads the fleet",
            M::GET,
            "/v1/fleet/summary",
            "/v1/fleet/summary",
            Rider1,
            None,
            (403, "wrong_role"),
        ),
        case(
            "summary window too short",
            M::GET,
            "/v1/fleet/summary",
            "/v1/fleet/summary?window_s=1",
            Operator,
            None,
            (422, "invalid"),
        ),
        case(
            "rider registers a bike",
            M::POST,
            "/v1/bikes",
            "/v1/bikes",
            Rider1,
            Some(json!({"soc": 0.5, "lat": 1.0, "lon": 1.0})),
            (403, "wrong_role"),
        ),
        case(
            "bike with SoC 2",
            M::POST,
            "/v1/bikes",
            "/v1/bikes",
            Operator,
            Some(json!({"soc": 2.0, "lat": 1.0, "lon": 1.0})),
            (422, "invalid"),
        ),
        case(
            "bike with a text latitude",
            M::POST,
            "/v1/bikes",
            "/v1/bikes",
            Operator,
            Some(json!({"soc": 0.5, "lat": "x", "lon": 1.0})),
            (400, "bad_request"),
        ),
        case(
            "bike of an unknown type",
            M::POST,
            "/v1/bikes",
            "/v1/bikes",
            Operator,
            Some(json!({"soc": 0.5, "lat": 1.0, "lon": 1.0, "bike_type": "tandem"})),
            (422, "invalid"),
        ),
        // Series-hybrid bikes are registered now (tests/api/series.rs); type
        // names are exact, as the column and the unlock command carry them.
        case(
            "bike type in the wrong case",
            M::POST,
            "/v1/bikes",
            "/v1/bikes",
            Operator,
            Some(json!({"soc": 0.5, "lat": 1.0, "lon": 1.0, "bike_type": "Series"})),
            (422, "invalid"),
        ),
        case(
            "duplicate bike id",
            M::POST,
            "/v1/bikes",
            "/v1/bikes",
            Operator,
            Some(json!({"id": "b2", "soc": 0.5, "lat": 1.0, "lon": 1.0})),
            (409, "bikes_pkey"),
        ),
        case(
            "retire a bike on a ride",
            M::DELETE,
            "/v1/bikes/{id}",
            format!("/v1/bikes/{b1}"),
            Operator,
            None,
            (409, "bike_has_open_rental"),
        ),
        case(
            "nearby with a text latitude",
            M::GET,
            "/v1/bikes/nearby",
            "/v1/bikes/nearby?lat=abc&lon=7",
            Rider2,
            None,
            (400, "bad_request"),
        ),
        case(
            "nearby latitude out of range",
            M::GET,
            "/v1/bikes/nearby",
            "/v1/bikes/nearby?lat=95&lon=7",
            Rider2,
            None,
            (422, "invalid"),
        ),
        case(
            "nearby radius NaN",
            M::GET,
            "/v1/bikes/nearby",
            "/v1/bikes/nearby?lat=45&lon=7&radius_m=NaN",
            Rider2,
            None,
            (422, "invalid"),
        ),
        case(
            "nearby without a position",
            M::GET,
            "/v1/bikes/nearby",
            "/v1/bikes/nearby",
            Rider2,
            None,
            (400, "bad_request"),
        ),
        case(
            "list bikes in an unknown state",
            M::GET,
            "/v1/bikes",
            "/v1/bikes?state=flying",
            Operator,
            None,
            (422, "invalid"),
        ),
        case(
            "idle report for another bike",
            M::POST,
            "/v1/bikes/{id}/reports",
            "/v1/bikes/b2/reports",
            Bike1,
            Some(json!({"soc": 0.5, "lat": 1.0, "lon": 1.0})),
            (403, "not_yours"),
        ),
        case(
            "idle report with SoC 1.1",
            M::POST,
            "/v1/bikes/{id}/reports",
            "/v1/bikes/b2/reports",
            Bike2,
            Some(json!({"soc": 1.1, "lat": 1.0, "lon": 1.0})),
            (422, "invalid"),
        ),
        case(
            "idle report during a ride",
            M::POST,
            "/v1/bikes/{id}/reports",
            "/v1/bikes/b1/reports",
            Bike1,
            Some(json!({"soc": 0.5, "lat": 1.0, "lon": 1.0})),
            (409, "bike_on_ride"),
        ),
        case(
            "long poll too long",
            M::GET,
            "/v1/bikes/{id}/commands",
            "/v1/bikes/b2/commands?wait_s=1000",
            Bike2,
            None,
            (422, "poll_window_too_long"),
        ),
        case(
            "long poll of negative length",
            M::GET,
            "/v1/bikes/{id}/commands",
            "/v1/bikes/b2/commands?wait_s=-1",
            Bike2,
            None,
            (422, "invalid"),
        ),
        case(
            "another bike's commands",
            M::GET,
            "/v1/bikes/{id}/commands",
            "/v1/bikes/b1/commands?wait_s=0",
            Bike2,
            None,
            (403, "not_yours"),
        ),
        case(
            "operator asks for 'my' profile",
            M::GET,
            "/v1/riders/me/profile",
            "/v1/riders/me/profile",
            Operator,
            None,
            (403, "wrong_role"),
        ),
        case(
            "another rider's profile",
            M::GET,
            "/v1/riders/{id}/profile",
            "/v1/riders/r1/profile",
            Rider2,
            None,
            (404, "not_found"),
        ),
        case(
            "history page too large",
            M::GET,
            "/v1/riders/me/rentals",
            "/v1/riders/me/rentals?limit=1000",
            Rider1,
            None,
            (422, "invalid"),
        ),
        case(
            "rider issues tokens",
            M::POST,
            "/v1/tokens",
            "/v1/tokens",
            Rider1,
            Some(json!({"role": "operator"})),
            (403, "wrong_role"),
        ),
        case(
            "token of an unknown role",
            M::POST,
            "/v1/tokens",
            "/v1/tokens",
            Operator,
            Some(json!({"role": "king"})),
            (422, "invalid"),
        ),
        case(
            "rider token without a rider",
            M::POST,
            "/v1/tokens",
            "/v1/tokens",
            Operator,
            Some(json!({"role": "rider"})),
            (422, "invalid"),
        ),
        case(
            "revoke an unknown token",
            M::DELETE,
            "/v1/tokens/{id}",
            "/v1/tokens/tok_nope",
            Operator,
            None,
            (404, "not_found"),
        ),
        case(
            "clock backwards",
            M::PUT,
            "/v1/clock",
            "/v1/clock",
            Operator,
            Some(json!({"now": "2020-01-01T00:00:00Z"})),
            (422, "invalid"),
        ),
        case(
            "clock by a rider",
            M::PUT,
            "/v1/clock",
            "/v1/clock",
            Rider1,
            Some(json!({"advance_s": 5})),
            (403, "wrong_role"),
        ),
        case(
            "events page of zero",
            M::GET,
            "/v1/events",
            "/v1/events?limit=0",
            Operator,
            None,
            (422, "invalid"),
        ),
        case(
            "events cursor not a number",
            M::GET,
            "/v1/events",
            "/v1/events?after=abc",
            Operator,
            None,
            (400, "bad_request"),
        ),
        case(
            "a rider named me (/v1/riders/me is the caller)",
            M::POST,
            "/v1/riders",
            "/v1/riders",
            Operator,
            Some(json!({"id": "me"})),
            (422, "invalid"),
        ),
        case(
            "a bike named nearby (GET /v1/bikes/nearby is the search: never read nor retired)",
            M::POST,
            "/v1/bikes",
            "/v1/bikes",
            Operator,
            Some(json!({"id": "nearby", "soc": 0.6, "lat": 45.07, "lon": 7.68})),
            (422, "invalid"),
        ),
        case(
            "a bike named .. (clients resolve the path segment away)",
            M::POST,
            "/v1/bikes",
            "/v1/bikes",
            Operator,
            Some(json!({"id": "..", "soc": 0.5, "lat": 1.0, "lon": 1.0})),
            (422, "invalid"),
        ),
        case(
            "register a rider twice",
            M::POST,
            "/v1/riders",
            "/v1/riders",
            Operator,
            Some(json!({"id": "r1"})),
            (409, "riders_pkey"),
        ),
        case(
            "dashboard panel without a token",
            M::GET,
            "/dashboard/panel",
            "/dashboard/panel",
            NoToken,
            None,
            (401, "token_missing"),
        ),
        case(
            "dashboard panel for a rider",
            M::GET,
            "/dashboard/panel",
            "/dashboard/panel",
            Rider1,
            None,
            (403, "wrong_role"),
        ),
        case(
            "dashboard with the token in the URL",
            M::GET,
            "/dashboard",
            "/dashboard?token=sus_0000",
            NoToken,
            None,
            (400, "bad_request"),
        ),
        case(
            "plan by a bike",
            M::POST,
            "/v1/plans",
            "/v1/plans",
            Bike1,
            Some(
                json!({"points": [{"s_m": 0.0, "z_m": 1.0}, {"s_m": 100.0, "z_m": 1.0}],
                        "duration_s": 30.0, "min_avg_speed_kmh": 12.0}),
            ),
            (403, "wrong_role"),
        ),
        case(
            "plan with s not increasing",
            M::POST,
            "/v1/plans",
            "/v1/plans",
            Rider1,
            Some(
                json!({"points": [{"s_m": 0.0, "z_m": 1.0}, {"s_m": 0.0, "z_m": 1.0}],
                        "duration_s": 30.0, "min_avg_speed_kmh": 12.0}),
            ),
            (422, "invalid"),
        ),
        case(
            "plan with a misspelt point field",
            M::POST,
            "/v1/plans",
            "/v1/plans",
            Rider1,
            Some(
                json!({"points": [{"s_m": 0.0, "z": 1.0, "z_m": 1.0}, {"s_m": 100.0, "z_m": 1.0}],
                        "duration_s": 30.0, "min_avg_speed_kmh": 12.0}),
            ),
            (400, "bad_request"),
        ),
        case(
            "plan a trillion metres up",
            M::POST,
            "/v1/plans",
            "/v1/plans",
            Rider1,
            Some(
                json!({"points": [{"s_m": 0.0, "z_m": 1e12}, {"s_m": 100.0, "z_m": 1e12}],
                        "duration_s": 30.0, "min_avg_speed_kmh": 12.0}),
            ),
            (422, "invalid"),
        ),
        case(
            "bike list with soc_min above soc_max",
            M::GET,
            "/v1/bikes",
            "/v1/bikes?soc_min=0.8&soc_max=0.2",
            Operator,
            None,
            (422, "invalid"),
        ),
    ];
    assert!(cases.len() >= 40);
    let spec = spec();
    let before = s.dump().await;
    let mut failures = Vec::new();
    for c in &cases {
        let mut req = s
            .http
            .request(c.method.clone(), format!("{}{}", s.base, c.path));
        req = match c.tok {
            NoToken => req,
            Garbage => req.bearer_auth("sus_0000"),
            BasicScheme => req.header("authorization", "Basic dXNlcjpwYXNz"),
            Revoked => req.bearer_auth(&revoked),
            Expired => req.bearer_auth(&expired_tok),
            Operator => req.bearer_auth(&s.op),
            Rider1 => req.bearer_auth(&r1t),
            Rider2 => req.bearer_auth(&r2t),
            Rider3 => req.bearer_auth(&r3t),
            Bike1 => req.bearer_auth(&b1t),
            Bike2 => req.bearer_auth(&b2t),
            Bike4 => req.bearer_auth(&b4t),
            Bike5 => req.bearer_auth(&b5t),
        };
        if let Some(ct) = c.content_type {
            req = req.header("content-type", ct);
        }
        if let Some(b) = &c.body {
            req = req.body(b.clone());
        }
        let res = req.send().await.unwrap();
        let st = res.status().as_u16();
        let ct = res
            .headers()
            .get("content-type")
            .map(|v| v.to_str().unwrap().to_owned())
            .unwrap_or_default();
        // RFC 9110: a 401 names the scheme that would be accepted.
        let challenge = res
            .headers()
            .get("www-authenticate")
            .map(|v| v.to_str().unwrap().to_owned());
        let body: Value = serde_json::from_str(&res.text().await.unwrap()).unwrap_or(Value::Null);
        let documented = statuses(&spec, c.method.as_str(), c.template);
        if (st, body["code"].as_str().unwrap_or_default()) != c.expect
            || ct != "application/problem+json"
            || !documented.contains(&st)
            || body["status"] != json!(st)
            || !body["detail"].is_string()
            || !valid(&spec, "Problem", &body)
            || st >= 500
            || (st == 401)
                != challenge
                    .as_deref()
                    .is_some_and(|c| c.starts_with("Bearer"))
        {
            failures.push(format!(
                "{}: {} {} → {st} {ct} {body} (want {:?}, documented {documented:?})",
                c.name, c.method, c.path, c.expect
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
    assert_eq!(
        s.dump().await,
        before,
        "a rejected request changed the database"
    );
    s.stop().await;
}
on_both!(
    malformed_and_unauthorised_requests_get_their_documented_status_and_change_nothing,
    table
);
