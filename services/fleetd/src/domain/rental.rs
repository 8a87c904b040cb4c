//! The rental lifecycle's rules: states and transitions (mirrored by the
//! database trigger `rentals_state_transition`), and the validated inputs:
//! reservation requests with their optional route, and the bike's lock report.

use chrono::{DateTime, Utc};
use ems_core::ems::profile::Profile;
use serde::{Deserialize, Serialize};

use super::setpoint::{BikeType, Bikes};
use super::{Invalid, check};

/// States of a rental (DESIGN.md "Storage").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RentalState {
    /// Reserved by a rider; the bike waits for them.
    Reserved,
    /// The rider asked to unlock; the bike has not acknowledged yet.
    Unlocking,
    /// The bike acknowledged the unlock: the ride is on.
    Active,
    /// The bike's lock report closed the rental.
    Completed,
    /// The rider (or an operator) cancelled before the ride.
    Cancelled,
    /// Not unlocked in time.
    Expired,
    /// No lock report arrived in time; a late one still completes it.
    LostContact,
    /// Closed by an operator; a late lock report still completes it.
    ForceClosed,
}

impl RentalState {
    /// All states, in lifecycle order.
    pub const ALL: [RentalState; 8] = [
        Self::Reserved,
        Self::Unlocking,
        Self::Active,
        Self::Completed,
        Self::Cancelled,
        Self::Expired,
        Self::LostContact,
        Self::ForceClosed,
    ];

    /// Storage and wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Reserved => "reserved",
            Self::Unlocking => "unlocking",
            Self::Active => "active",
            Self::Completed => "completed",
            Self::Cancelled => "cancelled",
            Self::Expired => "expired",
            Self::LostContact => "lost_contact",
            Self::ForceClosed => "force_closed",
        }
    }

    /// Parse the storage name.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|x| x.as_str() == s)
    }

    /// Open rentals hold their bike and their rider (one each, enforced by
    /// the partial unique indexes).
    pub fn is_open(self) -> bool {
        matches!(self, Self::Reserved | Self::Unlocking | Self::Active)
    }

    /// Whether a lock report may close a rental in this state (a
    /// `ForceClosed` one only if its ride had started: `started_at` is set).
    pub fn accepts_lock(self) -> bool {
        matches!(self, Self::Active | Self::LostContact | Self::ForceClosed)
    }

    /// The state machine: may a rental go from `self` to `to`?
    pub fn can_become(self, to: RentalState) -> bool {
        use RentalState::*;
        matches!(
            (self, to),
            (Reserved, Unlocking | Cancelled | Expired | ForceClosed)
                | (Unlocking, Active | Cancelled | Expired | ForceClosed)
                | (Active, Completed | LostContact | ForceClosed)
                | (LostContact | ForceClosed, Completed)
        )
    }
}

/// One point of an elevation profile: distance along the route and altitude, m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ElevationPoint {
    /// Distance from the start, m.
    pub s_m: f64,
    /// Altitude, m.
    pub z_m: f64,
}

/// The optional destination route of a reservation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Route {
    /// Route length, m.
    pub distance_m: f64,
    /// Expected ride time, s.
    pub expected_duration_s: f64,
    /// Elevation profile, increasing `s_m`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub elevation: Option<Vec<ElevationPoint>>,
    /// The route as GPX text (alternative to `elevation`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gpx: Option<String>,
}

/// Largest elevation profile accepted.
pub const MAX_ELEVATION_POINTS: usize = 10_000;
/// Largest GPX text accepted, bytes.
pub const MAX_GPX_BYTES: usize = 200_000;

