//! The self-check of [`crate::ops::depth_noise`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::Gpu;
use crate::ops::depth_noise::*;
use crate::reference::{depth_noise as reference, Rng, Tol};

/// Both modes on a [2, 118, 14, 25] softmax output, half the pixels corrupted.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(41);
    let shape = [2, 118, 14, 25];
    let prob = rng.vec(shape.iter().product(), 0.0, 1.0);
    let seed_words = [0x1234_5678, 0x9abc_def0];
    let seed = gpu.upload(&seed_words, &[2])?;
    let mut want = prob.clone();
    reference::depth_noise(&mut want, shape, seed_words, DepthNoiseMode::OneHot, 0.5)?;
    reference::depth_noise(&mut want, shape, seed_words, DepthNoiseMode::Random, 0.5)?;
    let t = gpu.upload(&prob, &shape)?;
    let ks = [
        depth_noise(gpu, &t, &seed, DepthNoiseMode::OneHot, 0.5)?,
        depth_noise(gpu, &t, &seed, DepthNoiseMode::Random, 0.5)?,
    ];
    // Idempotent (a corrupted pixel's values depend on the seed and the pixel only), so the check's
    // repeated runs give the same result.
    let tol = Tol { abs: 1e-7, rel: 2e-5 };
    run_check(gpu, "depth_noise one-hot + random, half of [2,118,14,25]", &[&ks[0], &ks[1]], &t, &want, tol)
}
