//! The self-check of [`crate::ops::permute`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::permute::*;
use crate::reference::{permute as reference, Rng, Tol};

/// Gather of a [1000, 192] matrix by a random permutation, then the scatter back: exactly the input.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let (n, c) = (1000, 192);
    let mut rng = Rng::new(31);
    let x = rng.vec(n * c, -1.0, 1.0);
    let perm = reference::random_permutation(&mut rng, n);
    let (xt, pt) = (gpu.upload(&x, &[n, c])?, gpu.upload(&perm, &[n])?);
    let (mid, back) = (gpu.zeros(&[n, c], DType::F32)?, gpu.zeros(&[n, c], DType::F32)?);
    let g = gather(gpu, &xt, &pt, n, false, &mid)?;
    let s = scatter(gpu, &mid, &pt, n, false, &back)?;
    // A permutation moves values; nothing may change.
    run_check(gpu, &format!("permute gather+scatter [{n},{c}]"), &[&g, &s], &back, &x, Tol { abs: 0.0, rel: 0.0 })
}
