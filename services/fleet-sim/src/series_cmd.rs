//! `fleet-sim series`: the series-hybrid (chainless) e-bike experiments of the
//! series paper (Guanetti et al., Sections 6–7, Tables 3–7, Figs. 8–12) on the
//! synthetic tracks T1–T4 of `ems_core::series::track`.
//!
//! For each final-SoC target it rides the track with
//! - `pi_1`: the acausal optimum ([`solve_optimum`], direct method);
//! - `pi_2`: π_2 with the best constant co-state p̂₁ (the start of π_1's
//!   solver, [`ems_core::series::optimal::best_constant_p1`]);
//! - `pi_s`: the causal policy with the route-based SoC reference built with
//!   the elevation known (Section 5.3, Tables 3–4 and 6), and/or `pi_s_flat`,
//!   the same with the flat-route reference (Section 6.3, Table 5);
//! - `pi_b`: the baseline PI on a distance ramp (Section 4), the reference of
//!   Φ (Eq. (17)), so its Φ is 100 by definition;
//! - `pi_b_route` and/or `pi_b_flat`: the same PI fed π_s's reference (with
//!   the elevation known, or planned flat), as Section 6.3 compares the two
//!   power splits on one SoC° (Tables 5–6); in the JSON, not in the plots.
//!
//! and reports per target and policy Φ(HR) (Eq. 17), ‖HR‖∞ (Eq. 18), Γ_SoC
//! (Eq. 19), SoC(T), the cumulated cost, the energy generated (P_g, at the
//! generator's output) and produced by the cyclist (P_c = P_g/η_g), the net
//! battery energy (∫P_b dt, positive in discharge), the friction-brake energy
//! and the traction not served, plus the track's statistics next to Table 2
//! and the feasible target range.
//!
//! # Usage
//!
//! ```text
//! fleet-sim series --track T2 --json                  # default targets, elevation known
//! fleet-sim series --track T3 --elevation both        # Tables 5–6: flat and known reference
//! fleet-sim series --track T1 --targets 0.62,0.68,0.75 --out target/series
//! fleet-sim series --track T4 --opt-inner 50 --json   # a quicker (less converged) π_1
//! ```
//!
//! Default targets: on T1–T3 the three scenarios of Tables 3–4 — maximum
//! assistance (the SoC reached with no pedalling, i.e. π_2 with p̂₁ = 0, which
//! asks the cyclist only what the battery's 250 W cannot cover), the
//! intermediate value (the midpoint between that and SoC(0), like the paper's
//! 55 % on T1 and 71 % on T2) and charge sustenance (SoC(0)); on T4 the single
//! target of Section 7, SoC(0) minus 60 % of the no-pedalling depletion (the
//! paper's −4.5 % of −7.5 %). `--targets` replaces them; a target below the
//! no-pedalling SoC is run but flagged `"feasible": false` (no policy can
//! reach it).
//!
//! `--json` prints exactly one JSON object on stdout; progress goes to stderr.
//! `--out DIR` writes, per target, `series_<track>_soc<target>.svg` (speed,
//! elevation, P_b, HR and SoC with its references against time, one line per
//! policy, like Figs. 8–9) and `series_<track>_soc<target>.csv` (the full 1 s
//! time series). Every bad input (unknown track, target outside 0..1, below
//! SoC_min or above SoC_max, SoC(0) outside the battery's bounds, empty target
//! list, an `--out` that cannot be created, iteration counts out of range) is
//! refused before any computation with a message and a non-zero exit.
//!
//! The energies are sums of `SimResult`'s per-step powers; the friction-brake
//! energy and the elevation profile come from ems-core (`SimResult::
//! friction_brake_j`, `Track::elevation_m`).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use ems_core::series::SeriesParams;
use ems_core::series::baseline::{BaselineConfig, BaselinePolicy};
use ems_core::series::causal::{CausalConfig, CausalPolicy, DEFAULT_OMEGA_C_RAD_PER_S};
use ems_core::series::hamiltonian::{HamiltonianPolicy, PhiFit, fit_phi_urban};
use ems_core::series::optimal::solve_optimum;
use ems_core::series::reference::{RouteInput, RoutePlan, plan_route};
use ems_core::series::sim::{SimResult, phi_pct, simulate};
use ems_core::series::track::{Track, TrackId, TrackStats, synthetic, table2};
use serde_json::{Map, Value, json};

