//! `fleet-sim ride`: one simulated ride.
//!
//! Contract (kept stable for later issues): `fleet-sim ride --rider
//! fit|sedentary|athletic --duration-s 1200 --seed 7 --assist none
//! [--soc-start 0.6] [--rate-hz 100] [--params FILE] [--out DIR] --json`.
//! The same seed gives the same trip whatever `--assist` is, so two bikes can
//! be compared on one trip. With `--out DIR` it writes `ride.csv` (the time
//! series) and `ride.svg` (speed, slope and the cruise-speed distribution,
//! like the CS paper's Figs. 5 and 10).

use crate::ems_cmd;
use crate::plot;
use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use ems_core::controller::{ConventionalAssist, MotorController, NoAssist};
use ems_core::ems::Ems;
use ems_core::ems::profile::Profile;
use ems_core::params::BikeParams;
use ems_core::ride::{RideConfig, RideStep, RideSummary, simulate_ride};
use ems_core::rider::RiderType;
use ems_core::trip::Primitive;
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Rider type on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RiderArg {
    /// Low fitness.
    Sedentary,
    /// Average fitness.
    Fit,
    /// High fitness.
    Athletic,
}

impl From<RiderArg> for RiderType {
    fn from(r: RiderArg) -> Self {
        match r {
            RiderArg::Sedentary => RiderType::Sedentary,
            RiderArg::Fit => RiderType::Fit,
            RiderArg::Athletic => RiderType::Athletic,
        }
    }
}

/// Which motor controller rides the bike.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum AssistArg {
    /// The muscular bike: no motor action (the loads still drain the battery).
    None,
    /// The charge-sustaining EMS with the rider type's default profile.
    Ems,
    /// A plain cadence-sensor assist that does not sustain charge.
    Conventional,
}

impl AssistArg {
    fn name(self) -> &'static str {
        match self {
            AssistArg::None => "none",
            AssistArg::Ems => "ems",
            AssistArg::Conventional => "conventional",
        }
    }
}

/// Arguments of `fleet-sim ride`.
#[derive(Debug, Args)]
pub struct RideArgs {
    /// Rider type.
    #[arg(long, value_enum, default_value = "fit")]
    pub rider: RiderArg,
    /// Requested trip duration before the final braking, s.
    #[arg(long, default_value_t = 1200.0)]
    pub duration_s: f64,
    /// Seed of the trip generator.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Motor controller.
    #[arg(long, value_enum, default_value = "none")]
    pub assist: AssistArg,
    /// State of charge at unlock, fraction 0..1.
    #[arg(long, default_value_t = 0.6)]
    pub soc_start: f64,
    /// Simulation rate, Hz.
    #[arg(long, default_value_t = 100.0)]
    pub rate_hz: f64,
    /// Bike parameter file (TOML or JSON, every field required).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Directory for the time series (CSV) and the plot (SVG).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The JSON report of one ride.
#[derive(Debug, Serialize)]
struct RideReport {
    rider: &'static str,
    seed: u64,
    assist: &'static str,
    rate_hz: f64,
    #[serde(flatten)]
    summary: RideSummary,
    /// With `--assist ems`: the set-point, the EMS summary (ψ_j, control
    /// variables, energy by manoeuvre) and the SoC reference at lock.
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    ems: Option<serde_json::Map<String, serde_json::Value>>,
}

/// Load a bike parameter file by its extension.
pub fn load_params(path: &Path) -> Result<BikeParams> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let parsed = match path.extension().and_then(|e| e.to_str()) {
        Some("toml") => BikeParams::from_toml(&text),
        Some("json") => BikeParams::from_json(&text),
        _ => bail!(
            "{}: parameter files must end in .toml or .json",
            path.display()
        ),
    };
    parsed.with_context(|| format!("invalid parameter file {}", path.display()))
}

/// Check the numeric flags before simulating (clap checks their syntax only).
fn validate(args: &RideArgs) -> Result<()> {
    if !(args.duration_s.is_finite() && args.duration_s > 0.0 && args.duration_s <= 86_400.0) {
        bail!(
            "--duration-s must be in (0, 86400], got {}",
            args.duration_s
        );
    }
    if !(0.0..=1.0).contains(&args.soc_start) {
        bail!(
            "--soc-start must be a fraction in 0..1, got {}",
            args.soc_start
        );
    }
    if !(args.rate_hz.is_finite() && (1.0..=10_000.0).contains(&args.rate_hz)) {
        bail!("--rate-hz must be in 1..10000, got {}", args.rate_hz);
    }
    Ok(())
}

