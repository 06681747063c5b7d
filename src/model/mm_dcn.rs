//! The image-guided MM-DCN module (InternImage `DCNv3` with `use_img`) and the post-norm,
//! layer-scaled `BasicBlockDCN` around it (docs/model.md §5.3-5.4; official
//! `ops_dcnv3/modules/dcnv3.py` and `mmdet3d/models/backbones/intern_image.py`).
//!
//! Layouts: the dense convolutions run NCHW, everything after the depthwise conv channels-last
//! (`[H*W, C]` rows). With `x` NCHW `[C, H, W]` and `img` `[Ci, H, W]`, MM-DCN is
//! - guide: `f = conv3x3(cat(x, img)) (bias) -> BN (eps 1e-5) -> ReLU -> conv3x3 (no bias)` (`fusion.{0,1,3}`),
//!   `g = GELU(LN_1e-6(dwconv3x3 with bias (f)))` (`dw_conv.0`, `dw_conv.1.1`), NCHW -> channels-last between the two;
//! - `offset = Linear(g) [G*9*2]`, `mask = softmax_9(Linear(g)) [G*9]`: here one Linear with the two
//!   weights stacked (offset rows first) feeding the packed DCNv3 core, whose softmax runs in-kernel;
//! - `v = input_proj(x_cl)`, `out = output_proj(dcnv3(v, offset, mask))`.
//!
//! BasicBlockDCN (NCHW in and out, as the original permutes around its body):
//! `x += gamma1 * LN1(MM_DCN(x, img))`; `x += gamma2 * LN2(fc2(GELU(fc1(x))))`, LN eps 1e-6. The
//! layer scales are folded into the LayerNorms' affine parameters; GELU is fc1's epilogue.

use super::params::conv_bn;
use super::params::{shaped, ParamMap, Params};
use crate::error::{shape_err, Result};
use crate::gpu::{DType, Gpu, Kernel, Tensor};
use crate::ops::conv2d::{Conv2d, Conv2dDesc};
use crate::ops::copy::transpose;
use crate::ops::dcnv3::{dcnv3_packed, Dcnv3};
use crate::ops::elementwise::{binary, Act, BinaryOp};
use crate::ops::gemm::Linear;
use crate::ops::layer_norm::layer_norm;
use crate::ops::matmul::Epilogue;
use crate::ops::Passes;
use crate::types::Rng;

/// LayerNorm eps of the SBDB blocks and the DCN guide.
pub const LN_EPS: f32 = 1e-6;
/// eps of the guide's `fusion.1` BatchNorm.
pub const FUSION_BN_EPS: f32 = 1e-5;

const OP: &str = "mm_dcn";

fn linear(gpu: &Gpu, p: &dyn Params, prefix: &str, out: usize, inp: usize) -> Result<Linear> {
    let w = shaped(p, &format!("{prefix}.weight"), &[out, inp])?;
    let b = shaped(p, &format!("{prefix}.bias"), &[out])?;
    Linear::new_stored(gpu, w, Some(b), out, inp, p.weight_storage())
}

/// A LayerNorm's affine parameters on the GPU, each scaled by `scale` (a layer scale folded in).
fn ln_params(gpu: &Gpu, p: &dyn Params, prefix: &str, c: usize, scale: Option<&[f32]>) -> Result<(Tensor, Tensor)> {
    let mut w = shaped(p, &format!("{prefix}.weight"), &[c])?.to_vec();
    let mut b = shaped(p, &format!("{prefix}.bias"), &[c])?.to_vec();
    if let Some(s) = scale {
        w.iter_mut().zip(s).for_each(|(v, s)| *v *= s);
        b.iter_mut().zip(s).for_each(|(v, s)| *v *= s);
    }
    Ok((gpu.upload(&w, &[c])?, gpu.upload(&b, &[c])?))
}

fn hw_of(what: &str, t: &Tensor, c: usize) -> Result<(usize, usize)> {
    match *t.shape() {
        [cc, h, w] if cc == c => Ok((h, w)),
        ref s => shape_err(OP, format!("{what} {s:?} is not [{c}, H, W]")),
    }
}

