//! The rider's energy profile ψ (CS paper, Eq. 15) and its update (Eq. 17).
//!
//! ψ is what a bike sends to the fleet service when it is locked and what the
//! service hands back at the next reservation, so its serde form is stable and
//! versioned: `{"version": 1, "cruise_speed_mean_mps": .., ...}`, every value
//! by name and in SI units.

use crate::ems::assist::Manoeuvre;
use crate::error::{ParamError, check_range};
use crate::rider::RiderType;
use serde::{Deserialize, Serialize};

/// Version of the serialised form of [`Profile`]. Bump on any change of meaning.
pub const PROFILE_VERSION: u32 = 1;

/// Weight γ of the old profile in the EMA of Eq. (17) (CS paper: γ = 2/3).
pub const PROFILE_GAMMA: f64 = 2.0 / 3.0;

/// The shortest ride whose ψ_j is learnt from, s.
///
/// The paper is silent on short rides. ψ_j's entries are time fractions and
/// per-unit powers averaged over the ride (Eq. 15); in a few seconds one start
/// or one stop is the whole ride, and a ride with no cruise has a mean cruise
/// speed of 0. With γ = 2/3 a single such ride (a rider who unlocks and locks
/// again, a lock that never opened) would move the rider's ψ a third of the
/// way to it. Half a minute holds a start (5–10 s) and some riding; shorter
/// rides leave ψ as it was, on the bike ([`ProfileAccumulator::profile`] is
/// `None`) and in the fleet service. Every ride of the experiments and of the
/// fleet simulation is minutes long, so none of their numbers moves.
pub const MIN_PROFILED_RIDE_S: f64 = 30.0;

/// ψ = [v̄_cruise, σ²_cruise, ρ_cruise, η̄*, α₂, α₃, β_braking, β_downhill] (Eq. 15).
///
/// Sign conventions (DESIGN.md): battery power is positive when discharging;
/// α₂, α₃ > 0 (more assistance draws more); β terms are ≤ 0 (regeneration);
/// η̄* is the cruise-regeneration ratio of mechanical to battery energy (> 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    /// Serialisation version; must equal [`PROFILE_VERSION`].
    pub version: u32,
    /// Mean speed while cruising v̄_cruise, m/s.
    pub cruise_speed_mean_mps: f64,
    /// Variance of the cruise speed σ²_cruise, m²/s².
    pub cruise_speed_var_m2ps2: f64,
    /// Fraction of ride time spent cruising ρ_cruise (0..1).
    pub cruise_fraction: f64,
    /// Mean generalised efficiency η̄* in cruise regeneration (mechanical / battery energy, ≥ 1).
    pub cruise_efficiency: f64,
    /// α₂: average battery power per unit of start-assistance scale u₂, W.
    pub alpha_start_w: f64,
    /// α₃: average battery power per unit of uphill-compensation scale u₃, W.
    pub alpha_uphill_w: f64,
    /// β_braking: average battery power of the braking manoeuvre, W (≤ 0).
    pub beta_braking_w: f64,
    /// β_downhill: average battery power of the downhill manoeuvre, W (≤ 0).
    pub beta_downhill_w: f64,
}

impl Profile {
    /// Check every entry: finite and inside its physical range.
    pub fn validate(&self) -> Result<(), ParamError> {
        if self.version != PROFILE_VERSION {
            return Err(ParamError::Inconsistent {
                field: "profile.version",
                reason: "unsupported profile version",
            });
        }
        check_range(
            "profile.cruise_speed_mean_mps",
            self.cruise_speed_mean_mps,
            0.0,
            20.0,
        )?;
        check_range(
            "profile.cruise_speed_var_m2ps2",
            self.cruise_speed_var_m2ps2,
            0.0,
            100.0,
        )?;
        check_range("profile.cruise_fraction", self.cruise_fraction, 0.0, 1.0)?;
        check_range(
            "profile.cruise_efficiency",
            self.cruise_efficiency,
            1.0,
            20.0,
        )?;
        check_range("profile.alpha_start_w", self.alpha_start_w, 0.0, 1000.0)?;
        check_range("profile.alpha_uphill_w", self.alpha_uphill_w, 0.0, 1000.0)?;
        check_range("profile.beta_braking_w", self.beta_braking_w, -1000.0, 0.0)?;
        check_range(
            "profile.beta_downhill_w",
            self.beta_downhill_w,
            -1000.0,
            0.0,
        )
    }

