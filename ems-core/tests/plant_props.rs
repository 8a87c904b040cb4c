//! Property tests: for any finite inputs within limits the plant and the
//! cyclist never produce NaN or infinity, SoC stays in 0..1, and saturation
//! is reported, not hidden. Non-finite inputs are replaced and flagged.

use ems_core::params::BikeParams;
use ems_core::plant::{Plant, PlantInput};
use ems_core::rider::{Cyclist, CyclistInput, RiderParams, RiderType};
use proptest::prelude::*;

fn any_input() -> impl Strategy<Value = PlantInput> {
    (
        0.0..200.0f64,
        -300.0..0.0f64,
        -60.0..60.0f64,
        -0.25..0.25f64,
        -60.0..200.0f64,
        any::<bool>(),
    )
        .prop_map(
            |(pedal, brake, current, slope, cadence, riding)| PlantInput {
                pedal_torque_nm: pedal,
                brake_demand_nm: brake,
                motor_current_a: current,
                slope_rad: slope,
                cadence_rpm: cadence,
                riding,
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn plant_outputs_stay_finite_and_soc_in_range(
        soc in 0.0..=1.0f64,
        dt in 0.001..0.2f64,
        inputs in proptest::collection::vec(any_input(), 1..200),
    ) {
        let mut p = Plant::new(BikeParams::default(), soc).unwrap();
        for input in &inputs {
            let soc_before = p.soc();
            let o = p.step(input, dt);
            for x in [o.speed_mps, o.acceleration_mps2, o.motor_current_a, o.motor_torque_nm, o.motor_power_w,
                      o.friction_brake_nm, o.battery_power_w, o.battery_current_a, o.soc, o.distance_m] {
                prop_assert!(x.is_finite(), "{o:?}");
            }
            prop_assert!((0.0..=1.0).contains(&o.soc));
            prop_assert!(o.speed_mps >= 0.0);
            prop_assert!(o.motor_current_a.abs() <= 15.0 + 1e-9);
            // Saturation is reported: an SoC pinned at a bound by a step that
            // pushed past it carries the flag.
            if o.soc == 0.0 && soc_before > 0.0 { prop_assert!(o.flags.battery_empty); }
            if o.soc == 1.0 && soc_before < 1.0 { prop_assert!(o.flags.battery_full); }
            if input.motor_current_a.abs() > 15.0 { prop_assert!(o.flags.motor.current || o.flags.motor.cutoff || o.flags.motor.power || o.motor_current_a == 0.0); }
        }
    }

    #[test]
    fn plant_replaces_and_flags_non_finite_inputs(
        which in 0usize..4,
        bad in prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)],
    ) {
        let mut p = Plant::new(BikeParams::default(), 0.5).unwrap();
        let mut input = PlantInput { riding: true, pedal_torque_nm: 10.0, ..PlantInput::default() };
        match which {
            0 => input.pedal_torque_nm = bad,
            1 => input.brake_demand_nm = bad,
            2 => input.motor_current_a = bad,
            _ => input.slope_rad = bad,
        }
        let o = p.step(&input, 0.01);
        prop_assert!(o.speed_mps.is_finite() && o.soc.is_finite() && o.battery_power_w.is_finite());
        prop_assert!(o.flags.invalid_input || o.flags.motor.invalid_command);
    }

    #[test]
    fn cyclist_outputs_stay_finite(
        v_ref in 0.0..12.0f64, a_ref in -4.0..4.0f64, slope in -0.2..0.2f64,
        v in 0.0..15.0f64, t_m in -20.0..20.0f64, dt in 0.001..0.2f64,
    ) {
        for t in RiderType::ALL {
            let mut c = Cyclist::new(RiderParams::for_type(t)).unwrap();
            let veh = ems_core::vehicle::Vehicle { params: Default::default() };
            let o = c.step(&CyclistInput { speed_ref_mps: v_ref, accel_ref_mps2: a_ref, slope_rad: slope, speed_mps: v, motor_torque_nm: t_m }, &veh, dt);
            for x in [o.pedal_torque_nm, o.crank_torque_nm, o.pedal_force_n, o.brake_demand_nm, o.cadence_rpm, o.fatigue.sof, o.fatigue.sof_consistent, o.fatigue.f_max_n] {
                prop_assert!(x.is_finite(), "{o:?}");
            }
            prop_assert!(o.pedal_torque_nm >= 0.0 && o.brake_demand_nm <= 0.0);
            prop_assert!(o.pedal_torque_nm == 0.0 || o.brake_demand_nm == 0.0);
        }
    }
}
