//! One chart, or panels of them side by side, drawn on a plotters backend: the mesh, the bands'
//! shading, the lines (thinned to what a pixel column can show), the legend in the emptiest corner;
//! and the RGB and SVG renderings of it.

use std::io;

use plotters::coord::Shift;
use plotters::element::{DashedPathElement, Polygon};
use plotters::prelude::*;

use crate::axis::{TARGET_TICKS, Ticks, band_drawable, data_range, drawable, nice_ticks};
use crate::font::{FAMILY, NO_FONT};
use crate::{Band, BandPoint, INK, Reference, Series};

#[cfg(test)]
mod tests;

/// Largest accepted side, so a typo cannot ask for gigabytes of canvas.
pub(crate) const MAX_SIDE: u32 = 16_384;
/// Dash pattern of dashed series, in pixels: a dash, then a gap.
const DASH: u32 = 7;
const GAP: u32 = 5;
/// Opacity of a band's shading.
const BAND_ALPHA: f64 = 0.2;

const FRAME: RGBColor = RGBColor(60, 60, 60);
const GRID: RGBColor = RGBColor(228, 228, 228);
const ZERO_LINE: RGBColor = RGBColor(175, 175, 175);
const LEGEND_BORDER: RGBColor = RGBColor(170, 170, 170);

/// `rgb` (RGB8, row-major, top row first) as the bytes of a PNG file.
pub(crate) fn encode_png(rgb: &[u8], width: u32, height: u32) -> io::Result<Vec<u8>> {
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Fast);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(rgb)?;
    writer.finish()?;
    Ok(bytes)
}

fn plotting_error<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> io::Error {
    io::Error::other(format!("drawing the chart: {e}"))
}

/// Everything one chart (or one panel of a figure) shows.
pub(crate) struct Chart<'a> {
    pub(crate) title: &'a str,
    pub(crate) x_label: &'a str,
    pub(crate) y_label: &'a str,
    pub(crate) series: &'a [Series<'a>],
    /// Drawn under the series: shading first, then the median lines.
    pub(crate) bands: &'a [Band<'a>],
    pub(crate) references: &'a [Reference<'a>],
    /// The size of the area the chart is drawn in (a panel's, in a figure).
    pub(crate) width: u32,
    pub(crate) height: u32,
    /// Whether a font is available; without one the chart has no text at all.
    pub(crate) text: bool,
}

fn check_size(width: u32, height: u32, panels: usize) -> io::Result<()> {
    let sides = (1..=MAX_SIDE).contains(&width) && (1..=MAX_SIDE).contains(&height);
    if sides && width as usize >= panels {
        return Ok(());
    }
    Err(io::Error::new(
        io::ErrorKind::InvalidInput,
        format!(
            "chart size {width}x{height} is out of range: each side must be 1..={MAX_SIDE} pixels, and the \
             width at least one pixel per panel ({panels})"
        ),
    ))
}

/// `panels` side by side on a `width`×`height` canvas as RGB8 pixels, row-major, top row first, and
/// where each panel's plot area went.
pub(crate) fn render_rgb(panels: &[Chart], width: u32, height: u32) -> io::Result<(Vec<u8>, Vec<Layout>)> {
    check_size(width, height, panels.len())?;
    let mut rgb = vec![0; width as usize * height as usize * 3];
    let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
    let layouts = draw_panels(&root, panels, false).map_err(plotting_error)?;
    root.present().map_err(plotting_error)?;
    drop(root);
    Ok((rgb, layouts))
}

/// `panels` side by side as an SVG document.
pub(crate) fn render_svg(panels: &[Chart], width: u32, height: u32) -> io::Result<String> {
    check_size(width, height, panels.len())?;
    let mut svg = String::new();
    let root = SVGBackend::with_string(&mut svg, (width, height)).into_drawing_area();
    draw_panels(&root, panels, true).map_err(plotting_error)?;
    root.present().map_err(plotting_error)?;
    drop(root);
    Ok(svg)
}

/// Splits `root` into one column per panel and draws each panel, sized to its column, in it.
fn draw_panels<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    panels: &[Chart],
    joined_paths: bool,
) -> Result<Vec<Layout>, DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    if panels.is_empty() {
        return Ok(Vec::new());
    }
    let areas = root.split_evenly((1, panels.len()));
    areas
        .iter()
        .zip(panels)
        .map(|(area, panel)| {
            let (width, height) = area.dim_in_pixel();
            Chart { width, height, ..*panel }.draw(area, joined_paths)
        })
        .collect()
}

