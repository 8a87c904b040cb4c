//! Tests of the planner: exact reference against the constant voltage, the heuristics
//! against the cost-to-go of a feasible control, A* against the exact optimum on a
//! short ride, the service API's refusals and the range estimate.

use super::*;
use crate::math;
use crate::plan::exact::{ExactSettings, best_constant, solve_exact};
use crate::plan::heuristic::{BoundSettings, Heuristic};
use crate::plan::profile::validation_route;
use alloc::string::ToString;
use alloc::vec;

const V_KMH: f64 = 15.0;

fn ride(d_m: f64) -> (Profile, f64) {
    (validation_route(d_m + 50.0), d_m / (V_KMH / 3.6))
}

#[test]
fn exact_optimum_saves_at_least_ten_percent_against_the_best_constant_voltage() {
    let m = BikeModel::paper();
    let (route, t) = ride(500.0);
    let (uc, c) = best_constant(&m, &route, t, 500.0, Cancel::NEVER).unwrap();
    let sol = solve_exact(
        &m,
        &route,
        t,
        500.0,
        &Control::constant(uc, t),
        &ExactSettings::default(),
        Cancel::NEVER,
    )
    .unwrap();
    // Both controls cover exactly the distance the average speed implies.
    let d_exact = sol.sim.end.x1_rad * m.wheel_radius_m;
    let d_const = c.end.x1_rad * m.wheel_radius_m;
    assert!((d_exact - 500.0).abs() < 1e-3 && (d_const - 500.0).abs() < 1e-3);
    let (e, ec) = (sol.sim.end.energy_j, c.end.energy_j);
    assert!(ec - e >= 0.10 * ec.abs(), "exact {e} J vs constant {ec} J");
}

#[test]
fn heuristics_never_exceed_the_cost_to_go_of_the_exact_optimum() {
    // Any feasible control's remaining cost bounds the true cost-to-go from above, so an
    // admissible heuristic must stay below the exact optimum's remaining cost at every
    // state it passes through (and at the start, below the optimum itself).
    let m = BikeModel::paper();
    for &(d, flat) in &[(250.0, false), (500.0, false), (400.0, true)] {
        let route = if flat {
            Profile::from_fn(d + 50.0, 1.0, |_| 0.0).unwrap()
        } else {
            validation_route(d + 50.0)
        };
        let t = d / (V_KMH / 3.6);
        let (uc, _) = best_constant(&m, &route, t, d, Cancel::NEVER).unwrap();
        let sol = solve_exact(
            &m,
            &route,
            t,
            d,
            &Control::constant(uc, t),
            &ExactSettings::default(),
            Cancel::NEVER,
        )
        .unwrap();
        let total = sol.sim.end.energy_j;
        let h = Heuristic::new(&m, &route, t, d, 25.0, &BoundSettings::default(), true);
        // Walk along the optimum, sampling states every knot.
        let c = &sol.control;
        let mut st = SimState::default();
        let mut checked = 0;
        for k in 0..c.t_s.len() {
            if k > 0 {
                let seg = c.t_s[k] - c.t_s[k - 1];
                m.advance(&route, &mut st, c.voltage_v[k - 1], c.voltage_v[k], seg, 50);
            }
            if k % 10 != 0 {
                continue;
            }
            let to_go = total - st.energy_j;
            let hv = h.value_j(&route, st.t_s, st.x1_rad, st.x2_rad_s);
            let h28 = h.eq28_j(&route, st.t_s, st.x1_rad, st.x2_rad_s);
            assert!(
                hv <= to_go + 1.0,
                "d {d} t {}: h {hv} J > cost-to-go {to_go} J",
                st.t_s
            );
            assert!(h28 <= hv + 1e-9, "the chunk bound is never below Eq. (28)");
            checked += 1;
        }
        assert!(checked > 5);
    }
}

