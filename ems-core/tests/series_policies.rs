//! The series-bike policies on synthetic tracks (series paper, Section 6):
//! targets met, π_s beats π_b, π_1 ≤ π_2(best p̂₁) ≤ π_s, the fit of Eq. (10),
//! and π_1 no longer leaving its effort for after the end now that every
//! ride is charged with its heart-rate tail (`sim.rs`); that test prints the
//! indices table (Φ, ‖HR‖∞, Γ_SoC) of every policy on T1–T3.
//!
//! Targets: our synthetic tracks are lighter than the recorded ones (their
//! maximum-assistance SoC is ≈ 62 % on T1, not 37.2 %), so T1 uses the
//! intermediate 68 % (the middle of 75 % and 62 %, as the paper's 55 % is the
//! middle of 75 % and 37.2 %); T2 uses the paper's 71 % (ours is feasible
//! down to ≈ 69 %); T3 uses 65 %.

use ems_core::series::SeriesParams;
use ems_core::series::baseline::{BaselineConfig, BaselinePolicy};
use ems_core::series::causal::{CausalConfig, CausalPolicy, DEFAULT_OMEGA_C_RAD_PER_S};
use ems_core::series::hamiltonian::{HamiltonianPolicy, PhiFit, fit_phi_urban};
use ems_core::series::optimal::{best_constant_p1, solve_optimum};
use ems_core::series::reference::{RouteInput, RoutePlan, plan_route};
use ems_core::series::sim::{SimResult, phi_pct, simulate};
use ems_core::series::track::{Track, TrackId, synthetic};

const SOC0: f64 = 0.75;

/// The φ fit used to tune π_s: P_m over 0–300 W, p̂₁ over 0–5 bpm²/W (where π_s operates).
fn phi(p: &SeriesParams) -> PhiFit {
    fit_phi_urban(p, 0.6)
}

fn plan(p: &SeriesParams, t: &Track, target: f64, known: bool) -> RoutePlan {
    plan_route(
        p,
        &RouteInput {
            slope_rad: &t.route_slope_rad,
            step_m: t.route_step_m,
            duration_s: t.duration_s(),
            soc_start: SOC0,
            soc_target: target,
            elevation_known: known,
        },
    )
    .unwrap()
}

fn run_causal(p: &SeriesParams, t: &Track, target: f64, known: bool) -> SimResult {
    let plan = plan(p, t, target, known);
    let cfg = CausalConfig::new(
        p,
        &phi(p),
        plan.motor_power_avg_w,
        t.duration_s(),
        SOC0,
        target,
        DEFAULT_OMEGA_C_RAD_PER_S,
    )
    .unwrap();
    simulate(
        p,
        t,
        SOC0,
        &|d| plan.soc_at(d),
        &mut CausalPolicy::new(*p, cfg),
    )
}

fn run_baseline(p: &SeriesParams, t: &Track, target: f64) -> SimResult {
    let d = *t.distance_m().last().unwrap();
    let cfg = BaselineConfig::new(SOC0, target, d).unwrap();
    simulate(p, t, SOC0, &|_| SOC0, &mut BaselinePolicy::new(*p, cfg))
}

/// T4's target: SoC(0) minus 60 % of the depletion with P_g = 0 (Section 7:
/// 4.5 % of the 7.5 % the battery alone would use).
fn t4_target(p: &SeriesParams) -> f64 {
    let t = synthetic(TrackId::T4, 7);
    let r = simulate(p, &t, SOC0, &|_| SOC0, &mut HamiltonianPolicy::new(*p, 0.0));
    SOC0 - 0.6 * (SOC0 - r.final_soc())
}

#[test]
fn phi_fit_of_eq10_is_close_on_the_operating_range() {
    let p = SeriesParams::default();
    let f = phi(&p);
    println!("{f:?}");
    // Measured: R² 0.78, RMS 17 W. P_g*(p̂₁) is concave (it inverts the
    // sigmoid's slope), so a law linear in p̂₁ cannot do much better.
    assert!(f.r2 > 0.75 && f.rms_w < 20.0, "{f:?}");
    assert!(f.phi2 > 0.0 && f.phi(150.0) > 0.0);
}