/// The MM-DCN module's weights on the GPU.
pub struct MmDcn {
    pub channels: usize,
    pub img_channels: usize,
    pub core: Dcnv3,
    fusion0: Conv2d,
    fusion3: Conv2d,
    dw: Conv2d,
    dw_ln: (Tensor, Tensor),
    offset_mask: Linear,
    input_proj: Linear,
    output_proj: Linear,
}

/// The prepared kernels of one MM-DCN call and the intermediates they write.
pub struct MmDcnRun {
    pub passes: Passes,
    /// The packed Linear output `[H, W, G*27]`: per pixel `G*9*2` offsets (x, y), then `G*9` mask logits.
    pub offset_mask: Tensor,
}

impl MmDcn {
    /// Loads the module at `prefix` (`...dcn`): `groups` is not in the weights; C from `input_proj`,
    /// the image width from `fusion.0` (`C + Ci` inputs).
    pub fn load(gpu: &Gpu, p: &dyn Params, prefix: &str, groups: usize) -> Result<MmDcn> {
        let key = |k: &str| format!("{prefix}.{k}");
        let c = p.tensor(&key("input_proj.weight"))?.0.first().copied().unwrap_or(0);
        let fusion_in = p.tensor(&key("fusion.0.weight"))?.0.get(1).copied().unwrap_or(0);
        if c == 0 || groups == 0 || c % groups != 0 || fusion_in <= c {
            return shape_err(OP, format!("`{prefix}`: {c} channels, {groups} groups, fusion input {fusion_in}"));
        }
        let gp = groups * 9;
        let offset = shaped(p, &key("offset.weight"), &[2 * gp, c])?;
        let mask = shaped(p, &key("mask.weight"), &[gp, c])?;
        let offset_b = shaped(p, &key("offset.bias"), &[2 * gp])?;
        let mask_b = shaped(p, &key("mask.bias"), &[gp])?;
        let stacked = [offset, mask].concat();
        let stacked_b = [offset_b, mask_b].concat();
        let fusion_bn = key("fusion.1");
        Ok(MmDcn {
            channels: c,
            img_channels: fusion_in - c,
            core: Dcnv3 { softmax_mask: true, ..Dcnv3::model(groups) },
            fusion0: conv_bn(
                gpu,
                p,
                &key("fusion.0"),
                Some((&fusion_bn, FUSION_BN_EPS)),
                Conv2dDesc::square(fusion_in, c, 3, 1, 1),
            )?,
            fusion3: conv_bn(gpu, p, &key("fusion.3"), None, Conv2dDesc::square(c, c, 3, 1, 1))?,
            dw: conv_bn(
                gpu,
                p,
                &key("dw_conv.0"),
                None,
                Conv2dDesc { groups: c, ..Conv2dDesc::square(c, c, 3, 1, 1) },
            )?,
            dw_ln: ln_params(gpu, p, &key("dw_conv.1.1"), c, None)?,
            offset_mask: Linear::new_stored(gpu, &stacked, Some(&stacked_b), 3 * gp, c, p.weight_storage())?,
            input_proj: linear(gpu, p, &key("input_proj"), c, c)?,
            output_proj: linear(gpu, p, &key("output_proj"), c, c)?,
        })
    }

    /// Random weights for a module at `prefix` with `c` channels, `ci` image channels and `groups`.
    /// The offset Linear's range is widened so that samples move by up to a few pixels.
    pub fn random_params(map: &mut ParamMap, rng: &mut Rng, prefix: &str, c: usize, ci: usize, groups: usize) {
        let key = |k: &str| format!("{prefix}.{k}");
        map.random_layer(rng, &key("fusion.0"), &[c, c + ci, 3, 3], true);
        map.random_bn(rng, &key("fusion.1"), c);
        map.random_layer(rng, &key("fusion.3"), &[c, c, 3, 3], false);
        map.random_layer(rng, &key("dw_conv.0"), &[c, 1, 3, 3], true);
        map.random(rng, key("dw_conv.1.1.weight"), &[c], 0.5, 1.5);
        map.random(rng, key("dw_conv.1.1.bias"), &[c], -0.3, 0.3);
        let spread = 2.0 / (c as f32).sqrt();
        map.random(rng, key("offset.weight"), &[groups * 18, c], -spread, spread);
        map.random(rng, key("offset.bias"), &[groups * 18], -1.0, 1.0);
        map.random_layer(rng, &key("mask"), &[groups * 9, c], true);
        map.random_layer(rng, &key("input_proj"), &[c, c], true);
        map.random_layer(rng, &key("output_proj"), &[c, c], true);
    }

