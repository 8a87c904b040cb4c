//! The fleet through faults: fleetd killed and restarted under a running
//! simulation, and fleetd unreachable for a simulated hour.
//!
//! The external fleetd is a child process running fleetd's own boot path
//! (`fleetd::serve`, what the `fleetd` binary's `serve` runs) on a SQLite
//! file that survives its restarts. The child is this test binary started
//! again with `SUSTAIN_TEST_FLEETD=1`, running only [`fleetd_child`]: Cargo
//! builds a binary for its own package's tests only (`CARGO_BIN_EXE_fleetd`
//! exists in fleetd's tests, not here), and looking for `target/debug/fleetd`
//! would depend on what was built before; re-executing ourselves always
//! works and is still a separate process that SIGKILL ends mid-write.

use serde_json::Value;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Start of the simulation's clock (`fleet-sim`'s SIM_START).
const SIM_START: &str = "2026-01-05T00:00:00Z";

/// Not a test: the body of the child fleetd process (does nothing unless
/// started by [`Fleetd::spawn`]).
#[test]
#[ignore = "the child fleetd process of the fault tests"]
fn fleetd_child() {
    if std::env::var_os("SUSTAIN_TEST_FLEETD").is_none() {
        return;
    }
    let config = fleetd::config::Config::from_env().expect("fleetd configuration");
    tokio::runtime::Runtime::new()
        .unwrap()
        .block_on(fleetd::serve(config, std::future::pending()))
        .expect("fleetd serves");
}

/// A fleetd child process on a database file that outlives it.
struct Fleetd {
    child: Child,
    port: u16,
    db_url: String,
    env: Vec<(String, String)>,
    /// 5xx answers of the processes killed so far: fleetd's metrics start
    /// from zero at each start, so the run's own count (read at its end)
    /// covers only the last one.
    earlier_5xx: u64,
}

impl Fleetd {
    fn start(dir: &Path, env: &[(&str, &str)]) -> (Self, String) {
        let db_url = format!("sqlite://{}", dir.join("fleet.db").display());
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let token = operator_token(&db_url);
        let mut f = Self {
            child: Self::spawn(&db_url, port, env),
            port,
            db_url,
            env: env
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
            earlier_5xx: 0,
        };
        f.wait_ready();
        (f, token)
    }

    fn spawn<K: AsRef<str>, V: AsRef<str>>(db_url: &str, port: u16, env: &[(K, V)]) -> Child {
        let mut cmd = Command::new(std::env::current_exe().unwrap());
        cmd.args(["fleetd_child", "--exact", "--ignored", "--nocapture"])
            .env("SUSTAIN_TEST_FLEETD", "1")
            .env("DATABASE_URL", db_url)
            .env("BIND", format!("127.0.0.1:{port}"))
            .env("CLOCK", "manual")
            .env("CLOCK_START", SIM_START)
            .env("SWEEP_INTERVAL_S", "3600")
            .env("RUST_LOG", "error")
            .stdout(Stdio::null())
            .stderr(Stdio::inherit());
        for (k, v) in env {
            cmd.env(k.as_ref(), v.as_ref());
        }
        cmd.spawn().expect("starting the child fleetd")
    }

