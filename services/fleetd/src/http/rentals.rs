//! The rental lifecycle over HTTP: reserve (rider), unlock (rider), unlocked
//! (bike), lock (bike), cancel (rider or operator), close (operator).

use std::sync::Arc;

use axum::Router;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Json as AxumJson, Response};
use axum::routing::{get, post};
use ems_core::ems::profile::Profile;

use super::error::{ApiError, ApiResult, Code};
use super::extract::{
    Allowed, Auth, Bikes, IdempotencyKey, Json, Path, RiderOrOperator, RidersAndOperators,
};
use super::planner;
use super::views;
use crate::AppState;
use crate::auth::{Principal, new_id};
use crate::db::{
    BikeRow, LockRequest, LockRules, LockWrite, Locked, NewRental, RentalRow, ReserveRead, Reserved,
};
use crate::domain::rental::{LockReport, ReservationRequest};
use crate::domain::setpoint::BikeType;
use crate::domain::{check, fleet, setpoint};

/// Routes.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/reservations", post(reserve))
        .route("/v1/rentals/{id}", get(get_rental))
        .route("/v1/rentals/{id}/unlock", post(unlock))
        .route("/v1/rentals/{id}/unlocked", post(unlocked))
        .route("/v1/rentals/{id}/cancel", post(cancel))
        .route("/v1/rentals/{id}/close", post(close))
        .route("/v1/rentals/{id}/lock", post(lock))
}

fn rental_json(row: &RentalRow) -> AxumJson<views::Rental> {
    AxumJson(views::Rental::from(row))
}

async fn reserve(
    State(s): State<AppState>,
    Allowed(who): Allowed<RidersAndOperators>,
    IdempotencyKey(key): IdempotencyKey,
    Json(req): Json<ReservationRequest>,
) -> ApiResult<Response> {
    // For whom, before the values: a rider naming another rider may not
    // reserve at all, whatever else the body says.
    let rider_id = match (who, &req.rider_id) {
        (RiderOrOperator::Rider(me), None) => me,
        (RiderOrOperator::Rider(me), Some(r)) if *r == me => me,
        (RiderOrOperator::Rider(_), Some(_)) => {
            return Err(ApiError::new(
                Code::NotYours,
                "a rider reserves only for themself",
            ));
        }
        (RiderOrOperator::Operator, Some(r)) => r.clone(),
        (RiderOrOperator::Operator, None) => {
            return Err(ApiError::new(
                Code::Invalid,
                "rider_id: operators reserve on behalf of a named rider",
            ));
        }
    };
    req.validate()?;
    let request_json =
        serde_json::to_string(&req).map_err(|e| ApiError::new(Code::Internal, e.to_string()))?;
    // A retry (same Idempotency-Key) is answered before any planning: it
    // must not wait for, or be refused by, a busy planner for a rental it has.
    if let Some(k) = key.as_deref() {
        if let Some(row) = s
            .store
            .reservation_replay(&rider_id, k, &request_json)
            .await?
        {
            return Ok((StatusCode::OK, rental_json(&row)).into_response());
        }
    }
    // The route's terrain term is simulation work (ems-core's planner module):
    // on the blocking pool, before the transaction, bounded in distance and time.
    // A series bike's set-point takes the route's grades instead of the
    // parallel bike's terrain term (cheap: a resampling, no simulation). Read
    // for every route, used only if the transaction finds a series bike.
    let mut series_route = None;
    // The bike as read before the transaction, if a branch below read it.
    let mut bike_row = None;
    let terrain = match req.route.clone() {
        None => None,
        Some(route) => {
            let hilly = route.elevation.is_some() || route.gpx.is_some();
            if hilly && route.distance_m > s.config.plan_max_distance_m {
                return Err(ApiError::new(
                    Code::Invalid,
                    format!(
                        "route.distance_m: routes with elevations are planned up to {:.0} m \
                         (PLAN_MAX_DISTANCE_M); give distance and duration only for longer rides",
                        s.config.plan_max_distance_m
                    ),
                ));
            }
            if hilly && route.expected_duration_s > ems_core::plan::MAX_DURATION_S {
                return Err(ApiError::new(
                    Code::Invalid,
                    format!(
                        "route.expected_duration_s: routes with elevations are planned up to {} s",
                        ems_core::plan::MAX_DURATION_S
                    ),
                ));
            }
            series_route = Some(setpoint::series_route(&route)?);
            if !hilly {
                Some(setpoint::route_terrain(
                    &route,
                    &s.bike,
                    ems_core::plan::Cancel::NEVER,
                )?)
            } else {
                // Planning costs up to seconds of CPU: do it only for a bike that
                // exists, and in the planner pool (its permits are shared with
                // POST /v1/plans), so routed reservations cannot take every core.
                // The transaction below checks the bike again.
                let Some(row) = s.store.bike(&req.bike_id).await? else {
                    return Err(ApiError::new(Code::NotFound, "no such bike"));
                };
                // A bike's type never changes: a series bike needs no parallel
                // terrain term (its set-point plans on the grades itself).
                let series = BikeType::of_row(&row.bike_type) == BikeType::Series;
                bike_row = Some(row);
                let bike = s.bike;
                if series {
                    None
                } else {
                    Some(
                        planner::run(&s, move |cancel| {
                            setpoint::route_terrain(&route, &bike, cancel)
                        })
                        .await??,
                    )
                }
            }
        }
    };
    let (stats, _source) = s.fleet_stats().await?;
    let plan = Arc::new(setpoint::ReservationSetpoint {
        bikes: s.bikes,
        correction: s.correction,
        stats,
        terrain,
        series_route,
    });
    let precomputed = precompute_series(&s, bike_row, &req.bike_id, &rider_id, &plan).await?;
    let now = s.now_ms();
    let route_json = req
        .route
        .as_ref()
        .map(|r| serde_json::to_string(r).unwrap_or_default());
    let id = new_id("rnt");
    let new = NewRental {
        id: &id,
        bike_id: &req.bike_id,
        rider_id: &rider_id,
        now,
        expires_at: now + s.config.reservation_ttl.as_millis() as i64,
        idempotency_key: key.as_deref(),
        request_json: &request_json,
        route_json: route_json.as_deref(),
    };
    // Inside the transaction: the precomputed series set-point if the
    // transaction reads what it was computed from, else the set-point
    // computed here (a parallel bike's, about 10 µs; or a series bike's
    // whose SoC or rider changed since the read above, rare).
    let outcome = s
        .store
        .reserve(&new, move |read| {
            setpoint::precomputed_or(precomputed, read, |read| plan.json(read))
        })
        .await?;
    Ok(match outcome {
        Reserved::Created(row) => (StatusCode::CREATED, rental_json(&row)).into_response(),
        Reserved::Replayed(row) => (StatusCode::OK, rental_json(&row)).into_response(),
    })
}

