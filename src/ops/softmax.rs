//! Softmax along one axis, optionally over a range of it (`shaders/softmax.wgsl`).
//!
//! The depth net's softmax over the first D channels of a `[C,H,W]` map is `softmax_range(x, 0,
//! 0..D, out)` (one invocation per pixel, coalesced); DCNv3's softmax over the 9 points of each
//! group in channels-last `[H*W*G, 9]` is `softmax(x, 1, out)` (one invocation per row, in registers).

use std::ops::Range;

use super::rows::{RowPlan, REDUCE_SUBGROUP, REDUCE_WORKGROUP};
use super::{check_f32, check_nonempty};
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, Gpu, Kernel, Shader, Tensor};

const SRC: &str = include_str!("../../shaders/softmax.wgsl");
/// Team reductions with subgroup operations.
pub const SHADER: Shader = Shader { name: "softmax", parts: &[REDUCE_SUBGROUP, SRC] };
/// Team reductions through workgroup memory (devices without fixed-size subgroups).
pub const SHADER_PORTABLE: Shader = Shader { name: "softmax.portable", parts: &[REDUCE_WORKGROUP, SRC] };

const OP: &str = "softmax";

shader_params! {
    /// `softmax.wgsl`'s uniform: `lines` of `len` values `inner` apart, each side's offset and outer stride.
    pub struct Params {
        pub lines: u32,
        pub len: u32,
        pub inner: u32,
        pub x_off: u32,
        pub x_stride: u32,
        pub out_off: u32,
        pub out_stride: u32,
    }
}

/// `out = softmax(x)` along `axis` of `x`'s shape. `out` has `x`'s element count; tensors must not alias.
pub fn softmax(gpu: &Gpu, x: &Tensor, axis: usize, out: &Tensor) -> Result<Kernel> {
    let a = x.shape().get(axis).copied().unwrap_or(0);
    softmax_range(gpu, x, axis, 0..a, out)
}

/// Softmax along `axis` over the elements `range` of that axis only: with `x` seen as
/// `[outer, A, inner]`, `out[o, c, i] = exp(x[o, c, i] - m) / sum_{c' in range} exp(x[o, c', i] - m)`
/// for `c` in `range`. `out` is either the full `[outer, A, inner]` (by element count; elements
/// outside `range` are not written) or the compact `[outer, len, inner]`. Tensors must not alias.
pub fn softmax_range(gpu: &Gpu, x: &Tensor, axis: usize, range: Range<usize>, out: &Tensor) -> Result<Kernel> {
    check_f32(OP, &[x, out])?;
    check_nonempty(OP, &[x, out])?;
    let shape = x.shape();
    if axis >= shape.len() {
        return shape_err(OP, format!("axis {axis} of a tensor of shape {shape:?}"));
    }
    let (outer, a, inner) =
        (shape[..axis].iter().product::<usize>(), shape[axis], shape[axis + 1..].iter().product::<usize>());
    if range.start >= range.end || range.end > a {
        return shape_err(OP, format!("range {range:?} of axis {axis} (size {a}) of shape {shape:?}"));
    }
    let len = range.len();
    let (out_a, out_c0) = if out.numel() == outer * a * inner {
        (a, range.start)
    } else if out.numel() == outer * len * inner {
        (len, 0)
    } else {
        return shape_err(
            OP,
            format!(
                "output of shape {:?} is neither the input {shape:?} nor its range {range:?} of axis {axis}",
                out.shape()
            ),
        );
    };
    if x.buffer() == out.buffer() {
        return shape_err(OP, "input and output must be different buffers");
    }
    let lines = outer * inner;
    let params = Params {
        lines: lines as u32,
        len: len as u32,
        inner: inner as u32,
        x_off: (x.offset() + range.start * inner) as u32,
        x_stride: (a * inner) as u32,
        out_off: (out.offset() + out_c0 * inner) as u32,
        out_stride: (out_a * inner) as u32,
    };
    if inner == 1 {
        let plan = RowPlan::new(gpu, len);
        let pipeline = gpu.pipeline(plan.shader(&SHADER, &SHADER_PORTABLE), "rows", &plan.constants())?;
        let label = format!("{OP}.rows[team {} x {}]", plan.team, plan.per);
        gpu.kernel(label, pipeline, &params, &[x, out], plan.grid(gpu, lines)?)
    } else {
        const WG: usize = 64;
        let pipeline = gpu.pipeline(&SHADER_PORTABLE, "columns", &[("WG", WG as f64)])?;
        gpu.kernel(format!("{OP}.columns"), pipeline, &params, &[x, out], gpu.grid(lines.div_ceil(WG) as u64)?)
    }
}
