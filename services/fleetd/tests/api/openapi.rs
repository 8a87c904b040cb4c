//! openapi.yaml and the router agree: every documented operation exists, every
//! route is documented, and real answers match the documented statuses and schemas.

use std::collections::BTreeSet;
use std::path::Path;

use reqwest::{Method, StatusCode};
use serde_json::{Value, json};

use super::common::{Db, Server, lock_report};

/// The OpenAPI document as JSON.
pub fn spec() -> Value {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../openapi.yaml"))
        .unwrap();
    let y: serde_yaml::Value = serde_yaml::from_str(&text).unwrap();
    serde_json::to_value(y).unwrap()
}

/// (method, path template) of every documented operation.
pub fn documented(spec: &Value) -> BTreeSet<(String, String)> {
    let mut out = BTreeSet::new();
    for (path, item) in spec["paths"].as_object().unwrap() {
        for (m, _) in item.as_object().unwrap() {
            out.insert((m.to_uppercase(), path.clone()));
        }
    }
    out
}

/// The statuses documented for an operation.
pub fn statuses(spec: &Value, method: &str, path: &str) -> BTreeSet<u16> {
    spec["paths"][path][method.to_lowercase()]["responses"]
        .as_object()
        .unwrap_or_else(|| panic!("{method} {path} is not documented"))
        .keys()
        .map(|k| k.parse().unwrap())
        .collect()
}

/// Routes registered in the source: `.route("PATH", get(..).post(..))`.
fn routes_in_source() -> BTreeSet<(String, String)> {
    let mut out = BTreeSet::new();
    let mut stack = vec![Path::new(env!("CARGO_MANIFEST_DIR")).join("src")];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            let text = std::fs::read_to_string(&p).unwrap();
            let mut rest = text.as_str();
            while let Some(i) = rest.find(".route(\"") {
                rest = &rest[i + 8..];
                let end = rest.find('"').unwrap();
                let path = rest[..end].to_owned();
                // The method list runs to the closing parenthesis of `.route(`.
                let mut depth = 1;
                let mut j = end + 1;
                let bytes = rest.as_bytes();
                while depth > 0 {
                    match bytes[j] {
                        b'(' => depth += 1,
                        b')' => depth -= 1,
                        _ => {}
                    }
                    j += 1;
                }
                let call = &rest[end + 1..j];
                for m in ["get", "post", "put", "delete", "patch"] {
                    let direct =
                        call.contains(&format!(" {m}(")) || call.contains(&format!("\n{m}("));
                    let chained = call.contains(&format!(".{m}("));
                    let first = call
                        .trim_start_matches([',', ' ', '\n'])
                        .starts_with(&format!("{m}("));
                    if direct || chained || first {
                        out.insert((m.to_uppercase(), path.clone()));
                    }
                }
            }
        }
    }
    out
}

#[test]
fn the_spec_is_openapi_3_1_with_schemas_and_status_tables() {
    let s = spec();
    assert_eq!(s["openapi"], "3.1.0");
    for (m, p) in documented(&s) {
        let op = &s["paths"][&p][m.to_lowercase()];
        assert!(op["summary"].is_string(), "{m} {p}: summary");
        let responses = op["responses"].as_object().unwrap();
        assert!(!responses.is_empty(), "{m} {p}: responses");
        for (code, r) in responses {
            let r = if let Some(rf) = r["$ref"].as_str() {
                &s["components"]["responses"][rf.rsplit('/').next().unwrap()]
            } else {
                r
            };
            assert!(r["description"].is_string(), "{m} {p} {code}: description");
            if code != "204" {
                let content = r["content"]
                    .as_object()
                    .unwrap_or_else(|| panic!("{m} {p} {code}: content"));
                for (ct, c) in content {
                    assert!(c["schema"].is_object(), "{m} {p} {code} {ct}: schema");
                    if code.starts_with('4') || code.starts_with('5') {
                        assert_eq!(ct, "application/problem+json", "{m} {p} {code}");
                    }
                }
            }
        }
        if m == "POST" || m == "PUT" {
            let has_body = op["requestBody"]["content"]["application/json"]["schema"].is_object();
            let statuses: Vec<&String> = responses.keys().collect();
            // Operations that read a JSON body document 400, 413 and 415.
            if has_body {
                for c in ["400", "413", "415", "422"] {
                    assert!(
                        statuses.contains(&&c.to_owned()),
                        "{m} {p} reads a body: document {c}"
                    );
                }
            }
        }
        if op["security"] != json!([]) {
            assert!(
                responses.contains_key("401"),
                "{m} {p}: authenticated operations document 401"
            );
        }
    }
}

