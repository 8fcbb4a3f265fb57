//! RGB rendering in MiniGrid's style (SPEC §1 "Rendering"): frames, PNG and animated GIF.
//!
//! Every tile is drawn the way MiniGrid's `render_tile` draws it: grid lines along the top and left
//! edges, then the object as a stack of point-in-shape fills (`fill_coords`) tested at pixel centres
//! in tile-relative `[0, 1]` coordinates. We skip MiniGrid's 3× supersampling, so edges are hard and
//! every pixel holds an exact palette colour; that keeps frames few-coloured, which is what lets the
//! GIF writer use an exact palette instead of quantising.
//!
//! Agents are not stored in the grid (see [`crate::object`]), so they are passed in as [`Marker`]s and
//! drawn last, after the view highlight. MiniGrid highlights the agent's tile with the agent already on
//! it; drawing markers on top instead keeps each marker in its exact colour, so two agents stay
//! distinguishable in every frame.

use std::borrow::Cow;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::grid::{Grid, Pose};
use crate::object::{Color, DOOR_LOCKED, DOOR_OPEN, Kind};
use crate::view::{ViewScratch, view_to_world};

/// MiniGrid's tile size in pixels (`TILE_PIXELS`).
pub const TILE: u32 = 32;

const BLACK: [u8; 3] = [0, 0, 0];
const GRID_LINE: [u8; 3] = [100, 100, 100];
const LAVA: [u8; 3] = [255, 128, 0];
const AGENT: [u8; 3] = [255, 0, 0];
/// Gap between the frames of a PNG strip.
const STRIP_GAP: u32 = 4;

/// MiniGrid's `highlight_img` with alpha 0.3 towards white: `p + 0.3 * (255 - p)` in f64, then
/// truncated like numpy's `astype(uint8)` (so 0 becomes 76, not 77).
const HIGHLIGHT: [u8; 256] = {
    let mut lut = [0u8; 256];
    let mut p = 0;
    while p < 256 {
        lut[p] = (p as f64 + 0.3 * (255 - p) as f64) as u8;
        p += 1;
    }
    lut
};

/// An RGB8 image, row-major, 3 bytes a pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<u8>,
}

/// An agent to draw on top of the grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Marker {
    pub pose: Pose,
    pub color: [u8; 3],
}

/// How frames are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RenderOptions {
    /// Tile size in pixels (default [`TILE`], MiniGrid's 32).
    pub tile: u32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions { tile: TILE }
    }
}

/// Errors from writing frames to files.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The file could not be written.
    #[error("cannot write {}: {source} (check that the folder exists and is writable)", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The PNG encoder rejected the frame.
    #[error("PNG encoding failed: {0}")]
    Png(#[from] png::EncodingError),
    /// The GIF encoder rejected the frames.
    #[error("GIF encoding failed: {0}")]
    Gif(#[from] gif::EncodingError),
    /// Nothing to write.
    #[error("no frames to write; pass at least one frame")]
    NoFrames,
    /// A frame is empty or its pixel buffer does not match its size.
    #[error(
        "frame is {width}x{height} with {len} pixel bytes; it needs a non-zero size and width*height*3 bytes"
    )]
    BadFrame { width: u32, height: u32, len: usize },
    /// A GIF frame differs in size from the first one.
    #[error(
        "GIF frame {index} is {got_width}x{got_height} but frame 0 is {width}x{height}; all frames of a GIF must share one size"
    )]
    SizeMismatch { index: usize, width: u32, height: u32, got_width: u32, got_height: u32 },
    /// GIF sizes are 16-bit.
    #[error("frame is {width}x{height}; GIF frames can be at most 65535x65535 pixels")]
    TooLarge { width: u32, height: u32 },
}

impl Frame {
    /// A black frame.
    pub fn new(width: u32, height: u32) -> Frame {
        Frame { width, height, pixels: vec![0; width as usize * height as usize * 3] }
    }

