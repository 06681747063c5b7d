//! The self-check of [`crate::ops::voxelize`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::Gpu;
use crate::ops::voxelize::*;
use crate::ops::Count;
use crate::reference::{voxelize as reference, Rng};

/// 20k random points (a tenth outside the range, some non-finite) on a 64x64x8 grid, against the CPU
/// voxelizer: coordinates, point counts and counters exactly, features within [`reference::TOL`].
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let desc = VoxelizeDesc {
        range_min: [-8.0, -8.0, -2.0],
        range_max: [8.0, 8.0, 2.0],
        voxel_size: [0.25, 0.25, 0.5],
        grid_xyz: [64, 64, 8],
        features: 5,
        max_points_per_voxel: 4,
        max_voxels: 6000,
    };
    let n = 20_000;
    let pts = reference::random_points(&mut Rng::new(71), n, &desc);
    let vox = Voxelize::new(gpu, &desc, n)?;
    let pt = gpu.upload(&pts, &[n, desc.features])?;
    let passes = vox.kernels(gpu, &pt, Count::Host(n))?;
    let want = reference::voxelize(&pts, &desc);
    let mut check = run_check(
        gpu,
        "voxelize [20000 points]",
        &passes.kernels(),
        vox.features(),
        &want.features_padded(&desc),
        reference::TOL,
    )?;
    let coords: Vec<i32> = gpu.download(vox.coords())?;
    let num: Vec<u32> = gpu.download(vox.num_points())?;
    let stats = vox.read_stats(gpu)?;
    check.passed &= coords == want.coords_padded(&desc) && num == want.num_points_padded(&desc) && stats == want.stats;
    Ok(check)
}
