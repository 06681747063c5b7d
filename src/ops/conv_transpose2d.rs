//! ConvTranspose2d with kernel = stride and no padding (the BEV decoders), as a GEMM on the matmul
//! cores (`shaders/conv_transpose2d.wgsl`) with the fused epilogue.

use super::check_nonempty;
use super::matmul::{
    exact_div, idx, transpose_padded, Epilogue, MatmulCore, MatmulLaunch, MatmulShaders, WeightStorage,
};
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, DType, Flops, Gpu, Kernel, Tensor};

pub const SHADERS: MatmulShaders = crate::matmul_shaders!("conv_transpose2d", "../../shaders/conv_transpose2d.wgsl");

shader_params! {
    /// `conv_transpose2d.wgsl`'s uniform: sizes, the stride (= kernel) and the offsets of x, out and the residual.
    pub struct Params {
        pub cin: u32,
        pub h: u32,
        pub w: u32,
        pub cout: u32,
        pub s: u32,
        pub x_off: u32,
        pub out_off: u32,
        pub res_off: u32,
    }
}

/// A `ConvTranspose2d(cin, cout, kernel_size=s, stride=s)` with its weight on the GPU.
pub struct ConvTranspose2d {
    pub cin: usize,
    pub cout: usize,
    pub stride: usize,
    weight: Tensor,
    bias: Option<Tensor>,
    core: MatmulCore,
}

impl ConvTranspose2d {
    /// `weight` in PyTorch's `[cin, cout, s, s]` layout (fold a following BatchNorm into it first).
    pub fn new(gpu: &Gpu, cin: usize, cout: usize, s: usize, weight: &[f32], bias: Option<&[f32]>) -> Result<Self> {
        ConvTranspose2d::new_stored(gpu, cin, cout, s, weight, bias, WeightStorage::F32)
    }

    /// [`ConvTranspose2d::new`] with the weight in `storage` (the bias stays f32).
    pub fn new_stored(
        gpu: &Gpu,
        cin: usize,
        cout: usize,
        s: usize,
        weight: &[f32],
        bias: Option<&[f32]>,
        storage: WeightStorage,
    ) -> Result<Self> {
        if cin == 0
            || cout == 0
            || s == 0
            || weight.len() != cin * cout * s * s
            || bias.is_some_and(|b| b.len() != cout)
        {
            return shape_err(
                "conv_transpose2d",
                format!("weight of {} values for [{cin}, {cout}, {s}, {s}] (bias must have {cout})", weight.len()),
            );
        }
        // [cin, cout*s*s] -> [cout*s*s, cin], rows padded with zeros to a multiple of 4 (read as vec4s).
        let m = cout * s * s;
        let (t, kp) = transpose_padded(weight, cin, m, 4);
        Ok(ConvTranspose2d {
            cin,
            cout,
            stride: s,
            weight: storage.upload(gpu, &t, &[m, kp])?,
            bias: bias.map(|b| gpu.upload(b, &[cout])).transpose()?,
            core: MatmulCore::for_gpu(gpu),
        })
    }

    pub fn with_core(mut self, core: MatmulCore) -> Self {
        self.core = core;
        self
    }

    /// `out [cout, h*s, w*s] = epilogue(deconv(x [cin, h, w]) + bias)`; `epi.bias` must be unset.
    pub fn kernel(&self, gpu: &Gpu, x: &Tensor, out: &Tensor, epi: &Epilogue) -> Result<Kernel> {
        const OP: &str = "conv_transpose2d";
        check_nonempty(OP, &[x, out])?;
        let (c, h, w) = match *x.shape() {
            [c, h, w] | [1, c, h, w] => (c, h, w),
            ref s => return shape_err(OP, format!("input must be [C, H, W], got {s:?}")),
        };
        // Only the weight may be f16 (the kernel reads the input as f32).
        if x.dtype() != DType::F32 {
            return shape_err(OP, format!("the input must be f32, got {:?}", x.dtype()));
        }
        let s = self.stride;
        if c != self.cin || out.numel() != self.cout * h * s * w * s {
            return shape_err(
                OP,
                format!(
                    "input {:?} / output {:?} do not fit {}->{} stride {s}",
                    x.shape(),
                    out.shape(),
                    self.cin,
                    self.cout
                ),
            );
        }
        if epi.bias.is_some() {
            return shape_err(OP, "the epilogue bias is the layer's own".to_string());
        }
        let mut epi = epi.clone();
        epi.bias = self.bias.clone();
        let params = Params {
            cin: idx(OP, self.cin)?,
            h: idx(OP, h)?,
            w: idx(OP, w)?,
            cout: idx(OP, self.cout)?,
            s: idx(OP, s)?,
            x_off: idx(OP, x.offset())?,
            out_off: idx(OP, out.offset())?,
            res_off: idx(OP, epi.res_offset())?,
        };
        MatmulLaunch {
            op: OP,
            shaders: &SHADERS,
            core: self.core,
            m: self.cout * s * s,
            n: h * w,
            groups: 1,
            channels: self.cout,
            // x's column groups are whole vec4s when its rows and offset are.
            constants: vec![
                ("A_VEC4", 1.0),
                ("B_VEC4", ((h * w).is_multiple_of(4) && x.offset().is_multiple_of(4)) as u32 as f64),
                exact_div((h * w).max(self.cout * s * s)),
                ("WT_F16", WeightStorage::of(OP, &self.weight)?.constant()),
            ],
            params,
        }
        .kernel(gpu, &self.weight, x, out, &epi)
        .map(|kernel| kernel.with_flops(Flops::Fixed(2 * (self.cout * s * s * h * w * self.cin) as u64)))
    }
}
