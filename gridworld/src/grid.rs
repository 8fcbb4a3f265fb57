//! The grid: a `width × height` array of optional objects, plus MiniGrid's directions and actions.

use crate::object::Object;

/// A rectangular grid of cells; `None` is an empty cell. Reads outside the grid return a wall, as
/// MiniGrid's `Grid.slice` does.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Grid {
    width: i32,
    height: i32,
    cells: Vec<Option<Object>>,
}

impl Grid {
    /// An empty grid.
    pub fn new(width: usize, height: usize) -> Grid {
        Grid { width: width as i32, height: height as i32, cells: vec![None; width * height] }
    }

    /// Number of columns.
    #[inline]
    pub fn width(&self) -> usize {
        self.width as usize
    }

    /// Number of rows.
    #[inline]
    pub fn height(&self) -> usize {
        self.height as usize
    }

    /// Whether (x, y) lies inside the grid.
    #[inline]
    pub fn contains(&self, x: i32, y: i32) -> bool {
        x >= 0 && y >= 0 && x < self.width && y < self.height
    }

    /// The cell at (x, y); outside the grid this is a wall.
    #[inline]
    pub fn get(&self, x: i32, y: i32) -> Option<Object> {
        if self.contains(x, y) { self.cells[(y * self.width + x) as usize] } else { Some(Object::WALL) }
    }

    /// Sets the cell at (x, y). Panics outside the grid.
    #[inline]
    pub fn set(&mut self, x: i32, y: i32, v: Option<Object>) {
        assert!(self.contains(x, y), "cell ({x}, {y}) outside {}x{}", self.width, self.height);
        self.cells[(y * self.width + x) as usize] = v;
    }

    /// Clears every cell without reallocating.
    pub fn clear(&mut self) {
        self.cells.fill(None);
    }

    /// Walls around the border (MiniGrid's `wall_rect(0, 0, w, h)`).
    pub fn wall_border(&mut self) {
        for x in 0..self.width {
            self.set(x, 0, Some(Object::WALL));
            self.set(x, self.height - 1, Some(Object::WALL));
        }
        for y in 0..self.height {
            self.set(0, y, Some(Object::WALL));
            self.set(self.width - 1, y, Some(Object::WALL));
        }
    }

    /// Cells in row-major order.
    pub fn cells(&self) -> &[Option<Object>] {
        &self.cells
    }
}

/// Unit vector of a direction (0 right, 1 down, 2 left, 3 up), MiniGrid's `DIR_TO_VEC`.
#[inline]
pub fn dir_vec(dir: u8) -> (i32, i32) {
    match dir & 3 {
        0 => (1, 0),
        1 => (0, 1),
        2 => (-1, 0),
        _ => (0, -1),
    }
}

/// The vector to the agent's right (MiniGrid's `right_vec`: (-dy, dx)).
#[inline]
pub fn right_vec(dir: u8) -> (i32, i32) {
    let (dx, dy) = dir_vec(dir);
    (-dy, dx)
}

/// MiniGrid's seven actions.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Action {
    Left = 0,
    Right = 1,
    Forward = 2,
    Pickup = 3,
    Drop = 4,
    Toggle = 5,
    Done = 6,
}

impl Action {
    /// All actions in id order.
    pub const ALL: [Action; 7] = [
        Action::Left,
        Action::Right,
        Action::Forward,
        Action::Pickup,
        Action::Drop,
        Action::Toggle,
        Action::Done,
    ];

    /// Parses an action id (0–6).
    pub fn from_id(id: u8) -> Option<Action> {
        Action::ALL.get(id as usize).copied()
    }
}

/// A pose: position and direction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub struct Pose {
    pub x: i32,
    pub y: i32,
    pub dir: u8,
}

impl Pose {
    /// A pose at (x, y) facing `dir`.
    pub const fn new(x: i32, y: i32, dir: u8) -> Pose {
        Pose { x, y, dir }
    }

    /// The cell in front.
    #[inline]
    pub fn front(&self) -> (i32, i32) {
        let (dx, dy) = dir_vec(self.dir);
        (self.x + dx, self.y + dy)
    }

    /// Turned left (counter-clockwise).
    #[inline]
    pub fn left(self) -> Pose {
        Pose { dir: (self.dir + 3) & 3, ..self }
    }

    /// Turned right (clockwise).
    #[inline]
    pub fn right(self) -> Pose {
        Pose { dir: (self.dir + 1) & 3, ..self }
    }
}
