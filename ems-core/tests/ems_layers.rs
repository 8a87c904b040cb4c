//! Tests of each EMS layer on its own: classifier truth table, Algorithm 1,
//! daisy chain, SoC reference and per-bike correction, ψ_j by hand, EMA,
//! set-point wire form.

mod common;

use common::profile;

use ems_core::controller::Sensors;
use ems_core::ems::assist::{
    Classifier, ClassifierParams, ControlBounds, CurveParams, DEFAULT_U0, Manoeuvre,
    WHEEL_TURNS_PER_CRANK_TURN,
};
use ems_core::ems::power_loop::{PowerLoop, PowerModel, RegulatorGains, Saturation, initialize};
use ems_core::ems::profile::{
    MIN_PROFILED_RIDE_S, PROFILE_GAMMA, ProfileAccumulator, ProfileSample,
};
use ems_core::ems::setpoint::{
    PlannedRoute, RideSetpoint, SETPOINT_VERSION, SetpointInput, compute_setpoint,
    compute_setpoint_with_bounds,
};
use ems_core::ems::{Ems, system::EmsSummary};
use ems_core::fleet::BikeCorrection;
use ems_core::params::BikeParams;

const R: f64 = 0.35;

fn engaged_cadence(v: f64) -> f64 {
    v / (2.0 * std::f64::consts::PI * R) * 60.0 / WHEEL_TURNS_PER_CRANK_TURN
}

fn deg(d: f64) -> f64 {
    d.to_radians()
}

fn model() -> PowerModel {
    PowerModel::new(profile(), &BikeParams::default(), &CurveParams::default())
}

/// Run the classifier on a constant input for `seconds` from a fresh state and return the class.
fn classify_steady(v: f64, cadence: f64, slope: f64, seconds: f64) -> Manoeuvre {
    let mut c = Classifier::new(ClassifierParams::default(), R);
    let mut m = Manoeuvre::Coast;
    let n = (seconds / 0.01) as usize;
    for _ in 0..n {
        m = c.step(v, cadence, slope, 0.01).manoeuvre;
    }
    m
}

#[test]
fn classifier_truth_table() {
    // (speed m/s, cadence rpm, slope rad, expected)
    let cases = [
        // Start: engaged below 7 km/h, whatever the slope.
        (1.5, engaged_cadence(1.5), 0.0, Manoeuvre::Start),
        (1.5, engaged_cadence(1.5), deg(4.0), Manoeuvre::Start),
        (1.5, engaged_cadence(1.5), deg(-3.0), Manoeuvre::Start),
        // Cruise: engaged on flat above the start speeds.
        (4.5, engaged_cadence(4.5), 0.0, Manoeuvre::Cruise),
        (4.5, engaged_cadence(4.5), deg(1.0), Manoeuvre::Cruise),
        (4.5, engaged_cadence(4.5), deg(-1.0), Manoeuvre::Cruise),
        // Uphill: above +1.25° with the freewheel engaged.
        (4.0, engaged_cadence(4.0), deg(2.0), Manoeuvre::Uphill),
        // Climbing without pedalling is not uphill assistance.
        (4.0, 0.0, deg(2.0), Manoeuvre::Coast),
        // Downhill below −1.25°, pedalling or not.
        (6.0, 0.0, deg(-2.0), Manoeuvre::Downhill),
        (6.0, engaged_cadence(6.0), deg(-2.0), Manoeuvre::Downhill),
        // Braking: back-pedalling on flat, and on a climb (ours: the rider wants
        // to slow down; uphill help would push against that).
        (5.0, -20.0, 0.0, Manoeuvre::Braking),
        (4.0, -20.0, deg(3.0), Manoeuvre::Braking),
        // Freewheeling on flat: the wheel outruns the cranks.
        (5.0, engaged_cadence(5.0) * 0.5, 0.0, Manoeuvre::Coast),
        (5.0, 0.0, 0.0, Manoeuvre::Coast),
        (0.0, 0.0, 0.0, Manoeuvre::Coast),
    ];
    for (v, cad, th, want) in cases {
        let got = classify_steady(v, cad, th, 3.0);
        assert_eq!(
            got,
            want,
            "v={v} cadence={cad:.1} slope={:.2}°",
            th.to_degrees()
        );
    }
}

