//! PNG plots of a run, drawn with plotters' bitmap backend and the bundled
//! DejaVu Sans (`assets/fonts/`), so that no system font is needed:
//! position, velocity, attitude (roll/pitch/yaw) and body rates against
//! the reference over time, inputs with rotor thrusts, the 3-D path with its
//! top view, the solve-time histogram, with an estimator the estimated
//! disturbance against the true one, and with a reference governor its clock
//! and the distance to the path.

use std::error::Error;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::models::quadrotor::state;
use crate::sim::closed_loop::{RunLog, SolverMode};

/// DejaVu Sans 2.37 (Debian `fonts-dejavu-core`; licence in `assets/fonts/`).
static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
pub(crate) const FAMILY: &str = "sans-serif";

pub(crate) type PlotResult<T = ()> = Result<T, Box<dyn Error>>;
/// The whole picture of one PNG.
pub(crate) type Root<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

pub(crate) fn register_font() -> PlotResult {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT)
            .map_err(|_| "the bundled DejaVu Sans font is not a valid TrueType font".into());
    });
    result
}

pub(crate) const ACTUAL: RGBColor = RGBColor(31, 119, 180);
pub(crate) const REFERENCE: RGBColor = RGBColor(214, 39, 40);
pub(crate) const EXTRA: RGBColor = RGBColor(44, 160, 44);
pub(crate) const EXTRA2: RGBColor = RGBColor(148, 103, 189);
const SIZE_TIME: (u32, u32) = (1100, 900);

/// Writes every plot of `log` into `dir` and returns the files.
///
/// # Errors
/// A message from the drawing backend or the file system.
pub fn write_all(log: &RunLog, dir: &Path) -> Result<Vec<PathBuf>, String> {
    write_all_inner(log, dir).map_err(|e| e.to_string())
}

