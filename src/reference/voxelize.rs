//! CPU twin of hard voxelization with the mean VFE (`ops::voxelize`): mmcv's sequential CPU loop —
//! each point in input order either opens a voxel (while fewer than `max_voxels` exist), joins one
//! (while it holds fewer than `max_points_per_voxel` points), or is counted as dropped.

use std::collections::HashMap;

use super::{Rng, Tol};
use crate::types::voxelize::{VoxelStats, VoxelizeDesc};

/// Means of at most a few f32 values: the GPU sums in f32, this in f64 (a few ulp apart), plus an
/// absolute term for means that cancel to near zero (inputs are O(10)).
pub const TOL: Tol = Tol { abs: 1e-5, rel: 1e-6 };

/// The voxels in order of first appearance.
#[derive(Clone, Debug, Default)]
pub struct Voxels {
    /// `(b = 0, z, y, x)` per voxel.
    pub coords: Vec<[i32; 4]>,
    /// `[voxels, F]` means.
    pub features: Vec<f32>,
    pub num_points: Vec<u32>,
    pub stats: VoxelStats,
}

impl Voxels {
    /// Coordinates as `[max_voxels, 4]` words, zero past the voxels (the GPU output's layout).
    pub fn coords_padded(&self, d: &VoxelizeDesc) -> Vec<i32> {
        let mut v: Vec<i32> = self.coords.iter().flatten().copied().collect();
        v.resize(d.max_voxels * 4, 0);
        v
    }
    pub fn features_padded(&self, d: &VoxelizeDesc) -> Vec<f32> {
        let mut v = self.features.clone();
        v.resize(d.max_voxels * d.features, 0.0);
        v
    }
    pub fn num_points_padded(&self, d: &VoxelizeDesc) -> Vec<u32> {
        let mut v = self.num_points.clone();
        v.resize(d.max_voxels, 0);
        v
    }
}

/// The voxel `(x, y, z)` of a point, or `None` when it is dropped: outside the open range, or its
/// f32 `floor((p - min) / size)` outside the grid. Non-finite points must be filtered before.
pub fn voxel_of(q: [f32; 3], d: &VoxelizeDesc) -> Option<[usize; 3]> {
    let mut c = [0usize; 3];
    for a in 0..3 {
        if !(q[a] > d.range_min[a] && q[a] < d.range_max[a]) {
            return None;
        }
        let v = ((q[a] - d.range_min[a]) / d.voxel_size[a]).floor();
        if !(v >= 0.0 && v < d.grid_xyz[a] as f32) {
            return None;
        }
        c[a] = v as usize;
    }
    Some(c)
}

/// Voxelizes `points [N, F]` (row-major) the way mmcv's CPU `hard_voxelize` + HardSimpleVFE do.
pub fn voxelize(points: &[f32], d: &VoxelizeDesc) -> Voxels {
    let f = d.features;
    let mut out = Voxels::default();
    let mut sums: Vec<Vec<f64>> = Vec::new();
    // Voxel -> its output index, or None once it was dropped for capacity.
    let mut index: HashMap<[usize; 3], Option<usize>> = HashMap::new();
    let s = &mut out.stats;
    for row in points.chunks_exact(f) {
        let q = [row[0], row[1], row[2]];
        if row.iter().any(|v| !v.is_finite()) {
            s.non_finite += 1;
            continue;
        }
        let Some(c) = voxel_of(q, d) else {
            s.outside_range += 1;
            continue;
        };
        s.points_in_range += 1;
        let slot = *index.entry(c).or_insert_with(|| {
            s.distinct_voxels += 1;
            if out.coords.len() < d.max_voxels {
                out.coords.push([0, c[2] as i32, c[1] as i32, c[0] as i32]);
                out.num_points.push(0);
                sums.push(vec![0.0; f]);
                Some(out.coords.len() - 1)
            } else {
                s.voxels_over_capacity += 1;
                None
            }
        });
        match slot {
            None => s.points_in_dropped_voxels += 1,
            Some(v) if (out.num_points[v] as usize) < d.max_points_per_voxel => {
                out.num_points[v] += 1;
                for (acc, &x) in sums[v].iter_mut().zip(row) {
                    *acc += x as f64;
                }
            }
            Some(_) => s.points_over_max_per_voxel += 1,
        }
    }
    s.voxels = out.coords.len() as u32;
    for (sum, &n) in sums.iter().zip(&out.num_points) {
        out.features.extend(sum.iter().map(|&v| (v / n as f64) as f32));
    }
    out
}

/// `n` points of `d.features` features: a third clustered around a few hot spots (voxels over
/// `max_points_per_voxel`), the rest uniform over the range widened by a fifth on each side (so about
/// half of them fall outside), one in 50 with a NaN or infinite coordinate and one in 50 with a NaN or
/// infinite extra feature; extra features uniform in [-1, 1].
pub fn random_points(rng: &mut Rng, n: usize, d: &VoxelizeDesc) -> Vec<f32> {
    let hot: Vec<[f32; 3]> = (0..8).map(|_| [0, 1, 2].map(|a| rng.uniform(d.range_min[a], d.range_max[a]))).collect();
    let mut out = Vec::with_capacity(n * d.features);
    for _ in 0..n {
        let r = rng.below(50);
        let mut q = if r < 17 {
            let h = hot[rng.below(hot.len() as u64) as usize];
            [0, 1, 2].map(|a| h[a] + rng.uniform(-1.0, 1.0) * d.voxel_size[a])
        } else {
            [0, 1, 2].map(|a| {
                let w = d.range_max[a] - d.range_min[a];
                rng.uniform(d.range_min[a] - 0.2 * w, d.range_max[a] + 0.2 * w)
            })
        };
        if r == 49 {
            q[rng.below(3) as usize] = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][rng.below(3) as usize];
        }
        out.extend(q);
        let bad_feature = (r == 48 && d.features > 3).then(|| 3 + rng.below(d.features as u64 - 3) as usize);
        out.extend((3..d.features).map(|f| {
            let v = rng.uniform(-1.0, 1.0);
            if Some(f) == bad_feature {
                [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][rng.below(3) as usize]
            } else {
                v
            }
        }));
    }
    out
}
