//! SVG plots of simulations (plotters' SVG backend: no system libraries).
//!
//! Small, general helpers: stacked time-series panels and histograms with a
//! Gaussian fit, shared by every subcommand that writes `--out DIR`.

use anyhow::{Result, anyhow};
use plotters::prelude::*;
use std::path::Path;

// The first six are the historical palette (plots of up to six series are
// unchanged); the last two serve panels with more (`series`: five policies and
// up to three SoC references).
const COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(0, 0, 0),
    RGBColor(127, 127, 127),
];

/// One panel of a stacked time-series plot.
pub struct Panel<'a> {
    /// Label of the y axis.
    pub y_label: &'a str,
    /// Named series sharing the panel's x values.
    pub series: Vec<(&'a str, &'a [f64])>,
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        return (lo - 1.0, hi + 1.0);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("plot: {e}")
}

/// One panel of line series over `x` on `area`, with a legend when it has several.
fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    x: &[f64],
    (x0, x1): (f64, f64),
    x_label: &str,
    panel: &Panel,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let (y0, y1) = range(panel.series.iter().flat_map(|(_, ys)| ys.iter().copied()));
    let mut chart = ChartBuilder::on(area)
        .margin(8)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(panel.y_label)
        .draw()
        .map_err(err)?;
    for (k, (name, ys)) in panel.series.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        chart
            .draw_series(LineSeries::new(
                x.iter().copied().zip(ys.iter().copied()),
                color.stroke_width(1),
            ))
            .map_err(err)?
            .label(*name)
            .legend(move |(lx, ly)| PathElement::new(vec![(lx, ly), (lx + 20, ly)], color));
    }
    if panel.series.len() > 1 {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
    }
    Ok(())
}

/// Stacked panels over a common x axis (time in seconds).
pub fn time_series(
    path: &Path,
    title: &str,
    x: &[f64],
    x_label: &str,
    panels: &[Panel],
) -> Result<()> {
    let height = 260 * panels.len() as u32 + 40;
    let root = SVGBackend::new(path, (1000, height)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(title, ("sans-serif", 22)).map_err(err)?;
    let areas = root.split_evenly((panels.len(), 1));
    let (x0, x1) = range(x.iter().copied());
    for (panel, area) in panels.iter().zip(areas.iter()) {
        draw_panel(area, x, (x0, x1), x_label, panel)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Mean and standard deviation of a sample.
pub fn mean_std(xs: &[f64]) -> (f64, f64) {
    if xs.is_empty() {
        return (0.0, 0.0);
    }
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// A histogram (probability density) of `values` with its Gaussian fit drawn on top.
fn histogram_on<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    values: &[f64],
    x_label: &str,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let (lo, hi) = range(values.iter().copied());
    let bins = 30usize;
    let width = (hi - lo) / bins as f64;
    let mut counts = vec![0usize; bins];
    for v in values {
        let k = (((v - lo) / width) as usize).min(bins - 1);
        counts[k] += 1;
    }
    let n = values.len().max(1) as f64;
    let density: Vec<f64> = counts.iter().map(|c| *c as f64 / (n * width)).collect();
    let (mean, std) = mean_std(values);
    let gauss = |x: f64| {
        if std > 0.0 {
            (-(x - mean).powi(2) / (2.0 * std * std)).exp()
                / (std * (2.0 * std::f64::consts::PI).sqrt())
        } else {
            0.0
        }
    };
    let y_max = density.iter().copied().fold(gauss(mean), f64::max) * 1.1 + 1e-9;
    let mut chart = ChartBuilder::on(area)
        .margin(8)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .caption(
            format!("Gaussian fit: mean {mean:.1}, std {std:.1}"),
            ("sans-serif", 16),
        )
        .build_cartesian_2d(lo..hi, 0.0..y_max)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc("density")
        .draw()
        .map_err(err)?;
    chart
        .draw_series(density.iter().enumerate().map(|(k, d)| {
            let x0 = lo + k as f64 * width;
            Rectangle::new([(x0, 0.0), (x0 + width, *d)], COLORS[0].mix(0.5).filled())
        }))
        .map_err(err)?;
    chart
        .draw_series(LineSeries::new(
            (0..=200)
                .map(|k| lo + (hi - lo) * k as f64 / 200.0)
                .map(|x| (x, gauss(x))),
            COLORS[3].stroke_width(2),
        ))
        .map_err(err)?;
    Ok(())
}

/// The CS paper's mission-profile figure (Figs. 5 and 10): speed, slope and
/// the distribution of speed while cruising with its Gaussian fit.
pub fn mission_profile(
    path: &Path,
    title: &str,
    t: &[f64],
    speeds: &[(&str, &[f64])],
    slope_deg: &[f64],
    cruise_kmh: &[f64],
) -> Result<()> {
    let root = SVGBackend::new(path, (1000, 840)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(title, ("sans-serif", 22)).map_err(err)?;
    let areas = root.split_evenly((3, 1));
    let (x0, x1) = range(t.iter().copied());
    let panels = [
        Panel {
            y_label: "speed [km/h]",
            series: speeds.to_vec(),
        },
        Panel {
            y_label: "slope [deg]",
            series: vec![("slope", slope_deg)],
        },
    ];
    for (panel, area) in panels.iter().zip(areas.iter()) {
        draw_panel(area, t, (x0, x1), "time [s]", panel)?;
    }
    histogram_on(&areas[2], cruise_kmh, "speed while cruising [km/h]")?;
    root.present().map_err(err)?;
    Ok(())
}
