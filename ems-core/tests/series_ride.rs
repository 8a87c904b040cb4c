//! The series bike's ride (`ems_core::series::ride`): the energy books close,
//! the on-board EMS brings a ride to its set-point's target, bad requests
//! are survived.

use ems_core::rider::RiderType;
use ems_core::series::SeriesParams;
use ems_core::series::ride::{SeriesRide, SeriesRideConfig, SeriesRideStep, SeriesRideSummary};
use ems_core::series::setpoint::{SeriesSetpointInput, compute_series_setpoint};
use ems_core::series::system::SeriesEms;

/// Ride `cfg` asking the cyclist for `request(sensors)`; every step to `obs`.
fn ride(
    cfg: &SeriesRideConfig,
    mut request: impl FnMut(&SeriesRide) -> f64,
    mut obs: impl FnMut(&SeriesRideStep),
) -> SeriesRideSummary {
    let mut r = SeriesRide::new(cfg).unwrap();
    while !r.is_finished() {
        let u = request(&r);
        if let Some(step) = r.step(u) {
            obs(&step);
        }
    }
    r.summary()
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1.0)
}

/// Battery + cyclist = motor = wheel + motor losses, and the wheel energy is
/// the road's work plus the friction brake (the ride starts and ends at
/// rest); the charge stored is the terminal energy less the Joule losses,
/// and the SoC change in energy.
#[test]
fn battery_and_cyclist_pay_for_the_motor_and_its_losses() {
    let p = SeriesParams::default();
    let veh = p.vehicle();
    for (rider, seed, gen_w) in [
        (RiderType::Fit, 3, 80.0),
        (RiderType::Athletic, 5, 250.0),
        (RiderType::Sedentary, 8, 0.0),
    ] {
        let cfg = SeriesRideConfig::new(rider, 900.0, seed);
        let mut road_j = 0.0;
        let mut ocv_dsoc_j = 0.0;
        let mut soc = cfg.soc_start;
        let s = ride(
            &cfg,
            |_| gen_w,
            |st| {
                let v = 0.5 * (st.speed_start_mps + st.speed_end_mps);
                road_j += veh.road_load_n(v, st.slope_rad) * v * st.dt_s;
                // Q_b·v_oc·ΔSoC with v_oc at the step's start.
                ocv_dsoc_j += p.capacity_c() * p.ocv_v(soc) * (st.soc - soc);
                soc = st.soc;
            },
        );
        assert!(s.duration_s >= 900.0 && s.distance_m > 1000.0, "{s:?}");
        assert!(s.motor_energy_j > 10_000.0, "{s:?}");
        let supplied = s.battery_energy_j + s.gen_energy_j;
        assert!(
            rel(supplied, s.motor_energy_j) < 1e-9,
            "{supplied} vs {s:?}"
        );
        assert!(
            rel(s.motor_energy_j, s.wheel_motor_energy_j + s.motor_loss_j) < 1e-9,
            "{s:?}"
        );
        assert!(s.motor_loss_j > 0.0 && s.battery_loss_j > 0.0);
        // The road takes what the motor gave the wheel, less the brake.
        let wheel = s.wheel_motor_energy_j - s.friction_brake_energy_j;
        assert!(
            rel(wheel, road_j) < 1e-3,
            "{rider:?}: wheel {wheel} J, road {road_j} J"
        );
        // The battery's books.
        assert!(
            rel(s.charged_j, -(s.battery_energy_j + s.battery_loss_j)) < 1e-9,
            "{s:?}"
        );
        assert!(
            rel(s.charged_j, ocv_dsoc_j) < 1e-3,
            "{} {ocv_dsoc_j}",
            s.charged_j
        );
        assert!(s.assist_j >= s.battery_energy_j.max(0.0));
        assert!(s.soc_min <= s.soc_start.min(s.soc_end));
        if gen_w == 0.0 {
            assert_eq!(s.gen_energy_j, 0.0);
            assert_eq!(s.hr_peak_bpm, p.hr_base_bpm);
            assert!(s.charged_j < 0.0);
        } else {
            assert!(s.gen_energy_j > 0.0 && s.hr_peak_bpm > p.hr_base_bpm + 10.0);
        }
    }
}

