//! SVDB sequence helpers (docs/model.md §4.5):
//! - [`svdb_pos`] (`shaders/svdb_pos.wgsl`): for each voxel `(b, z, y, x)` the 8 numbers
//!   `y//P, x//P, y%P, x%P, (y+P/2)//P, (x+P/2)//P, (y+P/2)%P, (x+P/2)%P` (`P = pos_embed_period`) that
//!   the `pos_embed` MLP reads, as f32 rows `[N, 8]`;
//! - [`branch_keys`] (`shaders/svdb_branch_keys.wgsl`): from the Hilbert keys and the voxel count on
//!   the GPU, the sort keys that order the forward branch's sequence (Hilbert order) and the backward
//!   branch's (reversed), the valid voxels first and the padding rows last, so that both branches run
//!   at capacity without a host count (each Mamba branch is causal: rows after the valid ones change
//!   nothing before them).

use super::matmul::idx;
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, DType, Gpu, Kernel, Shader, Tensor};

pub const POS_SHADER: Shader = Shader { name: "svdb_pos", parts: &[include_str!("../../shaders/svdb_pos.wgsl")] };
pub const KEYS_SHADER: Shader =
    Shader { name: "svdb_branch_keys", parts: &[include_str!("../../shaders/svdb_branch_keys.wgsl")] };

const OP: &str = "svdb_pos";

shader_params! {
    /// `svdb_pos.wgsl`'s uniform: `n` coordinate rows, the offsets and the window period.
    pub struct PosParams { pub n: u32, pub coords_off: u32, pub pos_off: u32, pub period: u32 }
}

shader_params! {
    /// `svdb_branch_keys.wgsl`'s uniform: the rows, the count's and keys' offsets and the key bits.
    pub struct KeysParams { pub cap: u32, pub count_off: u32, pub keys_off: u32, pub bits: u32 }
}

/// `pos [>= count, 8]` f32 from the first `count` rows of `coords [cap, 4]` i32, period `period`.
pub fn svdb_pos(gpu: &Gpu, coords: &Tensor, count: usize, period: usize, pos: &Tensor) -> Result<Kernel> {
    if coords.dtype() != DType::I32 || pos.dtype() != DType::F32 {
        return shape_err(
            OP,
            format!("expects i32 coords and f32 pos, got {:?} and {:?}", coords.dtype(), pos.dtype()),
        );
    }
    let rows = match *coords.shape() {
        [rows, 4] => rows,
        ref s => return shape_err(OP, format!("coords must be [N, 4] (b, z, y, x), got {s:?}")),
    };
    if count > rows || 8 * count > pos.numel() {
        return shape_err(OP, format!("count {count} exceeds coords {:?} or pos {:?}", coords.shape(), pos.shape()));
    }
    if period == 0 || period > i32::MAX as usize / 2 {
        return shape_err(OP, format!("period {period} must be positive"));
    }
    idx(OP, coords.offset() + 4 * rows)?;
    idx(OP, pos.offset() + pos.numel())?;
    let params = PosParams {
        n: idx(OP, count)?,
        coords_off: idx(OP, coords.offset())?,
        pos_off: idx(OP, pos.offset())?,
        period: period as u32,
    };
    let pipeline = gpu.pipeline(&POS_SHADER, "main", &[])?;
    gpu.kernel(format!("{OP}.p{period}"), pipeline, &params, &[coords, pos], gpu.grid(count.div_ceil(256) as u64)?)
}

/// For `i < cap` (the rows of `keys`, `fwd`, `bwd`, all u32) with `n = min(count[0], cap)` read on the
/// GPU and `m = 2^bits - 1`: `fwd[i] = keys[i] & m`, `bwd[i] = m - (keys[i] & m)` for `i < n`, both
/// `2^bits` after. A stable ascending sort on `bits + 1` key bits then orders each branch.
pub fn branch_keys(gpu: &Gpu, keys: &Tensor, count: &Tensor, bits: u32, fwd: &Tensor, bwd: &Tensor) -> Result<Kernel> {
    let cap = keys.numel();
    for (t, what) in [(keys, "keys"), (count, "count"), (fwd, "fwd"), (bwd, "bwd")] {
        if t.dtype() != DType::U32 {
            return shape_err(OP, format!("{what} must be u32, got {:?}", t.dtype()));
        }
    }
    if fwd.numel() != cap || bwd.numel() != cap || fwd.offset() != 0 || bwd.offset() != 0 || count.numel() == 0 {
        return shape_err(
            OP,
            format!("keys {:?}, fwd {:?}, bwd {:?}, count {:?}", keys.shape(), fwd.shape(), bwd.shape(), count.shape()),
        );
    }
    if fwd.buffer() == bwd.buffer() {
        return shape_err(OP, "fwd and bwd must be different buffers");
    }
    if !(1..=31).contains(&bits) {
        return shape_err(OP, format!("bits must be 1..=31 (the padding key 2^bits is a u32), got {bits}"));
    }
    idx(OP, keys.offset() + cap)?;
    let params =
        KeysParams { cap: idx(OP, cap)?, count_off: idx(OP, count.offset())?, keys_off: idx(OP, keys.offset())?, bits };
    let pipeline = gpu.pipeline(&KEYS_SHADER, "main", &[])?;
    gpu.kernel(
        format!("{OP}.branch_keys"),
        pipeline,
        &params,
        &[count, keys, fwd, bwd],
        gpu.grid(cap.div_ceil(256) as u64)?,
    )
}
