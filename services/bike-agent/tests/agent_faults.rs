//! The standalone agent against a hostile server: a stub HTTP server that
//! answers what a test needs (fleetd cannot be made to send a corrupt
//! set-point or a duplicate command, and bike-agent never depends on fleetd).

use bike_agent::agent::{self, AgentConfig};
use bike_agent::client::{ClientError, FleetClient, MAX_BODY_BYTES};
use bike_agent::hal::SimulatedBike;
use bike_agent::outbox::Outbox;
use bike_agent::session::{SKIP_AFTER_FAILURES, Session, SessionError};
use bike_agent::unconfirmed::Unconfirmed;
use ems_core::ems::profile::Profile;
use ems_core::ems::{SetpointInput, compute_setpoint};

use ems_core::params::BikeParams;
use ems_core::rider::RiderType;
use serde_json::{Value, json};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// What the stub saw: (method, path, body) of every request.
type Log = Arc<Mutex<Vec<(String, String, Value)>>>;
type Handler = Arc<dyn Fn(&str, &str, &Value) -> (u16, Value) + Send + Sync>;
/// A handler that also sets response headers.
type HeaderHandler =
    Arc<dyn Fn(&str, &str, &Value) -> (u16, Vec<(&'static str, String)>, Value) + Send + Sync>;

/// A one-request-per-connection HTTP/1.1 server on loopback.
async fn stub(handler: Handler) -> (String, Log) {
    stub_with_headers(Arc::new(move |m, p, b| {
        let (status, answer) = handler(m, p, b);
        (status, vec![], answer)
    }))
    .await
}

/// [`stub`] whose answers may carry headers. An answer that names its own
/// `Content-Type` and is a JSON string is sent as that string's bytes (a
/// captive portal's `text/html` page, say); every other answer as JSON.
async fn stub_with_headers(handler: HeaderHandler) -> (String, Log) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let base = format!("http://{}", listener.local_addr().unwrap());
    let log: Log = Arc::default();
    let seen = log.clone();
    tokio::spawn(async move {
        loop {
            let Ok((mut sock, _)) = listener.accept().await else {
                return;
            };
            let (handler, seen) = (handler.clone(), seen.clone());
            tokio::spawn(async move {
                let mut buf = Vec::new();
                let mut chunk = [0u8; 4096];
                let head_end = loop {
                    let n = sock.read(&mut chunk).await.unwrap_or(0);
                    if n == 0 {
                        return;
                    }
                    buf.extend_from_slice(&chunk[..n]);
                    if let Some(i) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
                        break i + 4;
                    }
                };
                let head = String::from_utf8_lossy(&buf[..head_end]).to_string();
                let len = head
                    .lines()
                    .find_map(|l| {
                        let (k, v) = l.split_once(':')?;
                        k.eq_ignore_ascii_case("content-length")
                            .then(|| v.trim().parse::<usize>().ok())?
                    })
                    .unwrap_or(0);
                while buf.len() < head_end + len {
                    let n = sock.read(&mut chunk).await.unwrap_or(0);
                    if n == 0 {
                        return;
                    }
                    buf.extend_from_slice(&chunk[..n]);
                }
                let mut words = head.split_whitespace();
                let method = words.next().unwrap_or_default().to_string();
                let path = words.next().unwrap_or_default().to_string();
                let body: Value =
                    serde_json::from_slice(&buf[head_end..head_end + len]).unwrap_or(Value::Null);
                let (status, headers, answer) = handler(&method, &path, &body);
                seen.lock().unwrap().push((method, path, body));
                let raw = headers
                    .iter()
                    .any(|(k, _)| k.eq_ignore_ascii_case("content-type"));
                let (answer, json_type) = match answer {
                    Value::String(page) if raw => (page, ""),
                    answer => (answer.to_string(), "Content-Type: application/json\r\n"),
                };
                let headers: String = headers
                    .iter()
                    .map(|(k, v)| format!("{k}: {v}\r\n"))
                    .collect();
                let res = format!(
                    "HTTP/1.1 {status} X\r\n{json_type}Content-Length: {}\r\n{headers}Connection: close\r\n\r\n{answer}",
                    answer.len()
                );
                let _ = sock.write_all(res.as_bytes()).await;
                let _ = sock.shutdown().await;
            });
        }
    });
    (base, log)
}

/// A set-point as fleetd computes it, as JSON.
fn setpoint() -> Value {
    let sp = compute_setpoint(&SetpointInput::new(
        Profile::default_for(RiderType::Fit),
        0.6,
    ))
    .unwrap();
    serde_json::to_value(sp).unwrap()
}

/// The command-poll answer of a server that offers `cmd` once: the first
/// poll carries it, every later one is empty.
fn offered_once(cmd: Value) -> impl Fn() -> Value + Send + Sync + 'static {
    let offered = Mutex::new(false);
    move || {
        let first = !std::mem::replace(&mut *offered.lock().unwrap(), true);
        let cmds = if first { vec![cmd.clone()] } else { vec![] };
        json!({ "commands": cmds })
    }
}

fn unlock_command(rental: &str, setpoint: Value) -> Value {
    json!({
        "type": "unlock",
        "rental_id": rental,
        "expires_at": "2030-01-01T00:00:00.000Z",
        "setpoint": setpoint,
    })
}

fn session(base: &str, outbox: Outbox) -> Session {
    Session {
        client: FleetClient::new(base, "b1", "t"),
        outbox,
        bike: SimulatedBike::new(BikeParams::default(), 0.6).unwrap(),
        lat: 45.46,
        lon: 9.19,
    }
}

/// A session on `base` whose outbox (in the returned directory, kept alive
/// by the caller) holds one lock report, for rental r1.
fn session_with_a_queued_lock_report(base: &str) -> (tempfile::TempDir, Session) {
    let dir = tempfile::tempdir().unwrap();
    let mut outbox = Outbox::open(dir.path().join("o.log")).unwrap();
    outbox
        .push("lock:r1", "lock_report", "/v1/rentals/r1/lock", json!({}))
        .unwrap();
    (dir, session(base, outbox))
}

fn config() -> AgentConfig {
    AgentConfig {
        poll_wait_s: 0.05,
        min_poll_interval: Duration::from_millis(10),
        ..AgentConfig::default()
    }
}

/// Run the agent for `for_s` seconds, then stop it.
async fn run_for(session: &mut Session, for_s: f64) -> Result<(), SessionError> {
    let (tx, rx) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        tokio::time::sleep(Duration::from_secs_f64(for_s)).await;
        let _ = tx.send(true);
    });
    agent::run(session, &config(), rx).await
}

/// Run the agent until `done` holds for what the stub saw (checked every
/// 10 ms), then stop it. The 120 s cap only keeps a broken agent from hanging
/// the suite; the tests wait for events, never for a time.
async fn run_until(
    session: &mut Session,
    log: &Log,
    done: impl Fn(&Log) -> bool + Send + 'static,
) -> Result<(), SessionError> {
    run_until_with(session, &config(), log, done).await
}

/// [`run_until`] with the agent's settings given, for a bike of either type.
async fn run_until_with<B: AgentBike>(
    session: &mut Session<B>,
    cfg: &AgentConfig,
    log: &Log,
    done: impl Fn(&Log) -> bool + Send + 'static,
) -> Result<(), SessionError> {
    let (tx, rx) = tokio::sync::watch::channel(false);
    let log = log.clone();
    tokio::spawn(async move {
        let start = std::time::Instant::now();
        while !done(&log) && start.elapsed() < Duration::from_secs(120) {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let _ = tx.send(true);
    });
    agent::run(session, cfg, rx).await
}

/// A [`run_until`] condition: `extra` more command polls after the first
/// `method` request to a path ending in `suffix` (what the agent does next,
/// once it has done that).
fn polls_after_first(
    method: &'static str,
    suffix: &'static str,
    extra: usize,
) -> impl Fn(&Log) -> bool + Send + 'static {
    let polls_then = Mutex::new(None);
    move |log| {
        let polls = count(log, |_, p| p.contains("/commands"));
        let mut at = polls_then.lock().unwrap();
        if at.is_none() && count(log, |m, p| m == method && p.ends_with(suffix)) > 0 {
            *at = Some(polls);
        }
        at.is_some_and(|n| polls >= n + extra)
    }
}

/// The bodies of the lock reports the stub received for rental r1, in order.
fn lock_reports(log: &Log) -> Vec<Value> {
    log.lock()
        .unwrap()
        .iter()
        .filter(|(m, p, _)| m == "POST" && p == "/v1/rentals/r1/lock")
        .map(|(_, _, b)| b.clone())
        .collect()
}

