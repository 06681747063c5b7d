//! Element-wise maps and binary ops with a fused activation (`shaders/elementwise.wgsl`).

use super::{check_f32, check_nonempty, run_check, Check};
use crate::error::{shape_err, Result};
use crate::gpu::DType;
use crate::gpu::{shader_params, Gpu, Kernel, Shader, Tensor, ACTIVATION};
use crate::reference::{elementwise as reference, Rng, Tol};

pub const SHADER: Shader =
    Shader { name: "elementwise", parts: &[ACTIVATION, include_str!("../../shaders/elementwise.wgsl")] };

shader_params! {
    /// `elementwise.wgsl`'s uniform: `n` elements, the offsets, and b's broadcast (`b[(i / b_inner) % b_len]`).
    pub struct Params { pub n: u32, pub a_off: u32, pub b_off: u32, pub out_off: u32, pub b_inner: u32, pub b_len: u32 }
}

/// Activation codes shared by every shader with an activation epilogue (`shaders/activation.wgsl`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Act {
    None = 0,
    Relu = 1,
    /// Exact (erf) GELU.
    Gelu = 2,
    Silu = 3,
    Sigmoid = 4,
    /// PyTorch's softplus (linear above 20).
    Softplus = 5,
    Exp = 6,
}

impl Act {
    pub const ALL: [Act; 7] = [Act::None, Act::Relu, Act::Gelu, Act::Silu, Act::Sigmoid, Act::Softplus, Act::Exp];
    /// The override constant value.
    pub fn code(self) -> f64 {
        self as u32 as f64
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BinaryOp {
    /// `a` alone (a unary map).
    Left = 0,
    Add = 1,
    Mul = 2,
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

/// GELU and a broadcast add on random input against the reference.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(7);
    let (c, hw) = (64, 1000);
    let a = rng.vec(c * hw, -4.0, 4.0);
    let b = rng.vec(c, -1.0, 1.0);
    let (at, bt) = (gpu.upload(&a, &[c, hw])?, gpu.upload(&b, &[c])?);
    let out = gpu.zeros(&[c, hw], DType::F32)?;
    let k = binary(gpu, BinaryOp::Add, Act::Gelu, &at, &bt, hw, &out)?;
    let want = reference::elementwise(BinaryOp::Add, Act::Gelu, &a, &b, hw);
    run_check(gpu, "elementwise add+gelu [64,1000]", &[&k], &out, &want, Tol { abs: 2e-6, rel: 2e-6 })
}
