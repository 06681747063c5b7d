//! The self-check of [`crate::ops::depth_map`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::depth_map::*;
use crate::reference::rig::random_rig;
use crate::reference::{depth_map as reference, Rng};

/// Two random cameras and 4000 points kept away from pixel edges and depth bounds.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(31);
    let (hw, depth) = ([48, 80], [1.0, 30.0]);
    let cams = random_rig(&mut rng, 2, hw);
    let points = reference::random_points(&mut rng, &cams, hw, depth, 4000, 5);
    let dm = DepthMap::new(&cams, hw, depth)?;
    let pt = gpu.upload(&points, &[points.len() / 5, 5])?;
    let out = gpu.zeros(&dm.out_shape(), DType::F32)?;
    let k = dm.kernels(gpu, &pt, None, &out)?;
    let want = reference::depth_map(&cams, hw, depth, &points, 5);
    run_check(gpu, &format!("depth_map 2x{}x{} {} points", hw[0], hw[1], points.len() / 5), &k.all(), &out, &want, TOL)
}