#[test]
fn start_ends_at_10_kmh_and_enters_only_below_7_kmh() {
    let mut c = Classifier::new(ClassifierParams::default(), R);
    let mut v = 0.5;
    let mut seen_start_until = 0.0;
    while v < 4.0 {
        let m = c.step(v, engaged_cadence(v), 0.0, 0.01).manoeuvre;
        if m == Manoeuvre::Start {
            seen_start_until = v;
        }
        v += 0.005;
    }
    assert!(
        (seen_start_until - 10.0 / 3.6).abs() < 0.01,
        "start until {seen_start_until}"
    );
    // Slowing down from cruise to 8 km/h does not re-enter start; 6.5 km/h does.
    assert_eq!(
        c.step(8.0 / 3.6, engaged_cadence(8.0 / 3.6), 0.0, 0.01)
            .manoeuvre,
        Manoeuvre::Cruise
    );
    assert_eq!(
        c.step(6.5 / 3.6, engaged_cadence(6.5 / 3.6), 0.0, 0.01)
            .manoeuvre,
        Manoeuvre::Start
    );
}

#[test]
fn uphill_state_does_not_chatter_on_noisy_slope_or_short_pedalling_pauses() {
    let mut c = Classifier::new(ClassifierParams::default(), R);
    let v = 4.0;
    for _ in 0..300 {
        c.step(v, engaged_cadence(v), deg(1.6), 0.01);
    }
    assert_eq!(c.state(), Manoeuvre::Uphill);
    let mut changes = 0;
    let mut last = c.state();
    for k in 0..2000 {
        // Slope noise of ±0.2° around 1.3° and a 0.8 s pause in pedalling every 5 s.
        let th = deg(1.3 + 0.2 * if k % 2 == 0 { 1.0 } else { -1.0 });
        let cad = if k % 500 < 80 {
            0.0
        } else {
            engaged_cadence(v)
        };
        let m = c.step(v, cad, th, 0.01).manoeuvre;
        if m != last {
            changes += 1;
            last = m;
        }
    }
    assert_eq!(changes, 0, "uphill chattered");
}

#[test]
fn algorithm_1_hits_the_reference_exactly_when_reachable() {
    let m = model();
    let b = ControlBounds::default();
    for p_ref in [-15.0, -6.9, 0.0, 5.0, 12.0] {
        let r = initialize(&m, p_ref, DEFAULT_U0, &b);
        assert!(r.reached, "p_ref {p_ref}: {r:?}");
        assert!(
            (r.model_power_w - p_ref).abs() < 1e-6,
            "p_ref {p_ref}: {}",
            r.model_power_w
        );
        for k in 0..4 {
            assert!(r.u[k] >= b.lower[k] && r.u[k] <= b.upper[k]);
        }
    }
}

#[test]
fn algorithm_1_walks_by_authority_with_u4_last() {
    let m = model();
    let a = m.sensitivities(&DEFAULT_U0);
    let r = initialize(&m, -6.9, DEFAULT_U0, &ControlBounds::default());
    assert_eq!(r.priority[3], 3, "u4 last");
    for w in r.priority[..3].windows(2) {
        assert!(
            a[w[0] as usize].abs() >= a[w[1] as usize].abs(),
            "{:?} by {a:?}",
            r.priority
        );
    }
}

