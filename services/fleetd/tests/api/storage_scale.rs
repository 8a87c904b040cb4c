//! Storage at scale (migration 0010): the fleet aggregates over a window of
//! SoC samples are SQL aggregates, equal to their specifications in
//! `fleetd::domain::fleet` on a generated data set; the rentals by state come
//! from the open rentals and from counters kept by triggers, equal to a full
//! recount after every kind of state change; the counters start right on a
//! database migrated from 0009.

use std::collections::BTreeMap;

use chrono::Duration;
use fleetd::clock::{Clock, rfc3339, to_ms};
use fleetd::db::Store;
use fleetd::domain::fleet::{self, SocSample};
use reqwest::StatusCode;
use serde_json::Value;
use sqlx::Connection;

use super::common::{Db, Server, TestDb, lock_report, t0};
use crate::on_both;

/// A plain connection to a test database beside fleetd's pools, for rows the
/// API cannot write as a test needs them (fleetd's own `readers=` parameter
/// is taken off a SQLite URL).
async fn raw(url: &str) -> sqlx::AnyConnection {
    sqlx::any::install_default_drivers();
    let url = if url.starts_with("sqlite:") {
        format!("{}?mode=rwc", url.split('?').next().unwrap())
    } else {
        url.to_owned()
    };
    sqlx::AnyConnection::connect(&url).await.unwrap()
}

/// A fixed-seed generator (PCG's LCG step), so a failure can be replayed.
struct Lcg(u64);

impl Lcg {
    fn below(&mut self, n: u64) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (self.0 >> 33) % n
    }
}

/// Equal up to rounding: the SQL sums in another order than the Rust folds.
fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0)
}

/// Every SoC sample in the database with its id, from the store's dump.
fn samples_of(dump: &Value) -> Vec<(i64, SocSample)> {
    dump["bike_reports"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            (
                r["id"].as_i64().unwrap(),
                SocSample {
                    bike_id: r["bike_id"].as_str().unwrap().to_owned(),
                    at_ms: r["at"].as_i64().unwrap(),
                    soc: r["soc"].as_f64().unwrap(),
                    after_ride: r["source"] == "lock",
                },
            )
        })
        .collect()
}

/// The samples at or after `from`, in the order the specification asks for:
/// by bike, then time, then id (idle drain) or by time, then id (the series).
fn window(all: &[(i64, SocSample)], from: i64, by_bike: bool) -> Vec<SocSample> {
    let mut w: Vec<&(i64, SocSample)> = all.iter().filter(|(_, s)| s.at_ms >= from).collect();
    if by_bike {
        w.sort_by(|(ia, a), (ib, b)| (&a.bike_id, a.at_ms, ia).cmp(&(&b.bike_id, b.at_ms, ib)));
    } else {
        w.sort_by_key(|(id, s)| (s.at_ms, *id));
    }
    w.into_iter().map(|(_, s)| s.clone()).collect()
}

