//! The dashboard in a real browser: headless Chromium loads the page of a
//! seeded fleet (the operator token in the URL fragment, which never reaches a
//! server), the page's script fetches the panel with the Authorization header,
//! and the test reads what is shown.

use std::process::Command;

use reqwest::StatusCode;
use serde_json::json;

use super::common::{Db, Server, lock_report};

/// Render `url` in headless Chromium and return the DOM after load.
pub fn chromium_dom(url: &str) -> String {
    let bin = ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
        .into_iter()
        .find(|p| std::path::Path::new(p).exists())
        .expect("headless Chromium is needed (scripts/test.sh installs Debian's chromium)");
    let profile = tempfile::tempdir().unwrap();
    let out = Command::new(bin)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            "--disable-dev-shm-usage",
            // Virtual time stands still while the page's fetch is in flight, so
            // the DOM is dumped after the panel arrived, however slow the machine.
            "--virtual-time-budget=5000",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg("--dump-dom")
        .arg(url)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "chromium failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// The text inside the element with `id` (first tag only, no nesting needed here).
fn text_of(dom: &str, id: &str) -> String {
    let start = dom
        .find(&format!("id=\"{id}\""))
        .unwrap_or_else(|| panic!("#{id} missing"));
    let rest = &dom[start..];
    let open_end = rest.find('>').unwrap() + 1;
    let close = rest[open_end..].find('<').unwrap();
    rest[open_end..open_end + close].trim().to_owned()
}

fn section<'a>(dom: &'a str, id: &str) -> &'a str {
    let start = dom
        .find(&format!("id=\"{id}\""))
        .unwrap_or_else(|| panic!("#{id} missing"));
    let end = dom[start..]
        .find("</table>")
        .map(|e| start + e)
        .unwrap_or(dom.len());
    &dom[start..end]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_renders_a_seeded_fleet_in_a_browser() {
    let s = Server::start_with(Db::Sqlite, |c| {
        c.lost_contact_after = std::time::Duration::from_secs(3600)
    })
    .await;
    let socs = [0.05, 0.15, 0.5, 0.7, 0.9];
    let mut bikes = Vec::new();
    for (i, soc) in socs.iter().enumerate() {
        bikes.push(s.bike(&format!("bike{i}"), *soc).await);
    }
    let (_, r1) = s.rider("r1").await;
    let (_, r2) = s.rider("r2").await;
    let (_, r3) = s.rider("r3").await;
    // A ride on bike4 that is lost, then a completed one on bike3, then an open reservation on bike2.
    let lost = s.ride(&r1, &bikes[4].0, &bikes[4].1).await;
    s.advance(3700.0).await;
    let done = s.ride(&r2, &bikes[3].0, &bikes[3].1).await;
    let (st, _) = s
        .post(
            &format!("/v1/rentals/{done}/lock"),
            Some(&bikes[3].1),
            lock_report(0.72, "2026-06-01T09:20:00Z"),
        )
        .await;
    assert_eq!(st, StatusCode::OK);
    let open = s.reserve(&r3, &bikes[2].0).await["id"]
        .as_str()
        .unwrap()
        .to_owned();
    let (st, _) = s
        .post(
            &format!("/v1/bikes/{}/reports", bikes[0].0),
            Some(&bikes[0].1),
            json!({"soc": 0.04, "lat": 45.07, "lon": 7.68}),
        )
        .await;
    assert_eq!(st, StatusCode::OK);

    // The token in the URL's query is refused: it would end up in logs.
    let (st, _) = s.get(&format!("/dashboard?token={}", s.op), None).await;
    assert_eq!(st, StatusCode::BAD_REQUEST);
    // Without a token the shell shows the sign-in form and no data.
    let shell = format!("{}/dashboard", s.base);
    let dom = tokio::task::spawn_blocking(move || chromium_dom(&shell))
        .await
        .unwrap();
    assert!(
        dom.contains("<form id=\"login\">"),
        "the form is shown: {dom}"
    );
    assert!(!dom.contains("id=\"mean-soc\""), "no data without a token");
    // A link whose token is malformed (decodeURIComponent throws on `%E0`)
    // asks for the token; it used to stop the script and leave a blank page.
    let malformed = format!("{}/dashboard#token=%E0", s.base);
    let dom = tokio::task::spawn_blocking(move || chromium_dom(&malformed))
        .await
        .unwrap();
    assert!(
        dom.contains("<form id=\"login\">"),
        "the form is shown: {dom}"
    );
    assert_eq!(
        text_of(&dom, "login-error"),
        "the token in the link is malformed; sign in"
    );
    let url = format!("{}/dashboard#token={}", s.base, s.op);
    if let Ok(png) = std::env::var("FLEETD_DASHBOARD_SCREENSHOT") {
        // For a person to look at: FLEETD_DASHBOARD_SCREENSHOT=/tmp/dash.png cargo test … dashboard
        let (u, p) = (url.clone(), png.clone());
        tokio::task::spawn_blocking(move || {
            let profile = tempfile::tempdir().unwrap();
            Command::new("/usr/bin/chromium")
                .args([
                    "--headless",
                    "--no-sandbox",
                    "--disable-gpu",
                    "--no-first-run",
                    "--window-size=1280,1100",
                ])
                .arg(format!("--user-data-dir={}", profile.path().display()))
                .arg(format!("--screenshot={p}"))
                .arg(u)
                .output()
                .unwrap();
        })
        .await
        .unwrap();
    }
    let dom = tokio::task::spawn_blocking(move || chromium_dom(&url))
        .await
        .unwrap();
    assert!(dom.contains("<title>sustain fleet</title>"), "{dom}");
    assert!(
        dom.contains("data-refresh-s=\"10\"") && text_of(&dom, "refresh-s") == "10",
        "the page refreshes itself"
    );
    assert!(
        dom.contains("<form id=\"login\" hidden"),
        "signed in: the form is hidden"
    );
    assert_eq!(text_of(&dom, "bikes-in-service"), "5");
    // Mean of 0.04, 0.15, 0.5, 0.72, 0.9.
    assert_eq!(text_of(&dom, "mean-soc"), "46.2 %");
    assert_eq!(text_of(&dom, "median-soc"), "50.0 %");
    assert_eq!(text_of(&dom, "bikes-at-risk"), "2");
    assert_eq!(text_of(&dom, "open-rentals-count"), "1");
    assert_eq!(text_of(&dom, "lost-contacts-count"), "1");
    assert_eq!(text_of(&dom, "harvested-wh"), "2.3 Wh");
    assert_eq!(
        text_of(&dom, "drained-wh"),
        "1.6 Wh",
        "0.05 → 0.04 of 160 Wh while idle"
    );
    // Histogram: one bike in each of the bins 0–10, 10–20, 50–60, 70–80, 90–100.
    let counts: Vec<&str> = dom
        .match_indices("data-count=\"")
        .map(|(i, _)| &dom[i + 12..i + 13])
        .collect();
    assert_eq!(counts, ["1", "1", "0", "0", "0", "1", "0", "1", "0", "1"]);
    let risk = section(&dom, "at-risk");
    assert!(risk.contains("bike0") && risk.contains("bike1") && !risk.contains("bike2"));
    assert!(section(&dom, "open-rentals").contains(&open));
    assert!(section(&dom, "lost-contacts").contains(&lost));
    assert!(text_of(&dom, "series-points").ends_with("points"));
    s.stop().await;
}

/// The cards count every open rental, not the rows of the list below them
/// (which stops at 50): 53 open reservations show as 53, and the list says
/// it shows the newest 50 of them. The panel is server-rendered HTML, read
/// here over HTTP without a browser.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_panel_counts_every_open_rental_beyond_its_list() {
    let s = Server::start(Db::Sqlite).await;
    for i in 0..53 {
        let (bike, _) = s.bike(&format!("bike{i}"), 0.6).await;
        let (_, rider) = s.rider(&format!("rider{i}")).await;
        s.reserve(&rider, &bike).await;
    }
    let (st, ct, html) = s.text("/dashboard/panel", Some(&s.op)).await;
    assert_eq!(st, StatusCode::OK, "{html}");
    assert!(ct.starts_with("text/html"), "{ct}");
    assert_eq!(text_of(&html, "open-rentals-count"), "53");
    assert_eq!(text_of(&html, "lost-contacts-count"), "0");
    assert!(html.contains("(the newest 50 of 53)"), "{html}");
    assert_eq!(
        section(&html, "open-rentals").matches("<tr>").count(),
        1 + 50
    );
    s.stop().await;
}