impl Chart<'_> {
    /// The chart alone as RGB8 pixels, and where its plot area went (the tests' view of it).
    #[cfg(test)]
    fn render_rgb(&self) -> io::Result<(Vec<u8>, Layout)> {
        let (rgb, mut layouts) = render_rgb(std::slice::from_ref(self), self.width, self.height)?;
        Ok((rgb, layouts.remove(0)))
    }

    #[cfg(test)]
    fn render_svg(&self) -> io::Result<String> {
        render_svg(std::slice::from_ref(self), self.width, self.height)
    }

    /// Draws the chart on `root`. `joined_paths`: lines as polylines (for SVG, whose viewers join wide
    /// lines well) rather than as separate segments.
    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        joined_paths: bool,
    ) -> Result<Layout, DrawingAreaErrorKind<DB::ErrorType>> {
        root.fill(&WHITE)?;
        let points = || self.series.iter().flat_map(|s| s.points.iter()).filter(|p| drawable(**p));
        let band_points = || self.bands.iter().flat_map(|b| b.points.iter()).filter(|p| band_drawable(p));
        let references: Vec<Reference> =
            self.references.iter().copied().filter(|r| drawable((0.0, r.y))).collect();
        let xs = points().map(|p| p.0).chain(band_points().map(|p| p.x));
        let ys = points()
            .map(|p| p.1)
            .chain(band_points().flat_map(|p| [p.low, p.median, p.high]))
            .chain(references.iter().map(|r| r.y));
        let (x, y) = (nice_ticks(data_range(xs), TARGET_TICKS), nice_ticks(data_range(ys), TARGET_TICKS));
        let sizes = self.text.then(|| self.decoration(root, &x, &y)).transpose()?.flatten();
        let family = if sizes.is_some() { FAMILY } else { NO_FONT };
        let font = sizes.as_ref().map_or(12, |d| d.font);

        let mut builder = ChartBuilder::on(root);
        if let Some(d) = &sizes {
            builder
                .margin_top(d.pad)
                .margin_bottom(d.pad)
                .margin_left(d.pad)
                .margin_right(d.right)
                .x_label_area_size(d.x_area)
                .y_label_area_size(d.y_area);
            if !self.title.is_empty() {
                builder.caption(self.title, (FAMILY, d.title).into_font().color(&INK));
            }
        }
        let mut chart = builder.build_cartesian_2d(x, y)?;
        let label_style = (family, font).into_font().color(&INK);
        let (x_label, y_label) = (|v: &f64| x.label(*v), |v: &f64| y.label(*v));
        let mut mesh = chart.configure_mesh();
        mesh.bold_line_style(GRID)
            .axis_style(FRAME)
            .label_style(label_style.clone())
            .axis_desc_style(label_style.clone())
            .x_label_formatter(&x_label)
            .y_label_formatter(&y_label);
        if sizes.is_some() {
            mesh.x_desc(self.x_label).y_desc(self.y_label);
        }
        mesh.draw()?;
        if y.lo < 0.0 && y.hi > 0.0 {
            chart.draw_series(std::iter::once(PathElement::new([(x.lo, 0.0), (x.hi, 0.0)], ZERO_LINE)))?;
        }
        chart.draw_series(std::iter::once(Rectangle::new([(x.lo, y.hi), (x.hi, y.lo)], FRAME)))?;

        let stroke = sizes.as_ref().map_or(2, |d| d.stroke);
        // The bands' shading goes under every line; their medians and the reference lines join the series.
        let mut edges = Vec::with_capacity(2 * self.bands.len());
        let mut medians = Vec::with_capacity(self.bands.len());
        for b in self.bands {
            let pts: Vec<&BandPoint> = b.points.iter().filter(|p| band_drawable(p)).collect();
            let colour = RGBColor(b.rgb[0], b.rgb[1], b.rgb[2]);
            let low: Vec<(f64, f64)> = pts.iter().map(|p| (p.x, p.low)).collect();
            let high: Vec<(f64, f64)> = pts.iter().map(|p| (p.x, p.high)).collect();
            if let [only] = pts[..] {
                let bar = [(only.x, only.low), (only.x, only.high)];
                chart.draw_series(std::iter::once(PathElement::new(bar, colour.stroke_width(stroke))))?;
            } else if pts.len() > 1 {
                let outline = low.iter().chain(high.iter().rev()).copied().collect::<Vec<_>>();
                chart.draw_series(std::iter::once(Polygon::new(outline, colour.mix(BAND_ALPHA).filled())))?;
            }
            medians.push(pts.iter().map(|p| (p.x, p.median)).collect::<Vec<_>>());
            edges.extend([low, high]);
        }
        let reference_ends: Vec<[(f64, f64); 2]> =
            references.iter().map(|r| [(x.lo, r.y), (x.hi, r.y)]).collect();
        let mut lines = self.series.to_vec();
        lines.extend(self.bands.iter().zip(&medians).map(|(b, m)| Series {
            label: b.label,
            points: m,
            rgb: b.rgb,
            dashed: false,
        }));
        for (r, ends) in references.iter().zip(&reference_ends) {
            lines.push(Series { label: r.label, points: ends, rgb: r.rgb, dashed: true });
        }

        let (px, py) = chart.plotting_area().get_pixel_range();
        let pixel =
            |p: (f64, f64)| (x.map(&p.0, (px.start, px.end - 1)), y.map(&p.1, (py.end - 1, py.start)));
        for s in &lines {
            let pts = thin(s.points.iter().copied().filter(|&p| drawable(p)), pixel);
            let style = RGBColor(s.rgb[0], s.rgb[1], s.rgb[2]).stroke_width(stroke);
            if let [only] = pts[..] {
                // A lone point (or many on one pixel) has no segment to draw: mark it with a dot.
                chart.draw_series(std::iter::once(Circle::new(only, 2 * stroke, style.filled())))?;
            }
            let drawn = if s.dashed {
                chart.draw_series(DashedLineSeries::new(pts, DASH * stroke / 2, GAP * stroke / 2, style))?
            } else if joined_paths {
                chart.draw_series(LineSeries::new(pts, style))?
            } else {
                // plotters rasterises a wide polyline as one polygon whose joins spike far past acute turns
                // (a noisy return curve is all acute turns); separate segments have no joins.
                chart.draw_series(pts.windows(2).map(|w| PathElement::new([w[0], w[1]], style)))?
            };
            if sizes.is_some() && !s.label.is_empty() {
                let (w, dashed) = (10 * stroke as i32, s.dashed);
                drawn.label(s.label).legend(move |(lx, ly)| {
                    let ends = [(lx, ly), (lx + w, ly)];
                    if dashed {
                        DashedPathElement::new(ends, DASH * stroke / 2, GAP * stroke / 2, style).into_dyn()
                    } else {
                        PathElement::new(ends, style).into_dyn()
                    }
                });
            }
        }
        if sizes.is_some() && lines.iter().any(|s| !s.label.is_empty()) {
            let curves = lines.iter().map(|s| s.points).chain(edges.iter().map(Vec::as_slice));
            chart
                .configure_series_labels()
                .position(emptiest_corner(curves, &x, &y))
                .legend_area_size(12 * stroke)
                .margin(font / 2)
                .background_style(WHITE.mix(0.92))
                .border_style(LEGEND_BORDER)
                .label_font(label_style)
                .draw()?;
        }
        Ok(Layout {
            x,
            y,
            px: (px.start, px.end - 1),
            py: (py.end - 1, py.start),
            decorated: sizes.is_some(),
        })
    }

    /// Sizes of the text and margins for this image, or None when it is too small to hold text.
    fn decoration<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        x: &Ticks,
        y: &Ticks,
    ) -> Result<Option<Decoration>, DrawingAreaErrorKind<DB::ErrorType>> {
        let (w, h) = (self.width, self.height);
        let font = (w / 55).min(h / 32).clamp(10, 48);
        let style: TextStyle = (FAMILY, font).into();
        let size = |text: &str| root.estimate_text_size(text, &style);
        let widest_y =
            y.labels().iter().map(|l| size(l).map(|s| s.0)).try_fold(0, |m, w| w.map(|w| m.max(w)))?;
        let last_x = x.labels().last().map_or(Ok(0), |l| size(l).map(|s| s.0))?;
        let line = size("0")?.1;
        let (pad, tick) = (font / 2, 5);
        let desc = |label: &str| if label.is_empty() { 0 } else { line + pad };
        let d = Decoration {
            font,
            title: font * 4 / 3,
            pad,
            right: pad.max(last_x / 2 + 2),
            x_area: 2 * tick + line + pad / 2 + desc(self.x_label),
            y_area: 2 * tick + widest_y + pad / 2 + desc(self.y_label),
            stroke: (font / 8).max(2),
        };
        let title_h = if self.title.is_empty() { 0 } else { d.title + pad };
        let plot_w = i64::from(w) - i64::from(pad + d.right + d.y_area);
        let plot_h = i64::from(h) - i64::from(2 * pad + d.x_area + title_h);
        Ok((plot_w >= 64 && plot_h >= 48).then_some(d))
    }
}