#[test]
fn algorithm_1_saturates_in_priority_order_when_unreachable() {
    let m = model();
    let b = ControlBounds::default();
    // Far too much charge asked: every variable goes to its most charging bound.
    let r = initialize(&m, -500.0, DEFAULT_U0, &b);
    assert!(!r.reached);
    // Most charging: u1 up (more regeneration), u2, u3 down, u4 down (regenerate from lower speeds).
    assert_eq!(r.saturation[0], Saturation::Upper);
    assert_eq!(r.saturation[1], Saturation::Lower);
    assert_eq!(r.saturation[2], Saturation::Lower);
    assert_eq!(r.saturation[3], Saturation::Lower);
    let all_charging = [b.upper[0], b.lower[1], b.lower[2], b.lower[3]];
    assert!((r.model_power_w - m.average_power_w(&all_charging)).abs() < 1e-9);

    // Slightly out of the range of the first-priority variable only: it saturates,
    // the second one solves, the rest stay at u0.
    let first = r.priority[0] as usize;
    let second = r.priority[1] as usize;
    let mut u = DEFAULT_U0;
    let bound_first = if first == 0 {
        b.upper[0]
    } else {
        b.lower[first]
    };
    u[first] = bound_first;
    let p_edge = m.average_power_w(&u);
    let r2 = initialize(&m, p_edge - 0.5, DEFAULT_U0, &b);
    assert!(r2.reached);
    assert_eq!(r2.solved_by, Some(second as u8));
    assert_eq!(r2.u[first], bound_first);
    for &k in &r2.priority[2..] {
        assert_eq!(r2.u[k as usize], DEFAULT_U0[k as usize]);
    }
    assert!((r2.model_power_w - (p_edge - 0.5)).abs() < 1e-6);
}

#[test]
fn algorithm_1_solves_with_u4_by_bisection() {
    // A profile where only the cruise matters: push u1 to its bound and make u4 solve.
    let mut p = profile();
    p.alpha_start_w = 0.0;
    p.alpha_uphill_w = 0.0;
    let m = PowerModel::new(p, &BikeParams::default(), &CurveParams::default());
    let b = ControlBounds::default();
    let mut u = DEFAULT_U0;
    u[0] = b.upper[0];
    let p_u1max = m.average_power_w(&u);
    u[3] = b.lower[3];
    let p_all = m.average_power_w(&u);
    let target = 0.5 * (p_u1max + p_all);
    let r = initialize(&m, target, DEFAULT_U0, &b);
    assert_eq!(r.solved_by, Some(3));
    assert!(
        (r.model_power_w - target).abs() < 1e-6,
        "{} vs {target}",
        r.model_power_w
    );
}

/// The daisy chain on the static model: the loop converges to P_ref, the first
/// regulator saturates and the next takes over from its own value (no bump).
#[test]
fn daisy_chain_hands_over_without_a_bump_and_settles() {
    let m = model();
    let b = ControlBounds::default();
    let p_home = 2.0;
    let init = initialize(&m, p_home, DEFAULT_U0, &b);
    assert!(init.reached);
    let alpha = m.sensitivities(&init.u);
    let gains = RegulatorGains::new(alpha, init.priority, 0.009, 0.07);
    let mut l = PowerLoop::new(m, gains, b, init.u);
    let first = init.priority[0] as usize;
    let second = init.priority[1] as usize;
    // The bound of each variable that lowers the power (more charge).
    let charging = |k: usize| {
        if alpha[k] < 0.0 {
            b.upper[k]
        } else {
            b.lower[k]
        }
    };
    let mut u = init.u;
    u[first] = charging(first);
    let p_first = m.average_power_w(&u);
    u[second] = charging(second);
    let p_both = m.average_power_w(&u);
    // Ask for more charge than the first variable can give alone.
    let target = 0.5 * (p_first + p_both);
    let mut u_first_at_bound = f64::NAN;
    let mut prev = l.u();
    let dt = 0.1;
    for _ in 0..(3000.0 / dt) as usize {
        let p = m.average_power_w(&l.u());
        let out = l.step(target, Some(p), dt);
        for k in 0..4 {
            // No jumps: a step moves u only by the regulator's own rate I·e_f/α_k·dt.
            let a = if k == 3 {
                m.alpha4(out.u[0], out.u[3])
            } else {
                alpha[k]
            };
            let rate = 0.009 * out.filtered_error_w.abs() / a.abs().max(1e-9) * dt;
            assert!(
                (out.u[k] - prev[k]).abs() <= rate + 1e-12,
                "jump in u{} at hand-over",
                k + 1
            );
            if out.active != Some(k as u8) {
                assert_eq!(out.u[k], prev[k], "inactive u{} moved", k + 1);
            }
        }
        if u_first_at_bound.is_nan() && (out.at_lower[first] || out.at_upper[first]) {
            u_first_at_bound = out.u[first];
        }
        prev = out.u;
    }
    let p = m.average_power_w(&l.u());
    assert!(
        !u_first_at_bound.is_nan(),
        "first regulator never saturated"
    );
    assert!(
        (p - target).abs() < 0.05 * target.abs(),
        "p {p} target {target}"
    );
    assert!(
        l.u()[second] != init.u[second],
        "second variable never took over"
    );
    // Back to the original goal: the second variable unwinds to its home first.
    for _ in 0..(6000.0 / dt) as usize {
        let p = m.average_power_w(&l.u());
        l.step(p_home, Some(p), dt);
    }
    let p = m.average_power_w(&l.u());
    assert!((p - p_home).abs() < 0.2, "p {p}");
    assert!(
        (l.u()[second] - init.u[second]).abs() < 1e-6,
        "second variable not back home"
    );
}

