//! CPU twin of `model::basic_block`: the BEV BasicBlock written as the original's sequence of
//! layers (conv, BN applied as such, ReLU, add), from reference ops.

use super::batch_norm::batch_norm as bn_apply;
use super::conv2d::conv2d;
use crate::error::Result;
use crate::types::conv2d::Conv2dDesc;
use crate::types::params::{batch_norm, shaped, Params};

const BN_EPS: f32 = 1e-3;

/// A conv without bias then a BN (`[c, h, w]` in, `[cout, ho, wo]` out).
fn conv_then_bn(
    p: &dyn Params,
    conv: &str,
    bn: &str,
    d: Conv2dDesc,
    x: &[f32],
    [h, w]: [usize; 2],
) -> Result<Vec<f32>> {
    let weight = shaped(p, &format!("{conv}.weight"), &[d.cout, d.cin, d.kernel[0], d.kernel[1]])?;
    let (ho, wo) = d.out_size(h, w)?;
    Ok(bn_apply(&conv2d(&d, x, h, w, weight, None), ho * wo, &batch_norm(p, bn, d.cout, BN_EPS)?))
}

/// The block at `prefix` (downsample branch iff its weight exists) on `x [cin, h, w]`; returns
/// the output and its `[cout, ho, wo]`.
pub fn basic_block(
    p: &dyn Params,
    prefix: &str,
    stride: usize,
    x: &[f32],
    [cin, h, w]: [usize; 3],
) -> Result<(Vec<f32>, [usize; 3])> {
    let cout = p.tensor(&format!("{prefix}.conv1.weight"))?.0[0];
    let d1 = Conv2dDesc::square(cin, cout, 3, stride, 1);
    let (ho, wo) = d1.out_size(h, w)?;
    let mut y = conv_then_bn(p, &format!("{prefix}.conv1"), &format!("{prefix}.bn1"), d1, x, [h, w])?;
    y.iter_mut().for_each(|v| *v = v.max(0.0));
    let d2 = Conv2dDesc::square(cout, cout, 3, 1, 1);
    let mut out = conv_then_bn(p, &format!("{prefix}.conv2"), &format!("{prefix}.bn2"), d2, &y, [ho, wo])?;
    let ds = format!("{prefix}.downsample_layer");
    let identity = if p.contains(&format!("{ds}.0.weight")) {
        let d = Conv2dDesc::square(cin, cout, 1, stride, 0);
        conv_then_bn(p, &format!("{ds}.0"), &format!("{ds}.1"), d, x, [h, w])?
    } else {
        x.to_vec()
    };
    out.iter_mut().zip(&identity).for_each(|(o, i)| *o = (*o + i).max(0.0));
    Ok((out, [cout, ho, wo]))
}
