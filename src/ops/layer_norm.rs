//! LayerNorm over the last dimension with a fused activation (`shaders/layer_norm.wgsl`).

use super::elementwise::Act;
use super::rows::{check_norm_output, RowPlan, REDUCE_SUBGROUP, REDUCE_WORKGROUP};
use super::{check_f32, check_nonempty};
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, Gpu, Kernel, Shader, Tensor, ACTIVATION};

const SRC: &str = include_str!("../../shaders/layer_norm.wgsl");
/// Team reductions with subgroup operations.
pub const SHADER: Shader = Shader { name: "layer_norm", parts: &[ACTIVATION, REDUCE_SUBGROUP, SRC] };
/// Team reductions through workgroup memory (devices without fixed-size subgroups).
pub const SHADER_PORTABLE: Shader = Shader { name: "layer_norm.portable", parts: &[ACTIVATION, REDUCE_WORKGROUP, SRC] };

const OP: &str = "layer_norm";

shader_params! {
    /// `layer_norm.wgsl`'s uniform: rows of `c` channels, the offsets, eps and rows per team.
    pub struct Params {
        pub rows: u32,
        pub c: u32,
        pub x_off: u32,
        pub out_off: u32,
        pub w_off: u32,
        pub b_off: u32,
        pub eps: f32,
        pub iters: u32,
    }
}

/// `out = act(LayerNorm(x) * weight + bias)` over the last dimension `C` of `x` (channels-last
/// `[rows, C]`, any leading shape); `weight` and `bias` hold `C` values, `out` as many as `x`.
/// The variance is the biased one, as `torch.nn.LayerNorm`. Tensors must not alias.
pub fn layer_norm(
    gpu: &Gpu,
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    eps: f32,
    act: Act,
    out: &Tensor,
) -> Result<Kernel> {
    check_f32(OP, &[x, weight, bias, out])?;
    check_nonempty(OP, &[x, out])?;
    let c = x.shape().last().copied().unwrap_or(1);
    if weight.numel() != c || bias.numel() != c {
        return shape_err(
            OP,
            format!(
                "weight {:?} and bias {:?} must hold the {c} channels of the input {:?}",
                weight.shape(),
                bias.shape(),
                x.shape()
            ),
        );
    }
    check_norm_output(OP, x, out, eps)?;
    let rows = x.numel() / c;
    let plan = RowPlan::new(gpu, c);
    let iters = plan.norm_iters(rows);
    let mut constants = plan.constants();
    constants.push(("ACT", act.code()));
    let pipeline = gpu.pipeline(plan.shader(&SHADER, &SHADER_PORTABLE), "main", &constants)?;
    let params = Params {
        rows: rows as u32,
        c: c as u32,
        x_off: x.offset() as u32,
        out_off: out.offset() as u32,
        w_off: weight.offset() as u32,
        b_off: bias.offset() as u32,
        eps,
        iters: iters as u32,
    };
    let label = format!("{OP}.{act:?}[team {} x {}, {iters} rows]", plan.team, plan.per);
    gpu.kernel(label, pipeline, &params, &[x, weight, bias, out], plan.grid_iters(gpu, rows, iters)?)
}
