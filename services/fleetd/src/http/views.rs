//! The JSON shapes the API answers with (documented in openapi.yaml), built from store rows.

use serde::Serialize;
use serde_json::Value;

use crate::clock::{from_ms, rfc3339};
use crate::db::{BikeRow, EventRow, RentalRow, ReportRow, RiderRow};

fn t(ms: i64) -> String {
    rfc3339(from_ms(ms))
}

fn json(s: &Option<String>) -> Option<Value> {
    s.as_deref().and_then(|s| serde_json::from_str(s).ok())
}

/// A ride's receipt.
#[derive(Debug, Serialize)]
pub struct Receipt {
    /// Distance, m.
    pub distance_m: f64,
    /// Duration (bike-measured), s.
    pub duration_s: f64,
    /// Ride end (bike clock).
    pub ended_at: String,
    /// SoC at pick-up and at lock.
    pub soc_start: f64,
    /// SoC at lock.
    pub soc_end: f64,
    /// Energy the rider put back into the fleet (net into the battery), Wh; negative if the ride drew charge.
    pub energy_returned_wh: f64,
    /// Assistance the rider received, Wh.
    pub assistance_wh: f64,
}

/// A rental.
#[derive(Debug, Serialize)]
pub struct Rental {
    /// Id.
    pub id: String,
    /// Bike.
    pub bike_id: String,
    /// Rider.
    pub rider_id: String,
    /// State.
    pub state: String,
    /// Times (RFC 3339).
    pub reserved_at: String,
    /// Reservation expiry.
    pub expires_at: String,
    /// Unlock request.
    pub unlock_requested_at: Option<String>,
    /// Ride start (bike acknowledgement).
    pub started_at: Option<String>,
    /// Closing time.
    pub closed_at: Option<String>,
    /// Route, if given.
    pub route: Option<Value>,
    /// The set-point computed at reservation.
    pub setpoint: Value,
    /// Receipt once completed.
    pub receipt: Option<Receipt>,
}

impl From<&RentalRow> for Rental {
    fn from(r: &RentalRow) -> Self {
        let receipt = match (r.state.as_str(), r.ride_ended_at, r.duration_s, r.soc_end) {
            ("completed", Some(end), Some(d), Some(soc_end)) => Some(Receipt {
                distance_m: r.distance_m.unwrap_or(0.0),
                duration_s: d,
                ended_at: t(end),
                soc_start: r.soc_start,
                soc_end,
                energy_returned_wh: r.charged_wh.unwrap_or(0.0),
                assistance_wh: r.assist_wh.unwrap_or(0.0),
            }),
            _ => None,
        };
        Self {
            id: r.id.clone(),
            bike_id: r.bike_id.clone(),
            rider_id: r.rider_id.clone(),
            state: r.state.clone(),
            reserved_at: t(r.reserved_at),
            expires_at: t(r.expires_at),
            unlock_requested_at: r.unlock_requested_at.map(t),
            started_at: r.started_at.map(t),
            closed_at: r.closed_at.map(t),
            route: json(&r.route_json),
            setpoint: serde_json::from_str(&r.setpoint_json).unwrap_or(Value::Null),
            receipt,
        }
    }
}

/// A bike, as operators see it.
#[derive(Debug, Serialize)]
pub struct Bike {
    /// Id.
    pub id: String,
    /// `parallel` or `series`.
    pub bike_type: String,
    /// `available`, `reserved`, `in_use`, `disabled` or `retired`.
    pub state: &'static str,
    /// SoC, fraction.
    pub soc: f64,
    /// Position.
    pub lat: f64,
    /// Position.
    pub lon: f64,
    /// Fault code.
    pub fault: Option<String>,
    /// Last report (RFC 3339).
    pub last_reported: String,
    /// Registration.
    pub created_at: String,
    /// Open rental.
    pub rental_id: Option<String>,
}