use crate::plot::{self, Panel};

/// Which SoC reference π_s rides with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Elevation {
    /// The route-based reference with the elevation profile (Tables 3–4, 6).
    Known,
    /// The reference of a flat route of the same length (Table 5).
    Flat,
    /// Both (two π_s rows: `pi_s` and `pi_s_flat`).
    Both,
}

/// Arguments of `fleet-sim series`.
#[derive(Debug, Args)]
pub struct SeriesArgs {
    /// Synthetic track of the series paper's Table 2: T1, T2, T3 or T4.
    #[arg(long, value_parser = parse_track)]
    pub track: TrackId,
    /// Seed of the synthetic track (the rider's pace wobble; T4's trip).
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// SoC(0), fraction (within the battery's bounds, 0.20 to 0.90).
    #[arg(long, default_value_t = 0.75, allow_negative_numbers = true)]
    pub soc_start: f64,
    /// Final-SoC targets SoC°(T), fractions, comma separated (e.g. 0.62,0.68,0.75).
    /// Default on T1-T3: the no-pedalling SoC (maximum assistance), the midpoint
    /// between it and SoC(0) (the paper's "intermediate value") and SoC(0)
    /// (charge sustenance), as in Tables 3-4; on T4: SoC(0) minus 60 % of the
    /// no-pedalling depletion (Section 7).
    #[arg(long, allow_hyphen_values = true)]
    pub targets: Option<String>,
    /// SoC reference of π_s: `known` elevation, `flat` route, or `both`.
    #[arg(long, value_enum, default_value = "known")]
    pub elevation: Elevation,
    /// Augmented-Lagrangian rounds of π_1's solver (1 to 20).
    #[arg(long, default_value_t = 4)]
    pub opt_outer: usize,
    /// Projected-gradient iterations per round of π_1's solver (1 to 10000).
    #[arg(long, default_value_t = 200)]
    pub opt_inner: usize,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Write per target an SVG like Figs. 8-9 and the CSV time series into DIR.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The φ fit used to tune π_s (as `ems-core/tests/series_policies.rs`):
/// P_m over 0–300 W and p̂₁ over 0–5 bpm²/W, where π_s operates, at SoC 0.6.
fn phi(p: &SeriesParams) -> PhiFit {
    fit_phi_urban(p, 0.6)
}

fn parse_track(s: &str) -> Result<TrackId, String> {
    match s.to_ascii_uppercase().as_str() {
        "T1" => Ok(TrackId::T1),
        "T2" => Ok(TrackId::T2),
        "T3" => Ok(TrackId::T3),
        "T4" => Ok(TrackId::T4),
        _ => Err(format!(
            "unknown track `{s}` (expected T1, T2, T3 or T4 of Table 2)"
        )),
    }
}

fn track_name(id: TrackId) -> &'static str {
    match id {
        TrackId::T1 => "T1",
        TrackId::T2 => "T2",
        TrackId::T3 => "T3",
        TrackId::T4 => "T4",
    }
}

const OUTER_RANGE: (usize, usize) = (1, 20);
const INNER_RANGE: (usize, usize) = (1, 10_000);

/// Parse `--targets`: a non-empty comma-separated list of fractions.
fn parse_targets(text: &str) -> Result<Vec<f64>> {
    let mut out = Vec::new();
    for part in text.split(',') {
        let part = part.trim();
        if part.is_empty() {
            bail!("--targets: empty entry in `{text}` (give fractions like 0.62,0.68,0.75)");
        }
        let v: f64 = part
            .parse()
            .with_context(|| format!("--targets: `{part}` is not a number"))?;
        out.push(v);
    }
    if out.is_empty() {
        bail!("--targets: no target given");
    }
    Ok(out)
}

