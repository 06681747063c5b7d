//! The self-check of [`crate::ops::softmax`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::softmax::*;
use crate::reference::{softmax as reference, Rng, Tol};

/// The depth-net softmax: the first 118 of 150 channels of a [150, 28, 50] map.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(11);
    let (c, d, h, w) = (150, 118, 28, 50);
    let x = rng.vec(c * h * w, -8.0, 8.0);
    let xt = gpu.upload(&x, &[c, h, w])?;
    let out = gpu.zeros(&[d, h, w], DType::F32)?;
    let k = softmax_range(gpu, &xt, 0, 0..d, &out)?;
    let want = reference::softmax(&x, [1, c, h * w], 0..d);
    run_check(gpu, "softmax channels 0..118 of [150,28,50]", &[&k], &out, &want, Tol { abs: 1e-7, rel: 1e-5 })
}