impl Route {
    /// Check sizes, ranges and ordering.
    pub fn validate(&self) -> Result<(), Invalid> {
        check::range("route.distance_m", self.distance_m, 1.0, 200_000.0)?;
        check::range(
            "route.expected_duration_s",
            self.expected_duration_s,
            1.0,
            86_400.0,
        )?;
        if self.elevation.is_some() && self.gpx.is_some() {
            return Err(Invalid::new("route", "give elevation or gpx, not both"));
        }
        if let Some(points) = &self.elevation {
            if points.len() < 2 || points.len() > MAX_ELEVATION_POINTS {
                return Err(Invalid::new(
                    "route.elevation",
                    format!("needs 2 to {MAX_ELEVATION_POINTS} points"),
                ));
            }
            let mut last = f64::NEG_INFINITY;
            for (i, p) in points.iter().enumerate() {
                check::range(&format!("route.elevation[{i}].s_m"), p.s_m, 0.0, 200_000.0)?;
                check::range(&format!("route.elevation[{i}].z_m"), p.z_m, -500.0, 9_000.0)?;
                if p.s_m <= last {
                    return Err(Invalid::new(
                        format!("route.elevation[{i}].s_m"),
                        "distances must increase strictly",
                    ));
                }
                last = p.s_m;
            }
        }
        if let Some(gpx) = &self.gpx {
            if gpx.len() > MAX_GPX_BYTES {
                return Err(Invalid::new(
                    "route.gpx",
                    format!("longer than {MAX_GPX_BYTES} bytes"),
                ));
            }
        }
        // Parse what was given with ems-core's profile reader (the planner's
        // own): a route the planner cannot read is refused now, not at unlock.
        if let Some(profile) = self.profile()? {
            // The set-point's terrain term covers min(distance, profile): a
            // distance past the profile's end was planned as flat, silently.
            // The slack allows for a stated road length against the track's
            // haversine length between sparse points.
            let length_m = profile.length_m();
            if self.distance_m > 1.1 * length_m + 50.0 {
                return Err(Invalid::new(
                    "route.distance_m",
                    format!(
                        "{:.0} m is longer than the route's elevation profile ({length_m:.0} m): \
                         the terrain beyond its end is unknown",
                        self.distance_m
                    ),
                ));
            }
        }
        Ok(())
    }
}

impl Route {
    /// The route's elevation profile as ems-core reads it (`None`: the route
    /// gave only a distance and a duration).
    pub fn profile(&self) -> Result<Option<ems_core::plan::Profile>, Invalid> {
        use ems_core::plan::profile;
        match (&self.elevation, &self.gpx) {
            (Some(points), _) => {
                let pts: Vec<profile::ElevationPoint> = points
                    .iter()
                    .map(|p| profile::ElevationPoint {
                        s_m: p.s_m,
                        z_m: p.z_m,
                    })
                    .collect();
                profile::Profile::from_points(&pts)
                    .map(Some)
                    .map_err(|e| Invalid::new("route.elevation", e.to_string()))
            }
            (None, Some(gpx)) => profile::parse_gpx(gpx)
                .map(Some)
                .map_err(|e| Invalid::new("route.gpx", e.to_string())),
            (None, None) => Ok(None),
        }
    }
}

/// `POST /v1/reservations`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReservationRequest {
    /// The bike to reserve.
    pub bike_id: String,
    /// Operators reserve on behalf of a rider; riders omit it (or give their own id).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rider_id: Option<String>,
    /// Optional destination route.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub route: Option<Route>,
}

impl ReservationRequest {
    /// Check every field.
    pub fn validate(&self) -> Result<(), Invalid> {
        check::ident("bike_id", &self.bike_id)?;
        if let Some(r) = &self.rider_id {
            check::ident("rider_id", r)?;
        }
        if let Some(route) = &self.route {
            route.validate()?;
        }
        Ok(())
    }
}

/// The energy summary of a ride, as the bike measured it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RideEnergy {
    /// Net energy into the battery over the ride, Wh (negative: the ride drew charge).
    pub charged_wh: f64,
    /// Energy the motor gave the rider, Wh (≥ 0); on a series bike, the
    /// energy the battery gave the traction motor.
    pub assist_wh: f64,
}

