//! Text layouts (SPEC §1): one line per row, one character per cell, then an optional table that
//! gives cells another colour or puts something in a box.
//!
//! ```text
//! #######
//! #>.K.D#
//! #..X..#
//! #######
//!
//! 3,1 yellow
//! 5,1 yellow
//! 3,2 red contains key purple
//! ```
//!
//! Cell characters: `#` wall, `.` empty, `G` goal, `L` lava, `F` floor, `K` key, `B` ball,
//! `X` box, `D` closed door, `O` open door, `Z` locked door, and the agent as `>` `v` `<` `^`
//! (facing right, down, left, up) standing on an empty cell. Objects take their default colour
//! (doors, keys, balls, boxes, floors blue; walls grey; goal green; lava red). After the first
//! blank line, each non-empty line is `x,y [COLOUR] [contains KIND [COLOUR]]`: COLOUR is one of
//! red, green, blue, purple, yellow, grey; KIND is key, ball or box. Lines starting with `;` are
//! comments.

use crate::grid::{Grid, Pose};
use crate::object::{Color, DOOR_CLOSED, DOOR_LOCKED, DOOR_OPEN, Kind, Object};

/// A parsed layout: the grid and, if one was drawn, the agent's pose.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Layout {
    pub grid: Grid,
    pub agent: Option<Pose>,
}

/// Why a layout did not parse.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("layout line {line}: {message}")]
pub struct LayoutError {
    /// 1-based line number.
    pub line: usize,
    pub message: String,
}

fn err(line: usize, message: impl Into<String>) -> LayoutError {
    LayoutError { line, message: message.into() }
}

impl Layout {
    /// Parses the text form described in the module docs.
    pub fn parse(text: &str) -> Result<Layout, LayoutError> {
        let lines: Vec<&str> = text.lines().map(|l| l.trim_end_matches('\r')).collect();
        let rows: Vec<(usize, &str)> = lines
            .iter()
            .enumerate()
            .skip_while(|(_, l)| l.trim().is_empty())
            .take_while(|(_, l)| !l.trim().is_empty())
            .map(|(i, l)| (i + 1, *l))
            .filter(|(_, l)| !l.starts_with(';'))
            .collect();
        let Some(&(first, row0)) = rows.first() else {
            return Err(err(1, "no grid rows found"));
        };
        let width = row0.chars().count();
        let mut grid = Grid::new(width, rows.len());
        let mut agent = None;
        for (y, &(line, row)) in rows.iter().enumerate() {
            if row.chars().count() != width {
                return Err(err(
                    line,
                    format!("row has {} cells, the first row has {width}", row.chars().count()),
                ));
            }
            for (x, ch) in row.chars().enumerate() {
                let cell = match ch {
                    '#' => Some(Object::WALL),
                    '.' => None,
                    'G' => Some(Object::of(Kind::Goal)),
                    'L' => Some(Object::of(Kind::Lava)),
                    'F' => Some(Object::of(Kind::Floor)),
                    'K' => Some(Object::of(Kind::Key)),
                    'B' => Some(Object::of(Kind::Ball)),
                    'X' => Some(Object::of(Kind::Box)),
                    'D' => Some(Object::door(Color::Blue, DOOR_CLOSED)),
                    'O' => Some(Object::door(Color::Blue, DOOR_OPEN)),
                    'Z' => Some(Object::door(Color::Blue, DOOR_LOCKED)),
                    '>' | 'v' | '<' | '^' => {
                        if agent.is_some() {
                            return Err(err(line, "more than one agent"));
                        }
                        let dir = ">v<^".find(ch).unwrap() as u8;
                        agent = Some(Pose::new(x as i32, y as i32, dir));
                        None
                    }
                    other => {
                        return Err(err(
                            line,
                            format!("unknown cell character {other:?} (see the layout docs)"),
                        ));
                    }
                };
                grid.set(x as i32, y as i32, cell);
            }
        }
        let table_start = first + rows.len();
        for (i, raw) in lines.iter().enumerate().skip(table_start) {
            let line = i + 1;
            let l = raw.trim();
            if l.is_empty() || l.starts_with(';') {
                continue;
            }
            apply_table_line(&mut grid, line, l)?;
        }
        Ok(Layout { grid, agent })
    }

