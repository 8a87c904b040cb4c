//! Bikes: registration and retirement (operators), the fleet list and detail,
//! nearby free bikes (riders), the bike's long-polled command channel and its
//! idle reports.

use std::time::Duration;

use axum::Router;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Json as AxumJson, Response};
use axum::routing::{get, post};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::error::{ApiError, ApiResult, Code};
use super::extract::{
    Allowed, IdempotencyKey, Json, Operators, Path, Query, RidersAndOperators, TheBike,
    TheBikeOrOperators,
};
use super::registration;
use super::views;
use crate::AppState;
use crate::auth::{IssuedToken, new_id};
use crate::clock::{from_ms, rfc3339};
use crate::db::{BikeStateFilter, FreeBikeRow, RegistrationKind as Kind};
use crate::domain::rental::IdleReport;
use crate::domain::setpoint::BikeType;
use crate::domain::{check, fleet, nearby};

/// Routes.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/bikes", post(create).get(list))
        .route("/v1/bikes/nearby", get(nearby_bikes))
        .route("/v1/bikes/{id}", get(detail).delete(retire))
        .route("/v1/bikes/{id}/commands", get(commands))
        .route("/v1/bikes/{id}/reports", post(report))
}

/// Body of `POST /v1/bikes`.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewBike {
    /// Chosen id (generated when absent).
    #[serde(default)]
    pub id: Option<String>,
    /// `parallel` (the shared bike, default) or `series`.
    #[serde(default)]
    pub bike_type: Option<String>,
    /// SoC, fraction.
    pub soc: f64,
    /// Position.
    pub lat: f64,
    /// Position.
    pub lon: f64,
}

/// Register a bike and its first token. With an `Idempotency-Key`, a retry
/// of the same request gets the same bike (200) with a fresh token
/// (`db/registrations.rs`).
async fn create(
    State(s): State<AppState>,
    _: Allowed<Operators>,
    IdempotencyKey(key): IdempotencyKey,
    Json(b): Json<NewBike>,
) -> ApiResult<Response> {
    if let Some(id) = &b.id {
        check::ident("id", id)?;
        // `/v1/bikes/nearby` is the nearby search, matched before
        // `/v1/bikes/{id}`: a bike named `nearby` was registered, but its
        // detail could never be read (`GET` ran the search, 400) nor the bike
        // retired (`DELETE` was a 405), so its credentials outlived it.
        if id == "nearby" {
            return Err(crate::domain::Invalid::new(
                "id",
                "`nearby` is reserved: /v1/bikes/nearby is the nearby search",
            )
            .into());
        }
    }
    // `parallel` (the default) or `series`: the series-hybrid bike runs
    // ems-core's `series` EMS from a `SeriesSetpoint` (domain::setpoint).
    let bike_type = match b.bike_type.as_deref() {
        None => BikeType::Parallel,
        Some(t) => BikeType::parse("bike_type", t)?,
    }
    .as_str()
    .to_owned();
    check::soc("soc", b.soc)?;
    check::position(b.lat, b.lon)?;
    let request_json =
        serde_json::to_string(&b).map_err(|e| ApiError::new(Code::Internal, e.to_string()))?;
    let reg = registration::under_key(key.as_deref(), &request_json);
    let id = b.id.clone().unwrap_or_else(|| new_id("bike"));
    let (st, reg_ref, bike_type) = (&s, reg.as_ref(), &bike_type);
    let (status, found) = registration::register(
        &s,
        Kind::Bike,
        reg_ref,
        id.clone(),
        first_token,
        |row| async move {
            let public_id = new_id("v");
            st.store
                .create_bike(
                    &id,
                    bike_type,
                    b.soc,
                    b.lat,
                    b.lon,
                    &public_id,
                    &row,
                    reg_ref,
                    st.now_ms(),
                )
                .await
                .map(|_| ())
        },
    )
    .await?;
    registered(&s, status, found).await
}

