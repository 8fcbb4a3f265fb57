//! Fig. 2(a)'s layout: the MiniGrid-style frames of `gridworld::render` for the map and the
//! views, plotters for the heat maps, the plan and the text, in one PNG.

use std::path::Path;

use anyhow::Context;
use charts::INK;
use gridworld::grid::Pose;
use gridworld::object::{Color as CellColor, Kind};
use gridworld::render::{self, Frame, Marker, RenderOptions};
use gridworld::task::plan::{FORWARD, LEFT, RIGHT, STAY};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use proto::Condition;

use super::{Scene, action_name};

/// Where the follower's plan takes it on the map: the cells it passes, starting at its own.
fn plan_cells(start: Pose, plan: &[u8]) -> Vec<(i32, i32)> {
    let mut pose = start;
    let mut cells = vec![(pose.x, pose.y)];
    for &a in plan {
        pose = match a {
            LEFT => pose.left(),
            RIGHT => pose.right(),
            FORWARD => {
                let (x, y) = pose.front();
                cells.push((x, y));
                Pose { x, y, ..pose }
            }
            _ => pose,
        };
    }
    cells
}

/// Pixels per map and view tile.
const TILE: u32 = 32;
/// Heat-map cell sides: b_0 and the b̂_t row.
const CELL: u32 = 20;
const SMALL_CELL: u32 = 14;
const MARGIN: i32 = 28;
const GAP: i32 = 44;
/// Room for a panel's caption above it.
const CAPTION: i32 = 40;
const MUTED: RGBColor = RGBColor(110, 110, 110);
/// The plan's path on the map.
const PATH: RGBColor = RGBColor(255, 150, 0);
/// The picture's size in pixels.
pub const WIDTH: u32 = 1440;
pub const HEIGHT: u32 = 640;

/// Draws `scene` as one `WIDTH`×`HEIGHT` RGB PNG at `path` (replaced atomically) and returns
/// its size: the global state | the follower's view | b_0 | the planned actions | decoded b̂_n |
/// the true leader view on top, b̂_1..b̂_n and the target b_n below, the numbers at the bottom.
pub fn draw(scene: &Scene, path: &Path) -> anyhow::Result<(u32, u32)> {
    let mut frame = Frame::new(WIDTH, HEIGHT);
    {
        let root = BitMapBackend::with_buffer(&mut frame.pixels, (WIDTH, HEIGHT)).into_drawing_area();
        Canvas { root: &root, font: charts::text_family() }
            .scene(scene)
            .map_err(|e| anyhow::anyhow!("drawing Fig. 2(a): {e}"))?;
        root.present().map_err(|e| anyhow::anyhow!("drawing Fig. 2(a): {e}"))?;
    }
    let png = frame.encode_png().context("encoding Fig. 2(a)")?;
    fsio::write_atomic(path, &png).with_context(|| format!("writing {}", path.display()))?;
    Ok((WIDTH, HEIGHT))
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// A drawing area and the font its text uses (`None`: the picture has no text).
struct Canvas<'a, DB: DrawingBackend> {
    root: &'a DrawingArea<DB, Shift>,
    font: Option<&'static str>,
}

