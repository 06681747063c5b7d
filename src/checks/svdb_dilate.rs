//! The self-check of [`crate::ops::svdb_dilate`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::Gpu;
use crate::ops::svdb_dilate::*;
use crate::ops::Count;
use crate::reference::{svdb_dilate as reference, Rng};

/// A 120x100 BEV with 3000 voxels of 32 channels, logits in [-3, 3], against the CPU twin.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let (hw, c, cap, n) = ([120, 100], 32, 12000, 3000);
    let mut rng = Rng::new(91);
    let (coords, feats, logits, add) = reference::random_case(&mut rng, hw, c, cap, n);
    let d = SvdbDilate::new(gpu, c, hw, cap, 0.4)?;
    let (ct, ft) = (gpu.upload(&coords, &[cap, 4])?, gpu.upload(&feats, &[cap, c])?);
    let (lt, at) = (gpu.upload(&logits, &hw)?, gpu.upload(&add, &[c])?);
    let passes = d.kernels(gpu, &lt, &ct, &ft, Count::Host(n), &at)?;
    let want = reference::svdb_dilate(&logits, hw, &coords, &feats, n, cap, &add, 0.4);
    let mut check = run_check(gpu, "svdb_dilate 120x100, 3000 voxels", &passes.kernels(), &ft, &want.features, TOL)?;
    // Both runs (run_check times a second one) start from the same 3000 voxels: the same result.
    check.passed &= gpu.download::<i32>(&ct)? == want.coords;
    Ok(check)
}
