//! PNG plots of the sweeps: the distributions of a Monte Carlo sweep, and
//! max and final error against the wind for the wind sweep.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::{MonteCarloRun, WindPoint};
use crate::report::plot::{
    ACTUAL, EXTRA, FAMILY, Histogram, PlotResult, REFERENCE, Root, draw_histogram, padded, png, range_of, register_font,
};

const SIZE: (u32, u32) = (1100, 900);

/// Writes `distributions.png` (histograms of RMSE, max error and per-run
/// median solve time) and `error_vs_wind.png` (max error against the drawn
/// wind, failed runs marked) into `dir`; returns the files.
///
/// # Errors
/// A message from the drawing backend or the file system.
pub fn write_monte_carlo(runs: &[MonteCarloRun], title: &str, dir: &Path) -> Result<Vec<PathBuf>, String> {
    (|| -> PlotResult<Vec<PathBuf>> {
        register_font()?;
        let flown: Vec<_> = runs.iter().filter_map(|r| r.outcome.as_ref().ok().map(|s| (r, s))).collect();
        let panels = [
            ("RMSE |r - r_des| (mm)", flown.iter().map(|(_, s)| 1e3 * s.rmse_norm_m).collect::<Vec<_>>(), ACTUAL),
            ("max |r - r_des| (mm)", flown.iter().map(|(_, s)| 1e3 * s.max_error_m).collect(), REFERENCE),
            ("median solve time per run (ms)", flown.iter().map(|(_, s)| s.solve_ms.p50).collect(), EXTRA),
        ];
        let distributions = dir.join("distributions.png");
        png(&distributions, SIZE, |root| histograms(root, &format!("Monte Carlo: {title}"), &panels))?;
        let scatter = dir.join("error_vs_wind.png");
        let points: Vec<(f64, f64, bool)> =
            flown.iter().map(|(r, s)| (r.draw.wind_fraction, 1e3 * s.max_error_m, r.succeeded())).collect();
        png(&scatter, (1100, 600), |root| error_scatter(root, &format!("Max error against wind: {title}"), &points))?;
        Ok(vec![distributions, scatter])
    })()
    .map_err(|e| e.to_string())
}

/// Writes `wind_sweep.png` (max and final error against the wind fraction,
/// without and with the estimator, and the acados anchor) into `dir`.
///
/// # Errors
/// A message from the drawing backend or the file system.
pub fn write_wind_sweep(points: &[WindPoint], title: &str, dir: &Path) -> Result<PathBuf, String> {
    (|| -> PlotResult<PathBuf> {
        register_font()?;
        let file = dir.join("wind_sweep.png");
        png(&file, SIZE, |root| wind_figure(root, &format!("Wind sweep: {title}"), points))?;
        Ok(file)
    })()
    .map_err(|e| e.to_string())
}

fn histograms(root: &Root<'_>, title: &str, panels: &[(&str, Vec<f64>, RGBColor)]) -> PlotResult {
    root.fill(&WHITE)?;
    let root = root.titled(title, (FAMILY, 20))?;
    for (area, (label, values, color)) in root.split_evenly((panels.len(), 1)).iter().zip(panels) {
        let (lo, hi) = range_of(values.iter());
        let (lo, hi) = if lo.is_finite() { (lo, hi.max(lo + 1e-9)) } else { (0.0, 1.0) };
        // About two bins per sqrt(run), so that a small sweep is not all gaps.
        let bins = ((2.0 * (values.len() as f64).sqrt()) as usize).clamp(5, 30);
        let bars = Histogram {
            x_desc: label,
            y_desc: "runs",
            start: lo,
            width: (hi - lo) / bins as f64,
            bins,
            values: values.iter().copied(),
            color: *color,
        };
        draw_histogram(area, bars, |_, _| Ok(()))?;
    }
    Ok(())
}

