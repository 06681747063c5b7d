//! Nearest resize to a given size, PyTorch `F.interpolate(mode='nearest', size=...)`, with a fused
//! add (`shaders/upsample_nearest.wgsl`).

use super::{check_f32, check_nonempty};
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, Gpu, Kernel, Shader, Tensor};

pub const SHADER: Shader =
    Shader { name: "upsample_nearest", parts: &[include_str!("../../shaders/upsample_nearest.wgsl")] };

const OP: &str = "upsample_nearest";

shader_params! {
    /// `upsample_nearest.wgsl`'s uniform: `n` outputs, the sizes, PyTorch's scales and the offsets.
    pub struct Params {
        pub n: u32,
        pub hi: u32,
        pub wi: u32,
        pub ho: u32,
        pub wo: u32,
        pub scale_h: f32,
        pub scale_w: f32,
        pub x_off: u32,
        pub add_off: u32,
        pub out_off: u32,
    }
}

/// `out = nearest(x)` (+ `add` when given; `add` has `out`'s element count). `x` is `[.., H_in, W_in]`,
/// `out` `[.., H_out, W_out]` with the same leading dimensions (any sizes, down-sampling too).
/// Source row `min(floor(oy * (H_in as f32 / H_out as f32)), H_in - 1)`, likewise columns.
/// Tensors must not alias.
pub fn upsample_nearest(gpu: &Gpu, x: &Tensor, add: Option<&Tensor>, out: &Tensor) -> Result<Kernel> {
    launch(gpu, x, add, out, add.map_or(0, |_| 1))
}

/// `out += nearest(x)` in place: the FPN top-down step `lat[i-1] += upsample(lat[i])`.
pub fn upsample_nearest_accumulate(gpu: &Gpu, x: &Tensor, out: &Tensor) -> Result<Kernel> {
    launch(gpu, x, None, out, 2)
}

fn launch(gpu: &Gpu, x: &Tensor, add: Option<&Tensor>, out: &Tensor, mode: u32) -> Result<Kernel> {
    check_f32(OP, &[x, out])?;
    check_nonempty(OP, &[x, out])?;
    let (s, o) = (x.shape(), out.shape());
    if s.len() < 2 || o.len() != s.len() || o[..o.len() - 2] != s[..s.len() - 2] {
        return shape_err(OP, format!("input {s:?} and output {o:?} must be [.., H, W] with equal leading dims"));
    }
    let (hi, wi, ho, wo) = (s[s.len() - 2], s[s.len() - 1], o[o.len() - 2], o[o.len() - 1]);
    if let Some(a) = add {
        check_f32(OP, &[a])?;
        if a.numel() != out.numel() {
            return shape_err(OP, format!("add {:?} must have the output's shape {o:?}", a.shape()));
        }
        if a.buffer() == out.buffer() {
            return shape_err(OP, "add and output must be different buffers (use upsample_nearest_accumulate)");
        }
    }
    if x.buffer() == out.buffer() {
        return shape_err(OP, "input and output must be different buffers");
    }
    // PyTorch's scale: the input size over the output size, in f32.
    let (scale_h, scale_w) = (hi as f32 / ho as f32, wi as f32 / wo as f32);
    let n = out.numel();
    let params = Params {
        n: n as u32,
        hi: hi as u32,
        wi: wi as u32,
        ho: ho as u32,
        wo: wo as u32,
        scale_h,
        scale_w,
        x_off: x.offset() as u32,
        add_off: add.map_or(0, |a| a.offset()) as u32,
        out_off: out.offset() as u32,
    };
    let pipeline = gpu.pipeline(&SHADER, "main", &[("MODE", mode as f64)])?;
    let label = format!("{OP}.{}", ["plain", "add", "accumulate"][mode as usize]);
    gpu.kernel(label, pipeline, &params, &[x, add.unwrap_or(x), out], gpu.grid(n.div_ceil(256) as u64)?)
}
