//! GBFS v3.0 feeds (free-floating) under `/gbfs/v3/`, public.
//!
//! Rules the JSON schemas cannot check, kept here and tested:
//! - a bike on an active rental is not listed; a reserved one is, with `is_reserved`;
//! - `vehicle_id` is the bike's public id, a random id replaced after every trip
//!   (riders' trips cannot be followed from the feed);
//! - `is_disabled` means a fault, not low charge: a bike low on charge stays
//!   rentable (it gives no assistance below its reserve and regenerates as usual);
//! - two vehicle types, `parallel` and `series` (the chainless bike), each
//!   vehicle referring to its own, with ranges from its own battery;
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
use crate::domain::setpoint::BikeType;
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
    let bikes = &s.bikes;
    let lang = &g.language;
    let max_speed_kmh = (motor.assist_cutoff_mps * 3.6).round() as i64;
    let types: Vec<Value> = vec![
        json!({
            "vehicle_type_id": BikeType::Parallel.as_str(),
            "form_factor": "bicycle",
            "propulsion_type": "electric_assist",
            "name": [{"text": "shared e-bike", "language": lang}],
            "max_range_meters": bikes.range_m(BikeType::Parallel, 1.0).unwrap_or(g.vehicle_max_range_m),
            "rated_power": motor.rated_power_w.round() as i64,
            // m/s → km/h.
            "max_permitted_speed": max_speed_kmh,
        }),
        // The series-hybrid (chainless) bike. `electric_assist`, not
        // `electric`: GBFS's `electric` is a vehicle that moves with no human
        // effort, `electric_assist` one the rider's pedalling is part of. Here
        // the pedals drive a generator and the motor drives the wheel; the EMS
        // (ems-core's series policy) sets how much of the wheel power the
        // rider's pedalling supplies, ride after ride charge-sustaining, so
        // the rider always pedals: a pedelec with an electrical transmission.
        // `max_range_meters`: the full battery's open-circuit energy above its
        // soc_min over the traction motor's power at 15 km/h on flat, the
        // rider putting nothing in (`setpoint::series_range_m`); rated power:
        // the battery's legislated 250 W bound (EN 15194), and assistance is
        // cut at the same 25 km/h.
        json!({
            "vehicle_type_id": BikeType::Series.as_str(),
            "form_factor": "bicycle",
            "propulsion_type": "electric_assist",
            "name": [{"text": "chainless series-hybrid e-bike", "language": lang}],
            "max_range_meters": bikes.range_m(BikeType::Series, 1.0).unwrap_or(g.vehicle_max_range_m),
            "rated_power": bikes.series.battery_power_max_w.round() as i64,
            "max_permitted_speed": max_speed_kmh,
        }),
    ];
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
            let kind = BikeType::of_row(&b.bike_type);
            let mut v = json!({
                "vehicle_id": b.public_id,
                "lat": b.lat,
                "lon": b.lon,
                "is_reserved": b.rental_state.is_some(),
                "is_disabled": b.fault.is_some(),
                // Each vehicle refers to its own type's `vehicle_type_id`.
                "vehicle_type_id": kind.as_str(),
                "last_reported": from_ms(b.last_reported).to_rfc3339_opts(chrono::SecondsFormat::Secs, true),
                "current_fuel_percent": b.soc,
            });
            if let Some(r) = s.bikes.range_m(kind, b.soc) {
                v["current_range_meters"] = json!(r);
            }
            v
        })
        .collect();
    Ok(envelope(s, json!({"vehicles": vehicles})).to_string())
}
