//! The egocentric partial view (SPEC §1): window, rotation, MiniGrid's visibility flood fill and
//! the 3-byte encoding, written into caller-provided buffers without allocating.
//!
//! MiniGrid slices the window out of the grid and rotates it left `dir + 1` times. We map each view
//! cell straight to its world cell instead: view cell (vx, vy) lies `vs − 1 − vy` cells ahead of
//! the agent and `vx − vs/2` cells to its right. The result is the same array (the differential
//! tests against the Python package check it), without building intermediate grids.

use crate::grid::{Grid, Pose, dir_vec, right_vec};
use crate::object::{Kind, Object, transparent};

/// Reusable buffers for one view size.
#[derive(Clone, Debug)]
pub struct ViewScratch {
    vs: usize,
    cells: Vec<Option<Object>>,
    mask: Vec<bool>,
}

impl ViewScratch {
    /// Buffers for a `vs × vs` view. Panics unless `vs` is odd and at least 3.
    pub fn new(vs: usize) -> ViewScratch {
        assert!(vs >= 3 && !vs.is_multiple_of(2), "view size must be odd and >= 3, got {vs}");
        ViewScratch { vs, cells: vec![None; vs * vs], mask: vec![false; vs * vs] }
    }

    /// The view size.
    pub fn size(&self) -> usize {
        self.vs
    }

    /// Visibility of view cell (vx, vy) after the last [`gen_view`].
    #[inline]
    pub fn visible(&self, vx: usize, vy: usize) -> bool {
        self.mask[vx * self.vs + vy]
    }
}

/// The world cell shown at view cell (vx, vy) for an agent at `pose` with view size `vs`.
#[inline]
pub fn view_to_world(pose: Pose, vs: usize, vx: i32, vy: i32) -> (i32, i32) {
    let (dx, dy) = dir_vec(pose.dir);
    let (rx, ry) = right_vec(pose.dir);
    let f = vs as i32 - 1 - vy;
    let r = vx - (vs as i32) / 2;
    (pose.x + f * dx + r * rx, pose.y + f * dy + r * ry)
}

/// The view cell of world cell (x, y), possibly outside `0..vs` (MiniGrid's `get_view_coords`).
#[inline]
pub fn world_to_view(pose: Pose, vs: usize, x: i32, y: i32) -> (i32, i32) {
    let (dx, dy) = dir_vec(pose.dir);
    let (rx, ry) = right_vec(pose.dir);
    let (lx, ly) = (x - pose.x, y - pose.y);
    let f = dx * lx + dy * ly;
    let r = rx * lx + ry * ly;
    (r + (vs as i32) / 2, vs as i32 - 1 - f)
}

/// Writes the `vs × vs × 3` observation of an agent at `pose` carrying `carrying` into `image`
/// (indexed `[vx][vy][c]`), leaving the visibility mask in `scratch`.
pub fn gen_view(
    grid: &Grid,
    pose: Pose,
    see_through: bool,
    carrying: Option<Object>,
    scratch: &mut ViewScratch,
    image: &mut [u8],
) {
    let vs = scratch.vs;
    assert_eq!(image.len(), vs * vs * 3, "image buffer must hold {vs}x{vs}x3 bytes");
    for vx in 0..vs {
        for vy in 0..vs {
            let (x, y) = view_to_world(pose, vs, vx as i32, vy as i32);
            scratch.cells[vx * vs + vy] = grid.get(x, y);
        }
    }
    if see_through {
        scratch.mask.fill(true);
    } else {
        process_vis(vs, &scratch.cells, &mut scratch.mask);
    }
    // The agent's own cell shows what it carries; the agent itself is never drawn.
    let agent = (vs / 2) * vs + (vs - 1);
    scratch.cells[agent] = carrying;
    for (i, (cell, &vis)) in scratch.cells.iter().zip(&scratch.mask).enumerate() {
        let px = &mut image[i * 3..i * 3 + 3];
        if !vis {
            px.copy_from_slice(&[0, 0, 0]);
        } else {
            match cell {
                None => px.copy_from_slice(&[Kind::Empty as u8, 0, 0]),
                Some(o) => px.copy_from_slice(&o.encode()),
            }
        }
    }
}

