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
            (status, ct)
        }));
    }
    let mut ok = 0;
    let mut conflict = 0;
    for t in tasks {
        let (status, ct) = t.await.unwrap();
        if status.is_success() {
            ok += 1;
        } else {
            assert_eq!(status, StatusCode::CONFLICT);
            assert_eq!(ct.as_deref(), Some("application/problem+json"));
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