fn count(log: &Log, pred: impl Fn(&str, &str) -> bool) -> usize {
    log.lock()
        .unwrap()
        .iter()
        .filter(|(m, p, _)| pred(m, p))
        .count()
}

#[tokio::test]
async fn an_unlock_whose_setpoint_fails_validation_leaves_the_lock_closed_and_the_agent_running() {
    // A newer fleetd's set-point: it decodes, but ems-core refuses to build an EMS from it.
    let mut sp = setpoint();
    sp["version"] = json!(2);
    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => {
            (200, json!({"commands": [unlock_command("r1", sp.clone())]}))
        }
        ("POST", _) => (200, json!({"state": "active"})),
        _ => (404, json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let mut s = session(&base, Outbox::open(dir.path().join("o.log")).unwrap());
    let res = run_for(&mut s, 1.5).await;
    assert!(res.is_ok(), "the agent stopped: {res:?}");
    let acks = count(&log, |m, p| m == "POST" && p.ends_with("/unlocked"));
    assert_eq!(acks, 0, "a ride that cannot run must not be acknowledged");
    // The server keeps offering the command until the reservation expires:
    // the agent backs off instead of polling as fast as the network allows.
    let polls = count(&log, |_, p| p.contains("/commands"));
    assert!(polls < 20, "{polls} polls in 1.5 s");
}

#[tokio::test]
async fn a_repeated_unlock_command_for_a_rental_already_ridden_does_not_open_the_lock_again() {
    // A stale read (a lagging replica, a caching proxy) lists the unlock after
    // it was acknowledged; fleetd answers a repeated acknowledgement with 200
    // (idempotent), and the first lock report closes the rental.
    let sp = setpoint();
    let first_report: Arc<Mutex<Option<Value>>> = Arc::default();
    let (base, log) = stub(Arc::new(move |m, p, body| match (m, p) {
        ("GET", p) if p.contains("/commands") => {
            (200, json!({"commands": [unlock_command("r1", sp.clone())]}))
        }
        ("POST", p) if p.ends_with("/unlocked") => (200, json!({"state": "active"})),
        ("POST", p) if p.ends_with("/lock") => {
            let mut first = first_report.lock().unwrap();
            match &*first {
                None => {
                    *first = Some(body.clone());
                    (200, json!({"state": "completed"}))
                }
                Some(b) if b == body => (200, json!({"state": "completed"})),
                Some(_) => (409, json!({"detail": "a different report closed it"})),
            }
        }
        ("POST", _) => (200, json!({})),
        _ => (404, json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let mut s = session(&base, Outbox::open(dir.path().join("o.log")).unwrap());
    // Until the lock report and three more polls, each offering r1 again.
    run_until(&mut s, &log, polls_after_first("POST", "/lock", 3))
        .await
        .unwrap();
    let acks = count(&log, |m, p| m == "POST" && p.ends_with("/unlocked"));
    let locks = count(&log, |m, p| m == "POST" && p.ends_with("/lock"));
    assert_eq!(
        (acks, locks),
        (1, 1),
        "the bike rode rental r1 more than once"
    );
    assert!(s.outbox.is_empty());
}

/// Run the test `name` again in a child process whose files may not grow
/// (RLIMIT_FSIZE 0, SIGXFSZ ignored so a write fails with EFBIG, as on a full
/// disk); true in that child.
fn in_child_with_a_full_disk(name: &str) -> bool {
    const CHILD: &str = "BIKE_AGENT_FULL_DISK_CHILD";
    if std::env::var_os(CHILD).is_some() {
        return true;
    }
    let out = std::process::Command::new("sh")
        .arg("-c")
        .arg("trap '' XFSZ; ulimit -f 0 && exec \"$0\" \"$@\"")
        .arg(std::env::current_exe().unwrap())
        .args(["--exact", name, "--nocapture", "--test-threads=1"])
        .env(CHILD, "1")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "child failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    false
}

#[tokio::test]
async fn a_lock_report_that_cannot_be_queued_is_still_delivered_and_the_agent_keeps_running() {
    if !in_child_with_a_full_disk(
        "a_lock_report_that_cannot_be_queued_is_still_delivered_and_the_agent_keeps_running",
    ) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mut outbox = Outbox::open(dir.path().join("o.log")).unwrap();
    assert!(
        outbox.push("probe", "x", "/x", json!(1)).is_err(),
        "the disk is full"
    );
    let commands = offered_once(unlock_command("r1", setpoint()));
    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, commands()),
        ("POST", p) if p.ends_with("/unlocked") => (200, json!({"state": "active"})),
        ("POST", _) => (200, json!({"state": "completed"})),
        _ => (404, json!({})),
    }))
    .await;
    let mut s = session(&base, outbox);
    let res = run_until(&mut s, &log, |log| {
        count(log, |m, p| m == "POST" && p == "/v1/rentals/r1/lock") > 0
    })
    .await;
    assert!(res.is_ok(), "the agent stopped: {res:?}");
    let locks = count(&log, |m, p| m == "POST" && p == "/v1/rentals/r1/lock");
    assert_eq!(locks, 1, "the lock report never reached the server");
}

#[tokio::test]
async fn a_server_with_a_shorter_long_poll_limit_still_delivers_the_unlock() {
    // fleetd refuses a wait_s above its LONG_POLL_MAX_S with 422; this one
    // allows 3 s, the agent asks for 25 (its default) until told otherwise.
    let sp = setpoint();
    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => {
            let wait: f64 = p.split("wait_s=").nth(1).unwrap().parse().unwrap();
            if wait > 3.0 {
                (
                    422,
                    json!({"detail": "wait_s: at most 3 s", "code": "poll_window_too_long"}),
                )
            } else {
                (200, json!({"commands": [unlock_command("r1", sp.clone())]}))
            }
        }
        ("POST", p) if p.ends_with("/unlocked") => (200, json!({"state": "active"})),
        ("POST", _) => (200, json!({"state": "completed"})),
        _ => (404, json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let mut s = session(&base, Outbox::open(dir.path().join("o.log")).unwrap());
    let cfg = AgentConfig {
        poll_wait_s: 25.0,
        ..AgentConfig::default()
    };
    run_until_with(&mut s, &cfg, &log, |log| {
        count(log, |m, p| m == "POST" && p.ends_with("/lock")) > 0
    })
    .await
    .unwrap();
    let refused = count(&log, |_, p| p.contains("/commands?wait_s=25"));
    assert_eq!(refused, 1, "the refused window is not asked again");
    let locks = count(&log, |m, p| m == "POST" && p.ends_with("/lock"));
    assert_eq!(locks, 1, "the bike never unlocked");
}

/// Only fleetd's `poll_window_too_long` shortens the long-poll window. Any
/// other 422 on the poll (here a server refusing it as `invalid` three times)
/// is an error like others: the agent backs off and asks for its own window
/// again. It used to read every 422 as "window too long" and halved its
/// window on each, down to plain polls.
#[tokio::test]
async fn a_422_for_another_cause_does_not_shorten_the_long_poll_window() {
    let sp = setpoint();
    let refusals = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => {
            if refusals.fetch_add(1, std::sync::atomic::Ordering::SeqCst) < 3 {
                (
                    422,
                    json!({"detail": "bike b1: not in this fleet", "code": "invalid"}),
                )
            } else {
                (200, json!({"commands": [unlock_command("r1", sp.clone())]}))
            }
        }
        ("POST", p) if p.ends_with("/unlocked") => (200, json!({"state": "active"})),
        ("POST", _) => (200, json!({"state": "completed"})),
        _ => (404, json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let mut s = session(&base, Outbox::open(dir.path().join("o.log")).unwrap());
    let cfg = AgentConfig {
        poll_wait_s: 2.0,
        ..config()
    };
    run_until_with(&mut s, &cfg, &log, |log| {
        count(log, |m, p| m == "POST" && p.ends_with("/lock")) > 0
    })
    .await
    .unwrap();
    let polls = count(&log, |_, p| p.contains("/commands"));
    let full = count(&log, |_, p| p.contains("/commands?wait_s=2"));
    assert!(polls >= 4, "{polls} polls");
    assert_eq!(full, polls, "a window other than 2 s was asked");
}

#[tokio::test]
async fn an_outbox_delivery_answered_with_retry_after_waits_at_least_that_long() {
    // An overloaded server (fleetd's busy planner, a proxy shedding load)
    // answers 503 with Retry-After: 2. The outbox backoff alone would retry
    // within 200 ms; the bike must leave the server alone for the 2 s asked.
    let attempts: Arc<Mutex<Vec<std::time::Instant>>> = Arc::default();
    let seen = attempts.clone();
    let (base, log) = stub_with_headers(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, vec![], json!({"commands": []})),
        ("POST", p) if p.ends_with("/lock") => {
            let mut at = seen.lock().unwrap();
            at.push(std::time::Instant::now());
            if at.len() == 1 {
                let busy = json!({"detail": "busy"});
                (503, vec![("Retry-After", "2".to_string())], busy)
            } else {
                (200, vec![], json!({"state": "completed"}))
            }
        }
        _ => (404, vec![], json!({})),
    }))
    .await;
    let (_dir, mut s) = session_with_a_queued_lock_report(&base);
    run_until(&mut s, &log, |log| {
        count(log, |m, p| m == "POST" && p.ends_with("/lock")) >= 2
    })
    .await
    .unwrap();
    let at = attempts.lock().unwrap();
    assert!(at.len() >= 2, "the report was not retried");
    let gap = at[1] - at[0];
    assert!(gap >= Duration::from_secs(2), "retried after {gap:?}");
    assert!(s.outbox.is_empty(), "delivered on the retry");
}