/// The codes of the Problem schema's table: (code, status) of each row.
fn documented_code_rows(spec: &Value) -> Vec<(String, u16)> {
    let text = spec["components"]["schemas"]["Problem"]["properties"]["code"]["description"]
        .as_str()
        .expect("Problem.code has a description");
    text.lines()
        .filter_map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            let code = cells.get(1)?.strip_prefix('`')?.strip_suffix('`')?;
            Some((code.to_owned(), cells.get(2)?.parse().ok()?))
        })
        .collect()
}

/// Every code the server can send (its one table, `Code::ALL`) is in the
/// Problem schema's enum and its table with the same status, and in
/// docs/FLEETD.md; and the spec documents no code the server does not send.
#[test]
fn every_problem_code_is_documented_and_every_documented_code_is_sent() {
    use fleetd::http::error::Code;
    let spec = spec();
    let sent: BTreeSet<String> = Code::ALL.iter().map(|c| c.as_str().to_owned()).collect();
    let listed: BTreeSet<String> =
        spec["components"]["schemas"]["Problem"]["properties"]["code"]["enum"]
            .as_array()
            .expect("Problem.code has an enum")
            .iter()
            .map(|v| v.as_str().unwrap().to_owned())
            .collect();
    let undocumented: Vec<_> = sent.difference(&listed).collect();
    let never_sent: Vec<_> = listed.difference(&sent).collect();
    assert!(
        undocumented.is_empty(),
        "codes missing from openapi.yaml's Problem.code enum: {undocumented:?}"
    );
    assert!(
        never_sent.is_empty(),
        "openapi.yaml lists codes the server never sends: {never_sent:?}"
    );
    let table: std::collections::BTreeMap<String, u16> =
        documented_code_rows(&spec).into_iter().collect();
    for c in Code::ALL {
        assert_eq!(
            table.get(c.as_str()),
            Some(&c.status().as_u16()),
            "{c}: the Problem.code table gives another status, or none"
        );
    }
    assert_eq!(table.len(), sent.len(), "a code is in the table twice");
    let guide =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/FLEETD.md"))
            .unwrap();
    for c in Code::ALL {
        assert!(
            guide.contains(&format!("`{c}`")),
            "docs/FLEETD.md does not name the code {c}"
        );
    }
}

#[test]
fn every_route_is_documented_and_every_documented_operation_is_routed() {
    let doc = documented(&spec());
    let src = routes_in_source();
    let undocumented: Vec<_> = src.difference(&doc).collect();
    let unrouted: Vec<_> = doc.difference(&src).collect();
    assert!(
        undocumented.is_empty(),
        "routes missing from openapi.yaml: {undocumented:?}"
    );
    assert!(
        unrouted.is_empty(),
        "openapi.yaml operations with no route: {unrouted:?}"
    );
}

