//! The whole EMS of the shared bike: the three layers wired together (CS paper Fig. 6).
//!
//! Per step ([`Ems::step`], no allocation, never panics):
//! 1. sensor conditioning ([`SensorConditioner`]);
//! 2. SoC loop → P_ref ([`SocLoop`]);
//! 3. battery power loop → u ([`PowerLoop`]);
//! 4. manoeuvre assistance → motor current ([`Assist`]);
//! 5. the ride profiler accumulates ψ_j ([`ProfileAccumulator`]).
//!
//! [`Ems::status`] exposes every term of the last step; [`Ems::summary`] and
//! [`Ems::finish`] give the lock report's ψ_j and energy summary.

use crate::ParamError;
use crate::controller::{MotorCommand, MotorController, Sensors};
use crate::ems::assist::{
    Assist, AssistOutput, ClassifierParams, CleanSensors, ConditionerParams, CurveParams,
    EpacParams, Manoeuvre, SensorConditioner,
};
use crate::ems::power_loop::{PowerLoop, PowerLoopOutput};
use crate::ems::profile::{Profile, ProfileAccumulator, ProfileSample};
use crate::ems::setpoint::RideSetpoint;
use crate::ems::soc_loop::{SocLoop, SocLoopOutput};
use crate::math;
use crate::params::BikeParams;
use serde::{Deserialize, Serialize};

/// Version of the serialised [`EmsSummary`].
pub const SUMMARY_VERSION: u32 = 1;

/// Every term of the last EMS step (telemetry and tests).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct EmsStatus {
    /// Conditioned sensors and their fault flags.
    pub sensors: CleanSensors,
    /// SoC loop terms.
    pub soc: SocLoopOutput,
    /// Power loop terms.
    pub power: PowerLoopOutput,
    /// Assistance terms.
    pub assist: AssistOutput,
    /// The command sent to the driver.
    pub command: MotorCommand,
    /// Steps so far with at least one sensor flag raised.
    pub degraded_steps: u64,
}

/// What the bike reports at lock about the ride the EMS saw.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EmsSummary {
    /// Must equal [`SUMMARY_VERSION`].
    pub version: u32,
    /// Ride time seen by the EMS, s.
    pub duration_s: f64,
    /// SoC at unlock (from the set-point), fraction.
    pub soc_start: f64,
    /// Last conditioned SoC, fraction.
    pub soc_end: f64,
    /// SoC₀ at the end, fraction.
    pub soc_ref_end: f64,
    /// ψ_j of this ride (Eq. 15); `None` for a ride shorter than
    /// [`MIN_PROFILED_RIDE_S`](crate::ems::profile::MIN_PROFILED_RIDE_S).
    pub psi_j: Option<Profile>,
    /// Battery energy net of the riding load per manoeuvre, Wh (cruise, braking,
    /// start, downhill, uphill, coast; positive discharging).
    pub battery_wh_by_manoeuvre: [f64; 6],
    /// Motor mechanical energy per manoeuvre, Wh (positive assisting).
    pub motor_wh_by_manoeuvre: [f64; 6],
    /// Time per manoeuvre, s.
    pub time_s_by_manoeuvre: [f64; 6],
    /// Control vector at the end.
    pub u_final: [f64; 4],
    /// Time-average of u over the ride.
    pub u_mean: [f64; 4],
    /// Time-variance of u1 over the ride (CS paper Fig. 13).
    pub u1_variance: f64,
    /// Steps with a degraded sensor.
    pub degraded_steps: u64,
}

/// The charge-sustaining EMS of the shared bike.
#[derive(Debug, Clone, Copy)]
pub struct Ems {
    params: BikeParams,
    conditioner: SensorConditioner,
    assist: Assist,
    power: PowerLoop,
    soc: SocLoop,
    profiler: ProfileAccumulator,
    status: EmsStatus,
    soc_start: f64,
    u_integral: [f64; 4],
    u1_sq_integral: f64,
    /// Whether the power loop may adapt u (false: u stays at Algorithm 1's ū).
    power_loop_enabled: bool,
    /// Whether the SoC loop's feedback acts (false: P_ref is the feed-forward alone).
    soc_feedback_enabled: bool,
    /// Offset added to P_ref, W (experiments: step responses).
    power_ref_offset_w: f64,
}

impl Ems {
    /// Build the EMS from the set-point received at unlock, for a bike with `params`.
    pub fn from_setpoint(setpoint: &RideSetpoint, params: BikeParams) -> Result<Self, ParamError> {
        params.validate()?;
        setpoint.validate()?;
        let model = setpoint.power_model(&params);
        let power = PowerLoop::new(model, setpoint.gains, setpoint.bounds, setpoint.initial_u);
        let soc = SocLoop::new(setpoint.soc_reference, setpoint.soc_gains);
        let soc_start = setpoint.soc_reference.soc_init;
        Ok(Self {
            params,
            conditioner: SensorConditioner::new(ConditionerParams::default(), soc_start),
            assist: Assist::with_defaults(params),
            power,
            soc,
            profiler: ProfileAccumulator::new(
                params.loads.riding_w,
                params.motor.torque_constant_nm_per_a,
                params.vehicle.wheel_radius_m,
            ),
            status: EmsStatus::default(),
            soc_start,
            u_integral: [0.0; 4],
            u1_sq_integral: 0.0,
            power_loop_enabled: true,
            soc_feedback_enabled: true,
            power_ref_offset_w: 0.0,
        })
    }