/// An agent whose first acknowledgement is answered 503 with Retry-After: 2
/// while the reservation has 1 s left; the second answer is `second`. Returns
/// (acknowledgements, lock reports) sent, once the agent has polled three
/// more times after the second acknowledgement (or sent its lock report).
async fn acknowledged_across_the_expiry(second: (u16, Value)) -> (usize, usize) {
    let expires = (chrono::Utc::now() + chrono::Duration::seconds(1))
        .to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
    let mut cmd = unlock_command("r1", setpoint());
    cmd["expires_at"] = json!(expires);
    let commands = offered_once(cmd);
    let acks = Arc::new(Mutex::new(0));
    let (base, log) = stub_with_headers(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, vec![], commands()),
        ("POST", p) if p.ends_with("/unlocked") => {
            let mut n = acks.lock().unwrap();
            *n += 1;
            if *n == 1 {
                let busy = json!({"detail": "busy"});
                (503, vec![("Retry-After", "2".to_string())], busy)
            } else {
                (second.0, vec![], second.1.clone())
            }
        }
        ("POST", _) => (200, vec![], json!({"state": "completed"})),
        _ => (404, vec![], json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let mut s = session(&base, Outbox::open(dir.path().join("o.log")).unwrap());
    let settled = polls_after_first("POST", "/unlocked", 3);
    run_until(&mut s, &log, move |log| {
        let acks = count(log, |m, p| m == "POST" && p.ends_with("/unlocked"));
        let locks = count(log, |m, p| m == "POST" && p.ends_with("/lock"));
        // `settled` starts counting polls at its first call, here after the
        // second acknowledgement.
        locks > 0 || (acks >= 2 && settled(log))
    })
    .await
    .unwrap();
    let acks = count(&log, |m, p| m == "POST" && p.ends_with("/unlocked"));
    let locks = count(&log, |m, p| m == "POST" && p.ends_with("/lock"));
    (acks, locks)
}

#[tokio::test]
async fn an_acknowledgement_retried_past_the_expiry_follows_the_servers_answer() {
    // The first acknowledgement was applied but its answer lost: after the
    // expiry the server repeats its 200, and the bike rides.
    let active = (200, json!({"state": "active"}));
    assert_eq!(acknowledged_across_the_expiry(active).await, (2, 1));
    // It was not applied: after the expiry the server refuses it, and the lock
    // stays closed.
    let gone = (410, json!({"detail": "the reservation expired"}));
    assert_eq!(acknowledged_across_the_expiry(gone).await, (2, 0));
}

#[tokio::test]
async fn a_bike_clock_three_days_behind_reports_the_ride_end_in_the_servers_time() {
    // The bike's real-time clock lost three days (its backup cell ran flat);
    // the server's Date header says what time it is.
    let server_now = || chrono::Utc::now() + chrono::Duration::days(3);
    let date = move || server_now().format("%a, %d %b %Y %H:%M:%S GMT").to_string();
    let commands = offered_once(unlock_command("r1", setpoint()));
    let (base, log) = stub_with_headers(Arc::new(move |m, p, _| {
        let (status, body) = match (m, p) {
            ("GET", p) if p.contains("/commands") => (200, commands()),
            ("POST", p) if p.ends_with("/unlocked") => (200, json!({"state": "active"})),
            ("POST", _) => (200, json!({"state": "completed"})),
            _ => (404, json!({})),
        };
        (status, vec![("Date", date())], body)
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let mut s = session(&base, Outbox::open(dir.path().join("o.log")).unwrap());
    run_until(&mut s, &log, |log| {
        count(log, |m, p| m == "POST" && p.ends_with("/lock")) > 0
    })
    .await
    .unwrap();
    let ended_at = log
        .lock()
        .unwrap()
        .iter()
        .find(|(m, p, _)| m == "POST" && p.ends_with("/lock"))
        .map(|(_, _, body)| body["ended_at"].as_str().unwrap().to_owned())
        .unwrap();
    let ended_at = chrono::DateTime::parse_from_rfc3339(&ended_at).unwrap();
    let behind = server_now() - ended_at.with_timezone(&chrono::Utc);
    assert!(
        behind >= chrono::Duration::zero() && behind < chrono::Duration::minutes(1),
        "ended_at {ended_at} is {behind} before the server's now"
    );
}

/// Rental r1 as fleetd shows it in `state`, its ride started.
fn started(state: &str) -> Value {
    json!({ "id": "r1", "state": state, "started_at": "2030-01-01T00:00:00.000Z" })
}

/// An agent whose every unlock acknowledgement goes unanswered (503), asked
/// afterwards how the rental stands: the server shows `rental`. Returns the
/// log once the agent has sent a lock report or polled three more times
/// after asking.
async fn unanswered_acknowledgement(rental: Value) -> Log {
    let commands = offered_once(unlock_command("r1", setpoint()));
    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, commands()),
        ("POST", p) if p.ends_with("/unlocked") => (503, json!({"detail": "overloaded"})),
        ("GET", "/v1/rentals/r1") => (200, rental.clone()),
        ("POST", p) if p.ends_with("/lock") => (200, json!({"state": "completed"})),
        _ => (404, json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let mut s = session(&base, Outbox::open(dir.path().join("o.log")).unwrap());
    let cfg = AgentConfig {
        retry_attempts: 2,
        ..config()
    };
    let asked = polls_after_first("GET", "/v1/rentals/r1", 3);
    run_until_with(&mut s, &cfg, &log, move |log| {
        count(log, |m, p| m == "POST" && p.ends_with("/lock")) > 0 || asked(log)
    })
    .await
    .unwrap();
    assert!(s.outbox.is_empty(), "a queued report was not delivered");
    log
}

#[tokio::test]
async fn a_ride_the_server_started_but_the_lock_never_opened_for_is_closed_as_unopened() {
    let log = unanswered_acknowledgement(started("active")).await;
    let acks = count(&log, |m, p| m == "POST" && p.ends_with("/unlocked"));
    assert_eq!(acks, 2, "the configured attempts");
    let reports = lock_reports(&log);
    assert_eq!(reports.len(), 1, "the rental was not closed");
    assert_eq!(reports[0]["duration_s"], 0.0);
    assert_eq!(reports[0]["distance_m"], 0.0);
    assert_eq!(reports[0]["energy"]["assist_wh"], 0.0);
}

#[tokio::test]
async fn an_unanswered_acknowledgement_of_a_rental_that_did_not_start_sends_nothing() {
    let expired = json!({ "id": "r1", "state": "expired", "started_at": null });
    let log = unanswered_acknowledgement(expired).await;
    assert_eq!(count(&log, |m, p| m == "GET" && p == "/v1/rentals/r1"), 1);
    assert_eq!(count(&log, |m, p| m == "POST" && p.ends_with("/lock")), 0);
}

/// An operator force-closed the rental before its ride began (fleetd shows
/// no `started_at`): there was no ride, and fleetd refuses a lock report for
/// it (409 `rental_never_started`), so none is sent and the rental is
/// settled (asked once). The bike used to send one, refused every time.
#[tokio::test]
async fn an_unanswered_acknowledgement_of_a_rental_closed_before_it_started_sends_nothing() {
    let closed = json!({ "id": "r1", "state": "force_closed", "started_at": null });
    let log = unanswered_acknowledgement(closed).await;
    assert_eq!(count(&log, |m, p| m == "GET" && p == "/v1/rentals/r1"), 1);
    assert_eq!(count(&log, |m, p| m == "POST" && p.ends_with("/lock")), 0);
}

#[tokio::test]
async fn an_unanswered_acknowledgement_is_still_reconciled_after_a_restart() {
    // First life: the acknowledgement and the question both get 503; the
    // agent stops before it learns anything.
    let commands = offered_once(unlock_command("r1", setpoint()));
    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, commands()),
        _ => (503, json!({"detail": "overloaded"})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("o.log");
    let cfg = AgentConfig {
        retry_attempts: 2,
        ..config()
    };
    let mut s = session(&base, Outbox::open(&path).unwrap());
    run_until_with(&mut s, &cfg, &log, |log| {
        count(log, |m, p| m == "GET" && p == "/v1/rentals/r1") > 0
    })
    .await
    .unwrap();
    drop(s);

    // Second life, the server reachable: it started the ride; the bike
    // closes it as unopened.
    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, json!({"commands": []})),
        ("GET", "/v1/rentals/r1") => (200, started("active")),
        ("POST", "/v1/rentals/r1/lock") => (200, json!({"state": "completed"})),
        _ => (404, json!({})),
    }))
    .await;
    let mut s = session(&base, Outbox::open(&path).unwrap());
    run_until_with(&mut s, &cfg, &log, |log| {
        count(log, |m, p| m == "POST" && p == "/v1/rentals/r1/lock") > 0
    })
    .await
    .unwrap();
    let report = lock_reports(&log)
        .into_iter()
        .next()
        .expect("the ride was not closed after the restart");
    assert_eq!(report["duration_s"], 0.0);
    assert!(s.outbox.is_empty());
    drop(s);
    // Settled: a third life has nothing to ask.
    assert!(bike_agent::unconfirmed::Unconfirmed::open(&path).is_empty());
}

