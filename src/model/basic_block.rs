//! The dense BEV BasicBlock (docs/model.md §4.2; mmdet3d `base_bev_backbone.BasicBlock`, used by
//! DEDBackbone, Lighting_ConvNet and the SBDB), NCHW:
//! `relu(bn2(conv2(relu(bn1(conv1(x))))) + identity)` with `identity = x`, or with a
//! `downsample_layer` `bn(conv1x1 stride s (x))`. conv1 is 3x3 with stride s, conv2 3x3 stride 1,
//! both padding 1 and without bias; every BN has eps 1e-3 and is folded into its convolution. The
//! add and the last ReLU are conv2's epilogue: three kernels with a downsample, two without.

use super::params::{conv_bn, ParamMap, Params};
use crate::error::{shape_err, Result};
use crate::gpu::{DType, Gpu, Tensor};
use crate::ops::conv2d::{Conv2d, Conv2dDesc};
use crate::ops::elementwise::Act;
use crate::ops::matmul::{Epilogue, ResidualAt};
use crate::ops::Passes;
use crate::types::Rng;

/// BN eps of the BEV BasicBlocks and decoders.
pub const BN_EPS: f32 = 1e-3;

const OP: &str = "basic_block";

/// A BasicBlock with its folded weights on the GPU.
pub struct BasicBlock {
    pub cin: usize,
    pub cout: usize,
    pub stride: usize,
    conv1: Conv2d,
    conv2: Conv2d,
    downsample: Option<Conv2d>,
}

impl BasicBlock {
    /// Loads `prefix.{conv1,bn1,conv2,bn2}` and, when its weight exists, `prefix.downsample_layer.{0,1}`
    /// (the stride is not in the weights). The widths come from `conv1`'s shape.
    pub fn load(gpu: &Gpu, p: &dyn Params, prefix: &str, stride: usize) -> Result<BasicBlock> {
        let (shape, _) = p.tensor(&format!("{prefix}.conv1.weight"))?;
        let &[cout, cin, 3, 3] = shape else {
            return shape_err(OP, format!("`{prefix}.conv1.weight` is {shape:?}, expected [cout, cin, 3, 3]"));
        };
        let ds = format!("{prefix}.downsample_layer");
        let has_ds = p.contains(&format!("{ds}.0.weight"));
        if !has_ds && (cin != cout || stride != 1) {
            return shape_err(OP, format!("`{prefix}`: {cin} -> {cout} stride {stride} needs a downsample_layer"));
        }
        let bn = |name: &str| format!("{prefix}.{name}");
        let (bn1, bn2, ds1) = (bn("bn1"), bn("bn2"), format!("{ds}.1"));
        Ok(BasicBlock {
            cin,
            cout,
            stride,
            conv1: conv_bn(
                gpu,
                p,
                &format!("{prefix}.conv1"),
                Some((&bn1, BN_EPS)),
                Conv2dDesc::square(cin, cout, 3, stride, 1),
            )?,
            conv2: conv_bn(
                gpu,
                p,
                &format!("{prefix}.conv2"),
                Some((&bn2, BN_EPS)),
                Conv2dDesc::square(cout, cout, 3, 1, 1),
            )?,
            downsample: has_ds
                .then(|| {
                    conv_bn(
                        gpu,
                        p,
                        &format!("{ds}.0"),
                        Some((&ds1, BN_EPS)),
                        Conv2dDesc::square(cin, cout, 1, stride, 0),
                    )
                })
                .transpose()?,
        })
    }

    /// Random weights for a block at `prefix` (tests, benches).
    pub fn random_params(map: &mut ParamMap, rng: &mut Rng, prefix: &str, cin: usize, cout: usize, downsample: bool) {
        map.random_layer(rng, &format!("{prefix}.conv1"), &[cout, cin, 3, 3], false);
        map.random_bn(rng, &format!("{prefix}.bn1"), cout);
        map.random_layer(rng, &format!("{prefix}.conv2"), &[cout, cout, 3, 3], false);
        map.random_bn(rng, &format!("{prefix}.bn2"), cout);
        if downsample {
            map.random_layer(rng, &format!("{prefix}.downsample_layer.0"), &[cout, cin, 1, 1], false);
            map.random_bn(rng, &format!("{prefix}.downsample_layer.1"), cout);
        }
    }

    /// Output `[h, w]` for an `h x w` input.
    pub fn out_size(&self, h: usize, w: usize) -> Result<(usize, usize)> {
        self.conv1.desc.out_size(h, w)
    }

    /// `out [cout, ho, wo] = block(x [cin, h, w])` (either may be a view, e.g. channels of a concat).
    pub fn kernels(&self, gpu: &Gpu, x: &Tensor, out: &Tensor) -> Result<Passes> {
        let (h, w) = match *x.shape() {
            [c, h, w] if c == self.cin => (h, w),
            ref s => return shape_err(OP, format!("input {s:?} is not [{}, H, W]", self.cin)),
        };
        let (ho, wo) = self.out_size(h, w)?;
        let mid = gpu.zeros(&[self.cout, ho, wo], DType::F32)?;
        let mut list = vec![self.conv1.kernel(gpu, x, &mid, &Epilogue::act(Act::Relu))?];
        let mut keep = vec![mid.clone()];
        let identity = match &self.downsample {
            Some(ds) => {
                let id = gpu.zeros(&[self.cout, ho, wo], DType::F32)?;
                list.push(ds.kernel(gpu, x, &id, &Epilogue::default())?);
                keep.push(id.clone());
                id
            }
            None => x.clone(),
        };
        let epi = Epilogue::act(Act::Relu).with_residual(&identity, ResidualAt::BeforeAct);
        list.push(self.conv2.kernel(gpu, &mid, out, &epi)?);
        Ok(Passes::new(list, keep))
    }
}
