//! SVG plots (drawn with `crate::svg`): the convergence of each parameter with its
//! 1-sigma band and the steps marked (the paper's figures 2-4), the velocity
//! residuals, and the history trend plots.

use plotters::chart::MeshStyle;
use plotters::coord::ranged1d::ValueFormatter;
use plotters::prelude::*;

use super::convergence::{Convergence, ParamHistory};
use crate::svg::{self, tick_label, DrawError};

const BAND: RGBColor = RGBColor(0x9e, 0xc5, 0xfe);
const LINE: RGBColor = RGBColor(0x0d, 0x47, 0xa1);
const STEP: RGBColor = RGBColor(0xb0, 0xb0, 0xb0);

/// One panel of a figure: a parameter's history and how to label it.
pub struct Panel<'a> {
    pub title: String,
    pub history: &'a ParamHistory,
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

fn draw_panel(area: &svg::Area<'_>, conv: &Convergence, panel: &Panel, x_max_min: f64) -> Result<(), DrawError> {
    let h = panel.history;
    let Some((lo, hi)) = y_range(h) else {
        return svg::title_only(area, &format!("{}: no estimate (unobservable)", panel.title), 13);
    };
    let frame = svg::Frame {
        caption: &panel.title,
        caption_px: 13,
        margin_px: 6,
        margin_right_px: Some(16),
        x_label_px: 28,
        y_label_px: 62,
    };
    let mut chart = frame.chart(area, 0.0..x_max_min, lo..hi)?;
    certificate_axes(&mut chart, "time, min", &h.unit)
        .x_labels(6)
        .y_labels(5)
        .y_label_formatter(&|y| tick_label(*y, hi - lo))
        .draw()?;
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
        chart.draw_series(std::iter::once(Polygon::new(poly, BAND.mix(0.6).filled())))?;
        // The estimate where it is on the axis; off it, the line is left out
        // rather than drawn along the edge.
        for seg in run.split(|(_, v, _)| *v < lo || *v > hi) {
            if seg.len() >= 2 {
                chart.draw_series(LineSeries::new(seg.iter().map(|(t, v, _)| (*t, *v)), LINE.stroke_width(1)))?;
            }
        }
    }
    for s in &conv.steps {
        let x = minutes(s.t_s, conv.t0_s);
        chart.draw_series(std::iter::once(PathElement::new(vec![(x, lo), (x, hi)], STEP)))?;
    }
    Ok(())
}

/// The certificate's axes: no minor grid, 10 px ticks, 11 px descriptions.
fn certificate_axes<'a, 'b, DB, X, Y, XT, YT>(
    chart: &'b mut ChartContext<'a, DB, Cartesian2d<X, Y>>,
    x_desc: &str,
    y_desc: &str,
) -> MeshStyle<'a, 'b, X, Y, DB>
where
    DB: DrawingBackend,
    X: Ranged<ValueType = XT> + ValueFormatter<XT>,
    Y: Ranged<ValueType = YT> + ValueFormatter<YT>,
{
    let mut mesh = svg::axes(chart, x_desc, y_desc, 10);
    mesh.light_line_style(WHITE.mix(0.0)).axis_desc_style((svg::FONT, 11));
    mesh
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
pub fn convergence_figure(conv: &Convergence, panels: &[Panel], cols: usize) -> Result<String, DrawError> {
    let cols = cols.max(1);
    let rows = panels.len().div_ceil(cols).max(1);
    let (w, h) = (330 * cols as u32, 230 * rows as u32);
    svg::document((w, h), |root| {
        let areas = root.split_evenly((rows, cols));
        let x_max = x_extent(conv);
        for (area, panel) in areas.iter().zip(panels) {
            draw_panel(area, conv, panel, x_max)?;
        }
        Ok(())
    })
}

/// The zero-velocity residuals, E/N/U in mm/s, with the steps marked.
pub fn residual_figure(conv: &Convergence) -> Result<Option<String>, DrawError> {
    let Some(r) = &conv.velocity_residuals else { return Ok(None) };
    let series: [(&str, &Vec<Option<f64>>, RGBColor); 3] =
        [("east", &r.e_m_s, svg::RED), ("north", &r.n_m_s, svg::GREEN), ("up", &r.u_m_s, LINE)];
    let mut m = 0.0f64;
    for (_, v, _) in &series {
        for x in v.iter().flatten() {
            m = m.max(x.abs() * 1e3);
        }
    }
    let m = if m > 0.0 { m * 1.1 } else { 1.0 };
    let svg = svg::document((990, 300), |root| {
        let x_max = x_extent(conv);
        let frame = svg::Frame {
            caption: "Velocity residuals at the zero-velocity updates",
            caption_px: 14,
            margin_px: 8,
            margin_right_px: None,
            x_label_px: 30,
            y_label_px: 60,
        };
        let mut chart = frame.chart(root, 0.0..x_max, -m..m)?;
        certificate_axes(&mut chart, "time, min", "mm/s").draw()?;
        for s in &conv.steps {
            let x = minutes(s.t_s, conv.t0_s);
            chart.draw_series(std::iter::once(PathElement::new(vec![(x, -m), (x, m)], STEP)))?;
        }
        for (name, v, color) in series {
            chart
                .draw_series(
                    r.t_s
                        .iter()
                        .zip(v.iter())
                        .filter_map(|(t, v)| Some((minutes(*t, conv.t0_s), (*v)? * 1e3)))
                        .map(move |p| Circle::new(p, 1, color.filled())),
                )?
                .label(name)
                .legend(move |(x, y)| Circle::new((x + 8, y), 3, color.filled()));
        }
        svg::legend(&mut chart, None, 0.8)
    })?;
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

pub fn trend_figure(panels: &[TrendPanel], cols: usize) -> Result<String, DrawError> {
    let cols = cols.max(1);
    let rows = panels.len().div_ceil(cols).max(1);
    let (w, h) = (330 * cols as u32, 220 * rows as u32);
    svg::document((w, h), |root| {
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
                svg::title_only(area, &format!("{}: no values", p.title), 13)?;
                continue;
            }
            let pad = if hi > lo { 0.1 * (hi - lo) } else { lo.abs().max(1e-9) * 0.1 };
            let (lo, hi) = (lo - pad, hi + pad);
            let frame = svg::Frame {
                caption: &p.title,
                caption_px: 13,
                margin_px: 6,
                margin_right_px: None,
                x_label_px: 26,
                y_label_px: 62,
            };
            let mut chart = frame.chart(area, 0.5..(n as f64 + 0.5), lo..hi)?;
            certificate_axes(&mut chart, "calibration #", &p.unit)
                .x_labels(n.min(10))
                .x_label_formatter(&|x| format!("{x:.0}"))
                .y_label_formatter(&|y| tick_label(*y, hi - lo))
                .draw()?;
            for (i, (v, s, moved)) in p.points.iter().enumerate() {
                let Some(v) = v else { continue };
                let x = i as f64 + 1.0;
                let color = if *moved { RED } else { LINE };
                if let Some(s) = s {
                    chart.draw_series(std::iter::once(PathElement::new(vec![(x, v - s), (x, v + s)], color)))?;
                }
                chart.draw_series(std::iter::once(Circle::new((x, *v), 3, color.filled())))?;
            }
        }
        Ok(())
    })
}