/// Six bikes, about 1 400 samples written straight into `bike_reports` in a
/// shuffled order (so ids do not follow time): times on a 5-minute grid, so
/// that many samples of one bike share a millisecond and the id decides
/// their order; a fifth of them lock reports; SoC going up and down; a bike
/// whose samples all lie before the window, one whose only samples in it are
/// lock reports, and samples after the clock. The store's idle drain and
/// mean-SoC series must equal `domain::fleet`'s over several windows, and the
/// summary and the dashboard must show them.
async fn soc_aggregates(db: Db) {
    let s = Server::start(db).await;
    let bikes = ["b0", "b1", "b2", "b3", "old", "locks"];
    for b in bikes {
        s.bike(b, 0.9).await;
    }
    s.advance(8.0 * 3600.0).await;
    let start = to_ms(t0());
    let now = start + 8 * 3_600_000;
    let grid_ms = 300_000;
    let mut rng = Lcg(0x5eed_2026);
    let mut rows = Vec::new();
    for _ in 0..1_400 {
        let bike = bikes[rng.below(bikes.len() as u64) as usize];
        let slot = match bike {
            // Only before the window (which starts 2 h after t0).
            "old" => rng.below(20) as i64,
            // Up to 30 minutes after the clock.
            _ => rng.below(103) as i64,
        };
        let source = match (bike, rng.below(10)) {
            ("locks", _) => "lock",
            (_, 0 | 1) => "lock",
            (_, 2) => "register",
            _ => "idle",
        };
        let soc = (5 + rng.below(91)) as f64 / 100.0 + rng.below(1000) as f64 * 1e-6;
        rows.push((bike, start + slot * grid_ms, soc, source));
    }
    let mut c = raw(s.db_url()).await;
    for (bike, at, soc, source) in &rows {
        sqlx::query(
            "INSERT INTO bike_reports (bike_id, at, soc, lat, lon, source) VALUES ($1, $2, $3, 45.07, 7.68, $4)",
        )
        .bind(*bike)
        .bind(*at)
        .bind(*soc)
        .bind(*source)
        .execute(&mut c)
        .await
        .unwrap();
    }
    c.close().await.unwrap();
    let all = samples_of(&s.dump().await);
    // The data set has what it is meant to have: samples of one bike at the
    // same millisecond whose SoC differs, so that their order matters.
    let mut at_once: BTreeMap<(&str, i64), Vec<f64>> = BTreeMap::new();
    for (_, x) in &all {
        at_once
            .entry((&x.bike_id, x.at_ms))
            .or_default()
            .push(x.soc);
    }
    let ties = at_once.values().filter(|socs| socs.len() > 1).count();
    assert!(
        all.len() > 1_400 && ties > 100,
        "{ties} ties in {}",
        all.len()
    );

    let capacity_wh = 500.0;
    let hour = 3_600_000;
    for from in [
        start - hour,
        start + 2 * hour,
        start + 2 * hour + 1,
        now - 7 * 60_000,
        now + hour,
    ] {
        let want = fleet::idle_drain_wh(&window(&all, from, true), capacity_wh);
        let got = s
            .state
            .store
            .idle_drain_wh(from, capacity_wh)
            .await
            .unwrap();
        assert!(close(got, want), "drain from {from}: {got} != {want}");
        if from < now {
            assert!(want > 0.0, "from {from}");
        }
        for buckets in [48, 7, 1] {
            let want = fleet::mean_soc_series(&window(&all, from, false), from, now, buckets);
            let got = s
                .state
                .store
                .mean_soc_series(from, now, buckets)
                .await
                .unwrap();
            assert_eq!(got.len(), want.len());
            for (g, w) in got.iter().zip(&want) {
                assert_eq!(g.0, w.0, "from {from}, {buckets} buckets");
                match (g.1, w.1) {
                    (Some(g), Some(w)) => assert!(close(g, w), "{g} != {w} at {from}"),
                    (None, None) => {}
                    _ => panic!("from {from}, {buckets} buckets: {got:?} != {want:?}"),
                }
            }
        }
    }
    // A window that begins before the first sample has empty buckets first.
    let early = fleet::mean_soc_series(&window(&all, start - hour, false), start - hour, now, 48);
    assert!(early[0].1.is_none() && early[47].1.is_some());

    // The summary's idle drain is the store's, with the configured battery.
    let (st, v) = s.get("/v1/fleet/summary?window_s=21600", Some(&s.op)).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let cap = s.state.bike.battery.capacity_wh;
    let want = fleet::idle_drain_wh(&window(&all, now - 6 * hour, true), cap);
    let got = v["energy"]["idle_drained_wh"].as_f64().unwrap();
    assert!(close(got, want), "{got} != {want}");
    // The dashboard draws the last day's series: a point per bucket with a mean.
    let series = fleet::mean_soc_series(
        &window(&all, now - 24 * hour, false),
        now - 24 * hour,
        now,
        48,
    );
    let points = fleetd::dashboard::mean_soc_points(&series);
    assert!(points.len() > 1 && points.len() < 48, "{points:?}");
    let res = s
        .http
        .get(format!("{}/dashboard/panel", s.base))
        .bearer_auth(&s.op)
        .send()
        .await
        .unwrap();
    let html = res.text().await.unwrap();
    let polyline = format!(r#"<polyline points="{}""#, points.join(" "));
    assert!(html.contains(&polyline), "{polyline} not in {html}");
    s.stop().await;
}
on_both!(
    the_idle_drain_and_the_mean_soc_series_in_sql_equal_their_specification,
    soc_aggregates
);

/// Rentals by state counted one by one from the store's dump: the recount.
fn recount(dump: &Value) -> Vec<(String, i64)> {
    let mut by: BTreeMap<String, i64> = BTreeMap::new();
    for r in dump["rentals"].as_array().unwrap() {
        *by.entry(r["state"].as_str().unwrap().to_owned())
            .or_default() += 1;
    }
    by.into_iter().collect()
}

/// The store's counts by state, the summary's and `/metrics`' are a full
/// recount of the rentals.
async fn counts_are_a_recount(s: &Server, after: &str) {
    let want = recount(&s.dump().await);
    let got = s.state.store.rentals_by_state().await.unwrap();
    assert_eq!(got, want, "after {after}");
    let (st, v) = s.get("/v1/fleet/summary", Some(&s.op)).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let summary: Vec<(String, i64)> = v["rentals"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, n)| (k.clone(), n.as_i64().unwrap()))
        .collect();
    assert_eq!(summary, want, "summary after {after}");
    let res = s
        .http
        .get(format!("{}/metrics", s.base))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), StatusCode::OK);
    let text = res.text().await.unwrap();
    let metrics: Vec<(String, i64)> = text
        .lines()
        .filter_map(|l| l.strip_prefix("fleetd_rentals{state=\""))
        .map(|l| {
            let (state, n) = l.split_once("\"} ").unwrap();
            (state.to_owned(), n.parse().unwrap())
        })
        .collect();
    assert_eq!(metrics, want, "/metrics after {after}");
}

