//! Image feature per 3-D point (docs/model.md §6.4, `shaders/point_sample.wgsl`): each point picks
//! the camera that sees it nearest the principal column and samples that camera's feature map bilinearly.

use super::check_f32;
use super::matmul::idx;
use crate::calib::{inverse_affine, CameraCalib};
use crate::error::{shape_err, Error, Result};
use crate::gpu::{shader_params, DType, Gpu, Kernel, Shader, Tensor};
use crate::types::Tol;

pub const SHADER: Shader = Shader { name: "point_sample", parts: &[include_str!("../../shaders/point_sample.wgsl")] };

/// Cameras the params block of the shader holds.
pub const MAX_CAMERAS: usize = 16;

shader_params! {
    /// `point_sample.wgsl`'s uniform: points, cameras, the feature map, the output's strides (per point, per
    /// channel) and each camera's 32 floats (room for `MAX_CAMERAS`).
    pub struct Params {
        pub n: u32,
        pub ncam: u32,
        pub channels: u32,
        pub h: u32,
        pub w: u32,
        pub points_off: u32,
        pub feat_off: u32,
        pub out_off: u32,
        pub out_sp: u32,
        pub out_sc: u32,
        pub cams_off: u32,
        pub downsample: f32,
        pub cam: [[f32; 4]; 128],
    }
}

/// The layout of the sampled features.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SampleLayout {
    /// `[P, C]`: one row per point.
    PointsChannels,
    /// `[C, P]`: channels-first, as the original's `[B, C, P]` for Conv1d.
    ChannelsPoints,
}

/// The image sampling of a camera rig, prepared once per calibration (float64 products rounded to float32).
#[derive(Clone, Debug)]
pub struct PointSample {
    ncam: usize,
    downsample: f32,
    cam_words: Vec<u32>,
}

impl PointSample {
    /// `cams` carry `sensor2keyego`; `feature_downsample` maps image pixels to feature cells (8).
    pub fn new(cams: &[CameraCalib], feature_downsample: f64) -> Result<PointSample> {
        const OP: &str = "point_sample";
        if cams.is_empty() || cams.len() > MAX_CAMERAS {
            return shape_err(OP, format!("{} cameras (1 to {MAX_CAMERAS} supported)", cams.len()));
        }
        if !(feature_downsample > 0.0 && feature_downsample.is_finite()) {
            return Err(Error::Invalid(format!("{OP}: feature downsample {feature_downsample}")));
        }
        let mut cam_words = Vec::with_capacity(cams.len() * 32);
        let f = |v: f64| (v as f32).to_bits();
        for (i, cam) in cams.iter().enumerate() {
            cam.validate(&format!("{OP}: camera {i}"))?;
            let a = inverse_affine(&cam.sensor2ego)?;
            for row in &a[..3] {
                cam_words.extend(row.map(f));
            }
            for row in &cam.intrinsics {
                cam_words.extend(row.map(f));
                cam_words.push(0);
            }
            for r in 0..2 {
                cam_words.extend(cam.post_rot[r].map(f));
                cam_words.push(f(cam.post_tran[r]));
            }
            if cam_words.iter().any(|&w| !f32::from_bits(w).is_finite()) {
                return Err(Error::Invalid(format!("{OP}: camera {i}: inverse(sensor2ego) overflows float32")));
            }
        }
        Ok(PointSample { ncam: cams.len(), downsample: feature_downsample as f32, cam_words })
    }

    /// Samples `features [ncam, C, h, w]` at `points [P, 3]` (ego frame) into `out` (`[P, C]` or `[C, P]`
    /// per `layout`) and writes each point's chosen camera to `cams [P]` u32.
    pub fn kernel(
        &self,
        gpu: &Gpu,
        points: &Tensor,
        features: &Tensor,
        layout: SampleLayout,
        out: &Tensor,
        cams: &Tensor,
    ) -> Result<Kernel> {
        const OP: &str = "point_sample";
        check_f32(OP, &[points, features, out])?;
        let n = match *points.shape() {
            [n, 3] => n,
            ref s => return shape_err(OP, format!("points must be [P, 3], got {s:?}")),
        };
        let (c, h, w) = match *features.shape() {
            [nc, c, h, w] if nc == self.ncam && c * h * w > 0 => (c, h, w),
            ref s => return shape_err(OP, format!("features must be [{}, C, h, w], got {s:?}", self.ncam)),
        };
        let (want, sp, sc) = match layout {
            SampleLayout::PointsChannels => ([n, c], c, 1),
            SampleLayout::ChannelsPoints => ([c, n], 1, n),
        };
        if out.shape() != want {
            return shape_err(OP, format!("output must be {want:?} for {layout:?}, got {:?}", out.shape()));
        }
        if cams.dtype() != DType::U32 || cams.shape() != [n] {
            return shape_err(OP, format!("cams must be u32 [{n}], got {:?} {:?}", cams.dtype(), cams.shape()));
        }
        for t in [points, features, out, cams] {
            idx(OP, t.offset() + t.numel())?;
        }
        let mut params = Params {
            n: idx(OP, n)?,
            ncam: idx(OP, self.ncam)?,
            channels: idx(OP, c)?,
            h: idx(OP, h)?,
            w: idx(OP, w)?,
            points_off: idx(OP, points.offset())?,
            feat_off: idx(OP, features.offset())?,
            out_off: idx(OP, out.offset())?,
            out_sp: idx(OP, sp)?,
            out_sc: idx(OP, sc)?,
            cams_off: idx(OP, cams.offset())?,
            downsample: self.downsample,
            cam: [[0.0; 4]; 128],
        };
        bytemuck::cast_slice_mut::<[f32; 4], u32>(&mut params.cam)[..self.cam_words.len()]
            .copy_from_slice(&self.cam_words);
        gpu.kernel(
            format!("point_sample {n} points {}x{c}x{h}x{w}", self.ncam),
            gpu.pipeline(&SHADER, "main", &[])?,
            &params,
            &[points, features, out, cams],
            gpu.grid((idx(OP, n * c)? as u64).div_ceil(256))?,
        )
    }
}

/// The sampling position is computed in float32: `q = A p` has terms up to |p| ≈ 60 m, so the pixel
/// `fx q_x / q_z` carries ~1e-3 px of rounding (5e-4 image px after the 0.54 resize, /8 in feature
/// cells ≈ 1e-4); bilinear values of features in [-1, 1] change by at most 2 per cell, so 2e-4 absolute
/// (plus the 4-term weighted sum's few ulp).
pub const TOL: Tol = Tol { abs: 3e-4, rel: 1e-5 };
