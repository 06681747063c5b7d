//! The on-disk frame format (docs/frame-format.md): a directory holding `frame.json`, the
//! LiDAR points and one image per camera.
//!
//! - `points.bin`: float32 little-endian rows of `lidar.point_features` values (the nuScenes
//!   `.pcd.bin` layout), in the ego frame.
//! - `frame.json`: `{"points": "points.bin", "cameras": [{"name", "image", "intrinsics" [3x3],
//!   "sensor2ego"}, ...]}`; `sensor2ego` is a row-major 4x4 matrix or `{"translation": [x,y,z],
//!   "rotation": [w,x,y,z]}` (nuScenes convention). Optional: a per-camera `ego2global` (the ego pose
//!   at that camera's timestamp; camera 0's is the key pose the lift-splat works in, docs/model.md
//!   §1), a frame-level `ego2global` (the ego pose the points are expressed in — for nuScenes frames
//!   CAM_FRONT's, as the original's `ToEgo` — for exporting boxes to the global frame) and
//!   `sample_token` (nuScenes).
//! - images: PNG (RGB or RGBA, alpha ignored) or JPEG (YCbCr, RGB or grayscale), at the config's
//!   `camera.src_size_hw` (checked from the header, before the image is decoded).
//!
//! [`FrameData::read`] checks everything against the config and returns the cameras in the config's
//! order; nothing is truncated or guessed: every mismatch is an error naming the file and field.

use std::fs;
use std::io::Cursor;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::calib::{check_rigid, finite_f32, Mat3, Mat4};
use crate::error::{Error, Result};
use crate::files::{path_inside, safe_file_name, write_atomic, write_bytes};
use crate::model::config::Config;
pub use crate::types::{RgbImage, RgbView};

/// One camera of a frame: its calibration and its image.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraView {
    /// One of the config's `camera.names`.
    pub name: String,
    /// `K`: camera coordinates to source-image pixels.
    pub intrinsics: Mat3,
    /// Camera to ego (rigid).
    pub sensor2ego: Mat4,
    /// The ego pose at this camera's timestamp, when the frame carries it.
    pub ego2global: Option<Mat4>,
    /// The camera's image at the config's `camera.src_size_hw`.
    pub image: RgbImage,
}

/// A whole frame in memory, cameras in the config's order.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameData {
    /// `[N, point_features]` row-major, ego frame.
    pub points: Vec<f32>,
    /// Values per point row (the config's `lidar.point_features`).
    pub point_features: usize,
    /// One per camera, in the config's `camera.names` order.
    pub cameras: Vec<CameraView>,
    /// The ego pose the points are in (nuScenes: CAM_FRONT's), for boxes in the global frame.
    pub ego2global: Option<Mat4>,
    /// The nuScenes sample the frame was built from, for the submission file.
    pub sample_token: Option<String>,
}

/// `frame.json` as written on disk.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FrameJson {
    points: String,
    cameras: Vec<CameraJson>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    ego2global: Option<PoseJson>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    sample_token: Option<String>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraJson {
    name: String,
    image: String,
    intrinsics: Mat3,
    sensor2ego: PoseJson,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    ego2global: Option<PoseJson>,
}

/// A rigid transform: a 4x4 matrix or nuScenes' translation + unit quaternion `[w, x, y, z]`.
#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum PoseJson {
    Matrix(Mat4),
    TranslationRotation { translation: [f64; 3], rotation: [f64; 4] },
}

impl PoseJson {
    fn to_matrix(&self, what: &str) -> Result<Mat4> {
        let m = match self {
            PoseJson::Matrix(m) => *m,
            PoseJson::TranslationRotation { translation: t, rotation: q } => {
                let r = quaternion_to_matrix(*q).ok_or_else(|| {
                    Error::Invalid(format!("{what}: rotation quaternion {q:?} is not a finite non-zero quaternion"))
                })?;
                let mut m = [[0.0; 4]; 4];
                for i in 0..3 {
                    m[i][..3].copy_from_slice(&r[i]);
                    m[i][3] = t[i];
                }
                m[3][3] = 1.0;
                m
            }
        };
        if !m.iter().flatten().all(|v| v.is_finite()) {
            return Err(Error::Invalid(format!("{what} has a NaN or infinite value")));
        }
        finite_f32(what, m.iter().flatten())?;
        check_rigid(&m, what)?;
        Ok(m)
    }
}

