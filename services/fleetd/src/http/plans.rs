//! `POST /v1/plans`: the minimum-energy ride planner of ems-core over HTTP,
//! with the same input as `fleet-sim plan` (elevation `points` or `gpx`,
//! `duration_s`, `min_avg_speed_kmh`, optional `exact` and `bike`) and
//! ems-core's [`PlanReport`] as the answer.
//!
//! A plan is CPU work of up to seconds (the A* search; more with `exact`): it
//! runs in the planner pool ([`planner::run`]: blocking threads, at most
//! `PLAN_CONCURRENCY` at once, stopped when the request is gone), and it is
//! bounded before it starts: the body limit bounds the route text (413) and
//! [`check_bounds`] the distance the time budget implies, the route's length
//! and the duration of an exact optimum (422).

use axum::Router;
use axum::extract::State;
use axum::response::{IntoResponse, Json as AxumJson, Response};
use axum::routing::post;
use ems_core::plan::{PlanError, PlanReport, PlanRequest, Profile};

use super::error::{ApiError, ApiResult, Code};
use super::extract::{Allowed, Json, RidersAndOperators};
use super::planner;
use crate::AppState;

/// Routes.
pub fn router() -> Router<AppState> {
    Router::new().route("/v1/plans", post(create))
}

/// Refuse a request the planner must not start on, because its work would
/// not be bounded by this server's limits. ems-core checks everything else
/// (profile, speeds, budget) and explains it in its error.
///
/// - the distance the time budget implies (`PLAN_MAX_DISTANCE_M`);
/// - the route itself: the search runs on past that distance to the end of
///   the route (the final position is free up to it), so a short ride on a
///   100 km profile searched far beyond the bound;
/// - with `exact`, the time budget (`PLAN_EXACT_MAX_DURATION_S`): the exact
///   optimum's cost grows with the duration (a knot every 0.5 s, twenty
///   outer iterations, two starts), not the distance, and 3 h of it at
///   walking pace took minutes of a core (a request that times out now stops
///   its plan, but the bound keeps one request from holding a permit that long).
///
/// Returns the parsed route, which the planner then uses as it is.
pub fn check_bounds(
    req: &PlanRequest,
    max_distance_m: f64,
    max_exact_duration_s: f64,
) -> Result<Profile, ApiError> {
    let implied_m = req.min_avg_speed_kmh / 3.6 * req.duration_s;
    if implied_m.is_finite() && implied_m > max_distance_m {
        return Err(ApiError::new(
            Code::Invalid,
            format!(
                "the plan would cover {implied_m:.0} m ({} s at {} km/h); this server plans \
                 routes of at most {max_distance_m:.0} m (PLAN_MAX_DISTANCE_M)",
                req.duration_s, req.min_avg_speed_kmh
            ),
        ));
    }
    if req.exact && req.duration_s > max_exact_duration_s {
        return Err(ApiError::new(
            Code::Invalid,
            format!(
                "exact: this server computes the exact optimum for rides of at most \
                 {max_exact_duration_s:.0} s (PLAN_EXACT_MAX_DURATION_S), not {} s",
                req.duration_s
            ),
        ));
    }
    // Parsing is linear in the text (bounded by the body limit).
    let profile = req
        .profile()
        .map_err(|e| ApiError::new(Code::Invalid, e.to_string()))?;
    let route_m = profile.length_m();
    if route_m > max_distance_m {
        return Err(ApiError::new(
            Code::Invalid,
            format!(
                "the route is {route_m:.0} m long; this server plans routes of at most \
                 {max_distance_m:.0} m (PLAN_MAX_DISTANCE_M): cut it where the ride ends"
            ),
        ));
    }
    Ok(profile)
}

async fn create(
    State(s): State<AppState>,
    // Riders plan their rides, operators plan for the fleet; a bike has no use for it.
    _: Allowed<RidersAndOperators>,
    Json(req): Json<PlanRequest>,
) -> ApiResult<Response> {
    let profile = check_bounds(
        &req,
        s.config.plan_max_distance_m,
        s.config.plan_exact_max_duration.as_secs_f64(),
    )?;
    let report = planner::run(&s, move |cancel| {
        ems_core::plan::plan_on(&req, &profile, cancel)
    })
    .await?
    .map_err(|e| match e {
        // Only a dropped request cancels, and then nobody reads this.
        PlanError::Cancelled => ApiError::new(Code::Timeout, e.to_string()),
        e => ApiError::new(Code::Invalid, e.to_string()),
    })?;
    Ok(AxumJson::<PlanReport>(report).into_response())
}