/// The answer of a registration: the bike as it is now and its token.
async fn registered(
    s: &AppState,
    status: StatusCode,
    (id, tok): (String, IssuedToken),
) -> ApiResult<Response> {
    let row = s
        .store
        .bike(&id)
        .await?
        .ok_or_else(|| ApiError::new(Code::NotFound, "no such bike"))?;
    Ok((
        status,
        AxumJson(json!({"bike": views::Bike::from(&row), "token": tok.token, "token_id": tok.id})),
    )
        .into_response())
}

/// Query of `GET /v1/bikes`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ListQuery {
    /// `available`, `reserved`, `in_use`, `disabled`, `lost_contact` or `retired`.
    #[serde(default)]
    pub state: Option<String>,
    /// Lowest SoC.
    #[serde(default)]
    pub soc_min: Option<f64>,
    /// Highest SoC.
    #[serde(default)]
    pub soc_max: Option<f64>,
    /// Page cursor: the previous page's `next_after`.
    #[serde(default)]
    pub after: Option<String>,
    /// Page size, 1–500 (default 100).
    #[serde(default)]
    pub limit: Option<i64>,
}

async fn list(
    State(s): State<AppState>,
    _: Allowed<Operators>,
    Query(q): Query<ListQuery>,
) -> ApiResult<impl IntoResponse> {
    let state = match q.state.as_deref() {
        None => None,
        Some("available") => Some(BikeStateFilter::Available),
        Some("reserved") => Some(BikeStateFilter::Reserved),
        Some("in_use") => Some(BikeStateFilter::InUse),
        Some("disabled") => Some(BikeStateFilter::Disabled),
        Some("lost_contact") => Some(BikeStateFilter::LostContact),
        Some("retired") => Some(BikeStateFilter::Retired),
        Some(_) => {
            return Err(ApiError::new(
                Code::Invalid,
                "state: must be available, reserved, in_use, disabled, lost_contact or retired",
            ));
        }
    };
    let soc_min = check::soc("soc_min", q.soc_min.unwrap_or(0.0))?;
    let soc_max = check::soc("soc_max", q.soc_max.unwrap_or(1.0))?;
    if soc_min > soc_max {
        return Err(ApiError::new(
            Code::Invalid,
            format!("soc_min ({soc_min}) is above soc_max ({soc_max}): no bike can match"),
        ));
    }
    let limit = q.limit.unwrap_or(100);
    if !(1..=500).contains(&limit) {
        return Err(ApiError::new(Code::Invalid, "limit: must be 1 to 500"));
    }
    if let Some(a) = &q.after {
        check::ident("after", a)?;
    }
    let rows = s
        .store
        .bikes(state, soc_min, soc_max, q.after.as_deref(), limit)
        .await?;
    let next = (rows.len() as i64 == limit)
        .then(|| rows.last().map(|b| b.id.clone()))
        .flatten();
    let bikes: Vec<views::Bike> = rows.iter().map(views::Bike::from).collect();
    Ok(AxumJson(json!({"bikes": bikes, "next_after": next})))
}

/// Query of `GET /v1/bikes/nearby`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NearbyQuery {
    /// Rider's position.
    pub lat: f64,
    /// Rider's position.
    pub lon: f64,
    /// Search radius, m (1–10 000, default 1000).
    #[serde(default)]
    pub radius_m: Option<f64>,
    /// At most this many (1–100, default 20).
    #[serde(default)]
    pub limit: Option<usize>,
}

/// One entry of the nearby list.
#[derive(Debug, Serialize)]
pub struct NearbyBike {
    /// Bike id (what a reservation names).
    pub bike_id: String,
    /// `parallel` or `series`.
    pub bike_type: String,
    /// Position.
    pub lat: f64,
    /// Position.
    pub lon: f64,
    /// SoC, fraction.
    pub soc: f64,
    /// Walking distance, m.
    pub distance_m: f64,
    /// How much the fleet needs this bike charged, 0..1 (ranks it up).
    pub fleet_need: f64,
    /// Assisted range, m (ems-core range estimate).
    pub range_m: Option<f64>,
    /// The assistance to expect.
    pub assistance: Assistance,
}