fn write_all_inner(log: &RunLog, dir: &Path) -> PlotResult<Vec<PathBuf>> {
    register_font()?;
    let title = format!("{} · {} · {} plant", log.scenario, log.mode, log.plant);
    let t: Vec<f64> = log.samples.iter().map(|s| s.t).collect();
    let mut files = Vec::new();
    let mut out = |name: &str| {
        let p = dir.join(name);
        files.push(p.clone());
        p
    };

    let axes = ["x", "y", "z"];
    let pos: Vec<Panel> = (0..3)
        .map(|a| Panel {
            label: format!("{} (m)", axes[a]),
            series: vec![
                ("plant", ACTUAL, log.samples.iter().map(|s| s.x[state::PX + a]).collect()),
                ("reference", REFERENCE, log.samples.iter().map(|s| s.r_ref[a]).collect()),
            ],
        })
        .collect();
    png(&out("position.png"), SIZE_TIME, |root| time_figure(root, &format!("Position: {title}"), &t, &pos))?;

    let vel: Vec<Panel> = (0..3)
        .map(|a| Panel {
            label: format!("v{} (m/s)", axes[a]),
            series: vec![
                ("plant", ACTUAL, log.samples.iter().map(|s| s.x[state::VX + a]).collect()),
                ("reference", REFERENCE, log.samples.iter().map(|s| s.v_ref[a]).collect()),
            ],
        })
        .collect();
    png(&out("velocity.png"), SIZE_TIME, |root| time_figure(root, &format!("Velocity: {title}"), &t, &vel))?;

    let euler: Vec<[f64; 3]> = log
        .samples
        .iter()
        .map(|s| euler_deg([s.x[state::QW], s.x[state::QX], s.x[state::QY], s.x[state::QZ]]))
        .collect();
    let euler_ref: Vec<[f64; 3]> =
        log.samples.iter().map(|s| euler_deg([s.q_ref[0], s.q_ref[1], s.q_ref[2], s.q_ref[3]])).collect();
    let names = ["roll (deg)", "pitch (deg)", "yaw (deg)"];
    let att: Vec<Panel> = (0..3)
        .map(|a| Panel {
            label: names[a].into(),
            series: vec![
                ("plant", ACTUAL, euler.iter().map(|e| e[a]).collect()),
                ("reference", REFERENCE, euler_ref.iter().map(|e| e[a]).collect()),
            ],
        })
        .collect();
    png(&out("attitude.png"), SIZE_TIME, |root| {
        time_figure(root, &format!("Attitude (ZYX Euler angles): {title}"), &t, &att)
    })?;

    let rates: Vec<Panel> = (0..3)
        .map(|a| Panel {
            label: format!("w{} (rad/s)", axes[a]),
            series: vec![
                ("plant", ACTUAL, log.samples.iter().map(|s| s.x[state::WX + a]).collect()),
                ("reference", REFERENCE, vec![0.0; t.len()]),
            ],
        })
        .collect();
    png(&out("rates.png"), SIZE_TIME, |root| time_figure(root, &format!("Body rates: {title}"), &t, &rates))?;

    // Inputs are held over [t_i, t_i+1): plotted at t_i.
    let tu: Vec<f64> = t[..log.steps.len()].to_vec();
    let bound = |j: usize, lb: bool| vec![if lb { log.lbu[j] } else { log.ubu[j] }; tu.len()];
    let mut inputs = vec![Panel {
        label: "fz (N)".into(),
        series: vec![
            ("fz", ACTUAL, log.steps.iter().map(|s| s.u[0]).collect()),
            ("bounds", REFERENCE, bound(0, false)),
            ("", REFERENCE, bound(0, true)),
        ],
    }];
    inputs.push(Panel {
        label: "torque (mN m)".into(),
        series: vec![
            ("tx", ACTUAL, log.steps.iter().map(|s| s.u[1] * 1e3).collect()),
            ("ty", EXTRA, log.steps.iter().map(|s| s.u[2] * 1e3).collect()),
            ("tz", EXTRA2, log.steps.iter().map(|s| s.u[3] * 1e3).collect()),
            ("tx, ty bounds", REFERENCE, vec![log.ubu[1] * 1e3; tu.len()]),
            ("", REFERENCE, vec![log.lbu[1] * 1e3; tu.len()]),
        ],
    });
    inputs.push(Panel {
        label: "rotor thrust (N)".into(),
        series: vec![
            ("F1", ACTUAL, log.steps.iter().map(|s| s.rotor[0]).collect()),
            ("F2", EXTRA, log.steps.iter().map(|s| s.rotor[1]).collect()),
            ("F3", EXTRA2, log.steps.iter().map(|s| s.rotor[2]).collect()),
            ("F4", RGBColor(255, 127, 14), log.steps.iter().map(|s| s.rotor[3]).collect()),
            ("0, F_max", REFERENCE, vec![log.f_max; tu.len()]),
            ("", REFERENCE, vec![0.0; tu.len()]),
        ],
    });
    png(&out("inputs.png"), SIZE_TIME, |root| time_figure(root, &format!("Inputs: {title}"), &tu, &inputs))?;

    // The estimate the OCP used against the force on the plant (the
    // scenarios apply no torque, so its true value is 0).
    if log.steps.iter().any(|s| s.estimate.is_some()) {
        let est = |i: usize, scale: f64| -> Vec<f64> {
            log.steps.iter().map(|s| s.estimate.map_or(f64::NAN, |e| e[i] * scale)).collect()
        };
        let mut panels: Vec<Panel> = (0..3)
            .map(|a| Panel {
                label: format!("f_ext {} (mN)", axes[a]),
                series: vec![
                    ("true", REFERENCE, log.steps.iter().map(|s| s.f_ext[a] * 1e3).collect()),
                    ("estimate", ACTUAL, est(a, 1e3)),
                ],
            })
            .collect();
        panels.push(Panel {
            label: "tau_ext (uN m)".into(),
            series: vec![
                ("true", REFERENCE, vec![0.0; tu.len()]),
                ("x", ACTUAL, est(3, 1e6)),
                ("y", EXTRA, est(4, 1e6)),
                ("z", EXTRA2, est(5, 1e6)),
            ],
        });
        png(&out("disturbance.png"), SIZE_TIME, |root| {
            time_figure(root, &format!("Disturbance and its estimate: {title}"), &tu, &panels)
        })?;
    }

    // The governed clock against real time, and how far off the path (not
    // behind the clock) the vehicle was.
    if let Some(g) = &log.governor {
        let panels = vec![
            Panel {
                label: "clock s (s)".into(),
                series: vec![
                    ("governed clock", ACTUAL, log.samples.iter().map(|s| s.s).collect()),
                    ("reference", REFERENCE, t.clone()),
                    ("end of the scenario", EXTRA, vec![g.nominal_duration; t.len()]),
                ],
            },
            Panel {
                label: "rate ds/dt".into(),
                series: vec![("ds/dt", ACTUAL, log.samples.iter().map(|s| s.s_rate).collect())],
            },
            Panel {
                label: "distance (mm)".into(),
                series: vec![
                    ("to the path", ACTUAL, log.path_distance.iter().map(|d| d * 1e3).collect()),
                    (
                        "to the governed point",
                        EXTRA2,
                        log.samples.iter().map(|s| s.position_error().norm() * 1e3).collect(),
                    ),
                ],
            },
        ];
        png(&out("governor.png"), SIZE_TIME, |root| {
            time_figure(root, &format!("Reference governor: {title}"), &t, &panels)
        })?;
    }

    png(&out("path.png"), (1300, 650), |root| path_figure(root, &format!("Path: {title}"), log))?;
    let timing = histogram_panels(log);
    let size = (1000, 300 * timing.len() as u32);
    png(&out("solve_time.png"), size, |root| {
        histogram_figure(root, &format!("Solve time per control step: {title}"), &timing)
    })?;
    Ok(files)
}

