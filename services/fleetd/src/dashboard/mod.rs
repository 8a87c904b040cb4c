//! The operator dashboard at `/dashboard`: server-rendered HTML with inline
//! SVG charts, no build step.
//!
//! Three routes, so that the operator token never travels in a URL (URLs end up
//! in proxy logs and browser history):
//! - `GET /dashboard`: a public shell with no data: a sign-in form and the
//!   script `/dashboard/app.js`;
//! - `GET /dashboard/app.js`: keeps the token in the tab's `sessionStorage`
//!   (gone when the tab closes), fetches the panel with `Authorization: Bearer`
//!   and refreshes it every `DASHBOARD_REFRESH_S` seconds. For bookmarks and
//!   automation it also takes `#token=…` in the fragment, which browsers never
//!   send to a server, and removes it from the address bar and history at once;
//! - `GET /dashboard/panel`: the data as an HTML fragment, operators only, by
//!   the `Authorization` header like every other endpoint.
//!
//! No cookie is involved, so there is no ambient credential to forge requests
//! with (CSRF); the shell's Content-Security-Policy allows only this origin's
//! script and connections.

use std::fmt::Write;

use axum::Router;
use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use axum::routing::get;
use serde::Deserialize;

use crate::AppState;
use crate::clock::{from_ms, rfc3339};
use crate::http::error::ApiResult;
use crate::http::extract::{Auth, Query};
use crate::http::fleet::build_summary;

/// Routes.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/dashboard", get(shell))
        .route("/dashboard/app.js", get(script))
        .route("/dashboard/panel", get(panel))
}

/// Query of the shell: none. A `?token=` (the old way) is refused with 400,
/// so a bookmark that leaks the token fails loudly instead of working.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShellQuery {}

const CSP: &str = "default-src 'none'; script-src 'self'; connect-src 'self'; style-src 'unsafe-inline'; \
    base-uri 'none'; form-action 'none'; frame-ancestors 'none'";

const STYLE: &str = "body{font-family:system-ui,sans-serif;margin:1.5rem;color:#1b1b1b;background:#fafafa}
h1{font-size:1.4rem;margin:0 0 .3rem} h2{font-size:1.05rem;margin:1.2rem 0 .4rem}
.cards{display:flex;gap:1rem;flex-wrap:wrap} .card{background:#fff;border:1px solid #ddd;border-radius:6px;padding:.6rem 1rem;min-width:9rem}
.card b{display:block;font-size:1.6rem} .grid{display:grid;grid-template-columns:repeat(auto-fit,minmax(420px,1fr));gap:1rem}
table{border-collapse:collapse;background:#fff} td,th{border:1px solid #ddd;padding:.2rem .5rem;text-align:left}
.low{color:#b00020;font-weight:bold} small{color:#666} #login-error{color:#b00020}";

async fn shell(State(s): State<AppState>, Query(_): Query<ShellQuery>) -> impl IntoResponse {
    let refresh = s.config.dashboard_refresh_s.max(1);
    let html = format!(
        r##"<!doctype html><html lang="en"><head><meta charset="utf-8">
<meta name="referrer" content="no-referrer">
<title>sustain fleet</title><style>{STYLE}</style></head><body>
<h1>sustain fleet</h1>
<form id="login" hidden><label>operator token <input name="token" type="password" autocomplete="off" required></label>
<button>show the fleet</button> <span id="login-error"></span></form>
<main id="panel" data-refresh-s="{refresh}"></main>
<script src="/dashboard/app.js"></script></body></html>"##
    );
    (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CONTENT_SECURITY_POLICY, CSP),
            (header::REFERRER_POLICY, "no-referrer"),
        ],
        html,
    )
}

/// The dashboard's script: sign-in, token in sessionStorage, periodic fetch of the panel.
const APP_JS: &str = r#"(() => {
  const KEY = "fleetd-operator-token";
  const panel = document.getElementById("panel");
  const form = document.getElementById("login");
  const error = document.getElementById("login-error");
  const refreshMs = 1000 * (Number(panel.dataset.refreshS) || 10);
  let timer = null;
  const m = location.hash.match(/^#token=([^&]+)$/);
  let linkError = "";
  if (m) {
    try {
      sessionStorage.setItem(KEY, decodeURIComponent(m[1]));
    } catch (e) {
      // A malformed escape (#token=%E0) throws; the script used to stop
      // here and leave a blank page. Ask for the token instead.
      sessionStorage.removeItem(KEY);
      linkError = "the token in the link is malformed; sign in";
    }
    history.replaceState(null, "", location.pathname);
  }
  const signIn = (why) => {
    sessionStorage.removeItem(KEY);
    clearInterval(timer);
    timer = null;
    form.hidden = false;
    error.textContent = why;
  };
  async function load() {
    const token = sessionStorage.getItem(KEY);
    if (!token) return signIn(linkError);
    let res;
    try {
      res = await fetch("/dashboard/panel", { headers: { Authorization: "Bearer " + token }, cache: "no-store" });
    } catch (e) {
      error.textContent = "fleetd is unreachable; retrying";
      return;
    }
    if (res.status === 401 || res.status === 403) {
      const p = await res.json().catch(() => ({}));
      return signIn(p.detail || "not an operator token");
    }
    if (!res.ok) {
      error.textContent = "fleetd answered " + res.status + "; retrying";
      return;
    }
    form.hidden = true;
    error.textContent = "";
    panel.innerHTML = await res.text();
    if (!timer) timer = setInterval(load, refreshMs);
  }
  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    sessionStorage.setItem(KEY, form.elements.token.value);
    form.reset();
    load();
  });
  load();
})();
"#;