/// `POST /v1/rentals/{id}/lock`: what the bike reports when it is locked.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LockReport {
    /// ψ_j of this ride (versioned, CS paper Eq. 15): required from a
    /// parallel bike, refused from a series bike (a chainless ride has no
    /// freewheel or pedal-torque data, so it says nothing of the parallel
    /// EMS's ψ). Absent, it is left out of the canonical form, so a parallel
    /// bike's report reads as it always did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub psi: Option<Profile>,
    /// SoC at lock, fraction.
    pub soc: f64,
    /// Ride duration measured by the bike, s.
    pub duration_s: f64,
    /// Ride distance, m.
    pub distance_m: f64,
    /// Lock position, WGS84.
    pub lat: f64,
    /// Lock position, WGS84.
    pub lon: f64,
    /// Ride end time by the bike's clock (RFC 3339).
    pub ended_at: DateTime<Utc>,
    /// Energy summary.
    pub energy: RideEnergy,
}

/// How far after fleetd's clock a lock report's `ended_at` may lie, s.
///
/// Why a bound at all: the fleet statistics window ends at the latest
/// bike-reported ride end (never the server clock, see `db/fleet.rs`), so a
/// single report from a bike whose clock reads years ahead moved the window
/// past every other ride and set every later set-point from the defaults.
/// Why a day: a bike's clock may run ahead of fleetd's (a simulator moves
/// fleetd's manual clock in steps), and a report up to a day ahead can shift
/// the seven-day window by a day at most, until fleetd's clock catches up.
pub const MAX_ENDED_AHEAD_S: i64 = 86_400;

impl LockReport {
    /// Check every field that does not depend on the bike's type (`ended_at`
    /// against fleetd's clock `now`; ψ, when given, through ems-core's own
    /// validation; the energies within the largest battery of `bikes`), before
    /// anything is read. [`LockReport::validate_for`] checks the rest once
    /// the bike's type is known.
    pub fn validate(&self, bikes: &Bikes, now: DateTime<Utc>) -> Result<(), Invalid> {
        if let Some(psi) = &self.psi {
            psi.validate().map_err(|e| {
                let mut i = Invalid::from(e);
                i.field = format!("psi.{}", i.field.trim_start_matches("profile."));
                i
            })?;
        }
        check::soc("soc", self.soc)?;
        check::range("duration_s", self.duration_s, 0.0, 86_400.0)?;
        check::range("distance_m", self.distance_m, 0.0, 500_000.0)?;
        check::position(self.lat, self.lon)?;
        let cap = bikes
            .capacity_wh(BikeType::Parallel)
            .max(bikes.capacity_wh(BikeType::Series));
        self.check_energy(cap)?;
        if self.ended_at > now + chrono::Duration::seconds(MAX_ENDED_AHEAD_S) {
            return Err(Invalid::new(
                "ended_at",
                format!(
                    "{} is more than {MAX_ENDED_AHEAD_S} s after fleetd's clock ({}): check the bike's clock",
                    self.ended_at.to_rfc3339(),
                    now.to_rfc3339()
                ),
            ));
        }
        Ok(())
    }

    /// Check what depends on the bike's type: ψ is required from a parallel
    /// bike and refused from a series one, and the energies lie within the
    /// bike's own battery ([`Bikes::capacity_wh`]: 160 Wh parallel, Q_b·v_oc(0.5)
    /// = 395 Wh series): |charged| ≤ E, 0 ≤ assist ≤ 20·E (regeneration
    /// recharges during the ride, so the motor may give more than one battery).
    pub fn validate_for(&self, kind: BikeType, bikes: &Bikes) -> Result<(), Invalid> {
        match (kind, &self.psi) {
            (BikeType::Parallel, None) => {
                return Err(Invalid::new(
                    "psi",
                    "a parallel bike reports the ride's ψ_j",
                ));
            }
            (BikeType::Series, Some(_)) => {
                return Err(Invalid::new(
                    "psi",
                    "a series-hybrid bike sends no ψ: a chainless ride has no freewheel or \
                     pedal-torque data, so it says nothing of the parallel EMS's profile",
                ));
            }
            _ => {}
        }
        self.check_energy(bikes.capacity_wh(kind))
    }