/// Draws a `size` PNG with `draw` and puts it at `path` whole or not at all
/// ([`crate::report::replace_whole`]): a reader never sees half a plot, and
/// a failed one leaves no file behind.
pub(crate) fn png(path: &Path, size: (u32, u32), draw: impl FnOnce(&Root<'_>) -> PlotResult) -> PlotResult {
    // Hidden, this process's own, and still `.png`: the backend picks the
    // encoder by the extension.
    let mut name = std::ffi::OsString::from(".");
    name.push(path.file_name().unwrap_or_default());
    name.push(format!(".partial-{}.png", std::process::id()));
    crate::report::replace_whole(path, &path.with_file_name(name), |temporary| {
        // Dropped before the rename (or the removal): the backend also
        // saves the picture when dropped.
        let root = BitMapBackend::new(temporary, size).into_drawing_area();
        draw(&root)?;
        root.present()?;
        Ok(())
    })
}

/// One subplot: a y label and named, coloured series over the common time axis.
struct Panel {
    label: String,
    series: Vec<(&'static str, RGBColor, Vec<f64>)>,
}

pub(crate) fn padded(lo: f64, hi: f64) -> Range<f64> {
    let (lo, hi) = if lo.is_finite() && hi.is_finite() { (lo, hi) } else { (-1.0, 1.0) };
    let span = hi - lo;
    let pad = if span < 1e-9 { 0.5 * lo.abs().max(hi.abs()).max(1e-3) } else { 0.06 * span };
    (lo - pad)..(hi + pad)
}

pub(crate) fn range_of<'a>(values: impl Iterator<Item = &'a f64>) -> (f64, f64) {
    values.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)))
}