    /// The EMA of Eq. (17): ψ(k+1) = γ·ψ(k) + (1 − γ)·ψ_j.
    ///
    /// The paper prints ψ(k+1) on both sides; the filter is meant on the old
    /// profile ψ(k). The variance is blended as a variance, not averaged as a
    /// raw number: we blend the second moments so the mixture stays consistent.
    pub fn ema_update(&self, ride: &Profile, gamma: f64) -> Profile {
        let g = gamma;
        let h = 1.0 - gamma;
        let mean = g * self.cruise_speed_mean_mps + h * ride.cruise_speed_mean_mps;
        let m2_old =
            self.cruise_speed_var_m2ps2 + self.cruise_speed_mean_mps * self.cruise_speed_mean_mps;
        let m2_new =
            ride.cruise_speed_var_m2ps2 + ride.cruise_speed_mean_mps * ride.cruise_speed_mean_mps;
        let var = (g * m2_old + h * m2_new - mean * mean).max(0.0);
        Profile {
            version: PROFILE_VERSION,
            cruise_speed_mean_mps: mean,
            cruise_speed_var_m2ps2: var,
            cruise_fraction: g * self.cruise_fraction + h * ride.cruise_fraction,
            cruise_efficiency: g * self.cruise_efficiency + h * ride.cruise_efficiency,
            alpha_start_w: g * self.alpha_start_w + h * ride.alpha_start_w,
            alpha_uphill_w: g * self.alpha_uphill_w + h * ride.alpha_uphill_w,
            beta_braking_w: g * self.beta_braking_w + h * ride.beta_braking_w,
            beta_downhill_w: g * self.beta_downhill_w + h * ride.beta_downhill_w,
        }
    }
}

impl Profile {
    /// The neutral starting profile: a physically plausible ride of no particular
    /// rider (cruise 16 km/h ± 1.2 m/s half the time, η̄* = 1.4, modest start and
    /// uphill sensitivities, small braking harvest). The `rentals` experiment starts
    /// every rider here; [`Profile::default_for`] is what profiling makes of it.
    pub const fn neutral() -> Self {
        Self {
            version: PROFILE_VERSION,
            cruise_speed_mean_mps: 4.5,
            cruise_speed_var_m2ps2: 1.5,
            cruise_fraction: 0.5,
            cruise_efficiency: DEFAULT_CRUISE_EFFICIENCY,
            alpha_start_w: 10.0,
            alpha_uphill_w: 5.0,
            beta_braking_w: -2.0,
            beta_downhill_w: -0.5,
        }
    }

    /// The default profile of a new rider of type `rider`.
    ///
    /// Derived from simulated rides, reproducibly: `fleet-sim ems-profiles
    /// --rides 20 --seed 1 --json` lets each rider type ride 20 generated
    /// 20-minute trips on the EMS, starting from [`Profile::neutral`] and
    /// updating the profile after every ride with the EMA of Eq. (17), as
    /// fleetd does for a real rider; the values below are its output (rounded
    /// to 4 significant digits). Re-derive them when the plant, rider, trip
    /// or EMS models change.
    pub fn default_for(rider: RiderType) -> Self {
        let (v, var, rho, eta, a2, a3, bb, bd) = match rider {
            RiderType::Sedentary => (4.021, 0.4275, 0.5838, 1.493, 3.935, 20.87, -1.569, -5.39),
            RiderType::Fit => (5.006, 0.7157, 0.6054, 1.677, 3.723, 6.344, -2.858, -7.486),
            RiderType::Athletic => (5.935, 1.264, 0.6477, 1.816, 3.082, 9.685, -3.51, -5.739),
        };
        Self {
            version: PROFILE_VERSION,
            cruise_speed_mean_mps: v,
            cruise_speed_var_m2ps2: var,
            cruise_fraction: rho,
            cruise_efficiency: eta,
            alpha_start_w: a2,
            alpha_uphill_w: a3,
            beta_braking_w: bb,
            beta_downhill_w: bd,
        }
    }
}

/// One control step as the profiler sees it (what the bike measured and commanded).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ProfileSample {
    /// Manoeuvre of the step.
    pub manoeuvre: Manoeuvre,
    /// Wheel speed, m/s.
    pub speed_mps: f64,
    /// Measured battery power, W (positive discharging, loads included).
    pub battery_power_w: f64,
    /// Motor current commanded, A (positive assists).
    pub command_current_a: f64,
    /// The control vector in force, [u1, u2, u3, u4 (m/s)].
    pub u: [f64; 4],
}

