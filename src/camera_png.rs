//! The camera pictures (`detect --camera-png`, `demo`): each camera's source image with the boxes
//! projected on it, and a mosaic of the cameras beside the bird's-eye view.
//!
//! A box is drawn as its 12 edges plus a cross on its front face, in its class colour
//! ([`crate::bev_png::class_colour`]), detections solid with their score written above the box,
//! ground truth dashed and thinner. The geometry (corners, ego to camera, near-plane clipping, `K`)
//! is [`crate::box_projection`]'s; here the clipped segments are only cut to the image rectangle and
//! rasterised. The mosaic puts the cameras in the nuScenes layout (front-left, front, front-right
//! over back-left, back, back-right; other names after them, three to a row; fewer cameras, fewer
//! tiles), each tile scaled to half the bird's-eye view's height (a third for three rows, ...) and
//! captioned with its camera name, and the bird's-eye view ([`render_bev`]) to the right.

use std::fs;
use std::path::{Path, PathBuf};

use crate::bev_png::{class_colour, render_bev, BevScene, Canvas, Rgb, DEFAULT_MAP_SIZE};
use crate::box3d::Box3d;
use crate::box_projection::{CameraProjection, Segment};
use crate::calib::CameraCalib;
use crate::error::{Error, Result};
use crate::files::safe_file_name;
use crate::frame::{write_png, CameraView, FrameData, RgbImage};
use crate::model::config::Config;
use crate::model::detector::Detector;

/// The mosaic's camera order (nuScenes' layout, row by row).
pub const MOSAIC_ORDER: [&str; 6] =
    ["CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT"];

const CAPTION: Rgb = [255, 255, 255];
const TEXT_BACKING: Rgb = [0, 0, 0];

/// Line width and text scale for an image `width` pixels wide: 2 px lines and 10 px text at 1600.
fn pen(width: usize) -> (i64, i64) {
    ((width / 800).max(1) as i64, (width / 800).max(1) as i64)
}

/// Cuts `s` to the rectangle `[0, w] x [0, h]` (Liang–Barsky); `None` when it misses it. Keeps the
/// rasteriser's work bounded by the image however far a projected corner lands.
fn clip_to_image(s: Segment, w: f64, h: f64) -> Option<Segment> {
    let ([x0, y0], [x1, y1]) = s;
    let (dx, dy) = (x1 - x0, y1 - y0);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [(-dx, x0), (dx, w - x0), (-dy, y0), (dy, h - y0)] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    (t0 <= t1).then_some(([x0 + t0 * dx, y0 + t0 * dy], [x0 + t1 * dx, y0 + t1 * dy]))
}

fn draw_segment(cv: &mut Canvas, s: Segment, width: i64, dash: f32, c: Rgb) {
    if let Some((a, b)) = clip_to_image(s, cv.width as f64, cv.height as f64) {
        cv.line((a[0] as f32, a[1] as f32), (b[0] as f32, b[1] as f32), width, dash, c);
    }
}