/// fleetd answers an acknowledgement of a rental closed meanwhile (an
/// operator force-closed it between the poll and the acknowledgement) with
/// a 200 that says so: the lock stays closed and no ride is reported.
#[tokio::test]
async fn an_acknowledged_unlock_of_a_closed_rental_leaves_the_lock_closed() {
    for state in ["force_closed", "completed", "lost_contact"] {
        let commands = offered_once(unlock_command("r1", setpoint()));
        let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
            ("GET", p) if p.contains("/commands") => (200, commands()),
            ("POST", p) if p.ends_with("/unlocked") => (200, json!({ "id": "r1", "state": state })),
            ("POST", _) => (200, json!({})),
            _ => (404, json!({})),
        }))
        .await;
        let dir = tempfile::tempdir().unwrap();
        let mut s = session(&base, Outbox::open(dir.path().join("o.log")).unwrap());
        run_until(&mut s, &log, polls_after_first("POST", "/unlocked", 3))
            .await
            .unwrap();
        let locks = count(&log, |m, p| m == "POST" && p.ends_with("/lock"));
        assert_eq!(locks, 0, "{state}: the bike rode a closed rental");
        assert!(s.outbox.is_empty(), "{state}: a report was queued");
    }
}

/// A server that answers every poll at once with nothing (a window of 0, a
/// proxy that does not hold long polls) is polled no faster than
/// `min_poll_interval`, and a failing idle report is backed off rather than
/// sent again on every turn. Only lower bounds of sleeps are relied on
/// (tokio never wakes early), so a slow machine polls less, never more.
#[tokio::test]
async fn an_empty_instant_answer_is_not_polled_again_at_once() {
    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, json!({ "commands": [] })),
        ("POST", p) if p.ends_with("/reports") => (503, json!({"detail": "busy"})),
        _ => (404, json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let mut s = session(&base, Outbox::open(dir.path().join("o.log")).unwrap());
    let cfg = AgentConfig {
        poll_wait_s: 0.0,
        min_poll_interval: Duration::from_millis(200),
        idle_report_every: Duration::ZERO,
        ..config()
    };
    let started = std::time::Instant::now();
    run_until_with(&mut s, &cfg, &log, |log| {
        count(log, |_, p| p.contains("/commands")) >= 5
    })
    .await
    .unwrap();
    let elapsed = started.elapsed().as_secs_f64();
    let polls = count(&log, |_, p| p.contains("/commands"));
    assert!(
        polls as f64 <= elapsed / 0.2 + 2.0,
        "{polls} polls in {elapsed:.2} s"
    );
    // Idle reports: the first at once, then backed off from 1 s.
    let reports = count(&log, |_, p| p.ends_with("/reports"));
    assert!(
        reports as f64 <= elapsed + 2.0,
        "{reports} idle reports in {elapsed:.2} s"
    );
}

/// The server marked the ride lost (the bike was offline past
/// LOST_CONTACT_AFTER_S) or an operator closed it after it started: both
/// take a late lock report, so the unopened ride is closed as for `active`.
#[tokio::test]
async fn an_unanswered_acknowledgement_of_a_ride_since_lost_or_closed_is_closed_as_unopened() {
    for state in ["lost_contact", "force_closed"] {
        let log = unanswered_acknowledgement(started(state)).await;
        let locks = lock_reports(&log);
        assert_eq!(locks.len(), 1, "{state}");
        assert_eq!(locks[0]["duration_s"], 0.0, "{state}");
    }
}

/// A 200 to the acknowledgement that carries no rental: JSON without one,
/// or a proxy's HTML page (not JSON at all). The lock stays closed, and the
/// bike asks the server how the rental stands; it was started, so the
/// unopened ride is closed.
#[tokio::test]
async fn an_acknowledgement_answered_without_a_rental_is_asked_about() {
    let html = vec![("Content-Type", "text/html".to_string())];
    for (headers, page) in [
        (vec![], json!("<html>gateway</html>")),
        (html, json!("<html>")),
    ] {
        let commands = offered_once(unlock_command("r1", setpoint()));
        let (base, log) = stub_with_headers(Arc::new(move |m, p, _| match (m, p) {
            ("GET", p) if p.contains("/commands") => (200, vec![], commands()),
            ("POST", p) if p.ends_with("/unlocked") => (200, headers.clone(), page.clone()),
            ("GET", "/v1/rentals/r1") => (200, vec![], started("active")),
            ("POST", p) if p.ends_with("/lock") => (200, vec![], json!({"state": "completed"})),
            _ => (404, vec![], json!({})),
        }))
        .await;
        let dir = tempfile::tempdir().unwrap();
        let mut s = session(&base, Outbox::open(dir.path().join("o.log")).unwrap());
        let cfg = AgentConfig {
            retry_attempts: 2,
            ..config()
        };
        run_until_with(&mut s, &cfg, &log, |log| {
            count(log, |m, p| m == "POST" && p.ends_with("/lock")) > 0
        })
        .await
        .unwrap();
        let locks = lock_reports(&log);
        assert_eq!(locks.len(), 1);
        assert_eq!(
            locks[0]["duration_s"], 0.0,
            "an unopened ride, not a ridden one"
        );
    }
}

