//! CPU twin of `model::mm_dcn`, following the original's module order literally: `fusion`
//! (conv, BN, ReLU, conv), `dw_conv` (depthwise conv, to channels-last, LayerNorm, GELU), the
//! separate `offset` and `mask` Linears, softmax, the DCNv3 core, `output_proj`; the block applies
//! its layer scales after the LayerNorms. Reference ops only.

use super::batch_norm::batch_norm as bn_apply;
use super::conv2d::conv2d;
use super::copy::transpose;
use super::dcnv3::{dcnv3, softmax_groups};
use super::elementwise::activate;
use super::gemm::matmul;
use super::layer_norm::layer_norm;
use crate::error::Result;
use crate::types::act::Act;
use crate::types::conv2d::Conv2dDesc;
use crate::types::dcnv3::Dcnv3;
use crate::types::params::{batch_norm, shaped, Params};

const LN_EPS: f32 = 1e-6;

/// `x [rows, in] Wᵀ + b` for the Linear at `prefix`.
fn linear(p: &dyn Params, prefix: &str, x: &[f32], rows: usize) -> Result<Vec<f32>> {
    let (shape, w) = p.tensor(&format!("{prefix}.weight"))?;
    let (out, inp) = (shape[0], shape[1]);
    let b = shaped(p, &format!("{prefix}.bias"), &[out])?;
    let mut y = matmul(x, w, rows, out, inp, false, true);
    y.iter_mut().enumerate().for_each(|(i, v)| *v += b[i % out]);
    Ok(y)
}

/// `act(LN(x))` over rows of `c` with the LayerNorm at `prefix`.
fn ln(p: &dyn Params, prefix: &str, x: &[f32], c: usize, act: Act) -> Result<Vec<f32>> {
    let w = shaped(p, &format!("{prefix}.weight"), &[c])?;
    let b = shaped(p, &format!("{prefix}.bias"), &[c])?;
    Ok(layer_norm(x, c, w, b, LN_EPS, act))
}

/// What the module computes, channels-last.
pub struct MmDcnOut {
    /// `[H*W, C]`.
    pub out: Vec<f32>,
    /// `[H*W, G*9*2]` and `[H*W, G*9]` (after the softmax), as the golden dumps them.
    pub offset: Vec<f32>,
    pub mask: Vec<f32>,
}

/// The module at `prefix` on `x [C, H, W]` and `img [Ci, H, W]` (NCHW).
pub fn mm_dcn(
    p: &dyn Params,
    prefix: &str,
    groups: usize,
    x: &[f32],
    img: &[f32],
    [c, h, w]: [usize; 3],
) -> Result<MmDcnOut> {
    let key = |k: &str| format!("{prefix}.{k}");
    let hw = h * w;
    let ci = img.len() / hw;
    let cat = [x, img].concat();
    let f0 = shaped(p, &key("fusion.0.weight"), &[c, c + ci, 3, 3])?;
    let f0b = shaped(p, &key("fusion.0.bias"), &[c])?;
    let mut f = conv2d(&Conv2dDesc::square(c + ci, c, 3, 1, 1), &cat, h, w, f0, Some(f0b));
    f = bn_apply(&f, hw, &batch_norm(p, &key("fusion.1"), c, 1e-5)?);
    f.iter_mut().for_each(|v| *v = v.max(0.0));
    let f3 = shaped(p, &key("fusion.3.weight"), &[c, c, 3, 3])?;
    let f = conv2d(&Conv2dDesc::square(c, c, 3, 1, 1), &f, h, w, f3, None);
    let dw = shaped(p, &key("dw_conv.0.weight"), &[c, 1, 3, 3])?;
    let dwb = shaped(p, &key("dw_conv.0.bias"), &[c])?;
    let f = conv2d(&Conv2dDesc { groups: c, ..Conv2dDesc::square(c, c, 3, 1, 1) }, &f, h, w, dw, Some(dwb));
    let g = ln(p, &key("dw_conv.1.1"), &transpose(&f, c, hw), c, Act::Gelu)?;
    let offset = linear(p, &key("offset"), &g, hw)?;
    let mask = softmax_groups(&linear(p, &key("mask"), &g, hw)?, 9);
    let v = linear(p, &key("input_proj"), &transpose(x, c, hw), hw)?;
    let sampled = dcnv3(&Dcnv3::model(groups), &v, [h, w, c], &offset, &mask);
    Ok(MmDcnOut { out: linear(p, &key("output_proj"), &sampled, hw)?, offset, mask })
}

/// The BasicBlockDCN at `prefix` on `x [C, H, W]`, `img [Ci, H, W]`: the output `[C, H, W]` and the
/// module's internals.
pub fn basic_block_dcn(
    p: &dyn Params,
    prefix: &str,
    groups: usize,
    x: &[f32],
    img: &[f32],
    [c, h, w]: [usize; 3],
) -> Result<(Vec<f32>, MmDcnOut)> {
    let key = |k: &str| format!("{prefix}.{k}");
    let hw = h * w;
    let d = mm_dcn(p, &key("dcn"), groups, x, img, [c, h, w])?;
    let gamma1 = shaped(p, &key("gamma1"), &[c])?;
    let gamma2 = shaped(p, &key("gamma2"), &[c])?;
    let mut x1 = transpose(x, c, hw);
    let t1 = ln(p, &key("norm1.0"), &d.out, c, Act::None)?;
    x1.iter_mut().zip(&t1).enumerate().for_each(|(i, (v, t))| *v += gamma1[i % c] * t);
    let mut hidden = linear(p, &key("mlp.fc1"), &x1, hw)?;
    hidden.iter_mut().for_each(|v| *v = activate(*v, Act::Gelu));
    let m = linear(p, &key("mlp.fc2"), &hidden, hw)?;
    let t2 = ln(p, &key("norm2.0"), &m, c, Act::None)?;
    x1.iter_mut().zip(&t2).enumerate().for_each(|(i, (v, t))| *v += gamma2[i % c] * t);
    Ok((transpose(&x1, hw, c), d))
}