/// Running sums from which ψ_j (Eq. 15) of one ride is computed: fixed size,
/// no allocation, so the bike computes ψ_j on the fly and sends it at lock.
///
/// How each entry is estimated (DESIGN.md: "α2, α3 and the β terms are best
/// computed from measured battery power over the ride"), with E_i the battery
/// energy of manoeuvre i net of the riding load (∫(P_batt − P_load)dt over the
/// steps classified i) and t_ride the ride time:
/// - v̄_cruise, σ²_cruise: time-weighted mean and variance of the speed in cruise;
/// - ρ_cruise = t_cruise/t_ride;
/// - η̄* = (mechanical energy regenerated in cruise, −∫k_e I ω dt over steps with
///   I < 0) / (battery energy gained in those steps); defaults to
///   [`DEFAULT_CRUISE_EFFICIENCY`] if the ride harvested less than 1 J in cruise;
/// - α2 = E_start/(t_ride·ū2), ū2 the time-average of u2 over the start steps
///   (Eq. 12 is linear in u2, so this is the power per unit of u2), likewise
///   α3 with u3 over the uphill steps; clamped at ≥ 0;
/// - β_braking = E_braking/t_ride, β_downhill = E_downhill/t_ride; clamped at ≤ 0.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ProfileAccumulator {
    /// Riding load subtracted from the measured battery power, W.
    pub load_w: f64,
    /// Motor constant k_e, N·m/A (mechanical power k_e·I·ω).
    pub torque_constant_nm_per_a: f64,
    /// Wheel radius, m.
    pub wheel_radius_m: f64,
    /// Total time, s.
    pub time_s: f64,
    /// Time per manoeuvre, s (index [`Manoeuvre::index`]).
    pub time_by_manoeuvre_s: [f64; 6],
    /// Battery energy net of the load per manoeuvre, J.
    pub battery_energy_j: [f64; 6],
    /// Motor mechanical energy per manoeuvre, J (positive assisting).
    pub mech_energy_j: [f64; 6],
    /// ∫u2 dt over start steps and ∫u3 dt over uphill steps, s.
    pub u_time_integral_s: [f64; 2],
    /// ∫v dt and ∫v² dt in cruise.
    pub cruise_speed_moments: [f64; 2],
    /// Mechanical and battery energy of cruise regeneration, J (both ≥ 0).
    pub cruise_regen_j: [f64; 2],
}

/// η̄* used when a ride gives no cruise regeneration to measure it from
/// (a typical value of the loss model near 15–20 km/h and 1–2 A).
pub const DEFAULT_CRUISE_EFFICIENCY: f64 = 1.4;

impl ProfileAccumulator {
    /// An empty accumulator for a bike with riding load `load_w`, motor constant and wheel radius.
    pub fn new(load_w: f64, torque_constant_nm_per_a: f64, wheel_radius_m: f64) -> Self {
        Self {
            load_w,
            torque_constant_nm_per_a,
            wheel_radius_m,
            ..Default::default()
        }
    }

    /// Add one step of `dt_s` seconds. Non-finite samples are skipped.
    pub fn add(&mut self, s: &ProfileSample, dt_s: f64) {
        let usable = dt_s.is_finite()
            && dt_s > 0.0
            && s.speed_mps.is_finite()
            && s.battery_power_w.is_finite()
            && s.command_current_a.is_finite();
        if !usable {
            return;
        }
        let i = s.manoeuvre.index();
        self.time_s += dt_s;
        self.time_by_manoeuvre_s[i] += dt_s;
        let e_batt = (s.battery_power_w - self.load_w) * dt_s;
        let omega = s.speed_mps / self.wheel_radius_m;
        let e_mech = self.torque_constant_nm_per_a * s.command_current_a * omega * dt_s;
        self.battery_energy_j[i] += e_batt;
        self.mech_energy_j[i] += e_mech;
        match s.manoeuvre {
            Manoeuvre::Start => self.u_time_integral_s[0] += s.u[1] * dt_s,
            Manoeuvre::Uphill => self.u_time_integral_s[1] += s.u[2] * dt_s,
            Manoeuvre::Cruise => {
                self.cruise_speed_moments[0] += s.speed_mps * dt_s;
                self.cruise_speed_moments[1] += s.speed_mps * s.speed_mps * dt_s;
                if s.command_current_a < 0.0 {
                    self.cruise_regen_j[0] += -e_mech;
                    self.cruise_regen_j[1] += -e_batt;
                }
            }
            _ => {}
        }
    }