    fn check_energy(&self, cap_wh: f64) -> Result<(), Invalid> {
        check::range("energy.charged_wh", self.energy.charged_wh, -cap_wh, cap_wh)?;
        check::range(
            "energy.assist_wh",
            self.energy.assist_wh,
            0.0,
            20.0 * cap_wh,
        )?;
        Ok(())
    }

    /// The canonical JSON form a retry is compared with.
    pub fn canonical(&self) -> String {
        serde_json::to_string(self).expect("a lock report serialises")
    }
}

/// `POST /v1/bikes/{id}/reports`: an idle report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IdleReport {
    /// SoC, fraction.
    pub soc: f64,
    /// Position, WGS84.
    pub lat: f64,
    /// Position, WGS84.
    pub lon: f64,
    /// A fault code (the bike is disabled while it is set), or null when healthy.
    #[serde(default)]
    pub fault: Option<String>,
}

impl IdleReport {
    /// Check every field.
    pub fn validate(&self) -> Result<(), Invalid> {
        check::soc("soc", self.soc)?;
        check::position(self.lat, self.lon)?;
        if let Some(f) = &self.fault {
            check::ident("fault", f)?;
        }
        Ok(())
    }
}

/// Shared test fixtures.
#[cfg(test)]
pub(crate) mod tests_support {
    use ems_core::ems::profile::{PROFILE_VERSION, Profile};

