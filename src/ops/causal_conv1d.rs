//! Causal depthwise conv1d along the sequence with a fused activation (mamba-ssm 1.1.2
//! `causal_conv1d_fn`, batch 1; `shaders/causal_conv1d.wgsl`). In a Mamba block it reads the x half of
//! `in_proj`'s output (`MatView::columns(xz, 0, d_inner)`) and feeds the selective scan.

use super::elementwise::Act;
use super::seq::{LenBuffer, MatView, SeqLen};
use crate::error::{shape_err, Error, Result};
use crate::gpu::{shader_params, DType, Gpu, Kernel, Shader, Tensor, ACTIVATION};

pub const SHADER: Shader =
    Shader { name: "causal_conv1d", parts: &[ACTIVATION, include_str!("../../shaders/causal_conv1d.wgsl")] };

const OP: &str = "causal_conv1d";

shader_params! {
    /// `causal_conv1d.wgsl`'s uniform: the sequence capacity, channels, and the views' offsets and row strides.
    pub struct Params {
        pub l_max: u32,
        pub d: u32,
        pub len_off: u32,
        pub x_off: u32,
        pub x_ld: u32,
        pub w_off: u32,
        pub bias_off: u32,
        pub out_off: u32,
        pub out_ld: u32,
    }
}
/// The widest kernel the shader keeps in registers.
pub const MAX_KERNEL: usize = 8;
/// Steps per thread.
const TB: usize = 16;
const WG: usize = 64;

/// A prepared conv1d: its kernel, bound to its tensors, for sequences up to the rows of `x`.
#[derive(Debug)]
pub struct CausalConv1d {
    kernel: Kernel,
    len: LenBuffer,
    capacity: usize,
}

impl CausalConv1d {
    /// `out[t,d] = act(bias[d] + sum_j weight[d,0,j] * x[t-k+1+j, d])` for `t < len`, zero input before
    /// t = 0. `x`, `out`: `[L_max, D]` (out must not share x's buffer); `weight`: `[D, 1, k]` (or `[D, k]`),
    /// `bias`: `[D]`.
    pub fn new(
        gpu: &Gpu,
        x: MatView,
        weight: &Tensor,
        bias: &Tensor,
        out: MatView,
        len: SeqLen,
        act: Act,
    ) -> Result<CausalConv1d> {
        let (l_max, d) = (x.rows, x.cols);
        if l_max == 0 || d == 0 {
            return shape_err(OP, format!("empty x [{l_max}, {d}]"));
        }
        let k = match *weight.shape() {
            [wd, 1, k] | [wd, k] if wd == d => k,
            _ => return shape_err(OP, format!("weight must be [D={d}, 1, k], got {:?}", weight.shape())),
        };
        if k == 0 || k > MAX_KERNEL {
            return shape_err(OP, format!("kernel width {k} must be 1..={MAX_KERNEL}"));
        }
        for (t, what) in [(weight, "weight"), (bias, "bias")] {
            if t.dtype() != DType::F32 {
                return shape_err(OP, format!("{what} must be f32, got {:?}", t.dtype()));
            }
        }
        if bias.shape() != [d] {
            return shape_err(OP, format!("bias must be [{d}], got {:?}", bias.shape()));
        }
        x.check(OP, "x", l_max, d)?;
        out.check(OP, "out", l_max, d)?;
        if [x.tensor, weight, bias].iter().any(|t| std::ptr::eq(t.buffer(), out.tensor.buffer())) {
            return Err(Error::Invalid(format!("{OP}: out must not share a buffer with an input")));
        }
        for v in [&x, &out] {
            if (v.start() + l_max * v.stride) as u64 > u32::MAX as u64 {
                return Err(Error::Invalid(format!("{OP}: a view reaches past 2^32 elements")));
            }
        }
        let len = LenBuffer::new(gpu, OP, len, l_max)?;
        let pipeline = gpu.pipeline(&SHADER, "main", &[("K", k as f64), ("TB", TB as f64), ("ACT", act.code())])?;
        let params = Params {
            l_max: l_max as u32,
            d: d as u32,
            len_off: len.tensor.offset() as u32,
            x_off: x.start() as u32,
            x_ld: x.stride as u32,
            w_off: weight.offset() as u32,
            bias_off: bias.offset() as u32,
            out_off: out.start() as u32,
            out_ld: out.stride as u32,
        };
        let grid = gpu.grid((l_max.div_ceil(TB) * d.div_ceil(WG)) as u64)?;
        let kernel = gpu.kernel(
            format!("{OP} L{l_max}xD{d}xk{k}.{act:?}"),
            pipeline,
            &params,
            &[&len.tensor, x.tensor, weight, bias, out.tensor],
            grid,
        )?;
        Ok(CausalConv1d { kernel, len, capacity: l_max })
    }

    pub fn kernel(&self) -> &Kernel {
        &self.kernel
    }

    /// Sets the sequence length of the following runs (only for [`SeqLen::Fixed`]).
    pub fn set_len(&self, gpu: &Gpu, l: usize) -> Result<()> {
        self.len.set(gpu, OP, l)
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }
}
