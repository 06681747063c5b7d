//! The self-check of [`crate::ops::conv_transpose2d`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::conv_transpose2d::*;
use crate::ops::matmul::Epilogue;
use crate::reference::{conv_transpose2d as reference, Rng};

/// A 64 -> 32 stride-2 deconvolution of a 23x20 map with ReLU.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let (cin, cout, s, h, w) = (64, 32, 2, 23, 20);
    let mut rng = Rng::new(13);
    let x = rng.vec(cin * h * w, -1.0, 1.0);
    let wt = rng.vec(cin * cout * s * s, -1.0, 1.0);
    let b = rng.vec(cout, -1.0, 1.0);
    let deconv = ConvTranspose2d::new(gpu, cin, cout, s, &wt, Some(&b))?;
    let xt = gpu.upload(&x, &[cin, h, w])?;
    let out = gpu.zeros(&[cout, h * s, w * s], DType::F32)?;
    let k = deconv.kernel(gpu, &xt, &out, &Epilogue::act(crate::ops::elementwise::Act::Relu))?;
    let want: Vec<f32> =
        reference::conv_transpose2d(&x, cin, h, w, &wt, cout, s, Some(&b)).into_iter().map(|v| v.max(0.0)).collect();
    run_check(gpu, "conv_transpose2d 64->32 s2 23x20 bias+relu", &[&k], &out, &want, crate::ops::gemm::tolerance(cin))
}