/// Run `fleet-sim ride`.
pub fn run(args: &RideArgs) -> Result<()> {
    validate(args)?;
    let rider: RiderType = args.rider.into();
    let mut cfg = RideConfig::new(rider, args.duration_s, args.seed);
    cfg.soc_start = args.soc_start;
    cfg.rate_hz = args.rate_hz;
    if let Some(path) = &args.params {
        cfg.bike = load_params(path)?;
        cfg.trip.vehicle = cfg.bike.vehicle;
    }
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    // The EMS ride's own figures (u, motor power, SoC against SoC₀, like the
    // CS paper's Figs. 11–12) and its JSON come from the EMS experiment
    // runner; the same seed and set-point make it the very ride simulated below.
    let mut ems = None;
    let mut controller: Box<dyn MotorController> = match args.assist {
        AssistArg::None => Box::new(NoAssist),
        AssistArg::Conventional => Box::new(ConventionalAssist::new(cfg.bike)),
        AssistArg::Ems => {
            let (_, extra) = ems_cmd::ride_ems_json(&cfg, args.out.as_deref())?;
            ems = extra.as_object().cloned();
            let sp = ems_cmd::setpoint_for(Profile::default_for(rider), cfg.soc_start, cfg.bike)?;
            Box::new(Ems::from_setpoint(&sp, cfg.bike)?)
        }
    };
    let mut series = Series::default();
    let record = args.out.is_some();
    let summary = simulate_ride(&cfg, controller.as_mut(), |s| {
        if record {
            series.push(s);
        }
    })?;
    if let Some(dir) = &args.out {
        series.write_csv(&dir.join("ride.csv"))?;
        series.plot(&dir.join("ride.svg"), rider.name())?;
        series.plot_energy(&dir.join("ride_energy.svg"))?;
        eprintln!(
            "wrote ride.csv, ride.svg and ride_energy.svg in {}",
            dir.display()
        );
    }
    let report = RideReport {
        rider: rider.name(),
        seed: args.seed,
        assist: args.assist.name(),
        rate_hz: args.rate_hz,
        summary,
        ems,
    };
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    if args.json {
        serde_json::to_writer(&mut out, &report)?;
        writeln!(out)?;
    } else {
        writeln!(
            out,
            "{} rider, seed {}, assist {}: {:.0} s, {:.2} km at {:.1} km/h\n\
             pedal energy {:.1} Wh, battery energy {:.2} Wh, SoC {:.4} -> {:.4}\n\
             xi {:.3} (consistent {:.3}), var(T_crank) {:.1} N^2 m^2, {} steps",
            report.rider,
            report.seed,
            report.assist,
            summary.duration_s,
            summary.distance_m / 1000.0,
            summary.mean_speed_kmh,
            summary.pedal_energy_j / 3600.0,
            summary.battery_energy_j / 3600.0,
            summary.soc_start,
            summary.soc_end,
            summary.sof_index,
            summary.sof_index_consistent,
            summary.torque_variance,
            summary.steps
        )?;
    }
    Ok(())
}

/// The recorded time series, decimated to at most 10 Hz for files.
#[derive(Debug, Default)]
struct Series {
    rows: Vec<Row>,
    next_t_s: f64,
    cruise_speeds_kmh: Vec<f64>,
}

#[derive(Debug, Clone, Copy)]
struct Row {
    t_s: f64,
    speed_ref_kmh: f64,
    speed_kmh: f64,
    slope_deg: f64,
    primitive: &'static str,
    crank_torque_nm: f64,
    pedal_force_n: f64,
    cadence_rpm: f64,
    motor_current_a: f64,
    motor_power_w: f64,
    friction_brake_nm: f64,
    battery_power_w: f64,
    soc: f64,
    sof: f64,
    sof_consistent: f64,
}

