//! Hilbert-curve keys of voxels (`shaders/hilbert.wgsl`): the first step of the Mamba module's
//! voxel ordering (docs/model.md §4.5).
//!
//! The ordering chain on the GPU is `hilbert` (keys = curve index of each voxel's `(y, x)`) →
//! radix sort of (key, value = voxel number 0..N) pairs, whose sorted values are the permutation
//! `perm` (the original's `inds_curt_to_next = argsort(hil_inds)`) → [`super::permute::gather`]
//! by `perm` (forward branch; `reverse = true` gives the backward branch's reversed sequence) →
//! [`super::permute::scatter`] by the same `perm` back to voxel order (the original's
//! `inds_next_to_curt`, which [`super::permute::invert`] also computes). Keys use `2 * rank` bits
//! (16 for the model's rank 8), so the sort needs only that many key bits. Each BEV cell has one
//! voxel, so keys are distinct and any sort, stable or not, gives the same permutation.

use super::matmul::idx;
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, DType, Gpu, Kernel, Shader, Tensor};

pub const SHADER: Shader = Shader { name: "hilbert", parts: &[include_str!("../../shaders/hilbert.wgsl")] };

shader_params! {
    /// `hilbert.wgsl`'s uniform: `n` coordinate rows, the offsets and the curve's rank (bits per axis).
    pub struct Params { pub n: u32, pub coords_off: u32, pub keys_off: u32, pub rank: u32 }
}

/// Largest supported rank: 2 * 16 bits fill a u32 key.
pub const MAX_RANK: u32 = 16;

/// Key given to a voxel whose `(y, x)` lies outside the `2^rank` grid (sorts last when `rank < 16`).
pub const OUT_OF_GRID: u32 = u32::MAX;

/// The rank the original uses for a BEV grid `width` cells wide: `ceil(log2(width))` (8 for 180).
pub fn rank_for(width: usize) -> u32 {
    width.max(1).next_power_of_two().trailing_zeros()
}

/// `keys[i] = hilbert index of (coords[i, 2], coords[i, 3])` at `rank` for `i < count`, with `coords` an
/// `[capacity, 4]` int32 tensor of `(b, z, y, x)` rows and `keys` a u32 tensor of at least `count` elements.
/// Out-of-grid cells get [`OUT_OF_GRID`]; `count = 0` gives a kernel that does nothing.
pub fn hilbert(gpu: &Gpu, coords: &Tensor, rank: u32, count: usize, keys: &Tensor) -> Result<Kernel> {
    const OP: &str = "hilbert";
    if coords.dtype() != DType::I32 || keys.dtype() != DType::U32 {
        return shape_err(
            OP,
            format!("expects i32 coords and u32 keys, got {:?} and {:?}", coords.dtype(), keys.dtype()),
        );
    }
    let rows = match *coords.shape() {
        [rows, 4] => rows,
        ref s => return shape_err(OP, format!("coords must be [N, 4] (b, z, y, x), got {s:?}")),
    };
    if count > rows || count > keys.numel() {
        return shape_err(OP, format!("count {count} exceeds coords {:?} or keys {:?}", coords.shape(), keys.shape()));
    }
    if rank > MAX_RANK {
        return shape_err(OP, format!("rank {rank} is above {MAX_RANK} (the key is a u32)"));
    }
    idx(OP, coords.offset() + 4 * rows)?;
    let params =
        Params { n: idx(OP, count)?, coords_off: idx(OP, coords.offset())?, keys_off: idx(OP, keys.offset())?, rank };
    let pipeline = gpu.pipeline(&SHADER, "main", &[])?;
    gpu.kernel(format!("{OP}.r{rank}"), pipeline, &params, &[coords, keys], gpu.grid(count.div_ceil(256) as u64)?)
}
