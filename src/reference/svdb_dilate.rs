//! CPU twin of the SVDB dilation (`ops::svdb_dilate`): the original's steps one after the other.

use super::Rng;
use crate::types::svdb_dilate::DilateStats;

/// The voxels after the dilation.
#[derive(Clone, Debug)]
pub struct Dilated {
    /// `[cap, 4]` and `[cap, C]`: the input buffers with the new voxels written after the existing ones.
    pub coords: Vec<i32>,
    pub features: Vec<f32>,
    /// `[Y, X]`: 1 where foreground.
    pub fg_mask: Vec<u32>,
    pub stats: DilateStats,
}

/// PyTorch's float32 sigmoid compared with `float32(threshold)`.
pub fn foreground(logit: f32, threshold: f64) -> bool {
    1.0f32 / (1.0 + (-logit).exp()) > threshold as f32
}

/// Appends to the first `n` voxels of `coords [cap, 4]` / `features [cap, C]` a voxel `(0, 0, y, x)`
/// with feature `add` for every foreground cell of `logits [Y, X]` (raster order) holding no voxel.
#[allow(clippy::too_many_arguments)]
pub fn svdb_dilate(
    logits: &[f32],
    [ny, nx]: [usize; 2],
    coords: &[i32],
    features: &[f32],
    n: usize,
    cap: usize,
    add: &[f32],
    threshold: f64,
) -> Dilated {
    let c = add.len();
    let mut occupied = vec![false; ny * nx];
    let mut stats = DilateStats::default();
    for v in coords[..4 * n].chunks_exact(4) {
        let (y, x) = (v[2], v[3]);
        if v[0] != 0 || v[1] != 0 || y < 0 || x < 0 || y as usize >= ny || x as usize >= nx {
            stats.off_grid += 1;
        } else {
            occupied[y as usize * nx + x as usize] = true;
        }
    }
    let (mut coords, mut features) = (coords.to_vec(), features.to_vec());
    let mut fg_mask = vec![0; ny * nx];
    let mut row = n;
    for cell in 0..ny * nx {
        if !foreground(logits[cell], threshold) {
            continue;
        }
        fg_mask[cell] = 1;
        stats.foreground += 1;
        if occupied[cell] {
            continue;
        }
        stats.added += 1;
        if row == cap {
            stats.over_capacity += 1;
            continue;
        }
        coords[4 * row..4 * row + 4].copy_from_slice(&[0, 0, (cell / nx) as i32, (cell % nx) as i32]);
        features[row * c..(row + 1) * c].copy_from_slice(add);
        row += 1;
    }
    stats.voxels = row as u32;
    Dilated { coords, features, fg_mask, stats }
}

/// `n` voxels at distinct random cells of `[Y, X]` (rows past `n` hold garbage), their features, logits
/// uniform in [-3, 3] and an `add` vector: `(coords [cap, 4], features [cap, C], logits, add)`.
pub fn random_case(
    rng: &mut Rng,
    [ny, nx]: [usize; 2],
    c: usize,
    cap: usize,
    n: usize,
) -> (Vec<i32>, Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut cells: Vec<usize> = (0..ny * nx).collect();
    for i in (1..cells.len()).rev() {
        cells.swap(i, rng.below(i as u64 + 1) as usize);
    }
    let mut coords = vec![-7; cap * 4];
    for (r, &cell) in cells[..n].iter().enumerate() {
        coords[4 * r..4 * r + 4].copy_from_slice(&[0, 0, (cell / nx) as i32, (cell % nx) as i32]);
    }
    let mut features = rng.vec(cap * c, -1.0, 1.0);
    features[n * c..].fill(9.0);
    (coords, features, rng.vec(ny * nx, -3.0, 3.0), rng.vec(c, -1.0, 1.0))
}
