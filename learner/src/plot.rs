//! Line charts of the learner's training curves, drawn with `plotters` to PNG and SVG.
//!
//! The learner refreshes "episode return vs env steps" while it trains, so whoever watches a run opens one
//! file and sees progress, with no Python or plotting stack on the training machine. plotters draws; this
//! module only decides what a chart of ours looks like: axes rounded outwards to 1/2/5×10^k ticks with short
//! k/M/G labels, a grid, a line at y = 0, 2 px lines (dashed on request) and a legend in the emptiest corner.
//! The same chart also draws medians over shaded intervals ([`band_chart`], a figure of experiments across
//! seeds), with a dashed reference line, and panels of them side by side in one image ([`band_figure`]).
//!
//! Text needs a TrueType font, read once at run time from [`FONT_PATH`] (Debian's `fonts-dejavu-core`,
//! which `scripts/setup` installs) or from the file `MINDBRIDGE_FONT` names. Without one the charts are
//! still drawn, without any text, after one warning. PNGs are encoded with the `png` crate from plotters'
//! RGB buffer (plotters' own encoder would pull in `image`); files are replaced atomically
//! ([`models::fsio::write_atomic`]), so a viewer that reloads one mid-run never sees half a file.

use std::io;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint};
use plotters::element::{DashedPathElement, Polygon};
use plotters::prelude::*;

/// One line of a chart.
#[derive(Clone, Copy)]
pub struct Series<'a> {
    /// Legend text; series with an empty label stay out of the legend.
    pub label: &'a str,
    /// `(x, y)` points joined in order; a point with a non-finite (or beyond ±1e300) coordinate is skipped.
    pub points: &'a [(f64, f64)],
    /// Line colour.
    pub rgb: [u8; 3],
    /// Draws the line dashed, e.g. the raw curve under its smoothed version.
    pub dashed: bool,
}

/// Renders `series` into a `width`×`height` chart at `path`, replaced atomically: an SVG document when
/// `path` ends in `.svg` (text as `<text>` in the viewer's sans-serif font), an RGB PNG otherwise.
pub fn line_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    width: u32,
    height: u32,
) -> io::Result<()> {
    let chart = Chart {
        title,
        x_label,
        y_label,
        series,
        bands: &[],
        references: &[],
        width,
        height,
        text: text_available(),
    };
    write_panels(path, std::slice::from_ref(&chart), width, height)
}

/// One point of a [`Band`]: a median and the interval around it at `x`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BandPoint {
    pub x: f64,
    /// Where the line goes.
    pub median: f64,
    /// The band's lower and upper edges.
    pub low: f64,
    pub high: f64,
}

/// A median line over a shaded `[low, high]` band, e.g. a median across seeds and its confidence
/// interval.
#[derive(Clone, Copy)]
pub struct Band<'a> {
    /// Legend text; bands with an empty label stay out of the legend.
    pub label: &'a str,
    /// Points joined in order; one with a non-finite (or beyond ±1e300) value is skipped.
    pub points: &'a [BandPoint],
    /// Colour of the line; the band is the same colour, mostly transparent.
    pub rgb: [u8; 3],
}

/// A dashed horizontal line across the whole plot, e.g. a baseline's final value.
#[derive(Clone, Copy)]
pub struct Reference<'a> {
    /// Legend text; empty keeps it out of the legend.
    pub label: &'a str,
    /// Its height; a non-finite one draws no line.
    pub y: f64,
    /// Line colour.
    pub rgb: [u8; 3],
}

/// One panel of a [`band_figure`]: its title, its x-axis and the bands drawn over it.
#[derive(Clone, Copy)]
pub struct BandPanel<'a> {
    /// Caption above the panel; empty for none.
    pub title: &'a str,
    /// Description of the x-axis.
    pub x_label: &'a str,
    pub bands: &'a [Band<'a>],
}

/// Renders `bands`, and the `references` lines, into a `width`×`height` chart at `path`: SVG or
/// PNG as [`line_chart`] decides, replaced atomically.
#[allow(clippy::too_many_arguments)]
pub fn band_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    bands: &[Band],
    references: &[Reference],
    width: u32,
    height: u32,
) -> io::Result<()> {
    band_figure(path, y_label, &[BandPanel { title, x_label, bands }], references, width, height)
}

/// Renders `panels` side by side, of equal widths, into one `width`×`height` image at `path` (SVG or
/// PNG as [`line_chart`] decides, replaced atomically); each has the y-axis `y_label` and the
/// `references` lines.
pub fn band_figure(
    path: &Path,
    y_label: &str,
    panels: &[BandPanel],
    references: &[Reference],
    width: u32,
    height: u32,
) -> io::Result<()> {
    let text = text_available();
    let charts: Vec<Chart> = panels
        .iter()
        .map(|p| Chart {
            title: p.title,
            x_label: p.x_label,
            y_label,
            series: &[],
            bands: p.bands,
            references,
            width,
            height,
            text,
        })
        .collect();
    write_panels(path, &charts, width, height)
}

