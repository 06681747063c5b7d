//! The bird's-eye-view picture of a frame (`--bev-png`): top-down over the config's
//! `point_cloud_range`, ego at the centre of a symmetric range, **x to the right, y up** (the ego
//! frame seen from above; yaw 0 points right, counter-clockwise positive). Layers, bottom to top:
//!
//! - BEV cells holding LiDAR features (`lidar.encoder_bev` sites: the "original voxels" the SVDB
//!   dilates), filled dark blue;
//! - cells the SVDB dilation added (`svdb.input_coords` minus those: image-foreground cells without a
//!   LiDAR voxel, as in the paper's supplementary figure), filled dark orange;
//! - a faint cell grid and the ego marker (a cross with a tick along +x);
//! - LiDAR points, light grey;
//! - ground-truth boxes (optional), dashed in their class colour;
//! - detections, solid oriented rectangles in their class colour with a heading tick from the centre
//!   to the front edge;
//! - a legend panel on the right (layers, the classes present, orientation).
//!
//! [`render_bev`] returns an [`RgbImage`]; [`write`](fn@write) renders and writes it with
//! [`crate::frame::write_png`]. [`BevScene::from_detector`] reads the two cell layers of the last
//! frame from a [`Detector`] (host syncs: a picture, not the frame path).

use std::collections::HashSet;
use std::path::Path;

use crate::box3d::Box3d;
use crate::error::{shape_err, Result};
use crate::frame::{write_png, RgbImage};
use crate::model::config::Config;
use crate::model::detector::Detector;
use crate::ops::box_decode::Detections;

/// An 8-bit RGB colour.
pub type Rgb = [u8; 3];

/// The map's background.
pub const BACKGROUND: Rgb = [24, 24, 28];
/// LiDAR points.
pub const POINT: Rgb = [170, 170, 170];
/// BEV cells with LiDAR features.
pub const VOXEL: Rgb = [36, 72, 150];
/// BEV cells the SVDB dilation added.
pub const DILATED: Rgb = [150, 80, 20];
const GRID: Rgb = [40, 40, 46];
const EGO: Rgb = [255, 255, 255];
const TEXT: Rgb = [220, 220, 220];
const PANEL: Rgb = [14, 14, 16];
/// Width of the legend panel right of the map, pixels.
pub const LEGEND_WIDTH: usize = 220;

/// Class colours by label id (the nuScenes order of the configs); ids past the table reuse it.
pub const CLASS_COLOURS: [Rgb; 10] = [
    [255, 70, 70],   // car
    [255, 210, 0],   // truck
    [190, 110, 255], // construction_vehicle
    [255, 110, 200], // bus
    [150, 255, 70],  // trailer
    [0, 225, 225],   // barrier
    [255, 255, 255], // motorcycle
    [110, 190, 255], // bicycle
    [60, 255, 150],  // pedestrian
    [255, 150, 60],  // traffic_cone
];

/// The colour of class `label` (ids past the table reuse it).
pub fn class_colour(label: u32) -> Rgb {
    CLASS_COLOURS[label as usize % CLASS_COLOURS.len()]
}

/// Everything the picture shows.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BevScene {
    /// `point_cloud_range` `[x_min, y_min, z_min, x_max, y_max, z_max]`: the picture's extent.
    pub range: [f32; 6],
    /// The BEV grid `[Y, X]` of the cell layers (cell `(y, x)` spans `range` divided evenly).
    pub bev_hw: [usize; 2],
    /// LiDAR points `(x, y)`.
    pub points: Vec<[f32; 2]>,
    /// BEV cells `(y, x)` with LiDAR features.
    pub voxels: Vec<[usize; 2]>,
    /// BEV cells `(y, x)` the SVDB dilation added.
    pub dilated: Vec<[usize; 2]>,
    /// Detections, drawn solid (those below `min_score` left out).
    pub detections: Vec<Box3d>,
    /// Detections scoring below this are not drawn (0: all; the detector keeps every proposal).
    pub min_score: f32,
    /// Ground-truth boxes, drawn dashed.
    pub ground_truth: Vec<Box3d>,
    /// Class names by label id (for the legend).
    pub classes: Vec<String>,
}