/// The assistance a rider can expect from a bike.
#[derive(Debug, Serialize)]
pub struct Assistance {
    /// Whether the bike assists (above its reserve).
    pub assists: bool,
    /// The ride's mean battery-power goal P̄_goal for this bike, W (negative: the ride charges it).
    pub power_goal_w: f64,
}

async fn nearby_bikes(
    State(s): State<AppState>,
    _: Allowed<RidersAndOperators>,
    Query(q): Query<NearbyQuery>,
) -> ApiResult<impl IntoResponse> {
    let (lat, lon) = check::position(q.lat, q.lon)?;
    let radius = check::range("radius_m", q.radius_m.unwrap_or(1000.0), 1.0, 10_000.0)?;
    let limit = q.limit.unwrap_or(20);
    if !(1..=100).contains(&limit) {
        return Err(ApiError::new(Code::Invalid, "limit: must be 1 to 100"));
    }
    let (dlat, dlon) = nearby::bounding_box(lat, radius);
    let mut rows = Vec::new();
    for lons in nearby::lon_ranges(lon, dlon) {
        rows.extend(
            s.store
                .free_bikes_in_box((lat - dlat, lat + dlat), lons)
                .await?,
        );
    }
    let (stats, _) = s.fleet_stats().await?;
    let target = s.correction.target_soc;
    // Rank on what is cheap (distance and need), then dress only the bikes
    // returned: the goal and the range estimate cost more than the ranking,
    // and a dense fleet has many more bikes in the radius than `limit`.
    let mut found: Vec<(f64, f64, FreeBikeRow)> = rows
        .into_iter()
        .filter_map(|b| {
            let d = nearby::distance_m(lat, lon, b.lat, b.lon);
            (d <= radius).then(|| {
                let score = nearby::score_m(d, b.soc, target, s.config.nearby_need_bonus_m);
                (score, d, b)
            })
        })
        .collect();
    found.sort_by(|a, b| a.0.total_cmp(&b.0).then_with(|| a.2.id.cmp(&b.2.id)));
    found.truncate(limit);
    let mut bikes = Vec::with_capacity(found.len());
    for (_, d, b) in found {
        // Each bike's goal, range and assistance by its own type (the
        // correction's E is its battery's energy); the ranking above is by
        // SoC, which means the same need on either battery.
        let kind = BikeType::of_row(&b.bike_type);
        let goal = s.bikes.goal(kind, b.soc, stats, &s.correction)?;
        bikes.push(NearbyBike {
            fleet_need: nearby::need(b.soc, target),
            range_m: s.bikes.range_m(kind, b.soc),
            assistance: Assistance {
                assists: s.bikes.assists(kind, b.soc),
                power_goal_w: goal.power_goal_w,
            },
            bike_id: b.id,
            bike_type: b.bike_type,
            lat: b.lat,
            lon: b.lon,
            soc: b.soc,
            distance_m: d,
        });
    }
    Ok(AxumJson(json!({"bikes": bikes})))
}

/// Query of `GET /v1/bikes/{id}`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetailQuery {
    /// SoC samples to include (0–1000, default 100).
    #[serde(default)]
    pub history: Option<i64>,
}

async fn detail(
    State(s): State<AppState>,
    _: Allowed<TheBikeOrOperators>,
    Path(id): Path<String>,
    Query(q): Query<DetailQuery>,
) -> ApiResult<impl IntoResponse> {
    let n = q.history.unwrap_or(100);
    if !(0..=1000).contains(&n) {
        return Err(ApiError::new(Code::Invalid, "history: must be 0 to 1000"));
    }
    let row = s
        .store
        .bike(&id)
        .await?
        .ok_or_else(|| ApiError::new(Code::NotFound, "no such bike"))?;
    let hist: Vec<views::SocPoint> = s
        .store
        .soc_history(&id, n)
        .await?
        .iter()
        .map(views::SocPoint::from)
        .collect();
    let mut v = serde_json::to_value(views::Bike::from(&row))
        .map_err(|e| ApiError::new(Code::Internal, e.to_string()))?;
    v["soc_history"] = json!(hist);
    Ok(AxumJson(v))
}

