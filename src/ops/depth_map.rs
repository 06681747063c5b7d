//! LiDAR depth maps per camera (ARCHITECTURE.md §1, `shaders/depth_map.wgsl`): all input points
//! projected into every camera's input image, each pixel keeping its nearest depth in `[d0, d1)`.

use super::matmul::idx;
use super::{check_f32, run_check, Check};
use crate::calib::{inverse_affine, CameraCalib};
use crate::error::{shape_err, Error, Result};
use crate::gpu::{DType, Gpu, Kernel, Shader, Tensor};
use crate::reference::{depth_map as reference, rig::random_rig, Rng, Tol};

pub const SHADER: Shader = Shader { name: "depth_map", parts: &[include_str!("../../shaders/depth_map.wgsl")] };

/// Cameras the params block of the shader holds.
pub const MAX_CAMERAS: usize = 16;
const CAM_WORDS: usize = 24;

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
        let mut params = [n, stride, points.offset(), out.offset(), self.ncam, h, w]
            .into_iter()
            .map(|v| idx(OP, v))
            .collect::<Result<Vec<u32>>>()?;
        idx(OP, n * stride + points.offset())?;
        idx(OP, self.ncam * h * w + out.offset())?;
        params.extend([self.depth[0].to_bits(), self.depth[1].to_bits(), 0, 0, 0]);
        params.extend(&self.cam_words);
        // The uniform block always holds MAX_CAMERAS cameras.
        params.resize(12 + MAX_CAMERAS * CAM_WORDS, 0);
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
