//! CPU twin of the sparse → dense BEV scatter (`ops::bev_scatter`).

use super::Rng;

/// The dense map and what was not written.
#[derive(Clone, Debug)]
pub struct Scattered {
    /// `[C, Y, X]`.
    pub dense: Vec<f32>,
    /// `[Y, X]`: the row at each cell, `u32::MAX` where none.
    pub occupancy: Vec<u32>,
    /// Rows off the grid (or off `b = 0, z = 0`), rows whose cell an earlier row holds.
    pub off_grid: u32,
    pub duplicates: u32,
}

/// The first `n` rows of `rows [N, C]` at `coords [N, 4]` `(b, z, y, x)` into `[C, Y, X]`; the first
/// row at a cell wins.
pub fn bev_scatter(rows: &[f32], coords: &[i32], n: usize, c: usize, [ny, nx]: [usize; 2]) -> Scattered {
    let mut out =
        Scattered { dense: vec![0.0; c * ny * nx], occupancy: vec![u32::MAX; ny * nx], off_grid: 0, duplicates: 0 };
    for r in 0..n {
        let [b, z, y, x] = [coords[4 * r], coords[4 * r + 1], coords[4 * r + 2], coords[4 * r + 3]];
        if b != 0 || z != 0 || y < 0 || x < 0 || y as usize >= ny || x as usize >= nx {
            out.off_grid += 1;
            continue;
        }
        let cell = y as usize * nx + x as usize;
        if out.occupancy[cell] != u32::MAX {
            out.duplicates += 1;
            continue;
        }
        out.occupancy[cell] = r as u32;
        for ch in 0..c {
            out.dense[ch * ny * nx + cell] = rows[r * c + ch];
        }
    }
    out
}

/// `n` coordinates `(0, 0, y, x)` mostly on a `[Y, X]` grid: one in 20 off it (negative, past the end,
/// or with `b` or `z` nonzero), and about one in 10 repeating an earlier cell.
pub fn random_coords(rng: &mut Rng, n: usize, [ny, nx]: [usize; 2]) -> Vec<i32> {
    let mut out: Vec<i32> = Vec::with_capacity(4 * n);
    for r in 0..n {
        let mut v = [0, 0, rng.below(ny as u64) as i32, rng.below(nx as u64) as i32];
        match rng.below(20) {
            0 => v[rng.below(4) as usize] = [-1, ny as i32, nx as i32, 1][rng.below(4) as usize],
            1 | 2 if r > 0 => {
                let e = rng.below(r as u64) as usize;
                v.copy_from_slice(&out[4 * e..4 * e + 4]);
            }
            _ => {}
        }
        out.extend(v);
    }
    out
}
