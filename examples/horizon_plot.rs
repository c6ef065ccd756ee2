//! Draws the plots of `bench/acados/run horizon`: a quantity per control
//! step against the horizon N for kestrel and acados, one line per solver
//! and mode (solid RTI, dashed SQP). For the time: the median of the per-run
//! p50s, with the range of the per-run p50s as error bars; for the
//! instruction counts (`--instructions`, deterministic): one value per N, no
//! bars. Input: the JSON that `bench/acados/horizon.py` writes (`title`,
//! `x_label`, `y_label`, `series[]` of `label`, `who`, `mode`, `points` =
//! `[N, value, low, high]`; `low == high == value` draws no bar).
//!
//!     cargo run --release --example horizon_plot -- plot.json horizon.png

use std::error::Error;

use plotters::prelude::*;
use plotters::style::FontStyle;
use serde::Deserialize;

static FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

#[derive(Deserialize)]
struct Plot {
    title: String,
    x_label: String,
    y_label: String,
    series: Vec<Series>,
}

#[derive(Deserialize)]
struct Series {
    label: String,
    who: String,
    mode: String,
    points: Vec<[f64; 4]>,
}

fn main() -> Result<(), Box<dyn Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [input, output] = args.as_slice() else {
        return Err("usage: horizon_plot PLOT.json OUT.png".into());
    };
    let plot: Plot = serde_json::from_str(&std::fs::read_to_string(input)?)?;
    plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).map_err(|_| "bad bundled font")?;

    let all = || plot.series.iter().flat_map(|s| s.points.iter());
    let x_max = all().map(|p| p[0]).fold(1.0, f64::max) * 1.05;
    let y_max = all().map(|p| p[3]).fold(1e-3, f64::max) * 1.1;

    let root = BitMapBackend::new(output, (1000, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(&plot.title, (FAMILY, 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..x_max, 0.0..y_max)?;
    chart
        .configure_mesh()
        .x_desc(plot.x_label.as_str())
        .y_desc(plot.y_label.as_str())
        .label_style((FAMILY, 14))
        .axis_desc_style((FAMILY, 16))
        .draw()?;
    for s in &plot.series {
        let color = if s.who == "kestrel" { RGBColor(31, 119, 180) } else { RGBColor(214, 39, 40) };
        let style = color.stroke_width(2);
        let line = s.points.iter().map(|p| (p[0], p[1]));
        let drawn = if s.mode == "sqp" {
            chart.draw_series(DashedLineSeries::new(line, 8, 5, style))?
        } else {
            chart.draw_series(LineSeries::new(line, style))?
        };
        let dashed = s.mode == "sqp";
        drawn.label(s.label.as_str()).legend(move |(x, y)| {
            let end = if dashed { x + 10 } else { x + 20 };
            PathElement::new(vec![(x, y), (end, y)], color.stroke_width(2))
        });
        // the range of the per-run p50s (plotters' ErrorBar needs a feature this crate does not enable)
        chart.draw_series(
            s.points
                .iter()
                .filter(|p| p[3] > p[2])
                .map(|p| PathElement::new(vec![(p[0], p[2]), (p[0], p[3])], color.stroke_width(1))),
        )?;
        chart.draw_series(s.points.iter().map(|p| Circle::new((p[0], p[1]), 4, color.filled())))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font((FAMILY, 15))
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
