//! The self-check of [`crate::ops::max_pool2d`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::max_pool2d::*;
use crate::reference::{max_pool2d as reference, Rng, Tol};

/// The ResNet stem pooling on [64, 64, 176].
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(14);
    let (c, h, w) = (64, 64, 176);
    let x = rng.vec(c * h * w, -4.0, 4.0);
    let xt = gpu.upload(&x, &[c, h, w])?;
    let pool = Pool2d::RESNET_STEM;
    let [ho, wo] = pool.output_size([h, w])?;
    let out = gpu.zeros(&[c, ho, wo], DType::F32)?;
    let k = max_pool2d(gpu, &xt, pool, &out)?;
    let want = reference::max_pool2d(&x, [c, h, w], pool.kernel, pool.stride, pool.padding);
    run_check(gpu, "max_pool2d 3x3/2 pad 1 [64,64,176]", &[&k], &out, &want, Tol { abs: 0.0, rel: 0.0 })
}
