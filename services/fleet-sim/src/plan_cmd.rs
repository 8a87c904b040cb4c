//! `fleet-sim plan`: the minimum-energy ride planner of ems-core on the command line.
//!
//! Reads an elevation profile (CSV `s_m,z_m` or GPX with `<ele>`), plans the voltage
//! that covers `v̄·T` in `T` seconds with the least battery energy, and prints one JSON
//! object on stdout (`--json`) or a short summary. Logs go to stderr. Every refusal
//! (unreadable file, bad profile, infeasible speed) exits non-zero with a message.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use ems_core::plan::{self, BikeKind, profile};

/// Arguments of `fleet-sim plan`.
#[derive(Debug, Args)]
pub struct PlanArgs {
    /// Elevation profile: CSV with columns `s_m,z_m`, or GPX with elevations.
    #[arg(long)]
    pub profile: PathBuf,
    /// Time budget T, s.
    #[arg(long)]
    pub duration_s: f64,
    /// Minimum average speed v̄, km/h (the ride covers at least v̄·T).
    #[arg(long)]
    pub min_avg_speed_kmh: f64,
    /// Also compute the exact optimum and the best constant voltage.
    #[arg(long)]
    pub exact: bool,
    /// Which bike: `paper` (A* paper, Tables 1–2) or `fleet`.
    #[arg(long, default_value = "paper", value_parser = parse_bike)]
    pub bike: BikeKind,
    /// A* position step Δs between layers, m (default 10 m; 1 to 100 m).
    #[arg(long)]
    pub ds_m: Option<f64>,
    /// Print the plan as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Also draw the voltage and speed against time as an SVG (like the paper's
    /// Figs. 12–15; the exact optimum and the constant voltage too with `--exact`).
    #[arg(long)]
    pub svg: Option<PathBuf>,
}

/// Range of `--ds-m`, m (see [`run`]).
const MIN_DS_M: f64 = 1.0;
const MAX_DS_M: f64 = 100.0;

fn parse_bike(s: &str) -> Result<BikeKind, String> {
    match s {
        "paper" => Ok(BikeKind::Paper),
        "fleet" => Ok(BikeKind::Fleet),
        other => Err(format!(
            "unknown bike `{other}` (expected `paper` or `fleet`)"
        )),
    }
}

