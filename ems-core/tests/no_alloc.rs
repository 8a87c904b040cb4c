//! The per-step paths allocate nothing: a counting global allocator around a
//! whole simulated ride (trip sampler + controller + cyclist + plant +
//! bookkeeping), around 5 000 EMS steps (all three layers) on rough input, and
//! around 2 000 steps of each series-bike policy (π_b, π_2, π_s), and around
//! a whole series-bike ride with its on-board EMS.

mod common;

use ems_core::controller::{MotorController, NoAssist, Sensors};
use ems_core::ems::{Ems, SetpointInput, compute_setpoint};
use ems_core::params::BikeParams;
use ems_core::ride::{RideConfig, RideSim};
use ems_core::rider::RiderType;
use ems_core::series::SeriesParams;
use ems_core::series::baseline::{BaselineConfig, BaselinePolicy};
use ems_core::series::causal::{CausalConfig, CausalPolicy};
use ems_core::series::hamiltonian::{HamiltonianPolicy, PhiFit, fit_phi_urban};
use ems_core::series::policy::SeriesSensors;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    // Count only on the thread under test: the test harness allocates on
    // its own threads, and the tests here run in parallel.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator, only counting calls.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // `try_with`: the allocator may be called while a thread's locals
        // are being torn down.
        if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
            ALLOCATIONS.with(|a| a.set(a.get() + 1));
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// How many allocations `f` made on this thread.
fn allocations_of<R>(f: impl FnOnce() -> R) -> (u64, R) {
    let before = ALLOCATIONS.with(|a| a.get());
    COUNTING.with(|c| c.set(true));
    let r = f();
    COUNTING.with(|c| c.set(false));
    (ALLOCATIONS.with(|a| a.get()) - before, r)
}

#[test]
fn the_counter_sees_an_allocation() {
    let (n, v) = allocations_of(|| std::hint::black_box(vec![1u8; 16]));
    assert_eq!((n, v.len()), (1, 16));
}

#[test]
fn a_simulation_step_allocates_nothing() {
    let mut cfg = RideConfig::new(RiderType::Fit, 600.0, 1);
    cfg.rate_hz = 100.0;
    let mut sim = RideSim::new(&cfg).unwrap();
    let mut ctl = NoAssist;
    let dt = sim.dt_s();
    let (n, steps) = allocations_of(|| {
        let mut steps = 0;
        while !sim.is_finished() {
            let cmd = ctl.step(&sim.sensors(), dt);
            sim.step(cmd);
            steps += 1;
        }
        steps
    });
    assert!(steps > 60_000, "{steps}");
    assert_eq!(n, 0, "the {steps} steps allocated {n} times");
}

#[test]
fn an_ems_step_allocates_nothing() {
    let sp = compute_setpoint(&SetpointInput::new(common::profile(), 0.6)).unwrap();
    let mut ems = Ems::from_setpoint(&sp, BikeParams::default()).unwrap();
    let inputs: Vec<Sensors> = (0..5000)
        .map(|k| {
            let v = 0.5 + 6.0 * ((k as f64) * 0.001).sin().abs();
            Sensors {
                speed_mps: if k % 777 == 0 { f64::NAN } else { v },
                cadence_rpm: if k % 300 < 30 {
                    -20.0
                } else {
                    v / (2.0 * std::f64::consts::PI * 0.35) * 60.0 / 2.1
                },
                slope_rad: 0.05 * ((k as f64) * 0.003).sin(),
                soc: 0.6,
                battery_current_a: 1.0,
                battery_power_w: 30.0 * ((k as f64) * 0.01).cos(),
            }
        })
        .collect();
    let (n, acc) = allocations_of(|| {
        inputs
            .iter()
            .map(|s| ems.step(s, 0.01).current_a)
            .sum::<f64>()
    });
    assert!(acc.is_finite());
    assert_eq!(n, 0, "5000 EMS steps allocated {n} times");
}

/// The φ of Eq. (10) a set-point carries for the default series bike.
fn series_phi() -> PhiFit {
    fit_phi_urban(&SeriesParams::default(), 0.6)
}

#[test]
fn the_series_bike_policy_steps_allocate_nothing() {
    let p = SeriesParams::default();
    let mut b = BaselinePolicy::new(p, BaselineConfig::new(0.75, 0.65, 10_000.0).unwrap());
    let mut h = HamiltonianPolicy::new(p, 1.5);
    let cfg = CausalConfig::new(&p, &series_phi(), 60.0, 1500.0, 0.75, 0.71, 0.005).unwrap();
    let mut c = CausalPolicy::new(p, cfg);
    let (n, sum) = allocations_of(|| {
        let mut sum = 0.0;
        for k in 0..2000 {
            let x = k as f64;
            let s = SeriesSensors {
                soc: if k % 97 == 0 {
                    f64::NAN
                } else {
                    0.6 + 0.1 * (x / 300.0).sin()
                },
                motor_power_w: 400.0 * (x / 37.0).sin(),
                hr_bpm: 90.0,
                distance_m: 5.0 * x,
                soc_ref: 0.65,
            };
            sum += b.step(&s, 1.0).command.gen_power_w;
            sum += h.step(&s, 1.0).command.gen_power_w;
            sum += c.step(&s, 1.0).command.gen_power_w;
        }
        sum
    });
    assert_eq!(n, 0);
    assert!(sum.is_finite());
}

/// A whole series ride (trip sampler + speed regulator + battery + heart
/// rate + the on-board π_s) allocates nothing once built.
#[test]
fn a_series_ride_step_allocates_nothing() {
    use ems_core::series::ride::{SeriesRide, SeriesRideConfig};
    use ems_core::series::setpoint::{SeriesSetpointInput, compute_series_setpoint};
    use ems_core::series::system::SeriesEms;
    let p = SeriesParams::default();
    let sp = compute_series_setpoint(&SeriesSetpointInput {
        params: p,
        soc: 0.7,
        power_goal_w: -6.9,
        duration_s: 600.0,
        distance_m: 2500.0,
        slope_rad: &[],
        step_m: 0.0,
    })
    .unwrap();
    let mut ems = SeriesEms::from_setpoint(p, &sp, 0.7).unwrap();
    let mut cfg = SeriesRideConfig::new(RiderType::Fit, 600.0, 1);
    cfg.soc_start = 0.7;
    let mut ride = SeriesRide::new(&cfg).unwrap();
    let dt = ride.dt_s();
    let (n, steps) = allocations_of(|| {
        let mut steps = 0u64;
        while !ride.is_finished() {
            let u = ems.step(&ride.sensors(), dt).command.gen_power_w;
            ride.step(u);
            steps += 1;
        }
        steps
    });
    assert!(steps > 6_000, "{steps}");
    assert_eq!(n, 0, "the {steps} series steps allocated {n} times");
}