#[test]
fn pi_s_meets_the_target_on_the_hilly_tracks() {
    let p = SeriesParams::default();
    for (id, target) in [
        (TrackId::T1, 0.68),
        (TrackId::T2, 0.71),
        (TrackId::T3, 0.65),
    ] {
        let t = synthetic(id, 7);
        let r = run_causal(&p, &t, target, true);
        println!(
            "{id:?} pi_s: SoC(T) {:.4} Γ {:.1} % ‖HR‖∞ {:.1}",
            r.final_soc(),
            r.gamma_soc_pct(&p, target),
            r.hr_peak_bpm
        );
        // Within 1 % of charge (measured: +0.57, +0.48, +0.14 %).
        assert!(
            (r.final_soc() - target).abs() < 0.01,
            "{id:?}: {}",
            r.final_soc()
        );
        assert!(r.soc.iter().all(|&s| (p.soc_min..=p.soc_max).contains(&s)));
    }
}

#[test]
fn pi_b_meets_the_target_where_the_end_of_the_route_lets_it() {
    let p = SeriesParams::default();
    // T3 (five hills, flat end; measured miss +0.1 % of charge) and T4 (flat,
    // 60 % of its largest depletion, as Section 7's −4.5 % is 60 % of its
    // −7.5 %; measured miss +0.27 %).
    let t4 = t4_target(&p);
    for (id, target, tol) in [(TrackId::T3, 0.65, 0.003), (TrackId::T4, t4, 0.004)] {
        let t = synthetic(id, 7);
        let r = run_baseline(&p, &t, target);
        println!("{id:?} pi_b: SoC(T) {:.4}", r.final_soc());
        assert!(
            (r.final_soc() - target).abs() < tol,
            "{id:?}: {}",
            r.final_soc()
        );
    }
}

#[test]
fn pi_s_costs_far_less_than_pi_b_on_hilly_tracks() {
    let p = SeriesParams::default();
    for (id, target) in [(TrackId::T2, 0.71), (TrackId::T3, 0.65)] {
        let t = synthetic(id, 7);
        let rb = run_baseline(&p, &t, target);
        let rs = run_causal(&p, &t, target, true);
        let phi_s = phi_pct(rs.cost, rb.cost);
        println!(
            "{id:?}: Φ(π_s) {phi_s:.1} %, ‖HR‖∞ π_s {:.1} π_b {:.1}, Γ π_s {:.1} π_b {:.1}",
            rs.hr_peak_bpm,
            rb.hr_peak_bpm,
            rs.gamma_soc_pct(&p, target),
            rb.gamma_soc_pct(&p, target)
        );
        // The paper's main claim (Tables 3–4): Φ < 100 %. Measured 7.7 % (T2)
        // and 28.7 % (T3).
        assert!(phi_s < 50.0, "{id:?}: Φ = {phi_s}");
        assert!(rs.hr_peak_bpm < rb.hr_peak_bpm);
    }
}

#[test]
fn optimum_is_below_the_best_constant_co_state_which_is_below_pi_s() {
    let p = SeriesParams::default();
    // Measured Φ (with the heart-rate tail and above rest, sim.rs): T2 4.7 %
    // < 4.9 % < 7.7 %, T1 10.2 % < 10.3 % < 17.6 %. Before the tail was
    // charged π_1 was 3–6 % below π_2*, most of it a burst at the end whose
    // heart rate came after T; now the margin is what planning buys: a few
    // per cent on T2, a fraction of one on T1 (where π_2* already keeps HR
    // near rest).
    for (id, target) in [(TrackId::T2, 0.71), (TrackId::T1, 0.68)] {
        let t = synthetic(id, 7);
        let opt = solve_optimum(&p, &t, SOC0, target, 4, 200);
        let best = best_constant_p1(&p, &t, SOC0, target);
        let rs = run_causal(&p, &t, target, true);
        let rb = run_baseline(&p, &t, target);
        for (name, r) in [
            ("pi_1", &opt.result),
            ("pi_2*", &best.result),
            ("pi_s", &rs),
            ("pi_b", &rb),
        ] {
            println!(
                "{id:?} {name}: Φ {:.1} % ‖HR‖∞ {:.1} Γ {:.2} % SoC(T) {:.4}",
                phi_pct(r.cost, rb.cost),
                r.hr_peak_bpm,
                r.gamma_soc_pct(&p, target),
                r.final_soc()
            );
        }
        // The optimum meets the terminal constraint (augmented Lagrangian).
        let soc_t = opt.result.final_soc();
        assert!((soc_t - target).abs() < 1e-3, "{id:?}: {soc_t}");
        assert!((best.result.final_soc() - target).abs() < 1e-4);
        assert!(
            opt.result.cost < best.result.cost,
            "{id:?}: {} {}",
            opt.result.cost,
            best.result.cost
        );
        assert!(
            best.result.cost <= rs.cost * 1.02,
            "{id:?}: {} {}",
            best.result.cost,
            rs.cost
        );
    }
}