/// Check one SoC value against 0..1 and the battery's bounds.
fn check_soc(what: &str, v: f64, p: &SeriesParams) -> Result<()> {
    if !v.is_finite() || !(0.0..=1.0).contains(&v) {
        bail!("{what} {v} is outside 0..1 (a fraction: 0.75 is 75 %)");
    }
    if v < p.soc_min {
        bail!(
            "{what} {v} is below the battery's lower SoC bound {}",
            p.soc_min
        );
    }
    if v > p.soc_max {
        bail!(
            "{what} {v} is above the battery's upper SoC bound {}",
            p.soc_max
        );
    }
    Ok(())
}

/// Everything validated before any computation.
struct Checked {
    targets: Option<Vec<f64>>,
}

fn validate(a: &SeriesArgs, p: &SeriesParams) -> Result<Checked> {
    check_soc("--soc-start", a.soc_start, p)?;
    let targets = match &a.targets {
        Some(text) => {
            let t = parse_targets(text)?;
            for &x in &t {
                check_soc("target", x, p)?;
            }
            // Each target has its own files, named to 0.1 % of charge.
            for (i, &x) in t.iter().enumerate() {
                if let Some(&y) = t[..i]
                    .iter()
                    .find(|&&y| format!("{x:.3}") == format!("{y:.3}"))
                {
                    bail!("--targets: {y} and {x} are the same target to 0.1 % of charge");
                }
            }
            Some(t)
        }
        None => None,
    };
    if !(OUTER_RANGE.0..=OUTER_RANGE.1).contains(&a.opt_outer) {
        bail!(
            "--opt-outer must be {} to {}, got {}",
            OUTER_RANGE.0,
            OUTER_RANGE.1,
            a.opt_outer
        );
    }
    if !(INNER_RANGE.0..=INNER_RANGE.1).contains(&a.opt_inner) {
        bail!(
            "--opt-inner must be {} to {}, got {}",
            INNER_RANGE.0,
            INNER_RANGE.1,
            a.opt_inner
        );
    }
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("--out: cannot create {}", dir.display()))?;
        // A directory we cannot write into fails here, not after minutes of work.
        let probe = dir.join(".fleet-sim-series-probe");
        std::fs::write(&probe, b"")
            .with_context(|| format!("--out: cannot write into {}", dir.display()))?;
        let _ = std::fs::remove_file(&probe);
    }
    Ok(Checked { targets })
}

/// The route plan for π_s (Section 5.3).
fn plan(p: &SeriesParams, t: &Track, soc0: f64, target: f64, known: bool) -> Result<RoutePlan> {
    plan_route(
        p,
        &RouteInput {
            slope_rad: &t.route_slope_rad,
            step_m: t.route_step_m,
            duration_s: t.duration_s(),
            soc_start: soc0,
            soc_target: target,
            elevation_known: known,
        },
    )
    .context("SoC reference")
}

fn run_causal(
    p: &SeriesParams,
    t: &Track,
    fit: &PhiFit,
    soc0: f64,
    target: f64,
    plan: &RoutePlan,
) -> Result<SimResult> {
    let cfg = CausalConfig::new(
        p,
        fit,
        plan.motor_power_avg_w,
        t.duration_s(),
        soc0,
        target,
        DEFAULT_OMEGA_C_RAD_PER_S,
    )
    .context("tuning π_s")?;
    Ok(simulate(
        p,
        t,
        soc0,
        &|d| plan.soc_at(d),
        &mut CausalPolicy::new(*p, cfg),
    ))
}

fn baseline_config(t: &Track, soc0: f64, target: f64) -> Result<BaselineConfig> {
    let d = t.distance_m().last().copied().unwrap_or(0.0);
    BaselineConfig::new(soc0, target, d).context("π_b ramp")
}

/// SoC(T) with no pedalling asked: π_2 with p̂₁ = 0 (the cyclist gives only
/// what the battery's limits leave to serve): maximum assistance.
fn no_pedalling_soc(p: &SeriesParams, t: &Track, soc0: f64) -> f64 {
    simulate(p, t, soc0, &|_| soc0, &mut HamiltonianPolicy::new(*p, 0.0)).final_soc()
}

