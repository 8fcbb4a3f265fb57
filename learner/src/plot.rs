//! Line charts rendered straight to PNG, for the learner's training curves.
//!
//! The learner refreshes "episode return vs env steps" while it trains, so whoever watches a run opens one
//! file and sees progress, with no Python or plotting stack on the training machine. Hence the module needs
//! nothing but `png`: an RGB canvas, a hand-drawn bitmap font (5×7 capitals and digits in a 5×9 cell whose
//! two extra rows hold descenders), "nice" 1/2/5×10^k ticks and 2 px lines. The file is written to a
//! temporary sibling and renamed, so a viewer that reloads it mid-run never sees half a PNG.

use std::fs;
use std::io;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

/// One line of a chart.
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

/// Renders `series` into a `width`×`height` RGB PNG at `path`, written atomically (temp file + rename).
pub fn line_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    width: u32,
    height: u32,
) -> io::Result<()> {
    if !(1..=MAX_SIDE).contains(&width) || !(1..=MAX_SIDE).contains(&height) {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("chart size {width}x{height} is out of range: each side must be 1..={MAX_SIDE} pixels"),
        ));
    }
    let (canvas, _) = render(title, x_label, y_label, series, width, height);
    let mut png_bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut png_bytes, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Fast);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(&canvas.px)?;
    writer.finish()?;
    write_atomically(path, &png_bytes)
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

/// Largest accepted side, so a typo cannot ask for gigabytes of canvas.
const MAX_SIDE: u32 = 16_384;
/// Intervals per axis the tick step aims for.
const TARGET_TICKS: usize = 5;
/// Dash pattern of dashed series, in pixels along the line: `DASH_ON` drawn out of every `DASH_PERIOD`.
const DASH_PERIOD: f64 = 12.0;
const DASH_ON: f64 = 7.0;

const WHITE: [u8; 3] = [255, 255, 255];
const INK: [u8; 3] = [25, 25, 25];
const FRAME: [u8; 3] = [60, 60, 60];
const GRID: [u8; 3] = [228, 228, 228];
const ZERO_LINE: [u8; 3] = [175, 175, 175];
const LEGEND_BORDER: [u8; 3] = [170, 170, 170];

/// An RGB8 image, row-major, top row first.
struct Canvas {
    w: i64,
    h: i64,
    px: Vec<u8>,
}

/// An inclusive pixel rectangle.
#[derive(Clone, Copy, Debug)]
struct Rect {
    left: i64,
    top: i64,
    right: i64,
    bottom: i64,
}

impl Rect {
    fn contains(&self, x: i64, y: i64) -> bool {
        (self.left..=self.right).contains(&x) && (self.top..=self.bottom).contains(&y)
    }
}

impl Canvas {
    fn new(w: u32, h: u32) -> Self {
        Canvas { w: w.into(), h: h.into(), px: WHITE.repeat(w as usize * h as usize) }
    }

    fn bounds(&self) -> Rect {
        Rect { left: 0, top: 0, right: self.w - 1, bottom: self.h - 1 }
    }

    fn get(&self, x: i64, y: i64) -> Option<[u8; 3]> {
        if !self.bounds().contains(x, y) {
            return None;
        }
        let i = ((y * self.w + x) * 3) as usize;
        Some([self.px[i], self.px[i + 1], self.px[i + 2]])
    }

    fn set(&mut self, x: i64, y: i64, rgb: [u8; 3]) {
        if self.bounds().contains(x, y) {
            let i = ((y * self.w + x) * 3) as usize;
            self.px[i..i + 3].copy_from_slice(&rgb);
        }
    }

    /// Fills the inclusive rectangle `r`.
    fn fill(&mut self, r: Rect, rgb: [u8; 3]) {
        for y in r.top.max(0)..=r.bottom.min(self.h - 1) {
            for x in r.left.max(0)..=r.right.min(self.w - 1) {
                self.set(x, y, rgb);
            }
        }
    }

    fn outline(&mut self, r: Rect, rgb: [u8; 3]) {
        self.fill(Rect { bottom: r.top, ..r }, rgb);
        self.fill(Rect { top: r.bottom, ..r }, rgb);
        self.fill(Rect { right: r.left, ..r }, rgb);
        self.fill(Rect { left: r.right, ..r }, rgb);
    }

    /// Draws `text` with its cell's top-left corner at `(x, y)`, each font pixel a `scale`² block.
    fn text(&mut self, x: i64, y: i64, text: &str, scale: i64, rgb: [u8; 3]) {
        self.glyph_pixels(text, scale, |gx, gy| (x + gx, y + gy), rgb);
    }

    /// Draws `text` turned 90° counter-clockwise (reading upwards), its box's top-left corner at `(x, y)`.
    fn text_up(&mut self, x: i64, y: i64, text: &str, scale: i64, rgb: [u8; 3]) {
        let len = text_width(text, scale);
        self.glyph_pixels(text, scale, |gx, gy| (x + gy, y + len - 1 - gx), rgb);
    }