#[test]
fn without_elevation_pi_s_still_meets_a_flat_route_target() {
    let p = SeriesParams::default();
    let t = synthetic(TrackId::T4, 7);
    let target = t4_target(&p);
    let rs = run_causal(&p, &t, target, false);
    let rb = run_baseline(&p, &t, target);
    println!(
        "T4: π_s SoC(T) {:.4} Φ {:.1} % ‖HR‖∞ {:.1}; π_b ‖HR‖∞ {:.1}",
        rs.final_soc(),
        phi_pct(rs.cost, rb.cost),
        rs.hr_peak_bpm,
        rb.hr_peak_bpm
    );
    println!("T4 target {target:.4}");
    assert!(
        (rs.final_soc() - target).abs() < 0.005,
        "{}",
        rs.final_soc()
    );
    assert!(rs.cost < rb.cost);
}

/// One policy's indices: Φ (%), ‖HR‖∞ (bpm), Γ_SoC (%).
fn indices(p: &SeriesParams, r: &SimResult, rb: &SimResult, target: f64) -> (f64, f64, f64) {
    (
        phi_pct(r.cost, rb.cost),
        r.hr_peak_bpm,
        r.gamma_soc_pct(p, target),
    )
}

/// Mean of a slice.
fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Time of the peak HR relative to the end T (negative: before T), s.
fn peak_time_from_end_s(r: &SimResult, dt_s: f64) -> f64 {
    let n = r.hr_bpm.len() - 1;
    let all = r.hr_bpm.iter().chain(&r.hr_tail_bpm);
    let (k, _) = all
        .enumerate()
        .fold((0, f64::MIN), |b, (k, &h)| if h > b.1 { (k, h) } else { b });
    (k as f64 - n as f64) * dt_s
}

#[test]
fn pi_1_no_longer_saves_its_effort_for_after_the_end() {
    // With the heart-rate tail charged (sim.rs), π_1 has no reason to burst
    // at the end. Before the fix, on seed 7: last-60-s P_g 358 W on T2, and
    // ‖HR‖∞ of π_1 111.0 / 108.4 / 121.6 bpm on T1 / T2 / T3 against π_2*'s
    // 65.7 / 89.1 / 97.4, at the last sample.
    let p = SeriesParams::default();
    for (id, target) in [
        (TrackId::T1, 0.68),
        (TrackId::T2, 0.71),
        (TrackId::T3, 0.65),
    ] {
        let t = synthetic(id, 7);
        let opt = solve_optimum(&p, &t, SOC0, target, 4, 200);
        let best = best_constant_p1(&p, &t, SOC0, target);
        let rs = run_causal(&p, &t, target, true);
        let rf = run_causal(&p, &t, target, false);
        let rb = run_baseline(&p, &t, target);
        for (name, r) in [
            ("pi_1", &opt.result),
            ("pi_2*", &best.result),
            ("pi_s", &rs),
            ("pi_s flat", &rf),
            ("pi_b", &rb),
        ] {
            let (phi, peak, gamma) = indices(&p, r, &rb, target);
            println!(
                "{id:?} {name}: Φ {phi:.1} % ‖HR‖∞ {peak:.1} Γ {gamma:.2} % tail {:.0} ({:.1} %) peak at T{:+.0} s",
                r.tail_cost,
                100.0 * r.tail_cost / r.cost,
                peak_time_from_end_s(r, t.dt_s)
            );
        }
        let g = &opt.result.gen_w;
        let (all, last) = (mean(g), mean(&g[g.len() - 60..]));
        println!("{id:?} pi_1: P_g mean {all:.1} W, last 60 s {last:.1} W");
        // No burst at the end (measured 24 / 34 / 69 W against means of
        // 13 / 22 / 40 W; before the fix 358 W on T2).
        assert!(last < all + 50.0, "{id:?}: {last} vs {all}");
        // π_1's peak HR is not above π_2*'s by more than a few bpm (measured
        // +1.2, −0.6, −5.6 bpm; before the fix +45, +19, +24).
        let (peak_1, peak_2) = (opt.result.hr_peak_bpm, best.result.hr_peak_bpm);
        assert!(peak_1 < peak_2 + 3.0, "{id:?}: {peak_1} vs {peak_2}");
        // And π_1 stays the lower bound of the comparison.
        assert!(opt.result.cost <= best.result.cost && best.result.cost <= rs.cost * 1.02);
    }
}
