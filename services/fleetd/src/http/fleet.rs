//! Fleet views for operators: the summary (SoC distribution, bikes at risk,
//! harvested versus idle-drained energy, measured ν and ride time) and the
//! MDS-like event log.

use axum::Router;
use axum::extract::State;
use axum::response::{IntoResponse, Json as AxumJson};
use axum::routing::get;
use serde::{Deserialize, Serialize};
use serde_json::json;

use super::error::{ApiError, ApiResult, Code};
use super::extract::{Allowed, Operators, Query};
use super::views;
use crate::AppState;
use crate::clock::{from_ms, rfc3339};
use crate::domain::check;
use crate::domain::fleet::{self, HistogramBin};
use crate::domain::setpoint::{BikeType, StatsSource};

/// Routes.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/fleet/summary", get(summary))
        .route("/v1/events", get(events))
}

/// Query of the summary.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SummaryQuery {
    /// Energy window, s (60 s – 30 days, default 1 day).
    #[serde(default)]
    pub window_s: Option<f64>,
    /// "At risk" threshold, fraction (default `LOW_SOC`).
    #[serde(default)]
    pub low_soc: Option<f64>,
}

/// SoC distribution.
#[derive(Debug, Serialize)]
pub struct SocSummary {
    /// Mean SoC of bikes in service.
    pub mean: Option<f64>,
    /// Median SoC.
    pub median: Option<f64>,
    /// Ten bins over 0..1.
    pub histogram: Vec<HistogramBin>,
}

/// A bike at risk of depletion.
#[derive(Debug, Serialize)]
pub struct AtRisk {
    /// Bike.
    pub bike_id: String,
    /// SoC.
    pub soc: f64,
    /// Derived state.
    pub state: &'static str,
}

/// Energy over the window.
#[derive(Debug, Serialize)]
pub struct EnergySummary {
    /// Window, s.
    pub window_s: f64,
    /// Net energy put into batteries by rides, Wh.
    pub harvested_wh: f64,
    /// Energy drained while idle (SoC drops between idle reports), Wh.
    pub idle_drained_wh: f64,
    /// Rides in the window.
    pub rides: i64,
}

/// Fleet statistics behind the set-points.
#[derive(Debug, Serialize)]
pub struct StatsSummary {
    /// `measured` or `default`.
    pub source: StatsSource,
    /// ν, rides per bike per day.
    pub rides_per_bike_per_day: f64,
    /// t̄_ride, s.
    pub mean_ride_s: f64,
    /// P_idle, W.
    pub idle_load_w: f64,
    /// P̄_goal, W (ems-core).
    pub power_goal_w: Option<f64>,
}

/// `GET /v1/fleet/summary`.
#[derive(Debug, Serialize)]
pub struct Summary {
    /// Time of the summary (fleetd's clock).
    pub as_of: String,
    /// Bikes in service.
    pub bikes_in_service: usize,
    /// SoC distribution.
    pub soc: SocSummary,
    /// Threshold used for `at_risk`.
    pub low_soc: f64,
    /// Bikes below the threshold.
    pub bikes_below_low_soc: usize,
    /// Up to 50 of them, lowest first.
    pub at_risk: Vec<AtRisk>,
    /// Energy.
    pub energy: EnergySummary,
    /// Statistics.
    pub stats: StatsSummary,
    /// Rentals by state.
    pub rentals: serde_json::Map<String, serde_json::Value>,
}

