//! CPU twin of `ops::depth_noise` (the robustness protocol's depth-distribution corruption): the same
//! random numbers (the lowbias32 hash, keyed as `shaders/depth_noise.wgsl` documents), written as plain
//! loops, the random rows normalised with a float64 sum.

use crate::error::{Error, Result};
use crate::types::depth_noise::DepthNoiseMode;

fn lowbias32(v: u32) -> u32 {
    let mut x = v;
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^= x >> 16;
    x
}

/// Corrupts `prob [ncam, D, h, w]` in place: each pixel whose selection draw falls under `fraction`
/// gets a one-hot at a random bin or a random distribution (uniform (0, 1] values over their sum).
pub fn depth_noise(
    prob: &mut [f32],
    shape: [usize; 4],
    seed: [u32; 2],
    mode: DepthNoiseMode,
    fraction: f64,
) -> Result<()> {
    let [ncam, d, h, w] = shape;
    if prob.len() != ncam * d * h * w {
        return Err(Error::Invalid(format!("depth_noise: {} values for shape {shape:?}", prob.len())));
    }
    if !(0.0..=1.0).contains(&fraction) {
        return Err(Error::Invalid(format!("depth_noise: share {fraction} not in [0, 1]")));
    }
    let threshold = (fraction * 16_777_216.0).round() as u32;
    let plane = h * w;
    for cam in 0..ncam {
        for pix in 0..plane {
            let p = (cam * plane + pix) as u32;
            let base = lowbias32(lowbias32(p ^ lowbias32(seed[1])) ^ seed[0]);
            if lowbias32(base ^ 0x68bc_21eb) >> 8 >= threshold {
                continue;
            }
            let at = |k: usize| cam * d * plane + k * plane + pix;
            match mode {
                DepthNoiseMode::OneHot => {
                    let bin = (lowbias32(base ^ 0x02e5_be93) % d as u32) as usize;
                    for k in 0..d {
                        prob[at(k)] = if k == bin { 1.0 } else { 0.0 };
                    }
                }
                DepthNoiseMode::Random => {
                    let u: Vec<f64> = (0..d)
                        .map(|k| ((lowbias32(base ^ lowbias32(k as u32 ^ 0x9e37_79b9)) >> 8) + 1) as f64 / 16_777_216.0)
                        .collect();
                    let sum: f64 = u.iter().sum();
                    for k in 0..d {
                        prob[at(k)] = (u[k] / sum) as f32;
                    }
                }
            }
        }
    }
    Ok(())
}
