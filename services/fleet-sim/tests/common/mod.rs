//! What the command-line tests share: running the real binary.

#![allow(dead_code)] // each test binary uses its own part

use serde_json::Value;
use std::process::{Command, Output};

/// Run `fleet-sim ARGS` (no backtraces in its messages).
pub fn fleet_sim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fleet-sim"))
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .env_remove("RUST_LIB_BACKTRACE")
        .output()
        .expect("fleet-sim runs")
}

/// Run `fleet-sim ARGS`, which must succeed and print exactly one JSON object.
pub fn fleet_sim_json(args: &[&str]) -> Value {
    let out = fleet_sim(args);
    assert!(
        out.status.success(),
        "fleet-sim {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).expect("UTF-8 stdout");
    assert_eq!(
        stdout.trim().lines().count(),
        1,
        "exactly one JSON object: {stdout}"
    );
    serde_json::from_str(&stdout).expect("JSON")
}
