//! What the station's SVG figures share (plotters' SVG backend: text is
//! written as `<text>` elements, so no font files are needed): the document
//! on white, a chart's frame and axes, the legend box, tick labels, log and
//! dashed polylines, and the colours. Used by `report::plots` (certificate
//! and history), `noise::plot` (Allan deviation) and `verify::plot`
//! (position error).
//!
//! Its one rule: a leaf. It imports nothing from the crate; a figure's
//! content (what is drawn) stays with the module that owns the data.

use plotters::chart::MeshStyle;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::coord::Shift;
use plotters::prelude::*;

pub const FONT: &str = "sans-serif";

/// The three axes' (or east, north, up) colours, in that order.
pub const RED: RGBColor = RGBColor(0xc6, 0x28, 0x28);
pub const GREEN: RGBColor = RGBColor(0x2e, 0x7d, 0x32);
pub const BLUE: RGBColor = RGBColor(0x15, 0x65, 0xc0);
/// Model and bound lines.
pub const GREY: RGBColor = RGBColor(0x75, 0x75, 0x75);
/// A total (the radial error).
pub const NEAR_BLACK: RGBColor = RGBColor(0x21, 0x21, 0x21);

/// A figure's drawing area (the whole document, or one panel of it).
pub type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;

/// Drawing a figure failed: plotters' error (its text is plotters' own
/// debug form, as the station has always shown it).
#[derive(Debug, thiserror::Error)]
#[error("{0:?}")]
pub struct DrawError(#[from] DrawingAreaErrorKind<std::io::Error>);

/// An SVG document `size_px` wide and high, on white; `draw` fills it.
pub fn document(
    size_px: (u32, u32),
    draw: impl FnOnce(&Area<'_>) -> Result<(), DrawError>,
) -> Result<String, DrawError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size_px).into_drawing_area();
        root.fill(&WHITE)?;
        draw(&root)?;
        root.present()?;
    }
    Ok(svg)
}

/// A figure or panel with nothing to plot: only its title, which says why.
pub fn title_only(area: &Area<'_>, title: &str, font_px: u32) -> Result<(), DrawError> {
    area.titled(title, (FONT, font_px))?;
    Ok(())
}

/// A chart on an [`Area`], over x by y.
pub type Chart<'a, 'b, X, Y> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<X, Y>>;

/// A chart's frame: the caption above it and the room (px) around it and
/// for the tick labels.
pub struct Frame<'s> {
    pub caption: &'s str,
    pub caption_px: u32,
    pub margin_px: u32,
    /// Wider than `margin_px` on the right (a tick label that would be cut).
    pub margin_right_px: Option<u32>,
    pub x_label_px: u32,
    pub y_label_px: u32,
}

impl Frame<'_> {
    /// The chart over `x` by `y` (plain ranges, or `.log_scale()` ones).
    pub fn chart<'a, 'b, X: AsRangedCoord, Y: AsRangedCoord>(
        &self,
        area: &'a Area<'b>,
        x: X,
        y: Y,
    ) -> Result<Chart<'a, 'b, X::CoordDescType, Y::CoordDescType>, DrawError> {
        let mut b = ChartBuilder::on(area);
        b.caption(self.caption, (FONT, self.caption_px)).margin(self.margin_px);
        if let Some(r) = self.margin_right_px {
            b.margin_right(r);
        }
        b.x_label_area_size(self.x_label_px)
            .y_label_area_size(self.y_label_px)
            .build_cartesian_2d(x, y)
            .map_err(DrawError)
    }
}

/// The axes: their descriptions and the tick labels' size. The caller may
/// set more (grid, tick counts, formatters) before `.draw()`.
pub fn axes<'a, 'b, DB, X, Y, XT, YT>(
    chart: &'b mut ChartContext<'a, DB, Cartesian2d<X, Y>>,
    x_desc: &str,
    y_desc: &str,
    label_px: u32,
) -> MeshStyle<'a, 'b, X, Y, DB>
where
    DB: DrawingBackend,
    X: Ranged<ValueType = XT> + ValueFormatter<XT>,
    Y: Ranged<ValueType = YT> + ValueFormatter<YT>,
{
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(x_desc).y_desc(y_desc).label_style((FONT, label_px));
    mesh
}

/// The legend box: the series' labels on white at `background_alpha`, a
/// black border, 11 px text; at `position` (plotters' default, middle
/// right, when `None`).
pub fn legend<'a, 'b: 'a, X: Ranged, Y: Ranged>(
    chart: &mut ChartContext<'a, SVGBackend<'b>, Cartesian2d<X, Y>>,
    position: Option<SeriesLabelPosition>,
    background_alpha: f64,
) -> Result<(), DrawError> {
    let mut labels = chart.configure_series_labels();
    if let Some(p) = position {
        labels.position(p);
    }
    labels
        .label_font((FONT, 11))
        .background_style(WHITE.mix(background_alpha))
        .border_style(BLACK)
        .draw()
        .map_err(DrawError)
}

/// A tick label: a rounding error away from zero is zero (not `-2.78e-17`;
/// `span` is the axis' extent), at most 5 significant digits, no trailing
/// zeros.
pub fn tick_label(y: f64, span: f64) -> String {
    fmt_tick(snap_zero(y, span))
}

fn snap_zero(y: f64, span: f64) -> f64 {
    if y.abs() < 1e-9 * span.abs() {
        0.0
    } else {
        y
    }
}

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

/// `n + 1` abscissae from `x0` to `x1`, evenly spaced on a log axis.
pub fn log_grid(x0: f64, x1: f64, n: usize) -> Vec<f64> {
    (0..=n).map(|i| x0 * (x1 / x0).powf(i as f64 / n as f64)).collect()
}

/// A dashed line `y(x)` over `0..=x_end`: the span cut in `pieces`, every
/// other piece drawn, each dash a two-point polyline.
pub fn dashes(x_end: f64, pieces: usize, y: impl Fn(f64) -> f64) -> Vec<Vec<(f64, f64)>> {
    (0..=pieces)
        .filter(|i| i % 2 == 0)
        .map(|i| {
            let (a, b) = (i as f64 / pieces as f64 * x_end, (i + 1) as f64 / pieces as f64 * x_end);
            vec![(a, y(a)), (b, y(b))]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    #[test]
    fn tick_labels_are_short_and_zero_is_zero() {
        assert_eq!(super::tick_label(-2.78e-17, 1.0), "0");
        assert_eq!(super::tick_label(0.05, 1.0), "0.05");
        assert_eq!(super::tick_label(123.456789, 1.0), "123.46");
        assert_eq!(super::tick_label(2.5e-5, 1e-4), "2.50e-5");
    }

    #[test]
    fn a_dashed_line_draws_every_other_piece() {
        let d = super::dashes(4.0, 4, |x| 2.0 * x);
        assert_eq!(d, vec![vec![(0.0, 0.0), (1.0, 2.0)], vec![(2.0, 4.0), (3.0, 6.0)], vec![(4.0, 8.0), (5.0, 10.0)]]);
        let g = super::log_grid(1.0, 100.0, 2);
        assert!((g[1] - 10.0).abs() < 1e-12 && g[0] == 1.0 && (g[2] - 100.0).abs() < 1e-12);
    }
}
