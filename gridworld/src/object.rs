//! MiniGrid's object, colour and state tables (SPEC §1) and the per-cell object record.
//!
//! A cell is `Option<Object>`; `None` is MiniGrid's empty cell. Agents are never stored in the
//! grid: MiniGrid keeps its agent beside the grid, and the person-following task does the same for
//! the leader, which is why every view of the grid is "agent-free" by construction.

use serde::{Deserialize, Serialize};

/// MiniGrid object type ids (`OBJECT_TO_IDX`).
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// Never stored: the code of cells outside the visibility mask.
    Unseen = 0,
    /// Never stored: the code of a visible cell holding nothing.
    Empty = 1,
    Wall = 2,
    Floor = 3,
    Door = 4,
    Key = 5,
    Ball = 6,
    Box = 7,
    Goal = 8,
    Lava = 9,
    /// Never stored in the grid; used when drawing other agents into images.
    Agent = 10,
}

/// Number of object classes (ids 0..=10): the record's table ([`obs::NUM_KINDS`]).
pub use obs::NUM_KINDS;

impl Kind {
    /// Parses an object id.
    pub fn from_id(id: u8) -> Option<Kind> {
        use Kind::*;
        Some(match id {
            0 => Unseen,
            1 => Empty,
            2 => Wall,
            3 => Floor,
            4 => Door,
            5 => Key,
            6 => Ball,
            7 => Box,
            8 => Goal,
            9 => Lava,
            10 => Agent,
            _ => return None,
        })
    }

    /// MiniGrid's type name.
    pub fn name(self) -> &'static str {
        use Kind::*;
        match self {
            Unseen => "unseen",
            Empty => "empty",
            Wall => "wall",
            Floor => "floor",
            Door => "door",
            Key => "key",
            Ball => "ball",
            Box => "box",
            Goal => "goal",
            Lava => "lava",
            Agent => "agent",
        }
    }

    /// The colour MiniGrid gives the object when none is named (SPEC §1; doors, keys, balls,
    /// boxes and floors are blue).
    pub fn default_color(self) -> Color {
        match self {
            Kind::Wall => Color::Grey,
            Kind::Goal => Color::Green,
            Kind::Lava => Color::Red,
            Kind::Agent => Color::Red,
            _ => Color::Blue,
        }
    }
}

/// MiniGrid colour ids (`COLOR_TO_IDX`).
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Color {
    Red = 0,
    Green = 1,
    Blue = 2,
    Purple = 3,
    Yellow = 4,
    Grey = 5,
}

impl Color {
    /// All colours in id order.
    pub const ALL: [Color; 6] =
        [Color::Red, Color::Green, Color::Blue, Color::Purple, Color::Yellow, Color::Grey];

    /// Parses a colour id.
    pub fn from_id(id: u8) -> Option<Color> {
        Color::ALL.get(id as usize).copied()
    }

    /// MiniGrid's colour name.
    pub fn name(self) -> &'static str {
        ["red", "green", "blue", "purple", "yellow", "grey"][self as usize]
    }

    /// Parses MiniGrid's colour name.
    pub fn from_name(name: &str) -> Option<Color> {
        Color::ALL.iter().copied().find(|c| c.name() == name)
    }

    /// MiniGrid's RGB palette (`COLORS`).
    pub fn rgb(self) -> [u8; 3] {
        match self {
            Color::Red => [255, 0, 0],
            Color::Green => [0, 255, 0],
            Color::Blue => [0, 0, 255],
            Color::Purple => [112, 39, 195],
            Color::Yellow => [255, 255, 0],
            Color::Grey => [100, 100, 100],
        }
    }
}

/// Door states as MiniGrid encodes them.
pub const DOOR_OPEN: u8 = 0;
/// Closed, unlocked door.
pub const DOOR_CLOSED: u8 = 1;
/// Locked door: opens only with a key of its colour.
pub const DOOR_LOCKED: u8 = 2;

/// One object in a cell. `state` is the door state (0 for every other kind). A box may hold one
/// object (`contains`), which replaces it when toggled; contents are themselves content-free.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Object {
    pub kind: Kind,
    pub color: Color,
    pub state: u8,
    /// What a box holds: (kind, colour). `None` for every other kind and for empty boxes.
    pub contains: Option<(Kind, Color)>,
}

impl Object {
    /// An object of `kind` in `color` with state 0 and no contents.
    pub const fn new(kind: Kind, color: Color) -> Object {
        Object { kind, color, state: 0, contains: None }
    }

    /// A grey wall.
    pub const WALL: Object = Object::new(Kind::Wall, Color::Grey);

    /// An object in its default colour.
    pub fn of(kind: Kind) -> Object {
        Object::new(kind, kind.default_color())
    }

    /// A door in `state` (`DOOR_OPEN`, `DOOR_CLOSED`, `DOOR_LOCKED`).
    pub fn door(color: Color, state: u8) -> Object {
        Object { kind: Kind::Door, color, state, contains: None }
    }

    /// MiniGrid's 3-byte encoding (type, colour, state).
    #[inline]
    pub fn encode(&self) -> [u8; 3] {
        [self.kind as u8, self.color as u8, self.state]
    }

    /// Whether the agent may enter the cell (`can_overlap`).
    #[inline]
    pub fn can_overlap(&self) -> bool {
        match self.kind {
            Kind::Goal | Kind::Floor | Kind::Lava => true,
            Kind::Door => self.state == DOOR_OPEN,
            _ => false,
        }
    }

    /// Whether vision passes through the cell (`see_behind`).
    #[inline]
    pub fn see_behind(&self) -> bool {
        match self.kind {
            Kind::Wall => false,
            Kind::Door => self.state == DOOR_OPEN,
            _ => true,
        }
    }

    /// Whether the agent can pick the object up (`can_pickup`).
    #[inline]
    pub fn can_pickup(&self) -> bool {
        matches!(self.kind, Kind::Key | Kind::Ball | Kind::Box)
    }
}

/// Whether a cell (`None` = empty) can be entered.
#[inline]
pub fn enterable(cell: Option<Object>) -> bool {
    cell.is_none_or(|o| o.can_overlap())
}

/// Whether a cell (`None` = empty) lets vision through.
#[inline]
pub fn transparent(cell: Option<Object>) -> bool {
    cell.is_none_or(|o| o.see_behind())
}