/// Renders `panels` side by side into `path`: SVG if it ends in `.svg`, else PNG; replaced
/// atomically.
fn write_panels(path: &Path, panels: &[Chart], width: u32, height: u32) -> io::Result<()> {
    let bytes = if is_svg(path) {
        render_svg(panels, width, height)?.into_bytes()
    } else {
        encode_png(&render_rgb(panels, width, height)?.0, width, height)?
    };
    write(path, &bytes)
}

fn is_svg(path: &Path) -> bool {
    path.extension().is_some_and(|e| e.eq_ignore_ascii_case("svg"))
}

/// Running median of `ys` over a trailing window of `window` points (for smoothing noisy returns).
///
/// Output point `i` keeps `points[i].0` as x; its y is the median of the finite ys among points
/// `i + 1 - window ..= i` (fewer at the start; `window` 0 counts as 1), or NaN when none is finite.
pub fn running_median(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    let window = window.max(1);
    let mut ys = Vec::with_capacity(window);
    points
        .iter()
        .enumerate()
        .map(|(i, &(x, _))| {
            ys.clear();
            let start = (i + 1).saturating_sub(window);
            ys.extend(points[start..=i].iter().map(|p| p.1).filter(|y| y.is_finite()));
            (x, median(&mut ys))
        })
        .collect()
}

fn median(ys: &mut [f64]) -> f64 {
    if ys.is_empty() {
        return f64::NAN;
    }
    ys.sort_unstable_by(f64::total_cmp);
    let mid = ys.len() / 2;
    if ys.len() % 2 == 1 { ys[mid] } else { (ys[mid - 1] + ys[mid]) / 2.0 }
}

/// Where the chart font is read from unless `MINDBRIDGE_FONT` names another TrueType file.
pub const FONT_PATH: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";
/// The family the font is registered as, and the one the SVGs ask their viewer for.
const FAMILY: &str = "sans-serif";
/// A family that is never registered: text styles use it when there is no font, so that drawing any
/// text by mistake is an error (which the tests would see) rather than silently using a font.
const NO_FONT: &str = "mindbridge-no-font";

/// Largest accepted side, so a typo cannot ask for gigabytes of canvas.
const MAX_SIDE: u32 = 16_384;
/// Intervals per axis the tick step aims for.
const TARGET_TICKS: usize = 5;
/// Dash pattern of dashed series, in pixels: a dash, then a gap.
const DASH: u32 = 7;
const GAP: u32 = 5;
/// Opacity of a band's shading.
const BAND_ALPHA: f64 = 0.2;

/// The text and line colour of every chart (and of the harness's Fig. 2(a)).
pub const INK: RGBColor = RGBColor(25, 25, 25);
const FRAME: RGBColor = RGBColor(60, 60, 60);
const GRID: RGBColor = RGBColor(228, 228, 228);
const ZERO_LINE: RGBColor = RGBColor(175, 175, 175);
const LEGEND_BORDER: RGBColor = RGBColor(170, 170, 170);

/// The font family other pictures drawn with plotters write their text in (e.g. Fig. 2(a) in the
/// harness): the chart font, registered on first use; `None`, after one warning, when there is none.
pub fn text_family() -> Option<&'static str> {
    text_available().then_some(FAMILY)
}

/// Whether the chart font is registered with plotters; loads it on first use, and warns once if it
/// cannot be.
fn text_available() -> bool {
    static LOADED: OnceLock<bool> = OnceLock::new();
    *LOADED.get_or_init(|| {
        let path =
            std::env::var_os("MINDBRIDGE_FONT").map_or_else(|| PathBuf::from(FONT_PATH), PathBuf::from);
        match register(&path) {
            Ok(()) => true,
            Err(e) => {
                tracing::warn!("{e}; charts are drawn without text");
                false
            }
        }
    })
}

/// Registers the TrueType file at `path` as [`FAMILY`]. The bytes are leaked: plotters keeps
/// `&'static` fonts, and this runs once per process.
fn register(path: &Path) -> Result<(), String> {
    let bytes = std::fs::read(path).map_err(|e| {
        format!(
            "cannot read the chart font {}: {e} (install fonts-dejavu-core, as scripts/setup does, \
             or set MINDBRIDGE_FONT to a .ttf file)",
            path.display()
        )
    })?;
    plotters::style::register_font(FAMILY, FontStyle::Normal, Box::leak(bytes.into_boxed_slice())).map_err(
        |_| format!("{} is not a TrueType font (set MINDBRIDGE_FONT to a .ttf file)", path.display()),
    )
}

fn write(path: &Path, bytes: &[u8]) -> io::Result<()> {
    models::fsio::write_atomic(path, bytes)
        .map_err(|e| io::Error::new(e.kind(), format!("writing chart {}: {e}", path.display())))
}