/// Default targets (see the module doc), rounded to 0.1 % of charge (the
/// no-pedalling one upwards, so it stays reachable). Starting at SoC_min the
/// no-pedalling SoC can lie above SoC(0) (the battery may not discharge, the
/// descents still charge it): then it is the only default.
fn default_targets(id: TrackId, soc0: f64, soc_np: f64, p: &SeriesParams) -> Vec<f64> {
    let r = |x: f64| (x * 1000.0).round() / 1000.0;
    let lo = ((soc_np * 1000.0).ceil() / 1000.0).clamp(p.soc_min, p.soc_max);
    let hi = soc0.max(lo);
    let mut v = match id {
        TrackId::T4 => vec![r(hi - 0.6 * (hi - soc_np)).max(lo)],
        _ => vec![lo, r(0.5 * (lo + hi)).clamp(lo, hi), hi],
    };
    v.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    v
}

/// One policy's ride and what the report says of it.
struct PolicyRun {
    name: &'static str,
    reference: &'static str,
    result: SimResult,
    extra: Map<String, Value>,
}

/// Energies of one ride, Wh.
struct Energies {
    generated_wh: f64,
    cyclist_wh: f64,
    battery_wh: f64,
    battery_regen_wh: f64,
    friction_wh: f64,
    shortfall_wh: f64,
    motor_wh: f64,
}

fn energies(p: &SeriesParams, t: &Track, r: &SimResult) -> Energies {
    let dt = t.dt_s;
    let wh = |j: f64| j / 3600.0;
    let generated: f64 = r.gen_w.iter().sum::<f64>() * dt;
    let battery: f64 = r.battery_w.iter().sum::<f64>() * dt;
    let regen: f64 = r.battery_w.iter().filter(|&&x| x < 0.0).sum::<f64>() * dt;
    Energies {
        generated_wh: wh(generated),
        cyclist_wh: wh(generated / p.generator_efficiency),
        battery_wh: wh(battery),
        battery_regen_wh: wh(-regen),
        friction_wh: wh(r.friction_brake_j),
        shortfall_wh: wh(r.shortfall_j),
        motor_wh: wh(r.motor_energy_j),
    }
}

fn stats_json(s: &TrackStats) -> Value {
    json!({
        "length_km": s.length_km,
        "duration_min": s.duration_min,
        "avg_speed_kmh": s.avg_speed_kmh,
        "max_speed_kmh": s.max_speed_kmh,
        "max_uphill_pct": s.max_uphill_pct,
        "max_downhill_pct": s.max_downhill_pct,
        "altitude_variation_m": s.altitude_variation_m,
    })
}