    /// The colour at pixel (x, y). Panics outside the frame.
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        assert!(x < self.width && y < self.height, "pixel ({x}, {y}) outside {}x{}", self.width, self.height);
        let i = (y as usize * self.width as usize + x as usize) * 3;
        [self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]]
    }

    /// Encodes the frame as an 8-bit RGB PNG.
    pub fn encode_png(&self) -> Result<Vec<u8>, RenderError> {
        self.check()?;
        let mut out = Vec::new();
        let mut enc = png::Encoder::new(&mut out, self.width, self.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header()?;
        writer.write_image_data(&self.pixels)?;
        writer.finish()?;
        Ok(out)
    }

    /// Writes the frame to `path` as a PNG.
    pub fn save_png(&self, path: &Path) -> Result<(), RenderError> {
        write_file(path, &self.encode_png()?)
    }

    fn check(&self) -> Result<(), RenderError> {
        let want = self.width as usize * self.height as usize * 3;
        if self.width == 0 || self.height == 0 || self.pixels.len() != want {
            return Err(RenderError::BadFrame {
                width: self.width,
                height: self.height,
                len: self.pixels.len(),
            });
        }
        Ok(())
    }

    /// Paints the pixels of `tile` whose centres satisfy `inside` (MiniGrid's `fill_coords`).
    fn fill(&mut self, tile: Tile, inside: impl Fn(f64, f64) -> bool, color: [u8; 3]) {
        let n = tile.size as f64;
        for py in 0..tile.size {
            let yf = (py as f64 + 0.5) / n;
            let row = self.row_mut(tile, py);
            for (px, pixel) in row.chunks_exact_mut(3).enumerate() {
                if inside((px as f64 + 0.5) / n, yf) {
                    pixel.copy_from_slice(&color);
                }
            }
        }
    }

    /// Brightens every pixel of `tile` 30% towards white.
    fn highlight(&mut self, tile: Tile) {
        for py in 0..tile.size {
            for v in self.row_mut(tile, py) {
                *v = HIGHLIGHT[*v as usize];
            }
        }
    }

    /// Row `py` of `tile`, as bytes.
    fn row_mut(&mut self, tile: Tile, py: u32) -> &mut [u8] {
        let start = ((tile.y0 + py) as usize * self.width as usize + tile.x0 as usize) * 3;
        &mut self.pixels[start..start + tile.size as usize * 3]
    }
}

/// A tile's place in a frame: top-left pixel and side length.
#[derive(Clone, Copy)]
struct Tile {
    x0: u32,
    y0: u32,
    size: u32,
}

impl Tile {
    fn at(x: usize, y: usize, size: u32) -> Tile {
        Tile { x0: x as u32 * size, y0: y as u32 * size, size }
    }
}

/// Draws the grid, brightens the cells in `highlight` (world (x, y) cells; cells outside the grid
/// are ignored and repeats count once), then draws the markers (in order) as triangles.
pub fn render(grid: &Grid, markers: &[Marker], highlight: &[(i32, i32)], opts: &RenderOptions) -> Frame {
    let (w, h, t) = (grid.width(), grid.height(), opts.tile);
    let mut frame = Frame::new(w as u32 * t, h as u32 * t);
    for y in 0..h {
        for x in 0..w {
            let tile = Tile::at(x, y, t);
            grid_lines(&mut frame, tile);
            if let Some(o) = grid.get(x as i32, y as i32) {
                draw_object(&mut frame, tile, o.kind, o.color, o.state);
            }
        }
    }
    let mut lit = vec![false; w * h];
    for &(x, y) in highlight {
        if grid.contains(x, y) {
            let (x, y) = (x as usize, y as usize);
            if !std::mem::replace(&mut lit[y * w + x], true) {
                frame.highlight(Tile::at(x, y, t));
            }
        }
    }
    for m in markers {
        if grid.contains(m.pose.x, m.pose.y) {
            let tile = Tile::at(m.pose.x as usize, m.pose.y as usize, t);
            frame.fill(tile, agent_triangle(m.pose.dir), m.color);
        }
    }
    frame
}

/// World cells that an agent at `pose` with view size `vs` sees, given the visibility mask in
/// `scratch` after [`crate::view::gen_view`]. Cells with a negative coordinate are skipped; cells
/// past the grid's far edges cannot be told apart without the grid, and [`render`] ignores them.
pub fn view_cells(pose: Pose, vs: usize, scratch: &ViewScratch) -> Vec<(i32, i32)> {
    assert_eq!(vs, scratch.size(), "view size {vs} does not match the scratch's {}", scratch.size());
    let mut cells = Vec::with_capacity(vs * vs);
    for vx in 0..vs {
        for vy in 0..vs {
            if scratch.visible(vx, vy) {
                let (x, y) = view_to_world(pose, vs, vx as i32, vy as i32);
                if x >= 0 && y >= 0 {
                    cells.push((x, y));
                }
            }
        }
    }
    cells
}

