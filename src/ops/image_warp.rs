//! Test-time image preparation on the GPU (docs/model.md §1, `shaders/image_warp.wgsl`): the 8-bit
//! RGB source images of all cameras, uploaded packed, warped by one affine map into the network input
//! `[ncam, 3, H_in, W_in]` f32 RGB 0..255, bit-exact with OpenCV 4.x `warpAffine` (INTER_LINEAR,
//! constant-0 border). The channel reversal and normalisation are not here: the camera branch's first
//! 1x1 conv does them (`model::camera`), so the warp output is what `Detector::detect` takes.
//!
//! Source layout ([`pack_rgb`]): the cameras' `[H_src, W_src, 3]` bytes back to back, 4 bytes per u32
//! little-endian (byte `b` in word `b / 4` at bits `8 (b % 4)`), the last word zero-padded.
//! The float64 parts (inverse map, `rint` at 1/1024 px) are precomputed on the host per output row
//! and column, since WGSL has no float64; the shader adds two integers per coordinate.

use super::check_f32;
use super::matmul::idx;
use crate::calib::Mat3;
use crate::error::{shape_err, Error, Result};
use crate::gpu::{shader_params, DType, Gpu, Kernel, Shader, Tensor};
use crate::types::{RgbImage, RgbView, Rng};

pub const SHADER: Shader = Shader { name: "image_warp", parts: &[include_str!("../../shaders/image_warp.wgsl")] };

const OP: &str = "image_warp";

shader_params! {
    /// `image_warp.wgsl`'s uniform: cameras, the source and network-input sizes and out's offset.
    pub struct Params {
        pub ncam: u32,
        pub hs: u32,
        pub ws: u32,
        pub hin: u32,
        pub win: u32,
        pub out_off: u32,
        pub _pad0: u32,
        pub _pad1: u32,
    }
}
/// OpenCV stores the integer source pixel as a 16-bit short; images up to this size never reach that clamp.
const MAX_SIDE: usize = 32767;

/// A forward affine map `destination = m * (x, y, 1)` in pixels.
pub type Affine = [[f64; 3]; 2];

/// The map of the test-time augmentation `pixel_in = post_rot * pixel_src + post_tran` (the 2D part;
/// `post_rot`'s third row and column must be those of the identity).
pub fn affine_from_aug(post_rot: &Mat3, post_tran: &[f64; 3]) -> Result<Affine> {
    if post_rot[2] != [0.0, 0.0, 1.0] || post_rot[0][2] != 0.0 || post_rot[1][2] != 0.0 || post_tran[2] != 0.0 {
        return Err(Error::Invalid(format!(
            "{OP}: post_rot {post_rot:?} / post_tran {post_tran:?} is not a 2D image transform"
        )));
    }
    Ok([[post_rot[0][0], post_rot[0][1], post_tran[0]], [post_rot[1][0], post_rot[1][1], post_tran[1]]])
}

/// The cameras' HWC bytes packed 4 per u32 (the layout of the module docs).
pub fn pack_rgb(images: &[RgbView]) -> Vec<u32> {
    let bytes: usize = images.iter().map(|im| im.data.len()).sum();
    let mut words = vec![0u32; bytes.div_ceil(4)];
    for (b, &v) in images.iter().flat_map(|im| im.data.iter()).enumerate() {
        words[b / 4] |= (v as u32) << (8 * (b % 4));
    }
    words
}

/// The per-column and per-row fixed-point terms `[col_x (W), col_y (W), row_x (H), row_y (H)]` of the
/// forward map `m` (module docs); an error when `m` is singular or a term overflows 32 bits.
pub fn fixed_point_tables(m: &Affine, out_hw: [usize; 2]) -> Result<Vec<i32>> {
    let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
    if det == 0.0 || !det.is_finite() || m.iter().flatten().any(|v| !v.is_finite()) {
        return Err(Error::Invalid(format!("{OP}: the image transform {m:?} is singular or not finite")));
    }
    // OpenCV's float64 inverse: multiply by 1/det (not divide), b = -A t.
    let d = 1.0 / det;
    let (a11, a12, a21, a22) = (m[1][1] * d, m[0][1] * -d, m[1][0] * -d, m[0][0] * d);
    let b1 = -a11 * m[0][2] - a12 * m[1][2];
    let b2 = -a21 * m[0][2] - a22 * m[1][2];
    let [h, w] = out_hw;
    let mut t = Vec::with_capacity(2 * (h + w));
    let fixed = |v: f64, bias: f64| -> Result<i32> {
        let q = (v * 1024.0).round_ties_even() + bias;
        // Both terms below 2^30 in magnitude, so their sum fits an i32.
        if q.abs() < (1u32 << 30) as f64 {
            Ok(q as i32)
        } else {
            Err(Error::Invalid(format!("{OP}: the image transform {m:?} maps pixels beyond 2^20 px")))
        }
    };
    for x in 0..w {
        t.push(fixed(a11 * x as f64, 0.0)?);
    }
    for x in 0..w {
        t.push(fixed(a21 * x as f64, 0.0)?);
    }
    for y in 0..h {
        t.push(fixed(a12 * y as f64 + b1, 16.0)?);
    }
    for y in 0..h {
        t.push(fixed(a22 * y as f64 + b2, 16.0)?);
    }
    Ok(t)
}

