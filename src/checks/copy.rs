//! The self-check of [`crate::ops::copy`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu, Kernel};
use crate::ops::copy::*;
use crate::reference::{copy as reference, Rng, Tol};

/// The depth net's input concat: [256, 28, 50] and [64, 28, 50] into [320, 28, 50].
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(16);
    let (hw, ca, cb) = ([28, 50], 256, 64);
    let a = rng.vec(ca * hw[0] * hw[1], -1.0, 1.0);
    let b = rng.vec(cb * hw[0] * hw[1], -1.0, 1.0);
    let (at, bt) = (gpu.upload(&a, &[ca, hw[0], hw[1]])?, gpu.upload(&b, &[cb, hw[0], hw[1]])?);
    let dst = gpu.zeros(&[ca + cb, hw[0], hw[1]], DType::F32)?;
    let ks = concat(gpu, &[&at, &bt], &dst, 0)?;
    let mut want = vec![0.0; dst.numel()];
    reference::copy_into(&a, &[ca, hw[0], hw[1]], &mut want, &[ca + cb, hw[0], hw[1]], 0, 0);
    reference::copy_into(&b, &[cb, hw[0], hw[1]], &mut want, &[ca + cb, hw[0], hw[1]], 0, ca);
    let ks: Vec<&Kernel> = ks.iter().collect();
    run_check(gpu, "concat [256|64,28,50]", &ks, &dst, &want, Tol { abs: 0.0, rel: 0.0 })
}