fn time_figure(root: &Root<'_>, title: &str, t: &[f64], panels: &[Panel]) -> PlotResult {
    root.fill(&WHITE)?;
    let root = root.titled(title, (FAMILY, 22))?;
    let areas = root.split_evenly((panels.len(), 1));
    let t_end = t.last().copied().unwrap_or(1.0).max(1e-3);
    for (area, panel) in areas.iter().zip(panels) {
        let (lo, hi) = range_of(panel.series.iter().flat_map(|(_, _, v)| v.iter()));
        let mut chart = ChartBuilder::on(area)
            .margin(8)
            .x_label_area_size(32)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..t_end, padded(lo, hi))?;
        chart
            .configure_mesh()
            .x_desc("t (s)")
            .y_desc(panel.label.as_str())
            .y_label_formatter(&|v| tick_label(*v))
            .label_style((FAMILY, 13))
            .axis_desc_style((FAMILY, 15))
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        for (i, (name, color, values)) in panel.series.iter().enumerate() {
            let points = t.iter().copied().zip(values.iter().copied());
            let style = if i == 0 { color.stroke_width(2) } else { color.stroke_width(1) };
            let drawn = if *name == "reference" || name.contains("bound") || name.is_empty() || name.contains("F_max") {
                chart.draw_series(DashedLineSeries::new(points, 6, 4, style))?
            } else {
                chart.draw_series(LineSeries::new(points, style))?
            };
            if !name.is_empty() {
                let c = *color;
                drawn.label(*name).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font((FAMILY, 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .draw()?;
    }
    Ok(())
}

fn path_figure(root: &Root<'_>, title: &str, log: &RunLog) -> PlotResult {
    root.fill(&WHITE)?;
    let root = root.titled(title, (FAMILY, 22))?;
    let (left, right) = root.split_horizontally(650);
    let plant: Vec<(f64, f64, f64)> =
        log.samples.iter().map(|s| (s.x[state::PX], s.x[state::PY], s.x[state::PZ])).collect();
    let reference: Vec<(f64, f64, f64)> = log.samples.iter().map(|s| (s.r_ref.x, s.r_ref.y, s.r_ref.z)).collect();
    let all = || plant.iter().chain(reference.iter());
    let (x0, x1) = range_of(all().map(|p| &p.0));
    let (y0, y1) = range_of(all().map(|p| &p.1));
    let (z0, z1) = range_of(all().map(|p| &p.2));
    // Equal scales on x and y: both span the larger of the two ranges.
    let half = 0.5 * (x1 - x0).max(y1 - y0).max(1e-3);
    let (xc, yc) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let xr = padded(xc - half, xc + half);
    let yr = padded(yc - half, yc + half);
    let zr = padded(z0.min(0.0), z1);

    // 3-D view: plotters' second coordinate is the vertical one.
    let mut chart = ChartBuilder::on(&left)
        .caption("3-D (x, y, z in m; z up)", (FAMILY, 16))
        .margin(10)
        .build_cartesian_3d(xr.clone(), zr, yr.clone())?;
    chart.with_projection(|mut pb| {
        pb.yaw = 0.7;
        pb.pitch = 0.35;
        pb.scale = 0.85;
        pb.into_matrix()
    });
    chart.configure_axes().label_style((FAMILY, 12)).light_grid_style(BLACK.mix(0.08)).max_light_lines(3).draw()?;
    chart
        .draw_series(LineSeries::new(reference.iter().map(|p| (p.0, p.2, p.1)), REFERENCE.stroke_width(1)))?
        .label("reference")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], REFERENCE.stroke_width(2)));
    chart
        .draw_series(LineSeries::new(plant.iter().map(|p| (p.0, p.2, p.1)), ACTUAL.stroke_width(2)))?
        .label("plant")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], ACTUAL.stroke_width(2)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font((FAMILY, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .draw()?;

    let mut top = ChartBuilder::on(&right)
        .caption("top view", (FAMILY, 16))
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(xr, yr)?;
    top.configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .x_label_formatter(&|v| tick_label(*v))
        .y_label_formatter(&|v| tick_label(*v))
        .label_style((FAMILY, 13))
        .axis_desc_style((FAMILY, 15))
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    top.draw_series(DashedLineSeries::new(reference.iter().map(|p| (p.0, p.1)), 6, 4, REFERENCE.stroke_width(1)))?;
    top.draw_series(LineSeries::new(plant.iter().map(|p| (p.0, p.1)), ACTUAL.stroke_width(2)))?;
    if let (Some(a), Some(b)) = (plant.first(), plant.last()) {
        top.draw_series([Circle::new((a.0, a.1), 5, EXTRA.filled()), Circle::new((b.0, b.1), 5, BLACK.filled())])?;
    }
    Ok(())
}

/// The histograms of the solve-time figure: label, values, colour.
fn histogram_panels(log: &RunLog) -> Vec<(String, Vec<f64>, RGBColor)> {
    let mut panels: Vec<(String, Vec<f64>, RGBColor)> =
        vec![("solve time (ms)".into(), log.steps.iter().map(|s| s.solve_ms).collect(), ACTUAL)];
    if log.mode == SolverMode::Rti {
        panels.push(("RTI feedback (ms)".into(), log.steps.iter().map(|s| s.feedback_ms).collect(), EXTRA));
        panels.push(("RTI preparation (ms)".into(), log.steps.iter().map(|s| s.prepare_ms).collect(), EXTRA2));
    } else {
        panels.push((
            "SQP iterations per step".into(),
            log.steps.iter().map(|s| s.sqp_iterations as f64).collect(),
            EXTRA,
        ));
    }
    panels
}

fn histogram_figure(root: &Root<'_>, title: &str, panels: &[(String, Vec<f64>, RGBColor)]) -> PlotResult {
    root.fill(&WHITE)?;
    let root = root.titled(title, (FAMILY, 20))?;
    let areas = root.split_evenly((panels.len(), 1));
    for (area, (label, values, color)) in areas.iter().zip(panels) {
        let (lo, hi) = range_of(values.iter());
        let integer = label.contains("iterations");
        let (lo, mut hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) };
        let mut sorted = values.clone();
        sorted.sort_by(f64::total_cmp);
        // Rare preemption spikes would squash the histogram: cut at 2 p99 and say how many are beyond.
        let mut beyond = 0;
        if !integer && !sorted.is_empty() {
            let cut = 2.0 * crate::report::percentile(&sorted, 99.0);
            if hi > cut && cut > lo {
                hi = cut;
                beyond = sorted.iter().filter(|&&v| v > cut).count();
            }
        }
        let bins = if integer { ((hi - lo).round() as usize + 1).max(1) } else { 50 };
        let (start, width) = if integer { (lo - 0.5, 1.0) } else { (lo, ((hi - lo) / bins as f64).max(1e-6)) };
        let x_desc =
            if beyond > 0 { format!("{label} ({beyond} steps above {hi:.2} ms not shown)") } else { label.clone() };
        let bars = Histogram {
            x_desc: &x_desc,
            y_desc: "steps",
            start,
            width,
            bins,
            values: values.iter().copied().filter(|&v| v <= hi || integer),
            color: *color,
        };
        draw_histogram(area, bars, |chart, top| {
            if integer {
                return Ok(());
            }
            for (name, q, c) in [("p50", 50.0, BLACK), ("p99", 99.0, REFERENCE)] {
                let x = crate::report::percentile(&sorted, q);
                chart
                    .draw_series(DashedLineSeries::new([(x, 0.0), (x, top)], 5, 4, c.stroke_width(2)))?
                    .label(format!("{name} = {x:.3} ms"))
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .label_font((FAMILY, 13))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.4))
                .draw()?;
            Ok(())
        })?;
    }
    Ok(())
}

