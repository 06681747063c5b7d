//! The on-disk frame format (README.md, "Frame format"): a directory holding `frame.json`, the
//! LiDAR points and one image per camera.
//!
//! - `points.bin`: float32 little-endian rows of `lidar.point_features` values (the nuScenes
//!   `.pcd.bin` layout), in the ego frame.
//! - `frame.json`: `{"points": "points.bin", "cameras": [{"name", "image", "intrinsics" [3x3],
//!   "sensor2ego"}, ...]}`; `sensor2ego` is a row-major 4x4 matrix or `{"translation": [x,y,z],
//!   "rotation": [w,x,y,z]}` (nuScenes convention). Optional: a per-camera `ego2global` (the ego pose
//!   at that camera's timestamp; camera 0's is the key pose the lift-splat works in, ARCHITECTURE.md
//!   §1), a frame-level `ego2global` (the ego pose the points are expressed in — for nuScenes frames
//!   CAM_FRONT's, as the original's `ToEgo` — for exporting boxes to the global frame) and
//!   `sample_token` (nuScenes).
//! - images: PNG (RGB or RGBA, alpha ignored) or JPEG (RGB), at the config's `camera.src_size_hw`.
//!
//! [`FrameData::read`] checks everything against the config and returns the cameras in the config's
//! order; nothing is truncated or guessed: every mismatch is an error naming the file and field.

use std::fs;
use std::io::{BufReader, BufWriter, Cursor};
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::calib::{Mat3, Mat4};
use crate::error::{Error, Result};
use crate::model::config::Config;

/// An 8-bit RGB image, row-major `[height, width, 3]`.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `height * width * 3` bytes, `R, G, B` per pixel.
    pub data: Vec<u8>,
}

impl RgbImage {
    /// The image borrowed as an [`RgbView`].
    pub fn view(&self) -> RgbView<'_> {
        RgbView { width: self.width, height: self.height, data: &self.data }
    }
}

/// A borrowed 8-bit RGB image, row-major `[height, width, 3]`: a camera's buffer as it delivers it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RgbView<'a> {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `height * width * 3` bytes, `R, G, B` per pixel.
    pub data: &'a [u8],
}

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
        let text = fs::read_to_string(&json_path).map_err(|e| file_err(&json_path, e))?;
        let json: FrameJson = serde_json::from_str(&text).map_err(|e| file_err(&json_path, e))?;

        let f = cfg.lidar.point_features;
        let points_path = dir.join(&json.points);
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

        let [h, w] = cfg.camera.src_size_hw;
        let mut cameras = Vec::with_capacity(names.len());
        for name in names {
            let cam = json.cameras.iter().find(|c| &c.name == name).expect("checked above");
            let what = format!("{}: camera `{name}`", json_path.display());
            if !cam.intrinsics.iter().flatten().all(|v| v.is_finite()) {
                return Err(Error::Invalid(format!("{what}: intrinsics have a NaN or infinite value")));
            }
            let image_path = dir.join(&cam.image);
            let image = read_image(&image_path)?;
            if [image.height, image.width] != [h, w] {
                return Err(file_err(
                    &image_path,
                    format!("is {}x{} (WxH); the config's camera.src_size_hw needs {w}x{h}", image.width, image.height),
                ));
            }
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
    /// `dir` if needed.
    pub fn write(&self, dir: &Path) -> Result<()> {
        if self.point_features == 0 || !self.points.len().is_multiple_of(self.point_features) {
            return Err(Error::Invalid(format!(
                "frame has {} point values, not whole rows of {} features",
                self.points.len(),
                self.point_features
            )));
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
        fs::write(&points_path, bytes).map_err(|e| file_err(&points_path, e))?;
        let json = FrameJson {
            points: "points.bin".into(),
            cameras,
            ego2global: self.ego2global.map(PoseJson::Matrix),
            sample_token: self.sample_token.clone(),
        };
        let json_path = dir.join("frame.json");
        let text = serde_json::to_string_pretty(&json).expect("plain data serialises");
        fs::write(&json_path, text).map_err(|e| file_err(&json_path, e))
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
        let points_path = dir.join(&json.points);
        let bytes = fs::metadata(&points_path).map_err(|e| file_err(&points_path, e))?.len() as usize;
        let row = 4 * point_features;
        if row == 0 || !bytes.is_multiple_of(row) {
            return Err(file_err(&points_path, format!("has {bytes} bytes, not whole rows of {row} bytes")));
        }
        Ok(bytes / row)
    }
}

/// Reads float32 little-endian rows of `features` values.
pub fn read_points(path: &Path, features: usize) -> Result<Vec<f32>> {
    let bytes = fs::read(path).map_err(|e| file_err(path, e))?;
    let row = 4 * features;
    if row == 0 || bytes.len() % row != 0 {
        return Err(file_err(
            path,
            format!("has {} bytes, not whole rows of {features} float32 values ({row} bytes)", bytes.len()),
        ));
    }
    Ok(bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
}

/// Decodes a PNG (RGB or RGBA, any bit depth, alpha dropped) or a JPEG (RGB), chosen by content.
pub fn read_image(path: &Path) -> Result<RgbImage> {
    let bytes = fs::read(path).map_err(|e| file_err(path, e))?;
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        decode_png(&bytes).map_err(|e| file_err(path, e))
    } else if bytes.starts_with(&[0xFF, 0xD8]) {
        decode_jpeg(&bytes).map_err(|e| file_err(path, e))
    } else {
        Err(file_err(path, "is neither a PNG nor a JPEG file"))
    }
}

fn decode_png(bytes: &[u8]) -> std::result::Result<RgbImage, String> {
    let mut decoder = png::Decoder::new(Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder.read_info().map_err(|e| e.to_string())?;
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

fn decode_jpeg(bytes: &[u8]) -> std::result::Result<RgbImage, String> {
    let mut decoder = jpeg_decoder::Decoder::new(BufReader::new(bytes));
    let data = decoder.decode().map_err(|e| e.to_string())?;
    let info = decoder.info().ok_or("JPEG without a header")?;
    if info.pixel_format != jpeg_decoder::PixelFormat::RGB24 {
        return Err(format!("JPEG pixel format {:?}: an RGB image is needed", info.pixel_format));
    }
    Ok(RgbImage { width: info.width as usize, height: info.height as usize, data })
}

/// Writes an 8-bit RGB PNG.
pub fn write_png(path: &Path, image: &RgbImage) -> Result<()> {
    if image.data.len() != image.width * image.height * 3 || image.width == 0 || image.height == 0 {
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
    let file = fs::File::create(path).map_err(|e| file_err(path, e))?;
    let mut encoder = png::Encoder::new(BufWriter::new(file), image.width as u32, image.height as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(|e| file_err(path, e))?;
    writer.write_image_data(&image.data).map_err(|e| file_err(path, e))?;
    writer.finish().map_err(|e| file_err(path, e))
}
