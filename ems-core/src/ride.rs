//! One ride simulated end to end: trip generator → cyclist → plant, with a
//! motor controller in the loop (the muscular bike, the EMS, ...).
//!
//! The loop, once per step of `1/rate_hz` seconds:
//! 1. the trip sampler gives the speed reference and the road slope;
//! 2. the controller reads the bike's sensors and commands a motor current;
//! 3. the cyclist pedals or brakes, feeling the motor torque of the last step;
//! 4. the plant applies limits, splits braking, integrates and counts energy.
//!
//! The ride ends when the trip is over (final braking included) and the bike
//! stands still. The summary holds the quantities of the `fleet-sim ride`
//! contract; an observer callback sees every step (time series, profiling).
//! Nothing here allocates.

use crate::controller::{MotorCommand, MotorController, Sensors};
use crate::error::{ParamError, check_range};
use crate::fatigue::xi_integrand;
use crate::params::BikeParams;
use crate::plant::{DEFAULT_RATE_HZ, Plant, PlantInput, PlantOutput};
use crate::rider::{Cyclist, CyclistInput, CyclistOutput, RiderParams, RiderType, RunningStats};
use crate::trip::{TripConfig, TripSample, TripSampler};
use serde::{Deserialize, Serialize};

/// Extra time allowed after the trip's end for the bike to come to rest, s.
const SETTLE_LIMIT_S: f64 = 120.0;

/// Everything that defines one simulated ride.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RideConfig {
    /// The trip (rider type, duration, seed, style).
    pub trip: TripConfig,
    /// The cyclist's parameters (defaults from the rider type).
    pub rider: RiderParams,
    /// The bike.
    pub bike: BikeParams,
    /// SoC at unlock.
    pub soc_start: f64,
    /// Simulation rate, Hz.
    pub rate_hz: f64,
}

impl RideConfig {
    /// The defaults for a rider type, duration and seed: the fleet bike at SoC
    /// 0.6, simulated at 100 Hz.
    pub fn new(rider: RiderType, duration_s: f64, seed: u64) -> Self {
        Self {
            trip: TripConfig::new(rider, duration_s, seed),
            rider: RiderParams::for_type(rider),
            bike: BikeParams::default(),
            soc_start: 0.6,
            rate_hz: DEFAULT_RATE_HZ,
        }
    }

    /// Validate every part; errors name the field.
    pub fn validate(&self) -> Result<(), ParamError> {
        self.trip.validate()?;
        self.rider.validate()?;
        self.bike.validate()?;
        check_range("ride.soc_start", self.soc_start, 0.0, 1.0)?;
        check_range("ride.rate_hz", self.rate_hz, 1.0, 10_000.0)
    }
}

/// One step of the ride, as the observer sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RideStep {
    /// Time since unlock, s.
    pub t_s: f64,
    /// Step length, s.
    pub dt_s: f64,
    /// The trip's sample (reference speed, slope, primitive).
    pub trip: TripSample,
    /// What the sensors read before the step (what the controller saw).
    pub sensors: Sensors,
    /// The controller's command.
    pub command: MotorCommand,
    /// What the rider did.
    pub rider: CyclistOutput,
    /// What the plant did.
    pub plant: PlantOutput,
}

/// Totals of one ride (the `fleet-sim ride` contract).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RideSummary {
    /// Simulated time actually ridden, final braking included, s.
    pub duration_s: f64,
    /// Distance, m.
    pub distance_m: f64,
    /// Distance/duration, stops included, km/h.
    pub mean_speed_kmh: f64,
    /// ∫ max(T_c, 0)·ω dt at the wheel, J.
    pub pedal_energy_j: f64,
    /// Energy drawn from the battery, loads included, J (negative: the ride charged it).
    pub battery_energy_j: f64,
    /// Mechanical energy the motor gave at the wheel (assistance), J (≥ 0).
    pub motor_assist_energy_j: f64,
    /// Mechanical energy the motor took at the wheel (regeneration), J (≥ 0).
    pub motor_regen_energy_j: f64,
    /// Energy dissipated in the friction brake, J (≥ 0).
    pub friction_brake_energy_j: f64,
    /// SoC at unlock.
    pub soc_start: f64,
    /// SoC at lock.
    pub soc_end: f64,
    /// Lowest SoC of the ride, at any plant step, unlock and lock included.
    ///
    /// A climb can drain the battery below both ends of a ride that a later
    /// descent charges back, and what a fleet must know (did a bike run
    /// empty, how low did it go) is about the battery during the ride, not
    /// its value at the two ends. It is kept here, at the plant rate, so that
    /// every caller (bike-agent, fleet-sim) reads the same number instead of
    /// sampling it again from outside the loop.
    pub soc_min: f64,
    /// ξ of CS Eq. (4) with SoF as printed in Eq. (1).
    pub sof_index: f64,
    /// ξ with the consistent SoF (MVC_ω in numerator and denominator).
    pub sof_index_consistent: f64,
    /// Variance of the crank torque over the whole ride, zeros included, N²·m².
    pub torque_variance: f64,
    /// RMS of the speed-tracking error (reference − speed), m/s.
    pub speed_error_rms_mps: f64,
    /// Integration steps.
    pub steps: u64,
    /// Steps in which a motor limit acted.
    pub motor_limited_steps: u64,
    /// Steps in which the battery was empty or full.
    pub battery_saturated_steps: u64,
}

