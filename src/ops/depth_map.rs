//! LiDAR depth maps per camera (docs/model.md §1, `shaders/depth_map.wgsl`): all input points
//! projected into every camera's input image, each pixel keeping its nearest depth in `[d0, d1)`.

use super::check_f32;
use super::matmul::idx;
use crate::calib::{inverse_affine, CameraCalib};
use crate::error::{shape_err, Error, Result};
use crate::gpu::{shader_params, DType, Gpu, Kernel, Shader, Tensor};
use crate::types::Tol;

pub const SHADER: Shader = Shader { name: "depth_map", parts: &[include_str!("../../shaders/depth_map.wgsl")] };

/// Cameras the params block of the shader holds.
pub const MAX_CAMERAS: usize = 16;
const CAM_WORDS: usize = 24;

shader_params! {
    /// `depth_map.wgsl`'s uniform: points, cameras, image size, the kept depth range and each camera's
    /// `CAM_WORDS` floats (room for `MAX_CAMERAS`).
    pub struct Params {
        pub n: u32,
        pub stride: u32,
        pub points_off: u32,
        pub out_off: u32,
        pub ncam: u32,
        pub h: u32,
        pub w: u32,
        pub d0: f32,
        pub d1: f32,
        pub _pad0: u32,
        pub _pad1: u32,
        pub _pad2: u32,
        pub cam: [[f32; 4]; 96],
    }
}

/// The depth-map projection of a camera rig, prepared once per calibration: the per-camera
/// `K * inverse(sensor2ego)` (3x4) and the image augmentation, products in float64 rounded to float32.
#[derive(Clone, Debug)]
pub struct DepthMap {
    ncam: usize,
    input_hw: [usize; 2],
    depth: [f32; 2],
    cam_words: Vec<u32>,
}

/// The two dispatches of a depth map: zero the maps, then scatter the points (run in this order).
#[derive(Debug)]
pub struct DepthMapKernels {
    pub clear: Kernel,
    pub scatter: Kernel,
}

impl DepthMapKernels {
    pub fn all(&self) -> [&Kernel; 2] {
        [&self.clear, &self.scatter]
    }
}

impl DepthMap {
    /// `cams` with their own `sensor2ego`; `input_hw` the network input size `[H_in, W_in]`;
    /// `depth` the kept range `[d0, d1)` (`0 < d0 < d1`, from `camera.depth_bins`).
    // The matrix products read clearest with row and column indices.
    #[allow(clippy::needless_range_loop)]
    pub fn new(cams: &[CameraCalib], input_hw: [usize; 2], depth: [f64; 2]) -> Result<DepthMap> {
        const OP: &str = "depth_map";
        if cams.is_empty() || cams.len() > MAX_CAMERAS {
            return shape_err(OP, format!("{} cameras (1 to {MAX_CAMERAS} supported)", cams.len()));
        }
        if input_hw.contains(&0) {
            return shape_err(OP, format!("empty image size {input_hw:?}"));
        }
        let d = [depth[0] as f32, depth[1] as f32];
        // The nearest-depth compare-and-swap orders positive floats by their bits, 0 meaning empty.
        if !(d[0] > 0.0 && d[0] < d[1] && d[1].is_finite()) {
            return Err(Error::Invalid(format!("{OP}: depth range {depth:?} must satisfy 0 < d0 < d1")));
        }
        let mut cam_words = Vec::with_capacity(cams.len() * CAM_WORDS);
        for (i, cam) in cams.iter().enumerate() {
            cam.validate(&format!("{OP}: camera {i}"))?;
            let ego2cam = inverse_affine(&cam.sensor2ego)?;
            let k = &cam.intrinsics;
            for r in 0..3 {
                for c in 0..4 {
                    let v: f64 = (0..3).map(|j| k[r][j] * ego2cam[j][c]).sum();
                    cam_words.push((v as f32).to_bits());
                }
            }
            for r in 0..3 {
                for c in 0..3 {
                    cam_words.push((cam.post_rot[r][c] as f32).to_bits());
                }
                cam_words.push((cam.post_tran[r] as f32).to_bits());
            }
            if cam_words.iter().any(|&w| !f32::from_bits(w).is_finite()) {
                return Err(Error::Invalid(format!(
                    "{OP}: camera {i}: the projection K * inverse(sensor2ego) overflows float32"
                )));
            }
        }
        Ok(DepthMap { ncam: cams.len(), input_hw, depth: d, cam_words })
    }

