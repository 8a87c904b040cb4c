//! GBFS v3.0: every feed validates against the official schema (formats
//! checked), and the rules schemas cannot check hold.

use reqwest::StatusCode;
use serde_json::{Value, json};

use super::common::{Db, Server, lock_report};

fn validator(file: &str) -> jsonschema::Validator {
    // Vendored copies of ../shared/gbfs-json-schema/v3.0 (see tests/data/…/README.md).
    let path = format!(
        "{}/tests/data/gbfs-json-schema/v3.0/{file}",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let mut schema: Value = serde_json::from_str(&text).unwrap();
    // The official files' `$id` carries a fragment (`…gbfs.md#gbfsjson`), which is
    // not a valid base URI for a resolver; the schemas have no `$ref`, so dropping it
    // changes nothing that is validated.
    schema.as_object_mut().unwrap().remove("$id");
    jsonschema::options()
        .should_validate_formats(true)
        .build(&schema)
        .unwrap_or_else(|e| panic!("{file}: {e}"))
}

fn assert_valid(file: &str, feed: &Value) {
    let v = validator(file);
    let errors: Vec<String> = v
        .iter_errors(feed)
        .map(|e| format!("{e} at {}", e.instance_path))
        .collect();
    assert!(errors.is_empty(), "{file}: {errors:?}\n{feed}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn feeds_validate_against_the_official_schemas_and_follow_the_rules() {
    let s = Server::start_with(Db::Sqlite, |c| {
        c.public_url = Some("https://fleet.example.org".into())
    })
    .await;
    let (_, _) = s.bike("free", 0.7).await;
    let (reserved, _) = s.bike("reserved", 0.6).await;
    let (riding, riding_tok) = s.bike("riding", 0.6).await;
    let (faulty, faulty_tok) = s.bike("faulty", 0.6).await;
    let (low, low_tok) = s.bike("low", 0.6).await;
    let (_, r1) = s.rider("r1").await;
    let (_, r2) = s.rider("r2").await;
    s.reserve(&r1, &reserved).await;
    let ride = s.ride(&r2, &riding, &riding_tok).await;
    let (st, _) = s
        .post(
            &format!("/v1/bikes/{faulty}/reports"),
            Some(&faulty_tok),
            json!({"soc": 0.6, "lat": 45.0, "lon": 7.0, "fault": "brake_sensor"}),
        )
        .await;
    assert_eq!(st, StatusCode::OK);
    let (st, _) = s
        .post(
            &format!("/v1/bikes/{low}/reports"),
            Some(&low_tok),
            json!({"soc": 0.01, "lat": 45.0, "lon": 7.0}),
        )
        .await;
    assert_eq!(st, StatusCode::OK);

    let (st, g) = s.get("/gbfs/v3/gbfs.json", None).await;
    assert_eq!(st, StatusCode::OK);
    assert_valid("gbfs.json", &g);
    // Formats are checked: a bad time or URL would fail.
    let mut bad = g.clone();
    bad["last_updated"] = json!("yesterday");
    assert!(!validator("gbfs.json").is_valid(&bad));
    bad = g.clone();
    bad["data"]["feeds"][0]["url"] = json!("not a url");
    assert!(!validator("gbfs.json").is_valid(&bad));
    for f in g["data"]["feeds"].as_array().unwrap() {
        let url = f["url"].as_str().unwrap();
        assert!(
            url.starts_with("https://fleet.example.org/gbfs/v3/"),
            "absolute URLs from PUBLIC_URL: {url}"
        );
    }
    let names: Vec<&str> = g["data"]["feeds"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        ["system_information", "vehicle_types", "vehicle_status"]
    );
    for name in ["system_information", "vehicle_types", "vehicle_status"] {
        let (st, feed) = s.get(&format!("/gbfs/v3/{name}.json"), None).await;
        assert_eq!(st, StatusCode::OK);
        assert_valid(&format!("{name}.json"), &feed);
        assert_eq!(feed["version"], "3.0");
        assert!(feed["ttl"].as_u64().is_some());
    }
    let (_, vt) = s.get("/gbfs/v3/vehicle_types.json", None).await;
    let t = &vt["data"]["vehicle_types"][0];
    assert_eq!(t["propulsion_type"], "electric_assist");
    assert_eq!(t["rated_power"], 250);
    assert_eq!(t["max_permitted_speed"], 25);
    assert!(t["max_range_meters"].as_f64().unwrap() > 0.0);
    let (_, si) = s.get("/gbfs/v3/system_information.json", None).await;
    assert_eq!(si["data"]["system_id"], "sustain");
    assert_eq!(si["data"]["timezone"], "Etc/UTC");

    let (_, vs) = s.get("/gbfs/v3/vehicle_status.json", None).await;
    let vehicles = vs["data"]["vehicles"].as_array().unwrap();
    assert_eq!(
        vehicles.len(),
        4,
        "the bike on an active rental is not listed: {vs}"
    );
    let ids: Vec<&str> = vehicles
        .iter()
        .map(|v| v["vehicle_id"].as_str().unwrap())
        .collect();
    for internal in ["free", "reserved", "riding", "faulty", "low"] {
        assert!(
            !ids.contains(&internal),
            "public ids are not the internal ids"
        );
    }
    let by_soc = |soc: f64| {
        vehicles
            .iter()
            .filter(|v| v["current_fuel_percent"] == json!(soc))
            .collect::<Vec<_>>()
    };
    assert_eq!(by_soc(0.7)[0]["is_reserved"], false);
    let reserved_v = vehicles.iter().find(|v| v["is_reserved"] == true).unwrap();
    assert_eq!(reserved_v["is_disabled"], false);
    let disabled: Vec<_> = vehicles
        .iter()
        .filter(|v| v["is_disabled"] == true)
        .collect();
    assert_eq!(
        disabled.len(),
        1,
        "only the faulty bike is disabled, not the low one"
    );
    assert_eq!(by_soc(0.01)[0]["is_disabled"], false);
    // Ranges from ems-core's estimate: none below the reserve, more with more charge.
    assert_eq!(by_soc(0.01)[0]["current_range_meters"], 0.0);
    let r07 = by_soc(0.7)[0]["current_range_meters"].as_f64().unwrap();
    assert!(r07 > 0.0 && r07 < t["max_range_meters"].as_f64().unwrap());

    // After the trip the bike is listed again under a fresh id.
    let (st, _) = s
        .post(
            &format!("/v1/rentals/{ride}/lock"),
            Some(&riding_tok),
            lock_report(0.63, "2026-06-01T08:20:00Z"),
        )
        .await;
    assert_eq!(st, StatusCode::OK);
    let (_, vs2) = s.get("/gbfs/v3/vehicle_status.json", None).await;
    assert_valid("vehicle_status.json", &vs2);
    let back = vs2["data"]["vehicles"]
        .as_array()
        .unwrap()
        .iter()
        .find(|v| v["current_fuel_percent"] == json!(0.63))
        .unwrap()
        .clone();
    assert!(
        !ids.contains(&back["vehicle_id"].as_str().unwrap()),
        "a new id after the trip"
    );
    s.stop().await;
}

/// Run `sql` on the test's SQLite database directly, as another replica
/// (or an operator's script) would: this process does not see it happen.
async fn behind_fleetds_back(s: &Server, sql: &str) {
    use sqlx::Connection;
    let mut c = sqlx::SqliteConnection::connect(s.db_url().split('?').next().unwrap())
        .await
        .unwrap();
    sqlx::query(sql).execute(&mut c).await.unwrap();
    c.close().await.ok();
}

/// `vehicle_status` reads the whole fleet, and it is public: a rendered body
/// is served again until this process writes or `GBFS_CACHE_S` passes. The
/// test changes the database behind fleetd's back (as another replica would)
/// to see which answer is the cached one.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vehicle_status_is_served_from_cache_until_a_write() {
    let s = Server::start_with(Db::Sqlite, |c| {
        c.gbfs.cache = std::time::Duration::from_secs(3600)
    })
    .await;
    s.bike("b1", 0.6).await;
    let (_, first) = s.get("/gbfs/v3/vehicle_status.json", None).await;
    assert_eq!(first["data"]["vehicles"][0]["current_fuel_percent"], 0.6);
    behind_fleetds_back(&s, "UPDATE bikes SET soc = 0.05").await;
    s.advance(30.0).await;
    // The clock moved (a PUT): that counts as a write.
    let (_, moved) = s.get("/gbfs/v3/vehicle_status.json", None).await;
    assert_eq!(moved["data"]["vehicles"][0]["current_fuel_percent"], 0.05);
    behind_fleetds_back(&s, "UPDATE bikes SET soc = 0.5").await;
    for _ in 0..3 {
        let (st, again) = s.get("/gbfs/v3/vehicle_status.json", None).await;
        assert_eq!(st, StatusCode::OK);
        assert_eq!(again, moved, "served from the cache, last_updated included");
    }
    // A write through this process shows at once.
    s.bike("b2", 0.7).await;
    let (_, fresh) = s.get("/gbfs/v3/vehicle_status.json", None).await;
    assert_eq!(fresh["data"]["vehicles"].as_array().unwrap().len(), 2);
    assert_eq!(fresh["data"]["vehicles"][0]["current_fuel_percent"], 0.5);
    assert_valid("vehicle_status.json", &fresh);
    s.stop().await;
}

/// With `GBFS_CACHE_S=0` every request reads the database.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vehicle_status_cache_can_be_turned_off() {
    let s = Server::start_with(Db::Sqlite, |c| c.gbfs.cache = std::time::Duration::ZERO).await;
    s.bike("b1", 0.6).await;
    let (_, first) = s.get("/gbfs/v3/vehicle_status.json", None).await;
    assert_eq!(first["data"]["vehicles"][0]["current_fuel_percent"], 0.6);
    behind_fleetds_back(&s, "UPDATE bikes SET soc = 0.05").await;
    let (_, now) = s.get("/gbfs/v3/vehicle_status.json", None).await;
    assert_eq!(now["data"]["vehicles"][0]["current_fuel_percent"], 0.05);
    s.stop().await;
}

