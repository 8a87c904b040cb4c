//! Concurrency: the database, not luck, keeps one rental per bike and applies
//! a lock report once.

use reqwest::StatusCode;
use serde_json::json;

use super::common::{Db, Server, lock_report};
use crate::on_both;

async fn fifty_reservations(db: Db) {
    let s = Server::start(db).await;
    let (bike, _) = s.bike("contested", 0.6).await;
    let mut tokens = Vec::new();
    for i in 0..50 {
        tokens.push(s.rider(&format!("r{i}")).await.1);
    }
    let mut tasks = Vec::new();
    for t in tokens {
        let (http, url, bike) = (
            s.http.clone(),
            format!("{}/v1/reservations", s.base),
            bike.clone(),
        );
        tasks.push(tokio::spawn(async move {
            let res = http
                .post(url)
                .bearer_auth(t)
                .json(&json!({"bike_id": bike}))
                .send()
                .await
                .unwrap();
            let status = res.status();
            let ct = res
                .headers()
                .get("content-type")
                .map(|v| v.to_str().unwrap().to_owned());
            (status, ct, res.json::<serde_json::Value>().await.unwrap())
        }));
    }
    let mut ok = 0;
    let mut conflict = 0;
    for t in tasks {
        let (status, ct, body) = t.await.unwrap();
        if status.is_success() {
            ok += 1;
        } else {
            assert_eq!(status, StatusCode::CONFLICT);
            assert_eq!(ct.as_deref(), Some("application/problem+json"));
            assert_eq!(body["code"], "rentals_one_open_per_bike", "{body}");
            conflict += 1;
        }
    }
    assert_eq!((ok, conflict), (1, 49));
    let dump = s.dump().await;
    assert_eq!(dump["rentals"].as_array().unwrap().len(), 1);
    s.stop().await;
}
on_both!(
    fifty_simultaneous_reservations_of_one_bike_give_one_success,
    fifty_reservations
);

/// Send a lock report in a task of its own; its status and body.
fn send_lock(
    s: &Server,
    id: &str,
    token: &str,
    body: &serde_json::Value,
) -> tokio::task::JoinHandle<(StatusCode, String)> {
    let (http, url) = (s.http.clone(), format!("{}/v1/rentals/{id}/lock", s.base));
    let (token, body) = (token.to_owned(), body.clone());
    tokio::spawn(async move {
        let res = http
            .post(url)
            .bearer_auth(token)
            .json(&body)
            .send()
            .await
            .unwrap();
        (res.status(), res.text().await.unwrap())
    })
}