    /// The shape of the output, `[ncam, H_in, W_in]`.
    pub fn out_shape(&self) -> [usize; 3] {
        [self.ncam, self.input_hw[0], self.input_hw[1]]
    }

    /// Prepares the depth maps of `points [N, F]` (`F >= 3`, x y z first, ego frame) into
    /// `out [ncam, H_in, W_in]` f32. With `count` (a u32 tensor) the shader reads the number of points
    /// from its first element (clamped to N), so `points` can be a capacity buffer reused across frames.
    /// No points give all-zero maps.
    pub fn kernels(&self, gpu: &Gpu, points: &Tensor, count: Option<&Tensor>, out: &Tensor) -> Result<DepthMapKernels> {
        const OP: &str = "depth_map";
        check_f32(OP, &[points, out])?;
        let (n, stride) = match *points.shape() {
            [n, f] if f >= 3 => (n, f),
            ref s => return shape_err(OP, format!("points must be [N, F >= 3], got {s:?}")),
        };
        if out.shape() != self.out_shape() {
            return shape_err(OP, format!("output must be {:?}, got {:?}", self.out_shape(), out.shape()));
        }
        if let Some(c) = count {
            if c.dtype() != DType::U32 || c.numel() == 0 {
                return shape_err(OP, format!("count must be a u32 tensor, got {:?} {:?}", c.dtype(), c.shape()));
            }
        }
        let [h, w] = self.input_hw;
        idx(OP, n * stride + points.offset())?;
        idx(OP, self.ncam * h * w + out.offset())?;
        let mut params = Params {
            n: idx(OP, n)?,
            stride: idx(OP, stride)?,
            points_off: idx(OP, points.offset())?,
            out_off: idx(OP, out.offset())?,
            ncam: idx(OP, self.ncam)?,
            h: idx(OP, h)?,
            w: idx(OP, w)?,
            d0: self.depth[0],
            d1: self.depth[1],
            ..bytemuck::Zeroable::zeroed()
        };
        bytemuck::cast_slice_mut::<[f32; 4], u32>(&mut params.cam)[..self.cam_words.len()]
            .copy_from_slice(&self.cam_words);
        let has_count = count.is_some() as u32 as f64;
        let label = format!("depth_map {}x{h}x{w}", self.ncam);
        let clear = gpu.kernel(
            format!("{label} clear"),
            gpu.pipeline(&SHADER, "clear", &[])?,
            &params,
            &[out],
            gpu.grid((self.ncam * h * w).div_ceil(256) as u64)?,
        )?;
        let scatter = gpu.kernel(
            format!("{label} scatter {n} points"),
            gpu.pipeline(&SHADER, "scatter", &[("HAS_COUNT", has_count)])?,
            &params,
            &[out, points, count.unwrap_or(points)],
            gpu.grid(n.div_ceil(256) as u64)?,
        )?;
        Ok(DepthMapKernels { clear, scatter })
    }
}

/// Pixels are decided identically away from rounding boundaries (the test points keep clear of them);
/// a kept depth is `P_row2 · (p, 1)` in float32, whose terms reach |P|·|p| ≈ 60 for points at 60 m, so it
/// differs from the float64 reference by a few ulp of 60 (≈ 1e-5) plus the final rounding.
pub const TOL: Tol = Tol { abs: 3e-5, rel: 2e-6 };