/// A series bike's set-point, computed before the reservation's transaction
/// from the bike (`bike`, if the caller read it already) and the rider as
/// the read pool sees them.
///
/// Why: ems-core's reference generation and fit of φ cost well over a
/// parallel set-point's 10 µs (most of a millisecond for a city ride,
/// milliseconds for the longest routes without elevations, 200 km;
/// docs/BENCHMARKS.md "Series bike"), and inside the transaction they held
/// the database's writer (SQLite has one) all that time. The transaction reads
/// the same values again and takes this set-point only if they are the same
/// ([`setpoint::precomputed_or`]), so the answer is the one it would have
/// computed, refusals included, and in the same order as before: nothing
/// here refuses a request (only a failed read fails it, with the database
/// error the transaction's own read would give). A bike or rider that does not exist, or a bike the
/// transaction will refuse (retired, disabled, unaccounted), gets no
/// set-point here: the transaction answers as it always did. Parallel bikes
/// get none either: their set-point costs about 10 µs, less than the read
/// of the rider it would need.
///
/// Why `spawn_blocking` and not the planner pool ([`planner::run`]): that
/// pool answers 503 when its `PLAN_CONCURRENCY` permits are taken by
/// `POST /v1/plans`, and a series reservation was never refused for a busy
/// planner (nor should it wait seconds behind a plan for a few milliseconds
/// of work); and its cancel flag would have nothing to stop,
/// `compute_series_setpoint` takes none and runs for milliseconds. On the
/// blocking pool it is still off the async threads that serve lock reports;
/// how many run at once is bounded by the reservations in flight, each of
/// which did the same work before, then while holding the writer.
pub async fn precompute_series(
    s: &AppState,
    bike: Option<BikeRow>,
    bike_id: &str,
    rider_id: &str,
    plan: &Arc<setpoint::ReservationSetpoint>,
) -> ApiResult<Option<setpoint::Precomputed>> {
    // A parallel bike gets nothing here: after its first reservation this
    // process knows its type and skips the read (bike types never change).
    if bike.is_none() && s.known_bike_type(bike_id) == Some(BikeType::Parallel) {
        return Ok(None);
    }
    let bike = match bike {
        Some(b) => b,
        None => match s.store.bike(bike_id).await? {
            Some(b) => b,
            None => return Ok(None),
        },
    };
    s.note_bike_type(bike_id, BikeType::of_row(&bike.bike_type));
    let reservable = bike.status == "in_service" && bike.fault.is_none() && !bike.is_unaccounted();
    if BikeType::of_row(&bike.bike_type) != BikeType::Series || !reservable {
        return Ok(None);
    }
    let Some(rider) = s.store.rider(rider_id).await? else {
        return Ok(None);
    };
    if rider.retired_at.is_some() {
        return Ok(None);
    }
    let plan = plan.clone();
    let computed = tokio::task::spawn_blocking(move || {
        let read = ReserveRead {
            soc: bike.soc,
            bike_type: &bike.bike_type,
            psi: rider.psi.as_deref(),
            rider_type: rider.rider_type.as_deref(),
        };
        setpoint::Precomputed::new(read, plan.json(read))
    })
    .await;
    // A panic in ems-core: compute it again inside the transaction, which
    // panics there as it did before this was moved (a 500).
    Ok(computed.ok())
}

