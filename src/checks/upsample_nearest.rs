//! The self-check of [`crate::ops::upsample_nearest`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::upsample_nearest::*;
use crate::reference::{upsample_nearest as reference, Rng, Tol};

/// An FPN top-down step: [64, 8, 22] upsampled to [64, 16, 44] plus a lateral.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(15);
    let (c, hi, wi, ho, wo) = (64, 8, 22, 16, 44);
    let x = rng.vec(c * hi * wi, -2.0, 2.0);
    let lat = rng.vec(c * ho * wo, -2.0, 2.0);
    let xt = gpu.upload(&x, &[c, hi, wi])?;
    let latt = gpu.upload(&lat, &[c, ho, wo])?;
    let out = gpu.zeros(&[c, ho, wo], DType::F32)?;
    let k = upsample_nearest(gpu, &xt, Some(&latt), &out)?;
    let up = reference::upsample_nearest(&x, [c, hi, wi], [ho, wo]);
    let want: Vec<f32> = up.iter().zip(&lat).map(|(u, l)| u + l).collect();
    // One f32 addition, the same on both sides.
    run_check(gpu, "upsample_nearest+add [64,8,22]->[64,16,44]", &[&k], &out, &want, Tol { abs: 0.0, rel: 0.0 })
}