/// The plot corner whose quarter-sized box holds the fewest samples of the `curves`, for the legend.
fn emptiest_corner<'p>(
    curves: impl IntoIterator<Item = &'p [(f64, f64)]>,
    x: &Ticks,
    y: &Ticks,
) -> SeriesLabelPosition {
    let mut counts = [0usize; 4]; // upper left, upper right, lower right, lower left
    for points in curves {
        let pts: Vec<(f64, f64)> = points.iter().copied().filter(|&p| drawable(p)).collect();
        let samples = pts.windows(2).flat_map(|w| {
            (0..4).map(move |k| {
                let t = k as f64 / 4.0;
                (w[0].0 + t * (w[1].0 - w[0].0), w[0].1 + t * (w[1].1 - w[0].1))
            })
        });
        for (px, py) in samples.chain(pts.last().copied()) {
            let (fx, fy) = ((px - x.lo) / (x.hi - x.lo), (py - y.lo) / (y.hi - y.lo));
            let (left, right, top, bottom) = (fx < 0.45, fx > 0.55, fy > 0.7, fy < 0.3);
            for (i, inside) in
                [left && top, right && top, right && bottom, left && bottom].into_iter().enumerate()
            {
                counts[i] += usize::from(inside);
            }
        }
    }
    let corners = [
        SeriesLabelPosition::UpperLeft,
        SeriesLabelPosition::UpperRight,
        SeriesLabelPosition::LowerRight,
        SeriesLabelPosition::LowerLeft,
    ];
    let best = (0..4).min_by_key(|&i| counts[i]).unwrap_or(0);
    corners[best].clone()
}