/// Build the summary (also used by the dashboard).
pub async fn build_summary(s: &AppState, window_s: f64, low_soc: f64) -> ApiResult<Summary> {
    let now = s.now_ms();
    let bikes = s.store.bikes_in_service().await?;
    let mut socs: Vec<f64> = bikes.iter().map(|b| b.soc).collect();
    let mean = (!socs.is_empty()).then(|| socs.iter().sum::<f64>() / socs.len() as f64);
    let histogram = fleet::histogram(&socs);
    let median = fleet::median(&mut socs);
    let mut risk: Vec<AtRisk> = bikes
        .iter()
        .filter(|b| b.soc < low_soc)
        .map(|b| AtRisk {
            bike_id: b.id.clone(),
            soc: b.soc,
            state: views::bike_state(b),
        })
        .collect();
    risk.sort_by(|a, b| a.soc.total_cmp(&b.soc));
    let below = risk.len();
    risk.truncate(50);
    let from = now - (window_s * 1000.0) as i64;
    let (harvested_wh, rides) = s.store.harvested_since(from).await?;
    let idle_drained_wh = s
        .store
        // Each bike's SoC drop in its own battery's Wh (a series battery
        // holds about 2.5 times a parallel one).
        .idle_drain_wh_by_type(
            from,
            s.bikes.capacity_wh(BikeType::Parallel),
            s.bikes.capacity_wh(BikeType::Series),
        )
        .await?;
    let (st, source) = s.fleet_stats().await?;
    let mut rentals = serde_json::Map::new();
    for (state, n) in s.store.rentals_by_state().await? {
        rentals.insert(state, json!(n));
    }
    Ok(Summary {
        as_of: rfc3339(from_ms(now)),
        bikes_in_service: bikes.len(),
        soc: SocSummary {
            mean,
            median,
            histogram,
        },
        low_soc,
        bikes_below_low_soc: below,
        at_risk: risk,
        energy: EnergySummary {
            window_s,
            harvested_wh,
            idle_drained_wh,
            rides,
        },
        stats: StatsSummary {
            source,
            rides_per_bike_per_day: st.rides_per_bike_per_day,
            mean_ride_s: st.mean_ride_s,
            idle_load_w: st.idle_load_w,
            power_goal_w: st.power_goal_w().ok(),
        },
        rentals,
    })
}

async fn summary(
    State(s): State<AppState>,
    _: Allowed<Operators>,
    Query(q): Query<SummaryQuery>,
) -> ApiResult<impl IntoResponse> {
    let window = check::range(
        "window_s",
        q.window_s.unwrap_or(86_400.0),
        60.0,
        30.0 * 86_400.0,
    )?;
    let low = check::soc("low_soc", q.low_soc.unwrap_or(s.config.low_soc))?;
    Ok(AxumJson(build_summary(&s, window, low).await?))
}

/// Query of the event log.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EventsQuery {
    /// Cursor: events after this id (the previous page's `next_after`), default 0.
    #[serde(default)]
    pub after: Option<i64>,
    /// Page size 1–1000 (default 100).
    #[serde(default)]
    pub limit: Option<i64>,
    /// Only this bike.
    #[serde(default)]
    pub bike_id: Option<String>,
    /// Only this event type.
    #[serde(default)]
    pub event_type: Option<String>,
}

async fn events(
    State(s): State<AppState>,
    _: Allowed<Operators>,
    Query(q): Query<EventsQuery>,
) -> ApiResult<impl IntoResponse> {
    let limit = q.limit.unwrap_or(100);
    if !(1..=1000).contains(&limit) {
        return Err(ApiError::new(Code::Invalid, "limit: must be 1 to 1000"));
    }
    let after = q.after.unwrap_or(0);
    if after < 0 {
        return Err(ApiError::new(Code::Invalid, "after: must be ≥ 0"));
    }
    if let Some(b) = &q.bike_id {
        check::ident("bike_id", b)?;
    }
    if let Some(t) = &q.event_type {
        check::ident("event_type", t)?;
    }
    let rows = s
        .store
        .events(after, q.bike_id.as_deref(), q.event_type.as_deref(), limit)
        .await?;
    let next = rows.last().map(|e| e.id).unwrap_or(after);
    let list: Vec<views::Event> = rows.iter().map(views::Event::from).collect();
    Ok(AxumJson(json!({"events": list, "next_after": next})))
}