/// Load a rental the caller may act on. Riders see only theirs (others: 404);
/// a bike acting on another bike's rental is refused (403).
async fn load(s: &AppState, auth: &Auth, id: &str) -> ApiResult<RentalRow> {
    check::ident("id", id).map_err(|_| ApiError::new(Code::NotFound, "no such rental"))?;
    let row = s
        .store
        .rental(id)
        .await?
        .ok_or_else(|| ApiError::new(Code::NotFound, "no such rental"))?;
    match &auth.0 {
        Principal::Operator => {}
        Principal::Rider(r) if *r == row.rider_id => {}
        Principal::Rider(_) => return Err(ApiError::new(Code::NotFound, "no such rental")),
        Principal::Bike(b) if *b == row.bike_id => {}
        Principal::Bike(_) => {
            return Err(ApiError::new(
                Code::NotYours,
                "this rental belongs to another bike",
            ));
        }
    }
    Ok(row)
}

async fn get_rental(
    State(s): State<AppState>,
    auth: Auth,
    Path(id): Path<String>,
) -> ApiResult<impl IntoResponse> {
    Ok(rental_json(&load(&s, &auth, &id).await?))
}

async fn unlock(
    State(s): State<AppState>,
    auth: Auth,
    Path(id): Path<String>,
) -> ApiResult<impl IntoResponse> {
    let row = load(&s, &auth, &id).await?;
    if !matches!(auth.0, Principal::Rider(_)) {
        return Err(ApiError::new(Code::WrongRole, "the rider unlocks"));
    }
    let row = s
        .store
        .request_unlock(&row.id, s.now_ms(), unlock_ack_window_ms(&s))
        .await?;
    // Wake this process's long polls; other replicas see it on their next poll.
    s.unlocks.notify_waiters();
    Ok(rental_json(&row))
}

/// The least time the bike gets, after the rider asks to unlock, to
/// acknowledge it: two long-poll windows (a replica that did not see the
/// unlock answers the bike's current poll empty; the next one carries it),
/// and never under a minute, for the acknowledgement's own retries.
fn unlock_ack_window_ms(s: &AppState) -> i64 {
    let two_polls = 2 * s.config.long_poll_max.as_millis() as i64;
    two_polls.max(60_000)
}

async fn unlocked(
    State(s): State<AppState>,
    auth: Auth,
    Path(id): Path<String>,
) -> ApiResult<impl IntoResponse> {
    let row = load(&s, &auth, &id).await?;
    auth.bike(&row.bike_id)?;
    Ok(rental_json(
        &s.store.ack_unlocked(&row.id, s.now_ms()).await?,
    ))
}

async fn cancel(
    State(s): State<AppState>,
    auth: Auth,
    Path(id): Path<String>,
) -> ApiResult<impl IntoResponse> {
    let row = load(&s, &auth, &id).await?;
    let reason = match auth.0 {
        Principal::Rider(_) => "rider_cancelled",
        Principal::Operator => "operator",
        Principal::Bike(_) => {
            return Err(ApiError::new(
                Code::WrongRole,
                "riders and operators cancel",
            ));
        }
    };
    Ok(rental_json(
        &s.store.cancel(&row.id, s.now_ms(), reason).await?,
    ))
}