/// The rides and the report of one target.
struct TargetRun {
    target: f64,
    runs: Vec<PolicyRun>,
    plans: Vec<(&'static str, RoutePlan)>,
    ramp: BaselineConfig,
    json: Value,
}

#[allow(clippy::too_many_arguments)]
fn run_target(
    p: &SeriesParams,
    t: &Track,
    a: &SeriesArgs,
    fit: &PhiFit,
    soc_np: f64,
    target: f64,
) -> Result<TargetRun> {
    let t0 = Instant::now();
    let soc0 = a.soc_start;
    let ramp = baseline_config(t, soc0, target)?;
    let mut plans = Vec::new();
    if matches!(a.elevation, Elevation::Known | Elevation::Both) {
        plans.push(("known", plan(p, t, soc0, target, true)?));
    }
    if matches!(a.elevation, Elevation::Flat | Elevation::Both) {
        plans.push(("flat", plan(p, t, soc0, target, false)?));
    }
    eprintln!("target {target:.4}: π_b");
    let rb = simulate(p, t, soc0, &|_| soc0, &mut BaselinePolicy::new(*p, ramp));
    eprintln!(
        "target {target:.4}: π_1 ({} x {} iterations) and π_2 (best p̂₁)",
        a.opt_outer, a.opt_inner
    );
    let t_opt = Instant::now();
    let opt = solve_optimum(p, t, soc0, target, a.opt_outer, a.opt_inner);
    let opt_ms = t_opt.elapsed().as_secs_f64() * 1e3;
    let mut runs = Vec::new();
    let mut e1 = Map::new();
    e1.insert("lambda".into(), json!(opt.lambda));
    e1.insert("iterations".into(), json!(opt.iterations));
    e1.insert("elapsed_ms".into(), json!(opt_ms));
    runs.push(PolicyRun {
        name: "pi_1",
        reference: "none (acausal optimum)",
        result: opt.result,
        extra: e1,
    });
    let mut e2 = Map::new();
    e2.insert("p1_hat".into(), json!(opt.start.p1_hat));
    runs.push(PolicyRun {
        name: "pi_2",
        reference: "none (best constant co-state)",
        result: opt.start.result,
        extra: e2,
    });
    for (kind, pl) in &plans {
        eprintln!("target {target:.4}: π_s ({kind} elevation reference)");
        let r = run_causal(p, t, fit, soc0, target, pl)?;
        let mut e = Map::new();
        e.insert("reference_reachable".into(), json!(pl.target_reachable));
        let (name, reference) = if *kind == "known" {
            ("pi_s", "route, elevation known")
        } else {
            ("pi_s_flat", "route, flat (elevation unknown)")
        };
        runs.push(PolicyRun {
            name,
            reference,
            result: r,
            extra: e,
        });
    }
    runs.push(PolicyRun {
        name: "pi_b",
        reference: "distance ramp",
        result: rb,
        extra: Map::new(),
    });
    let base_cost = runs.last().map(|r| r.result.cost).unwrap_or(f64::NAN);
    // Section 6.3 also feeds π_b the references π_s rides on, to compare the
    // two power splits on the same SoC°. In the JSON only: the plots and the
    // CSV keep the five policies above (and Φ stays relative to π_b on its
    // ramp, the paper's baseline as Section 4 defines it).
    let mut same_reference = Vec::new();
    for (kind, pl) in &plans {
        eprintln!("target {target:.4}: π_b ({kind} elevation reference)");
        let mut follow = BaselinePolicy::new(*p, ramp.following());
        let r = simulate(p, t, soc0, &|d| pl.soc_at(d), &mut follow);
        let (name, reference) = if *kind == "known" {
            ("pi_b_route", "route, elevation known")
        } else {
            ("pi_b_flat", "route, flat (elevation unknown)")
        };
        same_reference.push(PolicyRun {
            name,
            reference,
            result: r,
            extra: Map::new(),
        });
    }
    let mut policies = Map::new();
    for run in runs.iter().chain(&same_reference) {
        let r = &run.result;
        let e = energies(p, t, r);
        let soc_lo = r.soc.iter().copied().fold(f64::INFINITY, f64::min);
        let soc_hi = r.soc.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let mut v = json!({
            "reference": run.reference,
            "phi_pct": phi_pct(r.cost, base_cost),
            "hr_peak_bpm": r.hr_peak_bpm,
            "gamma_soc_pct": r.gamma_soc_pct(p, target),
            "final_soc": r.final_soc(),
            "soc_min_reached": soc_lo,
            "soc_max_reached": soc_hi,
            "cost": r.cost,
            "generated_energy_wh": e.generated_wh,
            "cyclist_energy_wh": e.cyclist_wh,
            "battery_energy_wh": e.battery_wh,
            "battery_regen_wh": e.battery_regen_wh,
            "friction_brake_energy_wh": e.friction_wh,
            "shortfall_energy_wh": e.shortfall_wh,
            "motor_energy_wh": e.motor_wh,
        });
        if let Some(obj) = v.as_object_mut() {
            obj.extend(run.extra.clone());
        }
        policies.insert(run.name.to_string(), v);
    }
    let order: Vec<&str> = runs.iter().chain(&same_reference).map(|r| r.name).collect();
    let json = json!({
        "target": target,
        "feasible": target >= soc_np - 1e-9,
        "policy_order": order,
        "policies": policies,
        "elapsed_ms": t0.elapsed().as_secs_f64() * 1e3,
    });
    Ok(TargetRun {
        target,
        runs,
        plans,
        ramp,
        json,
    })
}

fn file_stem(id: TrackId, target: f64) -> String {
    format!("series_{}_soc{:.3}", track_name(id), target)
}

/// At most about `max` evenly spaced indices of `0..n` (the last one included).
fn decimate(n: usize, max: usize) -> Vec<usize> {
    let step = n.div_ceil(max.max(1)).max(1);
    let mut idx: Vec<usize> = (0..n).step_by(step).collect();
    if n > 0 && idx.last() != Some(&(n - 1)) {
        idx.push(n - 1);
    }
    idx
}

/// Write the CSV and the SVG of one target; returns the file names.
fn write_outputs(
    dir: &Path,
    id: TrackId,
    t: &Track,
    tr: &TargetRun,
    motor_demand_w: &[f64],
) -> Result<Vec<String>> {
    let n = t.len();
    let dist = t.distance_m();
    let z = t.elevation_m();
    let refs: Vec<(String, Vec<f64>)> = tr
        .plans
        .iter()
        .map(|(kind, pl)| {
            (
                format!("soc_ref_{kind}"),
                dist.iter().map(|&d| pl.soc_at(d)).collect(),
            )
        })
        .chain(std::iter::once((
            "soc_ref_ramp".to_string(),
            dist.iter().map(|&d| tr.ramp.soc_ref(d)).collect(),
        )))
        .collect();
    let stem = file_stem(id, tr.target);
    // CSV: one row per sample k = 0..=N; per-step values (P_m, P_b, P_g) of
    // step k (empty on the last row).
    let mut csv = String::from("t_s,distance_m,speed_kmh,elevation_m,motor_demand_w");
    for (name, _) in &refs {
        let _ = write!(csv, ",{name}");
    }
    for r in &tr.runs {
        let nm = r.name;
        let _ = write!(csv, ",soc_{nm},hr_bpm_{nm},battery_w_{nm},gen_w_{nm}");
    }
    csv.push('\n');
    let cell = |v: Option<&f64>| v.map(|x| format!("{x:.6}")).unwrap_or_default();
    for k in 0..=n {
        let _ = write!(
            csv,
            "{:.1},{:.3},{},{:.3},{}",
            k as f64 * t.dt_s,
            dist[k],
            cell(t.speed_mps.get(k).map(|v| v * 3.6).as_ref()),
            z[k],
            cell(motor_demand_w.get(k))
        );
        for (_, v) in &refs {
            let _ = write!(csv, ",{:.6}", v[k]);
        }
        for r in &tr.runs {
            let s = &r.result;
            let _ = write!(
                csv,
                ",{},{},{},{}",
                cell(s.soc.get(k)),
                cell(s.hr_bpm.get(k)),
                cell(s.battery_w.get(k)),
                cell(s.gen_w.get(k))
            );
        }
        csv.push('\n');
    }
    let csv_name = format!("{stem}.csv");
    std::fs::write(dir.join(&csv_name), csv)
        .with_context(|| format!("cannot write {}", dir.join(&csv_name).display()))?;

    // SVG: decimated to ≈ 2000 points a line (T3 has 9000 samples).
    let idx = decimate(n + 1, 2000);
    let pick = |v: &[f64]| -> Vec<f64> { idx.iter().filter_map(|&k| v.get(k).copied()).collect() };
    let t_min: Vec<f64> = idx.iter().map(|&k| k as f64 * t.dt_s / 60.0).collect();
    let speed = pick(&t.speed_mps.iter().map(|v| v * 3.6).collect::<Vec<_>>());
    let elev = pick(&z);
    let pb: Vec<Vec<f64>> = tr.runs.iter().map(|r| pick(&r.result.battery_w)).collect();
    let hr: Vec<Vec<f64>> = tr.runs.iter().map(|r| pick(&r.result.hr_bpm)).collect();
    let soc: Vec<Vec<f64>> = tr
        .runs
        .iter()
        .map(|r| pick(&r.result.soc).iter().map(|s| s * 100.0).collect())
        .collect();
    let refs_pct: Vec<(String, Vec<f64>)> = refs
        .iter()
        .map(|(name, v)| {
            (
                name.replace("soc_ref_", "SoC° "),
                pick(v).iter().map(|s| s * 100.0).collect(),
            )
        })
        .collect();
    let with_names = |vs: &'_ [Vec<f64>]| -> Vec<(&'static str, Vec<f64>)> {
        tr.runs
            .iter()
            .zip(vs)
            .map(|(r, v)| (r.name, v.clone()))
            .collect()
    };
    let pb_n = with_names(&pb);
    let hr_n = with_names(&hr);
    let soc_n = with_names(&soc);
    let mut soc_series: Vec<(&str, &[f64])> =
        soc_n.iter().map(|(n, v)| (*n, v.as_slice())).collect();
    for (name, v) in &refs_pct {
        soc_series.push((name.as_str(), v.as_slice()));
    }
    let panels = [
        Panel {
            y_label: "speed [km/h]",
            series: vec![("speed", speed.as_slice())],
        },
        Panel {
            y_label: "elevation [m]",
            series: vec![("elevation", elev.as_slice())],
        },
        Panel {
            y_label: "battery power P_b [W]",
            series: pb_n.iter().map(|(n, v)| (*n, v.as_slice())).collect(),
        },
        Panel {
            y_label: "heart rate [bpm]",
            series: hr_n.iter().map(|(n, v)| (*n, v.as_slice())).collect(),
        },
        Panel {
            y_label: "SoC [%]",
            series: soc_series,
        },
    ];
    let svg_name = format!("{stem}.svg");
    let title = format!(
        "Track {} (synthetic): SoC°(T) = {:.1} %",
        track_name(id),
        tr.target * 100.0
    );
    plot::time_series(&dir.join(&svg_name), &title, &t_min, "time [min]", &panels)
        .with_context(|| format!("cannot draw {}", dir.join(&svg_name).display()))?;
    Ok(vec![svg_name, csv_name])
}