#[test]
fn priced_heuristic_is_admissible_on_random_states() {
    // Random states (a layer position, a speed), not only states on an optimum: the
    // priced bound h_λ(s, x2) must stay below the priced cost-to-go V_λ(s, x2). The
    // reference is a fine forward DP from that state (Δs = 2.5 m, Δu = 2 V, speed
    // cells of 0.1 rad/s): its value is the cost of a real path, so V_λ ≤ DP, and
    // the fine grid makes it close to V_λ. h > DP would prove h inadmissible.
    use rand::{Rng, SeedableRng};
    let m = BikeModel::paper();
    let d = 60.0;
    let route = validation_route(d + 30.0);
    let t = d / (V_KMH / 3.6);
    let fine = AstarSettings {
        ds_m: 2.5,
        start_step_m: 2.5,
        du_v: 2.0,
        dx2_rad_s: 0.1,
        heuristic: HeuristicKind::Zero,
        ..AstarSettings::default()
    };
    let search = Search::new(&m, &route, t, d, fine);
    let mut rng = rand_pcg::Pcg64::seed_from_u64(6);
    let mut checked = 0;
    for &lambda in &[30.0, 120.0] {
        let h = search.priced_heuristic(lambda);
        // The search builds the bound once at a lower price and reuses it at higher ones
        // (`V_λ` grows with λ since every path takes time ≥ 0): check that form too.
        let h_low = search.priced_heuristic(0.7 * lambda);
        for _ in 0..4 {
            let s0 = search.layer_m(rng.random_range(0..search.n_layers() / 2));
            let v0 = rng.random_range(3.0..18.0);
            let Ok(p) = search.run_priced_dp(lambda, s0, v0) else {
                continue;
            };
            let to_go = p.energy_j + lambda * p.time_s;
            let hv = h.priced_value_j(&route, s0 / m.wheel_radius_m, v0);
            assert!(
                hv <= to_go + 1e-6 * to_go.abs(),
                "λ {lambda} W, s {s0} m, x2 {v0} rad/s: h {hv} J > cost-to-go {to_go} J"
            );
            let hl = h_low.priced_value_j(&route, s0 / m.wheel_radius_m, v0);
            assert!(
                hl <= hv + 1e-9 && hl <= to_go + 1e-6 * to_go.abs(),
                "λ {lambda} W, s {s0} m, x2 {v0} rad/s: h at 0.7 λ {hl} J vs {hv} J, {to_go} J"
            );
            checked += 1;
        }
    }
    assert!(checked >= 6, "only {checked} states checked");
}

#[test]
fn astar_is_within_tolerance_of_the_exact_optimum_on_a_short_ride() {
    let m = BikeModel::paper();
    let d = 60.0;
    let route = validation_route(d + 30.0);
    let t = d / (V_KMH / 3.6);
    let s = default_settings(&m);
    let r = plan_profile(&m, &route, t, V_KMH, &s, true, Cancel::NEVER).unwrap();
    let exact = r.exact_energy_wh.unwrap();
    assert!((r.distance_m - d).abs() < 1e-3, "{}", r.distance_m);
    let tol = (0.01 * exact.abs()).max(0.05);
    assert!(
        (r.energy_wh - exact).abs() <= tol,
        "A* {} Wh vs exact {exact} Wh",
        r.energy_wh
    );
    assert!(r.heuristic_start_wh <= exact + 1e-9);
    assert_eq!(r.control.t_s.len(), r.speed_mps.len());
}

fn request(points: Vec<ElevationPoint>, duration_s: f64, kmh: f64) -> PlanRequest {
    PlanRequest {
        points: Some(points),
        gpx: None,
        duration_s,
        min_avg_speed_kmh: kmh,
        bike: BikeKind::Paper,
        exact: false,
    }
}

fn pts(s: &[f64]) -> Vec<ElevationPoint> {
    s.iter()
        .map(|&s_m| ElevationPoint { s_m, z_m: 0.0 })
        .collect()
}

#[test]
fn refuses_a_profile_shorter_than_the_time_budget_implies() {
    let err = plan(&request(pts(&[0.0, 100.0]), 60.0, 15.0), Cancel::NEVER).unwrap_err();
    assert!(matches!(err, PlanError::ProfileTooShort { .. }), "{err}");
    assert!(err.to_string().contains("needs 250.0 m"), "{err}");
}