fn error_scatter(root: &Root<'_>, title: &str, points: &[(f64, f64, bool)]) -> PlotResult {
    root.fill(&WHITE)?;
    let root = root.titled(title, (FAMILY, 20))?;
    let (x_lo, x_hi) = range_of(points.iter().map(|p| &p.0));
    let (y_lo, y_hi) = range_of(points.iter().map(|p| &p.1));
    let mut chart = ChartBuilder::on(&root)
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(padded(x_lo.min(0.0), x_hi), padded(y_lo.min(0.0), y_hi))?;
    chart
        .configure_mesh()
        .x_desc("wind (m g)")
        .y_desc("max |r - r_des| (mm)")
        .label_style((FAMILY, 13))
        .axis_desc_style((FAMILY, 15))
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    for (ok, name, color) in [(true, "tracked", ACTUAL), (false, "lost, flipped or diverged", REFERENCE)] {
        chart
            .draw_series(points.iter().filter(|p| p.2 == ok).map(|&(x, y, _)| Circle::new((x, y), 4, color.filled())))?
            .label(name)
            .legend(move |(x, y)| Circle::new((x + 9, y), 4, color.filled()));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font((FAMILY, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .draw()?;
    Ok(())
}

/// One panel of the wind figure: which error, from a run and from the
/// anchor's (max, final) pair, and where its legend goes.
struct WindPanel {
    label: &'static str,
    kestrel: fn(&crate::report::Summary) -> f64,
    acados: fn((f64, f64)) -> f64,
    legend: SeriesLabelPosition,
}

fn wind_figure(root: &Root<'_>, title: &str, points: &[WindPoint]) -> PlotResult {
    root.fill(&WHITE)?;
    let root = root.titled(title, (FAMILY, 20))?;
    let x_hi = points.iter().map(|p| p.fraction).fold(0.1, f64::max);
    // Errors span 1e-5 .. 1 m: a log axis, floored so that a perfect run shows.
    let floor = 1e-5;
    // Legends where the curves are not: low on the right for the max error,
    // mid-height on the left for the final error.
    let panels = [
        WindPanel {
            label: "max |r - r_des| (m)",
            kestrel: |s| s.max_error_m,
            acados: |a| a.0,
            legend: SeriesLabelPosition::LowerRight,
        },
        WindPanel {
            label: "final |r - r_des| (m)",
            kestrel: |s| s.final_error_m,
            acados: |a| a.1,
            legend: SeriesLabelPosition::MiddleLeft,
        },
    ];
    for (area, WindPanel { label, kestrel: pick, acados: anchor, legend }) in
        root.split_evenly((2, 1)).iter().zip(panels)
    {
        let mut chart = ChartBuilder::on(area)
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..x_hi * 1.05, (floor..3.0).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("wind along x (m g)")
            .y_desc(label)
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .label_style((FAMILY, 13))
            .axis_desc_style((FAMILY, 15))
            .draw()?;
        for (name, color, estimated) in [("no estimator", REFERENCE, false), ("EKF", ACTUAL, true)] {
            let series: Vec<(f64, f64)> = points
                .iter()
                .filter_map(|p| {
                    let s = if estimated { &p.estimated } else { &p.nominal };
                    s.as_ref().ok().map(|s| (p.fraction, pick(s).max(floor)))
                })
                .collect();
            chart
                .draw_series(LineSeries::new(series.iter().copied(), color.stroke_width(2)))?
                .label(name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
            // Lost runs: a cross on the line.
            let lost = points.iter().filter_map(|p| {
                let s = if estimated { &p.estimated } else { &p.nominal };
                s.as_ref().ok().filter(|s| s.lost || s.flipped).map(|s| (p.fraction, pick(s).max(floor)))
            });
            chart.draw_series(lost.map(|q| Cross::new(q, 7, color.stroke_width(2))))?;
        }
        chart
            .draw_series(
                points
                    .iter()
                    .filter_map(|p| p.acados.map(|a| (p.fraction, anchor(a).max(floor))))
                    .map(|q| TriangleMarker::new(q, 7, BLACK.filled())),
            )?
            .label("acados, no estimator (anchor)")
            .legend(|(x, y)| TriangleMarker::new((x + 9, y), 6, BLACK.filled()));
        chart
            .configure_series_labels()
            .position(legend)
            .label_font((FAMILY, 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .draw()?;
    }
    Ok(())
}
