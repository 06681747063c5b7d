//! The self-check of [`crate::ops::layer_norm`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::layer_norm::*;
use crate::reference::{layer_norm as reference, Rng, Tol};
use crate::types::Act;

/// The DCN guide's LayerNorm + GELU on [2000, 256] rows.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(12);
    let (rows, c) = (2000, 256);
    let x = rng.vec(rows * c, -3.0, 5.0);
    let w = rng.vec(c, 0.5, 1.5);
    let b = rng.vec(c, -0.5, 0.5);
    let xt = gpu.upload(&x, &[rows, c])?;
    let (wt, bt) = (gpu.upload(&w, &[c])?, gpu.upload(&b, &[c])?);
    let out = gpu.zeros(&[rows, c], DType::F32)?;
    let k = layer_norm(gpu, &xt, &wt, &bt, 1e-6, Act::Gelu, &out)?;
    let want = reference::layer_norm(&x, c, &w, &b, 1e-6, Act::Gelu);
    run_check(gpu, "layer_norm+gelu [2000,256]", &[&k], &out, &want, Tol { abs: 2e-6, rel: 2e-6 })
}