    /// `out [H*W, C]` (channels-last) from `x_cat [C + Ci, H, W]` (NCHW: x, then the image
    /// features) and `x_cl [H*W, C]`, the same `x` channels-last.
    pub fn kernels(&self, gpu: &Gpu, x_cat: &Tensor, x_cl: &Tensor, out: &Tensor) -> Result<MmDcnRun> {
        let c = self.channels;
        let (h, w) = hw_of("x_cat", x_cat, c + self.img_channels)?;
        let hw = h * w;
        if x_cl.numel() != hw * c || out.numel() != hw * c {
            return shape_err(OP, format!("x_cl {:?} / out {:?} must hold [{hw}, {c}]", x_cl.shape(), out.shape()));
        }
        let nchw = || gpu.zeros(&[c, h, w], DType::F32);
        let rows = || gpu.zeros(&[hw, c], DType::F32);
        let (f1, f2, f3) = (nchw()?, nchw()?, nchw()?);
        let (g_in, g) = (rows()?, rows()?);
        let gp3 = 3 * self.core.groups * 9;
        let offset_mask = gpu.zeros(&[h, w, gp3], DType::F32)?;
        let v = gpu.zeros(&[h, w, c], DType::F32)?;
        let sampled = gpu.zeros(&[h, w, c], DType::F32)?;
        let none = Epilogue::default();
        let list = vec![
            self.fusion0.kernel(gpu, x_cat, &f1, &Epilogue::act(Act::Relu))?,
            self.fusion3.kernel(gpu, &f1, &f2, &none)?,
            self.dw.kernel(gpu, &f2, &f3, &none)?,
            transpose(gpu, &f3, &g_in, c, hw)?,
            layer_norm(gpu, &g_in, &self.dw_ln.0, &self.dw_ln.1, LN_EPS, Act::Gelu, &g)?,
            self.offset_mask.kernel(gpu, &g, &offset_mask.reshape(&[hw, gp3])?, &none)?,
            self.input_proj.kernel(gpu, &x_cl.reshape(&[hw, c])?, &v.reshape(&[hw, c])?, &none)?,
            dcnv3_packed(gpu, &self.core, &v, &offset_mask, &sampled)?,
            self.output_proj.kernel(gpu, &sampled.reshape(&[hw, c])?, &out.reshape(&[hw, c])?, &none)?,
        ];
        let keep = vec![f1, f2, f3, g_in, g, offset_mask.clone(), v, sampled];
        Ok(MmDcnRun { passes: Passes::new(list, keep), offset_mask })
    }
}

/// A BasicBlockDCN's weights on the GPU.
pub struct BasicBlockDcn {
    pub dcn: MmDcn,
    /// LN1 and LN2 with gamma1 / gamma2 folded into their affine parameters.
    norm1: (Tensor, Tensor),
    norm2: (Tensor, Tensor),
    fc1: Linear,
    fc2: Linear,
}

/// The prepared kernels of one BasicBlockDCN call and the intermediates they write.
pub struct BasicBlockDcnRun {
    /// NCHW x to channels-last.
    before: Kernel,
    pub dcn: MmDcnRun,
    /// LN1 + residual, the MLP, LN2 + residual, back to NCHW.
    after: Passes,
}

impl BasicBlockDcnRun {
    /// Every kernel in order.
    pub fn kernels(&self) -> Vec<&Kernel> {
        std::iter::once(&self.before).chain(&self.dcn.passes.list).chain(&self.after.list).collect()
    }
}