/// The cyclist gives no more than η_g·P_c,max: a sedentary rider asked for
/// 400 W delivers 200 W (0.8 × 250 W), and the shortfall is counted.
#[test]
fn the_cyclist_gives_no_more_than_the_rider_can() {
    let cfg = SeriesRideConfig::new(RiderType::Sedentary, 300.0, 2);
    let mut most = 0.0f64;
    let s = ride(&cfg, |_| 400.0, |st| most = most.max(st.gen_w));
    assert!((most - 0.8 * 250.0).abs() < 1e-9, "{most}");
    assert!(
        s.rider_limited_steps > 0 && s.gen_shortfall_j > 0.0,
        "{s:?}"
    );
}

/// π_s on the bike, from a set-point the server computed for the ride,
/// brings the SoC to the target within a point (as `SeriesEms` is held to
/// on the paper's T2 track), charging or drawing.
#[test]
fn a_ride_on_its_setpoint_ends_near_the_target_soc() {
    let p = SeriesParams::default();
    for (rider, seed, goal_w, soc0) in [
        (RiderType::Fit, 11, -6.9, 0.6),
        (RiderType::Athletic, 12, 25.0, 0.75),
        (RiderType::Sedentary, 13, 0.0, 0.45),
    ] {
        let mut cfg = SeriesRideConfig::new(rider, 1200.0, seed);
        cfg.soc_start = soc0;
        // The server's estimate of the trip: its duration and distance (a
        // first ride on the battery alone; the speed does not depend on the
        // split while the power is there).
        let dry = ride(&cfg, |_| 0.0, |_| {});
        let sp = compute_series_setpoint(&SeriesSetpointInput {
            params: p,
            soc: soc0,
            power_goal_w: goal_w,
            duration_s: 1200.0,
            distance_m: dry.distance_m,
            slope_rad: &[],
            step_m: 0.0,
        })
        .unwrap();
        let mut ems = SeriesEms::from_setpoint(p, &sp, soc0).unwrap();
        let target = ems.soc_target();
        let dt = cfg.rate_hz.recip();
        let s = ride(
            &cfg,
            |r| ems.step(&r.sensors(), dt).command.gen_power_w,
            |_| {},
        );
        let err = s.soc_end - target;
        assert!(
            err.abs() < 0.01,
            "{rider:?} goal {goal_w} W: SoC {soc0} → {} vs target {target} (dry {})",
            s.soc_end,
            dry.soc_end
        );
        // Without the EMS the battery alone would have missed it by far.
        assert!((dry.soc_end - target).abs() > 4.0 * err.abs().max(0.002));
        println!(
            "{rider:?} goal {goal_w} W: SoC error {err:+.4} (battery alone {:+.4})",
            dry.soc_end - target
        );
        assert!(s.gen_energy_j > 0.0 && s.bad_request_steps == 0);
    }
}

/// A request that is not a number is taken as 0 W and counted; the ride
/// goes on with finite numbers and ends.
#[test]
fn requests_that_are_not_numbers_are_survived() {
    let cfg = SeriesRideConfig::new(RiderType::Fit, 300.0, 4);
    let mut k = 0u64;
    let s = ride(
        &cfg,
        |_| {
            k += 1;
            match k % 4 {
                0 => f64::NAN,
                1 => f64::INFINITY,
                2 => f64::NEG_INFINITY,
                _ => 1e300,
            }
        },
        |st| {
            assert!(st.soc.is_finite() && st.hr_bpm.is_finite() && st.battery_w.is_finite());
        },
    );
    assert!(s.bad_request_steps > 0 && s.steps > s.bad_request_steps);
    assert!(s.soc_end.is_finite() && (0.0..=1.0).contains(&s.soc_end));
}
