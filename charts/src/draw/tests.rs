//! The charts' pictures, read back: lines land where their points are, bands shade their intervals,
//! text is there when a font is, and degenerate inputs still render.

use std::io;
use std::path::Path;

use super::*;
use crate::axis::{TARGET_TICKS, data_range, nice_ticks};
use crate::font::{FONT_PATH, register, text_available};
use crate::{BandPanel, Format, band_chart, band_figure, line_chart, running_median};

/// Decodes an RGB8 PNG into (width, height, pixels).
fn decode(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
    let mut reader = png::Decoder::new(io::Cursor::new(bytes)).read_info().unwrap();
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
    (cy - radius..=cy + radius).any(|y| (cx - radius..=cx + radius).any(|x| pixel(img, x, y) == Some(rgb)))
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
    assert!(!text || text_available(), "no chart font at {FONT_PATH}: run scripts/setup (fonts-dejavu-core)");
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

/// Renders to a PNG and back, as `line_chart` encodes it.
fn png(c: &Chart) -> ((u32, u32, Vec<u8>), Layout) {
    let (rgb, layout) = c.render_rgb().unwrap();
    (decode(&encode_png(&rgb, c.width, c.height).unwrap()), layout)
}

#[test]
fn renders_png_and_svg_with_series_where_their_points_are() {
    assert!(text_available(), "no chart font at {FONT_PATH}: run scripts/setup (fonts-dejavu-core)");
    let raw: Vec<(f64, f64)> = (0..200).map(|i| (i as f64 * 500.0, (i as f64 / 20.0).sin() * 3.0)).collect();
    let smooth = running_median(&raw, 9);
    let series = [
        Series { label: "return", points: &raw, rgb: BLUE, dashed: true },
        Series { label: "median(9)", points: &smooth, rgb: RED, dashed: false },
    ];
    let img =
        decode(&line_chart(Format::Png, "Episode return", "env steps", "return", &series, 640, 400).unwrap());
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

    let svg = line_chart(Format::Svg, "Episode return", "env steps", "return", &series, 640, 400).unwrap();
    let svg = String::from_utf8(svg).unwrap();
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"), "{}", &svg[..80]);
    for text in ["Episode return", "env steps", "median(9)", "20k", "#DC1E1E"] {
        assert!(svg.contains(text), "the SVG lacks {text:?}");
    }
}

#[test]
fn the_format_follows_the_file_name() {
    assert_eq!(Format::of(Path::new("run/returns.svg")), Format::Svg);
    assert_eq!(Format::of(Path::new("FIG.SVG")), Format::Svg);
    assert_eq!(Format::of(Path::new("run/returns.png")), Format::Png);
    assert_eq!(Format::of(Path::new("returns")), Format::Png);
    let pts = [(0.0, 0.0), (1.0, 1.0)];
    let series = [Series { label: "", points: &pts, rgb: RED, dashed: false }];
    let png = line_chart(Format::Png, "b", "x", "y", &series, 320, 240).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let svg = line_chart(Format::Svg, "b", "x", "y", &series, 320, 240).unwrap();
    assert!(svg.starts_with(b"<svg"));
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
    assert!(line_chart(Format::Png, "t", "x", "y", &[], 0, 10).is_err());
    assert!(line_chart(Format::Svg, "t", "x", "y", &[], 10, MAX_SIDE + 1).is_err());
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
    let pts = rising_band();
    let flat: Vec<BandPoint> =
        pts.iter().map(|p| BandPoint { median: 20.0, low: 15.0, high: 25.0, ..*p }).collect();
    let bands =
        [Band { label: "sb", points: &pts, rgb: RED }, Band { label: "none", points: &flat, rgb: BLUE }];
    let reference = [Reference { label: "perfect (final)", y: 70.0, rgb: [0, 0, 0] }];
    let [png, svg] = [Format::Png, Format::Svg]
        .map(|f| band_chart(f, "Fig. 2(b)", "DQN updates", "return", &bands, &reference, 640, 400).unwrap());
    let img = decode(&png);
    assert_eq!((img.0, img.1), (640, 400));
    assert!(count_colour(&img, RED) > 100 && count_colour(&img, BLUE) > 100);
    let svg = String::from_utf8(svg).unwrap();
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
    let same = BandPanel { title: "Fig", x_label: "env steps", bands: &bands };
    let png = band_figure(Format::Png, "return", &[same, same], &[], 1200, 450).unwrap();
    assert!(decode(&png).2 == img.2, "band_figure draws what render_rgb does");
    let panels = [
        BandPanel { title: "vs env steps", x_label: "env steps", bands: &bands },
        BandPanel { title: "vs DQN updates", x_label: "DQN updates", bands: &bands },
    ];
    let svg = band_figure(Format::Svg, "return", &panels, &[], 1200, 450).unwrap();
    let svg = String::from_utf8(svg).unwrap();
    assert!(svg.contains("vs env steps") && svg.contains("vs DQN updates"));
    assert!(band_figure(Format::Png, "return", &panels, &[], 1, 450).is_err());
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