/// A new reservation's id.
async fn reservation(s: &Server, rider_token: &str, bike: &str) -> String {
    s.reserve(rider_token, bike).await["id"]
        .as_str()
        .unwrap()
        .to_owned()
}

/// The lock report of a ride, ended now on fleetd's clock.
async fn lock(s: &Server, rental: &str, bike_token: &str) -> (StatusCode, Value) {
    let ended = rfc3339(s.clock.now());
    s.post(
        &format!("/v1/rentals/{rental}/lock"),
        Some(bike_token),
        lock_report(0.55, &ended),
    )
    .await
}

/// Every way a rental changes state, checked against a recount after each
/// step: cancels, a reservation force-closed, a ride force-closed and then
/// locked late, completions, expiries by the sweep, by a cancel past the
/// deadline and by a new reservation of the same rider, lost contacts, late
/// lock reports of lost rides (until none is left lost), a burst of
/// concurrent lock reports (PostgreSQL: their counter rows are taken at
/// random, several at once), and a replayed and a conflicting lock report,
/// which change nothing.
async fn rental_counts(db: Db) {
    let s = Server::start(db).await;
    let mut bikes = Vec::new();
    let mut riders = Vec::new();
    for i in 0..20 {
        bikes.push(s.bike(&format!("b{i}"), 0.8).await);
        riders.push(s.rider(&format!("r{i}")).await);
    }
    let (b, r) = (|i: usize| &bikes[i], |i: usize| &riders[i].1);
    counts_are_a_recount(&s, "registrations").await;

    let cancelled = reservation(&s, r(0), &b(0).0).await;
    let (st, v) = s.act(&cancelled, "cancel", r(0)).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let waiting = reservation(&s, r(1), &b(1).0).await;
    let unlocking = reservation(&s, r(2), &b(2).0).await;
    let (st, v) = s.act(&unlocking, "unlock", r(2)).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let closed = reservation(&s, r(3), &b(3).0).await;
    let (st, v) = s.act(&closed, "close", &s.op).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let done = s.ride(r(4), &b(4).0, &b(4).1).await;
    let (st, v) = lock(&s, &done, &b(4).1).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let closed_ride = s.ride(r(5), &b(5).0, &b(5).1).await;
    let (st, v) = s.act(&closed_ride, "close", &s.op).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    counts_are_a_recount(&s, "cancel, unlock, closes, a completion").await;
    let (st, v) = lock(&s, &closed_ride, &b(5).1).await;
    assert_eq!(
        (st, v["state"].as_str()),
        (StatusCode::OK, Some("completed")),
        "{v}"
    );
    counts_are_a_recount(&s, "the late lock of a force-closed ride").await;

    let lost_one = s.ride(r(6), &b(6).0, &b(6).1).await;
    let lost_two = s.ride(r(7), &b(7).0, &b(7).1).await;
    let late_cancel = reservation(&s, r(8), &b(8).0).await;
    let stale = reservation(&s, r(9), &b(9).0).await;
    counts_are_a_recount(&s, "rides and reservations").await;
    // Past the reservations' deadline on fleetd's clock, before any sweep:
    // the cancel expires its rental itself, and the rider's next reservation
    // expires the stale one (unless the periodic sweep got there first).
    s.clock.advance(Duration::seconds(1_000)).unwrap();
    let (st, v) = s.act(&late_cancel, "cancel", r(8)).await;
    assert_eq!(st, StatusCode::GONE, "{v}");
    s.reserve(r(9), &b(10).0).await;
    assert_eq!(
        s.state.store.rental(&stale).await.unwrap().unwrap().state,
        "expired"
    );
    counts_are_a_recount(&s, "expiries in a cancel and a reservation").await;
    s.advance(1.0).await;
    for id in [&waiting, &unlocking] {
        assert_eq!(
            s.state.store.rental(id).await.unwrap().unwrap().state,
            "expired"
        );
    }
    counts_are_a_recount(&s, "the sweep's expiries").await;
    s.advance(4.0 * 3600.0 + 60.0).await;
    for id in [&lost_one, &lost_two] {
        assert_eq!(
            s.state.store.rental(id).await.unwrap().unwrap().state,
            "lost_contact"
        );
    }
    counts_are_a_recount(&s, "lost contacts").await;
    let (st, v) = lock(&s, &lost_one, &b(6).1).await;
    assert_eq!(
        (st, v["state"].as_str()),
        (StatusCode::OK, Some("completed")),
        "{v}"
    );
    counts_are_a_recount(&s, "the late lock of a lost ride").await;
    // The last lost ride reported: no state is listed with a count of 0.
    let (st, v) = lock(&s, &lost_two, &b(7).1).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    counts_are_a_recount(&s, "the late lock of the last lost ride").await;

    let mut rides = Vec::new();
    for i in 11..20 {
        rides.push((s.ride(r(i), &b(i).0, &b(i).1).await, b(i).1.clone()));
    }
    let report = lock_report(0.5, &rfc3339(s.clock.now()));
    let mut burst = tokio::task::JoinSet::new();
    for (id, token) in rides.clone() {
        let (http, url) = (s.http.clone(), format!("{}/v1/rentals/{id}/lock", s.base));
        let report = report.clone();
        burst.spawn(async move {
            let res = http
                .post(url)
                .bearer_auth(token)
                .json(&report)
                .send()
                .await
                .unwrap();
            res.status()
        });
    }
    while let Some(st) = burst.join_next().await {
        assert_eq!(st.unwrap(), StatusCode::OK);
    }
    counts_are_a_recount(&s, "a burst of lock reports").await;
    let before = s.dump().await;
    let (id, token) = &rides[0];
    let (st, v) = s
        .post(&format!("/v1/rentals/{id}/lock"), Some(token), report)
        .await;
    assert_eq!(st, StatusCode::OK, "the replay: {v}");
    let (st, v) = lock(&s, &done, &b(4).1).await;
    assert_eq!(st, StatusCode::CONFLICT, "{v}");
    assert_eq!(
        s.dump().await["rental_state_counts"],
        before["rental_state_counts"]
    );
    counts_are_a_recount(&s, "a replayed and a conflicting report").await;
    s.stop().await;
}
on_both!(
    rentals_by_state_equal_a_recount_after_every_kind_of_transition,
    rental_counts
);