/// What the rider is asked to follow during one step: the trip's speed
/// reference, its derivative (the rider's feed-forward) and the road slope.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reference {
    /// Speed the rider wants, m/s.
    pub speed_mps: f64,
    /// Its rate of change, m/s².
    pub accel_mps2: f64,
    /// Road slope, rad (positive uphill).
    pub slope_rad: f64,
}

/// One step of a rider on a bike: the cyclist answers the reference with the
/// speed and motor torque of the step before (what a rider feels), then the
/// plant integrates pedals, brake, motor current and slope over `dt`.
///
/// This coupling is the whole ride model between the trip and the
/// controller; [`RideSim`] and every hand-made scenario (a stop, a cruise at
/// a set speed) go through it, so none of them wires rider and plant its own
/// way.
#[inline]
pub fn ride_step(
    rider: &mut Cyclist,
    plant: &mut Plant,
    reference: Reference,
    command: MotorCommand,
    dt: f64,
) -> (CyclistOutput, PlantOutput) {
    let rider_out = rider.step(
        &CyclistInput {
            speed_ref_mps: reference.speed_mps,
            accel_ref_mps2: reference.accel_mps2,
            slope_rad: reference.slope_rad,
            speed_mps: plant.speed_mps(),
            motor_torque_nm: plant.last().motor_torque_nm,
        },
        &plant.vehicle,
        dt,
    );
    let out = plant.step(
        &PlantInput {
            pedal_torque_nm: rider_out.pedal_torque_nm,
            brake_demand_nm: rider_out.brake_demand_nm,
            motor_current_a: command.current_a,
            slope_rad: reference.slope_rad,
            cadence_rpm: rider_out.cadence_rpm,
            riding: true,
        },
        dt,
    );
    (rider_out, out)
}

/// Simulate one ride with `controller` on the motor; `observer` sees every step.
pub fn simulate_ride<C, F>(
    cfg: &RideConfig,
    controller: &mut C,
    mut observer: F,
) -> Result<RideSummary, ParamError>
where
    C: MotorController + ?Sized,
    F: FnMut(&RideStep),
{
    let mut sim = RideSim::new(cfg)?;
    let dt = sim.dt_s();
    while !sim.is_finished() {
        let command = controller.step(&sim.sensors(), dt);
        if let Some(step) = sim.step(command) {
            observer(&step);
        }
    }
    Ok(sim.summary())
}

/// A ride advanced one step at a time by its caller, who owns the motor
/// controller (the bike agent's runtime reads [`RideSim::sensors`], runs its
/// EMS and hands the command to [`RideSim::step`]). [`simulate_ride`] is the
/// same loop with the controller inside.
#[derive(Debug, Clone)]
pub struct RideSim {
    cfg: RideConfig,
    dt_s: f64,
    trip: TripSampler,
    rider: Cyclist,
    plant: Plant,
    /// The reference at the start of each step; the step's feed-forward is
    /// the profile's increment over the step, which is exact for the
    /// zero-order hold and keeps 10 Hz and 100 Hz runs consistent.
    sample: TripSample,
    sum: RideSummary,
    torque: RunningStats,
    speed_err: RunningStats,
    xi: f64,
    xi_c: f64,
    settle_s: f64,
    max_steps: u64,
    finished: bool,
}

impl RideSim {
    /// A ride at rest at its start (validated configuration).
    pub fn new(cfg: &RideConfig) -> Result<Self, ParamError> {
        cfg.validate()?;
        let trip = TripSampler::new(&cfg.trip)?;
        let sample = TripSample {
            primitive: Some(trip.segment().primitive),
            ..TripSample::default()
        };
        Ok(Self {
            cfg: *cfg,
            dt_s: 1.0 / cfg.rate_hz,
            trip,
            rider: Cyclist::new(cfg.rider)?,
            plant: Plant::new(cfg.bike, cfg.soc_start)?,
            sample,
            sum: RideSummary {
                soc_start: cfg.soc_start,
                soc_min: cfg.soc_start,
                ..RideSummary::default()
            },
            torque: RunningStats::default(),
            speed_err: RunningStats::default(),
            xi: 0.0,
            xi_c: 0.0,
            settle_s: 0.0,
            max_steps: ((cfg.trip.duration_s * 2.0 + 3600.0) * cfg.rate_hz) as u64,
            finished: false,
        })
    }