/// Run the command.
pub fn run(args: PlanArgs) -> Result<()> {
    let meta = std::fs::metadata(&args.profile)
        .with_context(|| format!("cannot read profile {}", args.profile.display()))?;
    if meta.len() as usize > profile::MAX_TEXT_BYTES {
        bail!(
            "profile {} is {} bytes, more than the {} accepted",
            args.profile.display(),
            meta.len(),
            profile::MAX_TEXT_BYTES
        );
    }
    let text = std::fs::read_to_string(&args.profile)
        .with_context(|| format!("cannot read profile {}", args.profile.display()))?;
    let route = profile::parse_profile(&text)
        .map_err(plan::PlanError::from)
        .with_context(|| format!("profile {}", args.profile.display()))?;
    let model = plan::bike_model(args.bike);
    let mut settings = plan::default_settings(&model);
    if let Some(ds) = args.ds_m {
        // The layers are allocated before any node budget applies: at 1 mm
        // a 100 km route asked for 10^8 of them (gigabytes). The search's
        // finest layers, the first steps from rest, are 1 m; finer spacing
        // only multiplies the graph, and past 100 m an edge spans most of a
        // climb's change of grade.
        if !(ds.is_finite() && (MIN_DS_M..=MAX_DS_M).contains(&ds)) {
            bail!("--ds-m must be {MIN_DS_M} to {MAX_DS_M} m, got {ds}");
        }
        settings.ds_m = ds;
    }
    eprintln!(
        "planning {:.0} m of a {:.0} m profile in {} s (ds {} m, bike {:?})",
        args.min_avg_speed_kmh / 3.6 * args.duration_s,
        route.length_m(),
        args.duration_s,
        settings.ds_m,
        args.bike
    );
    let t0 = Instant::now();
    let mut report = plan::plan_profile(
        &model,
        &route,
        args.duration_s,
        args.min_avg_speed_kmh,
        &settings,
        args.exact,
        plan::Cancel::NEVER,
    )?;
    report.bike = args.bike;
    let elapsed_ms = t0.elapsed().as_secs_f64() * 1e3;
    eprintln!(
        "done in {elapsed_ms:.0} ms: {:.4} Wh, {} nodes expanded",
        report.energy_wh, report.nodes_expanded
    );
    if let Some(path) = &args.svg {
        draw(path, &model, &route, &report)
            .with_context(|| format!("cannot draw {}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    if args.json {
        let mut v = serde_json::to_value(&report)?;
        v["elapsed_ms"] = serde_json::json!(elapsed_ms);
        println!("{}", serde_json::to_string(&v)?);
    } else {
        println!(
            "energy {:.4} Wh over {:.1} m at {:.2} km/h ({} nodes expanded)",
            report.energy_wh, report.distance_m, report.avg_speed_kmh, report.nodes_expanded
        );
        if let (Some(e), Some(c)) = (report.exact_energy_wh, report.constant_energy_wh) {
            println!("exact optimum {e:.4} Wh, best constant voltage {c:.4} Wh");
        }
    }
    Ok(())
}

/// Speed of `control` re-simulated on `model`, sampled at its knots, m/s.
fn speeds(model: &plan::BikeModel, route: &plan::Profile, c: &plan::ControlReport) -> Vec<f64> {
    let control = plan::Control {
        t_s: c.t_s.clone(),
        voltage_v: c.voltage_v.clone(),
    };
    plan::simulate(model, route, &control, plan::model::FINE_DT_S).knot_speed_mps
}

/// Two panels: voltage (V) and speed (km/h) against time.
fn draw(
    path: &std::path::Path,
    model: &plan::BikeModel,
    route: &plan::Profile,
    r: &plan::PlanReport,
) -> Result<()> {
    use plotters::prelude::*;
    let root = SVGBackend::new(path, (900, 640)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((2, 1));
    let mut series: Vec<(String, plan::ControlReport, RGBColor)> =
        vec![("A*".to_string(), r.control.clone(), RED)];
    if let Some(c) = &r.exact_control {
        series.push(("exact".to_string(), c.clone(), BLUE));
    }
    if let Some(u) = r.constant_voltage_v {
        series.push((
            "constant".to_string(),
            plan::ControlReport {
                t_s: (0..=200).map(|k| r.duration_s * k as f64 / 200.0).collect(),
                voltage_v: vec![u; 201],
            },
            BLACK,
        ));
    }
    let title = format!(
        "{:.0} m in {:.0} s: A* {:.3} Wh{}",
        r.distance_m,
        r.duration_s,
        r.energy_wh,
        match (r.exact_energy_wh, r.constant_energy_wh) {
            (Some(e), Some(c)) => format!(", exact {e:.3} Wh, constant {c:.3} Wh"),
            _ => String::new(),
        }
    );
    let u_max = model.max_voltage_v;
    let mut top = ChartBuilder::on(&panels[0])
        .caption(&title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..r.duration_s, 0.0..u_max * 1.05)?;
    top.configure_mesh()
        .x_desc("t (s)")
        .y_desc("voltage (V)")
        .draw()?;
    for (name, c, color) in &series {
        let pts: Vec<(f64, f64)> = c
            .t_s
            .iter()
            .copied()
            .zip(c.voltage_v.iter().copied())
            .collect();
        let color = *color;
        top.draw_series(LineSeries::new(pts, color))?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
    }
    top.configure_series_labels()
        .background_style(WHITE)
        .border_style(BLACK)
        .draw()?;
    let mut bottom = ChartBuilder::on(&panels[1])
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..r.duration_s, 0.0..35.0)?;
    bottom
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc("speed (km/h)")
        .draw()?;
    for (_, c, color) in &series {
        let v = speeds(model, route, c);
        let pts: Vec<(f64, f64)> = c
            .t_s
            .iter()
            .copied()
            .zip(v.iter().map(|x| x * 3.6))
            .collect();
        bottom.draw_series(LineSeries::new(pts, *color))?;
    }
    root.present()?;
    Ok(())
}