/// A shutdown while the unlock acknowledgement waits out a 5-minute
/// `Retry-After`: the agent stops at once (it used to sit out every retry,
/// up to an hour), the lock stays closed, and the rental is kept on disk to
/// be asked about after the restart. The 60 s cap only keeps a broken agent
/// from hanging the suite.
#[tokio::test]
async fn a_shutdown_is_not_held_up_by_a_long_retry_after() {
    let commands = offered_once(unlock_command("r1", setpoint()));
    let (base, log) = stub_with_headers(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, vec![], commands()),
        ("POST", p) if p.ends_with("/unlocked") => (
            503,
            vec![("Retry-After", "300".to_string())],
            json!({"detail": "busy"}),
        ),
        _ => (404, vec![], json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("o.log");
    let mut s = session(&base, Outbox::open(&path).unwrap());
    let (tx, rx) = tokio::sync::watch::channel(false);
    let watched = log.clone();
    tokio::spawn(async move {
        while count(&watched, |m, p| m == "POST" && p.ends_with("/unlocked")) == 0 {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let _ = tx.send(true);
    });
    let ran =
        tokio::time::timeout(Duration::from_secs(60), agent::run(&mut s, &config(), rx)).await;
    assert!(ran.is_ok(), "the agent did not stop");
    ran.unwrap().unwrap();
    assert_eq!(
        count(&log, |m, p| m == "POST" && p.ends_with("/unlocked")),
        1
    );
    assert!(lock_reports(&log).is_empty());
    drop(s);
    let kept = bike_agent::unconfirmed::Unconfirmed::open(&path);
    assert_eq!(kept.entries().len(), 1, "asked about after the restart");
}

/// A lock report the server refuses to this bike (403: fleetd's answer for a
/// rental of another bike) is kept for an operator to sort out, but it no
/// longer holds the reports queued behind it: before, the flush stopped at it
/// every time, and no later ride of the bike was ever reported.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_report_refused_with_403_does_not_hold_the_ones_behind_it() {
    let (base, log) = stub(Arc::new(|m, p, _| match (m, p) {
        ("POST", "/v1/rentals/r1/lock") => (
            403,
            json!({"detail": "this rental belongs to another bike"}),
        ),
        ("POST", p) if p.ends_with("/lock") => (200, json!({"state": "completed"})),
        _ => (404, json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let mut outbox = Outbox::open(dir.path().join("o.log")).unwrap();
    for r in ["r1", "r2", "r3"] {
        outbox
            .push(
                &format!("lock:{r}"),
                "lock_report",
                &format!("/v1/rentals/{r}/lock"),
                json!({}),
            )
            .unwrap();
    }
    let mut s = session(&base, outbox);
    let e = s.flush_outbox().await.unwrap_err();
    assert_eq!(e.status(), Some(403), "the caller backs off: {e}");
    let sent: Vec<String> = log
        .lock()
        .unwrap()
        .iter()
        .map(|(_, p, _)| p.clone())
        .collect();
    assert_eq!(
        sent,
        [
            "/v1/rentals/r1/lock",
            "/v1/rentals/r2/lock",
            "/v1/rentals/r3/lock"
        ]
    );
    let left: Vec<String> = s.outbox.pending().into_iter().map(|e| e.key).collect();
    assert_eq!(
        left,
        ["lock:r1"],
        "the refused report is kept, the others delivered"
    );
}

/// A server whose long-poll limit was short (3 s) and then rises: the agent
/// that halved its window on the 422s asks for twice the window again every
/// `poll_regrow_after` and ends back at its own 25 s. It used to stay at the
/// short window for good.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_long_poll_window_shortened_by_a_server_grows_back_when_the_limit_rises() {
    let started = std::time::Instant::now();
    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => {
            let wait: f64 = p.split("wait_s=").nth(1).unwrap().parse().unwrap();
            let limit = if started.elapsed() < Duration::from_millis(500) {
                3.0
            } else {
                25.0
            };
            if wait > limit {
                (
                    422,
                    json!({"detail": "wait_s: too long", "code": "poll_window_too_long"}),
                )
            } else {
                (200, json!({"commands": []}))
            }
        }
        _ => (404, json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let mut s = session(&base, Outbox::open(dir.path().join("o.log")).unwrap());
    let cfg = AgentConfig {
        poll_wait_s: 25.0,
        poll_regrow_after: Duration::from_millis(100),
        ..config()
    };
    run_until_with(&mut s, &cfg, &log, |log| {
        count(log, |_, p| p.ends_with("/commands?wait_s=25")) >= 2
    })
    .await
    .unwrap();
    let windows: Vec<String> = log
        .lock()
        .unwrap()
        .iter()
        .filter_map(|(_, p, _)| p.split("wait_s=").nth(1).map(str::to_owned))
        .collect();
    for w in ["12.5", "6.25", "3.125", "1.5625"] {
        assert!(
            windows.contains(&w.to_owned()),
            "{w} not asked: {windows:?}"
        );
    }
    assert_eq!(windows.last().unwrap(), "25", "{windows:?}");
}

/// An agent that dies in the middle of a ride (here: its future is dropped
/// during a real-time ride, as a crash or a power loss would end it) left
/// nothing on disk, so the rental stayed open until the server gave up on it
/// (`LOST_CONTACT_AFTER_S`, 4 h) and the bike was unlisted all that time.
/// The rental is now on disk from before the acknowledgement until the lock
/// report is queued, and the next start closes the ride.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ride_cut_short_by_a_crash_is_closed_at_the_next_start() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("o.log");
    let commands = offered_once(unlock_command("r1", setpoint()));
    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, commands()),
        ("POST", p) if p.ends_with("/unlocked") => (200, json!({"id": "r1", "state": "active"})),
        _ => (404, json!({})),
    }))
    .await;
    let mut s = session(&base, Outbox::open(&path).unwrap());
    let cfg = AgentConfig {
        realtime: true,
        ..config()
    };
    let (_tx, rx) = tokio::sync::watch::channel(false);
    let acked = {
        let log = log.clone();
        async move {
            while count(&log, |m, p| m == "POST" && p.ends_with("/unlocked")) == 0 {
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            // Well into the 20-minute ride (computed at once, then paced).
            tokio::time::sleep(Duration::from_millis(300)).await;
        }
    };
    tokio::select! {
        r = agent::run(&mut s, &cfg, rx) => panic!("the ride ended early: {r:?}"),
        _ = acked => {}
    }
    assert_eq!(count(&log, |m, p| m == "POST" && p.ends_with("/lock")), 0);
    drop(s);

    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, json!({"commands": []})),
        ("GET", "/v1/rentals/r1") => (200, started("active")),
        ("POST", "/v1/rentals/r1/lock") => (200, json!({"state": "completed"})),
        _ => (404, json!({})),
    }))
    .await;
    let mut s = session(&base, Outbox::open(&path).unwrap());
    run_until(&mut s, &log, |log| {
        count(log, |m, p| m == "POST" && p == "/v1/rentals/r1/lock") > 0
    })
    .await
    .unwrap();
    let report = lock_reports(&log)
        .into_iter()
        .next()
        .expect("the ride was not closed after the restart");
    assert_eq!(report["duration_s"], 0.0, "what the ride did died with it");
    assert!(s.outbox.is_empty());
    drop(s);
    assert!(bike_agent::unconfirmed::Unconfirmed::open(&path).is_empty());
}

/// A ride that ends normally leaves nothing to ask about at the next start.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_finished_ride_leaves_nothing_to_reconcile() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("o.log");
    let commands = offered_once(unlock_command("r1", setpoint()));
    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, commands()),
        ("POST", p) if p.ends_with("/unlocked") => (200, json!({"id": "r1", "state": "active"})),
        ("POST", "/v1/rentals/r1/lock") => (200, json!({"state": "completed"})),
        _ => (404, json!({})),
    }))
    .await;
    let mut s = session(&base, Outbox::open(&path).unwrap());
    run_until(&mut s, &log, |log| {
        count(log, |m, p| m == "POST" && p == "/v1/rentals/r1/lock") > 0
    })
    .await
    .unwrap();
    drop(s);
    assert!(bike_agent::unconfirmed::Unconfirmed::open(&path).is_empty());
    assert_eq!(
        count(&log, |m, p| m == "GET" && p == "/v1/rentals/r1"),
        0,
        "nothing to ask about"
    );
}

/// The acknowledgement's answer says the ride was started and then closed
/// without this bike's report (an operator force-closed it, or the server
/// marked it lost while the acknowledgement was retried): the lock stays
/// closed, and the bike closes the rental as unopened, since fleetd lists it
/// nowhere until a report comes. It used to forget the rental, leaving the
/// bike unlisted until its next idle report.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_acknowledged_unlock_of_a_ride_closed_meanwhile_is_closed_as_unopened() {
    for state in ["force_closed", "lost_contact"] {
        let commands = offered_once(unlock_command("r1", setpoint()));
        let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
            ("GET", p) if p.contains("/commands") => (200, commands()),
            ("POST", p) if p.ends_with("/unlocked") => (200, json!({"id": "r1", "state": state})),
            ("GET", "/v1/rentals/r1") => (200, started(state)),
            ("POST", "/v1/rentals/r1/lock") => (200, json!({"state": "completed"})),
            _ => (404, json!({})),
        }))
        .await;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("o.log");
        let mut s = session(&base, Outbox::open(&path).unwrap());
        run_until(&mut s, &log, |log| {
            count(log, |m, p| m == "POST" && p == "/v1/rentals/r1/lock") > 0
        })
        .await
        .unwrap();
        let report = lock_reports(&log).into_iter().next().unwrap();
        assert_eq!(report["duration_s"], 0.0, "{state}: the lock never opened");
        drop(s);
        assert!(bike_agent::unconfirmed::Unconfirmed::open(&path).is_empty());
    }
}

/// The waits of the command polls the stub saw, in order.
fn poll_windows(log: &Log) -> Vec<f64> {
    log.lock()
        .unwrap()
        .iter()
        .filter_map(|(_, p, _)| p.split("wait_s=").nth(1)?.parse().ok())
        .collect()
}

