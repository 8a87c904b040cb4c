//! The whole rental loop over HTTP: a simulated fleet through a real fleetd.

mod common;

use serde_json::Value;

fn fleet(args: &[&str]) -> Value {
    common::fleet_sim_json(&[&["fleet"], args, &["--json"]].concat())
}

#[test]
fn every_lock_report_of_twenty_bikes_over_three_days_is_applied_exactly_once() {
    let v = fleet(&["--bikes", "20", "--days", "3", "--seed", "5"]);
    let rides = v["rides"].as_u64().unwrap();
    assert!(rides > 100, "{v}");
    // Completed rentals counted by fleetd = profile updates applied = rides locked.
    assert_eq!(v["rentals_completed"].as_u64().unwrap(), rides, "{v}");
    assert_eq!(v["lock_reports_applied"].as_u64().unwrap(), rides, "{v}");
    assert_eq!(v["lock_reports_pending"].as_u64().unwrap(), 0);
    assert_eq!(v["server_5xx"].as_u64().unwrap(), 0, "{v}");
    assert_eq!(v["errors"].as_u64().unwrap(), 0, "{v}");
    // The EMS fleet holds its charge over three days.
    let end = v["fleet_mean_soc_end"].as_f64().unwrap();
    assert!((end - 0.6).abs() < 0.03, "fleet mean SoC {end}");
    assert_eq!(v["bikes_ever_below_5pct"].as_u64().unwrap(), 0);
}

#[test]
fn the_same_seed_gives_the_same_fleet_whether_the_outboxes_fsync_or_not() {
    let a = fleet(&["--bikes", "8", "--days", "1", "--seed", "3"]);
    let b = fleet(&[
        "--bikes",
        "8",
        "--days",
        "1",
        "--seed",
        "3",
        "--outbox-fsync",
    ]);
    assert_eq!(a["lock_reports_applied"], b["lock_reports_applied"]);
    for key in [
        "rides",
        "unserved_requests",
        "final_soc",
        "hourly_mean_soc",
        "soc_min",
    ] {
        assert_eq!(a[key], b[key], "{key}");
    }
}

#[test]
fn a_conventional_fleet_runs_down_where_the_ems_fleet_does_not() {
    let ems = fleet(&["--bikes", "10", "--days", "2", "--seed", "2"]);
    let conv = fleet(&[
        "--bikes",
        "10",
        "--days",
        "2",
        "--seed",
        "2",
        "--assist",
        "conventional",
    ]);
    let (e, c) = (
        ems["fleet_mean_soc_end"].as_f64().unwrap(),
        conv["fleet_mean_soc_end"].as_f64().unwrap(),
    );
    assert!(c < e - 0.05, "conventional {c} vs EMS {e}");
}

/// An all-parallel fleet and a mixed one (a series ride, too, is a function
/// of its job alone).
#[test]
fn one_and_two_physics_threads_give_the_same_json() {
    let strip = |v: &Value| {
        let mut v = v.clone();
        for key in [
            "threads",
            "setup_s",
            "run_s",
            "wall_s",
            "rides_per_second",
            "physics_wait_s",
        ] {
            v.as_object_mut().unwrap().remove(key);
        }
        v
    };
    for share in ["0", "0.5"] {
        let args = [
            "--bikes",
            "10",
            "--days",
            "2",
            "--seed",
            "9",
            "--series-share",
            share,
        ];
        let one = fleet(&[&args[..], &["--threads", "1"]].concat());
        let two = fleet(&[&args[..], &["--threads", "2"]].concat());
        assert!(one["rides"].as_u64().unwrap() > 30, "{one}");
        if share != "0" {
            let series_rides = &one["by_bike_type"]["series"]["rides"];
            assert!(series_rides.as_u64().unwrap() > 0, "{one}");
        }
        assert_eq!(strip(&one), strip(&two), "--series-share {share}");
    }
}

