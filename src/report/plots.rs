//! SVG plots (plotters' SVG backend: text is written as `<text>` elements,
//! so no font files are needed): the convergence of each parameter with its
//! 1-sigma band and the steps marked (the paper's figures 2-4), the velocity
//! residuals, and the history trend plots.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::convergence::{Convergence, ParamHistory};

const BAND: RGBColor = RGBColor(0x9e, 0xc5, 0xfe);
const LINE: RGBColor = RGBColor(0x0d, 0x47, 0xa1);
const STEP: RGBColor = RGBColor(0xb0, 0xb0, 0xb0);
const FONT: &str = "sans-serif";

/// One panel of a figure: a parameter's history and how to label it.
pub struct Panel<'a> {
    pub title: String,
    pub history: &'a ParamHistory,
}

fn draw_err<E: std::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}

/// The y range that shows convergence: the final value +- 4 sigma, widened
/// to include every point whose sigma is within 20x the final one (earlier
/// points are clipped: their bands would flatten the plot).
fn y_range(h: &ParamHistory) -> Option<(f64, f64)> {
    let last =
        h.value.iter().zip(&h.sigma).rev().find_map(|(v, s)| Some((v.as_ref().copied()?, s.as_ref().copied()?)))?;
    let (vf, sf) = last;
    let sf = if sf > 0.0 && sf.is_finite() { sf } else { vf.abs().max(1e-12) * 1e-3 };
    let (mut lo, mut hi) = (vf - 4.0 * sf, vf + 4.0 * sf);
    for (v, s) in h.value.iter().zip(&h.sigma) {
        if let (Some(v), Some(s)) = (v, s) {
            if *s <= 20.0 * sf {
                lo = lo.min(v - s);
                hi = hi.max(v + s);
            }
        }
    }
    let pad = 0.05 * (hi - lo);
    Some((lo - pad, hi + pad))
}

fn minutes(t_s: f64, t0_s: f64) -> f64 {
    (t_s - t0_s) / 60.0
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    conv: &Convergence,
    panel: &Panel,
    x_max_min: f64,
) -> Result<(), String> {
    let h = panel.history;
    let Some((lo, hi)) = y_range(h) else {
        area.titled(&format!("{}: no estimate (unobservable)", panel.title), (FONT, 13)).map_err(draw_err)?;
        return Ok(());
    };
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, (FONT, 13))
        .margin(6)
        .margin_right(16)
        .x_label_area_size(28)
        .y_label_area_size(62)
        .build_cartesian_2d(0.0..x_max_min, lo..hi)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .light_line_style(WHITE.mix(0.0))
        .x_desc("time, min")
        .y_desc(h.unit.as_str())
        .label_style((FONT, 10))
        .axis_desc_style((FONT, 11))
        .x_labels(6)
        .y_labels(5)
        .y_label_formatter(&|y| fmt_tick(snap_zero(*y, hi - lo)))
        .draw()
        .map_err(draw_err)?;
    let clamp = |y: f64| y.clamp(lo, hi);
    // The 1-sigma band, one polygon per run of numbers.
    let pts: Vec<Option<(f64, f64, f64)>> = conv
        .t_s
        .iter()
        .zip(h.value.iter().zip(&h.sigma))
        .map(|(t, (v, s))| Some((minutes(*t, conv.t0_s), (*v)?, (*s)?)))
        .collect();
    for run in pts.split(|p| p.is_none()) {
        let run: Vec<(f64, f64, f64)> = run.iter().flatten().copied().collect();
        if run.len() < 2 {
            continue;
        }
        let mut poly: Vec<(f64, f64)> = run.iter().map(|(t, v, s)| (*t, clamp(v + s))).collect();
        poly.extend(run.iter().rev().map(|(t, v, s)| (*t, clamp(v - s))));
        chart.draw_series(std::iter::once(Polygon::new(poly, BAND.mix(0.6).filled()))).map_err(draw_err)?;
        // The estimate where it is on the axis; off it, the line is left out
        // rather than drawn along the edge.
        for seg in run.split(|(_, v, _)| *v < lo || *v > hi) {
            if seg.len() >= 2 {
                chart
                    .draw_series(LineSeries::new(seg.iter().map(|(t, v, _)| (*t, *v)), LINE.stroke_width(1)))
                    .map_err(draw_err)?;
            }
        }
    }
    for s in &conv.steps {
        let x = minutes(s.t_s, conv.t0_s);
        chart.draw_series(std::iter::once(PathElement::new(vec![(x, lo), (x, hi)], STEP))).map_err(draw_err)?;
    }
    Ok(())
}

/// A tick a rounding error away from zero is zero (not `-2.78e-17`).
fn snap_zero(y: f64, span: f64) -> f64 {
    if y.abs() < 1e-9 * span.abs() {
        0.0
    } else {
        y
    }
}

/// Short tick labels: at most 5 significant digits, no trailing zeros.
fn fmt_tick(y: f64) -> String {
    if y == 0.0 {
        return "0".into();
    }
    let a = y.abs();
    if (1e-3..1e5).contains(&a) {
        let digits = (4 - a.log10().floor() as i32).clamp(0, 7) as usize;
        let s = format!("{y:.digits$}");
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    } else {
        format!("{y:.2e}")
    }
}

fn x_extent(conv: &Convergence) -> f64 {
    let last = conv
        .t_s
        .iter()
        .chain(conv.steps.iter().map(|s| &s.t_s))
        .chain(conv.velocity_residuals.iter().flat_map(|r| r.t_s.iter()))
        .fold(conv.t0_s, |a, b| a.max(*b));
    minutes(last, conv.t0_s).max(1e-3)
}