fn encode_png(rgb: &[u8], width: u32, height: u32) -> io::Result<Vec<u8>> {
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
struct Chart<'a> {
    title: &'a str,
    x_label: &'a str,
    y_label: &'a str,
    series: &'a [Series<'a>],
    /// Drawn under the series: shading first, then the median lines.
    bands: &'a [Band<'a>],
    references: &'a [Reference<'a>],
    /// The size of the area the chart is drawn in (a panel's, in a figure).
    width: u32,
    height: u32,
    /// Whether a font is available; without one the chart has no text at all.
    text: bool,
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
fn render_rgb(panels: &[Chart], width: u32, height: u32) -> io::Result<(Vec<u8>, Vec<Layout>)> {
    check_size(width, height, panels.len())?;
    let mut rgb = vec![0; width as usize * height as usize * 3];
    let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
    let layouts = draw_panels(&root, panels, false).map_err(plotting_error)?;
    root.present().map_err(plotting_error)?;
    drop(root);
    Ok((rgb, layouts))
}

/// `panels` side by side as an SVG document.
fn render_svg(panels: &[Chart], width: u32, height: u32) -> io::Result<String> {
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
struct Layout {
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

/// An axis: its bounds, rounded outwards to multiples of `step`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Ticks {
    lo: f64,
    hi: f64,
    step: f64,
}

impl Ticks {
    /// The tick values `lo, lo + step, …, hi`, each computed as k·step so no error accumulates.
    fn values(&self) -> Vec<f64> {
        let (first, last) = ((self.lo / self.step).round() as i64, (self.hi / self.step).round() as i64);
        (first..=last).map(|k| k as f64 * self.step).collect()
    }

    /// The label of tick value `v`: scaled to a k/M/G unit chosen from the axis' magnitude, with as many
    /// decimals as the step needs.
    fn label(&self, v: f64) -> String {
        let magnitude = self.lo.abs().max(self.hi.abs());
        let (unit, suffix) = [(1e9, "G"), (1e6, "M"), (1e4, "k")]
            .into_iter()
            .find(|&(unit, _)| magnitude >= unit)
            .map_or((1.0, ""), |(unit, suffix)| (if suffix == "k" { 1e3 } else { unit }, suffix));
        let decimals = (-(self.step / unit).log10().floor()).clamp(0.0, 12.0) as usize;
        if v.abs() < self.step * 1e-6 {
            "0".to_string()
        } else {
            format!("{:.*}{suffix}", decimals, v / unit)
        }
    }

    fn labels(&self) -> Vec<String> {
        self.values().into_iter().map(|v| self.label(v)).collect()
    }
}

/// An axis as plotters' coordinate: linear from `lo` to `hi`, grid lines and labels at our ticks only.
impl Ranged for Ticks {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, v: &f64, (from, to): (i32, i32)) -> i32 {
        let f = (v - self.lo) / (self.hi - self.lo);
        (f64::from(from) + f * f64::from(to - from)).round() as i32
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.weight().allow_light_points() { Vec::new() } else { self.values() }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.lo..self.hi
    }
}

/// Ticks for an axis spanning `lo..=hi` (finite, `lo < hi`): the step of 1, 2 or 5 × 10^k nearest to
/// span/`target`, and the bounds rounded outwards to it.
fn nice_ticks((lo, hi): (f64, f64), target: usize) -> Ticks {
    const EPS: f64 = 1e-9;
    let raw = (hi - lo) / target.max(1) as f64;
    let magnitude = 10f64.powf(raw.log10().floor());
    // Round the mantissa to the nearest of 1, 2, 5, 10 on a log scale (thresholds are geometric midpoints).
    let norm = raw / magnitude;
    let mantissa = [(50f64.sqrt(), 10.0), (10f64.sqrt(), 5.0), (2f64.sqrt(), 2.0)]
        .into_iter()
        .find(|&(threshold, _)| norm >= threshold)
        .map_or(1.0, |(_, m)| m);
    let step = mantissa * magnitude;
    Ticks { lo: (lo / step + EPS).floor() * step, hi: (hi / step - EPS).ceil() * step, step }
}

/// Whether a point can be placed on the axes.
fn drawable((x, y): (f64, f64)) -> bool {
    let ok = |v: f64| v.is_finite() && v.abs() <= 1e300;
    ok(x) && ok(y)
}

/// Whether a band point can be placed on the axes: its median and both ends.
fn band_drawable(p: &BandPoint) -> bool {
    drawable((p.x, p.median)) && drawable((p.low, p.high))
}