fn concrete(path: &str) -> String {
    path.replace("{id}", "nope")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_live_router_answers_every_documented_operation_with_a_documented_status() {
    let spec = spec();
    let s = Server::start(Db::Sqlite).await;
    for (m, p) in documented(&spec) {
        let method = Method::from_bytes(m.as_bytes()).unwrap();
        let (st, ct, body) = s
            .call_full(method, &concrete(&p), None, Some(json!({})))
            .await;
        assert_ne!(st, StatusCode::METHOD_NOT_ALLOWED, "{m} {p} is not routed");
        assert!(
            !(st == StatusCode::NOT_FOUND && body["detail"] == "no such resource"),
            "{m} {p} is not routed"
        );
        assert!(
            statuses(&spec, &m, &p).contains(&st.as_u16()),
            "{m} {p} answered {st}, not documented"
        );
        if !st.is_success() {
            assert_eq!(ct, "application/problem+json", "{m} {p}");
            assert!(valid(&spec, "Problem", &body), "{m} {p}: {body}");
        }
    }
    s.stop().await;
}

/// Validate `value` against a schema of the spec's components.
fn check_schema(spec: &Value, schema: &Value, value: &Value, what: &str) {
    let mut root = schema.clone();
    if let Some(o) = root.as_object_mut() {
        o.insert("components".into(), spec["components"].clone());
    } else {
        return;
    }
    let v = jsonschema::options()
        .with_draft(jsonschema::Draft::Draft202012)
        .should_validate_formats(true)
        .build(&root)
        .unwrap_or_else(|e| panic!("{what}: bad schema: {e}"));
    let errors: Vec<String> = v
        .iter_errors(value)
        .map(|e| format!("{} at {}", e, e.instance_path))
        .collect();
    assert!(errors.is_empty(), "{what}: {errors:?}\n{value}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn answers_match_the_documented_schemas() {
    let spec = spec();
    let s = Server::start(Db::Sqlite).await;
    let op = s.op.clone();
    let (bike, bike_tok) = s.bike("b1", 0.4).await;
    let (rider, rider_tok) = s.rider("gina").await;
    let r = s.reserve(&rider_tok, &bike).await;
    let id = r["id"].as_str().unwrap().to_owned();
    s.post(
        &format!("/v1/rentals/{id}/unlock"),
        Some(&rider_tok),
        json!({}),
    )
    .await;
    type Call<'a> = (&'a str, &'a str, String, Option<&'a str>, Option<Value>);
    let calls: Vec<Call> = vec![
        ("GET", "/healthz", "/healthz".into(), None, None),
        ("GET", "/readyz", "/readyz".into(), None, None),
        ("GET", "/v1/clock", "/v1/clock".into(), None, None),
        (
            "POST",
            "/v1/plans",
            "/v1/plans".into(),
            Some(&rider_tok),
            Some(
                json!({"points": [{"s_m": 0.0, "z_m": 10.0}, {"s_m": 120.0, "z_m": 11.0}],
                        "duration_s": 30.0, "min_avg_speed_kmh": 12.0, "exact": true}),
            ),
        ),
        (
            "GET",
            "/v1/bikes/{id}/commands",
            format!("/v1/bikes/{bike}/commands?wait_s=0"),
            Some(&bike_tok),
            None,
        ),
        (
            "POST",
            "/v1/rentals/{id}/unlocked",
            format!("/v1/rentals/{id}/unlocked"),
            Some(&bike_tok),
            Some(json!({})),
        ),
        (
            "GET",
            "/v1/rentals/{id}",
            format!("/v1/rentals/{id}"),
            Some(&rider_tok),
            None,
        ),
        (
            "POST",
            "/v1/rentals/{id}/lock",
            format!("/v1/rentals/{id}/lock"),
            Some(&bike_tok),
            Some(lock_report(0.41, "2026-06-01T08:20:00Z")),
        ),
        (
            "GET",
            "/v1/riders/me/profile",
            "/v1/riders/me/profile".into(),
            Some(&rider_tok),
            None,
        ),
        (
            "GET",
            "/v1/riders/me/rentals",
            "/v1/riders/me/rentals".into(),
            Some(&rider_tok),
            None,
        ),
        (
            "GET",
            "/v1/riders/{id}",
            format!("/v1/riders/{rider}"),
            Some(&op),
            None,
        ),
        (
            "GET",
            "/v1/riders/{id}/profile",
            format!("/v1/riders/{rider}/profile"),
            Some(&op),
            None,
        ),
        (
            "GET",
            "/v1/riders/{id}/rentals",
            format!("/v1/riders/{rider}/rentals"),
            Some(&op),
            None,
        ),
        (
            "GET",
            "/v1/bikes",
            "/v1/bikes?limit=10".into(),
            Some(&op),
            None,
        ),
        (
            "GET",
            "/v1/bikes/nearby",
            "/v1/bikes/nearby?lat=45.07&lon=7.68".into(),
            Some(&rider_tok),
            None,
        ),
        (
            "GET",
            "/v1/bikes/{id}",
            format!("/v1/bikes/{bike}"),
            Some(&op),
            None,
        ),
        (
            "POST",
            "/v1/bikes/{id}/reports",
            format!("/v1/bikes/{bike}/reports"),
            Some(&bike_tok),
            Some(json!({"soc": 0.4, "lat": 45.0, "lon": 7.0})),
        ),
        (
            "GET",
            "/v1/fleet/summary",
            "/v1/fleet/summary".into(),
            Some(&op),
            None,
        ),
        ("GET", "/v1/events", "/v1/events".into(), Some(&op), None),
        (
            "POST",
            "/v1/tokens",
            "/v1/tokens".into(),
            Some(&op),
            Some(json!({"role": "operator", "expires_in_s": 60})),
        ),
        (
            "PUT",
            "/v1/clock",
            "/v1/clock".into(),
            Some(&op),
            Some(json!({"advance_s": 1})),
        ),
        (
            "POST",
            "/v1/reservations",
            "/v1/reservations".into(),
            Some(&rider_tok),
            Some(json!({"bike_id": "b1"})),
        ),
        (
            "GET",
            "/gbfs/v3/gbfs.json",
            "/gbfs/v3/gbfs.json".into(),
            None,
            None,
        ),
        (
            "GET",
            "/gbfs/v3/vehicle_status.json",
            "/gbfs/v3/vehicle_status.json".into(),
            None,
            None,
        ),
    ];
    for (m, tpl, path, tok, body) in calls {
        let method = Method::from_bytes(m.as_bytes()).unwrap();
        let (st, ct, v) = s.call_full(method, &path, tok, body).await;
        assert!(
            statuses(&spec, m, tpl).contains(&st.as_u16()),
            "{m} {path}: {st} not documented: {v}"
        );
        let resp = &spec["paths"][tpl][m.to_lowercase()]["responses"][st.as_u16().to_string()];
        let ct_key = ct.split(';').next().unwrap().to_owned();
        let schema = &resp["content"][&ct_key]["schema"];
        assert!(schema.is_object(), "{m} {path}: no schema for {st} {ct}");
        check_schema(&spec, schema, &v, &format!("{m} {path} {st}"));
    }
    s.stop().await;
}

/// Whether `value` is valid for the component schema `name`.
pub fn valid(spec: &Value, name: &str, value: &Value) -> bool {
    let root =
        json!({"$ref": format!("#/components/schemas/{name}"), "components": spec["components"]});
    jsonschema::options()
        .with_draft(jsonschema::Draft::Draft202012)
        .build(&root)
        .unwrap_or_else(|e| panic!("{name}: bad schema: {e}"))
        .is_valid(value)
}

/// Request bodies the server takes are valid by the spec, and the ones it
/// refuses for their shape are not: a client generated from the spec could
/// not send `PUT /v1/clock` at all when both of its fields were required.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn request_bodies_the_server_takes_are_valid_by_the_spec() {
    let spec = spec();
    let s = Server::start(Db::Sqlite).await;
    let taken = [
        ("PUT", "/v1/clock", "SetClock", json!({"advance_s": 60.0})),
        (
            "PUT",
            "/v1/clock",
            "SetClock",
            json!({"now": "2026-06-02T00:00:00Z"}),
        ),
        ("POST", "/v1/riders", "NewRider", json!({})),
        ("POST", "/v1/riders", "NewRider", json!({"name": "Ida"})),
        // `maxLength: 200` counts characters (JSON Schema), not UTF-8 bytes:
        // 200 of `é` are 400 bytes, and the server refused them.
        (
            "POST",
            "/v1/riders",
            "NewRider",
            json!({"name": "é".repeat(200)}),
        ),
    ];
    for (m, p, schema, body) in taken {
        let (st, v) = s
            .call(m.parse().unwrap(), p, Some(&s.op), Some(body.clone()))
            .await;
        assert!(st.is_success(), "{m} {p} {body}: {st} {v}");
        assert!(
            valid(&spec, schema, &body),
            "{schema} refuses {body}, which the server takes"
        );
    }
    for body in [
        json!({}),
        json!({"advance_s": 1.0, "now": "2026-06-03T00:00:00Z"}),
    ] {
        let (st, _) = s
            .call(
                reqwest::Method::PUT,
                "/v1/clock",
                Some(&s.op),
                Some(body.clone()),
            )
            .await;
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
        assert!(
            !valid(&spec, "SetClock", &body),
            "SetClock takes {body}, which the server refuses"
        );
    }
    // One character over the limit is refused by both.
    let long = json!({"name": "é".repeat(201)});
    let (st, _) = s.post("/v1/riders", Some(&s.op), long.clone()).await;
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY);
    assert!(!valid(&spec, "NewRider", &long));
    s.stop().await;
}

