//! One simulation step (trip sampler + controller + cyclist + plant)
//! allocates nothing: a counting global allocator proves it.

use ems_core::controller::{MotorController, NoAssist};
use ems_core::params::BikeParams;
use ems_core::plant::{Plant, PlantInput};
use ems_core::rider::{Cyclist, CyclistInput, RiderParams, RiderType};
use ems_core::trip::{TripConfig, TripSampler};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCATIONS.with(|a| a.set(a.get() + 1));
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn a_simulation_step_allocates_nothing() {
    let dt = 0.01;
    let mut trip = TripSampler::new(&TripConfig::new(RiderType::Fit, 600.0, 1)).unwrap();
    let mut rider = Cyclist::new(RiderParams::for_type(RiderType::Fit)).unwrap();
    let mut plant = Plant::new(BikeParams::default(), 0.6).unwrap();
    let mut ctl = NoAssist;
    COUNTING.with(|c| c.set(true));
    for _ in 0..60_000 {
        let s = trip.advance(dt);
        let cmd = ctl.step(&plant.sensors(), dt);
        let r = rider.step(
            &CyclistInput {
                speed_ref_mps: s.speed_ref_mps,
                accel_ref_mps2: s.accel_ref_mps2,
                slope_rad: s.slope_rad,
                speed_mps: plant.speed_mps(),
                motor_torque_nm: plant.last().motor_torque_nm,
            },
            &plant.vehicle,
            dt,
        );
        plant.step(
            &PlantInput {
                pedal_torque_nm: r.pedal_torque_nm,
                brake_demand_nm: r.brake_demand_nm,
                motor_current_a: cmd.current_a,
                slope_rad: s.slope_rad,
                cadence_rpm: r.cadence_rpm,
                riding: true,
            },
            dt,
        );
    }
    COUNTING.with(|c| c.set(false));
    // The counter itself works: a Vec allocates.
    COUNTING.with(|c| c.set(true));
    let v: Vec<u8> = Vec::with_capacity(16);
    COUNTING.with(|c| c.set(false));
    drop(v);
    let n = ALLOCATIONS.with(|a| a.get());
    assert_eq!(n, 1, "the 60,000 steps allocated {} times", n - 1);
}
