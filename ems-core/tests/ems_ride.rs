//! The EMS in the nonlinear ride simulation: a soft stop puts energy back, and a
//! step in P_ref settles in about 4/ω_c.

use ems_core::controller::{MotorCommand, MotorController, NoAssist};
use ems_core::ems::profile::Profile;
use ems_core::ems::{Ems, RideSetpoint, SetpointInput, compute_setpoint};
use ems_core::fleet::FleetStats;
use ems_core::params::BikeParams;
use ems_core::plant::Plant;
use ems_core::ride::{Reference, ride_step};
use ems_core::rider::{Cyclist, RiderParams, RiderType};

fn setpoint(profile: Profile, soc: f64) -> RideSetpoint {
    compute_setpoint(&SetpointInput::new(profile, soc)).unwrap()
}

fn ems_for(profile: Profile, soc: f64) -> Ems {
    Ems::from_setpoint(&setpoint(profile, soc), BikeParams::default()).unwrap()
}

/// Ride up to 20 km/h on flat, cruise, then a soft stop at 1 m/s². Returns the battery
/// energy net of the riding load during the stop (J) and the friction-brake energy (J).
/// A reference on flat ground.
fn flat(speed_mps: f64, accel_mps2: f64) -> Reference {
    Reference {
        speed_mps,
        accel_mps2,
        slope_rad: 0.0,
    }
}

fn soft_stop(controller: &mut dyn MotorController) -> (f64, f64) {
    let bike = BikeParams::default();
    let mut plant = Plant::new(bike, 0.6).unwrap();
    let mut rider = Cyclist::new(RiderParams::for_type(RiderType::Fit)).unwrap();
    let dt = 0.01;
    let v_top = 20.0 / 3.6;
    let mut v_ref: f64 = 0.0;
    let mut t = 0.0;
    let (mut e_batt, mut e_fric) = (0.0, 0.0);
    let mut braking = false;
    while t < 120.0 {
        let a_ref = if t < 40.0 {
            if v_ref < v_top { 0.8 } else { 0.0 }
        } else {
            braking = true;
            if v_ref > 0.0 { -1.0 } else { 0.0 }
        };
        v_ref = (v_ref + a_ref * dt).clamp(0.0, v_top);
        let cmd: MotorCommand = controller.step(&plant.sensors(), dt);
        let (_, out) = ride_step(&mut rider, &mut plant, flat(v_ref, a_ref), cmd, dt);
        if braking {
            e_batt += (out.battery_power_w - bike.loads.riding_w) * dt;
            e_fric -= out.friction_brake_nm * out.speed_mps / bike.vehicle.wheel_radius_m * dt;
            if out.speed_mps <= 0.0 && v_ref <= 0.0 {
                break;
            }
        }
        t += dt;
    }
    (e_batt, e_fric)
}

#[test]
fn a_soft_stop_from_20_kmh_puts_energy_back() {
    let mut ems = ems_for(Profile::default_for(RiderType::Fit), 0.6);
    let (e_batt, e_fric) = soft_stop(&mut ems);
    let (m_batt, m_fric) = soft_stop(&mut NoAssist);
    eprintln!(
        "soft stop: EMS battery {e_batt:.0} J, friction {e_fric:.0} J; muscular friction {m_fric:.0} J"
    );
    // Kinetic energy at 20 km/h: ½·100·5.56² = 1.54 kJ.
    assert!(e_batt < -100.0, "battery energy during the stop {e_batt} J");
    assert!(m_batt.abs() < 1e-6, "muscular bike: {m_batt}");
    assert!(
        e_fric < m_fric - 200.0,
        "friction brake EMS {e_fric} J vs muscular {m_fric} J"
    );
}

/// A 40-minute ride on flat at 18 km/h ± 1.5 km/h (a slow speed wave), by a fit rider,
/// with the EMS; P_ref steps by `step_w` at 600 s. Returns the battery power averaged
/// over each second, the ride's ψ_j and the final u.
fn cruise_ride(sp: &RideSetpoint, step_w: f64) -> (Vec<f64>, Profile, [f64; 4]) {
    let bike = BikeParams::default();
    let mut plant = Plant::new(bike, 0.6).unwrap();
    let mut rider = Cyclist::new(RiderParams::for_type(RiderType::Fit)).unwrap();
    let mut ems = Ems::from_setpoint(sp, bike).unwrap();
    ems.set_soc_feedback_enabled(false);
    let dt = 0.01;
    let mut out = Vec::new();
    let mut v_prev = 0.0;
    let mut acc = 0.0;
    for k in 0..(2400.0 / dt) as usize {
        let t = k as f64 * dt;
        if t >= 600.0 {
            ems.set_power_ref_offset_w(step_w);
        }
        let ramp = (t / 20.0).min(1.0);
        let v_ref = ramp * (5.0 + 0.4 * (2.0 * std::f64::consts::PI * t / 90.0).sin());
        let a_ref = (v_ref - v_prev) / dt;
        v_prev = v_ref;
        let cmd = ems.step(&plant.sensors(), dt);
        let (_, o) = ride_step(&mut rider, &mut plant, flat(v_ref, a_ref), cmd, dt);
        acc += o.battery_power_w * dt;
        if k % 100 == 99 {
            out.push(acc);
            acc = 0.0;
        }
    }
    let sum = ems.summary();
    (out, sum.psi_j.unwrap(), sum.u_final)
}