impl BasicBlockDcn {
    /// Loads the block at `prefix` (`gamma1`, `gamma2`, `norm1.0`, `norm2.0`, `dcn.*`, `mlp.fc{1,2}`).
    pub fn load(gpu: &Gpu, p: &dyn Params, prefix: &str, groups: usize) -> Result<BasicBlockDcn> {
        let key = |k: &str| format!("{prefix}.{k}");
        let dcn = MmDcn::load(gpu, p, &key("dcn"), groups)?;
        let c = dcn.channels;
        let hidden = p.tensor(&key("mlp.fc1.weight"))?.0.first().copied().unwrap_or(0);
        let gamma1 = shaped(p, &key("gamma1"), &[c])?;
        let gamma2 = shaped(p, &key("gamma2"), &[c])?;
        Ok(BasicBlockDcn {
            norm1: ln_params(gpu, p, &key("norm1.0"), c, Some(gamma1))?,
            norm2: ln_params(gpu, p, &key("norm2.0"), c, Some(gamma2))?,
            fc1: linear(gpu, p, &key("mlp.fc1"), hidden, c)?,
            fc2: linear(gpu, p, &key("mlp.fc2"), c, hidden)?,
            dcn,
        })
    }

    /// Random weights for a block at `prefix` (`hidden` = mlp_ratio * c).
    pub fn random_params(map: &mut ParamMap, rng: &mut Rng, prefix: &str, [c, ci, groups, hidden]: [usize; 4]) {
        let key = |k: &str| format!("{prefix}.{k}");
        MmDcn::random_params(map, rng, &key("dcn"), c, ci, groups);
        map.random(rng, key("gamma1"), &[c], 0.2, 1.0);
        map.random(rng, key("gamma2"), &[c], 0.2, 1.0);
        for n in ["norm1.0", "norm2.0"] {
            map.random(rng, key(&format!("{n}.weight")), &[c], 0.5, 1.5);
            map.random(rng, key(&format!("{n}.bias")), &[c], -0.3, 0.3);
        }
        map.random_layer(rng, &key("mlp.fc1"), &[hidden, c], true);
        map.random_layer(rng, &key("mlp.fc2"), &[c, hidden], true);
    }

    /// `out [C, H, W] = block(x, img)` with `x_cat [C + Ci, H, W]` holding x then img (NCHW). `out`
    /// may be a view (e.g. the first channels of the next block's `x_cat`).
    pub fn kernels(&self, gpu: &Gpu, x_cat: &Tensor, out: &Tensor) -> Result<BasicBlockDcnRun> {
        let c = self.dcn.channels;
        let (h, w) = hw_of("x_cat", x_cat, c + self.dcn.img_channels)?;
        let hw = h * w;
        if out.numel() != c * hw {
            return shape_err(OP, format!("out {:?} must hold [{c}, {h}, {w}]", out.shape()));
        }
        let rows = || gpu.zeros(&[hw, c], DType::F32);
        let (x_cl, d, t1, x1, m, t2, x2) = (rows()?, rows()?, rows()?, rows()?, rows()?, rows()?, rows()?);
        let mid = gpu.zeros(&[hw, self.fc1.out_features], DType::F32)?;
        let before = transpose(gpu, &x_cat.view(0, &[c, hw])?, &x_cl, c, hw)?;
        let dcn = self.dcn.kernels(gpu, x_cat, &x_cl, &d)?;
        let none = Epilogue::default();
        let after = vec![
            layer_norm(gpu, &d, &self.norm1.0, &self.norm1.1, LN_EPS, Act::None, &t1)?,
            binary(gpu, BinaryOp::Add, Act::None, &x_cl, &t1, 1, &x1)?,
            self.fc1.kernel(gpu, &x1, &mid, &Epilogue::act(Act::Gelu))?,
            self.fc2.kernel(gpu, &mid, &m, &none)?,
            layer_norm(gpu, &m, &self.norm2.0, &self.norm2.1, LN_EPS, Act::None, &t2)?,
            binary(gpu, BinaryOp::Add, Act::None, &x1, &t2, 1, &x2)?,
            transpose(gpu, &x2, out, hw, c)?,
        ];
        let keep = vec![x_cl, d, t1, x1, m, t2, x2, mid];
        Ok(BasicBlockDcnRun { before, dcn, after: Passes::new(after, keep) })
    }
}
