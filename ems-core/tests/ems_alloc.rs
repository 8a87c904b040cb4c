//! One EMS step allocates nothing: a counting global allocator around the step.

use ems_core::controller::{MotorController, Sensors};
use ems_core::ems::profile::{PROFILE_VERSION, Profile};
use ems_core::ems::{Ems, SetpointInput, compute_setpoint};

use ems_core::params::BikeParams;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // Count only on the thread under test: the test harness allocates on its own threads.
    static COUNTING: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

// SAFETY: forwards to the system allocator, only counting calls.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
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

#[test]
fn an_ems_step_allocates_nothing() {
    let profile = Profile {
        version: PROFILE_VERSION,
        cruise_speed_mean_mps: 4.8,
        cruise_speed_var_m2ps2: 1.2,
        cruise_fraction: 0.55,
        cruise_efficiency: 1.35,
        alpha_start_w: 9.0,
        alpha_uphill_w: 6.0,
        beta_braking_w: -2.0,
        beta_downhill_w: -0.5,
    };
    let sp = compute_setpoint(&SetpointInput::new(profile, 0.6)).unwrap();
    let mut ems = Ems::from_setpoint(&sp, BikeParams::default()).unwrap();
    let mut inputs = Vec::new();
    for k in 0..5000 {
        let v = 0.5 + 6.0 * ((k as f64) * 0.001).sin().abs();
        inputs.push(Sensors {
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
        });
    }
    // The counter works: a Vec allocates while counting.
    COUNTING.with(|c| c.set(true));
    let probe = std::hint::black_box(vec![1u8; 16]);
    COUNTING.with(|c| c.set(false));
    assert!(ALLOCS.load(Ordering::SeqCst) >= 1 && probe.len() == 16);
    let before = ALLOCS.load(Ordering::SeqCst);
    let mut acc = 0.0;
    COUNTING.with(|c| c.set(true));
    for s in &inputs {
        acc += ems.step(s, 0.01).current_a;
    }
    COUNTING.with(|c| c.set(false));
    let after = ALLOCS.load(Ordering::SeqCst);
    assert!(acc.is_finite());
    assert_eq!(after - before, 0, "EMS steps allocated");
}