    /// ψ_j of the ride so far; `None` for a ride shorter than
    /// [`MIN_PROFILED_RIDE_S`] (the rider's ψ then stays as it was).
    pub fn profile(&self) -> Option<Profile> {
        if self.time_s.is_nan() || self.time_s < MIN_PROFILED_RIDE_S {
            return None;
        }
        let t = self.time_s;
        let tc = self.time_by_manoeuvre_s[Manoeuvre::Cruise.index()];
        let (mean, var) = if tc > 0.0 {
            let m = self.cruise_speed_moments[0] / tc;
            (m, (self.cruise_speed_moments[1] / tc - m * m).max(0.0))
        } else {
            (0.0, 0.0)
        };
        let eta = if self.cruise_regen_j[1] > 1.0 && self.cruise_regen_j[0] > 0.0 {
            (self.cruise_regen_j[0] / self.cruise_regen_j[1]).clamp(1.0, 20.0)
        } else {
            DEFAULT_CRUISE_EFFICIENCY
        };
        let per_unit = |e_j: f64, t_i: f64, u_int: f64| -> f64 {
            if t_i <= 0.0 {
                return 0.0;
            }
            let u_mean = u_int / t_i;
            let a = if u_mean > 1e-3 {
                e_j / (t * u_mean)
            } else {
                0.0
            };
            a.clamp(0.0, 1000.0)
        };
        let ts = self.time_by_manoeuvre_s[Manoeuvre::Start.index()];
        let tu = self.time_by_manoeuvre_s[Manoeuvre::Uphill.index()];
        Some(Profile {
            version: PROFILE_VERSION,
            cruise_speed_mean_mps: mean.clamp(0.0, 20.0),
            cruise_speed_var_m2ps2: var.min(100.0),
            cruise_fraction: (tc / t).clamp(0.0, 1.0),
            cruise_efficiency: eta,
            alpha_start_w: per_unit(
                self.battery_energy_j[Manoeuvre::Start.index()],
                ts,
                self.u_time_integral_s[0],
            ),
            alpha_uphill_w: per_unit(
                self.battery_energy_j[Manoeuvre::Uphill.index()],
                tu,
                self.u_time_integral_s[1],
            ),
            beta_braking_w: (self.battery_energy_j[Manoeuvre::Braking.index()] / t)
                .clamp(-1000.0, 0.0),
            beta_downhill_w: (self.battery_energy_j[Manoeuvre::Downhill.index()] / t)
                .clamp(-1000.0, 0.0),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(mean: f64, var: f64) -> Profile {
        Profile {
            version: PROFILE_VERSION,
            cruise_speed_mean_mps: mean,
            cruise_speed_var_m2ps2: var,
            cruise_fraction: 0.5,
            cruise_efficiency: 1.25,
            alpha_start_w: 10.0,
            alpha_uphill_w: 5.0,
            beta_braking_w: -2.0,
            beta_downhill_w: -1.0,
        }
    }

    #[test]
    fn ema_weights_old_profile_by_gamma() {
        let old = sample(5.0, 1.0);
        let mut ride = sample(5.0, 1.0);
        ride.alpha_start_w = 40.0;
        let new = old.ema_update(&ride, PROFILE_GAMMA);
        assert!((new.alpha_start_w - 20.0).abs() < 1e-12);
        // Same speed statistics in and out: the mixture keeps them.
        assert!((new.cruise_speed_mean_mps - 5.0).abs() < 1e-12);
        assert!((new.cruise_speed_var_m2ps2 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn ema_variance_includes_the_spread_of_means() {
        let new = sample(4.0, 0.0).ema_update(&sample(7.0, 0.0), 0.5);
        assert!((new.cruise_speed_mean_mps - 5.5).abs() < 1e-12);
        assert!((new.cruise_speed_var_m2ps2 - 2.25).abs() < 1e-12);
    }

    #[test]
    fn default_profiles_are_valid() {
        for t in RiderType::ALL {
            Profile::default_for(t).validate().unwrap();
        }
        Profile::neutral().validate().unwrap();
    }

    #[test]
    fn rejects_wrong_version_and_nan() {
        let mut p = sample(5.0, 1.0);
        p.version = 2;
        assert!(p.validate().is_err());
        let mut p = sample(5.0, 1.0);
        p.cruise_fraction = f64::NAN;
        assert!(p.validate().is_err());
        sample(5.0, 1.0).validate().unwrap();
    }
}
