//! GBFS v3.0 feeds (free-floating) under `/gbfs/v3/`, public.
//!
//! Rules the JSON schemas cannot check, kept here and tested:
//! - a bike on an active rental is not listed; a reserved one is, with `is_reserved`;
//! - `vehicle_id` is the bike's public id, a random id replaced after every trip
//!   (riders' trips cannot be followed from the feed);
//! - `is_disabled` means a fault, not low charge: a bike low on charge stays
//!   rentable (it gives no assistance below its reserve and regenerates as usual);
//! - `vehicle_status` is rendered at most once per write or `GBFS_CACHE_S`
//!   ([`cache`]): it is public and reads the whole fleet.

pub mod cache;

use axum::Router;
use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use axum::routing::get;
use serde_json::{Value, json};

use crate::AppState;
use crate::clock::from_ms;
use crate::domain::setpoint;
use crate::http::error::ApiResult;

/// GBFS version served.
pub const VERSION: &str = "3.0";

/// Routes.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/gbfs/v3/gbfs.json", get(gbfs))
        .route("/gbfs/v3/system_information.json", get(system_information))
        .route("/gbfs/v3/vehicle_types.json", get(vehicle_types))
        .route("/gbfs/v3/vehicle_status.json", get(vehicle_status))
}

fn envelope(s: &AppState, data: Value) -> Value {
    json!({
        "last_updated": rfc3339_seconds(s),
        "ttl": s.config.gbfs.ttl_s,
        "version": VERSION,
        "data": data,
    })
}

fn feed(s: &AppState, data: Value) -> impl IntoResponse + use<> {
    (
        [(header::CONTENT_TYPE, "application/json")],
        envelope(s, data).to_string(),
    )
}

fn rfc3339_seconds(s: &AppState) -> String {
    s.clock
        .now()
        .to_rfc3339_opts(chrono::SecondsFormat::Secs, true)
}

fn url(s: &AppState, name: &str) -> String {
    format!("{}/gbfs/v3/{name}.json", s.public_url)
}

async fn gbfs(State(s): State<AppState>) -> impl IntoResponse {
    let feeds: Vec<Value> = ["system_information", "vehicle_types", "vehicle_status"]
        .iter()
        .map(|n| json!({"name": n, "url": url(&s, n)}))
        .collect();
    feed(&s, json!({"feeds": feeds}))
}

async fn system_information(State(s): State<AppState>) -> impl IntoResponse {
    let g = &s.config.gbfs;
    feed(
        &s,
        json!({
            "system_id": g.system_id,
            "languages": [g.language],
            "name": [{"text": g.name, "language": g.language}],
            "opening_hours": g.opening_hours,
            "feed_contact_email": g.email,
            "timezone": g.timezone,
        }),
    )
}

async fn vehicle_types(State(s): State<AppState>) -> impl IntoResponse {
    let g = &s.config.gbfs;
    let motor = &s.bike.motor;
    // Only the types fleetd registers (see `POST /v1/bikes`: no series-hybrid yet).
    let types: Vec<Value> = [("parallel", "shared e-bike")]
        .iter()
        .map(|(id, name)| {
            json!({
                "vehicle_type_id": id,
                "form_factor": "bicycle",
                "propulsion_type": "electric_assist",
                "name": [{"text": name, "language": g.language}],
                "max_range_meters": setpoint::assisted_range_m(1.0, &s.bike).unwrap_or(g.vehicle_max_range_m),
                "rated_power": motor.rated_power_w.round() as i64,
                // m/s → km/h.
                "max_permitted_speed": (motor.assist_cutoff_mps * 3.6).round() as i64,
            })
        })
        .collect();
    feed(&s, json!({"vehicle_types": types}))
}

async fn vehicle_status(State(s): State<AppState>) -> ApiResult<impl IntoResponse> {
    let body = s
        .vehicle_status
        .get_or_build(
            || s.write_generation(),
            s.config.gbfs.cache,
            || render_vehicle_status(&s),
        )
        .await?;
    Ok((
        [(header::CONTENT_TYPE, "application/json")],
        body.to_string(),
    ))
}

/// The `vehicle_status` body as of now (`last_updated` is when it was read:
/// a cached copy says how old it is).
async fn render_vehicle_status(s: &AppState) -> ApiResult<String> {
    let bikes = s.store.bikes_in_service().await?;
    let vehicles: Vec<Value> = bikes
        .iter()
        // A bike on a ride is not listed, nor one whose ride ended without a
        // lock report and that has not reported since: its position and
        // charge are unknown.
        .filter(|b| b.rental_state.as_deref() != Some("active") && !b.is_unaccounted())
        .map(|b| {
            let mut v = json!({
                "vehicle_id": b.public_id,
                "lat": b.lat,
                "lon": b.lon,
                "is_reserved": b.rental_state.is_some(),
                "is_disabled": b.fault.is_some(),
                "vehicle_type_id": b.bike_type,
                "last_reported": from_ms(b.last_reported).to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
                "current_fuel_percent": b.soc,
            });
            if let Some(r) = setpoint::assisted_range_m(b.soc, &s.bike) {
                v["current_range_meters"] = json!(r);
            }
            v
        })
        .collect();
    Ok(envelope(s, json!({"vehicles": vehicles})).to_string())
}
