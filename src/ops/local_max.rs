//! The head's heatmap local-maximum suppression (docs/model.md §6.2, `shaders/local_max.wgsl`).

use super::matmul::idx;
use super::{check_f32, check_nonempty};
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, Gpu, Kernel, Shader, Tensor};
use crate::types::Tol;

pub const SHADER: Shader = Shader { name: "local_max", parts: &[include_str!("../../shaders/local_max.wgsl")] };

/// Classes the skip mask covers.
pub const MAX_CLASSES: usize = 256;

shader_params! {
    /// `local_max.wgsl`'s uniform: the heatmap's size and offsets and the skip mask (one bit per class, 256).
    pub struct Params {
        pub classes: u32,
        pub ny: u32,
        pub nx: u32,
        pub in_off: u32,
        pub out_off: u32,
        pub _p0: u32,
        pub _p1: u32,
        pub _p2: u32,
        pub skip: [[u32; 4]; 2],
    }
}

/// `out = heat * (heat == max3x3(heat))` over `heat [classes, Y, X]`, the 3x3 max defined on interior
/// cells only (border cells become 0); classes listed in `skip` (`head.nms_skip_classes`) pass unchanged.
/// `out` has the same shape and must not alias `heat`.
pub fn local_max(gpu: &Gpu, heat: &Tensor, skip: &[usize], out: &Tensor) -> Result<Kernel> {
    const OP: &str = "local_max";
    check_f32(OP, &[heat, out])?;
    check_nonempty(OP, &[heat, out])?;
    let (classes, ny, nx) = match *heat.shape() {
        [k, y, x] => (k, y, x),
        ref s => return shape_err(OP, format!("heatmap must be [classes, Y, X], got {s:?}")),
    };
    if out.shape() != heat.shape() {
        return shape_err(OP, format!("output {:?} differs from the heatmap {:?}", out.shape(), heat.shape()));
    }
    if classes > MAX_CLASSES {
        return shape_err(OP, format!("{classes} classes (at most {MAX_CLASSES})"));
    }
    let mut params = Params {
        classes: idx(OP, classes)?,
        ny: idx(OP, ny)?,
        nx: idx(OP, nx)?,
        in_off: idx(OP, heat.offset())?,
        out_off: idx(OP, out.offset())?,
        ..bytemuck::Zeroable::zeroed()
    };
    for &k in skip {
        if k >= classes {
            return shape_err(OP, format!("skip class {k} of {classes} classes"));
        }
        params.skip[k / 128][(k / 32) % 4] |= 1 << (k % 32);
    }
    let n = classes * ny * nx;
    idx(OP, heat.offset() + n)?;
    idx(OP, out.offset() + n)?;
    gpu.kernel(
        format!("local_max {classes}x{ny}x{nx}"),
        gpu.pipeline(&SHADER, "main", &[])?,
        &params,
        &[heat, out],
        gpu.grid(n.div_ceil(256) as u64)?,
    )
}

/// Comparisons and copies only: the result is exact.
pub const TOL: Tol = Tol { abs: 0.0, rel: 0.0 };