    fn url(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    fn wait_ready(&mut self) {
        let t0 = Instant::now();
        while http_get(self.port, "/healthz").is_none() {
            if let Some(status) = self.child.try_wait().unwrap() {
                panic!("fleetd exited while starting: {status}");
            }
            assert!(
                t0.elapsed() < Duration::from_secs(120),
                "fleetd did not come up"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGKILL, then start again on the same database and port. The 5xx
    /// count is read just before (a 5xx in the instant between is missed).
    fn kill_and_restart(&mut self) {
        self.earlier_5xx += self.server_5xx().expect("fleetd's metrics before the kill");
        self.child.kill().unwrap();
        self.child.wait().unwrap();
        // Let the simulation find it gone before it comes back.
        std::thread::sleep(Duration::from_millis(500));
        self.child = Self::spawn(&self.db_url, self.port, &self.env);
        self.wait_ready();
    }

    /// 5xx answers since this process started (read as fleet-sim reads it).
    fn server_5xx(&self) -> Option<u64> {
        let body = http_get(self.port, "/metrics")?;
        Some(
            body.lines()
                .filter(|l| l.starts_with("fleetd_http_requests_total") && l.contains("status=\"5"))
                .filter_map(|l| l.rsplit(' ').next()?.parse::<u64>().ok())
                .sum(),
        )
    }

    fn completed_rentals(&self) -> Option<u64> {
        let body = http_get(self.port, "/metrics")?;
        body.lines()
            .find(|l| l.starts_with("fleetd_rentals{state=\"completed\"}"))
            .and_then(|l| l.rsplit(' ').next()?.parse().ok())
            .or(Some(0))
    }
}

impl Drop for Fleetd {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// An operator token, created through fleetd's library on the database file.
fn operator_token(db_url: &str) -> String {
    tokio::runtime::Runtime::new().unwrap().block_on(async {
        let store = fleetd::db::Store::connect(db_url).await.unwrap();
        store.migrate().await.unwrap();
        let t = fleetd::auth::create_token(&store, fleetd::auth::Role::Operator, None, None, None)
            .await
            .unwrap();
        store.close().await;
        t.token
    })
}

/// A plain HTTP/1.1 GET on loopback; `None` if fleetd does not answer 200.
fn http_get(port: u16, path: &str) -> Option<String> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(10))).ok()?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut buf = String::new();
    s.read_to_string(&mut buf).ok()?;
    let (head, body) = buf.split_once("\r\n\r\n")?;
    head.starts_with("HTTP/1.1 200").then(|| body.to_string())
}

fn sim_command(args: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_fleet-sim"));
    cmd.arg("fleet")
        .args(args)
        .arg("--json")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    cmd
}

fn finish(child: Child) -> Value {
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "fleet-sim failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

fn assert_exactly_once(v: &Value) {
    let rides = v["rides"].as_u64().unwrap();
    assert!(rides > 0, "{v}");
    assert_eq!(v["lock_reports_applied"].as_u64(), Some(rides), "{v}");
    assert_eq!(v["rentals_completed"].as_u64(), Some(rides), "{v}");
    assert_eq!(v["lock_reports_pending"].as_u64(), Some(0), "{v}");
    assert_eq!(v["lock_reports_dropped"].as_u64(), Some(0), "{v}");
    assert_eq!(v["errors"].as_u64(), Some(0), "{v}");
    assert_eq!(v["server_5xx"].as_u64(), Some(0), "{v}");
}

/// fleetd's fleet statistics are cached for 5 real seconds, which would
/// make two runs against an external fleetd differ by how fast they ran;
/// pinning them to ems-core's defaults makes the comparison isolate the faults.
const PINNED_STATS: (&str, &str) = ("STATS_MIN_RENTALS", "1000000000");

#[test]
fn fleetd_killed_three_times_loses_no_report_and_applies_none_twice() {
    let args = ["--bikes", "12", "--days", "2", "--seed", "11"];
    // The same fleet against an undisturbed fleetd: what the faults must not change.
    let clean = {
        let dir = tempfile::tempdir().unwrap();
        let (f, token) = Fleetd::start(dir.path(), &[PINNED_STATS]);
        let url = f.url();
        let mut a = args.to_vec();
        a.extend(["--server", &url, "--operator-token", &token]);
        finish(sim_command(&a).spawn().unwrap())
    };
    assert_exactly_once(&clean);
    let rides = clean["rides"].as_u64().unwrap();
    assert!(rides >= 30, "{clean}");

    let dir = tempfile::tempdir().unwrap();
    let (mut f, token) = Fleetd::start(dir.path(), &[PINNED_STATS]);
    let url = f.url();
    let mut a = args.to_vec();
    a.extend(["--server", &url, "--operator-token", &token]);
    let mut sim = sim_command(&a).spawn().unwrap();
    // Kill at a fifth, two fifths and three fifths of the run's rides.
    for k in 1..=3u64 {
        let target = rides * k / 5;
        loop {
            if let Some(status) = sim.try_wait().unwrap() {
                panic!("the run ended ({status}) before kill {k} at {target} rides");
            }
            if f.completed_rentals().unwrap_or(0) >= target {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        f.kill_and_restart();
    }
    let faulty = finish(sim);
    eprintln!(
        "killed 3 times: rides {} applied {} completed {} link {}",
        faulty["rides"],
        faulty["lock_reports_applied"],
        faulty["rentals_completed"],
        faulty["link"]
    );
    assert_exactly_once(&faulty);
    // No 5xx from the killed processes either (the run counts the last one's).
    assert_eq!(f.earlier_5xx, 0, "5xx answers before the last restart");
    // The simulation saw fleetd go away and came back each time.
    let link = &faulty["link"];
    assert!(link["retries_real_time"].as_u64().unwrap() >= 3, "{link}");
    assert!(link["clock_resyncs"].as_u64().unwrap() >= 3, "{link}");
    // The restarts took no simulated time: the run is the undisturbed one.
    for key in [
        "rides",
        "lock_reports_applied",
        "unserved_requests",
        "reservation_conflicts",
        "final_soc",
        "hourly_mean_soc",
        "soc_min",
    ] {
        assert_eq!(faulty[key], clean[key], "{key}");
    }
}

#[test]
fn an_hour_without_fleetd_queues_lock_reports_and_retries_riders() {
    // 08:00-09:00 on day 1: the morning peak, rides under way when it starts.
    let v = finish(
        sim_command(&[
            "--bikes",
            "50",
            "--days",
            "2",
            "--seed",
            "4",
            "--outage-at-h",
            "32",
            "--outage-h",
            "1",
            "--retry-for-s",
            "0.05",
        ])
        .spawn()
        .unwrap(),
    );
    let o = &v["outage"];
    // Rides under way finished and their reports waited in the outboxes.
    assert!(o["rides_ended"].as_u64().unwrap() >= 2, "{o}");
    assert!(o["max_pending_reports"].as_u64().unwrap() >= 2, "{o}");
    // New requests failed cleanly and riders asked again later.
    assert!(o["requests_failed"].as_u64().unwrap() > 0, "{o}");
    assert!(v["request_retries"].as_u64().unwrap() > 0, "{v}");
    assert!(v["flush_retries"].as_u64().unwrap() > 0, "{v}");
    // The outboxes drained after the outage, within an hour of its end.
    let drained = o["drained_at_h"].as_f64().expect("drained");
    assert!((33.0..34.0).contains(&drained), "{o}");
    // And every report was applied exactly once.
    assert_exactly_once(&v);
}

/// fleetd killed and never started again: the run ends with an error that
/// says so. It used to retry every request and flush in simulated time, each
/// try spending its real-time budget, and after the last day its bikes'
/// flushes were rescheduled without end, so it never finished. (No deadline
/// here: if the run does not end, neither does the test.)
#[test]
fn fleetd_killed_for_good_ends_the_run_with_an_error_not_never() {
    let dir = tempfile::tempdir().unwrap();
    let (mut f, token) = Fleetd::start(dir.path(), &[PINNED_STATS]);
    let url = f.url();
    let sim = sim_command(&[
        "--bikes",
        "12",
        "--days",
        "2",
        "--seed",
        "11",
        "--retry-for-s",
        "0.2",
        "--hard-retry-for-s",
        "2",
        "--server",
        &url,
        "--operator-token",
        &token,
    ])
    .spawn()
    .unwrap();
    while f.completed_rentals().unwrap_or(0) < 10 {
        std::thread::sleep(Duration::from_millis(10));
    }
    f.child.kill().unwrap();
    f.child.wait().unwrap();
    let out = sim.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the run passed without fleetd");
    assert!(out.stdout.is_empty(), "no report without fleetd's counts");
    assert!(err.contains("unreachable"), "{err}");
}

/// fleetd unreachable from 19:00 to past the run's end: the bikes keep their
/// lock reports and try for two simulated hours after the end, then stop;
/// the report says how many are still queued (not delivered, not lost).
/// The final counts go through the relay after the outage is ended (it used
/// to be dropped, and with every connection cut they found nothing there).
#[test]
fn flushes_stop_after_the_grace_period_and_the_report_says_what_is_pending() {
    let v = finish(
        sim_command(&[
            "--bikes",
            "20",
            "--days",
            "1",
            "--seed",
            "4",
            "--outage-at-h",
            "19",
            "--outage-h",
            "14",
            "--retry-for-s",
            "0.05",
        ])
        .spawn()
        .unwrap(),
    );
    let rides = v["rides"].as_u64().unwrap();
    let pending = v["lock_reports_pending"].as_u64().unwrap();
    assert!(pending > 0, "{v}");
    assert!(v["flushes_abandoned"].as_u64().unwrap() > 0, "{v}");
    assert_eq!(v["outage"]["drained_at_h"], Value::Null, "{v}");
    // Every ride's report is either applied (once) or still queued.
    assert_eq!(
        v["lock_reports_applied"].as_u64().unwrap() + pending,
        rides,
        "{v}"
    );
    assert_eq!(v["lock_reports_dropped"].as_u64(), Some(0), "{v}");
}