impl BevScene {
    /// A scene for `cfg` with the frame's `points [N, F]` and `detections`; no cell layers, no ground
    /// truth (fill `voxels`/`dilated`/`ground_truth` or use [`BevScene::from_detector`]).
    pub fn new(cfg: &Config, points: &[f32], detections: &Detections) -> BevScene {
        let r = cfg.lidar.point_cloud_range;
        let f = cfg.lidar.point_features.max(3);
        BevScene {
            range: r.map(|v| v as f32),
            bev_hw: [cfg.derived.bev_y, cfg.derived.bev_x],
            points: points.chunks_exact(f).map(|p| [p[0], p[1]]).collect(),
            voxels: Vec::new(),
            dilated: Vec::new(),
            detections: boxes(detections, &cfg.classes),
            min_score: 0.0,
            ground_truth: Vec::new(),
            classes: cfg.classes.clone(),
        }
    }

    /// [`BevScene::new`] plus the cell layers of the detector's last frame (the frame that gave
    /// `detections`): `lidar.encoder_bev_coords` and the cells of `svdb.input_coords` not among them.
    pub fn from_detector(detector: &Detector, points: &[f32], detections: &Detections) -> Result<BevScene> {
        let mut scene = BevScene::new(detector.config(), points, detections);
        let cells = |name: &str| -> Result<Vec<[usize; 2]>> {
            let (c, shape) = detector.intermediate(name)?;
            if shape.len() != 2 || shape[1] != 4 {
                return shape_err("bev_png", format!("{name} is {shape:?}, expected [N, 4] (b, z, y, x)"));
            }
            Ok(c.chunks_exact(4).map(|r| [r[2] as usize, r[3] as usize]).collect())
        };
        scene.voxels = cells("lidar.encoder_bev_coords")?;
        let original: HashSet<[usize; 2]> = scene.voxels.iter().copied().collect();
        scene.dilated = cells("svdb.input_coords")?.into_iter().filter(|c| !original.contains(c)).collect();
        Ok(scene)
    }

    /// Adds ground-truth boxes (drawn dashed).
    pub fn with_ground_truth(mut self, boxes: Vec<Box3d>) -> BevScene {
        self.ground_truth = boxes;
        self
    }

    /// Draws only the detections scoring at least `min_score` (the legend says so).
    pub fn with_min_score(mut self, min_score: f32) -> BevScene {
        self.min_score = min_score;
        self
    }
}

/// The detector's boxes for the picture: in its order, non-finite ones kept (not drawn), a label
/// outside `classes` named by its id.
fn boxes(d: &Detections, classes: &[String]) -> Vec<Box3d> {
    d.boxes
        .iter()
        .zip(&d.labels)
        .zip(&d.scores)
        .map(|((b, &label_id), &score)| {
            let label = classes.get(label_id as usize).cloned().unwrap_or_else(|| format!("class {label_id}"));
            Box3d::from_array(b, label, label_id, Some(score))
        })
        .collect()
}

/// The map's scale and placement.
#[derive(Clone, Copy, Debug)]
struct View {
    x_min: f32,
    y_max: f32,
    scale: f32,
    width: usize,
    height: usize,
}

impl View {
    /// Ego-frame `(x, y)` to pixel `(column, row)` (continuous).
    fn pixel(&self, x: f32, y: f32) -> (f32, f32) {
        ((x - self.x_min) * self.scale, (self.y_max - y) * self.scale)
    }
}

/// An RGB drawing surface (also used by [`crate::camera_png`]).
pub(crate) struct Canvas {
    pub(crate) width: usize,
    pub(crate) height: usize,
    pub(crate) data: Vec<u8>,
    /// Pixels at `x >= clip` are not drawn: boxes beyond the range stay off the legend panel.
    pub(crate) clip: usize,
}