/// `image` with the ground truth (dashed) and the detections scoring at least `min_score` (solid,
/// with their score) projected through `projection`.
pub fn render_camera(
    image: &RgbImage,
    projection: &CameraProjection,
    detections: &[Box3d],
    ground_truth: &[Box3d],
    min_score: f32,
) -> RgbImage {
    let (w, h) = (image.width, image.height);
    let mut cv = Canvas { width: w, height: h, data: image.data.clone(), clip: w };
    let (line, text) = pen(w);
    for b in ground_truth {
        let p = projection.project_box(&b.to_array());
        for &s in p.edges.iter().chain(&p.front_cross) {
            draw_segment(&mut cv, s, line.max(2) / 2, 6.0 * line as f32, class_colour(b.label_id));
        }
    }
    // Lowest score first, so the best boxes end on top.
    let score = |b: &Box3d| b.score.unwrap_or(0.0);
    let mut drawn: Vec<&Box3d> = detections.iter().filter(|b| score(b) >= min_score).collect();
    drawn.sort_by(|a, b| score(a).total_cmp(&score(b)));
    for b in drawn {
        let p = projection.project_box(&b.to_array());
        let colour = class_colour(b.label_id);
        for &s in p.edges.iter().chain(&p.front_cross) {
            draw_segment(&mut cv, s, line, 0.0, colour);
        }
        // The score above the box's highest visible point, when that lies in the picture.
        let ends = p.edges.iter().filter_map(|&s| clip_to_image(s, w as f64, h as f64)).flat_map(|(a, b)| [a, b]);
        if let Some(top) = ends.min_by(|a, b| a[1].total_cmp(&b[1])) {
            let label = format!("{:.2}", score(b));
            let (x, y) = (top[0] as i64, (top[1] as i64 - 7 * text).max(0));
            cv.rect(x - text, y - text, x + (4 * label.len() as i64) * text, y + 6 * text, TEXT_BACKING);
            cv.text(x, y, &label, text, colour);
        }
    }
    RgbImage { width: w, height: h, data: cv.data }
}

/// `image` scaled to `width x height` by averaging the source pixels each target pixel covers.
fn resize(image: &RgbImage, width: usize, height: usize) -> RgbImage {
    let mut data = Vec::with_capacity(3 * width * height);
    let span = |i: usize, n: usize, src: usize| {
        let a = i * src / n;
        (a, ((i + 1) * src / n).max(a + 1).min(src))
    };
    for y in 0..height {
        let (y0, y1) = span(y, height, image.height);
        for x in 0..width {
            let (x0, x1) = span(x, width, image.width);
            let mut sum = [0u32; 3];
            for sy in y0..y1 {
                for p in image.data[3 * (sy * image.width + x0)..3 * (sy * image.width + x1)].chunks_exact(3) {
                    for c in 0..3 {
                        sum[c] += p[c] as u32;
                    }
                }
            }
            let n = ((y1 - y0) * (x1 - x0)) as u32;
            data.extend(sum.map(|s| ((s + n / 2) / n) as u8));
        }
    }
    RgbImage { width, height, data }
}

/// The cameras `(name, picture)` in the nuScenes layout beside `bev` (see the module doc).
pub fn render_mosaic(cameras: &[(&str, &RgbImage)], bev: &RgbImage) -> RgbImage {
    let mut order: Vec<&(&str, &RgbImage)> = cameras.iter().collect();
    order.sort_by_key(|(name, _)| MOSAIC_ORDER.iter().position(|n| n == name).unwrap_or(MOSAIC_ORDER.len()));
    let rows = order.len().div_ceil(3);
    let cols = order.len().min(3);
    let tile_h = bev.height.checked_div(rows).unwrap_or(0);
    let tile_w = order.iter().map(|(_, im)| im.width * tile_h / im.height.max(1)).max().unwrap_or(0);
    let (width, height) = (cols * tile_w + bev.width, bev.height);
    let mut cv = Canvas { width, height, data: TEXT_BACKING.repeat(width * height), clip: width };
    let blit = |cv: &mut Canvas, im: &RgbImage, x0: usize, y0: usize| {
        for y in 0..im.height.min(height - y0) {
            let row = &im.data[3 * y * im.width..3 * (y + 1) * im.width];
            let at = 3 * ((y0 + y) * width + x0);
            cv.data[at..at + row.len()].copy_from_slice(row);
        }
    };
    for (i, (name, im)) in order.iter().enumerate() {
        let (x0, y0) = ((i % 3) * tile_w, (i / 3) * tile_h);
        let tw = (im.width * tile_h / im.height.max(1)).max(1);
        blit(&mut cv, &resize(im, tw, tile_h.max(1)), x0, y0);
        let end = 8 + 4 * 2 * name.len() as i64;
        cv.rect(x0 as i64 + 4, y0 as i64 + 4, x0 as i64 + end, y0 as i64 + 18, TEXT_BACKING);
        cv.text(x0 as i64 + 8, y0 as i64 + 6, name, 2, CAPTION);
    }
    blit(&mut cv, bev, cols * tile_w, 0);
    RgbImage { width, height, data: cv.data }
}

