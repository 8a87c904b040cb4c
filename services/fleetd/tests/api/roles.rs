//! Authorisation comes first: on every role-restricted endpoint that reads a
//! query, a body or an `Idempotency-Key`, a caller who may not call it is
//! refused (403, or the 404 of a rider whose existence is private) whatever
//! it sends, so it learns nothing of how its request would have been
//! validated; the caller who may gets the 400 or 422 of the same request.
//! Handlers used to parse and validate first: a bike posting a malformed
//! reservation got a 422.

use std::collections::BTreeMap;

use reqwest::Method;
use serde_json::{Value, json};

use super::common::{Db, Server, lock_report};
use super::openapi::{spec, statuses, valid};
use crate::on_both;

/// Something that makes a request invalid for every caller.
enum Bad {
    /// A body of the wrong shape (400) or with a value out of range (422).
    Body(Value),
    /// A query (appended to the path) that does not parse (400) or is out of range (422).
    Query(&'static str),
    /// A valid body sent with a malformed `Idempotency-Key`, longer than
    /// 128 characters (400).
    Key(Value),
}

/// A role-restricted endpoint, who may call it, who may not, and requests
/// that are invalid for everyone, each with the status (400 or 422) the
/// callers who may call it get.
struct Endpoint {
    method: Method,
    /// The path as openapi.yaml names it.
    template: &'static str,
    path: String,
    /// Who may call it (names of `callers`).
    allowed: &'static [&'static str],
    /// Who may not, and the code each is refused with.
    refused: &'static [(&'static str, &'static str)],
    bad: Vec<(Bad, u16)>,
}

fn endpoint(
    method: Method,
    template: &'static str,
    path: impl Into<String>,
    allowed: &'static [&'static str],
    refused: &'static [(&'static str, &'static str)],
    bad: Vec<(Bad, u16)>,
) -> Endpoint {
    Endpoint {
        method,
        template,
        path: path.into(),
        allowed,
        refused,
        bad,
    }
}

/// The code of each status this test expects.
fn code_of(status: u16) -> &'static str {
    match status {
        400 => "bad_request",
        422 => "invalid",
        other => panic!("no generic code expected for {other}"),
    }
}

/// The status of each refusal code this test expects.
fn status_of(code: &str) -> u16 {
    match code {
        "wrong_role" | "not_yours" => 403,
        "not_found" => 404,
        other => panic!("no refusal {other} expected"),
    }
}

