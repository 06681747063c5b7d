//! 2-D convolution, NCHW, batch 1: kernel, stride, padding, dilation and groups, with the fused
//! epilogue. Dense and wide-group convolutions run as an implicit GEMM on the matmul cores
//! (`shaders/conv2d.wgsl`); groups of few output channels (depthwise) run `shaders/conv2d_direct.wgsl`.
//! On the subgroup core two shapes get their own path: kernels 3 wide with stride 1 and padding 1 along x
//! run `shaders/conv2d_row3.wgsl` (input loads shared by the 3 horizontal taps), and 1x1 convolutions
//! with stride 1 and no padding run as a plain GEMM (`ops::gemm`, B read as vec4s).

use super::check_nonempty;
use super::gemm::{gemm, ChannelAxis, GemmDesc};
use super::matmul::{
    epilogue_kernel, exact_div, idx, Epilogue, MatmulCore, MatmulLaunch, MatmulShaders, WeightStorage, EPILOGUE, PACKED,
};
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, DType, Flops, Gpu, Kernel, Shader, Tensor, ACTIVATION};
pub use crate::types::conv2d::Conv2dDesc;
use crate::types::Tol;

pub const SHADERS: MatmulShaders = crate::matmul_shaders!("conv2d", "../../shaders/conv2d.wgsl");
pub const DIRECT_SHADER: Shader = Shader {
    name: "conv2d_direct",
    parts: &[ACTIVATION, EPILOGUE, PACKED, include_str!("../../shaders/conv2d_direct.wgsl")],
};

pub const ROW3_SHADER: Shader = Shader {
    name: "conv2d_row3",
    parts: &[ACTIVATION, EPILOGUE, PACKED, include_str!("../../shaders/conv2d_row3.wgsl")],
};

shader_params! {
    /// The uniform of `conv2d.wgsl`, `conv2d_direct.wgsl` and `conv2d_row3.wgsl`: sizes, kernel, stride,
    /// padding, dilation, groups and the offsets of x, out and the residual.
    pub struct Params {
        pub cin: u32,
        pub h: u32,
        pub w: u32,
        pub cout: u32,
        pub ho: u32,
        pub wo: u32,
        pub kh: u32,
        pub kw: u32,
        pub sh: u32,
        pub sw: u32,
        pub ph: u32,
        pub pw: u32,
        pub dh: u32,
        pub dw: u32,
        pub groups: u32,
        pub x_off: u32,
        pub out_off: u32,
        pub res_off: u32,
    }
}

/// Groups with fewer output channels than this use the direct kernel, when they are grouped
/// (depthwise) or their dot products are this short (the 1x1 image normalisation, 3 terms). Others take
/// the implicit GEMM even with few output channels: for the head's 10-class heatmap conv (256->10 3x3
/// at 180x180, 2304 terms) its idle tile rows cost ~10x less than the direct kernel's scalar loop
/// (CHANGELOG.md, "Dense kernels").
const DIRECT_BELOW: usize = 16;

/// How the weight is stored on the GPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Layout {
    /// PyTorch's `[cout, cg, kh, kw]` (the direct kernel).
    Direct,
    /// `[cout, kh*kw*cg padded to a multiple of 4]`, k = (ky*kw + kx)*cg + ci (the implicit GEMM).
    Im2col,
    /// `[cout, kh, cgp, 4]`: tap kx in lane kx, cg padded to a multiple of 8 (`conv2d_row3.wgsl`).
    Row3,
}

/// A convolution with its weights on the GPU, in the layout its kernel reads.
pub struct Conv2d {
    pub desc: Conv2dDesc,
    weight: Tensor,
    bias: Option<Tensor>,
    core: Option<MatmulCore>,
    layout: Layout,
}

impl Conv2d {
    /// `weight` in PyTorch's `[cout, cin/groups, kh, kw]` layout (fold any BatchNorm into it first).
    pub fn new(gpu: &Gpu, desc: Conv2dDesc, weight: &[f32], bias: Option<&[f32]>) -> Result<Conv2d> {
        Conv2d::new_on(gpu, desc, weight, bias, MatmulCore::for_gpu(gpu))
    }

    /// [`Conv2d::new`] for a given matmul core: the weight is laid out for the kernels that core runs
    /// (the row3 layout only for the subgroup core).
    pub fn new_on(
        gpu: &Gpu,
        desc: Conv2dDesc,
        weight: &[f32],
        bias: Option<&[f32]>,
        core: MatmulCore,
    ) -> Result<Conv2d> {
        Conv2d::new_stored(gpu, desc, weight, bias, core, WeightStorage::F32)
    }

