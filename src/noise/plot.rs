//! The log-log Allan deviation plot of one triad (SVG, text as `<text>`):
//! the averaged curve per axis as points, the plain curve as a thin line
//! (where the bounded angle noise shows), the fitted model per axis, and
//! each fitted term's slope line (-1 bounded angle noise, -1/2 random
//! walk, 0 bias instability, +1/2 rate random walk) for the axes' mean.

use plotters::prelude::*;

use super::fit::AllanTerms;
use super::TriadNoise;

const AXIS_COLOURS: [RGBColor; 3] =
    [RGBColor(0xc6, 0x28, 0x28), RGBColor(0x2e, 0x7d, 0x32), RGBColor(0x15, 0x65, 0xc0)];
const TERM_COLOUR: RGBColor = RGBColor(0x75, 0x75, 0x75);
const FONT: &str = "sans-serif";
const TERM_LABELS: [&str; 4] =
    ["bounded angle noise (-1)", "random walk (-1/2)", "bias instability (0)", "rate random walk (+1/2)"];

fn draw_err<E: std::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}

/// `unit`: "deg/h" or "ug"; `title`: e.g. "Gyro Allan deviation".
pub fn allan_figure(t: &TriadNoise, window_s: f64, title: &str, unit: &str) -> Result<String, String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (760, 520)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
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
            root.titled(&format!("{title}: no still data"), (FONT, 14)).map_err(draw_err)?;
            root.present().map_err(draw_err)?;
            drop(root);
            return Ok(svg);
        }
        let (x0, x1) = (tau_lo / 1.5, tau_hi * 1.5);
        let (y0, y1) = (y_lo / 3.0, y_hi * 2.0);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FONT, 16))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(64)
            .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc("tau (s)")
            .y_desc(format!("Allan deviation ({unit})"))
            .label_style((FONT, 12))
            .draw()
            .map_err(draw_err)?;
        let taus: Vec<f64> = (0..=200).map(|i| x0 * (x1 / x0).powf(i as f64 / 200.0)).collect();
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
                .draw_series(LineSeries::new(line, TERM_COLOUR.stroke_width(1)))
                .map_err(draw_err)?
                .label(*label)
                .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], TERM_COLOUR));
        }
        for (a, name) in ["x", "y", "z"].iter().enumerate() {
            let colour = AXIS_COLOURS[a];
            let plain: Vec<(f64, f64)> =
                t.plain[a].iter().filter(|p| p.avar > 0.0).map(|p| (p.tau_s, p.avar.sqrt())).collect();
            chart.draw_series(LineSeries::new(plain, colour.mix(0.45).stroke_width(1))).map_err(draw_err)?;
            let pts: Vec<(f64, f64)> =
                t.averaged[a].iter().filter(|p| p.avar > 0.0).map(|p| (p.tau_s, p.avar.sqrt())).collect();
            chart
                .draw_series(pts.iter().map(|&(x, y)| Circle::new((x, y), 3, colour.filled())))
                .map_err(draw_err)?
                .label(format!("{name}: averaged over {window_s:.2} s (points), plain (thin)"))
                .legend(move |(x, y)| Circle::new((x + 8, y), 3, colour.filled()));
            let model: Vec<(f64, f64)> = taus
                .iter()
                .filter(|&&tau| tau >= window_s && tau <= tau_hi)
                .map(|&tau| (tau, t.terms[a].avar(tau, window_s).sqrt()))
                .collect();
            chart.draw_series(LineSeries::new(model, colour.stroke_width(2))).map_err(draw_err)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font((FONT, 11))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(draw_err)?;
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}
