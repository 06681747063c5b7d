//! The self-check of [`crate::ops::elementwise`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::elementwise::*;
use crate::reference::{elementwise as reference, Rng, Tol};
use crate::types::Act;

/// GELU and a broadcast add on random input against the reference.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(7);
    let (c, hw) = (64, 1000);
    let a = rng.vec(c * hw, -4.0, 4.0);
    let b = rng.vec(c, -1.0, 1.0);
    let (at, bt) = (gpu.upload(&a, &[c, hw])?, gpu.upload(&b, &[c])?);
    let out = gpu.zeros(&[c, hw], DType::F32)?;
    let k = binary(gpu, BinaryOp::Add, Act::Gelu, &at, &bt, hw, &out)?;
    let want = reference::elementwise(BinaryOp::Add, Act::Gelu, &a, &b, hw);
    run_check(gpu, "elementwise add+gelu [64,1000]", &[&k], &out, &want, Tol { abs: 2e-6, rel: 2e-6 })
}