async fn close(
    State(s): State<AppState>,
    auth: Auth,
    Path(id): Path<String>,
) -> ApiResult<impl IntoResponse> {
    auth.operator()?;
    let row = load(&s, &auth, &id).await?;
    Ok(rental_json(
        &s.store.force_close(&row.id, s.now_ms()).await?,
    ))
}

async fn lock(
    State(s): State<AppState>,
    // Only a bike locks: anyone else is refused (403) before the report is
    // read and without a look at the rental, so a rider learns nothing of
    // rentals that are not theirs.
    Allowed(me): Allowed<Bikes>,
    Path(id): Path<String>,
    report: Result<Json<LockReport>, ApiError>,
) -> ApiResult<Response> {
    check::ident("id", &id).map_err(|_| ApiError::new(Code::NotFound, "no such rental"))?;
    let checked = report.and_then(|Json(r)| {
        r.validate(&s.bikes, s.clock.now())?;
        Ok(r)
    });
    let report = match checked {
        Ok(r) => r,
        Err(e) => return Err(refusal_of_a_bad_report(&s, &me, &id, e).await),
    };
    let write = LockWrite {
        report_json: report.canonical(),
        ended_at: report.ended_at.timestamp_millis(),
        duration_s: report.duration_s,
        distance_m: report.distance_m,
        soc: report.soc,
        lat: report.lat,
        lon: report.lon,
        charged_wh: report.energy.charged_wh,
        assist_wh: report.energy.assist_wh,
        new_public_id: new_id("v"),
        now: s.now_ms(),
    };
    // The rental is read inside the lock transaction (the bike check too): one
    // read instead of a rental read and a rider read before it.
    let outcome = s
        .store
        .lock(LockRequest {
            id,
            bike_id: me,
            write,
            rules: Box::new(ReportRules {
                report: report.clone(),
                bikes: s.bikes,
                psi: report.psi,
                duration_s: report.duration_s,
                low_soc: s.config.low_soc,
                charged_soc: s.config.charged_soc,
            }),
        })
        .await?;
    let body = match outcome {
        Locked::Applied(b) | Locked::Replayed(b) => b,
    };
    Ok(([(header::CONTENT_TYPE, "application/json")], body).into_response())
}

/// The answer to a lock report whose body is refused (`e`): 403 if the
/// rental is another bike's, as a good report for it gets, so that a bike
/// learns the same of other bikes' rentals whatever it sends; else `e`.
/// The rental is read only on this error path: a good report's one read
/// stays inside the lock transaction.
async fn refusal_of_a_bad_report(s: &AppState, me: &str, id: &str, e: ApiError) -> ApiError {
    match s.store.rental(id).await {
        Ok(Some(row)) if row.bike_id != me => {
            ApiError::new(Code::NotYours, "this rental belongs to another bike")
        }
        _ => e,
    }
}

/// How a lock report changes what the transaction read: the checks that
/// depend on the bike's type, the profile EMA with the ride's ψ_j (none for a
/// series ride), the answer, the battery event.
#[derive(Debug)]
struct ReportRules {
    report: LockReport,
    bikes: setpoint::Bikes,
    psi: Option<Profile>,
    duration_s: f64,
    low_soc: f64,
    charged_soc: f64,
}

impl LockRules for ReportRules {
    fn check(&self, bike_type: &str) -> Result<(), crate::domain::Invalid> {
        self.report
            .validate_for(BikeType::of_row(bike_type), &self.bikes)
    }

    fn updated_psi(
        &self,
        old: Option<&str>,
        rider_type: Option<&str>,
    ) -> Result<Option<String>, crate::domain::Invalid> {
        // `check` has run: ψ is here exactly when the bike is parallel.
        let Some(psi) = &self.psi else {
            return Ok(None);
        };
        let kind = setpoint::rider_type(rider_type)?;
        let old: Option<Profile> = old.and_then(|p| serde_json::from_str(p).ok());
        Ok(Some(
            serde_json::to_string(&setpoint::updated_profile(
                old.as_ref(),
                kind,
                psi,
                self.duration_s,
            ))
            .expect("ψ serialises"),
        ))
    }

    fn render(&self, done: &RentalRow) -> String {
        serde_json::to_string(&views::Rental::from(done)).expect("a rental serialises")
    }

    fn battery_event(&self, old_soc: f64, new_soc: f64) -> Option<&'static str> {
        fleet::battery_event(old_soc, new_soc, self.low_soc, self.charged_soc)
    }
}