/// The span of the `values` (of drawable points): 0..1 when there are none, ±10 % around the value when
/// they are all (nearly) equal, so that ticks stay readable and the step never underflows.
fn data_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if lo > hi {
        return (0.0, 1.0);
    }
    let mid = lo + (hi - lo) / 2.0;
    if hi - lo > (mid.abs() * 1e-12).max(1e-300) {
        (lo, hi)
    } else {
        let pad = if mid.abs() < 1e-300 { 1.0 } else { mid.abs() * 0.1 };
        (mid - pad, mid + pad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Decodes an RGB8 PNG into (width, height, pixels).
    fn decode(path: &Path) -> (u32, u32, Vec<u8>) {
        let file = io::BufReader::new(std::fs::File::open(path).unwrap());
        let mut reader = png::Decoder::new(file).read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.color_type, info.bit_depth), (png::ColorType::Rgb, png::BitDepth::Eight));
        buf.truncate(info.buffer_size());
        (info.width, info.height, buf)
    }

    fn pixel(img: &(u32, u32, Vec<u8>), x: i64, y: i64) -> Option<[u8; 3]> {
        let (w, h, px) = img;
        ((0..i64::from(*w)).contains(&x) && (0..i64::from(*h)).contains(&y)).then(|| {
            let i = ((y * i64::from(*w) + x) * 3) as usize;
            [px[i], px[i + 1], px[i + 2]]
        })
    }

    /// Whether a pixel of colour `rgb` lies within `radius` pixels of `(x, y)`.
    fn colour_near(img: &(u32, u32, Vec<u8>), (x, y): (f64, f64), radius: i64, rgb: [u8; 3]) -> bool {
        let (cx, cy) = (x.round() as i64, y.round() as i64);
        (cy - radius..=cy + radius)
            .any(|y| (cx - radius..=cx + radius).any(|x| pixel(img, x, y) == Some(rgb)))
    }

    fn count_colour(img: &(u32, u32, Vec<u8>), rgb: [u8; 3]) -> usize {
        img.2.chunks_exact(3).filter(|p| *p == rgb).count()
    }

    /// Pixels as dark as text (antialiased glyphs are only partly [`INK`]).
    fn count_dark(img: &(u32, u32, Vec<u8>)) -> usize {
        img.2.chunks_exact(3).filter(|p| p.iter().all(|&c| c < 90)).count()
    }

    const RED: [u8; 3] = [220, 30, 30];
    const BLUE: [u8; 3] = [30, 60, 220];

    fn chart<'a>(series: &'a [Series<'a>], width: u32, height: u32, text: bool) -> Chart<'a> {
        assert!(
            !text || text_available(),
            "no chart font at {FONT_PATH}: run scripts/setup (fonts-dejavu-core)"
        );
        Chart {
            title: "Episode return",
            x_label: "env steps",
            y_label: "return",
            series,
            bands: &[],
            references: &[],
            width,
            height,
            text,
        }
    }

    /// Renders to a PNG in memory and back, as `line_chart` writes it.
    fn png(c: &Chart) -> ((u32, u32, Vec<u8>), Layout) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.png");
        let (rgb, layout) = c.render_rgb().unwrap();
        write(&path, &encode_png(&rgb, c.width, c.height).unwrap()).unwrap();
        (decode(&path), layout)
    }

    #[test]
    fn renders_png_and_svg_with_series_where_their_points_are() {
        assert!(text_available(), "no chart font at {FONT_PATH}: run scripts/setup (fonts-dejavu-core)");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("returns.png");
        let raw: Vec<(f64, f64)> =
            (0..200).map(|i| (i as f64 * 500.0, (i as f64 / 20.0).sin() * 3.0)).collect();
        let smooth = running_median(&raw, 9);
        let series = [
            Series { label: "return", points: &raw, rgb: BLUE, dashed: true },
            Series { label: "median(9)", points: &smooth, rgb: RED, dashed: false },
        ];
        line_chart(&path, "Episode return", "env steps", "return", &series, 640, 400).unwrap();
        let img = decode(&path);
        assert_eq!((img.0, img.1), (640, 400));
        let (rgb, layout) = chart(&series, 640, 400, true).render_rgb().unwrap();
        assert_eq!(rgb, img.2, "line_chart draws what render_rgb does");
        assert!(layout.decorated);
        for p in [smooth[60], smooth[100], smooth[140]] {
            assert!(colour_near(&img, layout.to_px(p), 2, RED), "no series colour near {p:?}");
        }
        // Both series, the title and labels are there.
        assert!(count_colour(&img, BLUE) > 100);
        assert!(count_dark(&img) > 300, "too little text: {} dark pixels", count_dark(&img));

        let svg_path = dir.path().join("returns.svg");
        line_chart(&svg_path, "Episode return", "env steps", "return", &series, 640, 400).unwrap();
        let svg = std::fs::read_to_string(&svg_path).unwrap();
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"), "{}", &svg[..80]);
        for text in ["Episode return", "env steps", "median(9)", "20k", "#DC1E1E"] {
            assert!(svg.contains(text), "the SVG lacks {text:?}");
        }
        // Written atomically: no temporary file stays behind.
        let mut names: Vec<_> =
            std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        names.sort();
        assert_eq!(names, ["returns.png", "returns.svg"]);
    }

    #[test]
    fn overwrites_an_existing_chart() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.png");
        let pts = [(0.0, 0.0), (1.0, 1.0)];
        let series = [Series { label: "", points: &pts, rgb: RED, dashed: false }];
        line_chart(&path, "a", "x", "y", &series, 300, 200).unwrap();
        line_chart(&path, "b", "x", "y", &[], 320, 240).unwrap();
        let img = decode(&path);
        assert_eq!((img.0, img.1), (320, 240));
        assert_eq!(count_colour(&img, RED), 0);
    }

    #[test]
    fn degenerate_inputs_still_render() {
        let nan = f64::NAN;
        let cases: [&[(f64, f64)]; 6] = [
            &[],
            &[(5.0, 2.0)],
            &[(nan, 1.0), (1.0, nan), (nan, nan)],
            &[(0.0, 3.0), (1.0, 3.0), (2.0, 3.0)],
            &[(0.0, 1.0), (1.0, nan), (2.0, f64::INFINITY), (3.0, 2.0)],
            &[(0.0, 0.0), (0.0, 0.0)],
        ];
        for text in [true, false] {
            for points in cases {
                let series = [Series { label: "s", points, rgb: RED, dashed: false }];
                let (img, layout) = png(&chart(&series, 400, 300, text));
                assert_eq!((img.0, img.1, layout.decorated), (400, 300, text));
                for &p in points.iter().filter(|p| p.0.is_finite() && p.1.is_finite()) {
                    assert!(colour_near(&img, layout.to_px(p), 2, RED), "{points:?}: nothing drawn at {p:?}");
                }
            }
        }
        // Too small for text: the curve alone.
        let pts = [(0.0, 0.0), (1.0, 1.0)];
        let series = [Series { label: "s", points: &pts, rgb: RED, dashed: false }];
        let (img, layout) = png(&chart(&series, 12, 9, true));
        assert!(!layout.decorated);
        assert!(count_colour(&img, RED) > 0);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.png");
        assert!(line_chart(&path, "t", "x", "y", &[], 0, 10).is_err());
        assert!(line_chart(&dir.path().join("d.svg"), "t", "x", "y", &[], 10, MAX_SIDE + 1).is_err());
        assert!(line_chart(&dir.path().join("missing/d.png"), "t", "x", "y", &[], 10, 10).is_err());
    }

    #[test]
    fn without_a_font_charts_have_lines_but_no_text() {
        let err = register(Path::new("/nonexistent/font.ttf")).unwrap_err();
        assert!(err.contains("fonts-dejavu-core") && err.contains("MINDBRIDGE_FONT"), "{err}");
        let pts: Vec<(f64, f64)> = (0..50).map(|i| (f64::from(i), f64::from(i % 7))).collect();
        let series = [Series { label: "s", points: &pts, rgb: BLUE, dashed: false }];
        let (img, layout) = png(&chart(&series, 640, 400, false));
        assert!(!layout.decorated);
        assert!(count_colour(&img, BLUE) > 500);
        // The plot fills the image; the only dark pixels are its frame, on the image's border.
        let dark_inside = (1..399)
            .flat_map(|y| (1..639).map(move |x| (x, y)))
            .filter(|&(x, y)| pixel(&img, x, y).is_some_and(|p| p.iter().all(|&c| c < 90)))
            .count();
        assert_eq!(dark_inside, 0);
        assert!(count_dark(&img) > 2 * (640 + 400) - 200, "no frame");
        let svg = chart(&series, 640, 400, false).render_svg().unwrap();
        assert!(!svg.contains("<text"), "{svg}");
    }

    #[test]
    fn dense_noisy_curves_stay_inside_the_plot() {
        // 20k alternating returns: thousands of acute turns per pixel column.
        let noisy: Vec<(f64, f64)> = (0..20_000)
            .map(|i| (f64::from(i) * 15.0, if i % 2 == 0 { -2.0 } else { 110.0 + f64::from(i % 7) }))
            .collect();
        let series = [Series { label: "r", points: &noisy, rgb: BLUE, dashed: false }];
        let (img, layout) = png(&chart(&series, 900, 520, true));
        let inside = |x: i64, y: i64| {
            let (left, top) = (i64::from(layout.px.0) - 3, i64::from(layout.py.1) - 3);
            let (right, bottom) = (i64::from(layout.px.1) + 3, i64::from(layout.py.0) + 3);
            (left..=right).contains(&x) && (top..=bottom).contains(&y)
        };
        let outside = (0..520)
            .flat_map(|y| (0..900).map(move |x| (x, y)))
            .filter(|&(x, y)| pixel(&img, x, y) == Some(BLUE) && !inside(x, y))
            .count();
        assert_eq!(outside, 0, "the curve spills out of the plot area");
        assert!(count_colour(&img, BLUE) > 20_000, "the envelope is filled");
    }

    #[test]
    fn thinning_keeps_each_columns_extremes_in_order() {
        let pixel = |p: (f64, f64)| ((p.0 / 10.0).floor() as i32, p.1.round() as i32);
        let pts = [(0.0, 5.0), (1.0, 9.0), (2.0, 1.0), (3.0, 4.0), (4.0, 6.0), (12.0, 3.0), (13.0, 3.2)];
        let kept = thin(pts.into_iter(), pixel);
        assert_eq!(kept, [(0.0, 5.0), (1.0, 9.0), (2.0, 1.0), (4.0, 6.0), (12.0, 3.0)]);
        assert_eq!(thin([(0.0, 1.0), (0.1, 1.0)].into_iter(), pixel), [(0.0, 1.0)]);
        assert!(thin(std::iter::empty(), pixel).is_empty());
    }

    #[test]
    fn constant_and_near_constant_ranges_are_widened() {
        let pts = [(0.0, 7.0), (10.0, 7.0)];
        let series = [Series { label: "c", points: &pts, rgb: RED, dashed: false }];
        let (_, layout) = chart(&series, 400, 300, false).render_rgb().unwrap();
        assert!(layout.y.lo < 7.0 && layout.y.hi > 7.0, "{:?}", layout.y);
        assert_eq!(data_range([0.0, 0.0].into_iter()), (-1.0, 1.0));
        assert_eq!(data_range(std::iter::empty()), (0.0, 1.0));
        // Equal to 15 digits: treated as constant, so the labels do not need 15 digits either.
        let (lo, hi) = data_range([1e15, 1e15 + 1.0].into_iter());
        assert!(lo < 0.95e15 && hi > 1.05e15, "{lo} {hi}");
        let (lo, hi) = data_range([0.0, 5e-324].into_iter());
        assert!(lo <= -1.0 && hi >= 1.0, "{lo} {hi}");
        assert!(nice_ticks((lo, hi), TARGET_TICKS).step > 0.0);
    }

    #[test]
    fn dashed_lines_have_gaps() {
        let pts = [(0.0, 0.5), (1.0, 0.5)];
        let row = |dashed| {
            let series = [Series { label: "", points: &pts, rgb: BLUE, dashed }];
            let (rgb, layout) = chart(&series, 400, 300, false).render_rgb().unwrap();
            let img = (400, 300, rgb);
            let y = layout.to_px((0.0, 0.5)).1.round() as i64;
            (0..400).filter(|&x| pixel(&img, x, y) == Some(BLUE)).count()
        };
        let (solid, dashed) = (row(false), row(true));
        assert!(solid > 350, "solid line covers {solid} px");
        assert!(dashed > solid / 2 && dashed < solid * 3 / 4, "dashed {dashed} of solid {solid}");
    }

    /// A band rising from (0, 10) to (100, 60), its interval ±10 wide.
    fn rising_band() -> Vec<BandPoint> {
        (0..=10)
            .map(|i| {
                let (x, m) = (f64::from(i) * 10.0, 10.0 + f64::from(i) * 5.0);
                BandPoint { x, median: m, low: m - 10.0, high: m + 10.0 }
            })
            .collect()
    }

    fn band_panel<'a>(bands: &'a [Band<'a>], references: &'a [Reference<'a>], text: bool) -> Chart<'a> {
        Chart {
            title: "Fig",
            x_label: "env steps",
            y_label: "return",
            series: &[],
            bands,
            references,
            width: 640,
            height: 400,
            text,
        }
    }

    /// White under `rgb` at the band's opacity, as the bitmap backend blends it.
    fn shade(rgb: [u8; 3]) -> [u8; 3] {
        rgb.map(|c| (255.0 * (1.0 - BAND_ALPHA) + f64::from(c) * BAND_ALPHA) as u8)
    }

    fn close_to(p: Option<[u8; 3]>, want: [u8; 3]) -> bool {
        p.is_some_and(|p| p.iter().zip(want).all(|(&a, b)| a.abs_diff(b) <= 2))
    }

    #[test]
    fn bands_shade_their_interval_under_the_median_line() {
        let pts = rising_band();
        let bands = [Band { label: "sb", points: &pts, rgb: RED }];
        let reference = Reference { label: "perfect (final)", y: 80.0, rgb: BLUE };
        let (rgb, layout) = band_panel(&bands, &[reference], false).render_rgb().unwrap();
        let img = (640, 400, rgb);
        // The y-axis reaches the reference line.
        assert!(layout.y.hi >= 80.0, "{:?}", layout.y);
        for p in &pts[2..9] {
            assert!(colour_near(&img, layout.to_px((p.x, p.median)), 2, RED), "no median at {p:?}");
            for y in [p.low + 3.0, p.high - 3.0] {
                let (px, py) = layout.to_px((p.x + 5.0, y + 2.5));
                let got = pixel(&img, px.round() as i64, py.round() as i64);
                assert!(close_to(got, shade(RED)), "{got:?} at ({}, {y}) is not shaded", p.x + 5.0);
            }
            // Outside the band: not shaded (white, or a grid line).
            let (px, py) = layout.to_px((p.x + 5.0, p.high + 8.0));
            let got = pixel(&img, px.round() as i64, py.round() as i64);
            assert!(got == Some([255; 3]) || got == Some([GRID.0, GRID.1, GRID.2]), "{got:?} above the band");
        }
        // The reference line is dashed, across the whole plot.
        let y = layout.to_px((0.0, 80.0)).1.round() as i64;
        let on = (layout.px.0..=layout.px.1).filter(|&x| pixel(&img, i64::from(x), y) == Some(BLUE)).count();
        let width = (layout.px.1 - layout.px.0) as usize;
        assert!(on > width / 2 && on < width * 3 / 4, "reference covers {on} of {width} px");
    }

    #[test]
    fn band_charts_are_written_as_png_and_svg_with_their_labels() {
        assert!(text_available(), "no chart font at {FONT_PATH}: run scripts/setup (fonts-dejavu-core)");
        let dir = tempfile::tempdir().unwrap();
        let pts = rising_band();
        let flat: Vec<BandPoint> =
            pts.iter().map(|p| BandPoint { median: 20.0, low: 15.0, high: 25.0, ..*p }).collect();
        let bands =
            [Band { label: "sb", points: &pts, rgb: RED }, Band { label: "none", points: &flat, rgb: BLUE }];
        let reference = [Reference { label: "perfect (final)", y: 70.0, rgb: [0, 0, 0] }];
        for name in ["band.png", "band.svg"] {
            band_chart(
                &dir.path().join(name),
                "Fig. 2(b)",
                "DQN updates",
                "return",
                &bands,
                &reference,
                640,
                400,
            )
            .unwrap();
        }
        let img = decode(&dir.path().join("band.png"));
        assert_eq!((img.0, img.1), (640, 400));
        assert!(count_colour(&img, RED) > 100 && count_colour(&img, BLUE) > 100);
        let svg = std::fs::read_to_string(dir.path().join("band.svg")).unwrap();
        for text in ["Fig. 2(b)", "DQN updates", "return", "sb", "none", "perfect (final)", "opacity=\"0.2"] {
            assert!(svg.contains(text), "the SVG lacks {text:?}");
        }
    }

    #[test]
    fn a_figure_puts_its_panels_side_by_side() {
        assert!(text_available(), "no chart font at {FONT_PATH}: run scripts/setup (fonts-dejavu-core)");
        let pts = rising_band();
        let bands = [Band { label: "sb", points: &pts, rgb: RED }];
        let panels = [band_panel(&bands, &[], true), band_panel(&bands, &[], true)];
        let (rgb, layouts) = render_rgb(&panels, 1200, 450).unwrap();
        let img = (1200, 450, rgb);
        assert_eq!(layouts.len(), 2);
        assert!(layouts[0].px.1 < 600 && layouts[1].px.0 > 600, "{layouts:?}");
        for layout in &layouts {
            assert!(layout.decorated);
            for p in &pts[2..9] {
                assert!(colour_near(&img, layout.to_px((p.x, p.median)), 2, RED), "no median at {p:?}");
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let same = BandPanel { title: "Fig", x_label: "env steps", bands: &bands };
        band_figure(&dir.path().join("f.png"), "return", &[same, same], &[], 1200, 450).unwrap();
        assert!(decode(&dir.path().join("f.png")).2 == img.2, "band_figure draws what render_rgb does");
        let panels = [
            BandPanel { title: "vs env steps", x_label: "env steps", bands: &bands },
            BandPanel { title: "vs DQN updates", x_label: "DQN updates", bands: &bands },
        ];
        band_figure(&dir.path().join("f.svg"), "return", &panels, &[], 1200, 450).unwrap();
        let svg = std::fs::read_to_string(dir.path().join("f.svg")).unwrap();
        assert!(svg.contains("vs env steps") && svg.contains("vs DQN updates"));
        assert!(band_figure(&dir.path().join("g.png"), "return", &panels, &[], 1, 450).is_err());
    }

    #[test]
    fn degenerate_bands_still_render() {
        let nan = f64::NAN;
        let one = [BandPoint { x: 5.0, median: 2.0, low: 1.0, high: 3.0 }];
        let gappy = [
            BandPoint { x: 0.0, median: 1.0, low: 0.0, high: 2.0 },
            BandPoint { x: 1.0, median: nan, low: 0.0, high: 2.0 },
            BandPoint { x: 2.0, median: 1.0, low: 0.5, high: f64::INFINITY },
            BandPoint { x: 3.0, median: 2.0, low: 1.0, high: 3.0 },
        ];
        let cases: [&[BandPoint]; 3] = [&[], &one, &gappy];
        for text in [true, false] {
            for points in cases {
                let bands = [Band { label: "b", points, rgb: RED }];
                let bad_reference = Reference { label: "r", y: nan, rgb: BLUE };
                let bad = [bad_reference];
                let (rgb, layout) = band_panel(&bands, &bad, text).render_rgb().unwrap();
                let img = (640, 400, rgb);
                assert_eq!(count_colour(&img, BLUE), 0, "a NaN reference draws nothing");
                for p in points.iter().filter(|p| band_drawable(p)) {
                    assert!(colour_near(&img, layout.to_px((p.x, p.median)), 2, RED), "nothing at {p:?}");
                }
            }
        }
        // A lone point is drawn as a bar from low to high.
        let bands = [Band { label: "b", points: &one, rgb: RED }];
        let (rgb, layout) = band_panel(&bands, &[], false).render_rgb().unwrap();
        let img = (640, 400, rgb);
        for y in [1.1, 2.9] {
            assert!(colour_near(&img, layout.to_px((5.0, y)), 2, RED), "no bar at y = {y}");
        }
    }

    #[test]
    fn the_legend_goes_to_the_emptiest_corner() {
        // A curve rising from the lower left to the upper right leaves the upper left empty.
        let up: Vec<(f64, f64)> = (0..100).map(|i| (f64::from(i), f64::from(i))).collect();
        let (x, y) = (nice_ticks((0.0, 99.0), 5), nice_ticks((0.0, 99.0), 5));
        assert!(matches!(emptiest_corner([&up[..]], &x, &y), SeriesLabelPosition::UpperLeft));
        let down: Vec<(f64, f64)> = up.iter().map(|&(x, y)| (x, 99.0 - y)).collect();
        assert!(matches!(emptiest_corner([&down[..]], &x, &y), SeriesLabelPosition::UpperRight));
    }

    #[test]
    fn nice_ticks_use_1_2_5_steps_and_round_outwards() {
        let t = |lo, hi| nice_ticks((lo, hi), 5);
        assert_eq!(t(0.0, 97.0), Ticks { lo: 0.0, hi: 100.0, step: 20.0 });
        assert_eq!(t(-3.2, 7.9), Ticks { lo: -4.0, hi: 8.0, step: 2.0 });
        assert_eq!(t(0.0, 1e6), Ticks { lo: 0.0, hi: 1e6, step: 2e5 });
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs();
        assert!(close(t(3.0, 4.0).step, 0.2));
        assert!(close(t(0.0, 0.011).step, 0.002));
        assert!(close(t(0.0, 0.016).step, 0.005));
        assert!(close(t(-1.0, -0.9).step, 0.02));
        assert!(close(t(0.0, 24.0).step, 5.0));
        for (lo, hi) in [(0.0, 1.0), (-17.3, 4.1), (1e-7, 3e-7), (12345.0, 98765.0), (-5e9, 5e9)] {
            let ticks = t(lo, hi);
            let mantissa = ticks.step / 10f64.powf(ticks.step.log10().floor());
            assert!([1.0, 2.0, 5.0].iter().any(|m| (mantissa - m).abs() < 1e-6), "step {}", ticks.step);
            let slack = ticks.step * 1e-6;
            assert!(ticks.lo <= lo + slack && ticks.hi >= hi - slack, "{ticks:?} misses {lo}..{hi}");
            assert!((4..=11).contains(&ticks.values().len()), "{ticks:?}");
        }
    }

    #[test]
    fn tick_labels_are_short() {
        let labels = |lo, hi| nice_ticks((lo, hi), 5).labels();
        assert_eq!(labels(0.0, 1.0), ["0", "0.2", "0.4", "0.6", "0.8", "1.0"]);
        assert_eq!(labels(0.0, 1e6), ["0", "0.2M", "0.4M", "0.6M", "0.8M", "1.0M"]);
        assert_eq!(labels(0.0, 3e6), ["0", "0.5M", "1.0M", "1.5M", "2.0M", "2.5M", "3.0M"]);
        assert_eq!(labels(0.0, 8000.0), ["0", "2000", "4000", "6000", "8000"]);
        assert_eq!(labels(-1.0, 1.0), ["-1.0", "-0.5", "0", "0.5", "1.0"]);
        assert_eq!(labels(0.0, 5000.0), ["0", "1000", "2000", "3000", "4000", "5000"]);
        assert_eq!(labels(0.0, 12000.0), ["0", "2k", "4k", "6k", "8k", "10k", "12k"]);
        assert_eq!(labels(0.0, 0.05), ["0", "0.01", "0.02", "0.03", "0.04", "0.05"]);
    }

    #[test]
    fn running_median_over_trailing_window() {
        let pts: Vec<(f64, f64)> =
            [5.0, 1.0, 4.0, 2.0, 3.0, 100.0].iter().enumerate().map(|(i, &y)| (i as f64, y)).collect();
        let ys = |w| running_median(&pts, w).into_iter().map(|p| p.1).collect::<Vec<_>>();
        assert_eq!(ys(3), [5.0, 3.0, 4.0, 2.0, 3.0, 3.0]);
        assert_eq!(ys(2), [5.0, 3.0, 2.5, 3.0, 2.5, 51.5]);
        assert_eq!(ys(1), pts.iter().map(|p| p.1).collect::<Vec<_>>());
        assert_eq!(ys(0), ys(1));
        assert_eq!(ys(100), [5.0, 3.0, 4.0, 3.0, 3.0, 3.5]);
        let xs: Vec<f64> = running_median(&pts, 3).iter().map(|p| p.0).collect();
        assert_eq!(xs, [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
        assert!(running_median(&[], 5).is_empty());
    }

    #[test]
    fn running_median_skips_non_finite_values() {
        let pts = [(0.0, f64::NAN), (1.0, 2.0), (2.0, f64::INFINITY), (3.0, 4.0)];
        let out = running_median(&pts, 2);
        assert!(out[0].1.is_nan());
        assert_eq!(out[1..].iter().map(|p| p.1).collect::<Vec<_>>(), [2.0, 2.0, 4.0]);
    }
}