/// Renders an egocentric observation (`[vx][vy][c]` bytes as produced by
/// [`crate::view::gen_view`], `vs × vs × 3`) as a picture: each view cell is drawn from its
/// (kind, colour, state) encoding, with unseen cells (and unknown ids) left black; an `agent` cell
/// is a triangle in its colour pointing along its state. The observing agent is drawn last as a red
/// triangle at (vs/2, vs − 1) pointing up.
pub fn render_observation(image: &[u8], vs: usize, opts: &RenderOptions) -> Frame {
    render_observation_by(image, vs, AGENT, opts)
}

/// [`render_observation`] with the observing agent drawn in `observer` (e.g. the leader's colour
/// for its privileged view).
pub fn render_observation_by(image: &[u8], vs: usize, observer: [u8; 3], opts: &RenderOptions) -> Frame {
    assert_eq!(image.len(), vs * vs * 3, "observation must hold {vs}x{vs}x3 bytes");
    let t = opts.tile;
    let mut frame = Frame::new(vs as u32 * t, vs as u32 * t);
    for vx in 0..vs {
        for vy in 0..vs {
            let code = &image[(vx * vs + vy) * 3..][..3];
            let (Some(kind), Some(color)) = (Kind::from_id(code[0]), Color::from_id(code[1])) else {
                continue;
            };
            if kind == Kind::Unseen {
                continue;
            }
            let tile = Tile::at(vx, vy, t);
            grid_lines(&mut frame, tile);
            draw_object(&mut frame, tile, kind, color, code[2]);
        }
    }
    frame.fill(Tile::at(vs / 2, vs - 1, t), agent_triangle(3), observer);
    frame
}

/// Concatenates frames left to right with a `gap`-pixel black separator; shorter frames are padded
/// with black at the bottom. No frames give a 0×0 frame.
pub fn hstack(frames: &[Frame], gap: u32) -> Frame {
    let height = frames.iter().map(|f| f.height).max().unwrap_or(0);
    let width = frames.iter().map(|f| f.width).sum::<u32>() + gap * (frames.len() as u32).saturating_sub(1);
    let mut out = Frame::new(width, height);
    let mut x0 = 0usize;
    for f in frames {
        let row = f.width as usize * 3;
        for y in 0..f.height as usize {
            let dst = (y * width as usize + x0) * 3;
            out.pixels[dst..dst + row].copy_from_slice(&f.pixels[y * row..(y + 1) * row]);
        }
        x0 += (f.width + gap) as usize;
    }
    out
}

/// Encodes an animated GIF (`delay_cs` centiseconds a frame, looping forever). Frames with at most
/// 256 distinct colours get an exact palette; others are quantised with NeuQuant.
pub fn encode_gif(frames: &[Frame], delay_cs: u16) -> Result<Vec<u8>, RenderError> {
    let first = frames.first().ok_or(RenderError::NoFrames)?;
    let (width, height) = (first.width, first.height);
    let (Ok(w), Ok(h)) = (u16::try_from(width), u16::try_from(height)) else {
        return Err(RenderError::TooLarge { width, height });
    };
    let mut out = Vec::new();
    let mut enc = gif::Encoder::new(&mut out, w, h, &[])?;
    enc.set_repeat(gif::Repeat::Infinite)?;
    let mut exact = ExactPalette::default();
    for (index, f) in frames.iter().enumerate() {
        f.check()?;
        if (f.width, f.height) != (width, height) {
            return Err(RenderError::SizeMismatch {
                index,
                width,
                height,
                got_width: f.width,
                got_height: f.height,
            });
        }
        let mut frame = if exact.index(&f.pixels) {
            gif::Frame {
                width: w,
                height: h,
                palette: Some(exact.palette.clone()),
                buffer: Cow::Borrowed(&exact.indices),
                ..gif::Frame::default()
            }
        } else {
            gif::Frame::from_rgb_speed(w, h, &f.pixels, 10)
        };
        frame.delay = delay_cs;
        enc.write_frame(&frame)?;
    }
    drop(enc);
    Ok(out)
}

/// Writes an animated GIF to `path` (see [`encode_gif`]).
pub fn save_gif(frames: &[Frame], delay_cs: u16, path: &Path) -> Result<(), RenderError> {
    write_file(path, &encode_gif(frames, delay_cs)?)
}