/// The rotation of quaternion `[w, x, y, z]` (normalised first, as nuScenes' pyquaternion does).
pub fn quaternion_to_matrix(q: [f64; 4]) -> Option<Mat3> {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !n.is_finite() || n == 0.0 {
        return None;
    }
    let [w, x, y, z] = q.map(|v| v / n);
    Some([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ])
}

fn file_err(path: &Path, message: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("{}: {message}", path.display()))
}

impl FrameData {
    /// Reads the frame directory `dir` for `cfg`: every config camera exactly once (any order in the
    /// file), images at `camera.src_size_hw`, points in whole rows of `lidar.point_features`.
    pub fn read(dir: &Path, cfg: &Config) -> Result<FrameData> {
        let json_path = dir.join("frame.json");
        let bytes = fs::read(&json_path).map_err(|e| file_err(&json_path, e))?;
        FrameData::parse(&bytes, dir, cfg)
    }

    /// [`FrameData::read`] of the bytes of a `frame.json` in the folder `dir` (where its points and
    /// images are read from, confined to it).
    pub fn parse(frame_json: &[u8], dir: &Path, cfg: &Config) -> Result<FrameData> {
        let json_path = dir.join("frame.json");
        let json: FrameJson = serde_json::from_slice(frame_json).map_err(|e| file_err(&json_path, e))?;

        let f = cfg.lidar.point_features;
        let points_path = path_inside(dir, &json.points, &format!("{}: points", json_path.display()))?;
        let points = read_points(&points_path, f)?;

        let names = &cfg.camera.names;
        for (i, cam) in json.cameras.iter().enumerate() {
            if !names.contains(&cam.name) {
                return Err(file_err(
                    &json_path,
                    format!("cameras[{i}] `{}` is not one of the config's cameras {names:?}", cam.name),
                ));
            }
            if json.cameras[..i].iter().any(|c| c.name == cam.name) {
                return Err(file_err(&json_path, format!("camera `{}` appears twice", cam.name)));
            }
        }
        let missing: Vec<&String> = names.iter().filter(|n| !json.cameras.iter().any(|c| &c.name == *n)).collect();
        if !missing.is_empty() {
            return Err(file_err(&json_path, format!("cameras {missing:?} of the config are missing")));
        }

        let mut cameras = Vec::with_capacity(names.len());
        for name in names {
            let cam = json.cameras.iter().find(|c| &c.name == name).expect("checked above");
            let what = format!("{}: camera `{name}`", json_path.display());
            if !cam.intrinsics.iter().flatten().all(|v| v.is_finite()) {
                return Err(Error::Invalid(format!("{what}: intrinsics have a NaN or infinite value")));
            }
            finite_f32(&format!("{what}: intrinsics"), cam.intrinsics.iter().flatten())?;
            let image_path = path_inside(dir, &cam.image, &format!("{what}: image"))?;
            let image = read_image(&image_path, Some(cfg.camera.src_size_hw))?;
            cameras.push(CameraView {
                name: name.clone(),
                intrinsics: cam.intrinsics,
                sensor2ego: cam.sensor2ego.to_matrix(&format!("{what}: sensor2ego"))?,
                ego2global: cam.ego2global.as_ref().map(|p| p.to_matrix(&format!("{what}: ego2global"))).transpose()?,
                image,
            });
        }
        let some_poses = cameras.iter().filter(|c| c.ego2global.is_some()).count();
        if some_poses != 0 && some_poses != cameras.len() {
            return Err(file_err(
                &json_path,
                format!("{some_poses} of {} cameras carry ego2global: give it for all or none", cameras.len()),
            ));
        }
        let ego2global = json
            .ego2global
            .as_ref()
            .map(|p| p.to_matrix(&format!("{}: ego2global", json_path.display())))
            .transpose()?;
        Ok(FrameData { points, point_features: f, cameras, ego2global, sample_token: json.sample_token })
    }