impl Canvas {
    pub(crate) fn set(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.width.min(self.clip) && (y as usize) < self.height {
            let i = 3 * (y as usize * self.width + x as usize);
            self.data[i..i + 3].copy_from_slice(&c);
        }
    }
    pub(crate) fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: Rgb) {
        for y in y0..y1 {
            for x in x0..x1 {
                self.set(x, y, c);
            }
        }
    }
    /// A line of `width` pixels from `a` to `b`; `dash` > 0 draws `dash` pixels on, `dash` off.
    pub(crate) fn line(&mut self, a: (f32, f32), b: (f32, f32), width: i64, dash: f32, c: Rgb) {
        let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        if !len.is_finite() {
            return;
        }
        let steps = (len * 2.0).ceil().max(1.0) as usize;
        // Bounded: a box far outside the picture must not cost millions of steps.
        let steps = steps.min(20_000);
        let lo = -(width - 1) / 2;
        for s in 0..=steps {
            let t = s as f32 / steps as f32;
            if dash > 0.0 && ((t * len / dash) as i64) % 2 == 1 {
                continue;
            }
            let (x, y) = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
            let (px, py) = (x.floor() as i64, y.floor() as i64);
            for dy in lo..lo + width {
                for dx in lo..lo + width {
                    self.set(px + dx, py + dy, c);
                }
            }
        }
    }
    /// Upper-case text in the 3x5 font at `scale` pixels per font pixel; returns the end column.
    pub(crate) fn text(&mut self, x: i64, y: i64, s: &str, scale: i64, c: Rgb) -> i64 {
        let mut cx = x;
        for ch in s.chars() {
            let rows = glyph(ch.to_ascii_uppercase());
            for (r, bits) in rows.iter().enumerate() {
                for col in 0..3 {
                    if bits & (0b100 >> col) != 0 {
                        self.rect(
                            cx + col * scale,
                            y + r as i64 * scale,
                            cx + (col + 1) * scale,
                            y + (r as i64 + 1) * scale,
                            c,
                        );
                    }
                }
            }
            cx += 4 * scale;
        }
        cx
    }
}

/// 3x5 glyphs, one row per entry, bit 2 = left column. Unknown characters draw as a box.
fn glyph(c: char) -> [u8; 5] {
    match c {
        'A' => [2, 5, 7, 5, 5],
        'B' => [6, 5, 6, 5, 6],
        'C' => [3, 4, 4, 4, 3],
        'D' => [6, 5, 5, 5, 6],
        'E' => [7, 4, 6, 4, 7],
        'F' => [7, 4, 6, 4, 4],
        'G' => [3, 4, 5, 5, 3],
        'H' => [5, 5, 7, 5, 5],
        'I' => [7, 2, 2, 2, 7],
        'J' => [1, 1, 1, 5, 2],
        'K' => [5, 5, 6, 5, 5],
        'L' => [4, 4, 4, 4, 7],
        'M' => [5, 7, 7, 5, 5],
        'N' => [6, 5, 5, 5, 5],
        'O' => [2, 5, 5, 5, 2],
        'P' => [6, 5, 6, 4, 4],
        'Q' => [2, 5, 5, 6, 3],
        'R' => [6, 5, 6, 5, 5],
        'S' => [3, 4, 2, 1, 6],
        'T' => [7, 2, 2, 2, 2],
        'U' => [5, 5, 5, 5, 7],
        'V' => [5, 5, 5, 5, 2],
        'W' => [5, 5, 7, 7, 5],
        'X' => [5, 5, 2, 5, 5],
        'Y' => [5, 5, 2, 2, 2],
        'Z' => [7, 1, 2, 4, 7],
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [6, 1, 2, 4, 7],
        '3' => [6, 1, 2, 1, 6],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 6, 1, 6],
        '6' => [3, 4, 7, 5, 7],
        '7' => [7, 1, 2, 2, 2],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 6],
        '_' => [0, 0, 0, 0, 7],
        '-' => [0, 0, 7, 0, 0],
        '.' => [0, 0, 0, 0, 2],
        ',' => [0, 0, 0, 2, 4],
        ':' => [0, 2, 0, 2, 0],
        '+' => [0, 2, 7, 2, 0],
        '/' => [1, 1, 2, 4, 4],
        '(' => [2, 4, 4, 4, 2],
        ')' => [2, 1, 1, 1, 2],
        '=' => [0, 7, 0, 7, 0],
        '>' => [4, 2, 1, 2, 4],
        ' ' => [0; 5],
        _ => [7, 5, 5, 5, 7],
    }
}