    fn glyph_pixels(&mut self, text: &str, scale: i64, place: impl Fn(i64, i64) -> (i64, i64), rgb: [u8; 3]) {
        for (i, c) in text.chars().enumerate() {
            let origin = i as i64 * GLYPH_ADVANCE * scale;
            for (row, bits) in glyph(c).iter().enumerate() {
                for col in 0..GLYPH_W {
                    if bits & (0x10 >> col) == 0 {
                        continue;
                    }
                    for dy in 0..scale {
                        for dx in 0..scale {
                            let (px, py) = place(origin + col * scale + dx, row as i64 * scale + dy);
                            self.set(px, py, rgb);
                        }
                    }
                }
            }
        }
    }

    /// A 2×2 pen dot centred on `(x, y)`, kept inside `clip`.
    fn dot(&mut self, x: f64, y: f64, clip: Rect, rgb: [u8; 3]) {
        let (ix, iy) = ((x - 0.5).floor() as i64, (y - 0.5).floor() as i64);
        for (px, py) in [(ix, iy), (ix + 1, iy), (ix, iy + 1), (ix + 1, iy + 1)] {
            if clip.contains(px, py) {
                self.set(px, py, rgb);
            }
        }
    }

    /// Draws a 2 px line from `a` to `b` clipped to `clip`. `dash`, when given, is the dash pattern's phase
    /// (pixels already travelled), carried across the segments of one polyline.
    fn line(&mut self, a: (f64, f64), b: (f64, f64), clip: Rect, rgb: [u8; 3], dash: Option<&mut f64>) {
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len = dx.hypot(dy);
        let phase = dash.as_deref().copied();
        if let Some((t0, t1)) = clip_segment(a, b, clip) {
            let steps = (len * (t1 - t0)).ceil().max(1.0) as usize;
            for i in 0..=steps {
                let t = t0 + (t1 - t0) * i as f64 / steps as f64;
                if phase.is_some_and(|p| (p + t * len) % DASH_PERIOD >= DASH_ON) {
                    continue;
                }
                self.dot(a.0 + dx * t, a.1 + dy * t, clip, rgb);
            }
        }
        if let Some(p) = dash {
            *p += len;
        }
    }
}

/// Liang–Barsky: the parameter range `t0..=t1` of `a + t (b − a)` that lies inside `r`, if any.
fn clip_segment(a: (f64, f64), b: (f64, f64), r: Rect) -> Option<(f64, f64)> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    let edges = [
        (-dx, a.0 - r.left as f64),
        (dx, r.right as f64 - a.0),
        (-dy, a.1 - r.top as f64),
        (dy, r.bottom as f64 - a.1),
    ];
    for (p, q) in edges {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else if p < 0.0 {
            t0 = t0.max(q / p);
        } else {
            t1 = t1.min(q / p);
        }
    }
    (t0 <= t1).then_some((t0, t1))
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

    /// Tick labels: the values scaled to a k/M/G unit chosen from the axis' magnitude, with as many
    /// decimals as the step needs.
    fn labels(&self) -> Vec<String> {
        let magnitude = self.lo.abs().max(self.hi.abs());
        let (unit, suffix) = [(1e9, "G"), (1e6, "M"), (1e4, "k")]
            .into_iter()
            .find(|&(unit, _)| magnitude >= unit)
            .map_or((1.0, ""), |(unit, suffix)| (if suffix == "k" { 1e3 } else { unit }, suffix));
        let decimals = (-(self.step / unit).log10().floor()).clamp(0.0, 12.0) as usize;
        let zero = self.step * 1e-6;
        self.values()
            .into_iter()
            .map(
                |v| {
                    if v.abs() < zero {
                        "0".to_string()
                    } else {
                        format!("{:.*}{suffix}", decimals, v / unit)
                    }
                },
            )
            .collect()
    }
}

/// Ticks for an axis spanning `lo..=hi` (finite, `lo < hi`): the step of 1, 2 or 5 × 10^k nearest to
/// span/`target`, and the bounds rounded outwards to it.
fn nice_ticks(lo: f64, hi: f64, target: usize) -> Ticks {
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

/// Whether a coordinate can be placed on an axis.
fn drawable(v: f64) -> bool {
    v.is_finite() && v.abs() <= 1e300
}

/// The span of the drawable `values`: 0..1 when there are none, ±10 % around the value when they are all
/// (nearly) equal, so that ticks stay readable and the step never underflows.
fn data_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|&v| drawable(v))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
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

/// Where everything goes: the plot area in pixels, the axes, and the font scale.
#[derive(Debug)]
struct Layout {
    plot: Rect,
    x: Ticks,
    y: Ticks,
    scale: i64,
    /// False when the image is too small for text: then the plot fills the image.
    decorated: bool,
}