/// Run `fleet-sim series`.
pub fn run(a: &SeriesArgs) -> Result<()> {
    let p = SeriesParams::default();
    let checked = validate(a, &p)?;
    let t_start = Instant::now();
    let id = a.track;
    eprintln!("synthesising track {} (seed {})", track_name(id), a.seed);
    let track = synthetic(id, a.seed);
    if track.is_empty() {
        bail!("track {} came out empty", track_name(id));
    }
    let stats = track.stats();
    let soc_np = no_pedalling_soc(&p, &track, a.soc_start);
    let (targets, source) = match checked.targets {
        Some(t) => (t, "--targets"),
        None => (
            default_targets(id, a.soc_start, soc_np, &p),
            match id {
                TrackId::T4 => "default: SoC(0) - 60 % of the no-pedalling depletion (Section 7)",
                _ => "default: no-pedalling SoC, midpoint, SoC(0) (Tables 3-4)",
            },
        ),
    };
    for &x in &targets {
        if x < soc_np - 1e-9 {
            eprintln!(
                "warning: target {x} is below the no-pedalling SoC {soc_np:.4}: no policy can reach it"
            );
        }
    }
    let fit = phi(&p);
    let motor_demand_w = track.motor_power_w(&p);
    let mut results = Vec::new();
    let mut files = Vec::new();
    let mut human = String::new();
    let _ = writeln!(
        human,
        "track {} (seed {}): {:.2} km in {:.1} min, avg {:.1} km/h, max {:.1} km/h, \
         +{:.1} % / -{:.1} %, {:.0} m (Table 2: {:.1} km, {:.0} min)",
        track_name(id),
        a.seed,
        stats.length_km,
        stats.duration_min,
        stats.avg_speed_kmh,
        stats.max_speed_kmh,
        stats.max_uphill_pct,
        stats.max_downhill_pct,
        stats.altitude_variation_m,
        table2(id).length_km,
        table2(id).duration_min
    );
    let _ = writeln!(
        human,
        "feasible targets: {:.4} (no pedalling) to {:.4} (charge sustaining)",
        soc_np, a.soc_start
    );
    for &target in &targets {
        let tr = run_target(&p, &track, a, &fit, soc_np, target)?;
        if let Some(dir) = &a.out {
            let names = write_outputs(dir, id, &track, &tr, &motor_demand_w)?;
            for n in &names {
                eprintln!("wrote {}", dir.join(n).display());
            }
            files.extend(names);
        }
        let _ = writeln!(
            human,
            "\nSoC°(T) = {:.1} %{}\n{:<10} {:>8} {:>9} {:>8} {:>8} {:>11} {:>10} {:>10} {:>10}",
            target * 100.0,
            if target < soc_np - 1e-9 {
                " (infeasible)"
            } else {
                ""
            },
            "policy",
            "Φ %",
            "‖HR‖∞",
            "Γ %",
            "SoC(T)",
            "cost",
            "P_g Wh",
            "P_b Wh",
            "brake Wh"
        );
        for name in tr.runs.iter().map(|r| r.name) {
            let v = &tr.json["policies"][name];
            let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
            let _ = writeln!(
                human,
                "{:<10} {:>8.1} {:>9.1} {:>8.2} {:>8.4} {:>11.4e} {:>10.2} {:>10.2} {:>10.2}",
                name,
                f("phi_pct"),
                f("hr_peak_bpm"),
                f("gamma_soc_pct"),
                f("final_soc"),
                f("cost"),
                f("generated_energy_wh"),
                f("battery_energy_wh"),
                f("friction_brake_energy_wh")
            );
        }
        results.push(tr.json);
    }
    let elapsed_ms = t_start.elapsed().as_secs_f64() * 1e3;
    eprintln!("done in {:.1} s", elapsed_ms / 1e3);
    if a.json {
        let v = json!({
            "command": "series",
            "track": {
                "id": track_name(id),
                "seed": a.seed,
                "samples": track.len(),
                "dt_s": track.dt_s,
                "stats": stats_json(&stats),
                "table2": stats_json(&table2(id)),
            },
            "soc_start": a.soc_start,
            "soc_bounds": [p.soc_min, p.soc_max],
            "feasible_targets": {
                "soc_no_pedalling": soc_np,
                "charge_sustaining": a.soc_start,
            },
            "targets": targets,
            "targets_source": source,
            "elevation": match a.elevation {
                Elevation::Known => "known",
                Elevation::Flat => "flat",
                Elevation::Both => "both",
            },
            "optimum": {"outer": a.opt_outer, "inner": a.opt_inner},
            "phi_fit": {"phi1": fit.phi1, "phi2": fit.phi2, "r2": fit.r2, "rms_w": fit.rms_w},
            "results": results,
            "out": a.out.as_ref().map(|d| d.display().to_string()),
            "files": files,
            "elapsed_ms": elapsed_ms,
        });
        println!("{}", serde_json::to_string(&v)?);
    } else {
        print!("{human}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_parse_and_refuse_empty_entries() {
        assert_eq!(
            parse_targets("0.62, 0.68,0.75").unwrap(),
            vec![0.62, 0.68, 0.75]
        );
        assert!(parse_targets("").is_err());
        assert!(parse_targets("0.7,,0.6").is_err());
        assert!(parse_targets("0.7,x").is_err());
    }

    #[test]
    fn default_targets_follow_the_tables() {
        let p = SeriesParams::default();
        assert_eq!(
            default_targets(TrackId::T2, 0.75, 0.6861, &p),
            vec![0.687, 0.719, 0.75]
        );
        let t4 = default_targets(TrackId::T4, 0.75, 0.675, &p);
        assert_eq!(t4, vec![0.705]);
        // Starting at SoC_min, regeneration ends above SoC(0): one target.
        assert_eq!(default_targets(TrackId::T1, 0.2, 0.2005, &p), vec![0.201]);
        assert_eq!(default_targets(TrackId::T4, 0.2, 0.2005, &p), vec![0.201]);
    }

    #[test]
    fn decimation_keeps_the_ends() {
        let idx = decimate(9001, 2000);
        assert!(idx.len() <= 2002 && idx[0] == 0 && *idx.last().unwrap() == 9000);
        assert_eq!(decimate(5, 2000), vec![0, 1, 2, 3, 4]);
    }
}