/// A PNG strip: frames side by side ([`hstack`] with a 4 px gap) saved as one PNG.
pub fn save_png_strip(frames: &[Frame], path: &Path) -> Result<(), RenderError> {
    if frames.is_empty() {
        return Err(RenderError::NoFrames);
    }
    hstack(frames, STRIP_GAP).save_png(path)
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), RenderError> {
    std::fs::write(path, bytes).map_err(|source| RenderError::Io { path: path.to_owned(), source })
}

/// Palette and index buffers reused across the frames of one GIF.
#[derive(Default)]
struct ExactPalette {
    lookup: HashMap<[u8; 3], u8>,
    palette: Vec<u8>,
    indices: Vec<u8>,
}

impl ExactPalette {
    /// Indexes `pixels` (RGB8); false when they hold more than 256 colours.
    fn index(&mut self, pixels: &[u8]) -> bool {
        self.lookup.clear();
        self.palette.clear();
        self.indices.clear();
        // Frames are mostly runs of one colour; skip the hash for repeats.
        let mut last: Option<([u8; 3], u8)> = None;
        for px in pixels.chunks_exact(3) {
            let rgb = [px[0], px[1], px[2]];
            let i = match last {
                Some((c, i)) if c == rgb => i,
                _ => match self.lookup.get(&rgb) {
                    Some(&i) => i,
                    None if self.lookup.len() == 256 => return false,
                    None => {
                        let i = self.lookup.len() as u8;
                        self.lookup.insert(rgb, i);
                        self.palette.extend_from_slice(&rgb);
                        i
                    }
                },
            };
            last = Some((rgb, i));
            self.indices.push(i);
        }
        true
    }
}

// --- MiniGrid's shapes (`minigrid.utils.rendering`) and object drawings (`WorldObj.render`) ---

fn grid_lines(frame: &mut Frame, tile: Tile) {
    frame.fill(tile, rect(0.0, 0.031, 0.0, 1.0), GRID_LINE);
    frame.fill(tile, rect(0.0, 1.0, 0.0, 0.031), GRID_LINE);
}

/// Draws one object over the tile's grid lines.
fn draw_object(frame: &mut Frame, tile: Tile, kind: Kind, color: Color, state: u8) {
    let c = color.rgb();
    match kind {
        Kind::Unseen | Kind::Empty => {}
        Kind::Wall | Kind::Goal => frame.fill(tile, rect(0.0, 1.0, 0.0, 1.0), c),
        Kind::Floor => frame.fill(tile, rect(0.031, 1.0, 0.031, 1.0), c.map(|v| v / 2)),
        Kind::Lava => {
            frame.fill(tile, rect(0.0, 1.0, 0.0, 1.0), LAVA);
            for i in 0..3 {
                let (lo, hi) = (0.3 + 0.2 * i as f64, 0.4 + 0.2 * i as f64);
                frame.fill(tile, line(0.1, lo, 0.3, hi, 0.03), BLACK);
                frame.fill(tile, line(0.3, hi, 0.5, lo, 0.03), BLACK);
                frame.fill(tile, line(0.5, lo, 0.7, hi, 0.03), BLACK);
                frame.fill(tile, line(0.7, hi, 0.9, lo, 0.03), BLACK);
            }
        }
        Kind::Door if state == DOOR_OPEN => {
            frame.fill(tile, rect(0.88, 1.0, 0.0, 1.0), c);
            frame.fill(tile, rect(0.92, 0.96, 0.04, 0.96), BLACK);
        }
        Kind::Door if state == DOOR_LOCKED => {
            frame.fill(tile, rect(0.0, 1.0, 0.0, 1.0), c);
            // numpy's `0.45 * c` cast back to uint8 truncates
            frame.fill(tile, rect(0.06, 0.94, 0.06, 0.94), c.map(|v| (0.45 * v as f64) as u8));
            frame.fill(tile, rect(0.52, 0.75, 0.50, 0.56), c);
        }
        Kind::Door => {
            frame.fill(tile, rect(0.0, 1.0, 0.0, 1.0), c);
            frame.fill(tile, rect(0.04, 0.96, 0.04, 0.96), BLACK);
            frame.fill(tile, rect(0.08, 0.92, 0.08, 0.92), c);
            frame.fill(tile, rect(0.12, 0.88, 0.12, 0.88), BLACK);
            frame.fill(tile, circle(0.75, 0.5, 0.08), c);
        }
        Kind::Key => {
            frame.fill(tile, rect(0.50, 0.63, 0.31, 0.88), c);
            frame.fill(tile, rect(0.38, 0.50, 0.59, 0.66), c);
            frame.fill(tile, rect(0.38, 0.50, 0.81, 0.88), c);
            frame.fill(tile, circle(0.56, 0.28, 0.19), c);
            frame.fill(tile, circle(0.56, 0.28, 0.064), BLACK);
        }
        Kind::Ball => frame.fill(tile, circle(0.5, 0.5, 0.31), c),
        Kind::Box => {
            frame.fill(tile, rect(0.12, 0.88, 0.12, 0.88), c);
            frame.fill(tile, rect(0.18, 0.82, 0.18, 0.82), BLACK);
            frame.fill(tile, rect(0.16, 0.84, 0.47, 0.53), c);
        }
        Kind::Agent => frame.fill(tile, agent_triangle(state), c),
    }
}