#[test]
fn refuses_non_increasing_and_nan_points() {
    let err = plan(
        &request(pts(&[0.0, 50.0, 40.0, 500.0]), 60.0, 15.0),
        Cancel::NEVER,
    )
    .unwrap_err();
    assert!(
        matches!(err, PlanError::Profile(ProfileError::NotIncreasing { .. })),
        "{err}"
    );
    let mut p = pts(&[0.0, 500.0]);
    p[1].z_m = f64::NAN;
    let err = plan(&request(p, 60.0, 15.0), Cancel::NEVER).unwrap_err();
    assert!(
        matches!(err, PlanError::Profile(ProfileError::NotFinite { .. })),
        "{err}"
    );
}

#[test]
fn refuses_an_infeasible_speed_and_bad_numbers() {
    let err = plan(&request(pts(&[0.0, 5000.0]), 60.0, 80.0), Cancel::NEVER).unwrap_err();
    assert!(matches!(err, PlanError::Infeasible { .. }), "{err}");
    let err = plan(&request(pts(&[0.0, 5000.0]), f64::NAN, 15.0), Cancel::NEVER).unwrap_err();
    assert!(matches!(err, PlanError::Duration(_)), "{err}");
    let err = plan(&request(pts(&[0.0, 5000.0]), 60.0, -1.0), Cancel::NEVER).unwrap_err();
    assert!(matches!(err, PlanError::Speed(_)), "{err}");
}

#[test]
fn refuses_both_or_neither_route_input_and_oversized_gpx() {
    let mut r = request(pts(&[0.0, 500.0]), 60.0, 15.0);
    r.gpx = Some("<gpx></gpx>".to_string());
    assert_eq!(
        plan(&r, Cancel::NEVER).unwrap_err(),
        PlanError::RouteInput("both")
    );
    r.points = None;
    r.gpx = None;
    assert_eq!(
        plan(&r, Cancel::NEVER).unwrap_err(),
        PlanError::RouteInput("neither")
    );
    r.gpx = Some("<gpx>".to_string() + &" ".repeat(profile::MAX_TEXT_BYTES));
    assert!(matches!(
        plan(&r, Cancel::NEVER).unwrap_err(),
        PlanError::Profile(ProfileError::TooLarge { .. })
    ));
}

#[test]
fn request_json_round_trips() {
    let r = request(pts(&[0.0, 500.0]), 60.0, 15.0);
    let text = serde_json::to_string(&r).unwrap();
    assert_eq!(serde_json::from_str::<PlanRequest>(&text).unwrap(), r);
}

#[test]
fn range_estimate_of_the_fleet_bike() {
    let p = BikeParams::default();
    let r = range_estimate(&p, 0.6, RANGE_SPEED_MPS).unwrap();
    // Independent check: steady cruise on the flat from the CS-paper forces.
    let v = RANGE_SPEED_MPS;
    let f = p.vehicle.rolling_coeff * p.vehicle.mass_kg * math::G_MPS2
        + 0.5 * p.vehicle.air_density_kg_per_m3 * p.vehicle.drag_area_m2 * v * v
        + p.vehicle.friction_n_s_per_m * v
        + p.motor.iron_loss_w_s_per_rad / p.vehicle.wheel_radius_m;
    let i = f * p.vehicle.wheel_radius_m / p.motor.torque_constant_nm_per_a;
    let power = f * v + p.motor.winding_resistance_ohm * i * i + p.loads.riding_w;
    let usable = (0.6 - p.battery.reserve_soc) * p.battery.capacity_j();
    assert!((r.current_range_m - usable / (power / v)).abs() < 1e-6 * r.current_range_m);
    assert!(r.max_range_m > r.current_range_m);
    assert_eq!(
        range_estimate(&p, p.battery.reserve_soc, v)
            .unwrap()
            .current_range_m,
        0.0
    );
    assert!(matches!(range_estimate(&p, 1.5, v), Err(PlanError::Soc(_))));
}

#[test]
fn flat_ride_of_the_fleet_bike_plans() {
    let m = bike_model(BikeKind::Fleet);
    let route = Profile::new(vec![0.0, 200.0], vec![0.0, 0.0]).unwrap();
    let mut s = default_settings(&m);
    s.ds_m = 20.0;
    let r = plan_profile(&m, &route, 40.0, 15.0, &s, false, Cancel::NEVER).unwrap();
    assert!((r.distance_m - 40.0 * 15.0 / 3.6).abs() < 1e-3);
    assert!(r.energy_wh > 0.0);
}

