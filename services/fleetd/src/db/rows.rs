//! Rows as the store returns them (times in ms since the epoch, JSON as text).

use sqlx::FromRow;

/// `api_tokens`.
#[derive(Debug, Clone, FromRow)]
pub struct TokenRow {
    /// Token id (not the secret).
    pub id: String,
    /// `operator`, `rider` or `bike`.
    pub role: String,
    /// Rider of a rider token.
    pub rider_id: Option<String>,
    /// Bike of a bike token.
    pub bike_id: Option<String>,
    /// Creation time.
    pub created_at: i64,
    /// Expiry (real time), if any.
    pub expires_at: Option<i64>,
    /// Revocation time, if revoked.
    pub revoked_at: Option<i64>,
}

/// `riders` joined with `profiles`.
#[derive(Debug, Clone, FromRow)]
pub struct RiderRow {
    /// Rider id.
    pub id: String,
    /// Display name.
    pub name: String,
    /// Rider type (for the default profile).
    pub rider_type: Option<String>,
    /// Creation time.
    pub created_at: i64,
    /// Retirement time.
    pub retired_at: Option<i64>,
    /// ψ as JSON, once the rider has ridden.
    pub psi: Option<String>,
    /// Rides that shaped ψ.
    pub ride_count: Option<i64>,
    /// Profile row version.
    pub version: Option<i64>,
    /// Last profile update.
    pub updated_at: Option<i64>,
}

/// `bikes`, with the state of its open rental if any.
#[derive(Debug, Clone, FromRow)]
pub struct BikeRow {
    /// Bike id.
    pub id: String,
    /// `parallel` or `series`.
    pub bike_type: String,
    /// Last known SoC.
    pub soc: f64,
    /// Last known position.
    pub lat: f64,
    /// Last known position.
    pub lon: f64,
    /// `in_service` or `retired`.
    pub status: String,
    /// Fault code, if the bike reported one.
    pub fault: Option<String>,
    /// Rotating public (GBFS) id.
    pub public_id: String,
    /// Time of the last report.
    pub last_reported: i64,
    /// Registration time.
    pub created_at: i64,
    /// State of the open rental, if any.
    pub rental_state: Option<String>,
    /// Id of the open rental, if any.
    pub rental_id: Option<String>,
    /// When its latest ride that ended without a lock report (lost contact,
    /// force-closed mid-ride) was closed, if it ever had one.
    pub unreported_end_at: Option<i64>,
}

impl BikeRow {
    /// Its ride ended without a lock report and it has not reported since
    /// (see `db::bikes::UNACCOUNTED`): not offered to riders until it reports.
    pub fn is_unaccounted(&self) -> bool {
        self.rental_id.is_none()
            && self
                .unreported_end_at
                .is_some_and(|t| t > self.last_reported)
    }
}

/// A free bike as the nearby ranking needs it: only what it ranks on and
/// returns (the nearby query runs on every ride request and reads every free
/// bike in a box; [`BikeRow`]'s joins and subqueries per row cost more).
#[derive(Debug, Clone, FromRow)]
pub struct FreeBikeRow {
    /// Bike id.
    pub id: String,
    /// `parallel` or `series`.
    pub bike_type: String,
    /// Last known SoC.
    pub soc: f64,
    /// Last known position.
    pub lat: f64,
    /// Last known position.
    pub lon: f64,
}

/// `rentals`.
#[derive(Debug, Clone, FromRow)]
pub struct RentalRow {
    /// Rental id.
    pub id: String,
    /// Bike.
    pub bike_id: String,
    /// Rider.
    pub rider_id: String,
    /// State (see `domain::rental::RentalState`).
    pub state: String,
    /// Reservation time.
    pub reserved_at: i64,
    /// Reservation expiry.
    pub expires_at: i64,
    /// When the rider asked to unlock.
    pub unlock_requested_at: Option<i64>,
    /// When the bike acknowledged the unlock.
    pub started_at: Option<i64>,
    /// When fleetd closed the rental.
    pub closed_at: Option<i64>,
    /// The reservation request, canonical JSON (compared on idempotent retries).
    pub request_json: String,
    /// The route, JSON.
    pub route_json: Option<String>,
    /// The set-point, JSON.
    pub setpoint_json: String,
    /// SoC at reservation.
    pub soc_start: f64,
    /// The lock report, canonical JSON.
    pub lock_report_json: Option<String>,
    /// fleetd's first answer to the lock report.
    pub lock_response_json: Option<String>,
    /// Bike-reported ride end.
    pub ride_ended_at: Option<i64>,
    /// Bike-reported duration, s.
    pub duration_s: Option<f64>,
    /// Distance, m.
    pub distance_m: Option<f64>,
    /// SoC at lock.
    pub soc_end: Option<f64>,
    /// Net energy into the battery, Wh.
    pub charged_wh: Option<f64>,
    /// Assistance energy, Wh.
    pub assist_wh: Option<f64>,
}

/// `bike_reports`.
#[derive(Debug, Clone, FromRow)]
pub struct ReportRow {
    /// Bike.
    pub bike_id: String,
    /// Time.
    pub at: i64,
    /// SoC.
    pub soc: f64,
    /// Position.
    pub lat: f64,
    /// Position.
    pub lon: f64,
    /// `register`, `idle` or `lock`.
    pub source: String,
}

/// `events`.
#[derive(Debug, Clone, FromRow)]
pub struct EventRow {
    /// Sequence number (paging cursor).
    pub id: i64,
    /// Bike.
    pub bike_id: String,
    /// MDS-like event type.
    pub event_type: String,
    /// Why (e.g. `expired`, `rider_cancelled`).
    pub reason: Option<String>,
    /// Time.
    pub at: i64,
    /// Rental, if any.
    pub rental_id: Option<String>,
    /// Battery level, fraction.
    pub battery_level: Option<f64>,
    /// Position.
    pub lat: Option<f64>,
    /// Position.
    pub lon: Option<f64>,
}

/// A new event.
#[derive(Debug, Clone)]
pub struct NewEvent<'a> {
    /// Bike.
    pub bike_id: &'a str,
    /// Event type.
    pub event_type: &'static str,
    /// Reason.
    pub reason: Option<&'static str>,
    /// Time.
    pub at: i64,
    /// Rental.
    pub rental_id: Option<&'a str>,
    /// Battery level.
    pub battery_level: Option<f64>,
    /// Position.
    pub pos: Option<(f64, f64)>,
}