impl Series {
    fn push(&mut self, s: &RideStep) {
        // Cruise as the CS paper's classifier sees it: freewheel engaged on flat.
        if s.rider.freewheel_engaged
            && s.trip.slope_rad.abs() < 1.25f64.to_radians()
            && s.plant.speed_mps > 10.0 / 3.6
        {
            self.cruise_speeds_kmh.push(s.plant.speed_mps * 3.6);
        }
        if s.t_s + 1e-9 < self.next_t_s {
            return;
        }
        self.next_t_s += 0.1;
        self.rows.push(Row {
            t_s: s.t_s,
            speed_ref_kmh: s.trip.speed_ref_mps * 3.6,
            speed_kmh: s.plant.speed_mps * 3.6,
            slope_deg: s.trip.slope_rad.to_degrees(),
            primitive: s.trip.primitive.map(Primitive::name).unwrap_or("end"),
            crank_torque_nm: s.rider.crank_torque_nm,
            pedal_force_n: s.rider.pedal_force_n,
            cadence_rpm: s.rider.cadence_rpm,
            motor_current_a: s.plant.motor_current_a,
            motor_power_w: s.plant.motor_power_w,
            friction_brake_nm: s.plant.friction_brake_nm,
            battery_power_w: s.plant.battery_power_w,
            soc: s.plant.soc,
            sof: s.rider.fatigue.sof,
            sof_consistent: s.rider.fatigue.sof_consistent,
        });
    }

    fn write_csv(&self, path: &Path) -> Result<()> {
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
        );
        writeln!(
            f,
            "t_s,speed_ref_kmh,speed_kmh,slope_deg,primitive,crank_torque_nm,pedal_force_n,cadence_rpm,motor_current_a,motor_power_w,friction_brake_nm,battery_power_w,soc,sof,sof_consistent"
        )?;
        for r in &self.rows {
            writeln!(
                f,
                "{:.2},{:.3},{:.3},{:.3},{},{:.3},{:.2},{:.2},{:.3},{:.2},{:.3},{:.3},{:.6},{:.5},{:.5}",
                r.t_s,
                r.speed_ref_kmh,
                r.speed_kmh,
                r.slope_deg,
                r.primitive,
                r.crank_torque_nm,
                r.pedal_force_n,
                r.cadence_rpm,
                r.motor_current_a,
                r.motor_power_w,
                r.friction_brake_nm,
                r.battery_power_w,
                r.soc,
                r.sof,
                r.sof_consistent
            )?;
        }
        Ok(())
    }

    fn plot(&self, path: &Path, rider: &str) -> Result<()> {
        let t: Vec<f64> = self.rows.iter().map(|r| r.t_s).collect();
        let speed: Vec<f64> = self.rows.iter().map(|r| r.speed_kmh).collect();
        let speed_ref: Vec<f64> = self.rows.iter().map(|r| r.speed_ref_kmh).collect();
        let slope: Vec<f64> = self.rows.iter().map(|r| r.slope_deg).collect();
        plot::mission_profile(
            path,
            &format!("Generated trip, {rider} rider"),
            &t,
            &[("reference", &speed_ref), ("speed", &speed)],
            &slope,
            &self.cruise_speeds_kmh,
        )
    }

    /// Crank torque, motor and battery power, and SoC over time.
    fn plot_energy(&self, path: &Path) -> Result<()> {
        let col = |f: fn(&Row) -> f64| self.rows.iter().map(f).collect::<Vec<f64>>();
        let t = col(|r| r.t_s);
        let torque = col(|r| r.crank_torque_nm);
        let motor = col(|r| r.motor_power_w);
        let battery = col(|r| r.battery_power_w);
        let soc = col(|r| r.soc * 100.0);
        plot::time_series(
            path,
            "Rider and powertrain",
            &t,
            "time [s]",
            &[
                plot::Panel {
                    y_label: "crank torque [N m]",
                    series: vec![("crank torque", &torque)],
                },
                plot::Panel {
                    y_label: "power [W]",
                    series: vec![("motor (wheel)", &motor), ("battery", &battery)],
                },
                plot::Panel {
                    y_label: "SoC [%]",
                    series: vec![("SoC", &soc)],
                },
            ],
        )
    }
}
