//! The SVDB position-embedding input (ARCHITECTURE.md §4.5, `shaders/svdb_pos.wgsl`): for each voxel
//! `(b, z, y, x)` the 8 numbers `y//P, x//P, y%P, x%P, (y+P/2)//P, (x+P/2)//P, (y+P/2)%P, (x+P/2)%P`
//! (`P = pos_embed_period`) that the `pos_embed` MLP reads, as f32 rows `[N, 8]`.

use super::matmul::idx;
use super::{run_check, Check};
use crate::error::{shape_err, Result};
use crate::gpu::{DType, Gpu, Kernel, Shader, Tensor};
use crate::reference::{svdb_pos::svdb_pos_input, Rng, Tol};

pub const SHADER: Shader = Shader { name: "svdb_pos", parts: &[include_str!("../../shaders/svdb_pos.wgsl")] };

const OP: &str = "svdb_pos";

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
    let params = [idx(OP, count)?, idx(OP, coords.offset())?, idx(OP, pos.offset())?, period as u32];
    let pipeline = gpu.pipeline(&SHADER, "main", &[])?;
    gpu.kernel(format!("{OP}.p{period}"), pipeline, &params, &[coords, pos], gpu.grid(count.div_ceil(256) as u64)?)
}

/// 3000 random voxels of a 180 x 180 grid, period 12, exactly.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let (n, width, period) = (3000, 180, 12);
    let mut rng = Rng::new(23);
    let coords: Vec<i32> =
        (0..n).flat_map(|_| [0, 0, rng.below(width as u64) as i32, rng.below(width as u64) as i32]).collect();
    let ct = gpu.upload(&coords, &[n, 4])?;
    let pos = gpu.zeros(&[n, 8], DType::F32)?;
    let k = svdb_pos(gpu, &ct, n, period, &pos)?;
    let want = svdb_pos_input(&coords, period as i32);
    run_check(gpu, &format!("svdb pos input [{n}]"), &[&k], &pos, &want, Tol { abs: 0.0, rel: 0.0 })
}