async fn script() -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
        APP_JS,
    )
}

/// Escape text for HTML.
fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Rows of the open-rental and lost-contact lists (newest first).
const LIST_ROWS: i64 = 50;

fn pct(x: f64) -> String {
    format!("{:.1} %", x * 100.0)
}

/// The points of the mean-SoC panel's polyline, `"x,y"` in the SVG's
/// pixels: one per bucket that has a mean, x by the bucket's place in the
/// window (the plot spans x 30..410), y by the SoC (0 at y 160, 1 at y 10).
/// Buckets without samples leave a gap in x rather than a point at 0 %.
pub fn mean_soc_points(series: &[(i64, Option<f64>)]) -> Vec<String> {
    series
        .iter()
        .enumerate()
        .filter_map(|(i, (_, m))| {
            m.map(|m| {
                format!(
                    "{:.1},{:.1}",
                    30.0 + 380.0 * (i as f64 + 1.0) / series.len() as f64,
                    160.0 - 150.0 * m
                )
            })
        })
        .collect()
}

async fn panel(State(s): State<AppState>, auth: Auth) -> ApiResult<impl IntoResponse> {
    auth.operator()?;
    let sum = build_summary(&s, 86_400.0, s.config.low_soc).await?;
    let now = s.now_ms();
    let from = now - 86_400_000;
    let series = s.store.mean_soc_series(from, now, 48).await?;
    const OPEN: [&str; 3] = ["reserved", "unlocking", "active"];
    const LOST: [&str; 1] = ["lost_contact"];
    let open = s.store.rentals_in_states(&OPEN, LIST_ROWS).await?;
    let lost = s.store.rentals_in_states(&LOST, LIST_ROWS).await?;
    // The cards count every rental in those states (the summary's counts by
    // state), not the rows of the lists below, which stop at LIST_ROWS: a
    // fleet with 500 open rentals showed 50.
    let count = |states: &[&str]| -> u64 {
        states
            .iter()
            .filter_map(|st| sum.rentals.get(*st).and_then(|v| v.as_u64()))
            .sum()
    };
    let (open_n, lost_n) = (count(&OPEN), count(&LOST));

    let mut h = String::new();
    let refresh = s.config.dashboard_refresh_s.max(1);
    let _ = write!(
        h,
        r##"<small>as of <span id="as-of">{as_of}</span>, refreshes every <span id="refresh-s">{refresh}</span> s</small>
<div class="cards">
<div class="card">bikes in service<b id="bikes-in-service">{n}</b></div>
<div class="card">mean SoC<b id="mean-soc">{mean}</b></div>
<div class="card">median SoC<b id="median-soc">{median}</b></div>
<div class="card">below {low}<b id="bikes-at-risk" class="low">{below}</b></div>
<div class="card">open rentals<b id="open-rentals-count">{open_n}</b></div>
<div class="card">lost contact<b id="lost-contacts-count">{lost_n}</b></div>
</div><div class="grid">"##,
        as_of = esc(&sum.as_of),
        n = sum.bikes_in_service,
        mean = sum.soc.mean.map(pct).unwrap_or_else(|| "–".into()),
        median = sum.soc.median.map(pct).unwrap_or_else(|| "–".into()),
        low = pct(sum.low_soc),
        below = sum.bikes_below_low_soc,
    );

    // SoC histogram.
    let max = sum
        .soc
        .histogram
        .iter()
        .map(|b| b.count)
        .max()
        .unwrap_or(0)
        .max(1) as f64;
    h.push_str(r##"<section><h2>SoC histogram</h2><svg id="histogram" width="420" height="180" role="img" aria-label="SoC histogram">"##);
    for (i, b) in sum.soc.histogram.iter().enumerate() {
        let hgt = 125.0 * b.count as f64 / max;
        let x = 10 + i * 40;
        let _ = write!(
            h,
            r##"<g class="bin" data-from="{f}" data-count="{c}"><rect x="{x}" y="{y:.1}" width="34" height="{hgt:.1}" fill="{color}"/><text x="{tx}" y="{ty:.1}" font-size="11" text-anchor="middle">{c}</text><text x="{tx}" y="175" font-size="10" text-anchor="middle">{lbl}</text></g>"##,
            f = b.from,
            c = b.count,
            y = 150.0 - hgt,
            color = if b.to <= sum.low_soc + 1e-9 {
                "#c62828"
            } else {
                "#2e7d32"
            },
            tx = x + 17,
            ty = 146.0 - hgt,
            lbl = format_args!("{:.0}–{:.0}", b.from * 100.0, b.to * 100.0),
        );
    }
    h.push_str("</svg></section>");

    // Mean SoC over the last day.
    h.push_str(r##"<section><h2>fleet mean SoC, last 24 h</h2><svg id="mean-soc-series" width="420" height="180" role="img" aria-label="mean SoC over time"><rect x="30" y="10" width="380" height="150" fill="#fff" stroke="#ccc"/>"##);
    let pts = mean_soc_points(&series);
    let _ = write!(
        h,
        r##"<polyline points="{}" fill="none" stroke="#1565c0" stroke-width="2"/><text x="2" y="14" font-size="10">100%</text><text x="8" y="162" font-size="10">0%</text></svg><small id="series-points">{} points</small></section>"##,
        pts.join(" "),
        pts.len()
    );

    // Energy.
    let e = &sum.energy;
    let emax = e.harvested_wh.abs().max(e.idle_drained_wh).max(1e-9);
    let _ = write!(
        h,
        r##"<section><h2>energy, last 24 h</h2><svg width="420" height="90" role="img" aria-label="harvested versus drained">
<rect x="110" y="10" width="{hw:.1}" height="25" fill="#2e7d32"/><text x="0" y="28" font-size="12">harvested</text>
<rect x="110" y="50" width="{dw:.1}" height="25" fill="#c62828"/><text x="0" y="68" font-size="12">idle drain</text></svg>
<p>harvested by rides <b id="harvested-wh">{h:.1} Wh</b> in {rides} rides · drained while idle <b id="drained-wh">{d:.1} Wh</b></p>
<p><small>ν = {nu:.2} rides/bike/day, t̄ = {t:.0} s ({src:?}), P̄_goal = {goal}</small></p></section>"##,
        hw = 300.0 * e.harvested_wh.max(0.0) / emax,
        dw = 300.0 * e.idle_drained_wh / emax,
        h = e.harvested_wh,
        d = e.idle_drained_wh,
        rides = e.rides,
        nu = sum.stats.rides_per_bike_per_day,
        t = sum.stats.mean_ride_s,
        src = sum.stats.source,
        goal = sum
            .stats
            .power_goal_w
            .map(|w| format!("{w:.2} W"))
            .unwrap_or_else(|| "–".into()),
    );
    h.push_str("</div>");

    // Tables.
    h.push_str(r##"<h2>bikes at risk</h2><table id="at-risk"><tr><th>bike</th><th>SoC</th><th>state</th></tr>"##);
    for b in &sum.at_risk {
        let _ = write!(
            h,
            r##"<tr><td>{}</td><td class="low">{}</td><td>{}</td></tr>"##,
            esc(&b.bike_id),
            pct(b.soc),
            b.state
        );
    }
    h.push_str("</table>");
    for (title, id, rows, n) in [
        ("open rentals", "open-rentals", &open, open_n),
        ("lost contacts", "lost-contacts", &lost, lost_n),
    ] {
        let shown = if (rows.len() as u64) < n {
            format!(" <small>(the newest {} of {n})</small>", rows.len())
        } else {
            String::new()
        };
        let _ = write!(
            h,
            r##"<h2>{title}{shown}</h2><table id="{id}"><tr><th>rental</th><th>bike</th><th>rider</th><th>state</th><th>since</th></tr>"##
        );
        for r in rows.iter() {
            let since = r.started_at.unwrap_or(r.reserved_at);
            let _ = write!(
                h,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                esc(&r.id),
                esc(&r.bike_id),
                esc(&r.rider_id),
                esc(&r.state),
                rfc3339(from_ms(since))
            );
        }
        h.push_str("</table>");
    }
    Ok((
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        h,
    ))
}