/// The derived state of a bike.
pub fn bike_state(b: &BikeRow) -> &'static str {
    if b.status == "retired" {
        "retired"
    } else if b.rental_state.as_deref() == Some("active") {
        "in_use"
    } else if b.rental_state.is_some() {
        "reserved"
    } else if b.fault.is_some() {
        "disabled"
    } else if b.is_unaccounted() {
        "lost_contact"
    } else {
        "available"
    }
}

impl From<&BikeRow> for Bike {
    fn from(b: &BikeRow) -> Self {
        Self {
            id: b.id.clone(),
            bike_type: b.bike_type.clone(),
            state: bike_state(b),
            soc: b.soc,
            lat: b.lat,
            lon: b.lon,
            fault: b.fault.clone(),
            last_reported: t(b.last_reported),
            created_at: t(b.created_at),
            rental_id: b.rental_id.clone(),
        }
    }
}

/// A SoC sample.
#[derive(Debug, Serialize)]
pub struct SocPoint {
    /// Time.
    pub at: String,
    /// SoC.
    pub soc: f64,
    /// `register`, `idle` or `lock`.
    pub source: String,
}

impl From<&ReportRow> for SocPoint {
    fn from(r: &ReportRow) -> Self {
        Self {
            at: t(r.at),
            soc: r.soc,
            source: r.source.clone(),
        }
    }
}

/// A rider with their profile.
#[derive(Debug, Serialize)]
pub struct Rider {
    /// Id.
    pub id: String,
    /// Name.
    pub name: String,
    /// Rider type.
    pub rider_type: Option<String>,
    /// Registration.
    pub created_at: String,
    /// Retirement.
    pub retired_at: Option<String>,
}

impl From<&RiderRow> for Rider {
    fn from(r: &RiderRow) -> Self {
        Self {
            id: r.id.clone(),
            name: r.name.clone(),
            rider_type: r.rider_type.clone(),
            created_at: t(r.created_at),
            retired_at: r.retired_at.map(t),
        }
    }
}

/// A rider's profile.
#[derive(Debug, Serialize)]
pub struct Profile {
    /// Rider.
    pub rider_id: String,
    /// ψ, or null before the first ride.
    pub psi: Option<Value>,
    /// Rides that shaped ψ.
    pub ride_count: i64,
    /// Row version (increments with every ride).
    pub version: i64,
    /// Last update.
    pub updated_at: Option<String>,
}

impl From<&RiderRow> for Profile {
    fn from(r: &RiderRow) -> Self {
        Self {
            rider_id: r.id.clone(),
            psi: json(&r.psi),
            ride_count: r.ride_count.unwrap_or(0),
            version: r.version.unwrap_or(0),
            updated_at: r.updated_at.map(t),
        }
    }
}

/// A vehicle event (MDS-like).
#[derive(Debug, Serialize)]
pub struct Event {
    /// Cursor.
    pub id: i64,
    /// Bike (the internal id: the event log is operator data).
    pub vehicle_id: String,
    /// `reservation_start`, `reservation_cancel`, `trip_start`, `trip_end`, `comms_lost`,
    /// `comms_restored`, `battery_low`, `battery_charged`, `register`, `retire`.
    pub event_type: String,
    /// Why, when there is more than one reason (`expired`, `rider_cancelled`, `operator`, …).
    pub event_type_reason: Option<String>,
    /// Time.
    pub timestamp: String,
    /// Rental (MDS `trip_id`).
    pub trip_id: Option<String>,
    /// Battery level, fraction (MDS `battery_percent` is a fraction too in our API).
    pub battery_level: Option<f64>,
    /// Position.
    pub lat: Option<f64>,
    /// Position.
    pub lon: Option<f64>,
}

impl From<&EventRow> for Event {
    fn from(e: &EventRow) -> Self {
        Self {
            id: e.id,
            vehicle_id: e.bike_id.clone(),
            event_type: e.event_type.clone(),
            event_type_reason: e.reason.clone(),
            timestamp: t(e.at),
            trip_id: e.rental_id.clone(),
            battery_level: e.battery_level,
            lat: e.lat,
            lon: e.lon,
        }
    }
}