/// Pixels per metre for a map whose longer side is `longest` pixels.
fn view(scene: &BevScene, longest: usize) -> View {
    let r = scene.range;
    let (w, h) = ((r[3] - r[0]).max(1e-3), (r[4] - r[1]).max(1e-3));
    let scale = longest.max(16) as f32 / w.max(h);
    View {
        x_min: r[0],
        y_max: r[4],
        scale,
        width: (w * scale).round().max(1.0) as usize,
        height: (h * scale).round().max(1.0) as usize,
    }
}

/// A box in pixels: its four corners (front-left, front-right, back-right, back-left), its centre and
/// its front-edge midpoint.
type Outline = ([(f32, f32); 4], (f32, f32), (f32, f32));

fn corners(v: &View, b: &[f32; 9]) -> Outline {
    let (cx, cy, dx, dy, yaw) = (b[0], b[1], b[3], b[4], b[6]);
    let (s, c) = yaw.sin_cos();
    let at = |l: f32, w: f32| v.pixel(cx + c * l - s * w, cy + s * l + c * w);
    let (hl, hw) = (dx / 2.0, dy / 2.0);
    ([at(hl, hw), at(hl, -hw), at(-hl, -hw), at(-hl, hw)], at(0.0, 0.0), at(hl, 0.0))
}

/// The map size (pixels, longer side) [`render_bev`] uses by default.
pub const DEFAULT_MAP_SIZE: usize = 800;

