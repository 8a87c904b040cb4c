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

/// One refused invocation of `fleet-sim plan`.
struct Refusal {
    /// The profile's file name, written with `text` (`None`: a path that
    /// does not exist).
    file: &'static str,
    text: Option<&'static str>,
    duration_s: &'static str,
    min_avg_speed_kmh: &'static str,
    extra: &'static [&'static str],
    /// What stderr must say.
    says: &'static str,
}

const fn refusal(
    file: &'static str,
    text: Option<&'static str>,
    duration_s: &'static str,
    min_avg_speed_kmh: &'static str,
    says: &'static str,
) -> Refusal {
    Refusal {
        file,
        text,
        duration_s,
        min_avg_speed_kmh,
        extra: &[],
        says,
    }
}

#[test]
fn refuses_bad_input_with_a_clear_message() {
    let cases = [
        refusal(
            "bad.csv",
            Some("s_m,z_m\n0,0\n10,1\n10,2\n"),
            "2",
            "15",
            "strictly increasing",
        ),
        refusal("nan.csv", Some("0,0\n500,NaN\n"), "60", "15", "finite"),
        refusal(
            "short.csv",
            Some("0,0\n100,0\n"),
            "60",
            "15",
            "needs 250.0 m",
        ),
        // The layers are allocated before any budget: 1 mm on 100 km was gigabytes.
        Refusal {
            extra: &["--ds-m", "0.001"],
            ..refusal(
                "far.csv",
                Some("0,0\n100000,0\n"),
                "600",
                "15",
                "--ds-m must be 1 to 100 m",
            )
        },
        refusal(
            "long.csv",
            Some("0,0\n5000,0\n"),
            "60",
            "80",
            "cannot average",
        ),
        refusal("/nonexistent/x.csv", None, "60", "15", "cannot read"),
        refusal(
            "nogpx.gpx",
            Some("<gpx><trk><trkseg><trkpt lat=\"45\" lon=\"1\"></trkpt></trkseg></trk></gpx>"),
            "60",
            "15",
            "no <ele>",
        ),
    ];
    for c in cases {
        let path = match c.text {
            Some(text) => write(c.file, text),
            None => PathBuf::from(c.file),
        };
        let mut args = vec![
            "--profile",
            path.to_str().unwrap(),
            "--duration-s",
            c.duration_s,
            "--min-avg-speed-kmh",
            c.min_avg_speed_kmh,
        ];
        args.extend_from_slice(c.extra);
        refused(&args, c.says);
    }
}