fn rect(xmin: f64, xmax: f64, ymin: f64, ymax: f64) -> impl Fn(f64, f64) -> bool {
    move |x, y| xmin <= x && x <= xmax && ymin <= y && y <= ymax
}

fn circle(cx: f64, cy: f64, r: f64) -> impl Fn(f64, f64) -> bool {
    move |x, y| (x - cx) * (x - cx) + (y - cy) * (y - cy) <= r * r
}

/// Points within `r` of the segment (x0, y0)–(x1, y1).
fn line(x0: f64, y0: f64, x1: f64, y1: f64, r: f64) -> impl Fn(f64, f64) -> bool {
    let dist = (x1 - x0).hypot(y1 - y0);
    let (dx, dy) = ((x1 - x0) / dist, (y1 - y0) / dist);
    move |x, y| {
        let a = ((x - x0) * dx + (y - y0) * dy).clamp(0.0, dist);
        (x - (x0 + a * dx)).hypot(y - (y0 + a * dy)) <= r
    }
}

/// MiniGrid's barycentric test (`u >= 0 && v >= 0 && u + v < 1`).
fn triangle(a: (f64, f64), b: (f64, f64), c: (f64, f64)) -> impl Fn(f64, f64) -> bool {
    let v0 = (c.0 - a.0, c.1 - a.1);
    let v1 = (b.0 - a.0, b.1 - a.1);
    let dot = |p: (f64, f64), q: (f64, f64)| p.0 * q.0 + p.1 * q.1;
    let (d00, d01, d11) = (dot(v0, v0), dot(v0, v1), dot(v1, v1));
    let inv = 1.0 / (d00 * d11 - d01 * d01);
    move |x, y| {
        let v2 = (x - a.0, y - a.1);
        let (d02, d12) = (dot(v0, v2), dot(v1, v2));
        let u = (d11 * d02 - d01 * d12) * inv;
        let v = (d00 * d12 - d01 * d02) * inv;
        u >= 0.0 && v >= 0.0 && u + v < 1.0
    }
}

/// The agent triangle pointing along `dir`: MiniGrid's right-pointing triangle turned `dir` quarter
/// turns clockwise about the tile centre. Like `rotate_fn`, it turns the sample point by −θ and tests
/// the unturned triangle, with exact quarter-turn cosines and sines.
fn agent_triangle(dir: u8) -> impl Fn(f64, f64) -> bool {
    let (cos, sin) = [(1.0, 0.0), (0.0, -1.0), (-1.0, 0.0), (0.0, 1.0)][(dir & 3) as usize];
    let tri = triangle((0.12, 0.19), (0.87, 0.50), (0.12, 0.81));
    move |x, y| {
        let (x, y) = (x - 0.5, y - 0.5);
        tri(0.5 + x * cos - y * sin, 0.5 + y * cos + x * sin)
    }
}