    /// Ride with other nominal curves than the defaults (design studies, e.g.
    /// `fleet-sim effort --curves`); the set-point's power model keeps the curves it
    /// was computed with, so the SoC loop corrects any difference.
    ///
    /// Curves that fail [`CurveParams::validate`] are refused and the EMS
    /// keeps the ones it had.
    pub fn set_curve_params(&mut self, curves: CurveParams) -> Result<(), ParamError> {
        curves.validate()?;
        self.assist = Assist::new(
            self.params,
            ClassifierParams::default(),
            curves,
            EpacParams::default(),
        );
        Ok(())
    }

    /// Freeze u at its initial value (open-loop manoeuvre assistance; for experiments).
    pub fn set_power_loop_enabled(&mut self, enabled: bool) {
        self.power_loop_enabled = enabled;
    }

    /// Switch the SoC loop's feedback off (P_ref = feed-forward) or on; for experiments
    /// that isolate the power loop.
    pub fn set_soc_feedback_enabled(&mut self, enabled: bool) {
        self.soc_feedback_enabled = enabled;
    }

    /// Add `offset_w` to P_ref from now on (a step in the reference; experiments).
    /// Non-finite values are ignored.
    pub fn set_power_ref_offset_w(&mut self, offset_w: f64) {
        if offset_w.is_finite() {
            self.power_ref_offset_w = offset_w;
        }
    }

    /// The terms of the last step.
    pub fn status(&self) -> &EmsStatus {
        &self.status
    }

    /// The bike parameters in use.
    pub fn params(&self) -> &BikeParams {
        &self.params
    }

    /// The profiler's running sums.
    pub fn profiler(&self) -> &ProfileAccumulator {
        &self.profiler
    }

    /// Run one step and return every term (the [`MotorController`] impl returns only the command).
    pub fn step_status(&mut self, sensors: &Sensors, dt_s: f64) -> &EmsStatus {
        let clean = self.conditioner.condition(sensors, dt_s);
        let dt = clean.dt_s;
        // The power change the inner loop could not deliver last step: −1 when every
        // variable was saturated while the power was too high (negative filtered error).
        let prev = &self.status.power;
        let inner_sat = if prev.all_saturated {
            math::sign(prev.filtered_error_w) as i8
        } else {
            0
        };
        let soc = self.soc.step(clean.soc, dt, inner_sat);
        let p_ref = if self.soc_feedback_enabled {
            soc.power_ref_w
        } else {
            soc.feedforward_w
        } + self.power_ref_offset_w;
        let power = if self.power_loop_enabled {
            self.power.step(p_ref, clean.battery_power_w, dt)
        } else {
            self.power.step(p_ref, None, dt)
        };
        let u = power.u;
        let assist = self.assist.step(&clean, &u);
        let command = MotorCommand {
            current_a: assist.command_current_a,
        };
        if let Some(p) = clean.battery_power_w {
            self.profiler.add(
                &ProfileSample {
                    manoeuvre: assist.classifier.manoeuvre,
                    speed_mps: clean.speed_mps,
                    battery_power_w: p,
                    command_current_a: command.current_a,
                    u,
                },
                dt,
            );
        }
        for (acc, uk) in self.u_integral.iter_mut().zip(u) {
            *acc += uk * dt;
        }
        self.u1_sq_integral += u[0] * u[0] * dt;
        // Field by field: building a whole new status and moving it in cost a
        // memcpy of a few hundred bytes at every step.
        let st = &mut self.status;
        st.degraded_steps += u64::from(clean.flags.any());
        st.sensors = clean;
        st.soc = soc;
        st.power = power;
        st.assist = assist;
        st.command = command;
        &self.status
    }

    /// The lock report's ride summary so far.
    pub fn summary(&self) -> EmsSummary {
        let p = &self.profiler;
        let t = self.soc.elapsed_s();
        let mut u_mean = self.power.u();
        let mut u1_variance = 0.0;
        if t > 0.0 {
            for (m, acc) in u_mean.iter_mut().zip(self.u_integral) {
                *m = acc / t;
            }
            u1_variance = (self.u1_sq_integral / t - u_mean[0] * u_mean[0]).max(0.0);
        }
        let mut battery_wh = [0.0; 6];
        let mut motor_wh = [0.0; 6];
        for m in Manoeuvre::ALL {
            let i = m.index();
            battery_wh[i] = p.battery_energy_j[i] / 3600.0;
            motor_wh[i] = p.mech_energy_j[i] / 3600.0;
        }
        EmsSummary {
            version: SUMMARY_VERSION,
            duration_s: t,
            soc_start: self.soc_start,
            soc_end: self.status.sensors.soc,
            soc_ref_end: self.soc.reference().at(t),
            psi_j: p.profile(),
            battery_wh_by_manoeuvre: battery_wh,
            motor_wh_by_manoeuvre: motor_wh,
            time_s_by_manoeuvre: p.time_by_manoeuvre_s,
            u_final: self.power.u(),
            u_mean,
            u1_variance,
            degraded_steps: self.status.degraded_steps,
        }
    }

    /// End the ride and return its summary.
    pub fn finish(self) -> EmsSummary {
        self.summary()
    }
}

impl MotorController for Ems {
    fn step(&mut self, sensors: &Sensors, dt_s: f64) -> MotorCommand {
        self.step_status(sensors, dt_s).command
    }
}
