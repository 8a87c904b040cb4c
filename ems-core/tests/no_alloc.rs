//! A whole ride, step by step (trip sampler + controller + cyclist + plant +
//! bookkeeping), allocates nothing: a counting global allocator proves it.

use ems_core::controller::{MotorController, NoAssist};
use ems_core::ride::{RideConfig, RideSim};
use ems_core::rider::RiderType;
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
    let mut cfg = RideConfig::new(RiderType::Fit, 600.0, 1);
    cfg.rate_hz = 100.0;
    let mut sim = RideSim::new(&cfg).unwrap();
    let mut ctl = NoAssist;
    let dt = sim.dt_s();
    COUNTING.with(|c| c.set(true));
    let mut steps = 0;
    while !sim.is_finished() {
        let cmd = ctl.step(&sim.sensors(), dt);
        sim.step(cmd);
        steps += 1;
    }
    COUNTING.with(|c| c.set(false));
    assert!(steps > 60_000, "{steps}");
    // The counter itself works: a Vec allocates.
    COUNTING.with(|c| c.set(true));
    let v: Vec<u8> = Vec::with_capacity(16);
    COUNTING.with(|c| c.set(false));
    drop(v);
    let n = ALLOCATIONS.with(|a| a.get());
    assert_eq!(n, 1, "the {steps} steps allocated {} times", n - 1);
}
