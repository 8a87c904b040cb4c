//! The EMS experiments of the CS paper, Section V-A, as fleet-sim subcommands:
//! `rentals` (profiling, Fig. 13), `steep` (with/without profiling, Figs. 14–15),
//! `effort` (muscular vs EMS bike, Fig. 16), `days` (30-day charge sustenance),
//! `ems-profiles` (derivation of the default profiles) and the EMS side of
//! `ride --assist ems` ([`ride_ems_json`]).
//!
//! Each prints one JSON object with `--json` and writes SVG plots with `--out DIR`.

use anyhow::{Context, Result};
use clap::Args;
use ems_core::controller::{MotorCommand, MotorController, NoAssist, Sensors};
use ems_core::ems::assist::ControlBounds;
use ems_core::ems::assist::{CurveParams, Manoeuvre};
use ems_core::ems::power_loop::RegulatorGains;
use ems_core::ems::profile::{PROFILE_GAMMA, Profile};
use ems_core::ems::setpoint::compute_setpoint_with_bounds;
use ems_core::ems::soc_loop::SocLoopGains;
use ems_core::ems::{Ems, EmsSummary, RideSetpoint, SetpointInput};
use ems_core::fleet::{BikeCorrection, FleetStats};
use ems_core::params::BikeParams;
use ems_core::ride::{RideConfig, RideStep, RideSummary, simulate_ride};
use ems_core::rider::{RiderParams, RiderType, RunningStats};
use plotters::prelude::*;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

// ---------------------------------------------------------------------------
// One EMS ride with time series
// ---------------------------------------------------------------------------

/// One sample of an EMS ride's time series (every `record_every_s`).
#[derive(Debug, Clone, Copy, Default)]
pub struct SeriesPoint {
    /// Time since unlock, s.
    pub t_s: f64,
    /// Speed, m/s.
    pub speed_mps: f64,
    /// Slope, rad.
    pub slope_rad: f64,
    /// Control variables.
    pub u: [f64; 4],
    /// Motor mechanical power at the wheel, W.
    pub motor_power_w: f64,
    /// Battery power, W.
    pub battery_power_w: f64,
    /// SoC.
    pub soc: f64,
    /// SoC reference.
    pub soc_ref: f64,
    /// Power reference, W.
    pub power_ref_w: f64,
    /// Manoeuvre.
    pub manoeuvre: Manoeuvre,
}

/// A motor controller wrapper recording the EMS's view every step.
struct Recorder {
    ems: Ems,
    every: u64,
    n: u64,
    points: Vec<SeriesPoint>,
    step_at_s: Option<(f64, f64)>,
    t_s: f64,
    /// Time with every regulator saturated in the direction asked, s.
    saturated_s: f64,
}

impl MotorController for Recorder {
    fn step(&mut self, sensors: &Sensors, dt_s: f64) -> MotorCommand {
        if let Some((t0, dp)) = self.step_at_s {
            if self.t_s >= t0 {
                self.ems.set_power_ref_offset_w(dp);
            }
        }
        self.t_s += dt_s;
        let st = *self.ems.step_status(sensors, dt_s);
        if st.power.all_saturated {
            self.saturated_s += dt_s;
        }
        if self.every > 0 && self.n % self.every == 0 {
            self.points.push(SeriesPoint {
                t_s: self.t_s,
                speed_mps: st.sensors.speed_mps,
                slope_rad: st.sensors.slope_rad,
                u: st.power.u,
                soc: st.sensors.soc,
                soc_ref: st.soc.soc_ref,
                power_ref_w: st.power.power_ref_w,
                manoeuvre: st.assist.classifier.manoeuvre,
                ..Default::default()
            });
        }
        self.n += 1;
        st.command
    }
}

/// Options of [`run_ems_ride`].
#[derive(Debug, Clone, Copy, Default)]
pub struct RunOpts {
    /// Record the time series every this many seconds (None: no series).
    pub record_every_s: Option<f64>,
    /// Freeze u at Algorithm 1's value.
    pub no_power_loop: bool,
    /// Use only the SoC loop's feed-forward.
    pub no_soc_feedback: bool,
    /// Step P_ref by `.1` W at `.0` s.
    pub power_ref_step: Option<(f64, f64)>,
    /// Ride with these nominal curves instead of the defaults (design studies).
    pub curves: Option<CurveParams>,
}

/// The result of one EMS ride.
#[derive(Debug, Clone)]
pub struct EmsRun {
    /// The plant-side summary.
    pub ride: RideSummary,
    /// The EMS's lock report.
    pub ems: EmsSummary,
    /// |SoC at lock − SoC₀ at lock|, fraction.
    pub soc_error_abs: f64,
    /// SoC at lock − SoC₀ at lock, fraction (positive: charged more than asked).
    pub soc_error: f64,
    /// Share of the ride with every regulator saturated in the direction the power
    /// loop asked (`PowerLoopOutput::all_saturated`): time the EMS had no authority left.
    pub saturated_share: f64,
    /// The time series, if recorded.
    pub series: Vec<SeriesPoint>,
}

/// The set-point of a ride for `profile` at `soc` with the fleet defaults.
pub fn setpoint_for(profile: Profile, soc: f64, bike: BikeParams) -> Result<RideSetpoint> {
    setpoint_with(
        profile,
        soc,
        bike,
        FleetStats::default(),
        &ControlBounds::default(),
    )
}

/// The set-point of a ride for `profile` at `soc` in a fleet described by `stats`,
/// with u within `bounds` (design studies; the comfort bounds give [`setpoint_for`]).
pub fn setpoint_with(
    profile: Profile,
    soc: f64,
    bike: BikeParams,
    stats: FleetStats,
    bounds: &ControlBounds,
) -> Result<RideSetpoint> {
    compute_setpoint_with_bounds(
        &SetpointInput {
            profile,
            soc,
            stats,
            correction: BikeCorrection::default(),
            params: bike,
            route: None,
        },
        bounds,
    )
    .context("set-point")
}