/// Prints the rows of docs/VALIDATION.md "Ride planner", Tables 3 and 4 (minutes in
/// release: `cargo test --release -p ems-core --lib plan::tests::validation_table --
/// --ignored --nocapture`; env `ONLY` = one distance).
#[test]
#[ignore]
fn validation_table() {
    let m = BikeModel::paper();
    let only: f64 = std::env::var("ONLY")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0);
    for &d in &[250.0, 500.0, 1000.0, 2000.0, 3000.0] {
        if only > 0.0 && d != only {
            continue;
        }
        let (route, t) = ride(d);
        // A* settings: the defaults, or a finer start for the direct method (env `DU`,
        // `VC`: voltage quantum and voltage cell, V).
        let fenv = |k: &str, v: f64| {
            std::env::var(k)
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(v)
        };
        let base = default_settings(&m);
        let a_settings = AstarSettings {
            du_v: fenv("DU", base.du_v),
            voltage_cell_v: fenv("VC", base.voltage_cell_v),
            ..base
        };
        let t0 = std::time::Instant::now();
        let r = plan_profile(&m, &route, t, V_KMH, &a_settings, false, Cancel::NEVER).unwrap();
        let astar_s = t0.elapsed().as_secs_f64();
        let (uc, c) = best_constant(&m, &route, t, d, Cancel::NEVER).unwrap();
        let env = |k: &str, v: usize| {
            std::env::var(k)
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(v)
        };
        let base = ExactSettings::default();
        let settings = ExactSettings {
            inner_iterations: env("EXACT_INNER", base.inner_iterations),
            outer_iterations: env("EXACT_OUTER", base.outer_iterations),
            ..base
        };
        let t0 = std::time::Instant::now();
        let from_c = solve_exact(
            &m,
            &route,
            t,
            d,
            &Control::constant(uc, t),
            &settings,
            Cancel::NEVER,
        )
        .unwrap();
        let exact_s = t0.elapsed().as_secs_f64();
        let a_star = Control {
            t_s: r.control.t_s.clone(),
            voltage_v: r.control.voltage_v.clone(),
        };
        let from_a = solve_exact(&m, &route, t, d, &a_star, &settings, Cancel::NEVER).unwrap();
        let best = if from_a.sim.end.energy_j < from_c.sim.end.energy_j {
            &from_a
        } else {
            &from_c
        };
        let e = best.sim.end.energy_j / J_PER_WH;
        let ec = c.end.energy_j / J_PER_WH;
        let h = Heuristic::new(&m, &route, t, d, 25.0, &BoundSettings::default(), true);
        std::println!(
            "T3 | {d} | {t:.0} | {:.4} ({:.3} V) | {:.4} ({:.3} V) | {ec:.4} ({uc:.2} V) | {:.1} % | {:.4} | {:.4} |",
            from_c.sim.end.energy_j / J_PER_WH,
            from_c.pontryagin_residual_v,
            from_a.sim.end.energy_j / J_PER_WH,
            from_a.pontryagin_residual_v,
            100.0 * (ec - e) / ec.abs(),
            h.value_j(&route, 0.0, 0.0, 0.0) / J_PER_WH,
            h.eq28_j(&route, 0.0, 0.0, 0.0) / J_PER_WH,
        );
        let diff = r.energy_wh - e;
        let tol = (0.01 * e.abs()).max(0.05);
        std::println!(
            "T4 | {d} | {e:.4} | {:.4} | {:+.4} Wh ({:+.2} %) {} | {} | {:.2} | {:.1} | {:.1} |",
            r.energy_wh,
            diff,
            100.0 * diff / e.abs(),
            if diff.abs() <= tol { "✓" } else { "✗" },
            r.nodes_expanded,
            r.distance_m,
            astar_s * 1e3,
            exact_s,
        );
    }
}