async fn five_locks(db: Db) {
    let s = Server::start(db).await;
    let (bike, bike_tok) = s.bike("b1", 0.6).await;
    let (_, rider_tok) = s.rider("frank").await;
    let id = s.ride(&rider_tok, &bike, &bike_tok).await;
    let report = lock_report(0.62, "2026-06-01T08:20:00Z");
    let tasks: Vec<_> = (0..5)
        .map(|_| send_lock(&s, &id, &bike_tok, &report))
        .collect();
    let mut bodies = Vec::new();
    for t in tasks {
        let (st, body) = t.await.unwrap();
        assert_eq!(st, StatusCode::OK, "{body}");
        bodies.push(body);
    }
    assert!(
        bodies.windows(2).all(|w| w[0] == w[1]),
        "every retry gets the first answer"
    );
    let (_, p) = s.get("/v1/riders/me/profile", Some(&rider_tok)).await;
    assert_eq!(p["ride_count"], 1);
    assert_eq!(p["version"], 1);
    let dump = s.dump().await;
    let trip_ends = dump["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["event_type"] == "trip_end")
        .count();
    assert_eq!(trip_ends, 1);
    s.stop().await;
}
on_both!(
    the_same_lock_report_five_times_at_once_updates_the_profile_once,
    five_locks
);

/// Many lock reports at once, so SQLite's writer commits several in one
/// transaction: each gets its own answer. Twelve rides are locked at once,
/// four of them twice with the same report and, for four already-closed
/// rides, a different report (409). The conflicting ones change nothing, the
/// others apply exactly once.
async fn a_burst_of_lock_reports(db: Db) {
    let s = Server::start(db).await;
    let mut rides = Vec::new();
    for i in 0..16 {
        let (bike, bike_tok) = s.bike(&format!("b{i}"), 0.6).await;
        let (_, rider_tok) = s.rider(&format!("r{i}")).await;
        let id = s.ride(&rider_tok, &bike, &bike_tok).await;
        rides.push((id, bike_tok, rider_tok));
    }
    let first = lock_report(0.62, "2026-06-01T08:20:00Z");
    let other = lock_report(0.55, "2026-06-01T08:21:00Z");
    // Rides 12..16 are closed before the burst.
    for (id, tok, _) in &rides[12..] {
        let (st, v) = s
            .post(&format!("/v1/rentals/{id}/lock"), Some(tok), first.clone())
            .await;
        assert_eq!(st, StatusCode::OK, "{v}");
    }
    let before = s.dump().await;
    let mut sends = Vec::new();
    for (i, (id, tok, _)) in rides.iter().enumerate() {
        let body = if i >= 12 { &other } else { &first };
        let times = if i < 4 { 2 } else { 1 };
        for _ in 0..times {
            sends.push((i, id.clone(), tok.clone(), body.clone()));
        }
    }
    let tasks: Vec<_> = sends
        .into_iter()
        .map(|(i, id, tok, body)| (i, send_lock(&s, &id, &tok, &body)))
        .collect();
    let mut answers: Vec<Vec<String>> = vec![Vec::new(); rides.len()];
    for (i, t) in tasks {
        let (st, body) = t.await.unwrap();
        let want = if i >= 12 {
            StatusCode::CONFLICT
        } else {
            StatusCode::OK
        };
        assert_eq!(st, want, "ride {i}: {body}");
        if i >= 12 {
            assert!(body.contains(r#""code":"lock_report_differs""#), "{body}");
        }
        answers[i].push(body);
    }
    for (i, a) in answers.iter().enumerate().take(4) {
        assert_eq!(a[0], a[1], "ride {i}: a retry gets the first answer");
    }
    for (i, (_, _, rider_tok)) in rides.iter().enumerate().take(12) {
        let (_, p) = s.get("/v1/riders/me/profile", Some(rider_tok)).await;
        assert_eq!(p["ride_count"], 1, "ride {i}");
    }
    let after = s.dump().await;
    let trip_ends = |d: &serde_json::Value| {
        d["events"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|e| e["event_type"] == "trip_end")
            .count()
    };
    assert_eq!(trip_ends(&before), 4);
    assert_eq!(trip_ends(&after), 16, "one trip_end per ride");
    // The refused reports left their rentals, bikes and profiles as they were.
    for table in ["rentals", "bikes", "profiles"] {
        let key = if table == "profiles" {
            "rider_id"
        } else {
            "id"
        };
        let rows = |d: &serde_json::Value| -> Vec<serde_json::Value> {
            d[table]
                .as_array()
                .unwrap()
                .iter()
                .filter(|r| {
                    let k = r[key].as_str().unwrap();
                    rides[12..].iter().enumerate().any(|(j, (id, _, _))| {
                        k == id || k == format!("b{}", j + 12) || k == format!("r{}", j + 12)
                    })
                })
                .cloned()
                .collect()
        };
        assert_eq!(rows(&before), rows(&after), "{table}");
        assert!(!rows(&before).is_empty(), "{table}");
    }
    s.stop().await;
}
on_both!(
    a_burst_of_lock_reports_gets_one_answer_each,
    a_burst_of_lock_reports
);

/// An idle report that arrives while an unlock acknowledgement is being
/// written must wait for it and then see the ride, not land in it. The
/// acknowledgement in flight is played by this test's own transaction: it
/// locks the `unlocking` rental and makes it `active` (what the ack's
/// transaction does to the row), and commits only once PostgreSQL shows the
/// idle report's transaction waiting for that lock. PostgreSQL only: on SQLite
/// the single writer orders the two and there is no interleaving to test.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn an_idle_report_racing_an_unlock_acknowledgement_waits_for_it_and_is_refused() {
    use sqlx::Connection;
    let s = Server::start(Db::Postgres).await;
    let (bike, bike_token) = s.bike("racer", 0.6).await;
    let (_, rider) = s.rider("r").await;
    let rental = s.reserve(&rider, &bike).await;
    let id = rental["id"].as_str().unwrap().to_owned();
    let (status, v) = s
        .post(&format!("/v1/rentals/{id}/unlock"), Some(&rider), json!({}))
        .await;
    assert_eq!(status, StatusCode::OK, "{v}");
    let before = s.dump().await;

    let mut ack = sqlx::PgConnection::connect(s.db_url()).await.unwrap();
    let mut tx = sqlx::Connection::begin(&mut ack).await.unwrap();
    sqlx::query("SELECT id FROM rentals WHERE id = $1 FOR UPDATE")
        .bind(&id)
        .execute(&mut *tx)
        .await
        .unwrap();
    let now_ms = super::common::t0().timestamp_millis();
    sqlx::query("UPDATE rentals SET state = 'active', started_at = $1 WHERE id = $2")
        .bind(now_ms)
        .bind(&id)
        .execute(&mut *tx)
        .await
        .unwrap();

    let report = {
        let (http, url) = (
            s.http.clone(),
            format!("{}/v1/bikes/{bike}/reports", s.base),
        );
        tokio::spawn(async move {
            let res = http
                .post(url)
                .bearer_auth(bike_token)
                .json(&json!({"soc": 0.42, "lat": 45.46, "lon": 9.19}))
                .send()
                .await
                .unwrap();
            (res.status(), res.text().await.unwrap())
        })
    };
    // Wait (for the event, capped so a regression fails instead of hanging)
    // until the idle report's transaction is blocked on our lock.
    let mut watcher = sqlx::PgConnection::connect(s.db_url()).await.unwrap();
    let mut waiting = 0;
    for _ in 0..6000 {
        waiting = sqlx::query_scalar::<_, i64>(
            "SELECT COUNT(*) FROM pg_stat_activity
             WHERE datname = current_database() AND wait_event_type = 'Lock'",
        )
        .fetch_one(&mut watcher)
        .await
        .unwrap();
        if waiting > 0 || report.is_finished() {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
    assert!(
        waiting > 0,
        "the idle report did not wait for the acknowledgement in flight"
    );
    tx.commit().await.unwrap();
    let (status, body) = report.await.unwrap();
    assert_eq!(status, StatusCode::CONFLICT, "{body}");
    assert!(body.contains("ride"), "{body}");
    assert!(body.contains(r#""code":"bike_on_ride""#), "{body}");

    // Nothing of the report was written: the bike's SoC and its reports are
    // as before (only the rental moved, by our hand).
    let after = s.dump().await;
    let bike_of = |d: &serde_json::Value| {
        d["bikes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|b| b["id"] == bike.as_str())
            .cloned()
            .unwrap()
    };
    assert_eq!(bike_of(&after)["soc"], bike_of(&before)["soc"]);
    assert_eq!(after["bike_reports"], before["bike_reports"]);
    watcher.close().await.ok();
    ack.close().await.ok();
    s.stop().await;
}

/// A real PostgreSQL deadlock (40P01) is sorted as "busy" (503 with
/// Retry-After), not as a broken database (500): two transactions take two
/// rows in opposite orders; PostgreSQL aborts one of them.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_postgres_deadlock_is_busy_not_broken() {
    use fleetd::db::StoreError;
    use sqlx::Connection;
    let s = Server::start(Db::Postgres).await;
    s.bike("d1", 0.6).await;
    s.bike("d2", 0.6).await;
    let mut a = sqlx::PgConnection::connect(s.db_url()).await.unwrap();
    let mut b = sqlx::PgConnection::connect(s.db_url()).await.unwrap();
    let lock = "SELECT id FROM bikes WHERE id = $1 FOR UPDATE";
    let mut ta = sqlx::Connection::begin(&mut a).await.unwrap();
    let mut tb = sqlx::Connection::begin(&mut b).await.unwrap();
    sqlx::query(lock)
        .bind("d1")
        .execute(&mut *ta)
        .await
        .unwrap();
    sqlx::query(lock)
        .bind("d2")
        .execute(&mut *tb)
        .await
        .unwrap();
    let (ra, rb) = tokio::join!(
        sqlx::query(lock).bind("d2").execute(&mut *ta),
        sqlx::query(lock).bind("d1").execute(&mut *tb),
    );
    let e = match (ra, rb) {
        (Err(e), Ok(_)) | (Ok(_), Err(e)) => e,
        other => panic!("expected exactly one deadlock victim: {other:?}"),
    };
    let code = e
        .as_database_error()
        .and_then(|d| d.code())
        .map(|c| c.into_owned());
    assert_eq!(code.as_deref(), Some("40P01"), "{e}");
    assert!(matches!(StoreError::classify(e), StoreError::Busy(_)));
    drop((ta, tb));
    a.close().await.ok();
    b.close().await.ok();
    s.stop().await;
}

/// `PUT /v1/clock` while the database cannot take the move: a 503 that
/// leaves the clock where it was, so the retry moves it once, not twice.
/// SQLite: the test holds the write lock (`BEGIN IMMEDIATE`) until fleetd's
/// busy timeout gives up on the save.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_clock_move_the_database_refuses_does_not_move_the_clock() {
    use reqwest::Method;
    use sqlx::Connection;
    let s = Server::start(Db::Sqlite).await;
    let clock = |v: serde_json::Value| v["now"].as_str().unwrap().to_owned();
    let before = clock(s.get("/v1/clock", None).await.1);
    let mut holder = sqlx::SqliteConnection::connect(s.db_url()).await.unwrap();
    sqlx::query("BEGIN IMMEDIATE")
        .execute(&mut holder)
        .await
        .unwrap();
    let advance = Some(json!({"advance_s": 60.0}));
    let (st, v) = s
        .call(Method::PUT, "/v1/clock", Some(&s.op), advance.clone())
        .await;
    assert_eq!(st, StatusCode::SERVICE_UNAVAILABLE, "{v}");
    assert_eq!(v["code"], "database_busy", "{v}");
    assert_eq!(
        clock(s.get("/v1/clock", None).await.1),
        before,
        "moved on a 503"
    );
    sqlx::query("ROLLBACK").execute(&mut holder).await.unwrap();
    holder.close().await.ok();
    // The retry moves it by 60 s, once.
    let (st, v) = s.call(Method::PUT, "/v1/clock", Some(&s.op), advance).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let moved = |t: &str| chrono::DateTime::parse_from_rfc3339(t).unwrap();
    let after = clock(s.get("/v1/clock", None).await.1);
    assert_eq!((moved(&after) - moved(&before)).num_seconds(), 60);
    s.stop().await;
}

/// Poll `pg_stat_activity` of the server's database until a backend waits for
/// a lock, or `task` ends first (a regression then fails instead of hanging);
/// whether one waited.
async fn a_backend_waits_for_a_lock<T>(s: &Server, task: &tokio::task::JoinHandle<T>) -> bool {
    use sqlx::Connection;
    let mut watcher = sqlx::PgConnection::connect(s.db_url()).await.unwrap();
    let mut waiting = 0;
    for _ in 0..6000 {
        waiting = sqlx::query_scalar::<_, i64>(
            "SELECT COUNT(*) FROM pg_stat_activity
             WHERE datname = current_database() AND wait_event_type = 'Lock'",
        )
        .fetch_one(&mut watcher)
        .await
        .unwrap();
        if waiting > 0 || task.is_finished() {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
    watcher.close().await.ok();
    waiting > 0
}

/// Send `method path` with a JSON body as `token` in a task of its own; its
/// status and body.
fn send(
    s: &Server,
    method: reqwest::Method,
    path: &str,
    token: &str,
    body: Option<serde_json::Value>,
) -> tokio::task::JoinHandle<(StatusCode, String)> {
    let (http, url, token) = (
        s.http.clone(),
        format!("{}{path}", s.base),
        token.to_owned(),
    );
    tokio::spawn(async move {
        let mut req = http.request(method, url).bearer_auth(token);
        if let Some(body) = body {
            req = req.json(&body);
        }
        let res = req.send().await.unwrap();
        (res.status(), res.text().await.unwrap())
    })
}

/// A reservation that arrives while the bike's retirement is being written
/// waits for it and is refused: the retirement in flight is played by this
/// test's transaction (it updates the bike row first, as `retire_bike` does)
/// and commits once the reservation's transaction waits for that row. Before,
/// the reservation read the bike's status without a lock, saw it in service
/// and inserted its rental: an open rental on a retired bike. PostgreSQL only
/// (SQLite's one writer orders the two).
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_reservation_racing_a_retirement_waits_for_it_and_is_refused() {
    use sqlx::Connection;
    let s = Server::start(Db::Postgres).await;
    let (bike, _) = s.bike("retiring", 0.6).await;
    let (_, rider) = s.rider("r").await;
    let mut retire = sqlx::PgConnection::connect(s.db_url()).await.unwrap();
    let mut tx = sqlx::Connection::begin(&mut retire).await.unwrap();
    sqlx::query("UPDATE bikes SET status = 'retired' WHERE id = $1")
        .bind(&bike)
        .execute(&mut *tx)
        .await
        .unwrap();
    let reserve = send(
        &s,
        reqwest::Method::POST,
        "/v1/reservations",
        &rider,
        Some(json!({"bike_id": bike})),
    );
    let waited = a_backend_waits_for_a_lock(&s, &reserve).await;
    tx.commit().await.unwrap();
    let (status, body) = reserve.await.unwrap();
    assert!(
        waited,
        "the reservation did not wait for the retirement in flight: {status} {body}"
    );
    assert_eq!(status, StatusCode::CONFLICT, "{body}");
    assert!(body.contains("retired"), "{body}");
    assert!(body.contains(r#""code":"bike_retired""#), "{body}");
    let dump = s.dump().await;
    assert_eq!(dump["rentals"], json!([]), "a rental on a retired bike");
    retire.close().await.ok();
    s.stop().await;
}

/// A retirement that arrives while a reservation of the bike is being written
/// waits for it and is refused (409, nothing changed): the reservation in
/// flight is played by this test's transaction (it locks the bike row and
/// inserts the rental, as `reserve_tx` does) and commits once the
/// retirement's transaction waits for that row. Before, the retirement looked
/// for open rentals first, found none (the rental was not committed yet), then
/// retired the bike: an open rental on a retired bike. PostgreSQL only.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_retirement_racing_a_reservation_waits_for_it_and_is_refused() {
    use sqlx::Connection;
    let s = Server::start(Db::Postgres).await;
    let (bike, _) = s.bike("reserved", 0.6).await;
    let (rider, _) = s.rider("r").await;
    let mut reserve = sqlx::PgConnection::connect(s.db_url()).await.unwrap();
    let mut tx = sqlx::Connection::begin(&mut reserve).await.unwrap();
    sqlx::query("SELECT id FROM bikes WHERE id = $1 FOR UPDATE")
        .bind(&bike)
        .execute(&mut *tx)
        .await
        .unwrap();
    let now_ms = super::common::t0().timestamp_millis();
    sqlx::query(
        "INSERT INTO rentals (id, bike_id, rider_id, state, reserved_at, expires_at,
                              request_json, setpoint_json, soc_start)
         VALUES ('rent-1', $1, $2, 'reserved', $3, $4, '{}', '{}', 0.6)",
    )
    .bind(&bike)
    .bind(&rider)
    .bind(now_ms)
    .bind(now_ms + 900_000)
    .execute(&mut *tx)
    .await
    .unwrap();
    let retire = send(
        &s,
        reqwest::Method::DELETE,
        &format!("/v1/bikes/{bike}"),
        &s.op,
        None,
    );
    let waited = a_backend_waits_for_a_lock(&s, &retire).await;
    tx.commit().await.unwrap();
    let (status, body) = retire.await.unwrap();
    assert!(
        waited,
        "the retirement did not wait for the reservation in flight: {status} {body}"
    );
    let after = s.dump().await;
    assert_eq!(status, StatusCode::CONFLICT, "{body}");
    assert!(body.contains("open rental"), "{body}");
    assert!(body.contains(r#""code":"bike_has_open_rental""#), "{body}");
    let b = after["bikes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|b| b["id"] == bike.as_str())
        .cloned()
        .unwrap();
    assert_eq!(b["status"], "in_service", "retired with an open rental");
    assert!(
        after["api_tokens"]
            .as_array()
            .unwrap()
            .iter()
            .all(|t| t["revoked_at"].is_null()),
        "a refused retirement revoked tokens"
    );
    reserve.close().await.ok();
    s.stop().await;
}

/// The unlock acknowledgement and the idle report take the bike's and the
/// rental's row locks in one order (the bike first), so the two cannot
/// deadlock. The idle report is played by this test's transaction: it locks
/// the bike, waits until the acknowledgement's transaction waits for the
/// bike, then locks the `unlocking` rental (the idle report's second lock),
/// which must be free. Before, the acknowledgement locked the rental first and
/// then waited for the bike: PostgreSQL found a deadlock and aborted one of
/// the two (a 503 for the bike). PostgreSQL only.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn an_unlock_acknowledgement_and_an_idle_report_lock_the_bike_first() {
    use sqlx::Connection;
    let s = Server::start(Db::Postgres).await;
    let (bike, bike_tok) = s.bike("ordered", 0.6).await;
    let (_, rider) = s.rider("r").await;
    let id = s.reserve(&rider, &bike).await["id"]
        .as_str()
        .unwrap()
        .to_owned();
    let (st, v) = s.act(&id, "unlock", &rider).await;
    assert_eq!(st, StatusCode::OK, "{v}");

    let mut idle = sqlx::PgConnection::connect(s.db_url()).await.unwrap();
    let mut tx = sqlx::Connection::begin(&mut idle).await.unwrap();
    sqlx::query("SELECT id FROM bikes WHERE id = $1 FOR UPDATE")
        .bind(&bike)
        .execute(&mut *tx)
        .await
        .unwrap();
    let ack = send(
        &s,
        reqwest::Method::POST,
        &format!("/v1/rentals/{id}/unlocked"),
        &bike_tok,
        Some(json!({})),
    );
    assert!(
        a_backend_waits_for_a_lock(&s, &ack).await,
        "the acknowledgement did not wait for the bike"
    );
    let second = sqlx::query(
        "SELECT state FROM rentals WHERE bike_id = $1 AND state IN ('unlocking', 'active') FOR UPDATE",
    )
    .bind(&bike)
    .execute(&mut *tx)
    .await;
    assert!(
        second.is_ok(),
        "the idle report's rental lock: {second:?} (the acknowledgement held the rental)"
    );
    tx.commit().await.unwrap();
    let (status, body) = ack.await.unwrap();
    assert_eq!(status, StatusCode::OK, "{body}");
    assert!(body.contains("\"active\""), "{body}");
    idle.close().await.ok();
    s.stop().await;
}

/// The event feed never skips an event whose transaction commits after a
/// later id's. Two raw connections insert events and commit out of order, and
/// a consumer pages on with each page's `next_after` between the commits and
/// after: it sees every event, once. First, `A` writes (it has its
/// transaction id) before `B` inserts an event, then `A` inserts its own
/// (a higher event id) and commits while `B` is still open; then `B` inserts
/// an event, `C` inserts one and commits first. Paging by id alone, the
/// consumer passed `B`'s ids and never saw them. PostgreSQL only: SQLite
/// commits one writer at a time, in id order.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn the_event_feed_misses_no_event_that_commits_out_of_order() {
    use sqlx::Connection;
    let s = Server::start(Db::Postgres).await;
    let (bike, _) = s.bike("feed", 0.6).await;
    let mut seen: Vec<i64> = Vec::new();
    let mut cursor = 0i64;
    let page = |cursor: i64| {
        let s = &s;
        async move {
            let (st, v) = s
                .get(&format!("/v1/events?after={cursor}&limit=2"), Some(&s.op))
                .await;
            assert_eq!(st, StatusCode::OK, "{v}");
            v
        }
    };
    // Page until a page comes back empty.
    macro_rules! drain {
        () => {
            loop {
                let v = page(cursor).await;
                let ids: Vec<i64> = v["events"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|e| e["id"].as_i64().unwrap())
                    .collect();
                cursor = v["next_after"].as_i64().unwrap();
                if ids.is_empty() {
                    break;
                }
                seen.extend(ids);
            }
        };
    }
    drain!();
    let insert =
        "INSERT INTO events (bike_id, event_type, at) VALUES ($1, 'battery_low', 0) RETURNING id";
    let connect = || sqlx::PgConnection::connect(s.db_url());
    let (mut a, mut b, mut c) = (
        connect().await.unwrap(),
        connect().await.unwrap(),
        connect().await.unwrap(),
    );
    let mut ta = sqlx::Connection::begin(&mut a).await.unwrap();
    sqlx::query("UPDATE bikes SET soc = soc WHERE id = $1")
        .bind(&bike)
        .execute(&mut *ta)
        .await
        .unwrap();
    let mut tb = sqlx::Connection::begin(&mut b).await.unwrap();
    let b1: i64 = sqlx::query_scalar(insert)
        .bind(&bike)
        .fetch_one(&mut *tb)
        .await
        .unwrap();
    let a1: i64 = sqlx::query_scalar(insert)
        .bind(&bike)
        .fetch_one(&mut *ta)
        .await
        .unwrap();
    assert!(b1 < a1);
    ta.commit().await.unwrap();
    drain!();
    let b2: i64 = sqlx::query_scalar(insert)
        .bind(&bike)
        .fetch_one(&mut *tb)
        .await
        .unwrap();
    let mut tc = sqlx::Connection::begin(&mut c).await.unwrap();
    let c1: i64 = sqlx::query_scalar(insert)
        .bind(&bike)
        .fetch_one(&mut *tc)
        .await
        .unwrap();
    tc.commit().await.unwrap();
    drain!();
    assert!(!seen.contains(&b1) && !seen.contains(&b2), "{seen:?}");
    tb.commit().await.unwrap();
    drain!();
    let mut want: Vec<i64> = sqlx::query_scalar("SELECT id FROM events ORDER BY id")
        .fetch_all(&mut a)
        .await
        .unwrap();
    assert!([a1, b1, b2, c1].iter().all(|id| want.contains(id)));
    let mut got = seen.clone();
    got.sort_unstable();
    want.sort_unstable();
    assert_eq!(got, want, "served in this order: {seen:?}");
    for conn in [a, b, c] {
        conn.close().await.ok();
    }
    s.stop().await;
}

/// A late lock report whose bike sends news between the report's read and its
/// writes (PostgreSQL reads and writes in two round trips, with no lock held
/// between them) still completes its rental but leaves the bike as the news
/// left it. The idle report in flight is played by this test's transaction:
/// it updates the bike row and commits once the lock report's statement waits
/// for that row; the statement then finds the row changed since its read.
/// PostgreSQL only (SQLite reads and writes in one transaction of its one writer).
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_late_lock_report_yields_to_an_idle_report_written_meanwhile() {
    use sqlx::Connection;
    let s = Server::start_with(Db::Postgres, |c| {
        c.lost_contact_after = std::time::Duration::from_secs(3600)
    })
    .await;
    let (bike, bike_tok) = s.bike("late", 0.6).await;
    let (_, rider) = s.rider("r").await;
    let id = s.ride(&rider, &bike, &bike_tok).await;
    s.advance(3601.0).await;
    let (_, v) = s.get(&format!("/v1/rentals/{id}"), Some(&s.op)).await;
    assert_eq!(v["state"], "lost_contact");

    let mut idle = sqlx::PgConnection::connect(s.db_url()).await.unwrap();
    let mut tx = sqlx::Connection::begin(&mut idle).await.unwrap();
    let now_ms = super::common::t0().timestamp_millis() + 3_601_000;
    sqlx::query(
        "UPDATE bikes SET soc = 0.33, lat = 45.1, lon = 7.7, last_reported = $1 WHERE id = $2",
    )
    .bind(now_ms)
    .bind(&bike)
    .execute(&mut *tx)
    .await
    .unwrap();
    let lock = send_lock(
        &s,
        &id,
        &bike_tok,
        &lock_report(0.5, "2026-06-01T08:30:00Z"),
    );
    let waited = a_backend_waits_for_a_lock(&s, &lock).await;
    tx.commit().await.unwrap();
    let (status, body) = lock.await.unwrap();
    assert!(
        waited,
        "the lock report did not wait for the bike: {status} {body}"
    );
    assert_eq!(status, StatusCode::OK, "{body}");
    let after = s.dump().await;
    let b = after["bikes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|b| b["id"] == bike.as_str())
        .cloned()
        .unwrap();
    assert_eq!(
        (b["soc"].clone(), b["lat"].clone()),
        (json!(0.33), json!(45.1)),
        "{b}"
    );
    assert!(
        !after["bike_reports"]
            .as_array()
            .unwrap()
            .iter()
            .any(|r| r["source"] == "lock"),
        "a lock sample was written for a bike update that did not happen"
    );
    let (_, v) = s.get(&format!("/v1/rentals/{id}"), Some(&s.op)).await;
    assert_eq!(v["state"], "completed", "{v}");
    idle.close().await.ok();
    s.stop().await;
}

/// A lock report takes the bike's row lock before its rental's too, like
/// every rental transition (a force-close, a repeated acknowledgement), so
/// the two cannot deadlock. The transition in flight is played by this
/// test's transaction: it locks the bike, waits until the lock report waits
/// for the bike, then locks the rental, which must be free. PostgreSQL only.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_lock_report_and_a_rental_transition_lock_the_bike_first() {
    use sqlx::Connection;
    let s = Server::start(Db::Postgres).await;
    let (bike, bike_tok) = s.bike("ordered", 0.6).await;
    let (_, rider) = s.rider("r").await;
    let id = s.ride(&rider, &bike, &bike_tok).await;

    let mut close = sqlx::PgConnection::connect(s.db_url()).await.unwrap();
    let mut tx = sqlx::Connection::begin(&mut close).await.unwrap();
    sqlx::query("SELECT id FROM bikes WHERE id = $1 FOR UPDATE")
        .bind(&bike)
        .execute(&mut *tx)
        .await
        .unwrap();
    let lock = send_lock(
        &s,
        &id,
        &bike_tok,
        &lock_report(0.5, "2026-06-01T08:20:00Z"),
    );
    assert!(
        a_backend_waits_for_a_lock(&s, &lock).await,
        "the lock report did not wait for the bike"
    );
    let second = sqlx::query("SELECT id FROM rentals WHERE id = $1 FOR UPDATE")
        .bind(&id)
        .execute(&mut *tx)
        .await;
    assert!(
        second.is_ok(),
        "the transition's rental lock: {second:?} (the lock report held the rental)"
    );
    tx.commit().await.unwrap();
    let (status, body) = lock.await.unwrap();
    assert_eq!(status, StatusCode::OK, "{body}");
    assert!(body.contains("\"completed\""), "{body}");
    close.close().await.ok();
    s.stop().await;
}