/// A captive portal answers `200 text/html` to everything. The queued lock
/// report stays queued, and the rental the bike has to ask about stays
/// listed: both used to be taken for a refusal, the report dropped and the
/// rental forgotten.
#[tokio::test]
async fn a_captive_portals_page_neither_drops_a_queued_report_nor_forgets_a_rental() {
    let page = || {
        let html = vec![("Content-Type", "text/html".to_string())];
        (200, html, json!("<html><form>Log in</form></html>"))
    };
    let (base, log) = stub_with_headers(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, vec![], json!({"commands": []})),
        ("POST", "/v1/rentals/r1/lock") | ("GET", "/v1/rentals/r2") => page(),
        _ => (404, vec![], json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("o.log");
    let mut outbox = Outbox::open(&path).unwrap();
    outbox
        .push("lock:r1", "lock_report", "/v1/rentals/r1/lock", json!({}))
        .unwrap();
    Unconfirmed::open(&path).add("r2", serde_json::from_value(setpoint()).unwrap());
    let mut s = session(&base, outbox);
    let asked = polls_after_first("GET", "/v1/rentals/r2", 3);
    run_until(&mut s, &log, move |log| {
        asked(log) && count(log, |m, p| m == "POST" && p.ends_with("/lock")) > 0
    })
    .await
    .unwrap();
    assert!(s.outbox.contains("lock:r1"), "the report was dropped");
    drop(s);
    let kept = Unconfirmed::open(&path);
    assert_eq!(kept.entries().len(), 1, "the rental was forgotten");
}

/// An unlock offered again for a rental whose lock report is still queued
/// (a restart emptied the memory of rides; or `reconcile` closed the ride and
/// the server has not got that report yet) is not acknowledged: the ride is
/// over. It was ridden again, and its report thrown away as already queued.
#[tokio::test]
async fn an_unlock_offered_again_while_its_report_is_queued_is_not_ridden_again() {
    let sp = setpoint();
    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => {
            (200, json!({"commands": [unlock_command("r1", sp.clone())]}))
        }
        ("POST", p) if p.ends_with("/unlocked") => (200, json!({"state": "active"})),
        ("POST", p) if p.ends_with("/lock") => (503, json!({"detail": "busy"})),
        _ => (404, json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let mut outbox = Outbox::open(dir.path().join("o.log")).unwrap();
    let report = json!({"distance_m": 1234.0});
    outbox
        .push(
            "lock:r1",
            "lock_report",
            "/v1/rentals/r1/lock",
            report.clone(),
        )
        .unwrap();
    let mut s = session(&base, outbox);
    run_until(&mut s, &log, |log| {
        count(log, |_, p| p.contains("/commands")) >= 3
    })
    .await
    .unwrap();
    let acks = count(&log, |m, p| m == "POST" && p.ends_with("/unlocked"));
    assert_eq!(acks, 0, "a ride that is over was acknowledged again");
    assert_eq!(s.outbox.pending()[0].body, report);
}

/// A report held in the outbox no longer cuts every long poll to 2 s: the
/// poll ends in time for the outbox's next try, so with that a minute away
/// (a 403 with `Retry-After: 60`) it lasts the agent's 25 s window, and with
/// it 5 s away (a 503 with `Retry-After: 5`) it lasts at most those 5 s.
#[tokio::test]
async fn a_held_report_shortens_the_long_poll_only_until_its_next_try() {
    for (status, retry_after, longest) in [(403, "60", 25.0), (503, "5", 5.0)] {
        let (base, log) = stub_with_headers(Arc::new(move |m, p, _| match (m, p) {
            ("GET", p) if p.contains("/commands") => (200, vec![], json!({"commands": []})),
            ("POST", p) if p.ends_with("/lock") => (
                status,
                vec![("Retry-After", retry_after.to_string())],
                json!({"detail": "not now"}),
            ),
            _ => (404, vec![], json!({})),
        }))
        .await;
        let (_dir, mut s) = session_with_a_queued_lock_report(&base);
        let cfg = AgentConfig {
            poll_wait_s: 25.0,
            ..config()
        };
        run_until_with(&mut s, &cfg, &log, |log| {
            count(log, |_, p| p.contains("/commands")) >= 3
        })
        .await
        .unwrap();
        let windows = poll_windows(&log);
        assert!(
            windows.iter().all(|w| (2.0..=longest).contains(w)),
            "{status}: {windows:?}"
        );
        if status == 403 {
            assert!(windows.iter().all(|w| *w == 25.0), "{windows:?}");
        }
    }
}

/// A report the server answers 500 every time (a bug its data trips) is
/// passed over after [`SKIP_AFTER_FAILURES`] tries in a row, and kept; the
/// report queued behind it, which the server takes, is delivered. It used to
/// wait behind the failing one for good.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_report_the_server_keeps_failing_on_does_not_hold_the_ones_behind_it() {
    let (base, log) = stub(Arc::new(|m, p, _| match (m, p) {
        ("POST", "/v1/rentals/r1/lock") => (500, json!({"detail": "internal error"})),
        ("POST", p) if p.ends_with("/lock") => (200, json!({"state": "completed"})),
        _ => (404, json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let mut outbox = Outbox::open(dir.path().join("o.log")).unwrap();
    for r in ["r1", "r2"] {
        let path = format!("/v1/rentals/{r}/lock");
        outbox
            .push(&format!("lock:{r}"), "lock_report", &path, json!({}))
            .unwrap();
    }
    let mut s = session(&base, outbox);
    for _ in 0..SKIP_AFTER_FAILURES {
        let e = s.flush_outbox().await.unwrap_err();
        assert_eq!(e.status(), Some(500), "the caller backs off: {e}");
    }
    let sent: Vec<String> = log
        .lock()
        .unwrap()
        .iter()
        .map(|(_, p, _)| p.clone())
        .collect();
    let mut expected = vec!["/v1/rentals/r1/lock"; SKIP_AFTER_FAILURES as usize];
    expected.push("/v1/rentals/r2/lock");
    assert_eq!(sent, expected);
    let left: Vec<String> = s.outbox.pending().into_iter().map(|e| e.key).collect();
    assert_eq!(
        left,
        ["lock:r1"],
        "the failing report is kept, r2 delivered"
    );
}

/// Rides that start a few metres from the antimeridian and the North Pole:
/// every lock report's position is in WGS84 range (fleetd refuses one that is
/// not, and a refused report is dropped for good). The position used to run
/// past ±180° and 90°.
#[tokio::test]
async fn rides_across_the_antimeridian_and_a_pole_report_positions_in_range() {
    let rides = 4;
    let offered = Mutex::new(0);
    let sp = setpoint();
    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => {
            let mut n = offered.lock().unwrap();
            *n += 1;
            let cmds = if *n <= rides {
                vec![unlock_command(&format!("r{n}"), sp.clone())]
            } else {
                vec![]
            };
            (200, json!({ "commands": cmds }))
        }
        ("POST", p) if p.ends_with("/unlocked") => (200, json!({"state": "active"})),
        ("POST", p) if p.ends_with("/lock") => (200, json!({"state": "completed"})),
        _ => (404, json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let mut s = session(&base, Outbox::open(dir.path().join("o.log")).unwrap());
    // The first ride goes west (seed 1): across -180°, then across 90°.
    (s.lat, s.lon) = (89.999, -179.999);
    run_until(&mut s, &log, move |log| {
        count(log, |m, p| m == "POST" && p.ends_with("/lock")) >= rides
    })
    .await
    .unwrap();
    let positions: Vec<(f64, f64)> = log
        .lock()
        .unwrap()
        .iter()
        .filter(|(m, p, _)| m == "POST" && p.ends_with("/lock"))
        .map(|(_, _, b)| (b["lat"].as_f64().unwrap(), b["lon"].as_f64().unwrap()))
        .collect();
    assert_eq!(positions.len(), rides);
    assert!(
        positions
            .iter()
            .all(|(lat, lon)| lat.abs() <= 90.0 && lon.abs() <= 180.0),
        "{positions:?}"
    );
}

/// An idle-report period longer than the time since the machine booted (the
/// monotonic clock's age) does not panic: the first report is still sent at
/// once, and the next not before the period.
#[tokio::test]
async fn an_idle_report_period_longer_than_the_uptime_does_not_panic() {
    let (base, log) = stub(Arc::new(|m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, json!({"commands": []})),
        ("POST", p) if p.ends_with("/reports") => (200, json!({})),
        _ => (404, json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let mut s = session(&base, Outbox::open(dir.path().join("o.log")).unwrap());
    let cfg = AgentConfig {
        idle_report_every: Duration::MAX,
        ..config()
    };
    run_until_with(&mut s, &cfg, &log, |log| {
        count(log, |_, p| p.contains("/commands")) >= 3
    })
    .await
    .unwrap();
    assert_eq!(count(&log, |_, p| p.ends_with("/reports")), 1);
}

/// A shutdown in the middle of a `--realtime` ride ends the ride: its report
/// is queued at once and the agent stops. It used to sleep out the rest of
/// the ride (20 minutes here) with the shutdown ignored. The 60 s cap only
/// keeps a broken agent from hanging the suite.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_shutdown_in_the_middle_of_a_realtime_ride_queues_its_report_at_once() {
    let commands = offered_once(unlock_command("r1", setpoint()));
    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, commands()),
        ("POST", p) if p.ends_with("/unlocked") => (200, json!({"id": "r1", "state": "active"})),
        ("POST", p) if p.ends_with("/lock") => (503, json!({"detail": "busy"})),
        _ => (404, json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("o.log");
    let mut s = session(&base, Outbox::open(&path).unwrap());
    let cfg = AgentConfig {
        realtime: true,
        ..config()
    };
    let (tx, rx) = tokio::sync::watch::channel(false);
    let watched = log.clone();
    tokio::spawn(async move {
        while count(&watched, |m, p| m == "POST" && p.ends_with("/unlocked")) == 0 {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        // Well into the 20-minute ride (computed at once, then paced).
        tokio::time::sleep(Duration::from_millis(300)).await;
        let _ = tx.send(true);
    });
    let ran = tokio::time::timeout(Duration::from_secs(60), agent::run(&mut s, &cfg, rx)).await;
    assert!(ran.is_ok(), "the agent did not stop");
    ran.unwrap().unwrap();
    let queued = s.outbox.pending();
    assert_eq!(queued.len(), 1, "the ride's report was not queued");
    assert_eq!(queued[0].key, "lock:r1");
    assert!(
        queued[0].body["distance_m"].as_f64().unwrap() > 0.0,
        "a ridden ride"
    );
    drop(s);
    assert!(Unconfirmed::open(&path).is_empty());
}

// ---- The series-hybrid bike (bike_type "series") ----

use bike_agent::series_bike::SimulatedSeriesBike;
use bike_agent::session::AgentBike;
use ems_core::series::SeriesParams;
use ems_core::series::setpoint::{SeriesSetpointInput, compute_series_setpoint};

/// SoC of the test bikes at start.
const SOC0: f64 = 0.6;

/// A series set-point as fleetd computes it for a 20-minute ride of the
/// bike at [`SOC0`] with the fleet's battery goal (−6.9 W: it charges),
/// planned flat over the distance a rider of the trip generator covers.
fn series_setpoint() -> ems_core::series::setpoint::SeriesSetpoint {
    compute_series_setpoint(&SeriesSetpointInput {
        params: SeriesParams::default(),
        soc: SOC0,
        power_goal_w: -6.9,
        duration_s: 1200.0,
        distance_m: 5000.0,
        slope_rad: &[],
        step_m: 0.0,
    })
    .unwrap()
}

fn typed_unlock_command(rental: &str, bike_type: &str, setpoint: Value) -> Value {
    let mut cmd = unlock_command(rental, setpoint);
    cmd["bike_type"] = json!(bike_type);
    cmd
}

fn series_session(base: &str, outbox: Outbox) -> Session<SimulatedSeriesBike> {
    Session {
        client: FleetClient::new(base, "b1", "t"),
        outbox,
        bike: SimulatedSeriesBike::new(SeriesParams::default(), SOC0).unwrap(),
        lat: 45.46,
        lon: 9.19,
    }
}

/// [`run_until`] for a bike of either type.
async fn run_bike_until<B: AgentBike>(
    session: &mut Session<B>,
    log: &Log,
    done: impl Fn(&Log) -> bool + Send + 'static,
) -> Result<(), SessionError> {
    run_until_with(session, &config(), log, done).await
}

/// A server that offers `cmd` (once) and accepts everything.
async fn accepting_stub(cmd: Value) -> (String, Log) {
    let commands = offered_once(cmd);
    stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, commands()),
        ("POST", p) if p.ends_with("/unlocked") => (200, json!({"state": "active"})),
        ("POST", p) if p.ends_with("/lock") => (200, json!({"state": "completed"})),
        ("POST", _) => (200, json!({})),
        _ => (404, json!({})),
    }))
    .await
}

#[tokio::test]
async fn a_series_bike_rides_its_series_setpoint_and_reports_its_charge_without_psi() {
    let sp = series_setpoint();
    let (base, log) = accepting_stub(typed_unlock_command(
        "r1",
        "series",
        serde_json::to_value(sp).unwrap(),
    ))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let mut s = series_session(&base, Outbox::open(dir.path().join("o.log")).unwrap());
    run_bike_until(&mut s, &log, polls_after_first("POST", "/lock", 2))
        .await
        .unwrap();
    let reports = lock_reports(&log);
    assert_eq!(reports.len(), 1, "{reports:?}");
    let r = &reports[0];
    assert!(r.get("psi").is_none(), "a series bike sends no psi: {r}");
    let soc = r["soc"].as_f64().unwrap();
    // The bike's own SoC, less the idle drain since the lock.
    assert!(
        (0.0..1e-6).contains(&(soc - s.bike.soc())),
        "{soc} {}",
        s.bike.soc()
    );
    assert!(r["duration_s"].as_f64().unwrap() >= 1200.0, "{r}");
    assert!(r["distance_m"].as_f64().unwrap() > 2000.0, "{r}");
    // The charge stored is the SoC change in energy: Q_b·v_oc·ΔSoC, v_oc
    // over the ride's SoC range (the idle drain before the ride is a few
    // µWh).
    let p = SeriesParams::default();
    let charged_wh = r["energy"]["charged_wh"].as_f64().unwrap();
    let expected_wh = p.capacity_c() * p.ocv_v(0.5 * (SOC0 + soc)) * (soc - SOC0) / 3600.0;
    assert!(
        (charged_wh - expected_wh).abs() < 0.01 * expected_wh.abs() + 0.01,
        "charged {charged_wh} Wh, SoC {SOC0} → {soc} is {expected_wh} Wh"
    );
    assert!(r["energy"]["assist_wh"].as_f64().unwrap() > 0.0, "{r}");
    // π_s brought the ride to the set-point's target; the battery alone
    // would have drawn several points.
    let target = SOC0 + sp.soc_change();
    assert!(
        (soc - target).abs() < 0.005,
        "SoC {soc}, target {target} (charged {charged_wh} Wh)"
    );
    assert!(s.outbox.is_empty());
}

#[tokio::test]
async fn a_series_command_to_a_parallel_bike_keeps_the_lock_closed_and_the_agent_running() {
    let sp = serde_json::to_value(series_setpoint()).unwrap();
    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (
            200,
            json!({"commands": [typed_unlock_command("r1", "series", sp.clone())]}),
        ),
        ("POST", _) => (200, json!({"state": "active"})),
        _ => (404, json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let mut s = session(&base, Outbox::open(dir.path().join("o.log")).unwrap());
    let res = run_for(&mut s, 1.5).await;
    assert!(res.is_ok(), "the agent stopped: {res:?}");
    let acks = count(&log, |m, p| m == "POST" && p.ends_with("/unlocked"));
    assert_eq!(acks, 0, "a parallel bike acknowledged a series unlock");
    assert!(lock_reports(&log).is_empty());
    let polls = count(&log, |_, p| p.contains("/commands"));
    assert!((2..20).contains(&polls), "{polls} polls in 1.5 s");
    assert!(
        !s.bike.riding() && SOC0 - s.bike.soc() < 1e-6,
        "the bike rode"
    );
}

/// A parallel command (named, or without `bike_type`: an older fleetd) and a
/// series command whose set-point fails validation: a series bike opens its
/// lock for none of them, and keeps polling.
#[tokio::test]
async fn a_series_bike_refuses_parallel_and_invalid_commands_and_keeps_running() {
    let mut bad = serde_json::to_value(series_setpoint()).unwrap();
    bad["version"] = json!(2);
    let cmds = json!({"commands": [
        typed_unlock_command("r1", "parallel", setpoint()),
        unlock_command("r2", setpoint()),
        typed_unlock_command("r3", "series", bad),
    ]});
    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, cmds.clone()),
        ("POST", _) => (200, json!({"state": "active"})),
        _ => (404, json!({})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("o.log");
    let mut s = series_session(&base, Outbox::open(&path).unwrap());
    let (tx, rx) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        tokio::time::sleep(Duration::from_secs_f64(1.5)).await;
        let _ = tx.send(true);
    });
    let res = agent::run(&mut s, &config(), rx).await;
    assert!(res.is_ok(), "the agent stopped: {res:?}");
    let posts: Vec<String> = log
        .lock()
        .unwrap()
        .iter()
        .filter(|(m, p, _)| m == "POST" && !p.ends_with("/reports"))
        .map(|(_, p, _)| p.clone())
        .collect();
    assert!(posts.is_empty(), "the series bike acted on {posts:?}");
    let polls = count(&log, |_, p| p.contains("/commands"));
    assert!((2..20).contains(&polls), "{polls} polls in 1.5 s");
    assert!(s.outbox.is_empty() && !s.bike.riding());
}

/// A command without `bike_type` (an older fleetd) is a parallel bike's: the
/// parallel bike rides it and reports its ψ.
#[tokio::test]
async fn a_command_without_a_bike_type_is_taken_as_parallel() {
    let cmd = unlock_command("r1", setpoint());
    assert!(cmd.get("bike_type").is_none());
    let (base, log) = accepting_stub(cmd).await;
    let dir = tempfile::tempdir().unwrap();
    let mut s = session(&base, Outbox::open(dir.path().join("o.log")).unwrap());
    run_until(&mut s, &log, polls_after_first("POST", "/lock", 1))
        .await
        .unwrap();
    let reports = lock_reports(&log);
    assert_eq!(reports.len(), 1);
    assert!(reports[0]["psi"].is_object(), "{}", reports[0]);
    let expected = ems_core::ems::profile::Profile::default_for(RiderType::Fit);
    let psi: Profile = serde_json::from_value(reports[0]["psi"].clone()).unwrap();
    assert_eq!(psi.version, expected.version);
}

/// A series bike's unlock acknowledgement goes unanswered and the agent stops
/// before it learns how the rental stands; at its next start the server says
/// the ride is on. The rental kept beside the outbox must come back as a
/// series one (its set-point is a `SeriesSetpoint` on disk), and the bike
/// closes it with a series lock report of an unopened ride: no ψ (fleetd
/// refuses ψ from a series bike), no time, no distance, the bike's own SoC.
#[tokio::test]
async fn a_series_ride_started_without_the_bike_is_closed_as_unopened_after_a_restart() {
    let sp = serde_json::to_value(series_setpoint()).unwrap();
    let commands = offered_once(typed_unlock_command("r1", "series", sp));
    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, commands()),
        _ => (503, json!({"detail": "overloaded"})),
    }))
    .await;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("o.log");
    let cfg = AgentConfig {
        retry_attempts: 2,
        ..config()
    };
    let mut s = series_session(&base, Outbox::open(&path).unwrap());
    run_until_with(&mut s, &cfg, &log, |log| {
        count(log, |m, p| m == "GET" && p == "/v1/rentals/r1") > 0
    })
    .await
    .unwrap();
    assert!(!s.bike.riding(), "the lock opened without an answer");
    drop(s);
    assert_eq!(
        bike_agent::unconfirmed::Unconfirmed::<ems_core::series::setpoint::SeriesSetpoint>::open_for(&path)
            .entries()
            .len(),
        1,
        "the unanswered rental was not kept for the next start"
    );

    let (base, log) = stub(Arc::new(move |m, p, _| match (m, p) {
        ("GET", p) if p.contains("/commands") => (200, json!({"commands": []})),
        ("GET", "/v1/rentals/r1") => (200, started("active")),
        ("POST", "/v1/rentals/r1/lock") => (200, json!({"state": "completed"})),
        _ => (404, json!({})),
    }))
    .await;
    let mut s = series_session(&base, Outbox::open(&path).unwrap());
    run_until_with(&mut s, &cfg, &log, |log| {
        count(log, |m, p| m == "POST" && p == "/v1/rentals/r1/lock") > 0
    })
    .await
    .unwrap();
    let reports = lock_reports(&log);
    assert_eq!(reports.len(), 1, "the ride was not closed: {reports:?}");
    let r = &reports[0];
    assert!(r.get("psi").is_none(), "a series bike sends no psi: {r}");
    assert_eq!(r["duration_s"], 0.0);
    assert_eq!(r["distance_m"], 0.0);
    assert_eq!(r["energy"]["assist_wh"], 0.0);
    let soc = r["soc"].as_f64().unwrap();
    assert!((soc - SOC0).abs() < 1e-6, "SoC {soc}: the bike never rode");
    assert!(s.outbox.is_empty());
    drop(s);
    assert!(
        bike_agent::unconfirmed::Unconfirmed::<ems_core::series::setpoint::SeriesSetpoint>::open_for(&path)
            .is_empty(),
        "settled: a third start has nothing to ask"
    );
}

