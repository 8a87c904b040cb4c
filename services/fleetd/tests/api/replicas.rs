//! Two fleetd processes (the built binary) on one PostgreSQL behave as one service.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};

use reqwest::StatusCode;
use serde_json::{Value, json};

use super::common::{Db, TestDb, lock_report};

struct Proc {
    child: Child,
    base: String,
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn spawn(url: &str) -> Proc {
    let mut child = Command::new(env!("CARGO_BIN_EXE_fleetd"))
        .arg("serve")
        .env("DATABASE_URL", url)
        .env("BIND", "127.0.0.1:0")
        .env("LOG_FORMAT", "json")
        .env("RUST_LOG", "info")
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let mut lines = BufReader::new(stderr).lines();
    let addr = loop {
        let line = lines
            .next()
            .expect("fleetd exited before listening")
            .unwrap();
        if let Ok(v) = serde_json::from_str::<Value>(&line) {
            if v["fields"]["message"] == "fleetd listening" {
                break v["fields"]["addr"].as_str().unwrap().to_owned();
            }
        }
    };
    // Keep draining the log so the child never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    Proc {
        child,
        base: format!("http://{addr}"),
    }
}

fn operator_token(url: &str) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_fleetd"))
        .args(["token", "create", "--role", "operator"])
        .env("DATABASE_URL", url)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap().trim().to_owned()
}

async fn call(
    http: &reqwest::Client,
    method: reqwest::Method,
    url: String,
    tok: &str,
    body: Option<Value>,
) -> (StatusCode, Value) {
    let mut r = http.request(method, url).bearer_auth(tok);
    if let Some(b) = body {
        r = r.json(&b);
    }
    let res = r.send().await.unwrap();
    let st = res.status();
    (st, res.json().await.unwrap_or(Value::Null))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn two_processes_on_one_postgresql_behave_as_one_service() {
    let db = TestDb::new(Db::Postgres).await;
    // The CLI migrates a fresh database and prints only the token.
    let op = operator_token(&db.url);
    assert!(op.starts_with("sus_") && !op.contains('\n'));
    let a = spawn(&db.url);
    let b = spawn(&db.url);
    let http = reqwest::Client::new();
    use reqwest::Method as M;

    // Register on A, see on B.
    let (st, bike) = call(
        &http,
        M::POST,
        format!("{}/v1/bikes", a.base),
        &op,
        Some(json!({"id": "b1", "soc": 0.5, "lat": 45.0, "lon": 7.0})),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED, "{bike}");
    let bike_tok = bike["token"].as_str().unwrap().to_owned();
    let (st, _) = call(&http, M::GET, format!("{}/v1/bikes/b1", b.base), &op, None).await;
    assert_eq!(st, StatusCode::OK);

    // 50 riders race for the bike across both processes: exactly one wins.
    let mut riders = Vec::new();
    for i in 0..50 {
        let base = if i % 2 == 0 { &a.base } else { &b.base };
        let (st, r) = call(
            &http,
            M::POST,
            format!("{base}/v1/riders"),
            &op,
            Some(json!({"id": format!("r{i}")})),
        )
        .await;
        assert_eq!(st, StatusCode::CREATED);
        riders.push(r["token"].as_str().unwrap().to_owned());
    }
    let mut tasks = Vec::new();
    for (i, t) in riders.iter().enumerate() {
        let base = if i % 2 == 0 {
            a.base.clone()
        } else {
            b.base.clone()
        };
        let (http, t) = (http.clone(), t.clone());
        tasks.push(tokio::spawn(async move {
            call(
                &http,
                M::POST,
                format!("{base}/v1/reservations"),
                &t,
                Some(json!({"bike_id": "b1"})),
            )
            .await
        }));
    }
    let mut winner = None;
    let mut conflicts = 0;
    for (i, t) in tasks.into_iter().enumerate() {
        let (st, v) = t.await.unwrap();
        match st {
            StatusCode::CREATED => {
                assert!(winner.is_none(), "two winners");
                winner = Some((i, v["id"].as_str().unwrap().to_owned()));
            }
            StatusCode::CONFLICT => {
                assert_eq!(v["code"], "rentals_one_open_per_bike", "{v}");
                conflicts += 1;
            }
            other => panic!("unexpected {other}: {v}"),
        }
    }
    assert_eq!(conflicts, 49);
    let (w, rental) = winner.unwrap();

    // The bike long-polls B; the rider unlocks on A; B delivers the command.
    let poll = {
        let (http, url, t) = (
            http.clone(),
            format!("{}/v1/bikes/b1/commands?wait_s=20", b.base),
            bike_tok.clone(),
        );
        tokio::spawn(async move { call(&http, M::GET, url, &t, None).await })
    };
    tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    let (st, v) = call(
        &http,
        M::POST,
        format!("{}/v1/rentals/{rental}/unlock", a.base),
        &riders[w],
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let (st, cmds) = poll.await.unwrap();
    assert_eq!(st, StatusCode::OK);
    assert_eq!(cmds["commands"][0]["rental_id"], rental.as_str());

    // Acknowledge on B, lock on A, the retry on B gets the same answer.
    let (st, _) = call(
        &http,
        M::POST,
        format!("{}/v1/rentals/{rental}/unlocked", b.base),
        &bike_tok,
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK);
    // These replicas run on the system clock: the ride ends now.
    let ended = chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Secs, true);
    let report = lock_report(0.52, &ended);
    let (st, first) = call(
        &http,
        M::POST,
        format!("{}/v1/rentals/{rental}/lock", a.base),
        &bike_tok,
        Some(report.clone()),
    )
    .await;
    assert_eq!(st, StatusCode::OK, "{first}");
    let (st, again) = call(
        &http,
        M::POST,
        format!("{}/v1/rentals/{rental}/lock", b.base),
        &bike_tok,
        Some(report),
    )
    .await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(first, again);
    let (st, p) = call(
        &http,
        M::GET,
        format!("{}/v1/riders/me/profile", b.base),
        &riders[w],
        None,
    )
    .await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(p["ride_count"], 1);

    // A token revoked through A is refused by B.
    let (st, t) = call(
        &http,
        M::POST,
        format!("{}/v1/tokens", a.base),
        &op,
        Some(json!({"role": "operator"})),
    )
    .await;
    assert_eq!(st, StatusCode::CREATED);
    let (st, _) = call(
        &http,
        M::DELETE,
        format!("{}/v1/tokens/{}", a.base, t["id"].as_str().unwrap()),
        &op,
        None,
    )
    .await;
    assert_eq!(st, StatusCode::NO_CONTENT);
    let (st, _) = call(
        &http,
        M::GET,
        format!("{}/v1/fleet/summary", b.base),
        t["token"].as_str().unwrap(),
        None,
    )
    .await;
    assert_eq!(st, StatusCode::UNAUTHORIZED);
    // SIGTERM: graceful shutdown, exit status 0.
    for mut p in [a, b] {
        let pid = p.child.id().to_string();
        assert!(
            Command::new("kill")
                .args(["-TERM", &pid])
                .status()
                .unwrap()
                .success()
        );
        let status = p.child.wait().unwrap();
        assert!(
            status.success(),
            "fleetd exits cleanly on SIGTERM: {status}"
        );
    }
    db.drop_db().await;
}