/// Design study of the loop speed: every time constant of the two feedback loops
/// divided by `speed` (1 = the design). The power loop's crossover I (CS Eq. 16,
/// 0.009 rad/s) and the pole of its error filter scale together, so the loop keeps
/// its shape (I/(s(1 + s/p)), the same phase margin); the SoC loop is re-tuned on the
/// new crossover (k_p = ω_c/3, k_i = k_p²/8) and its correction limits scale too,
/// since a k_p `speed` times larger asks `speed` times more power for the same
/// error and would otherwise only saturate sooner. The regulators' normalisation
/// α_k and the priority stay the set-point's. Used by `rentals --loop-speed` to
/// measure how the SoC error at lock depends on the bandwidth the issue fixes.
pub fn scale_loop_speed(sp: &mut RideSetpoint, speed: f64) {
    let g = sp.gains;
    sp.gains = RegulatorGains::new(
        g.alpha_w,
        g.priority,
        g.crossover_rad_per_s * speed,
        g.filter_pole_rad_per_s * speed,
    );
    sp.soc_gains = SocLoopGains {
        correction_min_w: sp.soc_gains.correction_min_w * speed,
        correction_max_w: sp.soc_gains.correction_max_w * speed,
        ..SocLoopGains::for_crossover(sp.gains.crossover_rad_per_s)
    };
}

/// Ride `cfg` with an EMS built from `sp`.
pub fn run_ems_ride(cfg: &RideConfig, sp: &RideSetpoint, opts: RunOpts) -> Result<EmsRun> {
    let mut ems = Ems::from_setpoint(sp, cfg.bike).context("EMS from set-point")?;
    ems.set_power_loop_enabled(!opts.no_power_loop);
    ems.set_soc_feedback_enabled(!opts.no_soc_feedback);
    if let Some(c) = opts.curves {
        ems.set_curve_params(c).context("--curves")?;
    }
    let every = opts
        .record_every_s
        .map(|s| ((s * cfg.rate_hz).round() as u64).max(1))
        .unwrap_or(0);
    let mut rec = Recorder {
        ems,
        every,
        n: 0,
        points: Vec::new(),
        step_at_s: opts.power_ref_step,
        t_s: 0.0,
        saturated_s: 0.0,
    };
    let mut plant_side: Vec<(f64, f64)> = Vec::new();
    let mut n = 0u64;
    let r = cfg.bike.vehicle.wheel_radius_m;
    let ride = simulate_ride(cfg, &mut rec, |s: &RideStep| {
        if every > 0 && n % every == 0 {
            let omega = s.plant.speed_mps / r;
            plant_side.push((s.plant.motor_torque_nm * omega, s.plant.battery_power_w));
        }
        n += 1;
    })
    .context("ride")?;
    for (p, (pm, pb)) in rec.points.iter_mut().zip(plant_side) {
        p.motor_power_w = pm;
        p.battery_power_w = pb;
    }
    let ems_sum = rec.ems.summary();
    let soc_ref = sp.soc_reference.at(ride.duration_s);
    Ok(EmsRun {
        soc_error_abs: (ride.soc_end - soc_ref).abs(),
        soc_error: ride.soc_end - soc_ref,
        saturated_share: if ride.duration_s > 0.0 {
            rec.saturated_s / ride.duration_s
        } else {
            0.0
        },
        ride,
        ems: ems_sum,
        series: rec.points,
    })
}

/// The EMS part of `fleet-sim ride --assist ems`: run the ride with the rider type's
/// default profile and return (ride summary, EMS fields, series) as JSON; writes
/// Figs. 11–12-like plots into `out` if given.
pub fn ride_ems_json(cfg: &RideConfig, out: Option<&Path>) -> Result<(RideSummary, Value)> {
    let profile = Profile::default_for(cfg.trip.rider);
    let sp = setpoint_for(profile, cfg.soc_start, cfg.bike)?;
    let run = run_ems_ride(
        cfg,
        &sp,
        RunOpts {
            record_every_s: Some(1.0),
            ..Default::default()
        },
    )?;
    if let Some(dir) = out {
        plot_ride(dir, "ride_ems", &run.series)?;
    }
    let v = json!({
        "setpoint": sp,
        "ems": run.ems,
        "soc_ref_end": sp.soc_reference.at(run.ride.duration_s),
        "soc_error_abs": run.soc_error_abs,
        "series": series_json(&run.series, 10),
    });
    Ok((run.ride, v))
}

fn series_json(s: &[SeriesPoint], every: usize) -> Value {
    let pick: Vec<&SeriesPoint> = s.iter().step_by(every.max(1)).collect();
    json!({
        "t_s": pick.iter().map(|p| p.t_s).collect::<Vec<_>>(),
        "speed_mps": pick.iter().map(|p| p.speed_mps).collect::<Vec<_>>(),
        "manoeuvre": pick.iter().map(|p| p.manoeuvre.name()).collect::<Vec<_>>(),
        "u1": pick.iter().map(|p| p.u[0]).collect::<Vec<_>>(),
        "u2": pick.iter().map(|p| p.u[1]).collect::<Vec<_>>(),
        "u3": pick.iter().map(|p| p.u[2]).collect::<Vec<_>>(),
        "u4_mps": pick.iter().map(|p| p.u[3]).collect::<Vec<_>>(),
        "motor_power_w": pick.iter().map(|p| p.motor_power_w).collect::<Vec<_>>(),
        "battery_power_w": pick.iter().map(|p| p.battery_power_w).collect::<Vec<_>>(),
        "soc": pick.iter().map(|p| p.soc).collect::<Vec<_>>(),
        "soc_ref": pick.iter().map(|p| p.soc_ref).collect::<Vec<_>>(),
        "power_ref_w": pick.iter().map(|p| p.power_ref_w).collect::<Vec<_>>(),
    })
}

// ---------------------------------------------------------------------------
// Plots
// ---------------------------------------------------------------------------