    /// [`Conv2d::new_on`] with the weight in `storage` (every layout, the direct kernel's too; the bias
    /// stays f32).
    pub fn new_stored(
        gpu: &Gpu,
        desc: Conv2dDesc,
        weight: &[f32],
        bias: Option<&[f32]>,
        core: MatmulCore,
        storage: WeightStorage,
    ) -> Result<Conv2d> {
        desc.validate()?;
        let [kh, kw] = desc.kernel;
        let cg = desc.cin / desc.groups;
        if weight.len() != desc.cout * cg * kh * kw || bias.is_some_and(|b| b.len() != desc.cout) {
            return shape_err(
                "conv2d",
                format!(
                    "weight of {} values for [{}, {cg}, {kh}, {kw}] (or a bias not of {})",
                    weight.len(),
                    desc.cout,
                    desc.cout
                ),
            );
        }
        let short = cg * kh * kw < DIRECT_BELOW;
        let layout = if desc.cout / desc.groups < DIRECT_BELOW && (desc.groups > 1 || short) {
            Layout::Direct
        } else if core == MatmulCore::Subgroup && desc.is_row3() {
            Layout::Row3
        } else {
            Layout::Im2col
        };
        let weight = match layout {
            Layout::Direct => storage.upload(gpu, weight, &[desc.cout, cg, kh, kw])?,
            Layout::Im2col => {
                // [cout, cg, kh, kw] -> [cout, kh, kw, cg]: the implicit GEMM's k runs over ci fastest;
                // rows padded with zeros to a multiple of 4 so the kernel reads them as vec4s.
                let kp = (kh * kw * cg).next_multiple_of(4);
                let mut t = vec![0.0; desc.cout * kp];
                for co in 0..desc.cout {
                    for ci in 0..cg {
                        for tap in 0..kh * kw {
                            t[co * kp + tap * cg + ci] = weight[(co * cg + ci) * kh * kw + tap];
                        }
                    }
                }
                storage.upload(gpu, &t, &[desc.cout, kp])?
            }
            Layout::Row3 => {
                // [cout, cg, kh, 3] -> [cout, kh, cgp, 4], zeros in lane 3 and in the padded channels.
                let cgp = cg.next_multiple_of(8);
                let mut t = vec![0.0; desc.cout * kh * cgp * 4];
                for co in 0..desc.cout {
                    for ci in 0..cg {
                        for ky in 0..kh {
                            for kx in 0..3 {
                                t[((co * kh + ky) * cgp + ci) * 4 + kx] = weight[((co * cg + ci) * kh + ky) * 3 + kx];
                            }
                        }
                    }
                }
                storage.upload(gpu, &t, &[desc.cout, kh * cgp * 4])?
            }
        };
        let bias = bias.map(|b| gpu.upload(b, &[desc.cout])).transpose()?;
        let core = (layout != Layout::Direct).then_some(core);
        Ok(Conv2d { desc, weight, bias, core, layout })
    }

    /// Forces a matmul core (implicit-GEMM convolutions only); the weight keeps the layout chosen at
    /// construction, which every core can read (see [`Conv2d::new_on`]).
    pub fn with_core(mut self, core: MatmulCore) -> Conv2d {
        if self.core.is_some() {
            self.core = Some(core);
        }
        self
    }

    /// `out [cout, ho, wo] = epilogue(conv(x [cin, h, w]) + bias)`; `epi.bias` must be unset. The
    /// kernel carries its FLOPs (2 x the multiply-adds) for the profile.
    pub fn kernel(&self, gpu: &Gpu, x: &Tensor, out: &Tensor, epi: &Epilogue) -> Result<Kernel> {
        let kernel = self.launch(gpu, x, out, epi)?;
        let d = &self.desc;
        let flops = 2 * (out.numel() * (d.cin / d.groups) * d.kernel[0] * d.kernel[1]) as u64;
        Ok(kernel.with_flops(Flops::Fixed(flops)))
    }