/// The projection of each camera of `cameras` through `calibs` (the same order): `K` and the
/// camera-to-ego transform of the boxes' frame — pass the engine's `sensor2keyego` calibrations
/// ([`crate::model::camera::CameraRig::keyego`]).
pub fn projections(calibs: &[CameraCalib]) -> Result<Vec<CameraProjection>> {
    calibs.iter().map(|c| CameraProjection::new(c.intrinsics, &c.sensor2ego)).collect()
}

/// Each camera's picture (its image with `scene`'s detections scoring at least `scene.min_score`
/// and its ground truth, through `calibs`, see [`projections`]) and the mosaic of them beside the
/// bird's-eye view of `scene`.
pub fn render_pictures(
    cameras: &[CameraView],
    calibs: &[CameraCalib],
    scene: &BevScene,
) -> Result<(Vec<RgbImage>, RgbImage)> {
    if cameras.len() != calibs.len() {
        return Err(Error::Invalid(format!("{} cameras with {} calibrations", cameras.len(), calibs.len())));
    }
    let pictures: Vec<RgbImage> = cameras
        .iter()
        .zip(projections(calibs)?)
        .map(|(cam, proj)| render_camera(&cam.image, &proj, &scene.detections, &scene.ground_truth, scene.min_score))
        .collect();
    let tiles: Vec<(&str, &RgbImage)> = cameras.iter().map(|c| c.name.as_str()).zip(&pictures).collect();
    let mosaic = render_mosaic(&tiles, &render_bev(scene, DEFAULT_MAP_SIZE));
    Ok((pictures, mosaic))
}

/// Writes `dir/<camera name>.png` for every camera and `dir/mosaic.png` ([`render_pictures`]),
/// creating `dir`; returns the paths written.
pub fn write_camera_pictures(
    dir: &Path,
    cameras: &[CameraView],
    calibs: &[CameraCalib],
    scene: &BevScene,
) -> Result<Vec<PathBuf>> {
    let (pictures, mosaic) = render_pictures(cameras, calibs, scene)?;
    fs::create_dir_all(dir).map_err(|e| Error::Invalid(format!("{}: {e}", dir.display())))?;
    let mut written = Vec::with_capacity(cameras.len() + 1);
    for (cam, picture) in cameras.iter().zip(&pictures) {
        let path = dir.join(format!("{}.png", safe_file_name(&cam.name, "camera name")?));
        write_png(&path, picture)?;
        written.push(path);
    }
    let path = dir.join("mosaic.png");
    write_png(&path, &mosaic)?;
    written.push(path);
    Ok(written)
}

/// Writes only the mosaic of [`render_pictures`] to `path`.
pub fn write_mosaic(path: &Path, cameras: &[CameraView], calibs: &[CameraCalib], scene: &BevScene) -> Result<()> {
    write_png(path, &render_pictures(cameras, calibs, scene)?.1)
}

/// What `detect --camera-png DIR` asks for: the folder and the detections' score threshold.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraPng {
    pub dir: PathBuf,
    pub min_score: f32,
}

impl CameraPng {
    /// Writes the pictures of `frame` with `scene`'s boxes to the folder, or to its sub-folder `name`
    /// (a frame of a many-frame run); the calibration is the engine's ([`Detector::rig_for`]'s
    /// `sensor2keyego`). Returns the folder written.
    pub fn write(&self, cfg: &Config, frame: &FrameData, scene: BevScene, name: Option<&str>) -> Result<PathBuf> {
        let dir = match name {
            Some(n) => self.dir.join(n),
            None => self.dir.clone(),
        };
        let rig = Detector::rig_for(cfg, frame)?;
        write_camera_pictures(&dir, &frame.cameras, &rig.keyego, &scene.with_min_score(self.min_score))?;
        Ok(dir)
    }
}