/// A database at migration 0009 that already holds rentals in every state
/// (an existing deployment) migrates to 0010 with its counts right, and they
/// stay right after changes made outside fleetd's transitions.
async fn counts_of_an_existing_database(db: Db) {
    let test_db = TestDb::new(db).await;
    let dialect = if db == Db::Postgres {
        "postgres"
    } else {
        "sqlite"
    };
    let all = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../migrations")
        .join(dialect);
    let old = tempfile::tempdir().unwrap();
    for f in std::fs::read_dir(&all).unwrap() {
        let f = f.unwrap();
        let name = f.file_name().into_string().unwrap();
        if name.as_str() < "0010" {
            std::fs::copy(f.path(), old.path().join(&name)).unwrap();
        }
    }
    let mut c = raw(&test_db.url).await;
    sqlx::migrate::Migrator::new(old.path())
        .await
        .unwrap()
        .run(&mut c)
        .await
        .unwrap();
    let states = [
        ("reserved", 2),
        ("unlocking", 1),
        ("active", 3),
        ("completed", 7),
        ("cancelled", 4),
        ("expired", 5),
        ("lost_contact", 3),
        ("force_closed", 2),
    ];
    let mut k = 0;
    for (state, n) in states {
        for _ in 0..n {
            k += 1;
            sqlx::query(
                "INSERT INTO bikes (id, bike_type, soc, lat, lon, status, public_id, last_reported, created_at)
                 VALUES ($1, 'parallel', 0.5, 45.07, 7.68, 'in_service', $1, 0, 0)",
            )
            .bind(format!("b{k}"))
            .execute(&mut c)
            .await
            .unwrap();
            sqlx::query("INSERT INTO riders (id, name, created_at) VALUES ($1, $1, 0)")
                .bind(format!("r{k}"))
                .execute(&mut c)
                .await
                .unwrap();
            let started = (state != "reserved"
                && state != "unlocking"
                && state != "cancelled"
                && state != "expired")
                .then_some(1_000i64);
            let report = (state == "completed").then_some("{}");
            sqlx::query(
                "INSERT INTO rentals (id, bike_id, rider_id, state, reserved_at, expires_at, started_at,
                     request_json, setpoint_json, soc_start, lock_report_json, ride_ended_at, duration_s, soc_end)
                 VALUES ($1, $2, $3, $4, 0, 900000, $5, '{}', '{}', 0.5, $6, $7, $8, $9)",
            )
            .bind(format!("x{k}"))
            .bind(format!("b{k}"))
            .bind(format!("r{k}"))
            .bind(state)
            .bind(started)
            .bind(report)
            .bind(report.map(|_| 2_000i64))
            // Set for every state (the checks allow it): sqlx's Any driver
            // binds a NULL double as a float4 that PostgreSQL then refuses.
            .bind(600.0f64)
            .bind(0.4f64)
            .execute(&mut c)
            .await
            .unwrap();
        }
    }
    c.close().await.unwrap();
    let store = Store::connect(&test_db.url).await.unwrap();
    store.migrate().await.unwrap();
    let want: Vec<(String, i64)> = {
        let mut v: Vec<(String, i64)> = states.iter().map(|(s, n)| (s.to_string(), *n)).collect();
        v.sort();
        v
    };
    assert_eq!(store.rentals_by_state().await.unwrap(), want);
    assert_eq!(recount(&store.dump().await.unwrap()), want);
    // The triggers run from here on, whatever writes: a lost ride completed
    // late, a rental inserted closed (as seeds do) and one deleted, by hand.
    let mut c = raw(&test_db.url).await;
    for (what, sql) in [
        (
            "a late completion",
            "UPDATE rentals SET state = 'completed', lock_report_json = '{}', ride_ended_at = 2000
             WHERE id = (SELECT MIN(id) FROM rentals WHERE state = 'lost_contact')",
        ),
        (
            "an insert",
            "INSERT INTO rentals (id, bike_id, rider_id, state, reserved_at, expires_at,
                 request_json, setpoint_json, soc_start, duration_s, soc_end)
             VALUES ('seeded', 'b1', 'r1', 'cancelled', 0, 0, '{}', '{}', 0.5, 0.0, 0.5)",
        ),
        (
            "a deletion",
            "DELETE FROM rentals WHERE id = (SELECT MIN(id) FROM rentals WHERE state = 'expired')",
        ),
    ] {
        sqlx::query(sql).execute(&mut c).await.unwrap();
        assert_eq!(
            store.rentals_by_state().await.unwrap(),
            recount(&store.dump().await.unwrap()),
            "after {what}"
        );
    }
    c.close().await.unwrap();
    store.close().await;
    test_db.drop_db().await;
}
on_both!(
    a_database_at_0009_migrates_with_its_rentals_counted,
    counts_of_an_existing_database
);