impl Layout {
    fn new(title: &str, x_label: &str, y_label: &str, series: &[Series], width: u32, height: u32) -> Self {
        let points =
            || series.iter().flat_map(|s| s.points.iter()).filter(|p| drawable(p.0) && drawable(p.1));
        let (x_lo, x_hi) = data_range(points().map(|p| p.0));
        let (y_lo, y_hi) = data_range(points().map(|p| p.1));
        let (x, y) = (nice_ticks(x_lo, x_hi, TARGET_TICKS), nice_ticks(y_lo, y_hi, TARGET_TICKS));
        let (w, h) = (i64::from(width), i64::from(height));
        let scale = (w / 480).min(h / 320).clamp(1, 4);
        let (pad, tick, cell) = (8 * scale, 4 * scale, GLYPH_H * scale);
        let y_labels_w = y.labels().iter().map(|l| text_width(l, scale)).max().unwrap_or(0);
        let last_x_label_w = x.labels().last().map_or(0, |l| text_width(l, scale));
        let title_h = if title.is_empty() { 0 } else { GLYPH_H * (scale + 1) + pad };
        let y_label_w = if y_label.is_empty() { 0 } else { cell + pad };
        let x_label_h = if x_label.is_empty() { 0 } else { cell + pad };
        let plot = Rect {
            left: pad + y_label_w + y_labels_w + 2 * tick,
            top: pad + title_h,
            right: w - 1 - pad - last_x_label_w / 2,
            bottom: h - 1 - (2 * tick + cell + x_label_h + pad),
        };
        if plot.right - plot.left < 16 || plot.bottom - plot.top < 16 {
            let plot = Rect { left: 0, top: 0, right: w - 1, bottom: h - 1 };
            return Layout { plot, x, y, scale: 1, decorated: false };
        }
        Layout { plot, x, y, scale, decorated: true }
    }

    /// Data coordinates to (sub)pixel coordinates.
    fn to_px(&self, (x, y): (f64, f64)) -> (f64, f64) {
        let fx = (x - self.x.lo) / (self.x.hi - self.x.lo);
        let fy = (y - self.y.lo) / (self.y.hi - self.y.lo);
        let (p, w, h) =
            (self.plot, (self.plot.right - self.plot.left) as f64, (self.plot.bottom - self.plot.top) as f64);
        (p.left as f64 + fx * w, p.bottom as f64 - fy * h)
    }
}

fn render(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    width: u32,
    height: u32,
) -> (Canvas, Layout) {
    let layout = Layout::new(title, x_label, y_label, series, width, height);
    let mut c = Canvas::new(width, height);
    let (plot, s) = (layout.plot, layout.scale);
    let (pad, tick, cell) = (8 * s, 4 * s, GLYPH_H * s);

    // Grid, and a darker line at y = 0 when zero lies inside the axis.
    let xs: Vec<i64> = layout.x.values().iter().map(|&v| layout.to_px((v, 0.0)).0.round() as i64).collect();
    let ys: Vec<i64> = layout.y.values().iter().map(|&v| layout.to_px((0.0, v)).1.round() as i64).collect();
    for &x in &xs {
        c.fill(Rect { left: x, right: x, ..plot }, GRID);
    }
    for &y in &ys {
        c.fill(Rect { top: y, bottom: y, ..plot }, GRID);
    }
    if layout.y.lo < 0.0 && layout.y.hi > 0.0 {
        let y0 = layout.to_px((0.0, 0.0)).1.round() as i64;
        c.fill(Rect { top: y0, bottom: y0, ..plot }, ZERO_LINE);
    }
    c.outline(plot, FRAME);

    for series in series {
        let pts: Vec<(f64, f64)> = series
            .points
            .iter()
            .filter(|p| drawable(p.0) && drawable(p.1))
            .map(|&p| layout.to_px(p))
            .collect();
        if let [only] = pts[..] {
            // A lone point has no segment to draw: mark it with a square.
            let r = 2 * s;
            let (x, y) = (only.0.round() as i64, only.1.round() as i64);
            c.fill(Rect { left: x - r, top: y - r, right: x + r, bottom: y + r }, series.rgb);
        }
        let mut phase = 0.0;
        for pair in pts.windows(2) {
            c.line(pair[0], pair[1], plot, series.rgb, series.dashed.then_some(&mut phase));
        }
    }

    if !layout.decorated {
        return (c, layout);
    }

    // Ticks and their labels; labels are thinned when they would touch.
    let x_labels = layout.x.labels();
    let x_gap = xs.windows(2).map(|w| w[1] - w[0]).min().unwrap_or(i64::MAX);
    let widest = x_labels.iter().map(|l| text_width(l, s)).max().unwrap_or(0);
    let every = ((widest + 3 * GLYPH_ADVANCE * s) / x_gap.max(1) + 1) as usize;
    for (i, (&x, label)) in xs.iter().zip(&x_labels).enumerate() {
        c.fill(Rect { left: x, right: x, top: plot.bottom + 1, bottom: plot.bottom + tick }, FRAME);
        if i % every == 0 {
            c.text(x - text_width(label, s) / 2, plot.bottom + 2 * tick, label, s, INK);
        }
    }
    let y_gap = ys.windows(2).map(|w| w[0] - w[1]).min().unwrap_or(i64::MAX);
    let every = ((cell + 2 * s) / y_gap.max(1) + 1) as usize;
    for (i, (&y, label)) in ys.iter().zip(layout.y.labels().iter()).enumerate() {
        c.fill(Rect { left: plot.left - tick, right: plot.left - 1, top: y, bottom: y }, FRAME);
        if i % every == 0 {
            let x = plot.left - 2 * tick - text_width(label, s);
            c.text(x, y - GLYPH_CAP * s / 2, label, s, INK);
        }
    }

    let centre_x = (plot.left + plot.right) / 2;
    c.text(centre_x - text_width(x_label, s) / 2, c.h - pad - cell, x_label, s, INK);
    c.text_up(pad, (plot.top + plot.bottom) / 2 - text_width(y_label, s) / 2, y_label, s, INK);
    c.text(c.w / 2 - text_width(title, s + 1) / 2, pad, title, s + 1, INK);
    draw_legend(&mut c, &layout, series);
    (c, layout)
}