/// `/metrics` is public too, and its fleet gauges are aggregates over the
/// whole fleet: they go through the same cache (request counters stay live).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_gauges_are_served_from_cache_until_a_write() {
    let s = Server::start_with(Db::Sqlite, |c| {
        c.gbfs.cache = std::time::Duration::from_secs(3600)
    })
    .await;
    s.bike("b1", 0.6).await;
    let scrape = || async {
        let (st, _, text) = s.text("/metrics", None).await;
        assert_eq!(st, StatusCode::OK);
        let value = |name: &str| -> Option<String> {
            text.lines()
                .find_map(|l| l.strip_prefix(name).map(|v| v.trim().to_owned()))
        };
        (
            value("fleetd_fleet_soc_mean ").expect("the gauge is there"),
            // (None on the first scrape: a request is counted once answered.)
            value("fleetd_http_requests_total{method=\"GET\",route=\"/metrics\",status=\"200\"}"),
        )
    };
    let (soc, _) = scrape().await;
    assert_eq!(soc, "0.6");
    behind_fleetds_back(&s, "UPDATE bikes SET soc = 0.05").await;
    let (soc, n1) = scrape().await;
    assert_eq!(soc, "0.6", "served from the cache");
    let (_, n2) = scrape().await;
    assert_ne!(n1, n2, "the request counters are live");
    // A write through this process shows at once.
    s.bike("b2", 0.25).await;
    let (soc, _) = scrape().await;
    assert_eq!(soc, "0.15");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_series_bike_is_a_second_vehicle_type_and_its_vehicle_refers_to_it() {
    let s = Server::start(Db::Sqlite).await;
    s.bike("p1", 0.5).await;
    let (st, v) = s
        .post(
            "/v1/bikes",
            Some(&s.op),
            json!({"id": "s1", "bike_type": "series", "soc": 0.9, "lat": 45.07, "lon": 7.68}),
        )
        .await;
    assert_eq!(st, StatusCode::CREATED, "{v}");

    let (_, vt) = s.get("/gbfs/v3/vehicle_types.json", None).await;
    assert_valid("vehicle_types.json", &vt);
    let types = vt["data"]["vehicle_types"].as_array().unwrap();
    let ids: Vec<&str> = types
        .iter()
        .map(|t| t["vehicle_type_id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["parallel", "series"], "{vt}");
    let series = &types[1];
    assert_eq!(series["propulsion_type"], "electric_assist");
    // 395 Wh against 160 Wh: the series bike goes further on a full battery.
    let range = |t: &Value| t["max_range_meters"].as_f64().unwrap();
    assert!(range(series) > range(&types[0]), "{vt}");

    let (_, vs) = s.get("/gbfs/v3/vehicle_status.json", None).await;
    assert_valid("vehicle_status.json", &vs);
    let vehicles = vs["data"]["vehicles"].as_array().unwrap();
    assert_eq!(vehicles.len(), 2, "{vs}");
    for v in vehicles {
        // The series bike is the one at 90 %.
        let want = if v["current_fuel_percent"] == 0.9 {
            "series"
        } else {
            "parallel"
        };
        assert_eq!(v["vehicle_type_id"], want, "{v}");
        assert!(
            ids.contains(&v["vehicle_type_id"].as_str().unwrap()),
            "every vehicle refers to a listed type"
        );
        assert!(
            v["current_range_meters"].as_f64().unwrap()
                <= range(
                    types
                        .iter()
                        .find(|t| t["vehicle_type_id"] == v["vehicle_type_id"])
                        .unwrap()
                )
        );
    }
    s.stop().await;
}
