//! The self-checks of [`crate::ops::conv2d`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::conv2d::*;
use crate::ops::matmul::Epilogue;
use crate::reference::{conv2d as reference, Rng};

/// A 3x3 convolution 32 -> 48 on 40x36 with bias and ReLU, and a depthwise 3x3.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(12);
    let (h, w) = (40, 36);
    let d = Conv2dDesc::square(32, 48, 3, 1, 1);
    let x = rng.vec(32 * h * w, -1.0, 1.0);
    let wt = rng.vec(48 * 32 * 9, -1.0, 1.0);
    let b = rng.vec(48, -1.0, 1.0);
    let conv = Conv2d::new(gpu, d, &wt, Some(&b))?;
    let xt = gpu.upload(&x, &[32, h, w])?;
    let out = gpu.zeros(&[48, h, w], DType::F32)?;
    let k = conv.kernel(gpu, &xt, &out, &Epilogue::act(crate::ops::elementwise::Act::Relu))?;
    let want: Vec<f32> = reference::conv2d(&d, &x, h, w, &wt, Some(&b)).into_iter().map(|v| v.max(0.0)).collect();
    run_check(gpu, &format!("conv2d 3x3 32->48 {h}x{w} bias+relu"), &[&k], &out, &want, tolerance(32 * 9))
}

/// A depthwise 3x3 on 64 channels of 40x36 with bias (the direct kernel, `conv2d_direct.wgsl`).
pub fn self_check_depthwise(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(17);
    let (c, h, w) = (64, 40, 36);
    let d = Conv2dDesc { groups: c, ..Conv2dDesc::square(c, c, 3, 1, 1) };
    let x = rng.vec(c * h * w, -1.0, 1.0);
    let wt = rng.vec(c * 9, -1.0, 1.0);
    let b = rng.vec(c, -1.0, 1.0);
    let conv = Conv2d::new(gpu, d, &wt, Some(&b))?;
    let xt = gpu.upload(&x, &[c, h, w])?;
    let out = gpu.zeros(&[c, h, w], DType::F32)?;
    let k = conv.kernel(gpu, &xt, &out, &Epilogue::default())?;
    let want = reference::conv2d(&d, &x, h, w, &wt, Some(&b));
    run_check(gpu, &format!("conv2d depthwise 3x3 {c} {h}x{w} bias"), &[&k], &out, &want, tolerance(9))
}