#[test]
fn a_step_in_p_ref_settles_in_about_4_over_wc_in_the_ride_simulation() {
    // Profile this very ride first (perfect profiling, as in CS Figs. 11–12), so the
    // loop's model gain α1 is the ride's.
    let (_, psi, _) = cruise_ride(&setpoint(Profile::default_for(RiderType::Fit), 0.6), 0.0);
    let sp = setpoint(psi, 0.6);
    let step_w = -3.0;
    let (a, _, ua) = cruise_ride(&sp, 0.0);
    let (b, _, ub) = cruise_ride(&sp, step_w);
    // The battery power difference between the two runs, averaged over one period of
    // the speed wave (90 s, centred): the wave cancels, the step response remains.
    let d: Vec<f64> = a.iter().zip(&b).map(|(x, y)| y - x).collect();
    let dy: Vec<f64> = (0..d.len())
        .map(|k| {
            let lo = k.saturating_sub(45);
            let hi = (k + 45).min(d.len());
            d[lo..hi].iter().sum::<f64>() / (hi - lo) as f64
        })
        .collect();
    let mut settled = None;
    let valid = dy.len() - 45;
    for (k, &d) in dy.iter().enumerate().take(valid).skip(600) {
        if ((d - step_w) / step_w).abs() > 0.02 {
            settled = None;
        } else if settled.is_none() {
            settled = Some(k as f64 - 600.0);
        }
    }
    let ts = settled.unwrap_or(f64::INFINITY);
    // Only u1 moved (cruise on flat): the ride's true sensitivity is ΔP/Δu1. The
    // regulator is normalised by the model's α1 (the map's slope over ū1 ± 0.5)
    // (`PowerModel::regulator_sensitivities`), so the loop should cross over at the
    // design ω_c = 0.009 rad/s on the nonlinear plant too: settling 4/ω_c ≈ 444 s.
    assert_eq!(ua[1..], ub[1..]);
    let alpha_true = step_w / (ub[0] - ua[0]);
    let alpha_model = sp.gains.alpha_w[0];
    let expected = 4.0 / 0.009;
    eprintln!(
        "settling time {ts} s; alpha model {alpha_model:.2} W, true {alpha_true:.2} W; \
         4/wc = {expected:.0} s"
    );
    assert!(
        (ts - expected).abs() <= 0.3 * expected,
        "settled after {ts} s, expected {expected:.0} s ± 30 %"
    );
    // The model's sensitivity is the plant's within the map's interpolation error.
    let ratio = alpha_true / alpha_model;
    assert!(ratio > 0.8 && ratio < 1.2, "alpha true/model = {ratio}");
}

/// A bike a few points above its SoC target is asked for less charge (here the goal
/// of a 0.15 W idle load, −3.45 W), which puts a fit rider's ū1 in the flat
/// low-current part of the motor map. The u1 regulator must still act: normalised
/// by the map's derivative there it had zero authority, was skipped and u1 never
/// moved (106 of 200 fit riders' trips ended more than a point short of SoC₀).
#[test]
fn u1_still_regulates_when_the_goal_puts_it_in_the_flat_part_of_the_motor_map() {
    use ems_core::ride::{RideConfig, simulate_ride};
    let sp = compute_setpoint(&SetpointInput {
        stats: FleetStats {
            idle_load_w: 0.15,
            ..FleetStats::default()
        },
        ..SetpointInput::new(Profile::default_for(RiderType::Fit), 0.6)
    })
    .unwrap();
    assert!(
        (0.15..0.35).contains(&sp.initial_u[0]),
        "ū1 = {} is not in the flat part",
        sp.initial_u[0]
    );
    assert!(sp.gains.integral_gain[0] != 0.0, "{:?}", sp.gains);
    for seed in 1..=3 {
        let cfg = RideConfig::new(RiderType::Fit, 1200.0, seed);
        let mut ems = Ems::from_setpoint(&sp, cfg.bike).unwrap();
        let ride = simulate_ride(&cfg, &mut ems, |_| {}).unwrap();
        let u = ems.summary().u_final;
        let err = ride.soc_end - sp.soc_reference.at(ride.duration_s);
        eprintln!(
            "seed {seed}: u1 {:.3} -> {:.3}, SoC error {err:.4}",
            sp.initial_u[0], u[0]
        );
        assert!(
            (u[0] - sp.initial_u[0]).abs() > 0.05,
            "seed {seed}: u1 never moved"
        );
        assert!(err.abs() < 0.01, "seed {seed}: SoC error {err}");
    }
}
