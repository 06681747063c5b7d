//! The depth-distribution corruption of the robustness protocol (`shaders/depth_noise.wgsl`; the
//! definitions and their sources in [`crate::model::corruption`]): in place on `img.depth_prob
//! [ncam, D, h, w]`, a pixel's whole distribution replaced, for a seeded random share of the pixels,
//! by a one-hot at a random bin or by a random normalised distribution. The frame's seed is read from
//! a 2-word u32 tensor, so one prepared kernel serves every frame (write the seed, run).

use super::{check_f32, check_nonempty};
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, DType, Gpu, Kernel, Shader, Tensor};
pub use crate::types::depth_noise::DepthNoiseMode;

pub const SHADER: Shader = Shader { name: "depth_noise", parts: &[include_str!("../../shaders/depth_noise.wgsl")] };
const OP: &str = "depth_noise";
const WG: u64 = 64;

shader_params! {
    /// `depth_noise.wgsl`'s uniform: pixels (cameras x plane), depth bins, the plane, prob's offset, the
    /// [`DepthNoiseMode`] and the corruption threshold on the hashed pixel.
    pub struct Params { pub pixels: u32, pub depth: u32, pub plane: u32, pub off: u32, pub mode: u32, pub threshold: u32 }
}

/// The shader's threshold on 24 random bits for a corrupted share `fraction` in [0, 1].
pub fn threshold(fraction: f64) -> Result<u32> {
    if !(0.0..=1.0).contains(&fraction) {
        return shape_err(OP, format!("the corrupted share of pixels {fraction} is not in [0, 1]"));
    }
    Ok((fraction * (1u64 << 24) as f64).round() as u32)
}

/// The kernel corrupting `prob [ncam, D, h, w]` (f32) in place with the frame seed in `seed` (2 u32
/// words) for the share `fraction` of the pixels.
pub fn depth_noise(gpu: &Gpu, prob: &Tensor, seed: &Tensor, mode: DepthNoiseMode, fraction: f64) -> Result<Kernel> {
    check_f32(OP, &[prob])?;
    check_nonempty(OP, &[prob])?;
    let s = prob.shape();
    if s.len() != 4 {
        return shape_err(OP, format!("depth_prob must be [ncam, D, h, w], got {s:?}"));
    }
    if seed.dtype() != DType::U32 || seed.numel() != 2 {
        return shape_err(
            OP,
            format!("the seed must be 2 u32 words, got {:?} of shape {:?}", seed.dtype(), seed.shape()),
        );
    }
    let (ncam, d, plane) = (s[0], s[1], s[2] * s[3]);
    let pixels = ncam * plane;
    if prob.numel() > u32::MAX as usize {
        return shape_err(OP, format!("{} values exceed 32-bit indexing", prob.numel()));
    }
    let params = Params {
        pixels: pixels as u32,
        depth: d as u32,
        plane: plane as u32,
        off: prob.offset() as u32,
        mode: mode as u32,
        threshold: threshold(fraction)?,
    };
    let pipeline = gpu.pipeline(&SHADER, "main", &[])?;
    gpu.kernel(format!("{OP}.{mode:?}"), pipeline, &params, &[seed, prob], gpu.grid((pixels as u64).div_ceil(WG))?)
}