/// The warp of `ncam` source images of one size by one map, prepared once: the packed source buffer
/// (write it every frame with [`ImageWarp::upload`]) and the fixed-point tables.
pub struct ImageWarp {
    ncam: usize,
    src_hw: [usize; 2],
    out_hw: [usize; 2],
    source: Tensor,
    table: Tensor,
}

impl ImageWarp {
    /// `ncam` images of `src_hw` warped by the forward map `m` into `out_hw`.
    pub fn new(gpu: &Gpu, ncam: usize, src_hw: [usize; 2], out_hw: [usize; 2], m: &Affine) -> Result<ImageWarp> {
        if ncam == 0 || src_hw.contains(&0) || out_hw.contains(&0) {
            return shape_err(OP, format!("{ncam} images of {src_hw:?} into {out_hw:?}"));
        }
        if src_hw.iter().chain(&out_hw).any(|&s| s > MAX_SIDE) {
            return shape_err(OP, format!("images of {src_hw:?} into {out_hw:?}: sides above {MAX_SIDE}"));
        }
        let bytes = ncam * src_hw[0] * src_hw[1] * 3;
        idx(OP, bytes)?;
        idx(OP, ncam * 3 * out_hw[0] * out_hw[1])?;
        let table = fixed_point_tables(m, out_hw)?;
        Ok(ImageWarp {
            ncam,
            src_hw,
            out_hw,
            source: gpu.zeros(&[bytes.div_ceil(4)], DType::U32)?,
            table: gpu.upload(&table, &[table.len()])?,
        })
    }

    /// The output shape `[ncam, 3, H_in, W_in]`.
    pub fn out_shape(&self) -> [usize; 4] {
        [self.ncam, 3, self.out_hw[0], self.out_hw[1]]
    }

    /// The packed source buffer the kernel reads.
    pub fn source(&self) -> &Tensor {
        &self.source
    }

    /// Checks the images: their count and size.
    pub fn check(&self, images: &[RgbView]) -> Result<()> {
        if images.len() != self.ncam {
            return shape_err(OP, format!("{} images, the warp was prepared for {}", images.len(), self.ncam));
        }
        let [h, w] = self.src_hw;
        for (i, im) in images.iter().enumerate() {
            if [im.height, im.width] != self.src_hw || im.data.len() != h * w * 3 {
                return shape_err(
                    OP,
                    format!(
                        "image {i} is {}x{} ({} bytes), the warp takes {w}x{h} RGB",
                        im.width,
                        im.height,
                        im.data.len()
                    ),
                );
            }
        }
        Ok(())
    }

    /// Checks the images ([`ImageWarp::check`]) and writes them packed into the source buffer.
    pub fn upload(&self, gpu: &Gpu, images: &[RgbView]) -> Result<()> {
        self.check(images)?;
        gpu.write(&self.source, &pack_rgb(images))
    }

    /// The dispatch writing the warped images into `out [ncam, 3, H_in, W_in]` f32.
    pub fn kernel(&self, gpu: &Gpu, out: &Tensor) -> Result<Kernel> {
        check_f32(OP, &[out])?;
        if out.shape() != self.out_shape() {
            return shape_err(OP, format!("output must be {:?}, got {:?}", self.out_shape(), out.shape()));
        }
        let [hs, ws] = self.src_hw;
        let [hin, win] = self.out_hw;
        idx(OP, out.offset() + out.numel())?;
        let params = Params {
            ncam: idx(OP, self.ncam)?,
            hs: idx(OP, hs)?,
            ws: idx(OP, ws)?,
            hin: idx(OP, hin)?,
            win: idx(OP, win)?,
            out_off: idx(OP, out.offset())?,
            _pad0: 0,
            _pad1: 0,
        };
        gpu.kernel(
            format!("image_warp {}x{ws}x{hs} -> {win}x{hin}", self.ncam),
            gpu.pipeline(&SHADER, "main", &[])?,
            &params,
            &[out, &self.source, &self.table],
            gpu.grid((self.ncam * hin * win).div_ceil(256) as u64)?,
        )
    }
}

/// A random RGB image.
pub fn random_image(rng: &mut Rng, hw: [usize; 2]) -> RgbImage {
    RgbImage { width: hw[1], height: hw[0], data: (0..hw[0] * hw[1] * 3).map(|_| rng.below(256) as u8).collect() }
}