    /// [`Conv2d::kernel`] on the path that fits the shapes and the core.
    fn launch(&self, gpu: &Gpu, x: &Tensor, out: &Tensor, epi: &Epilogue) -> Result<Kernel> {
        const OP: &str = "conv2d";
        check_nonempty(OP, &[x, out])?;
        let d = &self.desc;
        let (c, h, w) = match *x.shape() {
            [c, h, w] | [1, c, h, w] => (c, h, w),
            ref s => return shape_err(OP, format!("input must be [C, H, W], got {s:?}")),
        };
        // Only the weight may be f16 (the kernels read the input as f32).
        if x.dtype() != DType::F32 {
            return shape_err(OP, format!("the input must be f32, got {:?}", x.dtype()));
        }
        let (ho, wo) = d.out_size(h, w)?;
        if c != d.cin || out.numel() != d.cout * ho * wo {
            return shape_err(
                OP,
                format!(
                    "input {:?} / output {:?} do not fit {d:?} (expected output [{}, {ho}, {wo}])",
                    x.shape(),
                    out.shape(),
                    d.cout
                ),
            );
        }
        if epi.bias.is_some() {
            return shape_err(OP, "the epilogue bias is the layer's own".to_string());
        }
        let mut epi = epi.clone();
        epi.bias = self.bias.clone();
        let params = Params {
            cin: idx(OP, d.cin)?,
            h: idx(OP, h)?,
            w: idx(OP, w)?,
            cout: idx(OP, d.cout)?,
            ho: idx(OP, ho)?,
            wo: idx(OP, wo)?,
            kh: idx(OP, d.kernel[0])?,
            kw: idx(OP, d.kernel[1])?,
            sh: idx(OP, d.stride[0])?,
            sw: idx(OP, d.stride[1])?,
            ph: idx(OP, d.padding[0])?,
            pw: idx(OP, d.padding[1])?,
            dh: idx(OP, d.dilation[0])?,
            dw: idx(OP, d.dilation[1])?,
            groups: idx(OP, d.groups)?,
            x_off: idx(OP, x.offset())?,
            out_off: idx(OP, out.offset())?,
            res_off: idx(OP, epi.res_offset())?,
        };
        // The two single-pass shaders (the portable direct convolution, the row-of-3-taps one) launch alike.
        let wt_f16 = ("WT_F16", WeightStorage::of(OP, &self.weight)?.constant());
        let single_pass = |label: String, shader: &Shader, workgroups: usize| -> Result<Kernel> {
            let grid = gpu.grid(workgroups as u64)?;
            epilogue_kernel(gpu, OP, label, shader, vec![wt_f16], &params, [&self.weight, x, out], &epi, d.cout, grid)
        };
        let Some(core) = self.core else {
            let label = format!("conv2d_direct {}->{} {:?} g{}", d.cin, d.cout, d.kernel, d.groups);
            return single_pass(label, &DIRECT_SHADER, (d.cout * ho * wo).div_ceil(256));
        };
        let subgroup = core == MatmulCore::Subgroup && MatmulCore::available(gpu).contains(&core);
        if subgroup && self.layout == Layout::Row3 && w.is_multiple_of(4) && x.offset().is_multiple_of(4) {
            // wo = w here (kernel 3, stride 1, padding 1 along x), so a thread's 4 pixels share a row.
            let mg = d.cout / d.groups;
            let tiles = mg.div_ceil(64) * (ho * wo).div_ceil(64) * d.groups;
            let label = format!("conv2d_row3 {}->{} {:?} g{} {h}x{w}", d.cin, d.cout, d.kernel, d.groups);
            return single_pass(label, &ROW3_SHADER, tiles);
        }
        if subgroup && self.layout == Layout::Im2col && d.is_pointwise() {
            // The Im2col weight of a 1x1 with cin % 4 == 0 is the plain [cout, cin] matrix.
            let a = self.weight.reshape(&[d.cout, d.cin])?;
            let b = x.reshape(&[d.cin, h * w])?;
            let c = out.reshape(&[d.cout, ho * wo])?;
            let desc = GemmDesc { channels: ChannelAxis::Rows, core: Some(core), ..Default::default() };
            return gemm(gpu, &a, &b, &c, &desc, &epi);
        }
        let row3 = self.layout == Layout::Row3;
        MatmulLaunch {
            op: OP,
            shaders: &SHADERS,
            core,
            m: d.cout / d.groups,
            n: ho * wo,
            groups: d.groups,
            channels: d.cout,
            constants: vec![
                ("A_VEC4", !row3 as u32 as f64),
                ("WT_ROW3", row3 as u32 as f64),
                exact_div((ho * wo).max(d.cin * d.kernel[0] * d.kernel[1]).max(d.cout)),
                wt_f16,
            ],
            params,
        }
        .kernel(gpu, &self.weight, x, out, &epi)
    }
}

/// Tolerance of a convolution whose dot products have `k` terms of inputs in [-1, 1] (as the GEMM's).
pub fn tolerance(k: usize) -> Tol {
    super::gemm::tolerance(k)
}
