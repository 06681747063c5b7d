//! The self-check of [`crate::ops::top_k`]: the operator on random input against its CPU twin.

use super::{run_check_u32, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::top_k::*;
use crate::ops::Count;
use crate::reference::{top_k as reference, Rng};

/// The head's proposals at nuScenes size: top 200 of 10x180x180 scores with many ties.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let (n, k) = (324_000, 200);
    let mut rng = Rng::new(101);
    let scores: Vec<f32> = (0..n).map(|_| rng.below(5000) as f32 / 5000.0).collect();
    let top = TopK::new(gpu, n, k)?;
    let st = gpu.upload(&scores, &[n])?;
    let (it, vt) = (gpu.zeros(&[k], DType::U32)?, gpu.zeros(&[k], DType::F32)?);
    let passes = top.kernels(gpu, &st, Count::Host(n), &it, &vt)?;
    let (want, _) = reference::top_k(&scores, k);
    run_check_u32(gpu, "top_k 200 of [324000]", &passes.kernels(), &[&it], &want)
}