/// MiniGrid's `Grid.process_vis`: a row-wise flood fill from the agent cell (vs/2, vs − 1), bottom
/// row first, each row swept left→right then right→left. `cells` and `mask` are `[vx * vs + vy]`.
fn process_vis(vs: usize, cells: &[Option<Object>], mask: &mut [bool]) {
    let at = |i: usize, j: usize| i * vs + j;
    mask.fill(false);
    mask[at(vs / 2, vs - 1)] = true;
    for j in (0..vs).rev() {
        for i in 0..vs - 1 {
            if !mask[at(i, j)] || !transparent(cells[at(i, j)]) {
                continue;
            }
            mask[at(i + 1, j)] = true;
            if j > 0 {
                mask[at(i + 1, j - 1)] = true;
                mask[at(i, j - 1)] = true;
            }
        }
        for i in (1..vs).rev() {
            if !mask[at(i, j)] || !transparent(cells[at(i, j)]) {
                continue;
            }
            mask[at(i - 1, j)] = true;
            if j > 0 {
                mask[at(i - 1, j - 1)] = true;
                mask[at(i, j - 1)] = true;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// MiniGrid's own route: slice the window, rotate it left `dir + 1` times.
    fn slice_rotate(grid: &Grid, pose: Pose, vs: i32) -> Vec<Option<Object>> {
        let hs = vs / 2;
        let (tx, ty) = match pose.dir {
            0 => (pose.x, pose.y - hs),
            1 => (pose.x - hs, pose.y),
            2 => (pose.x - vs + 1, pose.y - hs),
            _ => (pose.x - hs, pose.y - vs + 1),
        };
        // [i][j] of the sliced window
        let mut w: Vec<Option<Object>> = (0..vs * vs).map(|k| grid.get(tx + k / vs, ty + k % vs)).collect();
        for _ in 0..=pose.dir {
            let mut r = vec![None; (vs * vs) as usize];
            for i in 0..vs {
                for j in 0..vs {
                    // rotate_left: new(j, W - 1 - i) = old(i, j)
                    r[(j * vs + (vs - 1 - i)) as usize] = w[(i * vs + j) as usize];
                }
            }
            w = r;
        }
        w
    }

    #[test]
    fn direct_mapping_equals_slice_and_rotate() {
        let mut grid = Grid::new(9, 7);
        grid.wall_border();
        for (k, (x, y)) in [(2, 2), (5, 1), (6, 4), (3, 5)].into_iter().enumerate() {
            let kind = [Kind::Key, Kind::Ball, Kind::Box, Kind::Goal][k];
            grid.set(x, y, Some(Object::of(kind)));
        }
        for vs in [3usize, 5, 7] {
            for dir in 0..4 {
                for (x, y) in [(1, 1), (4, 3), (7, 5)] {
                    let pose = Pose::new(x, y, dir);
                    let want = slice_rotate(&grid, pose, vs as i32);
                    for vx in 0..vs {
                        for vy in 0..vs {
                            let (wx, wy) = view_to_world(pose, vs, vx as i32, vy as i32);
                            assert_eq!(grid.get(wx, wy), want[vx * vs + vy], "{pose:?} vs={vs}");
                            assert_eq!(world_to_view(pose, vs, wx, wy), (vx as i32, vy as i32));
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn walls_block_sight_and_carried_object_shows() {
        let mut grid = Grid::new(7, 7);
        grid.wall_border();
        // a wall line two cells ahead of an agent at (3,5) facing up
        for x in 1..6 {
            grid.set(x, 3, Some(Object::WALL));
        }
        let mut s = ViewScratch::new(5);
        let mut img = vec![0u8; 75];
        let key = Object::of(Kind::Key);
        gen_view(&grid, Pose::new(3, 5, 3), false, Some(key), &mut s, &mut img);
        // agent cell (2, 4) shows the key
        assert_eq!(&img[(2 * 5 + 4) * 3..][..3], &key.encode());
        // the wall row is at vy = 2 and visible; everything above it is unseen
        assert_eq!(&img[(2 * 5 + 2) * 3..][..3], &[2, 5, 0]);
        assert_eq!(&img[(2 * 5 + 1) * 3..][..3], &[0, 0, 0]);
        assert!(!s.visible(2, 0));
        gen_view(&grid, Pose::new(3, 5, 3), true, None, &mut s, &mut img);
        assert!(s.visible(2, 0));
        assert_eq!(&img[(2 * 5 + 4) * 3..][..3], &[1, 0, 0]);
    }
}
