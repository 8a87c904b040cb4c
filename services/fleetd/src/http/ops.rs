//! Operations: health, readiness, Prometheus metrics, and the clock.

use std::fmt::Write;

use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use axum::routing::get;
use axum::{Router, response::Json as AxumJson};
use chrono::{DateTime, Utc};
use serde::Deserialize;
use serde_json::json;

use super::error::{ApiError, ApiResult, Code};
use super::extract::{Allowed, Json, Operators};
use crate::AppState;
use crate::clock::rfc3339;

/// Routes.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/v1/clock", get(get_clock).put(set_clock))
}

/// Liveness: the process answers.
async fn healthz() -> impl IntoResponse {
    AxumJson(json!({"status": "ok"}))
}

/// Readiness: the database answers.
async fn readyz(State(s): State<AppState>) -> ApiResult<impl IntoResponse> {
    s.store.ping().await.map_err(unready)?;
    Ok(AxumJson(json!({"status": "ready"})))
}

/// The answer of `/readyz` when the database does not answer. Anyone may ask
/// (load balancers do, without a token), so the cause (an OS error, a file
/// path, a host name) goes to the log, never into the answer.
fn unready(e: crate::db::StoreError) -> ApiError {
    tracing::warn!(error = %e, "not ready: the database does not answer");
    Code::NotReady.into()
}

/// Prometheus text format: this process's request counters, live, and the
/// fleet gauges read from the database.
///
/// The endpoint is public (scrapers carry no token), and the gauges are two
/// aggregates over every rental and bike: a client polling in a loop put
/// them on the database once per request, as GBFS did before its cache. So
/// they are rendered through the same cache as GBFS `vehicle_status`
/// ([`crate::gbfs::cache`]): again only after a write through this process
/// or `GBFS_CACHE_S` (1 s), far inside any scrape interval.
async fn metrics(State(s): State<AppState>) -> ApiResult<impl IntoResponse> {
    let mut out = String::new();
    s.metrics.render(&mut out);
    let gauges = s
        .fleet_gauges
        .get_or_build(
            || s.write_generation(),
            s.config.gbfs.cache,
            || fleet_gauges(&s),
        )
        .await?;
    out.push_str(&gauges);
    Ok((
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        out,
    ))
}

/// The gauges of `/metrics` that come from the database.
async fn fleet_gauges(s: &AppState) -> Result<String, ApiError> {
    let mut out = String::new();
    out.push_str("# HELP fleetd_rentals Rentals by state.\n# TYPE fleetd_rentals gauge\n");
    for (state, n) in s.store.rentals_by_state().await? {
        let _ = writeln!(out, "fleetd_rentals{{state=\"{state}\"}} {n}");
    }
    let (n, mean, low) = s.store.soc_gauges(s.config.low_soc).await?;
    let mean = mean.unwrap_or(0.0);
    let _ = writeln!(
        out,
        "# HELP fleetd_bikes_in_service Bikes in service.\n# TYPE fleetd_bikes_in_service gauge\nfleetd_bikes_in_service {n}"
    );
    let _ = writeln!(
        out,
        "# HELP fleetd_fleet_soc_mean Mean state of charge of the bikes in service (fraction).\n# TYPE fleetd_fleet_soc_mean gauge\nfleetd_fleet_soc_mean {mean}"
    );
    let _ = writeln!(
        out,
        "# HELP fleetd_bikes_low_soc Bikes below LOW_SOC.\n# TYPE fleetd_bikes_low_soc gauge\nfleetd_bikes_low_soc {low}"
    );
    Ok(out)
}

/// The clock fleetd runs on (public: simulators and operators compare clocks).
async fn get_clock(State(s): State<AppState>) -> impl IntoResponse {
    AxumJson(json!({
        "now": rfc3339(s.clock.now()),
        "mode": if s.clock.as_manual().is_some() { "manual" } else { "system" },
    }))
}

/// Body of `PUT /v1/clock`: an absolute time or a step forward.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetClock {
    /// New time (not before the current one).
    #[serde(default)]
    pub now: Option<DateTime<Utc>>,
    /// Or: seconds to advance.
    #[serde(default)]
    pub advance_s: Option<f64>,
}

/// Move the manual clock (operators; only with `CLOCK=manual`) and save its
/// reading in the database (a restart resumes there). Runs the
/// expiry sweep at the new time before answering, so expiries are visible at once.
async fn set_clock(
    State(s): State<AppState>,
    _: Allowed<Operators>,
    Json(body): Json<SetClock>,
) -> ApiResult<impl IntoResponse> {
    let Some(manual) = s.clock.as_manual() else {
        return Err(Code::ClockNotManual.into());
    };
    // Computed, saved, then applied, one move at a time: a move the database
    // refuses (503) leaves the clock where it was, so a retry counts once.
    let moving = manual.moving.lock().await;
    let now = match (body.now, body.advance_s) {
        (Some(t), None) => manual
            .would_set(t)
            .map_err(|e| ApiError::new(Code::Invalid, e.to_string()))?,
        (None, Some(d)) => {
            if !(d.is_finite() && (0.0..=1e9).contains(&d)) {
                return Err(ApiError::new(
                    Code::Invalid,
                    "advance_s must be a finite number of seconds in 0..1e9",
                ));
            }
            manual
                .would_advance(chrono::Duration::milliseconds((d * 1000.0) as i64))
                .map_err(|e| ApiError::new(Code::Invalid, e.to_string()))?
        }
        _ => {
            return Err(ApiError::new(
                Code::Invalid,
                "give exactly one of now and advance_s",
            ));
        }
    };
    // Saved before the clock shows it, so a restart resumes at least here
    // (AppState::resume).
    s.store.save_clock(crate::clock::to_ms(now)).await?;
    manual.set(now).map_err(|e| {
        ApiError::new(
            Code::Internal,
            format!("the checked clock move was refused: {e}"),
        )
    })?;
    drop(moving);
    // The move is done; the sweep only makes the expiries it brings visible
    // at once. If it fails the periodic sweep does it within seconds, and
    // the answer stays "moved": a 503 here would invite a second advance.
    if let Err(e) = s.sweep().await {
        tracing::warn!(error = %e, "the sweep after a clock move failed; the periodic one will run it");
    }
    s.unlocks.notify_waiters();
    Ok(AxumJson(json!({"now": rfc3339(now), "mode": "manual"})))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn not_ready_names_no_internals() {
        let e = crate::db::StoreError::Busy(sqlx::Error::Io(std::io::Error::other(
            "connect to /var/lib/secret/fleet.db: permission denied",
        )));
        let refusal = unready(e);
        assert_eq!(refusal.code(), Code::NotReady);
        let detail = refusal.to_string();
        assert!(detail.contains("does not answer"), "{detail}");
        assert!(
            !detail.contains("secret") && !detail.contains("permission"),
            "{detail}"
        );
    }
}