/// A body longer than [`MAX_BODY_BYTES`] (a proxy's page, a broken or
/// hostile server) was read whole into memory for as long as the request's
/// timeout let the bytes flow. A 2xx that long is refused (transient: a
/// retry with backoff), an error's detail is cut short.
#[tokio::test]
async fn an_answer_longer_than_the_body_limit_is_refused_not_read_whole() {
    let pad = "x".repeat(2 * MAX_BODY_BYTES);
    let (base, _log) = stub_with_headers(Arc::new(move |_, p, _| {
        if p.contains("/commands") {
            (200, vec![], json!({"commands": [], "pad": pad}))
        } else {
            let html = vec![("Content-Type", "text/html".to_string())];
            (503, html, json!(pad))
        }
    }))
    .await;
    let client = FleetClient::new(&base, "b1", "t");
    let err = client.poll_commands(0.0).await.unwrap_err();
    assert!(
        matches!(err, ClientError::Decode(_)) && err.retryable(),
        "{err}"
    );
    match client.post("/v1/rentals/r1/lock", &json!({})).await {
        Err(ClientError::Status {
            status: 503,
            detail,
            ..
        }) => assert!(detail.len() <= 1024, "a detail of {} bytes", detail.len()),
        other => panic!("{other:?}"),
    }
}

