//! The voxelizer's parameters and what one voxelization saw.

/// Counters in [`Voxelize::stats`] (the shader's STATS).
pub const STATS: usize = 8;

/// The voxelizer's parameters, f32 as the original computes them.
#[derive(Clone, Debug, PartialEq)]
pub struct VoxelizeDesc {
    /// `point_cloud_range` min and max, `(x, y, z)`.
    pub range_min: [f32; 3],
    pub range_max: [f32; 3],
    pub voxel_size: [f32; 3],
    /// Grid size `(Gx, Gy, Gz)`.
    pub grid_xyz: [usize; 3],
    /// Features per point (x, y, z first).
    pub features: usize,
    pub max_points_per_voxel: usize,
    pub max_voxels: usize,
}

impl VoxelizeDesc {
    /// Grid cells `Gx * Gy * Gz` (also the invalid key).
    pub fn cells(&self) -> usize {
        self.grid_xyz.iter().product()
    }
}

/// What one voxelization saw. Nothing is dropped silently: every point and voxel that does not make it
/// into the output is in one of these counts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct VoxelStats {
    /// Voxels written (`min(distinct_voxels, max_voxels)`), the device count of later passes.
    pub voxels: u32,
    /// Points inside the range (and the grid), including those of dropped voxels.
    pub points_in_range: u32,
    /// Points with a NaN or infinite value in any feature (dropped).
    pub non_finite: u32,
    /// Finite points outside the open range or the grid (dropped).
    pub outside_range: u32,
    /// Voxels beyond `max_voxels` in order of first appearance (dropped).
    pub voxels_over_capacity: u32,
    /// Points of those dropped voxels.
    pub points_in_dropped_voxels: u32,
    /// Points of kept voxels beyond their first `max_points_per_voxel` (not in the mean).
    pub points_over_max_per_voxel: u32,
    /// Distinct voxels of the in-range points.
    pub distinct_voxels: u32,
}

impl VoxelStats {
    /// From the [`STATS`] words of [`Voxelize::stats`].
    pub fn from_words(w: &[u32]) -> VoxelStats {
        VoxelStats {
            voxels: w[0],
            points_in_range: w[1],
            non_finite: w[2],
            outside_range: w[3],
            voxels_over_capacity: w[4],
            points_in_dropped_voxels: w[5],
            points_over_max_per_voxel: w[6],
            distinct_voxels: w[7],
        }
    }
}