/// `fleet-sim ARGS` under a shell's `ulimit LIMIT` (e.g. `-Sn 150`).
#[cfg(target_os = "linux")]
fn fleet_sim_with_ulimit(limit: &str, args: &[&str]) -> std::process::Output {
    std::process::Command::new("sh")
        .arg("-c")
        .arg(format!("ulimit {limit} && exec \"$0\" \"$@\""))
        .arg(env!("CARGO_BIN_EXE_fleet-sim"))
        .args(args)
        .output()
        .expect("sh runs")
}

/// Each bike holds its outbox (log and lock) open all run: 100 bikes need
/// 200 descriptors for that alone, more than a soft limit of 150 allows.
/// The run raises its soft limit (the hard one is higher) and completes.
#[cfg(target_os = "linux")]
#[test]
fn a_fleet_larger_than_the_soft_open_file_limit_raises_it_and_runs() {
    let out = fleet_sim_with_ulimit(
        "-Sn 150",
        &[
            "fleet",
            "--bikes",
            "100",
            "--days",
            "1",
            "--rides-per-day",
            "0.3",
            "--seed",
            "4",
            "--json",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(v["errors"].as_u64().unwrap(), 0, "{v}");
    assert_eq!(
        v["lock_reports_applied"].as_u64().unwrap(),
        v["rides"].as_u64().unwrap(),
        "{v}"
    );
}

/// With a hard limit below the need the run is refused before anything
/// starts, and the message says how many files it needs and may have.
#[cfg(target_os = "linux")]
#[test]
fn a_fleet_larger_than_the_hard_open_file_limit_is_refused_with_the_numbers() {
    let out = fleet_sim_with_ulimit(
        "-n 300",
        &["fleet", "--bikes", "100", "--days", "1", "--json"],
    );
    assert!(!out.status.success());
    assert!(out.stdout.is_empty(), "no report on a refused run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("712 open files") && err.contains("at most 300"),
        "{err}"
    );
}

/// Three riders share ten bikes' demand (ten wishes a day each), so many a
/// wish falls while its rider is still on the ride before. fleetd allows one
/// open rental per rider; those wishes used to be sent, refused with 409 and
/// counted as reservation conflicts and unserved riders. Now they wait for
/// the lock. The in-process loop is sequential, so no two riders ever race
/// for one bike: any conflict left would be such a wish.
#[test]
fn a_rider_on_a_ride_is_neither_a_reservation_conflict_nor_unserved_for_it() {
    let v = fleet(&[
        "--bikes", "10", "--days", "2", "--riders", "3", "--seed", "6",
    ]);
    assert_eq!(v["reservation_conflicts"].as_u64(), Some(0), "{v}");
    assert!(v["requests_deferred"].as_u64().unwrap() > 0, "{v}");
    assert_eq!(v["rider_busy"].as_u64(), Some(0), "{v}");
    assert_eq!(v["errors"].as_u64(), Some(0), "{v}");
    let rides = v["rides"].as_u64().unwrap();
    assert_eq!(v["lock_reports_applied"].as_u64(), Some(rides), "{v}");
}

/// Every wish to ride drawn from the demand ends one way: a ride, unserved
/// (no bike near), abandoned (fleetd unreachable six times) or made too late
/// (retried or put off past the run's end). Three riders sharing 300 bikes'
/// demand are on a ride most of the day, so wishes are put off behind each
/// ride and some past midnight; those used to vanish from the counts.
#[test]
fn every_wish_to_ride_is_accounted_for_including_those_put_off_past_the_end() {
    let v = fleet(&[
        "--bikes",
        "300",
        "--days",
        "1",
        "--riders",
        "3",
        "--rides-per-day",
        "1",
        "--seed",
        "1",
    ]);
    let n = |k: &str| v[k].as_u64().unwrap_or_else(|| panic!("{k}: {v}"));
    assert!(n("requests_after_end") > 0, "{v}");
    assert_eq!(n("errors"), 0, "{v}");
    assert_eq!(
        n("requests_drawn"),
        n("rides") + n("unserved_requests") + n("requests_abandoned") + n("requests_after_end"),
        "{v}"
    );
}
