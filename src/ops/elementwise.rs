//! Element-wise maps and binary ops with a fused activation (`shaders/elementwise.wgsl`).

use super::{check_f32, check_nonempty};
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, Gpu, Kernel, Shader, Tensor, ACTIVATION};
pub use crate::types::act::{Act, BinaryOp};

pub const SHADER: Shader =
    Shader { name: "elementwise", parts: &[ACTIVATION, include_str!("../../shaders/elementwise.wgsl")] };

shader_params! {
    /// `elementwise.wgsl`'s uniform: `n` elements, the offsets, and b's broadcast (`b[(i / b_inner) % b_len]`).
    pub struct Params { pub n: u32, pub a_off: u32, pub b_off: u32, pub out_off: u32, pub b_inner: u32, pub b_len: u32 }
}

/// `out = act(x)`. Tensors must not alias.
pub fn map(gpu: &Gpu, act: Act, x: &Tensor, out: &Tensor) -> Result<Kernel> {
    launch(gpu, BinaryOp::Left, act, x, x, 1, out)
}

/// `out[i] = act(a[i] op b[(i / b_inner) % len(b)])`: same shape with `b_inner = 1`, a per-channel
/// NCHW vector with `b_inner = H*W`. Tensors must not alias.
pub fn binary(
    gpu: &Gpu,
    op: BinaryOp,
    act: Act,
    a: &Tensor,
    b: &Tensor,
    b_inner: usize,
    out: &Tensor,
) -> Result<Kernel> {
    if op == BinaryOp::Left {
        return map(gpu, act, a, out);
    }
    launch(gpu, op, act, a, b, b_inner, out)
}

fn launch(gpu: &Gpu, op: BinaryOp, act: Act, a: &Tensor, b: &Tensor, b_inner: usize, out: &Tensor) -> Result<Kernel> {
    const OP: &str = "elementwise";
    check_f32(OP, &[a, b, out])?;
    check_nonempty(OP, &[a, b, out])?;
    let n = a.numel();
    if out.numel() != n {
        return shape_err(OP, format!("output has {} elements, input {:?} has {n}", out.numel(), a.shape()));
    }
    if op != BinaryOp::Left && (b_inner == 0 || !n.is_multiple_of(b_inner * b.numel())) {
        return shape_err(
            OP,
            format!("b of {} elements with inner stride {b_inner} does not tile a of {:?}", b.numel(), a.shape()),
        );
    }
    let pipeline = gpu.pipeline(&SHADER, "main", &[("OP", op as u32 as f64), ("ACT", act.code())])?;
    let params = Params {
        n: n as u32,
        a_off: a.offset() as u32,
        b_off: b.offset() as u32,
        out_off: out.offset() as u32,
        b_inner: b_inner as u32,
        b_len: b.numel() as u32,
    };
    gpu.kernel(format!("{OP}.{op:?}.{act:?}"), pipeline, &params, &[a, b, out], gpu.grid(n.div_ceil(256) as u64)?)
}
