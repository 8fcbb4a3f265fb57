//! Charts drawn with `plotters` to PNG and SVG, and the one median and quantile of the workspace.
//!
//! The learner redraws "episode return vs env steps" while it trains, so whoever watches a run opens one
//! file and sees progress, with no Python or plotting stack on the training machine; the harness draws
//! Fig. 2(b) (medians across seeds over their intervals) and the soak test's memory. plotters draws; this
//! crate only decides what a chart of ours looks like: axes rounded outwards to 1/2/5×10^k ticks with
//! short k/M/G labels, a grid, a line at y = 0, 2 px lines (dashed on request) and a legend in the
//! emptiest corner. The same chart also draws medians over shaded intervals ([`band_chart`]), with a
//! dashed reference line, and panels of them side by side in one image ([`band_figure`]).
//!
//! A chart is returned as the bytes of its file ([`Format`]: PNG or SVG); the caller stores them (the
//! processes replace their files atomically with `fsio::write_atomic`, so a viewer that
//! reloads one mid-run never sees half a file). PNGs are encoded with the `png` crate from plotters'
//! RGB buffer (plotters' own encoder would pull in `image`). Text needs a TrueType font ([`FONT_PATH`],
//! [`text_family`]); without one the charts are still drawn, without any text, after one warning.
//!
//! [`stats`] holds the median and the quantile every crate uses. This crate links neither libtorch nor
//! Zenoh (the crate-graph test in `tests/` keeps it so): a tool that only draws or summarises results
//! need not load either.

use std::io;
use std::path::Path;

mod axis;
mod draw;
mod font;
pub mod stats;

pub use font::{FONT_PATH, text_family};
pub use plotters::style::RGBColor;
pub use stats::{median, median_of_sorted, quantile, running_median};

use draw::Chart;

/// The text and line colour of every chart (and of the harness's Fig. 2(a)).
pub const INK: RGBColor = RGBColor(25, 25, 25);

/// The file format a chart is rendered as.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// An RGB8 PNG.
    Png,
    /// An SVG document; text as `<text>` in the viewer's sans-serif font.
    Svg,
}

impl Format {
    /// SVG for a path ending in `.svg` (any case), PNG otherwise.
    pub fn of(path: &Path) -> Format {
        match path.extension().is_some_and(|e| e.eq_ignore_ascii_case("svg")) {
            true => Format::Svg,
            false => Format::Png,
        }
    }
}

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

/// Renders `series` into a `width`×`height` chart: an SVG document (text as `<text>` in the viewer's
/// sans-serif font) or an RGB PNG, as `format` says.
pub fn line_chart(
    format: Format,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    width: u32,
    height: u32,
) -> io::Result<Vec<u8>> {
    let chart = Chart {
        title,
        x_label,
        y_label,
        series,
        bands: &[],
        references: &[],
        width,
        height,
        text: font::text_available(),
    };
    render(format, std::slice::from_ref(&chart), width, height)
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

/// Renders `bands`, and the `references` lines, into a `width`×`height` chart in `format`.
#[allow(clippy::too_many_arguments)]
pub fn band_chart(
    format: Format,
    title: &str,
    x_label: &str,
    y_label: &str,
    bands: &[Band],
    references: &[Reference],
    width: u32,
    height: u32,
) -> io::Result<Vec<u8>> {
    band_figure(format, y_label, &[BandPanel { title, x_label, bands }], references, width, height)
}

/// Renders `panels` side by side, of equal widths, into one `width`×`height` image in `format`; each
/// has the y-axis `y_label` and the `references` lines.
pub fn band_figure(
    format: Format,
    y_label: &str,
    panels: &[BandPanel],
    references: &[Reference],
    width: u32,
    height: u32,
) -> io::Result<Vec<u8>> {
    let text = font::text_available();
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
    render(format, &charts, width, height)
}

/// Renders `panels` side by side as the bytes of one `format` file.
fn render(format: Format, panels: &[Chart], width: u32, height: u32) -> io::Result<Vec<u8>> {
    match format {
        Format::Svg => Ok(draw::render_svg(panels, width, height)?.into_bytes()),
        Format::Png => draw::encode_png(&draw::render_rgb(panels, width, height)?.0, width, height),
    }
}