/// Renders `scene` with a map of `map_size` pixels on its longer side plus the legend panel
/// ([`LEGEND_WIDTH`] pixels) on the right.
pub fn render_bev(scene: &BevScene, map_size: usize) -> RgbImage {
    let v = view(scene, map_size);
    let legend_h = 60 + 16 * (5 + scene.classes.len());
    let (width, height) = (v.width + LEGEND_WIDTH, v.height.max(legend_h));
    let mut cv = Canvas { width, height, data: BACKGROUND.repeat(width * height), clip: width };
    cv.rect(v.width as i64, 0, width as i64, height as i64, PANEL);
    cv.clip = v.width;

    // Cells: `(y, x)` spans [x_min + x * cw, +cw] x [y_min + y * ch, +ch].
    let [ny, nx] = scene.bev_hw;
    let r = scene.range;
    if ny > 0 && nx > 0 {
        let (cw, ch) = ((r[3] - r[0]) / nx as f32, (r[4] - r[1]) / ny as f32);
        for (cells, colour) in [(&scene.voxels, VOXEL), (&scene.dilated, DILATED)] {
            for &[y, x] in cells.iter() {
                let (x0, y0) = v.pixel(r[0] + x as f32 * cw, r[1] + (y + 1) as f32 * ch);
                let (x1, y1) = v.pixel(r[0] + (x + 1) as f32 * cw, r[1] + y as f32 * ch);
                cv.rect(x0.round() as i64, y0.round() as i64, x1.round() as i64, y1.round() as i64, colour);
            }
        }
        // The grid when cells are at least 6 pixels wide.
        if cw * v.scale >= 6.0 {
            for x in 0..=nx {
                let px = v.pixel(r[0] + x as f32 * cw, 0.0).0;
                cv.line((px, 0.0), (px, v.height as f32), 1, 0.0, GRID);
            }
            for y in 0..=ny {
                let py = v.pixel(0.0, r[1] + y as f32 * ch).1;
                cv.line((0.0, py), (v.width as f32, py), 1, 0.0, GRID);
            }
        }
    }
    // Ego: a cross at the origin with a tick along +x.
    let o = v.pixel(0.0, 0.0);
    let arm = (v.width.min(v.height) as f32 / 60.0).max(4.0);
    cv.line((o.0 - arm, o.1), (o.0 + 2.0 * arm, o.1), 1, 0.0, EGO);
    cv.line((o.0, o.1 - arm), (o.0, o.1 + arm), 1, 0.0, EGO);

    let dot = if v.scale >= 10.0 { 2 } else { 1 };
    for &[x, y] in &scene.points {
        let inside = x > r[0] && x < r[3] && y > r[1] && y < r[4];
        if inside {
            let (px, py) = v.pixel(x, y);
            cv.rect(px as i64, py as i64, px as i64 + dot, py as i64 + dot, POINT);
        }
    }

    let drawn: Vec<&Box3d> = scene.detections.iter().filter(|b| b.score.is_none_or(|s| s >= scene.min_score)).collect();
    let truth: Vec<&Box3d> = scene.ground_truth.iter().collect();
    for (boxes, dash, width) in [(&truth, 5.0, 1), (&drawn, 0.0, 2)] {
        for b in boxes.iter() {
            let bbox = b.to_array();
            if !bbox.iter().all(|v| v.is_finite()) {
                continue;
            }
            let colour = class_colour(b.label_id);
            let (c, centre, front) = corners(&v, &bbox);
            for i in 0..4 {
                cv.line(c[i], c[(i + 1) % 4], width, dash, colour);
            }
            cv.line(centre, front, width, dash, colour);
        }
    }

    // Legend.
    cv.clip = width;
    let (lx, mut ly) = (v.width as i64 + 12, 12i64);
    let mut entry = |cv: &mut Canvas, swatch: &dyn Fn(&mut Canvas, i64, i64), label: &str| {
        swatch(cv, lx, ly);
        cv.text(lx + 22, ly + 1, label, 2, TEXT);
        ly += 16;
    };
    let fill = |c: Rgb| move |cv: &mut Canvas, x: i64, y: i64| cv.rect(x, y, x + 14, y + 12, c);
    entry(&mut cv, &|cv, x, y| cv.rect(x + 5, y + 4, x + 9, y + 8, POINT), "lidar points");
    entry(&mut cv, &fill(VOXEL), "lidar bev voxels");
    entry(&mut cv, &fill(DILATED), "svdb dilated");
    let line = |dash: f32, width: i64| {
        move |cv: &mut Canvas, x: i64, y: i64| {
            cv.line((x as f32, y as f32 + 6.0), (x as f32 + 14.0, y as f32 + 6.0), width, dash, TEXT)
        }
    };
    let detection = match scene.min_score {
        s if s > 0.0 => format!("detection >= {s:.2}"),
        _ => "detection".to_string(),
    };
    entry(&mut cv, &line(0.0, 2), &detection);
    if !scene.ground_truth.is_empty() {
        entry(&mut cv, &line(3.0, 1), "ground truth");
    }
    let mut present: Vec<u32> = drawn.iter().chain(&truth).map(|b| b.label_id).collect();
    present.sort_unstable();
    present.dedup();
    for label in present {
        let name = scene.classes.get(label as usize).cloned().unwrap_or_else(|| format!("class {label}"));
        entry(&mut cv, &fill(class_colour(label)), &name);
    }
    ly += 8;
    cv.text(lx, ly, "x right, y up", 2, TEXT);
    cv.text(lx, ly + 14, &format!("{:.0} m across", r[3] - r[0]), 2, TEXT);

    RgbImage { width, height, data: cv.data }
}

/// Renders `scene` ([`DEFAULT_MAP_SIZE`]) and writes it as PNG to `path`.
pub fn write(path: &Path, scene: &BevScene) -> Result<()> {
    write_png(path, &render_bev(scene, DEFAULT_MAP_SIZE))
}