/// Diagnostic: A* with settings from the environment (`DS`, `DX2`, `DU`, `VC`, `CF`,
/// `BAND`, `FI`, `TT`, `MS`, `W`, `ONLY`, `RAW`), against the exact optima of Table 3.
#[test]
#[ignore]
fn explore() {
    let m = BikeModel::paper();
    let env = |k: &str, d: f64| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(d)
    };
    let only: f64 = env("ONLY", 0.0);
    for &(d, e) in &[
        (250.0, 0.6030),
        (500.0, 0.0921),
        (1000.0, 9.7077),
        (2000.0, 17.7979),
        (3000.0, 37.7364),
        (5000.0, f64::NAN),
        (10000.0, f64::NAN),
    ] {
        if only > 0.0 && d != only {
            continue;
        }
        let (route, t) = ride(d);
        let base = default_settings(&m);
        let s = AstarSettings {
            ds_m: env("DS", base.ds_m),
            dx2_rad_s: env("DX2", base.dx2_rad_s),
            du_v: env("DU", base.du_v),
            weight: env("W", 1.0),
            voltage_cell_v: env("VC", base.voltage_cell_v),
            time_tol_s: env("TT", base.time_tol_s),
            coarse_factor: env("CF", base.coarse_factor),
            band_rad_s: env("BAND", base.band_rad_s),
            fine_price_iterations: env("FI", base.fine_price_iterations as f64) as usize,
            max_step_s: env("MS", base.max_step_s),
            ..base
        };
        let t0 = std::time::Instant::now();
        if env("RAW", 0.0) > 0.0 {
            let search = Search::new(&m, &route, t, d, s);
            let r = search.run().unwrap();
            std::println!(
                "d {d} {:.4} exp {} iters {} price {:.2} graph T {:.2} {:?}",
                r.sim.end.energy_j / J_PER_WH,
                r.nodes_expanded,
                r.price_iterations,
                r.price_w,
                r.graph_time_s,
                t0.elapsed()
            );
            continue;
        }
        match plan_profile(&m, &route, t, V_KMH, &s, false, Cancel::NEVER) {
            Ok(r) => std::println!(
                "d {d} {:.4} ({:+.2} %, {:+.4} Wh) exp {} gen {} h0 {:.4} graph {:.4} dist {:.4} {:?}",
                r.energy_wh,
                100.0 * (r.energy_wh - e) / e,
                r.energy_wh - e,
                r.nodes_expanded,
                r.nodes_generated,
                r.heuristic_start_wh,
                r.graph_energy_wh,
                r.distance_m,
                t0.elapsed()
            ),
            Err(err) => std::println!("d {d} {err}"),
        }
    }
}