/// One line plot with several named series over a shared x axis.
pub fn line_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(&str, Vec<(f64, f64)>)],
) -> Result<()> {
    let root = SVGBackend::new(path, (900, 420)).into_drawing_area();
    root.fill(&WHITE)?;
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (_, pts) in series {
        for &(x, y) in pts {
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
    }
    if !x0.is_finite() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(1e-6);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .draw()?;
    let colors = [BLUE, RED, GREEN, BLACK, MAGENTA, CYAN];
    for (i, (name, pts)) in series.iter().enumerate() {
        let c = colors[i % colors.len()];
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

fn plot_ride(dir: &Path, stem: &str, s: &[SeriesPoint]) -> Result<()> {
    std::fs::create_dir_all(dir)?;
    let t = |f: &dyn Fn(&SeriesPoint) -> f64| {
        s.iter().map(|p| (p.t_s / 60.0, f(p))).collect::<Vec<_>>()
    };
    line_plot(
        &dir.join(format!("{stem}_u.svg")),
        "Control variables (cf. CS Fig. 11)",
        "time [min]",
        "u",
        &[
            ("u1", t(&|p| p.u[0])),
            ("u2", t(&|p| p.u[1])),
            ("u3", t(&|p| p.u[2])),
            ("u4 [m/s]/5", t(&|p| p.u[3] / 5.0)),
        ],
    )?;
    line_plot(
        &dir.join(format!("{stem}_soc.svg")),
        "SoC and reference (cf. CS Fig. 12)",
        "time [min]",
        "SoC",
        &[
            ("SoC", t(&|p| p.soc)),
            ("SoC0 reference", t(&|p| p.soc_ref)),
        ],
    )?;
    line_plot(
        &dir.join(format!("{stem}_motor_power.svg")),
        "Motor mechanical power (cf. CS Fig. 12)",
        "time [min]",
        "W",
        &[
            ("motor power", t(&|p| p.motor_power_w)),
            ("P_ref", t(&|p| p.power_ref_w)),
        ],
    )?;
    Ok(())
}

// ---------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------

fn rider_seed(base: u64, parts: &[u64]) -> u64 {
    // SplitMix64 over the parts: independent, reproducible streams.
    let mut z = base ^ 0x9E37_79B9_7F4A_7C15;
    for &p in parts {
        z = z
            .wrapping_add(p.wrapping_mul(0xBF58_476D_1CE4_E5B9))
            .wrapping_add(0x94D0_49BB_1331_11EB);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
    }
    z
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// A flag's value must be a finite number in `lo..=hi`.
fn ensure_in(flag: &str, v: f64, lo: f64, hi: f64) -> Result<()> {
    anyhow::ensure!(
        v.is_finite() && (lo..=hi).contains(&v),
        "{flag} must be a number in {lo}..={hi}, got {v}"
    );
    Ok(())
}

/// Sample standard deviation (n − 1; ems-core's [`RunningStats`] gives the
/// population variance); 0 for fewer than two values.
fn std_dev(v: &[f64]) -> f64 {
    let mut s = RunningStats::default();
    v.iter().for_each(|&x| s.push(x));
    let n = s.count() as f64;
    if n < 2.0 {
        0.0
    } else {
        (s.variance() * n / (n - 1.0)).sqrt()
    }
}

fn print_or_summarise(json_out: bool, v: &Value, human: &str) -> Result<()> {
    if json_out {
        println!("{}", serde_json::to_string(v)?);
    } else {
        println!("{human}");
    }
    Ok(())
}

// ---------------------------------------------------------------------------
// ems-profiles: derive the default profiles
// ---------------------------------------------------------------------------

/// `fleet-sim ems-profiles`: derive the default profile of each rider type.
#[derive(Args, Debug, Clone)]
pub struct ProfilesArgs {
    /// Rides per rider type.
    #[arg(long, default_value_t = 20)]
    pub rides: u32,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Ride duration, s.
    #[arg(long, default_value_t = 1200.0)]
    pub duration_s: f64,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// How the defaults are derived: each rider type rides `rides` generated trips
/// on the EMS, starting from the neutral profile, and the profile is updated
/// after each ride with the EMA of Eq. (17), exactly as a real rider's would be;
/// the result after the last ride is the default. Returns the profiles by type.
pub fn derive_profiles(
    rides: u32,
    seed: u64,
    duration_s: f64,
) -> Result<Vec<(RiderType, Profile)>> {
    let mut out = Vec::new();
    for t in RiderType::ALL {
        let mut p = Profile::neutral();
        for k in 0..rides {
            let cfg = RideConfig::new(t, duration_s, rider_seed(seed, &[t as u64, k as u64, 7]));
            let sp = setpoint_for(p, cfg.soc_start, cfg.bike)?;
            let run = run_ems_ride(&cfg, &sp, RunOpts::default())?;
            if let Some(psi) = run.ems.psi_j {
                p = p.ema_update(&psi, PROFILE_GAMMA);
            }
        }
        out.push((t, p));
    }
    Ok(out)
}

/// Run `ems-profiles`.
pub fn run_profiles(a: &ProfilesArgs) -> Result<()> {
    let ps = derive_profiles(a.rides, a.seed, a.duration_s)?;
    let mut obj = serde_json::Map::new();
    for (t, p) in &ps {
        obj.insert(t.name().to_string(), serde_json::to_value(p)?);
    }
    let v = Value::Object(obj);
    print_or_summarise(a.json, &v, &serde_json::to_string_pretty(&v)?)
}

// ---------------------------------------------------------------------------
// rentals: profiling (Fig. 13)
// ---------------------------------------------------------------------------

/// `fleet-sim rentals`: rental after rental with profile updates (CS Fig. 13).
#[derive(Args, Debug, Clone)]
pub struct RentalsArgs {
    /// Rentals per rider.
    #[arg(long, default_value_t = 14, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub rentals: u32,
    /// Riders per rider type.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    pub riders_per_type: u32,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Write plots here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Keep every rider on the starting profile (no profiling), for comparison.
    #[arg(long)]
    pub no_profiling: bool,
    /// Design study: both feedback loops this many times faster than the design
    /// (power-loop crossover 0.009 rad/s × S, S in 0.1..=32; see `scale_loop_speed`).
    #[arg(long, default_value_t = 1.0)]
    pub loop_speed: f64,
    /// Design study: bounds on u as JSON (`ems_core::ems::assist::ControlBounds`,
    /// `{"lower":[u1,u2,u3,u4_mps],"upper":[...]}`) instead of the comfort bounds.
    #[arg(long, value_parser = parse_bounds)]
    pub bounds: Option<ControlBounds>,
}

fn parse_bounds(s: &str) -> Result<ControlBounds, String> {
    let b: ControlBounds = serde_json::from_str(s).map_err(|e| format!("--bounds: {e}"))?;
    b.validate().map_err(|e| format!("--bounds: {e}"))?;
    Ok(b)
}

/// Per-rental aggregates.
#[derive(Debug, Clone, Default)]
struct RentalAgg {
    soc_err: Vec<f64>,
    soc_err_signed: Vec<f64>,
    u1_var: Vec<f64>,
    saturated: Vec<f64>,
}

impl RentalAgg {
    fn push(&mut self, run: &EmsRun) {
        self.soc_err.push(run.soc_error_abs);
        self.soc_err_signed.push(run.soc_error);
        self.u1_var.push(run.ems.u1_variance);
        self.saturated.push(run.saturated_share);
    }
}

/// Run `rentals`. Every rider starts from the same profile (the neutral one, not
/// their type's default: the experiment is how fast profiling learns), has a
/// habitual route (their own ride duration, 15–25 min, drawn once) and rides a
/// newly generated trip of their type on it at every rental, starting each at SoC 0.6.
pub fn run_rentals(a: &RentalsArgs) -> Result<()> {
    // Up to 32: the SoC loop's correction limits (±20 W × S) stay inside what a
    // set-point may carry (±1000 W), and at × 32 the loops already follow each manoeuvre.
    ensure_in("--loop-speed", a.loop_speed, 0.1, 32.0)?;
    let bounds = a.bounds.unwrap_or_default();
    let n = a.rentals as usize;
    let mut all = vec![RentalAgg::default(); n];
    let mut by_type: Vec<(RiderType, Vec<RentalAgg>)> = RiderType::ALL
        .iter()
        .map(|&t| (t, vec![RentalAgg::default(); n]))
        .collect();
    for (ti, &t) in RiderType::ALL.iter().enumerate() {
        for r in 0..a.riders_per_type {
            let mut rng = Pcg64::seed_from_u64(rider_seed(a.seed, &[ti as u64, r as u64, 1]));
            let duration_s = rng.random_range(900.0..1500.0);
            let mut p = Profile::neutral();
            #[allow(clippy::needless_range_loop)]
            for k in 0..n {
                let cfg = RideConfig::new(
                    t,
                    duration_s,
                    rider_seed(a.seed, &[ti as u64, r as u64, k as u64, 2]),
                );
                let mut sp =
                    setpoint_with(p, cfg.soc_start, cfg.bike, FleetStats::default(), &bounds)?;
                if a.loop_speed != 1.0 {
                    scale_loop_speed(&mut sp, a.loop_speed);
                }
                let run = run_ems_ride(&cfg, &sp, RunOpts::default())?;
                all[k].push(&run);
                by_type[ti].1[k].push(&run);
                if !a.no_profiling {
                    if let Some(psi) = run.ems.psi_j {
                        p = p.ema_update(&psi, PROFILE_GAMMA);
                    }
                }
            }
            eprintln!("rentals: {} rider {} done", t.name(), r + 1);
        }
    }
    let rows = |agg: &[RentalAgg]| -> Vec<Value> {
        agg.iter()
            .enumerate()
            .map(|(k, g)| {
                json!({
                    "rental": k + 1,
                    "soc_error_abs": mean(&g.soc_err),
                    "soc_error_mean": mean(&g.soc_err_signed),
                    "soc_error_std": std_dev(&g.soc_err_signed),
                    "u1_variance": mean(&g.u1_var),
                    "saturated_share": mean(&g.saturated),
                })
            })
            .collect()
    };
    let per_rental = rows(&all);
    let mut per_type = serde_json::Map::new();
    for (t, agg) in &by_type {
        per_type.insert(t.name().to_string(), json!({ "per_rental": rows(agg) }));
    }
    let e = |k: usize| mean(&all[k].soc_err);
    let late: Vec<f64> = (8..11.min(n)).map(e).collect();
    let late_mean = mean(&late);
    // Bias and spread of the signed error over rentals 9–11 (every rider):
    // a profile can remove a bias, not the spread the ride itself leaves.
    let late_signed: Vec<f64> = all[8.min(n)..11.min(n)]
        .iter()
        .flat_map(|g| g.soc_err_signed.iter().copied())
        .collect();
    // Authority: the rides of rentals 9–11 that spent at least 5 % of their time with
    // every regulator saturated, against the rest.
    let (mut sat, mut free) = (Vec::new(), Vec::new());
    for g in &all[8.min(n)..11.min(n)] {
        for (&err, &share) in g.soc_err.iter().zip(&g.saturated) {
            if share >= 0.05 { &mut sat } else { &mut free }.push(err);
        }
    }
    let first = e(0);
    let xs: Vec<f64> = (1..=n).map(|k| k as f64).collect();
    let ys: Vec<f64> = (0..n).map(|k| mean(&all[k].u1_var)).collect();
    let slope = ols_slope(&xs, &ys);
    let v = json!({
        "rentals": a.rentals,
        "riders_per_type": a.riders_per_type,
        "seed": a.seed,
        "profiling": !a.no_profiling,
        "loop_speed": a.loop_speed,
        "per_rental": per_rental,
        "by_rider_type": per_type,
        "soc_error_abs_rental_1": first,
        "soc_error_abs_rentals_9_11": late_mean,
        "soc_error_target": (0.2 * first).max(0.001),
        "soc_error_mean_rentals_9_11": mean(&late_signed),
        "soc_error_std_rentals_9_11": std_dev(&late_signed),
        "rentals_9_11_saturated_rides": sat.len(),
        "soc_error_abs_rentals_9_11_saturated": mean(&sat),
        "rentals_9_11_unsaturated_rides": free.len(),
        "soc_error_abs_rentals_9_11_unsaturated": mean(&free),
        "bounds": bounds,
        "u1_variance_slope_per_rental": slope,
    });
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir)?;
        let mut s_err = vec![(
            "all",
            (0..n)
                .map(|k| ((k + 1) as f64, e(k) * 100.0))
                .collect::<Vec<_>>(),
        )];
        let mut s_var = vec![(
            "all",
            (0..n).map(|k| ((k + 1) as f64, ys[k])).collect::<Vec<_>>(),
        )];
        for (t, agg) in &by_type {
            s_err.push((
                t.name(),
                (0..n)
                    .map(|k| ((k + 1) as f64, mean(&agg[k].soc_err) * 100.0))
                    .collect(),
            ));
            s_var.push((
                t.name(),
                (0..n)
                    .map(|k| ((k + 1) as f64, mean(&agg[k].u1_var)))
                    .collect(),
            ));
        }
        line_plot(
            &dir.join("rentals_soc_error.svg"),
            "|SoC - SoC0| at lock (cf. CS Fig. 13)",
            "rental",
            "percentage points",
            &s_err,
        )?;
        line_plot(
            &dir.join("rentals_u1_variance.svg"),
            "var(u1) per rental (cf. CS Fig. 13)",
            "rental",
            "var(u1)",
            &s_var,
        )?;
    }
    let human = format!(
        "rental 1 |SoC err| {:.4}, rentals 9-11 {:.4} (target {:.4}), var(u1) slope {:.2e}",
        first,
        late_mean,
        (0.2 * first).max(0.001),
        slope
    );
    print_or_summarise(a.json, &v, &human)
}

fn ols_slope(x: &[f64], y: &[f64]) -> f64 {
    let mx = mean(x);
    let my = mean(y);
    let mut num = 0.0;
    let mut den = 0.0;
    for (a, b) in x.iter().zip(y) {
        num += (a - mx) * (b - my);
        den += (a - mx) * (a - mx);
    }
    if den > 0.0 { num / den } else { 0.0 }
}

// ---------------------------------------------------------------------------
// steep: with and without profiling on a steep trip (Figs. 14–15)
// ---------------------------------------------------------------------------

/// `fleet-sim steep`: one steep trip ridden with an adapted and a non-adapted profile.
#[derive(Args, Debug, Clone)]
pub struct SteepArgs {
    /// Seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Rentals of profiling before the steep trip.
    #[arg(long, default_value_t = 10)]
    pub rentals_before: u32,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Write plots here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

fn max_sustained_slope_rad(cfg: &RideConfig) -> Result<f64> {
    Ok(ems_core::trip::generate_segments(&cfg.trip)?
        .iter()
        .filter(|s| s.duration_s >= 20.0)
        .map(|s| s.slope_rad)
        .fold(0.0, f64::max))
}

/// Run `steep`: a fit rider whose habitual route is steep (the first seed whose trip
/// climbs ≥ 4.5° for at least 20 s). With profiling, the profile was learnt over
/// `rentals_before` earlier trips of the same route (same climb, new seeds for the
/// rest are not possible with the generator, so earlier rentals are other steep
/// trips of the same rider); without, the neutral profile is used.
pub fn run_steep(a: &SteepArgs) -> Result<()> {
    let t = RiderType::Fit;
    let mut steep = Vec::new();
    let mut k = 0u64;
    while steep.len() < (a.rentals_before as usize + 1) && k < 20_000 {
        let cfg = RideConfig::new(t, 1200.0, rider_seed(a.seed, &[k, 3]));
        if max_sustained_slope_rad(&cfg)? >= 4.5f64.to_radians() {
            steep.push(cfg);
        }
        k += 1;
    }
    anyhow::ensure!(
        steep.len() > a.rentals_before as usize,
        "not enough steep trips found"
    );
    let target = steep.pop().expect("non-empty");
    let mut p = Profile::neutral();
    for cfg in &steep {
        let sp = setpoint_for(p, cfg.soc_start, cfg.bike)?;
        let run = run_ems_ride(cfg, &sp, RunOpts::default())?;
        if let Some(psi) = run.ems.psi_j {
            p = p.ema_update(&psi, PROFILE_GAMMA);
        }
    }
    let opts = RunOpts {
        record_every_s: Some(1.0),
        ..Default::default()
    };
    let sp_with = setpoint_for(p, target.soc_start, target.bike)?;
    let with = run_ems_ride(&target, &sp_with, opts)?;
    let sp_without = setpoint_for(Profile::neutral(), target.soc_start, target.bike)?;
    let without = run_ems_ride(&target, &sp_without, opts)?;
    let u_var = |s: &[SeriesPoint], k: usize| {
        let xs: Vec<f64> = s.iter().map(|p| p.u[k]).collect();
        let m = mean(&xs);
        mean(&xs.iter().map(|x| (x - m) * (x - m)).collect::<Vec<_>>())
    };
    let rms_track = |s: &[SeriesPoint]| {
        let e: Vec<f64> = s.iter().map(|p| (p.soc - p.soc_ref).powi(2)).collect();
        mean(&e).sqrt()
    };
    let side = |r: &EmsRun, sp: &RideSetpoint| {
        json!({
            "soc_error_abs": r.soc_error_abs,
            "soc_tracking_rms": rms_track(&r.series),
            "u_variance": [u_var(&r.series, 0), u_var(&r.series, 1), u_var(&r.series, 2), u_var(&r.series, 3)],
            "initial_u": sp.initial_u,
            "init_reached": sp.init.reached,
            "soc_end": r.ride.soc_end,
            "soc_ref_end": sp.soc_reference.at(r.ride.duration_s),
            "profile": sp.profile,
        })
    };
    let v = json!({
        "seed": a.seed,
        "trip_seed": target.trip.seed,
        "max_slope_deg": max_sustained_slope_rad(&target)?.to_degrees(),
        "with_profiling": side(&with, &sp_with),
        "without_profiling": side(&without, &sp_without),
    });
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir)?;
        let ser = |s: &[SeriesPoint], f: &dyn Fn(&SeriesPoint) -> f64| {
            s.iter().map(|p| (p.t_s / 60.0, f(p))).collect::<Vec<_>>()
        };
        line_plot(
            &dir.join("steep_soc.svg"),
            "SoC tracking on a steep trip (cf. CS Fig. 14)",
            "time [min]",
            "SoC",
            &[
                ("SoC0 reference", ser(&with.series, &|p| p.soc_ref)),
                ("SoC with profiling", ser(&with.series, &|p| p.soc)),
                ("SoC without profiling", ser(&without.series, &|p| p.soc)),
                (
                    "slope [rad] + 0.6",
                    ser(&with.series, &|p| 0.6 + p.slope_rad),
                ),
            ],
        )?;
        line_plot(
            &dir.join("steep_u.svg"),
            "Control variables on a steep trip (cf. CS Fig. 15)",
            "time [min]",
            "u",
            &[
                ("u1 with", ser(&with.series, &|p| p.u[0])),
                ("u1 without", ser(&without.series, &|p| p.u[0])),
                ("u3 with", ser(&with.series, &|p| p.u[2])),
                ("u3 without", ser(&without.series, &|p| p.u[2])),
                ("u2 with", ser(&with.series, &|p| p.u[1])),
                ("u2 without", ser(&without.series, &|p| p.u[1])),
            ],
        )?;
    }
    let human = serde_json::to_string_pretty(&v)?;
    print_or_summarise(a.json, &v, &human)
}

// ---------------------------------------------------------------------------
// effort: muscular vs EMS (Fig. 16)
// ---------------------------------------------------------------------------

/// `fleet-sim effort`: the same trips on a muscular and on the EMS bike (CS Fig. 16).
#[derive(Args, Debug, Clone)]
pub struct EffortArgs {
    /// Trips per rider type.
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub trips: u32,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Trip duration, s.
    #[arg(long, default_value_t = 1200.0)]
    pub duration_s: f64,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Write plots here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Design study: nominal curves as JSON (`ems_core::ems::assist::CurveParams`,
    /// every field), ridden instead of the defaults.
    #[arg(long, value_parser = parse_curves)]
    pub curves: Option<CurveParams>,
    /// Design study: the idle load P_idle (W) the rides pay back, which sets the
    /// fleet goal P̄_goal of every trip (DESIGN.md; 0.3 W gives −6.9 W, 0 asks the
    /// EMS only to cover its own riding load).
    #[arg(long, default_value_t = FleetStats::default().idle_load_w)]
    pub idle_load_w: f64,
    /// Design study: bounds on u as JSON (as `rentals --bounds`) instead of the
    /// comfort bounds, for the set-point of every EMS trip.
    #[arg(long, value_parser = parse_bounds)]
    pub bounds: Option<ControlBounds>,
}

fn parse_curves(s: &str) -> Result<CurveParams, String> {
    let c: CurveParams = serde_json::from_str(s).map_err(|e| format!("--curves: {e}"))?;
    c.validate().map_err(|e| format!("--curves: {e}"))?;
    Ok(c)
}

#[derive(Debug, Default, Clone)]
struct EffortAgg {
    dvar: Vec<f64>,
    dxi: Vec<f64>,
    dxi_c: Vec<f64>,
    soc_gain: Vec<f64>,
    pedal_change: Vec<f64>,
    assist_wh: [f64; 6],
    battery_wh: [f64; 6],
    friction_wh_musc: f64,
    friction_wh_ems: f64,
}

/// Fatigue parameters ±10 % (uniform) around the type's nominal values (CS V-A).
fn perturbed_rider(t: RiderType, rng: &mut Pcg64) -> RiderParams {
    let mut p = RiderParams::for_type(t);
    let mut f = |x: f64| x * rng.random_range(0.9..1.1);
    p.fatigue.mvc_n = f(p.fatigue.mvc_n);
    p.fatigue.k_per_s = f(p.fatigue.k_per_s);
    p.fatigue.r_per_s = f(p.fatigue.r_per_s);
    p
}

/// Run `effort`. The EMS bike uses the rider type's default profile (profiling on,
/// converged), SoC 0.6 at unlock.
pub fn run_effort(a: &EffortArgs) -> Result<()> {
    ensure_in("--duration-s", a.duration_s, 60.0, 4.0 * 3600.0)?;
    ensure_in("--idle-load-w", a.idle_load_w, 0.0, 5.0)?;
    let stats = FleetStats {
        idle_load_w: a.idle_load_w,
        ..FleetStats::default()
    };
    let bounds = a.bounds.unwrap_or_default();
    let mut by_type: Vec<(RiderType, EffortAgg)> = RiderType::ALL
        .iter()
        .map(|&t| (t, EffortAgg::default()))
        .collect();
    for (ti, &t) in RiderType::ALL.iter().enumerate() {
        let profile = Profile::default_for(t);
        for k in 0..a.trips {
            let mut rng = Pcg64::seed_from_u64(rider_seed(a.seed, &[ti as u64, k as u64, 4]));
            let mut cfg = RideConfig::new(t, a.duration_s, rng.random());
            cfg.rider = perturbed_rider(t, &mut rng);
            let musc = simulate_ride(&cfg, &mut NoAssist, |_| {}).context("muscular ride")?;
            let sp = setpoint_with(profile, cfg.soc_start, cfg.bike, stats, &bounds)?;
            let e = run_ems_ride(
                &cfg,
                &sp,
                RunOpts {
                    curves: a.curves,
                    ..RunOpts::default()
                },
            )?;
            let g = &mut by_type[ti].1;
            let rel = |x: f64, y: f64| if y.abs() > 0.0 { (x - y) / y } else { 0.0 };
            g.dvar
                .push(rel(e.ride.torque_variance, musc.torque_variance));
            g.dxi.push(rel(e.ride.sof_index, musc.sof_index));
            g.dxi_c
                .push(rel(e.ride.sof_index_consistent, musc.sof_index_consistent));
            g.soc_gain.push(e.ride.soc_end - e.ride.soc_start);
            g.pedal_change
                .push(rel(e.ride.pedal_energy_j, musc.pedal_energy_j));
            for i in 0..6 {
                g.assist_wh[i] += e.ems.motor_wh_by_manoeuvre[i];
                g.battery_wh[i] += e.ems.battery_wh_by_manoeuvre[i];
            }
            g.friction_wh_musc += musc.friction_brake_energy_j / 3600.0;
            g.friction_wh_ems += e.ride.friction_brake_energy_j / 3600.0;
        }
        eprintln!("effort: {} done", t.name());
    }
    let block = |gs: &[&EffortAgg]| -> Value {
        let mut dvar: Vec<f64> = gs.iter().flat_map(|g| g.dvar.clone()).collect();
        let mut dxi: Vec<f64> = gs.iter().flat_map(|g| g.dxi.clone()).collect();
        let mut dxi_c: Vec<f64> = gs.iter().flat_map(|g| g.dxi_c.clone()).collect();
        let mut dped: Vec<f64> = gs.iter().flat_map(|g| g.pedal_change.clone()).collect();
        let gain: Vec<f64> = gs.iter().flat_map(|g| g.soc_gain.clone()).collect();
        let trips = gain.len() as f64;
        let mut ledger = serde_json::Map::new();
        for m in Manoeuvre::ALL {
            let i = m.index();
            let mech: f64 = gs.iter().map(|g| g.assist_wh[i]).sum::<f64>() / trips;
            let batt: f64 = gs.iter().map(|g| g.battery_wh[i]).sum::<f64>() / trips;
            ledger.insert(
                m.name().to_string(),
                json!({
                    "motor_mech_wh_per_trip": mech,
                    "battery_wh_per_trip": batt,
                    "assisted_wh_per_trip": mech.max(0.0),
                    "harvested_wh_per_trip": (-batt).max(0.0),
                }),
            );
        }
        json!({
            "trips": gain.len(),
            "median_torque_variance_change": median(&mut dvar),
            "median_sof_index_change": median(&mut dxi),
            "median_sof_index_consistent_change": median(&mut dxi_c),
            "median_pedal_energy_change": median(&mut dped),
            "mean_soc_gain_per_trip": mean(&gain),
            "friction_brake_wh_per_trip_muscular": gs.iter().map(|g| g.friction_wh_musc).sum::<f64>() / trips,
            "friction_brake_wh_per_trip_ems": gs.iter().map(|g| g.friction_wh_ems).sum::<f64>() / trips,
            "energy_ledger": Value::Object(ledger),
        })
    };
    let all: Vec<&EffortAgg> = by_type.iter().map(|(_, g)| g).collect();
    let mut v = block(&all);
    let mut bt = serde_json::Map::new();
    for (t, g) in &by_type {
        bt.insert(t.name().to_string(), block(&[g]));
    }
    v["by_rider_type"] = Value::Object(bt);
    v["seed"] = json!(a.seed);
    v["trips_per_type"] = json!(a.trips);
    v["idle_load_w"] = json!(a.idle_load_w);
    v["bounds"] = json!(bounds);
    v["power_goal_w"] = json!(stats.power_goal_w().context("fleet goal")?);
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir)?;
        plot_effort(dir, &by_type)?;
    }
    let human = serde_json::to_string_pretty(&v)?;
    print_or_summarise(a.json, &v, &human)
}

fn plot_effort(dir: &Path, by_type: &[(RiderType, EffortAgg)]) -> Result<()> {
    // Sorted relative changes (empirical quantile curves), one per type and index.
    let mut series = Vec::new();
    for (t, g) in by_type {
        let mut a = g.dvar.clone();
        a.sort_by(|x, y| x.total_cmp(y));
        let n = a.len().max(1) as f64;
        series.push((
            format!("var(Tc) {}", t.name()),
            a.iter()
                .enumerate()
                .map(|(i, x)| (i as f64 / n, x * 100.0))
                .collect::<Vec<_>>(),
        ));
        let mut b = g.dxi.clone();
        b.sort_by(|x, y| x.total_cmp(y));
        series.push((
            format!("xi {}", t.name()),
            b.iter()
                .enumerate()
                .map(|(i, x)| (i as f64 / n, x * 100.0))
                .collect::<Vec<_>>(),
        ));
    }
    let refs: Vec<(&str, Vec<(f64, f64)>)> = series
        .iter()
        .map(|(n, p)| (n.as_str(), p.clone()))
        .collect();
    line_plot(
        &dir.join("effort_changes.svg"),
        "Relative change EMS vs muscular, sorted (cf. CS Fig. 16)",
        "quantile",
        "change [%]",
        &refs,
    )
}

// ---------------------------------------------------------------------------
// days: charge sustenance over 30 days
// ---------------------------------------------------------------------------

/// `fleet-sim days`: one bike over many days.
#[derive(Args, Debug, Clone)]
pub struct DaysArgs {
    /// Days.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..=3650))]
    pub days: u32,
    /// Rides per day (the mean with --poisson).
    #[arg(long, default_value_t = 3.0)]
    pub rides_per_day: f64,
    /// SoC at the start.
    #[arg(long, default_value_t = 0.6)]
    pub soc_start: f64,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Draw the daily ride count from a Poisson law.
    #[arg(long)]
    pub poisson: bool,
    /// Ride duration, s.
    #[arg(long, default_value_t = 1200.0)]
    pub duration_s: f64,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Write plots here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

fn poisson(rng: &mut Pcg64, lambda: f64) -> u32 {
    // Knuth: fine for small λ.
    let l = (-lambda).exp();
    let mut k = 0;
    let mut p = 1.0;
    loop {
        p *= rng.random::<f64>();
        if p <= l {
            return k;
        }
        k += 1;
    }
}

/// Run `days`. Riders of mixed types come from a pool of 30 (10 per type) whose
/// profiles start at their type's default and are updated after each of their
/// rides; ride start times are uniform in 07:00–22:00; the bike idles at
/// P_idle in between; every set-point carries the per-bike correction of DESIGN.md.
pub fn run_days(a: &DaysArgs) -> Result<()> {
    ensure_in("--duration-s", a.duration_s, 60.0, 4.0 * 3600.0)?;
    ensure_in("--soc-start", a.soc_start, 0.0, 1.0)?;
    ensure_in("--rides-per-day", a.rides_per_day, 0.0, 50.0)?;
    let bike = BikeParams::default();
    let cap_j = bike.battery.capacity_j();
    let mut rng = Pcg64::seed_from_u64(rider_seed(a.seed, &[5]));
    let pool: Vec<RiderType> = (0..30).map(|i| RiderType::ALL[i % 3]).collect();
    let mut profiles: Vec<Profile> = pool.iter().map(|&t| Profile::default_for(t)).collect();
    let mut soc = a.soc_start;
    let mut soc_min = soc;
    let mut samples: Vec<(f64, f64)> = vec![(0.0, soc)];
    let mut rides_total = 0u32;
    let mut daily = Vec::new();
    let mut ride_no = 0u64;
    for day in 0..a.days {
        let n = if a.poisson {
            poisson(&mut rng, a.rides_per_day)
        } else {
            a.rides_per_day.round() as u32
        };
        let mut starts: Vec<f64> = (0..n)
            .map(|_| rng.random_range(7.0 * 3600.0..22.0 * 3600.0))
            .collect();
        starts.sort_by(|x, y| x.total_cmp(y));
        let day0 = day as f64 * 86_400.0;
        let mut t = 0.0; // seconds into the day
        for s in starts {
            let s = s.max(t);
            idle(
                &mut soc,
                &mut soc_min,
                &mut samples,
                day0,
                t,
                s,
                bike.loads.idle_w,
                cap_j,
            );
            let who = rng.random_range(0..pool.len());
            let cfg = {
                let mut c =
                    RideConfig::new(pool[who], a.duration_s, rider_seed(a.seed, &[ride_no, 6]));
                c.soc_start = soc;
                c
            };
            ride_no += 1;
            let sp = setpoint_for(profiles[who], soc, bike)?;
            let run = run_ems_ride(
                &cfg,
                &sp,
                RunOpts {
                    record_every_s: Some(60.0),
                    ..Default::default()
                },
            )?;
            for p in &run.series {
                samples.push(((day0 + s + p.t_s) / 86_400.0, p.soc));
                soc_min = soc_min.min(p.soc);
            }
            soc = run.ride.soc_end;
            // Every plant step of the ride, not only the minute samples.
            soc_min = soc_min.min(run.ride.soc_min);
            if let Some(psi) = run.ems.psi_j {
                profiles[who] = profiles[who].ema_update(&psi, PROFILE_GAMMA);
            }
            t = s + run.ride.duration_s;
            rides_total += 1;
        }
        idle(
            &mut soc,
            &mut soc_min,
            &mut samples,
            day0,
            t,
            86_400.0,
            bike.loads.idle_w,
            cap_j,
        );
        daily.push(json!({"day": day + 1, "rides": n, "soc_end": soc}));
        eprintln!("days: day {} rides {} soc {:.4}", day + 1, n, soc);
    }
    let v = json!({
        "days": a.days,
        "rides_per_day": a.rides_per_day,
        "poisson": a.poisson,
        "seed": a.seed,
        "rides": rides_total,
        "soc_start": a.soc_start,
        "soc_final": soc,
        "soc_min": soc_min,
        "soc_change_points": (soc - a.soc_start) * 100.0,
        "per_day": daily,
    });
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir)?;
        let name = if a.poisson {
            "days_soc_poisson.svg"
        } else {
            "days_soc.svg"
        };
        line_plot(
            &dir.join(name),
            "SoC of one bike over the days",
            "day",
            "SoC",
            &[("SoC", samples)],
        )?;
    }
    let human = format!(
        "soc {:.4} -> {:.4}, min {:.4}, {} rides",
        a.soc_start, soc, soc_min, rides_total
    );
    print_or_summarise(a.json, &v, &human)
}