#[test]
fn daisy_chain_step_response_settles_in_about_4_over_wc_on_the_static_model() {
    let m = model();
    let b = ControlBounds::default();
    let init = initialize(&m, -6.9, DEFAULT_U0, &b);
    let alpha = m.sensitivities(&init.u);
    let gains = RegulatorGains::new(alpha, init.priority, 0.009, 0.07);
    let mut l = PowerLoop::new(m, gains, b, init.u);
    let dt = 0.1;
    let target = -9.9; // −3 W step, inside the first variable's range
    let mut settled_at = None;
    for k in 0..(2000.0 / dt) as usize {
        let p = m.average_power_w(&l.u());
        l.step(target, Some(p), dt);
        let err = (p - target).abs() / 3.0;
        if err > 0.02 {
            settled_at = None;
        } else if settled_at.is_none() {
            settled_at = Some(k as f64 * dt);
        }
    }
    let ts = settled_at.expect("never settled");
    let expected = 4.0 / 0.009;
    assert!(
        (ts - expected).abs() < 0.3 * expected,
        "settled at {ts} s, expected {expected}"
    );
}

fn input(soc: f64) -> SetpointInput {
    SetpointInput::new(profile(), soc)
}

#[test]
fn setpoint_round_trips_through_json_and_validates() {
    let sp = compute_setpoint(&input(0.6)).unwrap();
    assert_eq!(sp.version, SETPOINT_VERSION);
    assert!((sp.goal.power_goal_w + 6.9).abs() < 1e-9);
    assert!((sp.init.model_power_w + 6.9).abs() < 1e-6);
    let json = serde_json::to_string(&sp).unwrap();
    let back: RideSetpoint = serde_json::from_str(&json).unwrap();
    assert_eq!(serde_json::to_string(&back).unwrap(), json);
    back.validate().unwrap();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    for key in [
        "version",
        "goal",
        "soc_reference",
        "initial_u",
        "gains",
        "profile",
        "init",
        "bounds",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    let mut bad = sp;
    bad.version = 99;
    assert!(bad.validate().is_err());
    assert!(Ems::from_setpoint(&bad, BikeParams::default()).is_err());
    Ems::from_setpoint(&sp, BikeParams::default()).unwrap();
    // Priorities that are not an order of u1..u4 with u4 last, and a zero
    // authority floor (a regulator with α = 0 would step by ±∞), are refused.
    for priority in [[0, 0, 0, 0], [3, 0, 1, 2], [0, 1, 1, 3]] {
        let mut bad = sp;
        bad.gains.priority = priority;
        let e = bad.validate().unwrap_err();
        assert!(e.to_string().contains("priority"), "{priority:?}: {e}");
    }
    let mut bad = sp;
    bad.gains.min_authority_w = 0.0;
    assert!(bad.validate().is_err());
}

#[test]
fn setpoint_applies_the_per_bike_correction_and_its_saturation() {
    let low = compute_setpoint(&input(0.55)).unwrap();
    // 0.25·(0.55 − 0.6)·160 Wh·3600/1200 s = −6 W on top of −6.9 W.
    assert!((low.goal.correction_w + 6.0).abs() < 1e-9);
    assert!((low.goal.power_goal_w + 12.9).abs() < 1e-9);
    assert!((low.soc_reference.power_goal_w + 12.9).abs() < 1e-9);
    let very_low = compute_setpoint(&input(0.2)).unwrap();
    assert!(very_low.goal.saturated);
    assert_eq!(
        very_low.goal.power_goal_w,
        BikeCorrection::default().min_power_w
    );
    let high = compute_setpoint(&input(0.9)).unwrap();
    assert!(high.goal.power_goal_w > 0.0);
    // A high bike is asked for less charge: less regeneration or more assistance.
    assert!(high.init.model_power_w > low.init.model_power_w);
}

#[test]
fn setpoint_with_other_bounds_solves_algorithm_1_within_them() {
    let i = input(0.2); // asks for the most charge the correction allows, −18 W
    let comfort = compute_setpoint(&i).unwrap();
    assert_eq!(
        compute_setpoint_with_bounds(&i, &ControlBounds::default()).unwrap(),
        comfort
    );
    let wide = ControlBounds {
        lower: [-1.0, 0.2, 0.0, 5.0 / 3.6],
        upper: [5.0, 1.5, 0.6, 20.0 / 3.6],
    };
    let sp = compute_setpoint_with_bounds(&i, &wide).unwrap();
    assert_eq!(sp.bounds, wide);
    for k in 0..4 {
        assert!((wide.lower[k]..=wide.upper[k]).contains(&sp.initial_u[k]));
    }
    // More authority to charge: the model reaches the goal, or at least gets closer.
    let miss = |sp: &RideSetpoint| (sp.init.model_power_w - sp.init.power_ref_w).abs();
    assert!(miss(&sp) <= miss(&comfort) + 1e-9, "{sp:?}");
    assert!(!comfort.init.reached || sp.init.reached);
    // Here the comfort bounds cannot reach −18 W (every variable at its charging
    // bound) and the wider ones can: the bounds are really used.
    assert!(
        !comfort.init.reached && sp.init.reached,
        "{comfort:?} {sp:?}"
    );
    let inverted = ControlBounds {
        lower: [1.0, 0.5, 0.2, 3.0],
        upper: [0.0, 1.5, 0.6, 5.0],
    };
    assert!(compute_setpoint_with_bounds(&i, &inverted).is_err());
}

#[test]
fn setpoint_rejects_bad_inputs_by_field() {
    let mut i = input(0.6);
    i.soc = f64::NAN;
    let e = compute_setpoint(&i).unwrap_err();
    assert!(e.to_string().contains("setpoint.soc"), "{e}");
    let mut i = input(0.6);
    i.profile.cruise_fraction = 2.0;
    assert!(
        compute_setpoint(&i)
            .unwrap_err()
            .to_string()
            .contains("cruise_fraction")
    );
    let mut i = input(0.6);
    i.route = Some(PlannedRoute {
        duration_s: 0.0,
        battery_energy_wh: 1.0,
    });
    assert!(compute_setpoint(&i).is_err());
}

#[test]
fn a_planned_route_shifts_the_model_to_the_planned_energy() {
    let mut i = input(0.6);
    i.route = Some(PlannedRoute {
        duration_s: 1800.0,
        battery_energy_wh: 5.0, // a hilly route: 10 W average at u0
    });
    let sp = compute_setpoint(&i).unwrap();
    assert_eq!(sp.expected_duration_s, 1800.0);
    let m = sp.power_model(&BikeParams::default());
    assert!((m.average_power_w(&DEFAULT_U0) - 10.0).abs() < 1e-9);
    assert!((sp.init.model_power_w + 6.9).abs() < 1e-6 || !sp.init.reached);
}

#[test]
fn psi_j_of_a_hand_built_ride_log() {
    // k_e = 1.2, r = 0.35 => mechanical power = 1.2·I·v/0.35; load 2.5 W.
    let mut acc = ProfileAccumulator::new(2.5, 1.2, 0.35);
    let u = [1.0, 0.5, 0.4, 3.0];
    let s = |m, v, p, i| ProfileSample {
        manoeuvre: m,
        speed_mps: v,
        battery_power_w: p,
        command_current_a: i,
        u,
    };
    // 10 s start at 102.5 W (100 W net of the load).
    acc.add(&s(Manoeuvre::Start, 2.0, 102.5, 10.0), 10.0);
    // Cruise: 20 s at 4 m/s and 20 s at 6 m/s; regenerating −1 A at 6 m/s with −10 W net.
    acc.add(&s(Manoeuvre::Cruise, 4.0, 2.5, 0.0), 20.0);
    acc.add(&s(Manoeuvre::Cruise, 6.0, -7.5, -1.0), 20.0);
    // 10 s uphill at 52.5 W (50 W net), 5 s braking at −37.5 W (−40 net), 5 s downhill at −17.5 (−20).
    acc.add(&s(Manoeuvre::Uphill, 3.0, 52.5, 5.0), 10.0);
    acc.add(&s(Manoeuvre::Braking, 5.0, -37.5, -5.0), 5.0);
    acc.add(&s(Manoeuvre::Downhill, 6.0, -17.5, -2.0), 5.0);
    // 30 s coasting at the load.
    acc.add(&s(Manoeuvre::Coast, 5.0, 2.5, 0.0), 30.0);
    let p = acc.profile().unwrap();
    let t = 100.0;
    assert!((p.cruise_speed_mean_mps - 5.0).abs() < 1e-12);
    assert!((p.cruise_speed_var_m2ps2 - 1.0).abs() < 1e-12);
    assert!((p.cruise_fraction - 40.0 / t).abs() < 1e-12);
    // η* = mechanical 1.2·1·6/0.35·20 J over battery 10·20 J.
    assert!((p.cruise_efficiency - (1.2 * 6.0 / 0.35 * 20.0) / 200.0).abs() < 1e-12);
    // α2 = 1000 J/(100 s · 0.5); α3 = 500 J/(100 s · 0.4).
    assert!((p.alpha_start_w - 20.0).abs() < 1e-12);
    assert!((p.alpha_uphill_w - 12.5).abs() < 1e-12);
    assert!((p.beta_braking_w + 2.0).abs() < 1e-12);
    assert!((p.beta_downhill_w + 1.0).abs() < 1e-12);
    p.validate().unwrap();
}

#[test]
fn a_ride_too_short_to_profile_has_no_psi_j() {
    let mut acc = ProfileAccumulator::new(2.5, 1.2, 0.35);
    let start = ProfileSample {
        manoeuvre: Manoeuvre::Start,
        speed_mps: 2.0,
        battery_power_w: 102.5,
        command_current_a: 10.0,
        u: [1.0, 0.5, 0.4, 3.0],
    };
    assert!(acc.profile().is_none(), "nothing ridden");
    // An unlock, a start and a stop: 20 s, no cruise at all.
    acc.add(&start, 20.0);
    assert!(
        acc.profile().is_none(),
        "a 20 s ride would set v̄_cruise = 0"
    );
    acc.add(&start, MIN_PROFILED_RIDE_S - 20.0);
    assert!(acc.profile().is_some(), "long enough at the threshold");
}

#[test]
fn ema_update_follows_eq_17() {
    let old = profile();
    let mut ride = profile();
    ride.alpha_start_w = 21.0;
    ride.beta_braking_w = -5.0;
    let new = old.ema_update(&ride, PROFILE_GAMMA);
    assert!((new.alpha_start_w - (2.0 / 3.0 * 9.0 + 1.0 / 3.0 * 21.0)).abs() < 1e-12);
    assert!((new.beta_braking_w - (2.0 / 3.0 * -2.0 + 1.0 / 3.0 * -5.0)).abs() < 1e-12);
    // Repeated identical rides converge geometrically with ratio γ.
    let mut p = old;
    for _ in 0..8 {
        p = p.ema_update(&ride, PROFILE_GAMMA);
    }
    let left = (p.alpha_start_w - 21.0) / (9.0 - 21.0);
    assert!((left - (2.0f64 / 3.0).powi(8)).abs() < 1e-12);
}

#[test]
fn ems_summary_reports_psi_j_and_serialises() {
    let sp = compute_setpoint(&input(0.6)).unwrap();
    let mut ems = Ems::from_setpoint(&sp, BikeParams::default()).unwrap();
    let v = 4.5;
    for k in 0..6000 {
        let s = Sensors {
            speed_mps: v,
            cadence_rpm: engaged_cadence(v),
            slope_rad: 0.0,
            soc: 0.6,
            battery_current_a: 0.0,
            battery_power_w: if k % 2 == 0 { -5.0 } else { 0.0 },
        };
        ems_core::controller::MotorController::step(&mut ems, &s, 0.01);
    }
    let sum: EmsSummary = ems.finish();
    assert!((sum.duration_s - 60.0).abs() < 1e-6);
    let psi = sum.psi_j.unwrap();
    assert!((psi.cruise_speed_mean_mps - 4.5).abs() < 1e-9);
    assert!(psi.cruise_fraction > 0.9);
    let json = serde_json::to_string(&sum).unwrap();
    let back: EmsSummary = serde_json::from_str(&json).unwrap();
    assert_eq!(serde_json::to_string(&back).unwrap(), json);
}

/// A surplus (say after a long descent) is given back in cruise: u1 below 0 turns
/// the cruise curve into assistance, the model prices it at mech·η̄* (continuous
/// and monotone through 0) and Algorithm 1 solves for it.
#[test]
fn negative_u1_is_cruise_assistance_priced_and_solvable() {
    let m = model();
    let b = ControlBounds::default();
    assert!(b.lower[0] < 0.0);
    let at = |u1: f64| m.average_power_w(&[u1, 1.0, 0.4, DEFAULT_U0[3]]);
    // Monotone decreasing in u1 across 0, continuous at 0.
    let mut prev = f64::INFINITY;
    for k in 0..=40 {
        let u1 = b.lower[0] + (b.upper[0] - b.lower[0]) * k as f64 / 40.0;
        assert!(at(u1) < prev, "not monotone at u1 = {u1}");
        prev = at(u1);
    }
    assert!((at(-1e-9) - at(1e-9)).abs() < 1e-6);
    // Assisting costs the battery more per unit than regenerating returns.
    let eta = m.profile.cruise_efficiency;
    let assist_slope = at(0.0) - at(-1.0);
    let regen_slope = at(0.0) - at(1.0);
    assert!(
        (assist_slope / -regen_slope - eta * eta).abs() < 1e-6,
        "{assist_slope} vs {regen_slope}"
    );
    // A reference only reachable with cruise assistance is solved exactly. Ask for
    // the power of u1 = -0.5 with u2, u3 at their upper bounds (Algorithm 1 may
    // reach it by any path; it must land on it).
    let p_ref = m.average_power_w(&[-0.5, b.upper[1], b.upper[2], DEFAULT_U0[3]]);
    let r = initialize(&m, p_ref, DEFAULT_U0, &b);
    assert!(r.reached, "{r:?}");
    assert!((r.model_power_w - p_ref).abs() < 1e-6, "{r:?}");
    assert!(r.u[0] < 0.0, "{r:?}");
}