/// A histogram panel's chart, for what is drawn over the bars.
pub(crate) type HistogramChart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The bars of one histogram panel: `bins` bins of `width` from `start`;
/// a value outside goes to the nearest end bin, a non-finite one nowhere.
pub(crate) struct Histogram<'a, I> {
    pub x_desc: &'a str,
    pub y_desc: &'a str,
    pub start: f64,
    pub width: f64,
    pub bins: usize,
    pub values: I,
    pub color: RGBColor,
}

/// Draws `bars` into `area` in the house style, then `over(chart, top)`
/// (markers, legends; `top` is the y range's top).
pub(crate) fn draw_histogram<'a, 'b, I: Iterator<Item = f64>>(
    area: &'a Root<'b>,
    bars: Histogram<'_, I>,
    over: impl FnOnce(&mut HistogramChart<'a, 'b>, f64) -> PlotResult,
) -> PlotResult {
    let Histogram { x_desc, y_desc, start, width, bins, values, color } = bars;
    let bins = bins.max(1);
    let mut counts = vec![0usize; bins];
    for v in values.filter(|v| v.is_finite()) {
        let b = (((v - start) / width).floor().max(0.0) as usize).min(bins - 1);
        counts[b] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1).max(1) as f64 * 1.1;
    let mut chart = ChartBuilder::on(area)
        .margin(8)
        .x_label_area_size(34)
        .y_label_area_size(56)
        .build_cartesian_2d(start..(start + width * bins as f64), 0.0..top)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .y_label_formatter(&|v| if v.fract() == 0.0 { format!("{v:.0}") } else { String::new() })
        .label_style((FAMILY, 13))
        .axis_desc_style((FAMILY, 15))
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    chart.draw_series(counts.iter().enumerate().map(|(b, &c)| {
        let x0 = start + b as f64 * width;
        Rectangle::new([(x0, 0.0), (x0 + width, c as f64)], color.mix(0.8).filled())
    }))?;
    over(&mut chart, top)
}

/// ZYX Euler angles (roll, pitch, yaw) in degrees of `q = (qw, qx, qy, qz)`.
#[must_use]
pub fn euler_deg(q: [f64; 4]) -> [f64; 3] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt().max(f64::MIN_POSITIVE);
    let [w, x, y, z] = q.map(|v| v / n);
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll.to_degrees(), pitch.to_degrees(), yaw.to_degrees()]
}

/// A tick label with adaptive precision and no "-0.0".
pub(crate) fn tick_label(v: f64) -> String {
    // Ticks computed as sums of steps land at ±1e-17 instead of 0.
    let v = if v.abs() < 1e-9 { 0.0 } else { v };
    let digits = if v == 0.0 || v.abs() >= 10.0 {
        0
    } else if v.abs() >= 0.1 {
        1
    } else {
        3
    };
    let text = format!("{v:.digits$}");
    if text.trim_start_matches('-').chars().all(|c| c == '0' || c == '.') {
        text.trim_start_matches('-').to_owned()
    } else {
        text
    }
}
