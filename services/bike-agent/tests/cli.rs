//! The binary refuses bad start-up arguments with a message naming them,
//! before it opens an outbox or talks to a server.

use std::process::Command;

/// The agent on `outbox`, against a server that is not there.
fn agent(outbox: &std::path::Path) -> Command {
    agent_with(outbox, &[])
}

/// [`agent`] with `extra` arguments, which replace the default `--server`
/// and `--bike-id` when they name them (clap refuses a flag given twice,
/// which would pass a test of the value for the wrong reason).
fn agent_with(outbox: &std::path::Path, extra: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_bike-agent"));
    for (flag, value) in [
        ("--server", "http://127.0.0.1:9"),
        ("--bike-id", "b1"),
        ("--token", "t"),
    ] {
        if !extra.contains(&flag) {
            cmd.args([flag, value]);
        }
    }
    cmd.arg("--outbox").arg(outbox).args(extra);
    cmd
}

/// `cmd`'s output once it exits; an agent that was let start would run (and
/// retry the unreachable server) for ever: it gets a minute, then is stopped
/// (and reported as failed) rather than hang the suite.
fn output_within_a_minute(cmd: &mut Command) -> std::process::Output {
    let mut child = cmd
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    while child.try_wait().unwrap().is_none() && start.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    if child.try_wait().unwrap().is_none() {
        child.kill().unwrap();
    }
    child.wait_with_output().unwrap()
}

fn run(extra: &[&str]) -> (bool, String) {
    let dir = tempfile::tempdir().unwrap();
    let outbox = dir.path().join("o.log");
    let out = output_within_a_minute(&mut agent_with(&outbox, extra));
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
        // Its timeout would not fit in a Duration: it panicked at the first poll.
        (&["--poll-wait-s", "1e20"][..], "--poll-wait-s"),
        // No scheme, not a URL, not HTTP: every request failed as
        // "unreachable" and the agent retried them for ever.
        (&["--server", "127.0.0.1:8080"][..], "--server"),
        (&["--server", "localhost:8080"][..], "--server"),
        (&["--server", "fleet.example"][..], "--server"),
        (&["--server", "ftp://fleet.example"][..], "--server"),
        (&["--server", "http://fleet.example/?x=1"][..], "--server"),
        // Part of every path the bike asks for: empty, or one that is not a
        // single path segment, it asked for another resource.
        (&["--bike-id", ""][..], "--bike-id"),
        (&["--bike-id", "b1/../b2"][..], "--bike-id"),
        (&["--bike-id", "b1?x"][..], "--bike-id"),
        (&["--bike-id", ".."][..], "--bike-id"),
    ] {
        let (ok, err) = run(args);
        assert!(!ok, "{args:?} was accepted");
        assert!(err.contains(flag), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn a_second_agent_on_an_outbox_in_use_refuses_to_start_and_leaves_it_alone() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("o.log");
    let mut owner = bike_agent::outbox::Outbox::open(&path).unwrap();
    owner
        .push(
            "lock:r1",
            "lock_report",
            "/v1/rentals/r1/lock",
            serde_json::json!({}),
        )
        .unwrap();
    let before = std::fs::read(&path).unwrap();
    let out = output_within_a_minute(&mut agent(&path));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a second agent started: {err}");
    assert!(err.contains("in use by another agent"), "{err}");
    assert_eq!(std::fs::read(&path).unwrap(), before, "the log was touched");
    drop(owner);
}
