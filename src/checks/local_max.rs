//! The self-check of [`crate::ops::local_max`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::local_max::*;
use crate::reference::{local_max as reference, Rng};

/// A 10-class 60x50 map of coarse levels (many plateaus), classes 8 and 9 skipped.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(61);
    let (k, y, x) = (10, 60, 50);
    let heat: Vec<f32> = (0..k * y * x).map(|_| rng.below(6) as f32 / 5.0).collect();
    let ht = gpu.upload(&heat, &[k, y, x])?;
    let out = gpu.zeros(&[k, y, x], DType::F32)?;
    let kern = local_max(gpu, &ht, &[8, 9], &out)?;
    let want = reference::local_max(&heat, k, y, x, &[8, 9]);
    run_check(gpu, "local_max 10x60x50 skip 8,9", &[&kern], &out, &want, TOL)
}