/// A figure of panels (`cols` per row) as an SVG document.
pub fn convergence_figure(conv: &Convergence, panels: &[Panel], cols: usize) -> Result<String, String> {
    let cols = cols.max(1);
    let rows = panels.len().div_ceil(cols).max(1);
    let (w, h) = (330 * cols as u32, 230 * rows as u32);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let areas = root.split_evenly((rows, cols));
        let x_max = x_extent(conv);
        for (area, panel) in areas.iter().zip(panels) {
            draw_panel(area, conv, panel, x_max)?;
        }
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}

/// The zero-velocity residuals, E/N/U in mm/s, with the steps marked.
pub fn residual_figure(conv: &Convergence) -> Result<Option<String>, String> {
    let Some(r) = &conv.velocity_residuals else { return Ok(None) };
    let series: [(&str, &Vec<Option<f64>>, RGBColor); 3] = [
        ("east", &r.e_m_s, RGBColor(0xc6, 0x28, 0x28)),
        ("north", &r.n_m_s, RGBColor(0x2e, 0x7d, 0x32)),
        ("up", &r.u_m_s, LINE),
    ];
    let mut m = 0.0f64;
    for (_, v, _) in &series {
        for x in v.iter().flatten() {
            m = m.max(x.abs() * 1e3);
        }
    }
    let m = if m > 0.0 { m * 1.1 } else { 1.0 };
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (990, 300)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let x_max = x_extent(conv);
        let mut chart = ChartBuilder::on(&root)
            .caption("Velocity residuals at the zero-velocity updates", (FONT, 14))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x_max, -m..m)
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .light_line_style(WHITE.mix(0.0))
            .x_desc("time, min")
            .y_desc("mm/s")
            .label_style((FONT, 10))
            .axis_desc_style((FONT, 11))
            .draw()
            .map_err(draw_err)?;
        for s in &conv.steps {
            let x = minutes(s.t_s, conv.t0_s);
            chart.draw_series(std::iter::once(PathElement::new(vec![(x, -m), (x, m)], STEP))).map_err(draw_err)?;
        }
        for (name, v, color) in series {
            chart
                .draw_series(
                    r.t_s
                        .iter()
                        .zip(v.iter())
                        .filter_map(|(t, v)| Some((minutes(*t, conv.t0_s), (*v)? * 1e3)))
                        .map(move |p| Circle::new(p, 1, color.filled())),
                )
                .map_err(draw_err)?
                .label(name)
                .legend(move |(x, y)| Circle::new((x + 8, y), 3, color.filled()));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font((FONT, 11))
            .draw()
            .map_err(draw_err)?;
        root.present().map_err(draw_err)?;
    }
    Ok(Some(svg))
}

/// One parameter's history across calibrations: value with 1-sigma bars
/// against the calibration's sequence number; flagged moves drawn in red.
pub struct TrendPanel {
    pub title: String,
    pub unit: String,
    /// (value, sigma, moved-since-previous flag) per calibration, oldest first.
    pub points: Vec<(Option<f64>, Option<f64>, bool)>,
}

pub fn trend_figure(panels: &[TrendPanel], cols: usize) -> Result<String, String> {
    let cols = cols.max(1);
    let rows = panels.len().div_ceil(cols).max(1);
    let (w, h) = (330 * cols as u32, 220 * rows as u32);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        for (area, p) in root.split_evenly((rows, cols)).iter().zip(panels) {
            let n = p.points.len();
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for (v, s, _) in &p.points {
                if let Some(v) = v {
                    let s = s.unwrap_or(0.0);
                    lo = lo.min(v - s);
                    hi = hi.max(v + s);
                }
            }
            if !lo.is_finite() {
                area.titled(&format!("{}: no values", p.title), (FONT, 13)).map_err(draw_err)?;
                continue;
            }
            let pad = if hi > lo { 0.1 * (hi - lo) } else { lo.abs().max(1e-9) * 0.1 };
            let (lo, hi) = (lo - pad, hi + pad);
            let mut chart = ChartBuilder::on(area)
                .caption(&p.title, (FONT, 13))
                .margin(6)
                .x_label_area_size(26)
                .y_label_area_size(62)
                .build_cartesian_2d(0.5..(n as f64 + 0.5), lo..hi)
                .map_err(draw_err)?;
            chart
                .configure_mesh()
                .light_line_style(WHITE.mix(0.0))
                .x_desc("calibration #")
                .y_desc(p.unit.as_str())
                .label_style((FONT, 10))
                .axis_desc_style((FONT, 11))
                .x_labels(n.min(10))
                .x_label_formatter(&|x| format!("{x:.0}"))
                .y_label_formatter(&|y| fmt_tick(snap_zero(*y, hi - lo)))
                .draw()
                .map_err(draw_err)?;
            for (i, (v, s, moved)) in p.points.iter().enumerate() {
                let Some(v) = v else { continue };
                let x = i as f64 + 1.0;
                let color = if *moved { RED } else { LINE };
                if let Some(s) = s {
                    chart
                        .draw_series(std::iter::once(PathElement::new(vec![(x, v - s), (x, v + s)], color)))
                        .map_err(draw_err)?;
                }
                chart.draw_series(std::iter::once(Circle::new((x, *v), 3, color.filled()))).map_err(draw_err)?;
            }
        }
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}
