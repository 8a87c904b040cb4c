//! The README's promises hold: its Quick start has exactly two commands
//! (main job, then tests) and CI runs that very test command.

use std::path::PathBuf;

fn repo_file(name: &str) -> String {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    std::fs::read_to_string(root.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn quick_start_commands() -> Vec<String> {
    let readme = repo_file("README.md");
    let section = readme
        .split("## Quick start")
        .nth(1)
        .expect("a Quick start section");
    let block = section.split("```").nth(1).expect("a code block");
    block
        .lines()
        .skip(1) // the info string (sh)
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(String::from)
        .collect()
}

#[test]
fn quick_start_has_exactly_two_commands() {
    let cmds = quick_start_commands();
    assert_eq!(cmds.len(), 2, "{cmds:?}");
    assert!(
        cmds[0].starts_with("cargo run --release -p fleet-sim"),
        "{}",
        cmds[0]
    );
}

/// Whether the shell script `script` runs `cmd`: a whole line of it, not
/// commented out. A substring search passed for `# cargo fmt ...` (a check
/// switched off) and for a line that only mentions the command.
fn runs_line(script: &str, cmd: &str) -> bool {
    script.lines().any(|l| l.trim() == cmd)
}

#[test]
fn a_commented_out_or_mentioned_command_is_not_run() {
    let cmd = "cargo fmt --all -- --check";
    assert!(runs_line("set -e\n  cargo fmt --all -- --check\n", cmd));
    assert!(!runs_line("# cargo fmt --all -- --check\n", cmd));
    assert!(!runs_line(
        "echo skipping cargo fmt --all -- --check\n",
        cmd
    ));
    assert!(!runs_line("cargo fmt --all -- --check || true\n", cmd));
}

#[test]
fn ci_runs_the_readme_test_command() {
    let test_cmd = quick_start_commands().pop().unwrap();
    let ci = repo_file(".ci/run");
    assert!(runs_line(&ci, &test_cmd), "{test_cmd} not in .ci/run");
    for check in [
        "cargo fmt --all -- --check",
        "cargo clippy --workspace --all-targets -- -D warnings",
        "cargo build -p ems-core --no-default-features",
    ] {
        assert!(runs_line(&ci, check), "{check} not run by .ci/run");
    }
}

#[test]
fn architecture_names_files_that_exist() {
    let arch = repo_file("ARCHITECTURE.md");
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    for file in [
        "params.rs",
        "vehicle.rs",
        "motor.rs",
        "battery.rs",
        "plant.rs",
        "rider.rs",
        "fatigue.rs",
        "trip.rs",
        "controller.rs",
        "ride.rs",
        "fleet.rs",
    ] {
        assert!(
            arch.contains(file),
            "ARCHITECTURE.md does not mention {file}"
        );
        assert!(
            root.join("ems-core/src").join(file).exists(),
            "{file} named but missing"
        );
    }
}