    /// The step length, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// What the bike's sensors read now.
    pub fn sensors(&self) -> Sensors {
        self.plant.sensors()
    }

    /// The plant (speed, battery, last output).
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// Time since unlock, s.
    pub fn t_s(&self) -> f64 {
        self.sum.steps as f64 * self.dt_s
    }

    /// Whether the ride is over (trip done and the bike at rest).
    pub fn is_finished(&self) -> bool {
        self.finished
    }

    /// Advance one step with the controller's `command`; `None` once finished.
    pub fn step(&mut self, command: MotorCommand) -> Option<RideStep> {
        if self.finished {
            return None;
        }
        let dt = self.dt_s;
        let next = self.trip.advance(dt);
        let sample = self.sample;
        let accel_ff = (next.profile_mps - sample.profile_mps) / dt;
        let sensors = self.plant.sensors();
        let (rider_out, out) = ride_step(
            &mut self.rider,
            &mut self.plant,
            Reference {
                speed_mps: sample.speed_ref_mps,
                accel_mps2: accel_ff,
                slope_rad: sample.slope_rad,
            },
            command,
            dt,
        );
        let sum = &mut self.sum;
        sum.steps += 1;
        let t = sum.steps as f64 * dt;

        let omega = out.distance_m / dt / self.cfg.bike.vehicle.wheel_radius_m;
        sum.distance_m += out.distance_m;
        sum.pedal_energy_j += out.pedal_torque_nm.max(0.0) * omega * dt;
        sum.battery_energy_j += out.battery_power_w * dt;
        let p_motor = out.motor_torque_nm * omega;
        if p_motor > 0.0 {
            sum.motor_assist_energy_j += p_motor * dt;
        } else {
            sum.motor_regen_energy_j -= p_motor * dt;
        }
        sum.friction_brake_energy_j -= out.friction_brake_nm * omega * dt;
        if out.flags.motor.any() {
            sum.motor_limited_steps += 1;
        }
        if out.flags.battery_empty || out.flags.battery_full {
            sum.battery_saturated_steps += 1;
        }
        sum.soc_min = sum.soc_min.min(self.plant.soc());
        self.torque.push(rider_out.crank_torque_nm);
        self.speed_err.push(sample.speed_ref_mps - out.speed_mps);
        self.xi += xi_integrand(rider_out.fatigue.sof) * dt;
        self.xi_c += xi_integrand(rider_out.fatigue.sof_consistent) * dt;

        self.sample = next;
        if next.finished {
            self.settle_s += dt;
            if out.speed_mps <= 0.0 || self.settle_s > SETTLE_LIMIT_S {
                self.finished = true;
            }
        }
        if sum.steps >= self.max_steps {
            self.finished = true;
        }
        Some(RideStep {
            t_s: t,
            dt_s: dt,
            trip: sample,
            sensors,
            command,
            rider: rider_out,
            plant: out,
        })
    }

    /// The totals so far (final once [`Self::is_finished`]).
    pub fn summary(&self) -> RideSummary {
        let mut sum = self.sum;
        let t = self.t_s();
        sum.duration_s = t;
        sum.mean_speed_kmh = if t > 0.0 {
            sum.distance_m / t * 3.6
        } else {
            0.0
        };
        sum.soc_end = self.plant.soc();
        sum.sof_index = if t > 0.0 { self.xi / t } else { 0.0 };
        sum.sof_index_consistent = if t > 0.0 { self.xi_c / t } else { 0.0 };
        sum.torque_variance = self.torque.variance();
        sum.speed_error_rms_mps = self.speed_err.rms();
        sum
    }
}

#[cfg(all(test, feature = "std"))]
mod tests {
    use super::*;
    use crate::controller::NoAssist;

    fn ride(rider: RiderType, seed: u64, rate_hz: f64) -> RideSummary {
        let mut cfg = RideConfig::new(rider, 1200.0, seed);
        cfg.rate_hz = rate_hz;
        simulate_ride(&cfg, &mut NoAssist, |_| {}).unwrap()
    }