/// A captive portal's page (HTML) with its own, wrong clock does not set
/// the bike's idea of the server's time; fleetd's JSON answer with the same
/// `Date` does. The portal's clock moved the next lock report's `ended_at`.
#[tokio::test]
async fn a_date_on_a_page_that_is_not_fleetds_leaves_the_clock_alone() {
    let ahead = || {
        (chrono::Utc::now() + chrono::Duration::days(3))
            .format("%a, %d %b %Y %H:%M:%S GMT")
            .to_string()
    };
    let (base, _log) = stub_with_headers(Arc::new(move |_, p, _| {
        if p.contains("/commands") {
            (200, vec![("Date", ahead())], json!({"commands": []}))
        } else {
            let portal = vec![
                ("Date", ahead()),
                ("Content-Type", "text/html; charset=utf-8".to_string()),
            ];
            (200, portal, json!("<html>sign in to the Wi-Fi</html>"))
        }
    }))
    .await;
    let client = FleetClient::new(&base, "b1", "t");
    let _ = client.post("/v1/rentals/r1/lock", &json!({})).await;
    let off = client.server_now() - chrono::Utc::now();
    assert!(
        off.num_seconds().abs() < 60,
        "learnt from the portal: {off}"
    );
    client.poll_commands(0.0).await.unwrap();
    let off = client.server_now() - chrono::Utc::now();
    assert!(
        off > chrono::Duration::days(2),
        "not learnt from fleetd: {off}"
    );
}

/// An empty 2xx (a proxy's or captive portal's) is not fleetd's answer to a
/// lock report (the rental, a JSON object): the report stays queued and the
/// flush ends with a transient error, so the agent backs off and retries.
/// It was taken as delivered, and the report retired for good.
#[tokio::test]
async fn an_empty_2xx_to_a_lock_report_keeps_it_queued() {
    let (base, log) = stub_with_headers(Arc::new(move |_, _, _| {
        (
            200,
            vec![("Content-Type", "text/plain".to_string())],
            json!(""),
        )
    }))
    .await;
    let (_dir, mut s) = session_with_a_queued_lock_report(&base);
    let err = s.flush_outbox().await.unwrap_err();
    assert!(err.retryable(), "{err}");
    assert_eq!(lock_reports(&log).len(), 1, "the report was sent");
    assert!(s.outbox.contains("lock:r1"), "the report was retired");
}