    /// Writes the frame as `dir/frame.json`, `dir/points.bin` and `dir/<camera name>.png`, creating
    /// `dir` if needed; each file whole or absent, frame.json last (a camera name that is not a safe file
    /// name is an error before anything is written).
    pub fn write(&self, dir: &Path) -> Result<()> {
        if self.point_features == 0 || !self.points.len().is_multiple_of(self.point_features) {
            return Err(Error::Invalid(format!(
                "frame has {} point values, not whole rows of {} features",
                self.points.len(),
                self.point_features
            )));
        }
        for cam in &self.cameras {
            safe_file_name(&cam.name, "camera name")?;
        }
        fs::create_dir_all(dir).map_err(|e| file_err(dir, e))?;
        let mut cameras = Vec::with_capacity(self.cameras.len());
        for cam in &self.cameras {
            let image = format!("{}.png", cam.name);
            write_png(&dir.join(&image), &cam.image)?;
            cameras.push(CameraJson {
                name: cam.name.clone(),
                image,
                intrinsics: cam.intrinsics,
                sensor2ego: PoseJson::Matrix(cam.sensor2ego),
                ego2global: cam.ego2global.map(PoseJson::Matrix),
            });
        }
        let points_path = dir.join("points.bin");
        let bytes: Vec<u8> = self.points.iter().flat_map(|v| v.to_le_bytes()).collect();
        write_bytes(&points_path, &bytes)?;
        let json = FrameJson {
            points: "points.bin".into(),
            cameras,
            ego2global: self.ego2global.map(PoseJson::Matrix),
            sample_token: self.sample_token.clone(),
        };
        let json_path = dir.join("frame.json");
        let text = serde_json::to_string_pretty(&json).expect("plain data serialises");
        write_bytes(&json_path, text.as_bytes())
    }

    /// The number of points.
    pub fn num_points(&self) -> usize {
        self.points.len() / self.point_features.max(1)
    }

    /// The number of points of the frame in `dir` from `frame.json` and the points file's size alone
    /// (to size a detector before reading many frames); the same errors as [`FrameData::read`] for a
    /// missing or malformed `frame.json` or a points file of partial rows.
    pub fn count_points(dir: &Path, point_features: usize) -> Result<usize> {
        let json_path = dir.join("frame.json");
        let text = fs::read_to_string(&json_path).map_err(|e| file_err(&json_path, e))?;
        let json: FrameJson = serde_json::from_str(&text).map_err(|e| file_err(&json_path, e))?;
        let points_path = path_inside(dir, &json.points, &format!("{}: points", json_path.display()))?;
        let bytes = fs::metadata(&points_path).map_err(|e| file_err(&points_path, e))?.len();
        Ok(points_values(bytes, point_features).map_err(|m| file_err(&points_path, m))? / point_features)
    }
}

/// The most points one points file may hold (2^24, about 16.8 million; a nuScenes frame of 10 sweeps
/// has about 350 000): checked from the file's size before it is read.
pub const MAX_POINTS: usize = crate::model::config::limits::POINTS;

/// The values in a points file of `bytes` bytes: an error for partial rows or more than [`MAX_POINTS`].
fn points_values(bytes: u64, features: usize) -> std::result::Result<usize, String> {
    let row = 4 * features as u64;
    if row == 0 || !bytes.is_multiple_of(row) {
        return Err(format!("has {bytes} bytes, not whole rows of {features} float32 values ({row} bytes)"));
    }
    if bytes / row > MAX_POINTS as u64 {
        return Err(format!("holds {} points, more than the limit {MAX_POINTS}", bytes / row));
    }
    Ok((bytes / 4) as usize)
}

/// Reads float32 little-endian rows of `features` values (at most [`MAX_POINTS`] rows, checked from the
/// file's size before it is read).
pub fn read_points(path: &Path, features: usize) -> Result<Vec<f32>> {
    let len = fs::metadata(path).map_err(|e| file_err(path, e))?.len();
    points_values(len, features).map_err(|m| file_err(path, m))?;
    let bytes = fs::read(path).map_err(|e| file_err(path, e))?;
    parse_points(&bytes, features).map_err(|e| match e {
        Error::Invalid(m) => file_err(path, m),
        e => e,
    })
}

/// The points of a points file's bytes: whole rows of `features` float32 values, at most [`MAX_POINTS`].
pub fn parse_points(bytes: &[u8], features: usize) -> Result<Vec<f32>> {
    points_values(bytes.len() as u64, features).map_err(Error::Invalid)?;
    Ok(bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
}

/// The most pixels [`read_image`] accepts when the caller expects no particular size (8192x8192).
pub const MAX_IMAGE_PIXELS: usize = 1 << 26;

/// Decodes a PNG (RGB or RGBA, any bit depth, alpha dropped) or a JPEG (YCbCr, RGB or grayscale),
/// chosen by content, into 8-bit RGB.
///
/// `expected_hw` is the `[height, width]` the image must have; `None` accepts any size up to
/// [`MAX_IMAGE_PIXELS`]. The size is checked from the header, before any pixel buffer is allocated.
/// JPEGs decode (zune-jpeg) bit for bit as libjpeg-turbo's defaults (ISLOW IDCT, fancy upsampling)
/// do, i.e. as Pillow's `Image.open(f).convert("RGB")` in the original's loader
/// (docs/image-decoding.md); corrupt or truncated data is an error.
pub fn read_image(path: &Path, expected_hw: Option<[usize; 2]>) -> Result<RgbImage> {
    let bytes = fs::read(path).map_err(|e| file_err(path, e))?;
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        decode_png(&bytes, expected_hw).map_err(|e| file_err(path, e))
    } else if bytes.starts_with(&[0xFF, 0xD8]) {
        decode_jpeg(&bytes, expected_hw).map_err(|e| file_err(path, e))
    } else {
        Err(file_err(path, "is neither a PNG nor a JPEG file"))
    }
}

