//! The self-check of [`crate::ops::bev_scatter`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::bev_scatter::*;
use crate::ops::Count;
use crate::reference::{bev_scatter as reference, Rng};

/// 5000 random rows of 24 channels on a 100x90 grid (some duplicates, some off the grid).
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let (n, c, hw) = (5000, 24, [100, 90]);
    let mut rng = Rng::new(81);
    let coords = reference::random_coords(&mut rng, n, hw);
    let rows = rng.vec(n * c, -1.0, 1.0);
    let s = BevScatter::new(gpu, c, hw, n)?;
    let (rt, ct) = (gpu.upload(&rows, &[n, c])?, gpu.upload(&coords, &[n, 4])?);
    let dense = gpu.zeros(&[c, hw[0], hw[1]], DType::F32)?;
    let passes = s.kernels(gpu, &rt, &ct, Count::Host(n), &dense)?;
    let want = reference::bev_scatter(&rows, &coords, n, c, hw);
    run_check(gpu, "bev_scatter [5000, 24] -> [24, 100, 90]", &passes.kernels(), &dense, &want.dense, TOL)
}
