//! The self-check of [`crate::ops::point_sample`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::point_sample::*;
use crate::reference::rig::random_rig;
use crate::reference::{point_sample as reference, Rng};

/// A random 3-camera rig, 300 points around it, 12 channels of 12x20 features.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(51);
    let input_hw = [96, 160];
    let cams = random_rig(&mut rng, 3, input_hw);
    let (c, h, w) = (12, 12, 20);
    let points = reference::random_points(&mut rng, &cams, 8.0, 300);
    let feats = rng.vec(3 * c * h * w, -1.0, 1.0);
    let ps = PointSample::new(&cams, 8.0)?;
    let (pt, ft) = (gpu.upload(&points, &[300, 3])?, gpu.upload(&feats, &[3, c, h, w])?);
    let out = gpu.zeros(&[300, c], DType::F32)?;
    let cam_out = gpu.zeros(&[300], DType::U32)?;
    let k = ps.kernel(gpu, &pt, &ft, SampleLayout::PointsChannels, &out, &cam_out)?;
    let want = reference::point_sample(&cams, 8.0, &points, &feats, [3, c, h, w]).features;
    run_check(gpu, "point_sample 300 points 3x12x12x20", &[&k], &out, &want, TOL)
}