/// Checks a header's size against the expected `[height, width]` (or the limit without one).
fn check_size(width: usize, height: usize, expected_hw: Option<[usize; 2]>) -> std::result::Result<(), String> {
    match expected_hw {
        Some([h, w]) if [height, width] != [h, w] => {
            Err(format!("its header says {width}x{height} (WxH); {w}x{h} is expected"))
        }
        None if width == 0 || height == 0 || width.checked_mul(height).is_none_or(|n| n > MAX_IMAGE_PIXELS) => {
            Err(format!("its header says {width}x{height} (WxH): not 1 to {MAX_IMAGE_PIXELS} pixels"))
        }
        _ => Ok(()),
    }
}

fn decode_png(bytes: &[u8], expected_hw: Option<[usize; 2]>) -> std::result::Result<RgbImage, String> {
    let mut decoder = png::Decoder::new(Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder.read_info().map_err(|e| e.to_string())?;
    let header = reader.info();
    check_size(header.width as usize, header.height as usize, expected_hw)?;
    let mut buf = vec![0; reader.output_buffer_size().ok_or("PNG too large")?];
    let info = reader.next_frame(&mut buf).map_err(|e| e.to_string())?;
    let (width, height) = (info.width as usize, info.height as usize);
    let pixels = &buf[..info.buffer_size()];
    let data = match info.color_type {
        png::ColorType::Rgb => pixels.to_vec(),
        png::ColorType::Rgba => pixels.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect(),
        other => return Err(format!("PNG colour type {other:?}: an RGB image is needed")),
    };
    Ok(RgbImage { width, height, data })
}

fn decode_jpeg(bytes: &[u8], expected_hw: Option<[usize; 2]>) -> std::result::Result<RgbImage, String> {
    use zune_jpeg::zune_core::{bytestream::ZCursor, colorspace::ColorSpace, options::DecoderOptions};
    // Strict: corrupt or truncated data is an error, never a partly filled image. The size limit
    // is ours (check_size), so zune's own is lifted to JPEG's largest.
    let options = DecoderOptions::default()
        .jpeg_set_out_colorspace(ColorSpace::RGB)
        .set_strict_mode(true)
        .set_max_width(usize::from(u16::MAX))
        .set_max_height(usize::from(u16::MAX));
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), options);
    decoder.decode_headers().map_err(|e| e.to_string())?;
    let (width, height) = decoder.dimensions().ok_or("JPEG without a frame header")?;
    check_size(width, height, expected_hw)?;
    match decoder.input_colorspace().unwrap_or(ColorSpace::Unknown) {
        ColorSpace::YCbCr | ColorSpace::RGB | ColorSpace::Luma => {}
        other => return Err(format!("JPEG colour space {other:?}: a YCbCr, RGB or grayscale JPEG is needed")),
    }
    let mut data = vec![0; width * height * 3];
    decoder.decode_into(&mut data).map_err(|e| e.to_string())?;
    Ok(RgbImage { width, height, data })
}

/// Writes an 8-bit RGB PNG.
pub fn write_png(path: &Path, image: &RgbImage) -> Result<()> {
    let len = image.width.checked_mul(image.height).and_then(|n| n.checked_mul(3));
    if len != Some(image.data.len()) || image.width == 0 || image.height == 0 {
        return Err(file_err(
            path,
            format!(
                "image of {} bytes is not a non-empty {}x{} RGB image",
                image.data.len(),
                image.width,
                image.height
            ),
        ));
    }
    let (width, height) = (u32::try_from(image.width), u32::try_from(image.height));
    let (Ok(width), Ok(height)) = (width, height) else {
        return Err(file_err(path, format!("a {}x{} image is too large for PNG", image.width, image.height)));
    };
    write_atomic(path, |w| {
        let mut encoder = png::Encoder::new(w, width, height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(std::io::Error::other)?;
        writer.write_image_data(&image.data).map_err(std::io::Error::other)?;
        writer.finish().map_err(std::io::Error::other)
    })
}
