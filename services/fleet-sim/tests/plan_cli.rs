//! `fleet-sim plan` from the outside: one JSON object on stdout, clear refusals.

use std::path::PathBuf;
use std::process::Command;

fn write(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("fleet-sim-plan-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn plan(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_fleet-sim"))
        .arg("plan")
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .env_remove("RUST_LIB_BACKTRACE")
        .output()
        .unwrap()
}

#[test]
fn prints_one_json_plan_with_the_required_fields() {
    let csv = write("flat.csv", "s_m,z_m\n0,0\n100,0.5\n200,0\n");
    let out = plan(&[
        "--profile",
        csv.to_str().unwrap(),
        "--duration-s",
        "20",
        "--min-avg-speed-kmh",
        "15",
        "--ds-m",
        "10",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.trim().lines().count(), 1);
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    for key in [
        "energy_wh",
        "distance_m",
        "avg_speed_kmh",
        "nodes_expanded",
        "speed_mps",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    let n = v["control"]["t_s"].as_array().unwrap().len();
    assert_eq!(v["control"]["voltage_v"].as_array().unwrap().len(), n);
    assert_eq!(v["speed_mps"].as_array().unwrap().len(), n);
    assert!(v["distance_m"].as_f64().unwrap() >= 20.0 * 15.0 / 3.6 - 1e-3);
}

fn refused(args: &[&str], needle: &str) {
    let out = plan(args);
    assert!(!out.status.success());
    assert!(out.stdout.is_empty());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(needle), "stderr: {err}");
}

#[test]
fn refuses_bad_input_with_a_clear_message() {
    let bad = write("bad.csv", "s_m,z_m\n0,0\n10,1\n10,2\n");
    let p = bad.to_str().unwrap();
    refused(
        &[
            "--profile",
            p,
            "--duration-s",
            "2",
            "--min-avg-speed-kmh",
            "15",
        ],
        "strictly increasing",
    );
    let nan = write("nan.csv", "0,0\n500,NaN\n");
    let p = nan.to_str().unwrap();
    refused(
        &[
            "--profile",
            p,
            "--duration-s",
            "60",
            "--min-avg-speed-kmh",
            "15",
        ],
        "finite",
    );
    let short = write("short.csv", "0,0\n100,0\n");
    let p = short.to_str().unwrap();
    refused(
        &[
            "--profile",
            p,
            "--duration-s",
            "60",
            "--min-avg-speed-kmh",
            "15",
        ],
        "needs 250.0 m",
    );
    // The layers are allocated before any budget: 1 mm on 100 km was gigabytes.
    let far = write("far.csv", "0,0\n100000,0\n");
    let p = far.to_str().unwrap();
    refused(
        &[
            "--profile",
            p,
            "--duration-s",
            "600",
            "--min-avg-speed-kmh",
            "15",
            "--ds-m",
            "0.001",
        ],
        "--ds-m must be 1 to 100 m",
    );
    let long = write("long.csv", "0,0\n5000,0\n");
    let p = long.to_str().unwrap();
    refused(
        &[
            "--profile",
            p,
            "--duration-s",
            "60",
            "--min-avg-speed-kmh",
            "80",
        ],
        "cannot average",
    );
    refused(
        &[
            "--profile",
            "/nonexistent/x.csv",
            "--duration-s",
            "60",
            "--min-avg-speed-kmh",
            "15",
        ],
        "cannot read",
    );
    let gpx = write(
        "nogpx.gpx",
        "<gpx><trk><trkseg><trkpt lat=\"45\" lon=\"1\"></trkpt></trkseg></trk></gpx>",
    );
    let p = gpx.to_str().unwrap();
    refused(
        &[
            "--profile",
            p,
            "--duration-s",
            "60",
            "--min-avg-speed-kmh",
            "15",
        ],
        "no <ele>",
    );
}
