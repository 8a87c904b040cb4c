//! The binary refuses bad start-up arguments with a message naming them,
//! before it opens an outbox or talks to a server.

use std::process::Command;

fn run(extra: &[&str]) -> (bool, String) {
    let dir = tempfile::tempdir().unwrap();
    let outbox = dir.path().join("o.log");
    let out = Command::new(env!("CARGO_BIN_EXE_bike-agent"))
        .args([
            "--server",
            "http://127.0.0.1:9",
            "--bike-id",
            "b1",
            "--token",
            "t",
        ])
        .arg("--outbox")
        .arg(&outbox)
        .args(extra)
        .output()
        .unwrap();
    assert!(!outbox.exists(), "{extra:?}: the outbox was created");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_start_up_values_are_refused_with_a_message_that_names_them() {
    for (args, flag) in [
        (&["--soc", "1.5"][..], "--soc"),
        (&["--soc", "NaN"][..], "--soc"),
        (&["--lat", "95"][..], "--lat"),
        (&["--lon", "NaN"][..], "--lon"),
        (&["--poll-wait-s=-1"][..], "--poll-wait-s"),
    ] {
        let (ok, err) = run(args);
        assert!(!ok, "{args:?} was accepted");
        assert!(err.contains(flag), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}