/// A person-following state as one picture: the map with the follower (red) and the leader
/// (purple), the follower's view brightened; then the follower's `ego_image` and the privileged
/// `leader_image` as the follower's model would see them.
pub fn render_person_following(env: &crate::task::PersonFollowing, opts: &RenderOptions) -> Frame {
    let vs = env.config().view_size;
    let markers = [
        Marker { pose: env.leader(), color: Color::Purple.rgb() },
        Marker { pose: env.follower(), color: Color::Red.rgb() },
    ];
    let grid = env.grid();
    let seen: Vec<(i32, i32)> = view_cells(env.follower(), vs, env.ego_scratch())
        .into_iter()
        .filter(|&(x, y)| grid.contains(x, y))
        .collect();
    let world = render(grid, &markers, &seen, opts);
    let ego = render_observation(env.ego_image(), vs, opts);
    let leader = render_observation(env.leader_image(), vs, opts);
    hstack(&[world, ego, leader], opts.tile / 2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::dir_vec;
    use crate::object::{DOOR_CLOSED, Object};
    use crate::view::gen_view;
    use std::io::Cursor;

    /// Decodes a PNG with the `png` crate.
    fn decode_png(bytes: &[u8]) -> Frame {
        let mut reader = png::Decoder::new(Cursor::new(bytes)).read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.color_type, info.bit_depth), (png::ColorType::Rgb, png::BitDepth::Eight));
        buf.truncate(info.buffer_size());
        Frame { width: info.width, height: info.height, pixels: buf }
    }

    const RED: [u8; 3] = [255, 0, 0];
    const OPTS: RenderOptions = RenderOptions { tile: TILE };

    fn room(w: usize, h: usize) -> Grid {
        let mut g = Grid::new(w, h);
        g.wall_border();
        g
    }

    /// Pixel at tile-relative (fx, fy) of tile (tx, ty).
    fn at(f: &Frame, t: u32, tx: u32, ty: u32, fx: f64, fy: f64) -> [u8; 3] {
        let p = |c: u32, fc: f64| c * t + ((fc * t as f64) as u32).min(t - 1);
        f.pixel(p(tx, fx), p(ty, fy))
    }

    #[test]
    fn frame_size_is_cells_times_tile() {
        let g = Grid::new(7, 5);
        for tile in [8, 32] {
            let f = render(&g, &[], &[], &RenderOptions { tile });
            assert_eq!((f.width, f.height), (7 * tile, 5 * tile));
            assert_eq!(f.pixels.len(), (7 * 5 * tile * tile * 3) as usize);
        }
        assert_eq!(RenderOptions::default().tile, 32);
    }

    #[test]
    fn wall_is_grey_goal_is_green_empty_has_grid_lines() {
        let mut g = room(5, 5);
        g.set(2, 2, Some(Object::of(Kind::Goal)));
        let f = render(&g, &[], &[], &OPTS);
        assert_eq!(at(&f, TILE, 0, 0, 0.5, 0.5), [100, 100, 100]);
        assert_eq!(at(&f, TILE, 2, 2, 0.5, 0.5), [0, 255, 0]);
        // empty tile: black inside, grey top-left lines
        assert_eq!(at(&f, TILE, 1, 1, 0.5, 0.5), [0, 0, 0]);
        assert_eq!(f.pixel(TILE, TILE + 16), [100, 100, 100]);
        assert_eq!(f.pixel(TILE + 16, TILE), [100, 100, 100]);
    }

    #[test]
    fn highlight_rounds_down_like_numpy() {
        let g = room(4, 4);
        let f = render(&g, &[], &[(1, 1), (1, 1), (-1, 0), (9, 9)], &OPTS);
        // 0 + 0.3 * 255 = 76.5, truncated; a repeated cell is brightened once
        assert_eq!(at(&f, TILE, 1, 1, 0.5, 0.5), [76, 76, 76]);
        // grid line 100 + 0.3 * 155 = 146.5 -> 146
        assert_eq!(f.pixel(TILE, TILE + 16), [146, 146, 146]);
        assert_eq!(at(&f, TILE, 2, 1, 0.5, 0.5), [0, 0, 0]);
        assert_eq!(HIGHLIGHT[255], 255);
    }

    #[test]
    fn agent_triangle_points_along_its_direction() {
        let g = Grid::new(3, 3);
        let mut masks = Vec::new();
        for dir in 0..4u8 {
            let m = Marker { pose: Pose::new(1, 1, dir), color: RED };
            // the marker is drawn after the highlight, so it stays pure red
            let f = render(&g, &[m], &[(1, 1)], &OPTS);
            let (dx, dy) = dir_vec(dir);
            let (rx, ry) = (-dy as f64, dx as f64);
            let (dx, dy) = (dx as f64, dy as f64);
            let sample = |fwd: f64, side: f64| {
                at(&f, TILE, 1, 1, 0.5 + fwd * dx + side * rx, 0.5 + fwd * dy + side * ry)
            };
            assert_eq!(sample(0.3, 0.0), RED, "tip, dir {dir}");
            assert_ne!(sample(0.3, 0.2), RED, "tip is narrow, dir {dir}");
            assert_ne!(sample(0.3, -0.2), RED, "tip is narrow, dir {dir}");
            assert_eq!(sample(-0.3, 0.2), RED, "base is wide, dir {dir}");
            assert_eq!(sample(-0.3, -0.2), RED, "base is wide, dir {dir}");
            assert_ne!(sample(-0.45, 0.0), RED, "nothing behind the base, dir {dir}");
            let mask: Vec<bool> =
                (0..TILE * TILE).map(|i| f.pixel(TILE + i % TILE, TILE + i / TILE) == RED).collect();
            masks.push(mask);
        }
        // each direction is the previous one turned a quarter clockwise, pixel for pixel
        let n = TILE as usize;
        for dir in 1..4 {
            for y in 0..n {
                for x in 0..n {
                    // clockwise (image coords): (x, y) -> (n-1-y, x)
                    assert_eq!(masks[dir - 1][y * n + x], masks[dir][x * n + (n - 1 - y)]);
                }
            }
        }
    }

    #[test]
    fn tip_pixel_is_red_for_dir_0() {
        let g = Grid::new(1, 1);
        let f = render(&g, &[Marker { pose: Pose::new(0, 0, 0), color: RED }], &[], &OPTS);
        let tip = (0..TILE)
            .flat_map(|y| (0..TILE).map(move |x| (x, y)))
            .filter(|&(x, y)| f.pixel(x, y) == RED)
            .max_by_key(|&(x, _)| x)
            .unwrap();
        assert!(tip.0 as f64 >= 0.8 * TILE as f64, "tip at {tip:?}");
        assert!((tip.1 as i32 - TILE as i32 / 2).abs() <= 1, "tip at {tip:?}");
    }

    /// A frame with every object kind and door state, in several colours.
    fn showcase() -> Frame {
        let mut g = room(8, 4);
        let objs = [
            Object::of(Kind::Floor),
            Object::of(Kind::Lava),
            Object::door(Color::Yellow, DOOR_OPEN),
            Object::door(Color::Purple, DOOR_CLOSED),
            Object::door(Color::Red, DOOR_LOCKED),
            Object::new(Kind::Key, Color::Green),
            Object::of(Kind::Ball),
            Object::new(Kind::Box, Color::Purple),
            Object::of(Kind::Goal),
        ];
        for (i, o) in objs.into_iter().enumerate() {
            g.set(1 + (i % 6) as i32, 1 + (i / 6) as i32, Some(o));
        }
        let m = Marker { pose: Pose::new(4, 2, 1), color: RED };
        render(&g, &[m], &[(3, 1), (4, 2)], &RenderOptions { tile: 16 })
    }

    #[test]
    fn png_round_trip_is_exact() {
        let f = showcase();
        assert_eq!(decode_png(&f.encode_png().unwrap()), f);
    }

    #[test]
    fn gif_round_trip_is_exact_for_few_colours() {
        let a = showcase();
        let mut b = a.clone();
        b.pixels[..48].fill(255);
        let bytes = encode_gif(&[a.clone(), b.clone()], 7).unwrap();
        let mut opts = gif::DecodeOptions::new();
        opts.set_color_output(gif::ColorOutput::RGBA);
        let mut dec = opts.read_info(Cursor::new(bytes)).unwrap();
        assert_eq!(dec.repeat(), gif::Repeat::Infinite);
        for want in [&a, &b] {
            let got = dec.read_next_frame().unwrap().unwrap();
            assert_eq!(got.delay, 7);
            assert_eq!((got.width as u32, got.height as u32), (want.width, want.height));
            let rgb: Vec<u8> = got.buffer.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect();
            assert!(rgb == want.pixels, "decoded GIF frame differs");
        }
        assert!(dec.read_next_frame().unwrap().is_none());
    }

    #[test]
    fn gif_quantises_many_colours() {
        let mut f = Frame::new(32, 32);
        for (i, p) in f.pixels.chunks_exact_mut(3).enumerate() {
            p.copy_from_slice(&[(i % 256) as u8, (i / 4) as u8, 7]);
        }
        assert!(!ExactPalette::default().index(&f.pixels));
        assert!(encode_gif(&[f], 10).is_ok());
    }

    #[test]
    fn errors_name_the_problem() {
        assert!(matches!(encode_gif(&[], 10), Err(RenderError::NoFrames)));
        assert!(matches!(save_png_strip(&[], Path::new("x.png")), Err(RenderError::NoFrames)));
        let mismatch = encode_gif(&[Frame::new(2, 2), Frame::new(3, 2)], 10);
        assert!(matches!(mismatch, Err(RenderError::SizeMismatch { index: 1, .. })));
        assert!(matches!(Frame::new(0, 3).encode_png(), Err(RenderError::BadFrame { .. })));
        let path = Path::new("/nonexistent-dir-for-render-test/out.png");
        let err = Frame::new(2, 2).save_png(path).unwrap_err();
        assert!(err.to_string().contains("/nonexistent-dir-for-render-test/out.png"), "{err}");
    }

    #[test]
    fn hstack_pads_and_separates() {
        let mut a = Frame::new(2, 1);
        a.pixels.fill(9);
        let mut b = Frame::new(1, 2);
        b.pixels.fill(5);
        let s = hstack(&[a, b], 3);
        assert_eq!((s.width, s.height), (6, 2));
        assert_eq!(s.pixel(1, 0), [9; 3]);
        assert_eq!(s.pixel(1, 1), [0; 3]);
        assert_eq!(s.pixel(3, 0), [0; 3]);
        assert_eq!(s.pixel(5, 1), [5; 3]);
        assert_eq!(hstack(&[], 4), Frame::new(0, 0));
    }

    #[test]
    fn unseen_observation_is_black_but_the_agent() {
        let vs = 7;
        let f = render_observation(&vec![0; vs * vs * 3], vs, &OPTS);
        assert_eq!((f.width, f.height), (7 * TILE, 7 * TILE));
        let agent = (vs as u32 / 2, vs as u32 - 1);
        let mut red = 0;
        for y in 0..f.height {
            for x in 0..f.width {
                let p = f.pixel(x, y);
                if (x / TILE, y / TILE) == agent && p == RED {
                    red += 1;
                } else {
                    assert_eq!(p, [0; 3], "pixel ({x}, {y})");
                }
            }
        }
        assert!(red > 0);
        // pointing up: tip above the centre, nothing below the base
        assert_eq!(at(&f, TILE, agent.0, agent.1, 0.5, 0.2), RED);
        assert_ne!(at(&f, TILE, agent.0, agent.1, 0.5, 0.95), RED);
        let purple = Color::Purple.rgb();
        let g = render_observation_by(&vec![0; vs * vs * 3], vs, purple, &OPTS);
        assert_eq!(at(&g, TILE, agent.0, agent.1, 0.5, 0.2), purple);
    }

    #[test]
    fn observation_tiles_match_world_tiles() {
        let mut g = room(9, 9);
        g.set(5, 3, Some(Object::new(Kind::Key, Color::Yellow)));
        g.set(6, 5, Some(Object::door(Color::Blue, DOOR_CLOSED)));
        g.set(3, 6, Some(Object::of(Kind::Lava)));
        let (vs, t) = (5, 8);
        let pose = Pose::new(4, 4, 0);
        let mut scratch = ViewScratch::new(vs);
        let mut img = vec![0; vs * vs * 3];
        gen_view(&g, pose, false, None, &mut scratch, &mut img);
        let opts = RenderOptions { tile: t };
        let obs = render_observation(&img, vs, &opts);
        let world = render(&g, &[], &[], &opts);
        let cells = view_cells(pose, vs, &scratch);
        assert!(cells.contains(&(5, 3)));
        for vx in 0..vs {
            for vy in 0..vs - 1 {
                let (x, y) = view_to_world(pose, vs, vx as i32, vy as i32);
                for py in 0..t {
                    for px in 0..t {
                        let o = obs.pixel(vx as u32 * t + px, vy as u32 * t + py);
                        if scratch.visible(vx, vy) {
                            assert_eq!(o, world.pixel(x as u32 * t + px, y as u32 * t + py));
                        } else {
                            assert_eq!(o, [0; 3]);
                        }
                    }
                }
            }
        }
    }
}