    /// A plausible ψ.
    pub(crate) fn psi() -> Profile {
        Profile {
            version: PROFILE_VERSION,
            cruise_speed_mean_mps: 5.0,
            cruise_speed_var_m2ps2: 1.0,
            cruise_fraction: 0.5,
            cruise_efficiency: 1.3,
            alpha_start_w: 20.0,
            alpha_uphill_w: 10.0,
            beta_braking_w: -3.0,
            beta_downhill_w: -2.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::tests_support::psi;
    use super::*;

    fn report() -> LockReport {
        LockReport {
            psi: Some(psi()),
            soc: 0.61,
            duration_s: 1200.0,
            distance_m: 5000.0,
            lat: 45.0,
            lon: 9.0,
            ended_at: DateTime::parse_from_rfc3339("2026-01-01T00:20:00Z")
                .unwrap()
                .to_utc(),
            energy: RideEnergy {
                charged_wh: 2.3,
                assist_wh: 10.0,
            },
        }
    }

    #[test]
    fn state_machine_matches_the_design() {
        use RentalState::*;
        assert!(Reserved.can_become(Unlocking));
        assert!(Unlocking.can_become(Active));
        assert!(Active.can_become(Completed));
        assert!(LostContact.can_become(Completed));
        assert!(!Completed.can_become(Active));
        assert!(!Cancelled.can_become(Reserved));
        assert!(
            !Reserved.can_become(Active),
            "the bike must acknowledge the unlock first"
        );
        for s in RentalState::ALL {
            assert_eq!(RentalState::parse(s.as_str()), Some(s));
        }
    }

    #[test]
    fn lock_report_validation_names_the_field() {
        let bike = Bikes::new(ems_core::params::BikeParams::default());
        let now = report().ended_at;
        report().validate(&bike, now).unwrap();
        let mut r = report();
        r.soc = 1.2;
        assert_eq!(r.validate(&bike, now).unwrap_err().field, "soc");
        let mut r = report();
        r.duration_s = -1.0;
        assert_eq!(r.validate(&bike, now).unwrap_err().field, "duration_s");
        let mut r = report();
        r.psi.as_mut().unwrap().version = 9;
        assert_eq!(r.validate(&bike, now).unwrap_err().field, "psi.version");
        let mut r = report();
        r.psi.as_mut().unwrap().cruise_fraction = f64::NAN;
        assert!(r.validate(&bike, now).is_err());
        let mut r = report();
        r.ended_at = now + chrono::Duration::seconds(MAX_ENDED_AHEAD_S);
        r.validate(&bike, now).unwrap();
        r.ended_at += chrono::Duration::milliseconds(1);
        assert_eq!(r.validate(&bike, now).unwrap_err().field, "ended_at");
    }

    #[test]
    fn psi_is_required_from_a_parallel_bike_and_refused_from_a_series_one() {
        let bikes = Bikes::new(ems_core::params::BikeParams::default());
        let now = report().ended_at;
        report().validate_for(BikeType::Parallel, &bikes).unwrap();
        let e = report().validate_for(BikeType::Series, &bikes).unwrap_err();
        assert_eq!(e.field, "psi");
        let mut r = report();
        r.psi = None;
        r.validate(&bikes, now).unwrap();
        r.validate_for(BikeType::Series, &bikes).unwrap();
        assert_eq!(
            r.validate_for(BikeType::Parallel, &bikes)
                .unwrap_err()
                .field,
            "psi"
        );
        // 300 Wh drawn: beyond the parallel battery, within the series one.
        r.energy.charged_wh = -300.0;
        r.validate(&bikes, now).unwrap();
        r.validate_for(BikeType::Series, &bikes).unwrap();
        r.psi = Some(psi());
        assert_eq!(
            r.validate_for(BikeType::Parallel, &bikes)
                .unwrap_err()
                .field,
            "energy.charged_wh"
        );
        // The canonical form of a report without ψ has no `psi` member.
        r.psi = None;
        assert!(!r.canonical().contains("psi"));
    }

    #[test]
    fn canonical_form_is_stable() {
        assert_eq!(report().canonical(), report().canonical());
        let mut r = report();
        r.soc = 0.62;
        assert_ne!(report().canonical(), r.canonical());
    }

    #[test]
    fn routes_are_checked() {
        let ok = Route {
            distance_m: 3000.0,
            expected_duration_s: 600.0,
            elevation: Some(vec![
                ElevationPoint {
                    s_m: 0.0,
                    z_m: 100.0,
                },
                ElevationPoint {
                    s_m: 3000.0,
                    z_m: 130.0,
                },
            ]),
            gpx: None,
        };
        ok.validate().unwrap();
        let mut bad = ok.clone();
        bad.elevation.as_mut().unwrap()[1].s_m = 0.0;
        assert!(bad.validate().is_err());
        let mut bad = ok.clone();
        bad.distance_m = f64::INFINITY;
        assert!(bad.validate().is_err());
        let mut both = ok.clone();
        both.gpx = Some("<gpx></gpx>".into());
        assert!(both.validate().is_err());
        // GPX is parsed by ems-core's reader: no points, or points without elevation, are refused.
        let mut gpx = ok;
        gpx.elevation = None;
        gpx.gpx = Some("<gpx><trk><trkseg></trkseg></trk></gpx>".into());
        assert_eq!(gpx.validate().unwrap_err().field, "route.gpx");
        gpx.gpx = Some(
            r#"<gpx><trk><trkseg><trkpt lat="45.0" lon="7.0"></trkpt><trkpt lat="45.01" lon="7.0"></trkpt></trkseg></trk></gpx>"#
                .into(),
        );
        assert_eq!(gpx.validate().unwrap_err().field, "route.gpx");
        gpx.gpx = Some(GOOD_GPX.into());
        // 3 km stated on a 1.1 km track: the terrain past its end is unknown.
        assert_eq!(gpx.validate().unwrap_err().field, "route.distance_m");
        gpx.distance_m = 1150.0;
        gpx.validate().unwrap();
        assert!(gpx.profile().unwrap().unwrap().length_m() > 1000.0);
    }

    /// A 1.1 km track north with elevations.
    const GOOD_GPX: &str = r#"<?xml version="1.0"?><gpx version="1.1" creator="t"><trk><trkseg>
<trkpt lat="45.000" lon="7.0"><ele>200</ele></trkpt>
<trkpt lat="45.005" lon="7.0"><ele>210</ele></trkpt>
<trkpt lat="45.010" lon="7.0"><ele>215</ele></trkpt>
</trkseg></trk></gpx>"#;
}
