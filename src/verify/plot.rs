//! The position error plot of a verification (SVG, text as `<text>`): east,
//! north and radial error against time since the alignment, where the
//! Schuler oscillation (84.4 min) rides on the gyro errors' linear growth;
//! the fitted drift rate as a dashed line, and with a compensation the
//! predicted 95 % bound.

use plotters::prelude::*;

use super::metrics::{ErrorPoint, NMI_M};
use super::verifier::Verification;
use crate::svg::{self, GREY};

const EAST: RGBColor = svg::RED;
const NORTH: RGBColor = svg::BLUE;
const RADIAL: RGBColor = svg::NEAR_BLACK;

pub fn position_error_figure(v: &Verification) -> Result<String, svg::DrawError> {
    svg::document((760, 480), |root| {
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
        let frame = svg::Frame {
            caption: &title,
            caption_px: 15,
            margin_px: 12,
            margin_right_px: None,
            x_label_px: 40,
            y_label_px: 70,
        };
        let mut chart = frame.chart(root, 0.0..t_end_min, y_lo..y_hi)?;
        svg::axes(&mut chart, "time since alignment (min)", "position error (m)", 12).draw()?;
        let line = |f: fn(&ErrorPoint) -> f64| -> Vec<(f64, f64)> {
            std::iter::once((0.0, 0.0)).chain(v.series.iter().map(|p| (p.t_s / 60.0, f(p)))).collect()
        };
        for (name, colour, width, f) in [
            ("east", EAST, 2, (|p: &ErrorPoint| p.east_m) as fn(&ErrorPoint) -> f64),
            ("north", NORTH, 1, |p: &ErrorPoint| p.north_m),
            ("radial", RADIAL, 2, |p: &ErrorPoint| p.radial_m),
        ] {
            chart
                .draw_series(LineSeries::new(line(f), colour.stroke_width(width)))?
                .label(name)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], colour.stroke_width(width)));
        }
        let dashed = |slope_m_s: f64| svg::dashes(t_end_min, 40, |t_min| slope_m_s * t_min * 60.0);
        if drift_m_s.is_finite() {
            chart
                .draw_series(dashed(drift_m_s).into_iter().map(|d| PathElement::new(d, RADIAL.stroke_width(1))))?
                .label(format!("drift rate {:.3} nmi/h (least squares)", v.metrics.drift_nmi_h))
                .legend(|(x, y)| PathElement::new([(x, y), (x + 6, y)], RADIAL));
        }
        if let (Some(b), Some(p)) = (bound_m_s, &v.prediction) {
            chart
                .draw_series(dashed(b).into_iter().map(|d| PathElement::new(d, GREY.stroke_width(2))))?
                .label(format!("predicted 97.5 % bound {:.3} nmi/h", p.drift_nmi_h_interval[1]))
                .legend(|(x, y)| PathElement::new([(x, y), (x + 6, y)], GREY.stroke_width(2)));
        }
        svg::legend(&mut chart, Some(SeriesLabelPosition::UpperLeft), 0.85)
    })
}