/// Every `Idempotency-Key` parameter of the spec takes exactly the keys the
/// server takes (`http::extract::IdempotencyKey`: 1 to 128 visible ASCII
/// characters; anything else is a 400). The spec said only "1 to 128
/// characters", so a client generated from it could send `order 7` or a
/// key with an accent and be refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_idempotency_key_parameter_takes_what_the_server_takes() {
    let spec = spec();
    let s = Server::start(Db::Sqlite).await;
    let keys = [
        ("k-1_A.b~!", true),
        (&*"x".repeat(128), true),
        (&*"x".repeat(129), false),
        ("order 7", false),
        ("clé", false),
        ("tab\tkey", false),
    ];
    let mut found = 0;
    for (path, item) in spec["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            let params = op["parameters"].as_array().cloned().unwrap_or_default();
            for p in params.iter().filter(|p| p["name"] == "Idempotency-Key") {
                found += 1;
                let schema = jsonschema::validator_for(&p["schema"]).unwrap();
                for (key, ok) in keys {
                    assert_eq!(
                        schema.is_valid(&json!(key)),
                        ok,
                        "{method} {path}: the spec's Idempotency-Key and {key:?}"
                    );
                }
            }
        }
    }
    assert_eq!(found, 4, "Idempotency-Key parameters in the spec");
    // The server, on one of them (a header value may not hold a tab or a
    // non-ASCII character in reqwest, so those stay with the schema).
    for (key, ok) in &keys[..4] {
        let res = s
            .http
            .post(format!("{}/v1/riders", s.base))
            .bearer_auth(&s.op)
            .header("idempotency-key", *key)
            .json(&json!({}))
            .send()
            .await
            .unwrap();
        let want = if *ok { 201 } else { 400 };
        assert_eq!(res.status().as_u16(), want, "{key:?}");
    }
    s.stop().await;
}