/// Idle drain from `from_s` to `to_s` (seconds into the day), sampled every minute.
#[allow(clippy::too_many_arguments)]
fn idle(
    soc: &mut f64,
    soc_min: &mut f64,
    samples: &mut Vec<(f64, f64)>,
    day0: f64,
    from_s: f64,
    to_s: f64,
    idle_w: f64,
    cap_j: f64,
) {
    if to_s <= from_s {
        return;
    }
    let mut t = from_s;
    while t < to_s {
        let dt = (to_s - t).min(60.0);
        *soc = (*soc - idle_w * dt / cap_j).max(0.0);
        t += dt;
        *soc_min = soc_min.min(*soc);
        samples.push(((day0 + t) / 86_400.0, *soc));
    }
}

// ---------------------------------------------------------------------------

#[cfg(test)]
mod tests {
    use super::*;

    fn fit_setpoint() -> RideSetpoint {
        let bike = BikeParams::default();
        setpoint_for(Profile::default_for(RiderType::Fit), 0.6, bike).unwrap()
    }

    #[test]
    fn a_loop_speed_of_one_is_the_design() {
        let sp = fit_setpoint();
        let mut same = sp;
        scale_loop_speed(&mut same, 1.0);
        assert_eq!(same, sp);
    }

    #[test]
    fn a_faster_loop_scales_every_time_constant_and_still_validates() {
        let sp = fit_setpoint();
        let mut fast = sp;
        scale_loop_speed(&mut fast, 4.0);
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs().max(1.0);
        assert!(close(
            fast.gains.crossover_rad_per_s,
            4.0 * sp.gains.crossover_rad_per_s
        ));
        assert!(close(
            fast.gains.filter_pole_rad_per_s,
            4.0 * sp.gains.filter_pole_rad_per_s
        ));
        for k in 0..4 {
            assert!(close(
                fast.gains.integral_gain[k],
                4.0 * sp.gains.integral_gain[k]
            ));
        }
        let (s, f) = (sp.soc_gains, fast.soc_gains);
        assert!(close(f.proportional_per_s, 4.0 * s.proportional_per_s));
        assert!(close(f.integral_per_s2, 16.0 * s.integral_per_s2));
        assert!(close(f.correction_min_w, 4.0 * s.correction_min_w));
        assert!(close(f.correction_max_w, 4.0 * s.correction_max_w));
        // What the study leaves alone: the model, Algorithm 1's u and the priority.
        assert_eq!(fast.initial_u, sp.initial_u);
        assert_eq!(fast.gains.priority, sp.gains.priority);
        assert_eq!(fast.gains.alpha_w, sp.gains.alpha_w);
        fast.validate().unwrap();
        Ems::from_setpoint(&fast, BikeParams::default()).unwrap();
    }
}
