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

async fn five_locks(db: Db) {
    let s = Server::start(db).await;
    let (bike, bike_tok) = s.bike("b1", 0.6).await;
    let (_, rider_tok) = s.rider("frank").await;
    let id = s.ride(&rider_tok, &bike, &bike_tok).await;
    let report = lock_report(0.62, "2026-06-01T08:20:00Z");
    let mut tasks = Vec::new();
    for _ in 0..5 {
        let (http, url, tok, body) = (
            s.http.clone(),
            format!("{}/v1/rentals/{id}/lock", s.base),
            bike_tok.clone(),
            report.clone(),
        );
        tasks.push(tokio::spawn(async move {
            let res = http
                .post(url)
                .bearer_auth(tok)
                .json(&body)
                .send()
                .await
                .unwrap();
            (res.status(), res.text().await.unwrap())
        }));
    }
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
