//! The log-log Allan deviation plot of one triad (SVG, text as `<text>`):
//! the averaged curve per axis as points, the plain curve as a thin line
//! (where the bounded angle noise shows), the fitted model per axis, and
//! each fitted term's slope line (-1 bounded angle noise, -1/2 random
//! walk, 0 bias instability, +1/2 rate random walk) for the axes' mean.

use plotters::prelude::*;

use super::analysis::TriadNoise;
use super::fit::AllanTerms;
use crate::svg;

const AXIS_COLOURS: [RGBColor; 3] = [svg::RED, svg::GREEN, svg::BLUE];
const TERM_LABELS: [&str; 4] =
    ["bounded angle noise (-1)", "random walk (-1/2)", "bias instability (0)", "rate random walk (+1/2)"];

/// `unit`: "deg/h" or "ug"; `title`: e.g. "Gyro Allan deviation".
pub fn allan_figure(t: &TriadNoise, window_s: f64, title: &str, unit: &str) -> Result<String, svg::DrawError> {
    svg::document((760, 520), |root| {
        let all = t.averaged.iter().chain(t.plain.iter()).flatten();
        let (mut tau_lo, mut tau_hi, mut y_lo, mut y_hi) = (f64::MAX, 0.0f64, f64::MAX, 0.0f64);
        for p in all {
            if p.avar > 0.0 && p.avar.is_finite() {
                tau_lo = tau_lo.min(p.tau_s);
                tau_hi = tau_hi.max(p.tau_s);
                y_lo = y_lo.min(p.avar.sqrt());
                y_hi = y_hi.max(p.avar.sqrt());
            }
        }
        if !(tau_hi > 0.0 && y_hi > 0.0) {
            return svg::title_only(root, &format!("{title}: no still data"), 14);
        }
        let (x0, x1) = (tau_lo / 1.5, tau_hi * 1.5);
        let (y0, y1) = (y_lo / 3.0, y_hi * 2.0);
        let frame = svg::Frame {
            caption: title,
            caption_px: 16,
            margin_px: 12,
            margin_right_px: None,
            x_label_px: 40,
            y_label_px: 64,
        };
        let mut chart = frame.chart(root, (x0..x1).log_scale(), (y0..y1).log_scale())?;
        svg::axes(&mut chart, "tau (s)", &format!("Allan deviation ({unit})"), 12).draw()?;
        let taus = svg::log_grid(x0, x1, 200);
        let mean =
            AllanTerms::from_array(std::array::from_fn(|k| t.terms.iter().map(|c| c.as_array()[k]).sum::<f64>() / 3.0));
        for (k, label) in TERM_LABELS.iter().enumerate() {
            if mean.as_array()[k] <= 0.0 {
                continue;
            }
            let line: Vec<(f64, f64)> = taus
                .iter()
                .filter(|&&tau| tau >= window_s)
                .map(|&tau| (tau, mean.term_avar(k, tau, window_s).sqrt()))
                .filter(|(_, y)| *y >= y0 && *y <= y1)
                .collect();
            chart
                .draw_series(LineSeries::new(line, svg::GREY.stroke_width(1)))?
                .label(*label)
                .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], svg::GREY));
        }
        for (a, name) in ["x", "y", "z"].iter().enumerate() {
            let colour = AXIS_COLOURS[a];
            let plain: Vec<(f64, f64)> =
                t.plain[a].iter().filter(|p| p.avar > 0.0).map(|p| (p.tau_s, p.avar.sqrt())).collect();
            chart.draw_series(LineSeries::new(plain, colour.mix(0.45).stroke_width(1)))?;
            let pts: Vec<(f64, f64)> =
                t.averaged[a].iter().filter(|p| p.avar > 0.0).map(|p| (p.tau_s, p.avar.sqrt())).collect();
            chart
                .draw_series(pts.iter().map(|&(x, y)| Circle::new((x, y), 3, colour.filled())))?
                .label(format!("{name}: averaged over {window_s:.2} s (points), plain (thin)"))
                .legend(move |(x, y)| Circle::new((x + 8, y), 3, colour.filled()));
            let model: Vec<(f64, f64)> = taus
                .iter()
                .filter(|&&tau| tau >= window_s && tau <= tau_hi)
                .map(|&tau| (tau, t.terms[a].avar(tau, window_s).sqrt()))
                .collect();
            chart.draw_series(LineSeries::new(model, colour.stroke_width(2)))?;
        }
        svg::legend(&mut chart, Some(SeriesLabelPosition::UpperRight), 0.85)
    })
}
