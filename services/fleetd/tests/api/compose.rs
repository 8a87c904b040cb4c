//! docker-compose.yml (Docker is not available here): the file parses, holds
//! PostgreSQL, two fleetd replicas and a proxy, and names only variables fleetd reads.

use std::collections::BTreeSet;

use serde_json::Value;

fn root(p: &str) -> String {
    format!("{}/../../{p}", env!("CARGO_MANIFEST_DIR"))
}

/// Variables documented in config.rs's header table.
fn config_vars() -> BTreeSet<String> {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/src/config.rs")).unwrap();
    text.lines()
        .filter_map(|l| l.strip_prefix("//! | `"))
        .filter_map(|l| l.split('`').next())
        .map(str::to_owned)
        .collect()
}

#[test]
fn compose_file_runs_postgres_two_replicas_and_a_proxy_with_fleetds_variables() {
    let text = std::fs::read_to_string(root("docker-compose.yml")).unwrap();
    let y: serde_yaml::Value = serde_yaml::from_str(&text).unwrap();
    // Resolve YAML merge keys (<<) the way Compose does.
    let mut y = y;
    y.apply_merge().unwrap();
    let c: Value = serde_json::to_value(y).unwrap();
    let services = c["services"].as_object().unwrap();
    let vars = config_vars();
    assert!(vars.contains("DATABASE_URL") && vars.contains("BIND") && vars.contains("PUBLIC_URL"));

    assert!(
        services["postgres"]["image"]
            .as_str()
            .unwrap()
            .starts_with("postgres")
    );
    let pg_env = &services["postgres"]["environment"];
    let fleetd: Vec<(&String, &Value)> = services
        .iter()
        .filter(|(k, _)| k.starts_with("fleetd"))
        .collect();
    assert_eq!(fleetd.len(), 2, "two fleetd replicas");
    for (name, svc) in &fleetd {
        let env = svc["environment"]
            .as_object()
            .unwrap_or_else(|| panic!("{name}: environment"));
        for k in env.keys() {
            assert!(
                vars.contains(k),
                "{name}: {k} is not a fleetd variable (config.rs)"
            );
        }
        let url = env["DATABASE_URL"].as_str().unwrap();
        let want = format!(
            "postgres://{}:{}@postgres:5432/{}",
            pg_env["POSTGRES_USER"].as_str().unwrap(),
            pg_env["POSTGRES_PASSWORD"].as_str().unwrap(),
            pg_env["POSTGRES_DB"].as_str().unwrap()
        );
        assert_eq!(url, want, "{name} reaches the compose PostgreSQL");
        assert!(
            env["BIND"].as_str().unwrap().starts_with("0.0.0.0:"),
            "{name} listens beyond loopback"
        );
        assert!(env["PUBLIC_URL"].as_str().unwrap().starts_with("http"));
        assert!(svc["depends_on"]["postgres"].is_object());
        let dockerfile = svc["build"]["dockerfile"].as_str().unwrap();
        assert!(
            std::path::Path::new(&root(dockerfile)).exists(),
            "{dockerfile}"
        );
    }
    // The proxy fronts both replicas.
    let proxy = &services["proxy"];
    let deps: Vec<&str> = proxy["depends_on"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    let conf_mount = proxy["volumes"][0].as_str().unwrap();
    let conf_path = conf_mount
        .split(':')
        .next()
        .unwrap()
        .trim_start_matches("./");
    let conf = std::fs::read_to_string(root(conf_path)).unwrap();
    for (name, svc) in &fleetd {
        assert!(deps.contains(&name.as_str()), "proxy depends on {name}");
        let port = svc["environment"]["BIND"]
            .as_str()
            .unwrap()
            .rsplit(':')
            .next()
            .unwrap();
        assert!(
            conf.contains(&format!("server {name}:{port};")),
            "nginx upstream lists {name}:{port}"
        );
    }
    // The proxy's read timeout outlasts a long poll.
    let long_poll: u64 = fleetd[0].1["environment"]["LONG_POLL_MAX_S"]
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    let read_timeout: u64 = conf
        .split("proxy_read_timeout ")
        .nth(1)
        .unwrap()
        .split('s')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(read_timeout > long_poll);
}
