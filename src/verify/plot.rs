//! The position error plot of a verification (SVG, text as `<text>`): east,
//! north and radial error against time since the alignment, where the
//! Schuler oscillation (84.4 min) rides on the gyro errors' linear growth;
//! the fitted drift rate as a dashed line, and with a compensation the
//! predicted 95 % bound.

use plotters::prelude::*;

use super::{Verification, NMI_M};

const EAST: RGBColor = RGBColor(0xc6, 0x28, 0x28);
const NORTH: RGBColor = RGBColor(0x15, 0x65, 0xc0);
const RADIAL: RGBColor = RGBColor(0x21, 0x21, 0x21);
const GREY: RGBColor = RGBColor(0x75, 0x75, 0x75);
const FONT: &str = "sans-serif";

fn draw_err<E: std::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}

pub fn position_error_figure(v: &Verification) -> Result<String, String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (760, 480)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let t_end_min = (v.metrics.duration_s / 60.0).max(1.0);
        let drift_m_s = v.metrics.drift_nmi_h * NMI_M / 3600.0;
        let bound_m_s = v.prediction.as_ref().map(|p| p.drift_nmi_h_interval[1] * NMI_M / 3600.0);
        let mut y_hi = v.series.iter().map(|p| p.radial_m).fold(1.0f64, f64::max);
        if let Some(b) = bound_m_s {
            y_hi = y_hi.max(b * v.metrics.duration_s);
        }
        let y_hi = if y_hi.is_finite() { y_hi * 1.1 } else { 1.0 };
        // Down to the lowest east or north error, so a component's sign shows.
        let y_lo = v.series.iter().map(|p| p.east_m.min(p.north_m)).fold(0.0f64, f64::min);
        let y_lo = if y_lo.is_finite() { (y_lo * 1.1).min(-0.05 * y_hi) } else { -y_hi };
        let title = format!(
            "Free-inertial position error ({}): drift {:.3} nmi/h, CEP {:.0} m",
            if v.compensated { "compensated" } else { "no compensation" },
            v.metrics.drift_nmi_h,
            v.metrics.cep_m
        );
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FONT, 15))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..t_end_min, y_lo..y_hi)
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc("time since alignment (min)")
            .y_desc("position error (m)")
            .label_style((FONT, 12))
            .draw()
            .map_err(draw_err)?;
        let line = |f: fn(&super::ErrorPoint) -> f64| -> Vec<(f64, f64)> {
            std::iter::once((0.0, 0.0)).chain(v.series.iter().map(|p| (p.t_s / 60.0, f(p)))).collect()
        };
        for (name, colour, width, f) in [
            ("east", EAST, 2, (|p: &super::ErrorPoint| p.east_m) as fn(&super::ErrorPoint) -> f64),
            ("north", NORTH, 1, |p: &super::ErrorPoint| p.north_m),
            ("radial", RADIAL, 2, |p: &super::ErrorPoint| p.radial_m),
        ] {
            chart
                .draw_series(LineSeries::new(line(f), colour.stroke_width(width)))
                .map_err(draw_err)?
                .label(name)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], colour.stroke_width(width)));
        }
        let dashed = |slope_m_s: f64| -> Vec<(f64, f64)> {
            (0..=40)
                .filter(|i| i % 2 == 0)
                .flat_map(|i| {
                    let (a, b) = (i as f64 / 40.0 * t_end_min, (i + 1) as f64 / 40.0 * t_end_min);
                    [(a, slope_m_s * a * 60.0), (b, slope_m_s * b * 60.0)]
                })
                .collect()
        };
        if drift_m_s.is_finite() {
            let pts = dashed(drift_m_s);
            chart
                .draw_series(pts.chunks(2).map(|c| PathElement::new(c.to_vec(), RADIAL.stroke_width(1))))
                .map_err(draw_err)?
                .label(format!("drift rate {:.3} nmi/h (least squares)", v.metrics.drift_nmi_h))
                .legend(|(x, y)| PathElement::new([(x, y), (x + 6, y)], RADIAL));
        }
        if let (Some(b), Some(p)) = (bound_m_s, &v.prediction) {
            let pts = dashed(b);
            chart
                .draw_series(pts.chunks(2).map(|c| PathElement::new(c.to_vec(), GREY.stroke_width(2))))
                .map_err(draw_err)?
                .label(format!("predicted 97.5 % bound {:.3} nmi/h", p.drift_nmi_h_interval[1]))
                .legend(|(x, y)| PathElement::new([(x, y), (x + 6, y)], GREY.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font((FONT, 11))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(draw_err)?;
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}