/// The legend, in whichever corner of the plot hides the fewest drawn pixels.
fn draw_legend(c: &mut Canvas, layout: &Layout, series: &[Series]) {
    let entries: Vec<&Series> = series.iter().filter(|s| !s.label.is_empty()).collect();
    if entries.is_empty() {
        return;
    }
    let (plot, s) = (layout.plot, layout.scale);
    let (inset, sample, row) = (6 * s, 20 * s, (GLYPH_H + 3) * s);
    let label_w = entries.iter().map(|e| text_width(e.label, s)).max().unwrap_or(0);
    let (w, h) = (inset + sample + inset + label_w + inset, row * entries.len() as i64 + inset);
    let at = |left: i64, top: i64| Rect { left, top, right: left + w - 1, bottom: top + h - 1 };
    let corners = [
        at(plot.left + inset, plot.top + inset),
        at(plot.right - inset - w + 1, plot.top + inset),
        at(plot.right - inset - w + 1, plot.bottom - inset - h + 1),
        at(plot.left + inset, plot.bottom - inset - h + 1),
    ];
    let inked = |r: &Rect| {
        let mut n = 0;
        for y in r.top..=r.bottom {
            for x in r.left..=r.right {
                n += usize::from(c.get(x, y).is_some_and(|p| p != WHITE && p != GRID && p != ZERO_LINE));
            }
        }
        n
    };
    let Some(rect) = corners.iter().min_by_key(|r| inked(r)).copied() else { return };
    c.fill(rect, WHITE);
    c.outline(rect, LEGEND_BORDER);
    let full = c.bounds();
    for (i, e) in entries.iter().enumerate() {
        let top = rect.top + inset / 2 + row * i as i64 + s;
        let mid = (top + GLYPH_CAP * s / 2) as f64 + 0.5;
        let x0 = (rect.left + inset) as f64;
        let mut phase = 0.0;
        c.line((x0, mid), (x0 + sample as f64, mid), full, e.rgb, e.dashed.then_some(&mut phase));
        c.text(rect.left + inset + sample + inset, top, e.label, s, INK);
    }
}

/// Writes `bytes` to a hidden temporary sibling of `path`, then renames it over `path`, so readers see
/// either the old file or the new one. (No fsync: a chart lost to a power cut is redrawn at the next refresh.)
fn write_atomically(path: &Path, bytes: &[u8]) -> io::Result<()> {
    static SEQUENCE: AtomicU64 = AtomicU64::new(0);
    let name = path.file_name().ok_or_else(|| {
        io::Error::new(io::ErrorKind::InvalidInput, format!("chart path {} names no file", path.display()))
    })?;
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let tmp = dir.join(format!(
        ".{}.{}-{}.tmp",
        name.to_string_lossy(),
        std::process::id(),
        SEQUENCE.fetch_add(1, Ordering::Relaxed)
    ));
    let result = fs::write(&tmp, bytes).and_then(|()| fs::rename(&tmp, path));
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result.map_err(|e| io::Error::new(e.kind(), format!("writing chart {}: {e}", path.display())))
}

// ---------------------------------------------------------------------------------------------------------
// The font: 5 columns × 9 rows per glyph, bit 4 the leftmost column. Capitals and digits use rows 0–6,
// lowercase has its x-height on rows 2–6, and rows 7–8 hold descenders.

const GLYPH_W: i64 = 5;
const GLYPH_H: i64 = 9;
/// Height of capitals and digits, for centring labels on a tick.
const GLYPH_CAP: i64 = 7;
/// Horizontal distance between glyph origins (one blank column between glyphs).
const GLYPH_ADVANCE: i64 = 6;

/// Pixel width of `text` at `scale`.
fn text_width(text: &str, scale: i64) -> i64 {
    let n = text.chars().count() as i64;
    if n == 0 { 0 } else { (n * GLYPH_ADVANCE - 1) * scale }
}

