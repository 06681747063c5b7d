//! The self-check of [`crate::ops::image_warp`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::image_warp::*;
use crate::reference::{image_warp as reference, Rng};

/// Two random 37x53 images through the tiny config's kind of warp (scale 0.54, crop): exact.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(61);
    let (src_hw, out_hw) = ([37, 53], [17, 26]);
    let m = [[0.54, 0.0, -1.0], [0.0, 0.54, -2.0]];
    let images = [random_image(&mut rng, src_hw), random_image(&mut rng, src_hw)];
    let warp = ImageWarp::new(gpu, 2, src_hw, out_hw, &m)?;
    warp.upload(gpu, &[images[0].view(), images[1].view()])?;
    let out = gpu.zeros(&warp.out_shape(), DType::F32)?;
    let k = warp.kernel(gpu, &out)?;
    let want: Vec<f32> = images.iter().flat_map(|im| reference::warp_affine(&im.data, src_hw, &m, out_hw)).collect();
    let exact = crate::reference::Tol { abs: 0.0, rel: 0.0 };
    run_check(gpu, "image_warp 2x53x37 -> 26x17", &[&k], &out, &want, exact)
}