    /// The text form; `parse(to_text())` gives the layout back.
    pub fn to_text(&self) -> String {
        let g = &self.grid;
        let mut out = String::new();
        let mut table = Vec::new();
        for y in 0..g.height() as i32 {
            for x in 0..g.width() as i32 {
                let cell = g.get(x, y);
                let ch = match (self.agent, cell) {
                    (Some(p), None) if p.x == x && p.y == y => ['>', 'v', '<', '^'][p.dir as usize],
                    (_, None) => '.',
                    (_, Some(o)) => {
                        if o.color != o.kind.default_color() || o.contains.is_some() {
                            let mut entry = format!("{x},{y} {}", o.color.name());
                            if let Some((k, c)) = o.contains {
                                entry += &format!(" contains {} {}", k.name(), c.name());
                            }
                            table.push(entry);
                        }
                        match (o.kind, o.state) {
                            (Kind::Wall, _) => '#',
                            (Kind::Goal, _) => 'G',
                            (Kind::Lava, _) => 'L',
                            (Kind::Floor, _) => 'F',
                            (Kind::Key, _) => 'K',
                            (Kind::Ball, _) => 'B',
                            (Kind::Box, _) => 'X',
                            (Kind::Door, DOOR_OPEN) => 'O',
                            (Kind::Door, DOOR_LOCKED) => 'Z',
                            (Kind::Door, _) => 'D',
                            (k, _) => panic!("{k:?} cannot be stored in a layout"),
                        }
                    }
                };
                out.push(ch);
            }
            out.push('\n');
        }
        if !table.is_empty() {
            out.push('\n');
            for t in table {
                out += &t;
                out.push('\n');
            }
        }
        out
    }
}

fn apply_table_line(grid: &mut Grid, line: usize, l: &str) -> Result<(), LayoutError> {
    let mut words = l.split_whitespace();
    let pos = words.next().unwrap();
    let (xs, ys) = pos.split_once(',').ok_or_else(|| err(line, format!("expected `x,y`, got {pos:?}")))?;
    let parse = |s: &str| s.trim().parse::<i32>().map_err(|_| err(line, format!("bad coordinate {s:?}")));
    let (x, y) = (parse(xs)?, parse(ys)?);
    if !grid.contains(x, y) {
        return Err(err(line, format!("({x},{y}) is outside the grid")));
    }
    let Some(mut obj) = grid.get(x, y) else {
        return Err(err(line, format!("({x},{y}) is empty: nothing to colour")));
    };
    let rest: Vec<&str> = words.collect();
    let mut k = 0;
    if let Some(c) = rest.first().and_then(|w| Color::from_name(w)) {
        obj.color = c;
        k = 1;
    }
    if k < rest.len() {
        if rest[k] != "contains" {
            return Err(err(line, format!("expected a colour or `contains`, got {:?}", rest[k])));
        }
        if obj.kind != Kind::Box {
            return Err(err(line, "only a box can contain an object"));
        }
        let kind = match rest.get(k + 1).copied() {
            Some("key") => Kind::Key,
            Some("ball") => Kind::Ball,
            Some("box") => Kind::Box,
            other => return Err(err(line, format!("a box holds a key, ball or box, not {other:?}"))),
        };
        let color = match rest.get(k + 2) {
            None => kind.default_color(),
            Some(w) => Color::from_name(w).ok_or_else(|| err(line, format!("unknown colour {w:?}")))?,
        };
        if k + 3 < rest.len() {
            return Err(err(line, format!("unexpected {:?}", rest[k + 3])));
        }
        obj.contains = Some((kind, color));
    }
    grid.set(x, y, Some(obj));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_round_trips() {
        let text = "#####\n#>KD#\n#XZO#\n#GLF#\n#####\n\n2,1 yellow\n1,2 red contains key purple\n";
        let l = Layout::parse(text).unwrap();
        assert_eq!(l.agent, Some(Pose::new(1, 1, 0)));
        assert_eq!(l.grid.get(2, 1).unwrap().color, Color::Yellow);
        let bx = l.grid.get(1, 2).unwrap();
        assert_eq!(
            (bx.kind, bx.color, bx.contains),
            (Kind::Box, Color::Red, Some((Kind::Key, Color::Purple)))
        );
        assert_eq!(l.grid.get(2, 2).unwrap().state, DOOR_LOCKED);
        assert_eq!(Layout::parse(&l.to_text()).unwrap(), l);
    }

    #[test]
    fn errors_name_the_line() {
        assert_eq!(Layout::parse("###\n#?#\n###\n").unwrap_err().line, 2);
        assert_eq!(Layout::parse("###\n#.\n").unwrap_err().line, 2);
        assert_eq!(Layout::parse("###\n#.#\n###\n\n1,1 red\n").unwrap_err().line, 5);
        assert!(Layout::parse("###\n#K#\n###\n\n1,1 contains lava\n").is_err());
    }
}