async fn retire(
    State(s): State<AppState>,
    _: Allowed<Operators>,
    Path(id): Path<String>,
) -> ApiResult<impl IntoResponse> {
    if s.store.retire_bike(&id, s.now_ms()).await? {
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(ApiError::new(Code::NotFound, "no such bike in service"))
    }
}

/// Query of the command long poll.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandsQuery {
    /// Longest wait, s (0 answers at once; at most `LONG_POLL_MAX_S`, default that).
    #[serde(default)]
    pub wait_s: Option<f64>,
}

/// How often a long poll re-reads the database (unlocks asked on another
/// replica are seen within this; those on this one wake it at once).
const POLL_EVERY: Duration = Duration::from_millis(250);

async fn commands(
    State(s): State<AppState>,
    Allowed(id): Allowed<TheBike>,
    Query(q): Query<CommandsQuery>,
) -> ApiResult<impl IntoResponse> {
    let max = s.config.long_poll_max.as_secs_f64();
    let wait = q.wait_s.unwrap_or(max);
    if wait.is_finite() && wait > max {
        return Err(ApiError::new(
            Code::PollWindowTooLong,
            format!("wait_s: at most {max} s on this server (LONG_POLL_MAX_S)"),
        ));
    }
    let wait = check::range("wait_s", wait, 0.0, max)?;
    let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(wait);
    let mut stop = s.shutdown.subscribe();
    loop {
        // Register interest before reading, so an unlock between the read and the wait is not missed.
        let notified = s.unlocks.notified();
        let pending = s.store.pending_unlocks(&id).await?;
        if !pending.is_empty() || tokio::time::Instant::now() >= deadline || *stop.borrow() {
            // The bike's type tells it which set-point it holds (a
            // `RideSetpoint` or a `SeriesSetpoint`); read only when there is
            // a command, so an empty poll costs what it did.
            let kind = match pending.is_empty() {
                true => BikeType::Parallel,
                false => s
                    .store
                    .bike(&id)
                    .await?
                    .map_or(BikeType::Parallel, |b| BikeType::of_row(&b.bike_type)),
            };
            let cmds: Vec<Value> = pending
                .iter()
                .map(|r| {
                    json!({
                        "type": "unlock",
                        "rental_id": r.id,
                        "bike_type": kind.as_str(),
                        "expires_at": rfc3339(from_ms(r.expires_at)),
                        "setpoint": serde_json::from_str::<Value>(&r.setpoint_json).unwrap_or(Value::Null),
                    })
                })
                .collect();
            return Ok(AxumJson(json!({"commands": cmds})));
        }
        tokio::select! {
            _ = notified => {}
            _ = tokio::time::sleep(POLL_EVERY) => {}
            _ = tokio::time::sleep_until(deadline) => {}
            _ = stop.changed() => {}
        }
    }
}

async fn report(
    State(s): State<AppState>,
    Allowed(id): Allowed<TheBike>,
    Json(r): Json<IdleReport>,
) -> ApiResult<impl IntoResponse> {
    r.validate()?;
    let (low, charged) = (s.config.low_soc, s.config.charged_soc);
    let row = s
        .store
        .idle_report(
            &id,
            r.soc,
            r.lat,
            r.lon,
            r.fault.as_deref(),
            s.now_ms(),
            |o, n| fleet::battery_event(o, n, low, charged),
        )
        .await?
        .ok_or_else(|| ApiError::new(Code::NotFound, "no such bike"))?;
    Ok(AxumJson(views::Bike::from(&row)))
}

/// The first token of the bike `id`: the secret and the row.
fn first_token(id: &str) -> (crate::auth::IssuedToken, crate::db::NewToken) {
    crate::auth::mint(crate::auth::Role::Bike, None, Some(id), None)
}