#[test]
fn an_edge_is_what_its_knots_cost_on_a_fine_simulation() {
    // An edge integrates the piecewise-affine voltage it reports (a ramp to its level,
    // possibly held before the crossing) with a few RK4 steps and a Hermite crossing:
    // re-simulating those knots 1000× finer must land on the layer with the same
    // energy, so the graph costs what the returned control costs.
    let m = BikeModel::paper();
    let (route, t) = ride(250.0);
    let search = Search::new(&m, &route, t, 250.0, default_settings(&m));
    let mut checked = 0;
    for &(x, v) in &[
        (0.0, 0.5),
        (30.0, 5.0),
        (30.0, 12.0),
        (100.0, 12.0),
        (200.0, 15.0),
    ] {
        for ua in [0.0, 12.0, 20.0, 40.0] {
            for ub in [0.0, 12.0, 20.0, 40.0] {
                let x1 = x / m.wheel_radius_m;
                let target = (x + 10.0) / m.wheel_radius_m;
                let Some(end) = search.edge(x1, v, ua, ub, target) else {
                    continue;
                };
                let mut knots = vec![(0.0, ua)];
                if let Some(r) = end.ramp_s {
                    knots.push((r, ub));
                }
                knots.push((end.state.t_s, end.voltage_v));
                let mut st = SimState {
                    t_s: 0.0,
                    x1_rad: x1,
                    x2_rad_s: v,
                    energy_j: 0.0,
                };
                for w in knots.windows(2) {
                    m.advance(&route, &mut st, w[0].1, w[1].1, w[1].0 - w[0].0, 1000);
                }
                let dx_m = (st.x1_rad - target) * m.wheel_radius_m;
                let de_j = st.energy_j - end.state.energy_j;
                assert!(dx_m.abs() < 0.02, "s {x} v {v} {ua}->{ub}: off by {dx_m} m");
                assert!(
                    de_j.abs() < 0.5 + 5e-3 * end.state.energy_j.abs(),
                    "s {x} v {v} {ua}->{ub}: energy off by {de_j} J"
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 50, "{checked}");
}

/// One series of a plot: name, colour, points.
type Series = (&'static str, &'static str, Vec<(f64, f64)>);

/// A two-panel SVG (voltage and speed against time), like the paper's Figs. 12–15.
fn plot_svg(title: &str, t_end: f64, volts: &[Series], speeds: &[Series]) -> std::string::String {
    use core::fmt::Write;
    let (w, h, left, right) = (900.0, 640.0, 60.0, 20.0);
    let mut out = std::string::String::new();
    let _ = write!(
        out,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12"><rect width="100%" height="100%" fill="white"/><text x="{}" y="20" text-anchor="middle" font-size="15">{title}</text>"#,
        w / 2.0
    );
    let panels = [
        (volts, 40.0, 290.0, 42.0, "voltage (V)"),
        (speeds, 340.0, 590.0, 35.0, "speed (km/h)"),
    ];
    for (series, top, bottom, y_max, label) in panels {
        let x = |t: f64| left + (w - left - right) * t / t_end;
        let y = |v: f64| bottom - (bottom - top) * v.clamp(0.0, y_max) / y_max;
        let _ = write!(
            out,
            r#"<rect x="{left}" y="{top}" width="{}" height="{}" fill="none" stroke="black"/><text x="15" y="{}" transform="rotate(-90 15 {})" text-anchor="middle">{label}</text>"#,
            w - left - right,
            bottom - top,
            0.5 * (top + bottom),
            0.5 * (top + bottom)
        );
        for k in 0..=5 {
            let v = y_max * k as f64 / 5.0;
            let t = t_end * k as f64 / 5.0;
            let _ = write!(
                out,
                r#"<text x="{}" y="{}" text-anchor="end">{v:.0}</text><text x="{}" y="{}" text-anchor="middle">{t:.0} s</text>"#,
                left - 4.0,
                y(v) + 4.0,
                x(t),
                bottom + 15.0
            );
        }
        for (i, (name, colour, pts)) in series.iter().enumerate() {
            let mut d = std::string::String::new();
            for (k, &(t, v)) in pts.iter().enumerate() {
                let _ = write!(
                    d,
                    "{}{:.1},{:.1}",
                    if k == 0 { "M" } else { " L" },
                    x(t),
                    y(v)
                );
            }
            let _ = write!(
                out,
                r#"<path d="{d}" fill="none" stroke="{colour}" stroke-width="1.5"/><text x="{}" y="{}" fill="{colour}">{name}</text>"#,
                w - right - 140.0,
                top + 16.0 + 15.0 * i as f64
            );
        }
    }
    out.push_str("</svg>\n");
    out
}

/// Draws docs/img/plan-{250,500,1000,2000}m.svg: voltage and speed of A* (default
/// settings), the exact optimum and the best constant voltage (like the paper's
/// Figs. 12–15). `cargo test --release -p ems-core --lib plan::tests::plots --
/// --ignored` from the crate directory.
#[test]
#[ignore]
fn plots() {
    let m = BikeModel::paper();
    for &d in &[250.0, 500.0, 1000.0, 2000.0] {
        let (route, t) = ride(d);
        let r = plan_profile(
            &m,
            &route,
            t,
            V_KMH,
            &default_settings(&m),
            true,
            Cancel::NEVER,
        )
        .unwrap();
        let as_control = |c: &ControlReport| Control {
            t_s: c.t_s.clone(),
            voltage_v: c.voltage_v.clone(),
        };
        let uc = r.constant_voltage_v.unwrap();
        let constant = Control {
            t_s: (0..=200).map(|k| t * k as f64 / 200.0).collect(),
            voltage_v: vec![uc; 201],
        };
        let controls = [
            ("A*", "red", as_control(&r.control)),
            (
                "exact",
                "blue",
                as_control(r.exact_control.as_ref().unwrap()),
            ),
            ("constant", "black", constant),
        ];
        let mut volts = Vec::new();
        let mut speeds = Vec::new();
        for (name, colour, c) in controls {
            let sim = model::simulate(&m, &route, &c, model::FINE_DT_S);
            volts.push((
                name,
                colour,
                c.t_s
                    .iter()
                    .copied()
                    .zip(c.voltage_v.iter().copied())
                    .collect(),
            ));
            speeds.push((
                name,
                colour,
                c.t_s
                    .iter()
                    .copied()
                    .zip(sim.knot_speed_mps.iter().map(|v| v * 3.6))
                    .collect(),
            ));
        }
        let title = std::format!(
            "{d:.0} m in {t:.0} s: A* {:.3} Wh, exact {:.3} Wh, constant {:.3} Wh",
            r.energy_wh,
            r.exact_energy_wh.unwrap(),
            r.constant_energy_wh.unwrap()
        );
        let svg = plot_svg(&title, t, &volts, &speeds);
        std::fs::write(std::format!("../docs/img/plan-{d:.0}m.svg"), svg).unwrap();
    }
}

/// A raised [`Cancel`] stops every stage of the planner (A*, its DP form, the best
/// constant voltage, the direct method, the whole plan) with a cancellation, never
/// with a result; a flag that is not raised changes nothing.
#[test]
fn a_raised_cancel_flag_stops_every_stage_of_the_planner() {
    let m = BikeModel::paper();
    let (route, t) = ride(300.0);
    let raised = AtomicBool::new(true);
    let stop = Cancel::on(&raised);
    let search = || Search::new(&m, &route, t, 300.0, default_settings(&m));
    assert_eq!(
        search().with_cancel(stop).run().unwrap_err(),
        SearchFailure::Cancelled
    );
    assert_eq!(
        search()
            .with_cancel(stop)
            .run_priced_dp(50.0, 0.0, 0.0)
            .unwrap_err(),
        SearchFailure::Cancelled
    );
    assert!(best_constant(&m, &route, t, 300.0, stop).is_none());
    let (uc, _) = best_constant(&m, &route, t, 300.0, Cancel::NEVER).unwrap();
    let settings = ExactSettings::default();
    let start = Control::constant(uc, t);
    assert!(solve_exact(&m, &route, t, 300.0, &start, &settings, stop).is_none());
    let s = default_settings(&m);
    assert_eq!(
        plan_profile(&m, &route, t, V_KMH, &s, true, stop).unwrap_err(),
        PlanError::Cancelled
    );
    let lowered = AtomicBool::new(false);
    assert_eq!(
        plan_profile(&m, &route, t, V_KMH, &s, true, Cancel::on(&lowered)).unwrap(),
        plan_profile(&m, &route, t, V_KMH, &s, true, Cancel::NEVER).unwrap(),
        "a flag nobody raises is not looked at in any way that changes the plan"
    );
}

/// The flag raised from another thread while A* runs (the way fleetd raises it)
/// stops the search part-way: one priced search over 1.5 km, which has no check but
/// the one inside its loop, ends cancelled although the same search runs to a path
/// when nobody raises the flag. The flag goes up after 20 ms of a search of
/// half a million nodes (seconds).
#[test]
fn a_cancel_raised_from_another_thread_stops_a_running_search() {
    let m = BikeModel::paper();
    let (route, t) = ride(1500.0);
    // Without its heuristic A* is Dijkstra's search: many more nodes, the same checks.
    let settings = AstarSettings {
        heuristic: HeuristicKind::Zero,
        ..default_settings(&m)
    };
    let search = Search::new(&m, &route, t, 1500.0, settings);
    let whole = search.run_priced(50.0).unwrap();
    assert!(
        whole.nodes_expanded > 200 * CANCEL_CHECK_NODES,
        "{} nodes: too short a search to stop part-way",
        whole.nodes_expanded
    );
    let raised = AtomicBool::new(false);
    let search = search.with_cancel(Cancel::on(&raised));
    let r = std::thread::scope(|scope| {
        let planner = scope.spawn(|| search.run_priced(50.0));
        std::thread::sleep(std::time::Duration::from_millis(20));
        raised.store(true, core::sync::atomic::Ordering::Relaxed);
        planner.join().unwrap()
    });
    assert_eq!(r.unwrap_err(), SearchFailure::Cancelled);
}