/// The glyph for `c`; characters outside the table draw as a hollow box.
fn glyph(c: char) -> [u8; 9] {
    const MISSING: [u8; 9] = [0b11111, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b11111, 0, 0];
    FONT.iter().find(|(g, _)| *g == c).map_or(MISSING, |&(_, rows)| rows)
}

#[rustfmt::skip]
const FONT: &[(char, [u8; 9])] = &[
    (' ', [0, 0, 0, 0, 0, 0, 0, 0, 0]),
    ('0', [0b01110, 0b10001, 0b10011, 0b10101, 0b11001, 0b10001, 0b01110, 0, 0]),
    ('1', [0b00100, 0b01100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110, 0, 0]),
    ('2', [0b01110, 0b10001, 0b00001, 0b00010, 0b00100, 0b01000, 0b11111, 0, 0]),
    ('3', [0b11111, 0b00010, 0b00100, 0b00010, 0b00001, 0b10001, 0b01110, 0, 0]),
    ('4', [0b00010, 0b00110, 0b01010, 0b10010, 0b11111, 0b00010, 0b00010, 0, 0]),
    ('5', [0b11111, 0b10000, 0b11110, 0b00001, 0b00001, 0b10001, 0b01110, 0, 0]),
    ('6', [0b00110, 0b01000, 0b10000, 0b11110, 0b10001, 0b10001, 0b01110, 0, 0]),
    ('7', [0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b01000, 0b01000, 0, 0]),
    ('8', [0b01110, 0b10001, 0b10001, 0b01110, 0b10001, 0b10001, 0b01110, 0, 0]),
    ('9', [0b01110, 0b10001, 0b10001, 0b01111, 0b00001, 0b00010, 0b01100, 0, 0]),
    ('A', [0b01110, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b10001, 0, 0]),
    ('B', [0b11110, 0b10001, 0b10001, 0b11110, 0b10001, 0b10001, 0b11110, 0, 0]),
    ('C', [0b01110, 0b10001, 0b10000, 0b10000, 0b10000, 0b10001, 0b01110, 0, 0]),
    ('D', [0b11100, 0b10010, 0b10001, 0b10001, 0b10001, 0b10010, 0b11100, 0, 0]),
    ('E', [0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b11111, 0, 0]),
    ('F', [0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b10000, 0, 0]),
    ('G', [0b01110, 0b10001, 0b10000, 0b10111, 0b10001, 0b10001, 0b01111, 0, 0]),
    ('H', [0b10001, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b10001, 0, 0]),
    ('I', [0b01110, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110, 0, 0]),
    ('J', [0b00111, 0b00010, 0b00010, 0b00010, 0b00010, 0b10010, 0b01100, 0, 0]),
    ('K', [0b10001, 0b10010, 0b10100, 0b11000, 0b10100, 0b10010, 0b10001, 0, 0]),
    ('L', [0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b11111, 0, 0]),
    ('M', [0b10001, 0b11011, 0b10101, 0b10101, 0b10001, 0b10001, 0b10001, 0, 0]),
    ('N', [0b10001, 0b10001, 0b11001, 0b10101, 0b10011, 0b10001, 0b10001, 0, 0]),
    ('O', [0b01110, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110, 0, 0]),
    ('P', [0b11110, 0b10001, 0b10001, 0b11110, 0b10000, 0b10000, 0b10000, 0, 0]),
    ('Q', [0b01110, 0b10001, 0b10001, 0b10001, 0b10101, 0b10010, 0b01101, 0, 0]),
    ('R', [0b11110, 0b10001, 0b10001, 0b11110, 0b10100, 0b10010, 0b10001, 0, 0]),
    ('S', [0b01111, 0b10000, 0b10000, 0b01110, 0b00001, 0b00001, 0b11110, 0, 0]),
    ('T', [0b11111, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0, 0]),
    ('U', [0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110, 0, 0]),
    ('V', [0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01010, 0b00100, 0, 0]),
    ('W', [0b10001, 0b10001, 0b10001, 0b10101, 0b10101, 0b10101, 0b01010, 0, 0]),
    ('X', [0b10001, 0b10001, 0b01010, 0b00100, 0b01010, 0b10001, 0b10001, 0, 0]),
    ('Y', [0b10001, 0b10001, 0b10001, 0b01010, 0b00100, 0b00100, 0b00100, 0, 0]),
    ('Z', [0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b10000, 0b11111, 0, 0]),
    ('a', [0, 0, 0b01110, 0b00001, 0b01111, 0b10001, 0b01111, 0, 0]),
    ('b', [0b10000, 0b10000, 0b10110, 0b11001, 0b10001, 0b10001, 0b11110, 0, 0]),
    ('c', [0, 0, 0b01110, 0b10000, 0b10000, 0b10001, 0b01110, 0, 0]),
    ('d', [0b00001, 0b00001, 0b01101, 0b10011, 0b10001, 0b10001, 0b01111, 0, 0]),
    ('e', [0, 0, 0b01110, 0b10001, 0b11111, 0b10000, 0b01110, 0, 0]),
    ('f', [0b00110, 0b01001, 0b01000, 0b11100, 0b01000, 0b01000, 0b01000, 0, 0]),
    ('g', [0, 0, 0b01111, 0b10001, 0b10001, 0b10001, 0b01111, 0b00001, 0b01110]),
    ('h', [0b10000, 0b10000, 0b10110, 0b11001, 0b10001, 0b10001, 0b10001, 0, 0]),
    ('i', [0b00100, 0, 0b01100, 0b00100, 0b00100, 0b00100, 0b01110, 0, 0]),
    ('j', [0b00010, 0, 0b00110, 0b00010, 0b00010, 0b00010, 0b00010, 0b10010, 0b01100]),
    ('k', [0b10000, 0b10000, 0b10010, 0b10100, 0b11000, 0b10100, 0b10010, 0, 0]),
    ('l', [0b01100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110, 0, 0]),
    ('m', [0, 0, 0b11010, 0b10101, 0b10101, 0b10101, 0b10101, 0, 0]),
    ('n', [0, 0, 0b10110, 0b11001, 0b10001, 0b10001, 0b10001, 0, 0]),
    ('o', [0, 0, 0b01110, 0b10001, 0b10001, 0b10001, 0b01110, 0, 0]),
    ('p', [0, 0, 0b11110, 0b10001, 0b10001, 0b10001, 0b11110, 0b10000, 0b10000]),
    ('q', [0, 0, 0b01111, 0b10001, 0b10001, 0b10001, 0b01111, 0b00001, 0b00001]),
    ('r', [0, 0, 0b10110, 0b11001, 0b10000, 0b10000, 0b10000, 0, 0]),
    ('s', [0, 0, 0b01111, 0b10000, 0b01110, 0b00001, 0b11110, 0, 0]),
    ('t', [0b01000, 0b01000, 0b11100, 0b01000, 0b01000, 0b01001, 0b00110, 0, 0]),
    ('u', [0, 0, 0b10001, 0b10001, 0b10001, 0b10011, 0b01101, 0, 0]),
    ('v', [0, 0, 0b10001, 0b10001, 0b10001, 0b01010, 0b00100, 0, 0]),
    ('w', [0, 0, 0b10001, 0b10001, 0b10101, 0b10101, 0b01010, 0, 0]),
    ('x', [0, 0, 0b10001, 0b01010, 0b00100, 0b01010, 0b10001, 0, 0]),
    ('y', [0, 0, 0b10001, 0b10001, 0b10001, 0b10001, 0b01111, 0b00001, 0b01110]),
    ('z', [0, 0, 0b11111, 0b00010, 0b00100, 0b01000, 0b11111, 0, 0]),
    ('.', [0, 0, 0, 0, 0, 0b01100, 0b01100, 0, 0]),
    (',', [0, 0, 0, 0, 0, 0b01100, 0b01100, 0b00100, 0b01000]),
    (':', [0, 0b01100, 0b01100, 0, 0b01100, 0b01100, 0, 0, 0]),
    (';', [0, 0b01100, 0b01100, 0, 0b01100, 0b01100, 0b00100, 0b01000, 0]),
    ('-', [0, 0, 0, 0b11111, 0, 0, 0, 0, 0]),
    ('+', [0, 0b00100, 0b00100, 0b11111, 0b00100, 0b00100, 0, 0, 0]),
    ('=', [0, 0, 0b11111, 0, 0b11111, 0, 0, 0, 0]),
    ('_', [0, 0, 0, 0, 0, 0, 0, 0b11111, 0]),
    ('(', [0b00010, 0b00100, 0b01000, 0b01000, 0b01000, 0b00100, 0b00010, 0, 0]),
    (')', [0b01000, 0b00100, 0b00010, 0b00010, 0b00010, 0b00100, 0b01000, 0, 0]),
    ('[', [0b01110, 0b01000, 0b01000, 0b01000, 0b01000, 0b01000, 0b01110, 0, 0]),
    (']', [0b01110, 0b00010, 0b00010, 0b00010, 0b00010, 0b00010, 0b01110, 0, 0]),
    ('/', [0, 0b00001, 0b00010, 0b00100, 0b01000, 0b10000, 0, 0, 0]),
    ('%', [0b11000, 0b11001, 0b00010, 0b00100, 0b01000, 0b10011, 0b00011, 0, 0]),
    ('<', [0b00010, 0b00100, 0b01000, 0b10000, 0b01000, 0b00100, 0b00010, 0, 0]),
    ('>', [0b01000, 0b00100, 0b00010, 0b00001, 0b00010, 0b00100, 0b01000, 0, 0]),
    ('*', [0, 0b00100, 0b10101, 0b01110, 0b10101, 0b00100, 0, 0, 0]),
    ('#', [0b01010, 0b01010, 0b11111, 0b01010, 0b11111, 0b01010, 0b01010, 0, 0]),
    ('!', [0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0, 0b00100, 0, 0]),
    ('?', [0b01110, 0b10001, 0b00001, 0b00010, 0b00100, 0, 0b00100, 0, 0]),
    ('\'', [0b00100, 0b00100, 0b01000, 0, 0, 0, 0, 0, 0]),
    ('"', [0b01010, 0b01010, 0, 0, 0, 0, 0, 0, 0]),
    ('|', [0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0, 0]),
    ('×', [0, 0b10001, 0b01010, 0b00100, 0b01010, 0b10001, 0, 0, 0]),
    ('ε', [0, 0, 0b01111, 0b10000, 0b01110, 0b10000, 0b01111, 0, 0]),
];

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    /// A fresh directory under the system temp dir, removed on drop.
    struct TempDir(PathBuf);

    impl TempDir {
        fn new(name: &str) -> Self {
            let dir = std::env::temp_dir().join(format!("mindbridge-plot-{name}-{}", std::process::id()));
            let _ = fs::remove_dir_all(&dir);
            fs::create_dir_all(&dir).unwrap();
            TempDir(dir)
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = fs::remove_dir_all(&self.0);
        }
    }

    /// Decodes an RGB8 PNG into (width, height, pixels).
    fn decode(path: &Path) -> (u32, u32, Vec<u8>) {
        let file = io::BufReader::new(fs::File::open(path).unwrap());
        let mut reader = png::Decoder::new(file).read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.color_type, info.bit_depth), (png::ColorType::Rgb, png::BitDepth::Eight));
        buf.truncate(info.buffer_size());
        (info.width, info.height, buf)
    }

    /// Whether a pixel of colour `rgb` lies within `radius` pixels of `(x, y)`.
    fn colour_near(img: &(u32, u32, Vec<u8>), (x, y): (f64, f64), radius: i64, rgb: [u8; 3]) -> bool {
        let (w, h, px) = img;
        let (cx, cy) = (x.round() as i64, y.round() as i64);
        (cy - radius..=cy + radius).any(|y| {
            (cx - radius..=cx + radius).any(|x| {
                (0..i64::from(*w)).contains(&x) && (0..i64::from(*h)).contains(&y) && {
                    let i = ((y * i64::from(*w) + x) * 3) as usize;
                    px[i..i + 3] == rgb
                }
            })
        })
    }

    fn count_colour(img: &(u32, u32, Vec<u8>), rgb: [u8; 3]) -> usize {
        img.2.chunks_exact(3).filter(|p| *p == rgb).count()
    }

    const RED: [u8; 3] = [220, 30, 30];
    const BLUE: [u8; 3] = [30, 60, 220];

    #[test]
    fn renders_png_of_requested_size_with_series_where_its_points_are() {
        let dir = TempDir::new("render");
        let path = dir.0.join("returns.png");
        let raw: Vec<(f64, f64)> =
            (0..200).map(|i| (i as f64 * 500.0, (i as f64 / 20.0).sin() * 3.0)).collect();
        let smooth = running_median(&raw, 9);
        let series = [
            Series { label: "return", points: &raw, rgb: BLUE, dashed: true },
            Series { label: "median(9)", points: &smooth, rgb: RED, dashed: false },
        ];
        let args = ("Episode return", "env steps", "return");
        line_chart(&path, args.0, args.1, args.2, &series, 640, 400).unwrap();
        let img = decode(&path);
        assert_eq!((img.0, img.1), (640, 400));
        let (_, layout) = render(args.0, args.1, args.2, &series, 640, 400);
        assert!(layout.decorated);
        for p in [smooth[60], smooth[100], smooth[140]] {
            assert!(colour_near(&img, layout.to_px(p), 2, RED), "no series colour near {p:?}");
        }
        // Both series, the title and labels are there: non-white pixels of several kinds.
        assert!(count_colour(&img, BLUE) > 100);
        assert!(count_colour(&img, INK) > 100);
        // Written atomically: no temporary file stays behind.
        let names: Vec<_> = fs::read_dir(&dir.0).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, ["returns.png"]);
    }

    #[test]
    fn overwrites_an_existing_chart() {
        let dir = TempDir::new("overwrite");
        let path = dir.0.join("c.png");
        let pts = [(0.0, 0.0), (1.0, 1.0)];
        line_chart(
            &path,
            "a",
            "x",
            "y",
            &[Series { label: "", points: &pts, rgb: RED, dashed: false }],
            300,
            200,
        )
        .unwrap();
        line_chart(&path, "b", "x", "y", &[], 320, 240).unwrap();
        let img = decode(&path);
        assert_eq!((img.0, img.1), (320, 240));
        assert_eq!(count_colour(&img, RED), 0);
    }

    #[test]
    fn degenerate_inputs_still_render() {
        let dir = TempDir::new("degenerate");
        let path = dir.0.join("d.png");
        let nan = f64::NAN;
        let cases: [&[(f64, f64)]; 6] = [
            &[],
            &[(5.0, 2.0)],
            &[(nan, 1.0), (1.0, nan), (nan, nan)],
            &[(0.0, 3.0), (1.0, 3.0), (2.0, 3.0)],
            &[(0.0, 1.0), (1.0, nan), (2.0, f64::INFINITY), (3.0, 2.0)],
            &[(0.0, 0.0), (0.0, 0.0)],
        ];
        for points in cases {
            let series = [Series { label: "s", points, rgb: RED, dashed: false }];
            line_chart(&path, "t", "x", "y", &series, 400, 300).unwrap();
            let img = decode(&path);
            assert_eq!((img.0, img.1), (400, 300));
            let (_, layout) = render("t", "x", "y", &series, 400, 300);
            for &p in points.iter().filter(|p| p.0.is_finite() && p.1.is_finite()) {
                assert!(colour_near(&img, layout.to_px(p), 2, RED), "{points:?}: nothing drawn at {p:?}");
            }
        }
        line_chart(&path, "", "", "", &[], 400, 300).unwrap();
        // Too small for text: the curve alone.
        let pts = [(0.0, 0.0), (1.0, 1.0)];
        line_chart(
            &path,
            "tiny",
            "x",
            "y",
            &[Series { label: "s", points: &pts, rgb: RED, dashed: false }],
            12,
            9,
        )
        .unwrap();
        assert!(count_colour(&decode(&path), RED) > 0);
        assert!(line_chart(&path, "t", "x", "y", &[], 0, 10).is_err());
        assert!(line_chart(&dir.0.join("missing/d.png"), "t", "x", "y", &[], 10, 10).is_err());
    }

    #[test]
    fn constant_and_near_constant_ranges_are_widened() {
        let pts = [(0.0, 7.0), (10.0, 7.0)];
        let series = [Series { label: "c", points: &pts, rgb: RED, dashed: false }];
        let (_, layout) = render("", "", "", &series, 400, 300);
        assert!(layout.y.lo < 7.0 && layout.y.hi > 7.0, "{:?}", layout.y);
        assert_eq!(data_range([0.0, 0.0].into_iter()), (-1.0, 1.0));
        assert_eq!(data_range([f64::NAN].into_iter()), (0.0, 1.0));
        // Equal to 15 digits: treated as constant, so the labels do not need 15 digits either.
        let (lo, hi) = data_range([1e15, 1e15 + 1.0].into_iter());
        assert!(lo < 0.95e15 && hi > 1.05e15, "{lo} {hi}");
        let (lo, hi) = data_range([0.0, 5e-324].into_iter());
        assert!(lo <= -1.0 && hi >= 1.0, "{lo} {hi}");
        assert!(nice_ticks(lo, hi, TARGET_TICKS).step > 0.0);
    }

    #[test]
    fn dashed_lines_have_gaps() {
        let pts = [(0.0, 0.5), (1.0, 0.5)];
        let row = |dashed| {
            let series = [Series { label: "", points: &pts, rgb: BLUE, dashed }];
            let (c, layout) = render("", "", "", &series, 400, 300);
            let y = layout.to_px((0.0, 0.5)).1.round() as i64;
            (layout.plot.left..=layout.plot.right).filter(|&x| c.get(x, y) == Some(BLUE)).count()
        };
        let (solid, dashed) = (row(false), row(true));
        assert!(solid > 300, "solid line covers {solid} px");
        assert!(dashed > solid / 2 && dashed < solid * 3 / 4, "dashed {dashed} of solid {solid}");
    }

    #[test]
    fn nice_ticks_use_1_2_5_steps_and_round_outwards() {
        let t = |lo, hi| nice_ticks(lo, hi, 5);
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
        let labels = |lo, hi| nice_ticks(lo, hi, 5).labels();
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

    #[test]
    fn font_covers_the_required_characters() {
        let required = ('0'..='9').chain('A'..='Z').chain('a'..='z').chain(".-+_()/%:,=".chars());
        for c in required {
            let g = glyph(c);
            assert!(FONT.iter().any(|(k, _)| *k == c), "no glyph for {c:?}");
            assert!(g.iter().any(|&row| row != 0), "blank glyph for {c:?}");
            assert!(g.iter().all(|&row| row < 1 << GLYPH_W), "glyph {c:?} wider than {GLYPH_W}");
        }
        let mut chars: Vec<char> = FONT.iter().map(|(c, _)| *c).collect();
        let n = chars.len();
        chars.sort_unstable();
        chars.dedup();
        assert_eq!(chars.len(), n, "duplicate glyph");
        assert_eq!(glyph('\u{2603}'), glyph('\u{2604}'), "unknown characters share the fallback box");
    }

    #[test]
    fn text_up_is_text_turned_a_quarter() {
        let mut flat = Canvas::new(40, 40);
        let mut up = Canvas::new(40, 40);
        flat.text(0, 0, "Ab", 1, INK);
        up.text_up(0, 0, "Ab", 1, INK);
        let len = text_width("Ab", 1);
        for y in 0..GLYPH_H {
            for x in 0..len {
                assert_eq!(flat.get(x, y), up.get(y, len - 1 - x));
            }
        }
    }
}
