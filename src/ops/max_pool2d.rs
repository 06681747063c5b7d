//! 2-D max pooling, PyTorch semantics (`shaders/max_pool2d.wgsl`).

use super::{check_f32, check_nonempty};
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, Gpu, Kernel, Shader, Tensor};

pub const SHADER: Shader = Shader { name: "max_pool2d", parts: &[include_str!("../../shaders/max_pool2d.wgsl")] };

const OP: &str = "max_pool2d";

shader_params! {
    /// `max_pool2d.wgsl`'s uniform: `n` outputs, the sizes, the window and the offsets.
    pub struct Params {
        pub n: u32,
        pub h: u32,
        pub w: u32,
        pub ho: u32,
        pub wo: u32,
        pub kh: u32,
        pub kw: u32,
        pub sh: u32,
        pub sw: u32,
        pub ph: u32,
        pub pw: u32,
        pub x_off: u32,
        pub out_off: u32,
    }
}

/// Pooling window, stride and zero-based padding, each `[along H, along W]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pool2d {
    pub kernel: [usize; 2],
    pub stride: [usize; 2],
    pub padding: [usize; 2],
}

impl Pool2d {
    /// The ResNet stem's 3x3 stride-2 pooling with padding 1.
    pub const RESNET_STEM: Pool2d = Pool2d { kernel: [3, 3], stride: [2, 2], padding: [1, 1] };

    /// Output `[H_out, W_out]` of an `[h, w]` input: `floor((h + 2p - k) / s) + 1` (PyTorch, `ceil_mode=False`),
    /// or an error for a window PyTorch rejects.
    pub fn output_size(&self, [h, w]: [usize; 2]) -> Result<[usize; 2]> {
        let mut o = [0; 2];
        for d in 0..2 {
            let (k, s, p, n) = (self.kernel[d], self.stride[d], self.padding[d], [h, w][d]);
            if k == 0 || s == 0 || p > k / 2 {
                return shape_err(
                    OP,
                    format!("{self:?}: kernel and stride must be positive, padding at most kernel / 2"),
                );
            }
            if n + 2 * p < k {
                return shape_err(OP, format!("{self:?} does not fit an input of {h}x{w}"));
            }
            o[d] = (n + 2 * p - k) / s + 1;
        }
        Ok(o)
    }
}

/// `out = max_pool2d(x)` over the last two dimensions of `x` (`[C,H,W]` or `[N,C,H,W]`); `out` has
/// `x`'s leading dimensions and the pooled `[H_out, W_out]`. Padding never wins (it counts as -inf).
/// Tensors must not alias.
pub fn max_pool2d(gpu: &Gpu, x: &Tensor, pool: Pool2d, out: &Tensor) -> Result<Kernel> {
    check_f32(OP, &[x, out])?;
    check_nonempty(OP, &[x])?;
    let s = x.shape();
    if s.len() < 2 {
        return shape_err(OP, format!("input of shape {s:?} has no [H, W]"));
    }
    let (h, w) = (s[s.len() - 2], s[s.len() - 1]);
    let [ho, wo] = pool.output_size([h, w])?;
    let mut want = s.to_vec();
    want.truncate(s.len() - 2);
    want.extend([ho, wo]);
    if out.shape() != want {
        return shape_err(OP, format!("output of shape {:?}; {pool:?} of {s:?} gives {want:?}", out.shape()));
    }
    if x.buffer() == out.buffer() {
        return shape_err(OP, "input and output must be different buffers");
    }
    let n = out.numel();
    let pipeline = gpu.pipeline(&SHADER, "main", &[])?;
    let [kh, kw] = pool.kernel;
    let [sh, sw] = pool.stride;
    let [ph, pw] = pool.padding;
    let u = |v: usize| v as u32;
    let params = Params {
        n: u(n),
        h: u(h),
        w: u(w),
        ho: u(ho),
        wo: u(wo),
        kh: u(kh),
        kw: u(kw),
        sh: u(sh),
        sw: u(sw),
        ph: u(ph),
        pw: u(pw),
        x_off: u(x.offset()),
        out_off: u(out.offset()),
    };
    gpu.kernel(format!("{OP}.{kh}x{kw}/{sh}"), pipeline, &params, &[x, out], gpu.grid(n.div_ceil(256) as u64)?)
}