/// The points worth drawing when `pixel` places them: of each run of consecutive points in one pixel
/// column, the first, lowest, highest and last, and never two in a row on one pixel. A long run has
/// thousands of episodes per column; this keeps the curve's envelope and order at ≤ 4 points a column.
fn thin(
    points: impl Iterator<Item = (f64, f64)>,
    pixel: impl Fn((f64, f64)) -> (i32, i32),
) -> Vec<(f64, f64)> {
    let placed: Vec<((f64, f64), (i32, i32))> = points.map(|p| (p, pixel(p))).collect();
    let mut out: Vec<((f64, f64), (i32, i32))> = Vec::new();
    for run in placed.chunk_by(|a, b| a.1.0 == b.1.0) {
        let by_y = |a: &usize, b: &usize| run[*a].0.1.total_cmp(&run[*b].0.1);
        let lowest = (0..run.len()).min_by(by_y).unwrap_or(0);
        let highest = (0..run.len()).max_by(by_y).unwrap_or(0);
        let mut keep = [0, lowest, highest, run.len() - 1];
        keep.sort_unstable();
        for i in keep {
            if out.last().is_none_or(|last| last.1 != run[i].1) {
                out.push(run[i]);
            }
        }
    }
    out.into_iter().map(|(p, _)| p).collect()
}

/// Text and margin sizes in pixels.
struct Decoration {
    font: u32,
    title: u32,
    pad: u32,
    right: u32,
    x_area: u32,
    y_area: u32,
    stroke: u32,
}

/// Where the plot area went, to map data to pixels (the tests check lines land where their points are).
#[derive(Debug)]
#[cfg_attr(not(test), expect(dead_code, reason = "read by the tests"))]
pub(crate) struct Layout {
    x: Ticks,
    y: Ticks,
    /// Pixel x of `x.lo` and `x.hi`.
    px: (i32, i32),
    /// Pixel y of `y.lo` and `y.hi`.
    py: (i32, i32),
    /// False when there is no text: no font, or the image is too small for it.
    decorated: bool,
}

impl Layout {
    #[cfg(test)]
    fn to_px(&self, (x, y): (f64, f64)) -> (f64, f64) {
        let fx = (x - self.x.lo) / (self.x.hi - self.x.lo);
        let fy = (y - self.y.lo) / (self.y.hi - self.y.lo);
        (
            f64::from(self.px.0) + fx * f64::from(self.px.1 - self.px.0),
            f64::from(self.py.0) + fy * f64::from(self.py.1 - self.py.0),
        )
    }
}