impl<DB: DrawingBackend> Canvas<'_, DB> {
    fn scene(&self, s: &Scene) -> DrawResult<DB> {
        self.root.fill(&WHITE)?;
        let opts = RenderOptions { tile: TILE };
        let env = &s.env;
        let vs = env.config().view_size;
        let estimate = match s.condition {
            Condition::Sb => "b̂ₙ = Φ_SB(b₀, x̂, a₀…aₙ₋₁, Ṫ)",
            _ => "b̂ₙ = b₀ · K₀ ⋯ Kₙ₋₁, the reference rollout",
        };
        self.text(
            &format!(
                "Fig. 2(a): one perspective shift, condition {} (seed {}, step {}): {estimate}",
                s.condition, s.seed, s.step
            ),
            (MARGIN, 12),
            22,
            &INK,
        )?;
        let top = 50 + CAPTION;
        let mut x = MARGIN;

        // the global state, the follower's view lit, and the plan's path
        let grid = env.grid();
        let markers = [
            Marker { pose: env.leader(), color: CellColor::Purple.rgb() },
            Marker { pose: env.follower(), color: CellColor::Red.rgb() },
        ];
        let seen: Vec<(i32, i32)> = render::view_cells(env.follower(), vs, env.ego_scratch());
        let world = render::render(grid, &markers, &seen, &opts);
        self.caption("global state", "follower red, leader purple, plan orange", (x, top))?;
        self.frame(&world, (x, top))?;
        let centre = |(cx, cy): (i32, i32)| {
            (x + cx * TILE as i32 + TILE as i32 / 2, top + cy * TILE as i32 + TILE as i32 / 2)
        };
        let cells: Vec<(i32, i32)> = plan_cells(env.follower(), env.plan()).into_iter().map(centre).collect();
        self.root.draw(&PathElement::new(cells.clone(), PATH.mix(0.85).stroke_width(3)))?;
        if let Some((&end, passed)) = cells[1..].split_last() {
            for &c in passed {
                self.root.draw(&Circle::new(c, 3, PATH.filled()))?;
            }
            self.root.draw(&Circle::new(end, TILE as i32 / 2 - 2, PATH.stroke_width(2)))?;
        }
        x += world.width as i32 + GAP;

        // the follower's view, leader removed, with its estimate x̂ of the leader's pose
        let mut ego = env.ego_image().to_vec();
        let est = env.leader_estimate();
        let (vx, vy) = (i32::from(est.vx), i32::from(est.vy));
        if est.known && (0..vs as i32).contains(&vx) && (0..vs as i32).contains(&vy) {
            let i = (vx as usize * vs + vy as usize) * 3;
            ego[i..i + 3].copy_from_slice(&[
                Kind::Agent as u8,
                CellColor::Purple as u8,
                (3 + est.heading) & 3,
            ]);
        }
        let view = render::render_observation(&ego, vs, &opts);
        let seen_how = if est.visible { "seen now" } else { "last seen" };
        self.caption("follower's view o", &format!("leader removed; x̂ ({seen_how}) purple"), (x, top))?;
        self.frame(&view, (x, top))?;
        x += view.width as i32 + GAP;

        // b_0
        self.caption("b₀ = q(s | o)", &format!("{} factors (rows) × {} classes", s.n, s.k), (x + 18, top))?;
        let w = self.heat_map(&s.b0, s.n, s.k, CELL, (x + 18, top), true)?;
        x += 18 + w + 10;
        self.colour_bar((x, top), s.n as u32 * CELL)?;
        x += 40 + GAP / 2;

        // the planned actions
        let (len, reached) = env.plan_info();
        let how = if reached { "reaches x̂" } else { "does not reach x̂" };
        self.caption("planned actions a₀…aₙ₋₁", &format!("local planner, {len} moves, {how}"), (x, top))?;
        for (t, &a) in env.plan().iter().enumerate() {
            let (arrow, name) = action_name(a);
            let colour = if t < len { &INK } else { &MUTED };
            self.text(
                &format!("a{}  {arrow}  {name}", subscript(t)),
                (x + 8, top + 4 + 24 * t as i32),
                18,
                colour,
            )?;
        }
        x += 200;

        // decoded b̂_n beside the true leader view
        let decoded: Vec<u8> = s.decoded.iter().flat_map(|&id| cell_code(id)).collect();
        let decoded = render::render_observation_by(&decoded, vs, CellColor::Purple.rgb(), &opts);
        let numbers = s.numbers();
        let acc = format!("{:.0} % of cells right", 100.0 * numbers.decoded_cell_accuracy);
        self.caption("decoded b̂ₙ: p(o | b̂ₙ)", &acc, (x, top))?;
        self.frame(&decoded, (x, top))?;
        x += decoded.width as i32 + GAP / 2;
        let truth = render::render_observation_by(env.leader_image(), vs, CellColor::Purple.rgb(), &opts);
        self.caption("true leader view", "privileged, follower removed", (x, top))?;
        self.frame(&truth, (x, top))?;

        // b̂_t over t, and the target
        let row = top + world.height as i32 + 30;
        let what = match s.condition {
            Condition::Sb => "b̂ₜ = b̂ₜ₋₁ · T̄ₜ, the Doob-tilted kernels of Φ_SB",
            _ => "bₜ = bₜ₋₁ · Kₜ, the reference rollout over Ṫ",
        };
        self.text(&format!("the shift over the plan: {what}"), (MARGIN, row), 18, &INK)?;
        let small = s.k as u32 * SMALL_CELL;
        let mut x = MARGIN;
        let maps = row + 28 + 20;
        for (t, b) in s.path.iter().enumerate() {
            let (arrow, _) = action_name(env.plan().get(t).copied().unwrap_or(STAY));
            self.text(&format!("t = {}  (a{} {arrow})", t + 1, subscript(t)), (x, maps - 20), 14, &INK)?;
            self.heat_map(b, s.n, s.k, SMALL_CELL, (x, maps), false)?;
            x += small as i32 + 26;
        }
        x += 18;
        let agree = format!("argmax agrees on {}/{} factors", numbers.factors_agreeing, s.n);
        self.text("target bₙ = q(s | leader view)", (x, maps - 20), 14, &INK)?;
        self.heat_map(&s.target, s.n, s.k, SMALL_CELL, (x, maps), false)?;
        self.text(&agree, (x, maps + s.n as i32 * SMALL_CELL as i32 + 6), 14, &MUTED)?;

        // the numbers
        let gate = s.gate.as_ref().map_or(String::new(), |g| {
            let g: Vec<String> = g.iter().map(|v| format!("{v:.2}")).collect();
            format!("; tilt gate per factor [{}]", g.join(", "))
        });
        let line = format!(
            "KL(bₙ ‖ b̂ₙ) = {:.3} (mean over factors); argmax b̂ₙ = argmax bₙ on {}/{} factors; decoded view {:.0} % cells right{gate}",
            numbers.kl_target_estimate,
            numbers.factors_agreeing,
            s.n,
            100.0 * numbers.decoded_cell_accuracy
        );
        self.text(&line, (MARGIN, HEIGHT as i32 - 34), 15, &MUTED)
    }

    /// `s` with its top-left corner at `pos`, in `size` px; nothing without a font.
    ///
    /// plotters places glyph after glyph by their advances, so a combining accent (the hat of b̂,
    /// the bar of T̄) would land beside its letter: the letters are drawn first, then each accent's
    /// spacing form centred over the letter before it.
    fn text(&self, s: &str, (x, y): (i32, i32), size: u32, colour: &RGBColor) -> DrawResult<DB> {
        let Some(family) = self.font else { return Ok(()) };
        let style = (family, size).into_font().color(colour);
        let mut plain = String::with_capacity(s.len());
        let mut accents = Vec::new();
        for c in s.chars() {
            match (spacing_accent(c), plain.chars().last()) {
                (Some(accent), Some(base)) => accents.push((plain.len(), base, accent)),
                _ => plain.push(c),
            }
        }
        self.root.draw_text(&plain, &style, (x, y))?;
        let width = |t: &str| self.root.estimate_text_size(t, &style).map(|(w, _)| w as i32);
        for (end, base, accent) in accents {
            let (base, accent) = (base.to_string(), accent.to_string());
            let centre = x + width(&plain[..end])? - width(&base)? / 2;
            // above an ascender or a capital the accent goes higher than above an x-height letter
            let lift = if base.chars().all(|c| "acegmnopqrsuvwxyz".contains(c)) { 0.08 } else { 0.28 };
            let pos = (centre - width(&accent)? / 2, y - (lift * f64::from(size)) as i32);
            self.root.draw_text(&accent, &style, pos)?;
        }
        Ok(())
    }

    /// A panel's title and a muted second line above `pos`.
    fn caption(&self, title: &str, detail: &str, (x, y): (i32, i32)) -> DrawResult<DB> {
        self.text(title, (x, y - CAPTION), 17, &INK)?;
        self.text(detail, (x, y - CAPTION + 20), 13, &MUTED)
    }

    fn frame(&self, f: &Frame, pos: (i32, i32)) -> DrawResult<DB> {
        let bitmap =
            BitMapElement::with_ref(pos, (f.width, f.height), &f.pixels).expect("a frame holds w·h·3 bytes");
        self.root.draw(&bitmap)
    }

    /// The (N, K) belief `b` as N rows of K cells of side `cell`, viridis from 0 to 1, at `pos`;
    /// `labels` adds factor and class indices. Returns its width.
    fn heat_map(
        &self,
        b: &[f32],
        n: usize,
        k: usize,
        cell: u32,
        (x, y): (i32, i32),
        labels: bool,
    ) -> Result<i32, DrawingAreaErrorKind<DB::ErrorType>> {
        let c = cell as i32;
        for (j, row) in b.chunks(k).take(n).enumerate() {
            for (i, &p) in row.iter().enumerate() {
                let (x0, y0) = (x + i as i32 * c, y + j as i32 * c);
                let colour = ViridisRGB::get_color(p.clamp(0.0, 1.0));
                self.root.draw(&Rectangle::new([(x0, y0), (x0 + c, y0 + c)], colour.filled()))?;
            }
        }
        self.root
            .draw(&Rectangle::new([(x, y), (x + k as i32 * c, y + n as i32 * c)], INK.stroke_width(1)))?;
        if labels {
            for j in 0..n {
                self.text(&j.to_string(), (x - 14, y + j as i32 * c + c / 2 - 7), 12, &MUTED)?;
            }
            for i in 0..k {
                self.text(&i.to_string(), (x + i as i32 * c + c / 2 - 3, y + n as i32 * c + 3), 12, &MUTED)?;
            }
            self.text("class →", (x, y + n as i32 * c + 18), 12, &MUTED)?;
        }
        Ok(k as i32 * c)
    }

    /// The heat maps' scale, 1 at the top and 0 at the bottom, `height` px tall at `pos`.
    fn colour_bar(&self, (x, y): (i32, i32), height: u32) -> DrawResult<DB> {
        let h = height as i32;
        for dy in 0..h {
            let colour = ViridisRGB::get_color(1.0 - f64::from(dy) / f64::from(h - 1).max(1.0));
            self.root.draw(&Rectangle::new([(x, y + dy), (x + 12, y + dy + 1)], colour.filled()))?;
        }
        self.text("1", (x + 16, y - 6), 12, &MUTED)?;
        self.text("0", (x + 16, y + h - 8), 12, &MUTED)
    }
}

/// The spacing form of a combining accent: ˆ for U+0302, ¯ for U+0304; `None` for other characters.
fn spacing_accent(c: char) -> Option<char> {
    match c {
        '\u{302}' => Some('ˆ'),
        '\u{304}' => Some('¯'),
        _ => None,
    }
}

/// A cell's (object, colour, state) code for a decoded object id, in the object's default colour.
fn cell_code(id: u8) -> [u8; 3] {
    let kind = Kind::from_id(id).unwrap_or(Kind::Unseen);
    [kind as u8, kind.default_color() as u8, 0]
}

/// `t` in Unicode subscript digits.
fn subscript(t: usize) -> String {
    t.to_string().chars().map(|c| char::from_u32(0x2080 + c.to_digit(10).unwrap()).unwrap()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plans_walk_the_map() {
        let start = Pose::new(1, 1, 0);
        assert_eq!(plan_cells(start, &[FORWARD, RIGHT, FORWARD, STAY, LEFT]), [(1, 1), (2, 1), (2, 2)]);
        assert_eq!(subscript(12), "₁₂");
    }
}