    #[test]
    fn muscular_ride_drains_only_the_loads() {
        let s = ride(RiderType::Fit, 7, 100.0);
        // 2.5 W over the ride, nothing else.
        assert!(
            (s.battery_energy_j - 2.5 * s.duration_s).abs() < 1e-6 * s.duration_s,
            "{s:?}"
        );
        assert!(s.duration_s >= 1200.0);
        assert!(s.distance_m > 2000.0, "{s:?}");
        assert!(s.pedal_energy_j > 0.0);
        assert_eq!(s.motor_assist_energy_j, 0.0);
    }

    /// Energy balance at the wheel: pedal energy = losses + brake + ΔE_potential
    /// (kinetic energy is zero at both ends).
    #[test]
    fn pedal_energy_balances_the_resistances_and_brakes() {
        let cfg = RideConfig::new(RiderType::Fit, 600.0, 11);
        let veh = crate::vehicle::Vehicle {
            params: cfg.bike.vehicle,
        };
        let (mut resist_j, mut potential_j) = (0.0, 0.0);
        let s = simulate_ride(&cfg, &mut NoAssist, |st| {
            let v = st.plant.distance_m / st.dt_s;
            resist_j += veh.resistive_force_n(v, st.trip.slope_rad) * v * st.dt_s;
            potential_j += cfg.bike.vehicle.mass_kg
                * crate::math::G_MPS2
                * libm::sin(st.trip.slope_rad)
                * v
                * st.dt_s;
        })
        .unwrap();
        let balance = s.pedal_energy_j - resist_j - s.friction_brake_energy_j - potential_j;
        assert!(
            balance.abs() < 0.01 * s.pedal_energy_j,
            "imbalance {balance} J of {}",
            s.pedal_energy_j
        );
    }

    #[test]
    fn cyclist_tracks_the_reference_with_a_small_rms_error() {
        // Documented: the RMS speed error is below 0.5 m/s (1.8 km/h) for
        // every rider type; it comes from start peaks and power-limited climbs.
        for rider in RiderType::ALL {
            let s = ride(rider, 3, 100.0);
            assert!(
                s.speed_error_rms_mps < 0.5,
                "{rider:?}: {}",
                s.speed_error_rms_mps
            );
        }
    }

    /// Full assistance for the first half, regeneration for the second: the
    /// battery dips below both ends of the ride and `soc_min` sees the dip.
    #[test]
    fn soc_min_sees_a_dip_inside_the_ride() {
        struct DipThenRecover(f64);
        impl MotorController for DipThenRecover {
            fn step(&mut self, _s: &Sensors, dt: f64) -> MotorCommand {
                self.0 += dt;
                MotorCommand {
                    current_a: if self.0 < 600.0 { 15.0 } else { -8.0 },
                }
            }
        }
        let mut cfg = RideConfig::new(RiderType::Athletic, 1200.0, 3);
        cfg.soc_start = 0.5;
        let s = simulate_ride(&cfg, &mut DipThenRecover(0.0), |_| {}).unwrap();
        assert!(s.soc_end > s.soc_min + 0.005, "no recovery: {s:?}");
        assert!(
            s.soc_min < s.soc_start.min(s.soc_end) - 0.005,
            "the dip is missed: {s:?}"
        );
        // A muscular ride only drains the loads: its minimum is its end.
        let m = ride(RiderType::Fit, 7, 100.0);
        assert_eq!(m.soc_min, m.soc_end);
    }

    #[test]
    fn same_seed_gives_the_same_ride_bit_for_bit() {
        assert_eq!(
            ride(RiderType::Sedentary, 5, 100.0),
            ride(RiderType::Sedentary, 5, 100.0)
        );
    }

    /// The fleet simulation may run at 10 Hz: energy, ξ and var(T_c) stay
    /// within 2 % of 100 Hz on the same trips.
    #[test]
    fn ten_hz_matches_one_hundred_hz_within_two_percent() {
        for (rider, seed) in [
            (RiderType::Fit, 1),
            (RiderType::Sedentary, 2),
            (RiderType::Athletic, 3),
        ] {
            let a = ride(rider, seed, 100.0);
            let b = ride(rider, seed, 10.0);
            let rel = |x: f64, y: f64| (x - y).abs() / x.abs().max(1e-9);
            assert!(
                rel(a.pedal_energy_j, b.pedal_energy_j) < 0.02,
                "{rider:?} energy {} {}",
                a.pedal_energy_j,
                b.pedal_energy_j
            );
            assert!(
                rel(a.sof_index, b.sof_index) < 0.02,
                "{rider:?} xi {} {}",
                a.sof_index,
                b.sof_index
            );
            assert!(
                rel(a.torque_variance, b.torque_variance) < 0.02,
                "{rider:?} var {} {}",
                a.torque_variance,
                b.torque_variance
            );
        }
    }
}
