//! The self-check of [`crate::ops::bev_pool`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::bev_pool::*;
use crate::reference::rig::random_rig;
use crate::reference::{bev_pool as reference, Rng};

/// Three random cameras, 12 depth bins, 10x16 features, 6 channels into a 24x20 grid.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(41);
    let desc = BevPoolDesc {
        input_hw: [80, 128],
        feature_hw: [10, 16],
        depth_bins: [1.0, 25.0, 2.0],
        grid: BevGrid { x: [-24.0, 24.0, 2.0], y: [-20.0, 20.0, 2.0], z: [-3.0, 5.0, 8.0] },
        channels: 6,
    };
    let cams = random_rig(&mut rng, 3, desc.input_hw);
    let pool = BevPool::new(gpu, &cams, &desc)?;
    let depth = rng.vec(pool.depth_shape().iter().product(), 0.0, 1.0);
    let ctx = rng.vec(pool.context_shape().iter().product(), -1.0, 1.0);
    let (dt, ct) = (gpu.upload(&depth, &pool.depth_shape())?, gpu.upload(&ctx, &pool.context_shape())?);
    let out = gpu.zeros(&pool.out_shape(), DType::F32)?;
    let k = pool.kernels(gpu, &dt, &ct, &out)?;
    let want = reference::bev_pool(&cams, &desc, &depth, &ctx);
    let tol = tolerance(pool.max_interval());
    let what = format!("bev_pool 3x12x10x16 -> 6x20x24 ({} points)", pool.kept_points());
    run_check(gpu, &what, &k.all(), &out, &want, tol)
}
