//! The self-check of [`crate::ops::rms_norm`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::rms_norm::*;
use crate::reference::{rms_norm as reference, Rng, Tol};

/// A Mamba block's RMSNorm (eps 1e-5) on [2000, 128] rows.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(13);
    let (rows, c) = (2000, 128);
    let x = rng.vec(rows * c, -3.0, 3.0);
    let w = rng.vec(c, 0.5, 1.5);
    let xt = gpu.upload(&x, &[rows, c])?;
    let wt = gpu.upload(&w, &[c])?;
    let out = gpu.zeros(&[rows, c], DType::F32)?;
    let k = rms_norm(gpu, &xt, &wt, 1e-5, &out)?;
    let want = reference::rms_norm(&x, c, &w, 1e-5);
    run_check(gpu, "rms_norm [2000,128]", &[&k], &out, &want, Tol { abs: 1e-6, rel: 2e-6 })
}