async fn roles_first(db: Db) {
    let s = Server::start(db).await;
    let (b1, b1t) = s.bike("b1", 0.6).await;
    let (_, b2t) = s.bike("b2", 0.6).await;
    let (_, r1t) = s.rider("r1").await;
    let (_, r2t) = s.rider("r2").await;
    let active = s.ride(&r1t, &b1, &b1t).await;
    let callers: BTreeMap<&str, &str> = [
        ("operator", s.op.as_str()),
        ("rider r1", r1t.as_str()),
        ("rider r2", r2t.as_str()),
        ("bike b1", b1t.as_str()),
        ("bike b2", b2t.as_str()),
    ]
    .into();

    const OP: &[&str] = &["operator"];
    const NOT_OP: &[(&str, &str)] = &[("rider r1", "wrong_role"), ("bike b1", "wrong_role")];
    const RIDERS_OP: &[&str] = &["rider r1", "operator"];
    const NOT_BIKES: &[(&str, &str)] = &[("bike b1", "wrong_role")];
    // b2's own endpoints: another bike is not b2, the others are no bike.
    const B2: &[&str] = &["bike b2"];
    const NOT_B2: &[(&str, &str)] = &[
        ("rider r1", "wrong_role"),
        ("operator", "wrong_role"),
        ("bike b1", "not_yours"),
    ];
    let mut bad_report = lock_report(0.6, "2026-06-01T08:20:00Z");
    bad_report["soc"] = json!(1.5);
    let flat = json!([{"s_m": 0.0, "z_m": 1.0}, {"s_m": 0.0, "z_m": 1.0}]);
    use Bad::{Body, Key, Query};
    use Method as M;
    let endpoints = vec![
        endpoint(
            M::PUT,
            "/v1/clock",
            "/v1/clock",
            OP,
            NOT_OP,
            vec![
                (Body(json!({"advance_s": "soon"})), 400),
                (Body(json!({"advance_s": -1.0})), 422),
            ],
        ),
        endpoint(
            M::POST,
            "/v1/tokens",
            "/v1/tokens",
            OP,
            NOT_OP,
            vec![
                (Body(json!({"role": 5})), 400),
                (Body(json!({"role": "king"})), 422),
                (Key(json!({"role": "operator"})), 400),
            ],
        ),
        endpoint(
            M::POST,
            "/v1/riders",
            "/v1/riders",
            OP,
            NOT_OP,
            vec![
                (Body(json!({"name": 5})), 400),
                (Body(json!({"id": "me"})), 422),
                (Key(json!({})), 400),
            ],
        ),
        endpoint(
            M::POST,
            "/v1/bikes",
            "/v1/bikes",
            OP,
            NOT_OP,
            vec![
                (Body(json!({"soc": "full", "lat": 45.0, "lon": 7.0})), 400),
                (Body(json!({"soc": 2.0, "lat": 45.0, "lon": 7.0})), 422),
                (Key(json!({"soc": 0.5, "lat": 45.0, "lon": 7.0})), 400),
            ],
        ),
        endpoint(
            M::POST,
            "/v1/bikes/{id}/reports",
            "/v1/bikes/b2/reports",
            B2,
            NOT_B2,
            vec![
                (Body(json!({"soc": "full", "lat": 45.0, "lon": 7.0})), 400),
                (Body(json!({"soc": 1.5, "lat": 45.0, "lon": 7.0})), 422),
            ],
        ),
        // The rental's own rider may not lock it either.
        endpoint(
            M::POST,
            "/v1/rentals/{id}/lock",
            format!("/v1/rentals/{active}/lock"),
            &["bike b1"],
            &[("rider r1", "wrong_role"), ("operator", "wrong_role")],
            vec![
                (Body(json!({"soc": "empty"})), 400),
                (Body(bad_report), 422),
            ],
        ),
        endpoint(
            M::POST,
            "/v1/plans",
            "/v1/plans",
            RIDERS_OP,
            NOT_BIKES,
            vec![
                (
                    Body(json!({"points": 5, "duration_s": 30.0, "min_avg_speed_kmh": 12.0})),
                    400,
                ),
                (
                    Body(json!({"points": flat, "duration_s": 30.0, "min_avg_speed_kmh": 12.0})),
                    422,
                ),
            ],
        ),
        endpoint(
            M::POST,
            "/v1/reservations",
            "/v1/reservations",
            &["rider r2"],
            NOT_BIKES,
            vec![
                (Body(json!({"bike_id": 5})), 400),
                (Body(json!({"bike_id": "b 2; drop"})), 422),
                (Key(json!({"bike_id": "b2"})), 400),
            ],
        ),
        // A rider may reserve, but not for another rider: that is said before
        // the values are looked at.
        endpoint(
            M::POST,
            "/v1/reservations",
            "/v1/reservations",
            OP,
            &[("rider r2", "not_yours"), ("bike b1", "wrong_role")],
            vec![(Body(json!({"bike_id": "b 2; drop", "rider_id": "r1"})), 422)],
        ),
        endpoint(
            M::GET,
            "/v1/bikes",
            "/v1/bikes",
            OP,
            NOT_OP,
            vec![(Query("?limit=many"), 400), (Query("?limit=0"), 422)],
        ),
        endpoint(
            M::GET,
            "/v1/bikes/nearby",
            "/v1/bikes/nearby",
            RIDERS_OP,
            NOT_BIKES,
            vec![
                (Query("?lat=north&lon=7"), 400),
                (Query("?lat=95&lon=7"), 422),
            ],
        ),
        endpoint(
            M::GET,
            "/v1/bikes/{id}",
            "/v1/bikes/b2",
            &["operator", "bike b2"],
            &[("rider r1", "wrong_role"), ("bike b1", "not_yours")],
            vec![(Query("?history=all"), 400), (Query("?history=5000"), 422)],
        ),
        endpoint(
            M::GET,
            "/v1/bikes/{id}/commands",
            "/v1/bikes/b2/commands",
            B2,
            NOT_B2,
            vec![(Query("?wait_s=long"), 400), (Query("?wait_s=-1"), 422)],
        ),
        endpoint(
            M::GET,
            "/v1/fleet/summary",
            "/v1/fleet/summary",
            OP,
            NOT_OP,
            vec![(Query("?window_s=day"), 400), (Query("?window_s=1"), 422)],
        ),
        endpoint(
            M::GET,
            "/v1/events",
            "/v1/events",
            OP,
            NOT_OP,
            vec![(Query("?after=start"), 400), (Query("?limit=0"), 422)],
        ),
        endpoint(
            M::GET,
            "/v1/riders/me/rentals",
            "/v1/riders/me/rentals",
            &["rider r1"],
            &[("operator", "wrong_role"), ("bike b1", "wrong_role")],
            vec![(Query("?limit=all"), 400), (Query("?limit=1000"), 422)],
        ),
        // Another rider's history is the 404 of a rider who does not exist.
        endpoint(
            M::GET,
            "/v1/riders/{id}/rentals",
            "/v1/riders/r1/rentals",
            &["operator", "rider r1"],
            &[("rider r2", "not_found"), ("bike b1", "wrong_role")],
            vec![(Query("?limit=all"), 400), (Query("?limit=1000"), 422)],
        ),
    ];
    let spec = spec();
    let before = s.dump().await;
    let mut failures = Vec::new();
    for e in &endpoints {
        let documented = statuses(&spec, e.method.as_str(), e.template);
        for (bad, invalid) in &e.bad {
            let expected = e
                .refused
                .iter()
                .map(|(who, code)| (*who, status_of(code), *code))
                .chain(
                    e.allowed
                        .iter()
                        .map(|who| (*who, *invalid, code_of(*invalid))),
                );
            for (who, status, code) in expected {
                let path = match bad {
                    Query(q) => format!("{}{q}", e.path),
                    _ => e.path.clone(),
                };
                let mut req = s
                    .http
                    .request(e.method.clone(), format!("{}{path}", s.base))
                    .bearer_auth(callers[who]);
                req = match bad {
                    Body(b) => req.json(b),
                    Query(_) => req,
                    Key(b) => req.header("idempotency-key", "k".repeat(129)).json(b),
                };
                let res = req.send().await.unwrap();
                let st = res.status().as_u16();
                let body: Value = res.json().await.unwrap_or(Value::Null);
                if st != status
                    || body["code"] != code
                    || !documented.contains(&st)
                    || !valid(&spec, "Problem", &body)
                {
                    let sent = match bad {
                        Body(b) => format!("body {b}"),
                        Query(_) => "query".to_owned(),
                        Key(b) => format!("a bad Idempotency-Key, body {b}"),
                    };
                    failures.push(format!(
                        "{who}: {} {path} with {sent} → {st} {body} \
                         (want {status} {code}, documented {documented:?})",
                        e.method
                    ));
                }
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} answers were not as expected:\n{}",
        failures.len(),
        failures.join("\n")
    );
    assert_eq!(
        s.dump().await,
        before,
        "a refused request changed the database"
    );
    s.stop().await;
}
on_both!(
    a_caller_of_the_wrong_role_is_refused_before_its_query_or_body_is_read,
    roles_first
);
