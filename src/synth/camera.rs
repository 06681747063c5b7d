//! A nuScenes-like camera rig and a per-pixel ray-cast renderer of a [`Scene`].
//!
//! Cameras look along their `+z` with `x` right and `y` down (OpenCV, as nuScenes), level with the
//! ground, at nuScenes' mounting positions and yaws. Intrinsics are nuScenes' (1600x900 images)
//! scaled to the config's `src_size_hw`: `fx = fy` and `cx` scaled by the width ratio (square
//! pixels, nuScenes' horizontal field of view), `cy` by the height ratio. A pixel `(u, v)` is the
//! ray through image point `(u, v)` (pixel centres at integer coordinates, as OpenCV projects).
//!
//! Shading: a sky gradient by ray elevation; the ground a 2 m checkerboard whose contrast fades
//! with distance and which hazes towards the horizon colour; boxes in their class colour
//! (`scene::CLASSES`) times `0.45 + 0.55 * max(0, n . sun)` (a scalar, so the hue stays the class's).

use super::parallel_map;
use super::scene::{class_info, RayBox, Scene, GROUND_Z};
use crate::calib::{inverse3, Mat3, Mat4};
use crate::error::{Error, Result};
use crate::frame::RgbImage;

/// One camera of the rig as nuScenes calibrates it for 1600x900 images.
struct RigCamera {
    name: &'static str,
    /// Degrees, counter-clockwise from the ego's `+x`.
    yaw_deg: f64,
    translation: [f64; 3],
    /// `[fx, cx, cy]` at 1600x900.
    intrinsics: [f64; 3],
}

/// nuScenes' six cameras (calibration of the boston-seaport car, rounded).
const RIG: [RigCamera; 6] = [
    RigCamera { name: "CAM_FRONT", yaw_deg: 0.0, translation: [1.70, 0.02, 1.51], intrinsics: [1266.4, 816.3, 491.5] },
    RigCamera {
        name: "CAM_FRONT_RIGHT",
        yaw_deg: -55.0,
        translation: [1.55, -0.49, 1.50],
        intrinsics: [1260.8, 808.0, 495.3],
    },
    RigCamera {
        name: "CAM_FRONT_LEFT",
        yaw_deg: 55.0,
        translation: [1.52, 0.49, 1.51],
        intrinsics: [1272.6, 826.6, 479.8],
    },
    RigCamera { name: "CAM_BACK", yaw_deg: 180.0, translation: [0.03, 0.0, 1.57], intrinsics: [809.2, 829.2, 481.8] },
    RigCamera {
        name: "CAM_BACK_LEFT",
        yaw_deg: 110.0,
        translation: [1.04, 0.48, 1.56],
        intrinsics: [1256.7, 792.1, 492.8],
    },
    RigCamera {
        name: "CAM_BACK_RIGHT",
        yaw_deg: -110.0,
        translation: [1.04, -0.48, 1.57],
        intrinsics: [1259.5, 807.3, 501.2],
    },
];

/// A camera's calibration: intrinsics for the image size and the rigid camera-to-ego transform.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthCamera {
    pub name: String,
    pub intrinsics: Mat3,
    pub sensor2ego: Mat4,
}

/// The rig for `names` (each a nuScenes camera name) and images of `size_hw`.
pub fn rig(names: &[String], size_hw: [usize; 2]) -> Result<Vec<SynthCamera>> {
    let [h, w] = size_hw;
    if h == 0 || w == 0 {
        return Err(Error::Invalid(format!("synth: camera image size {size_hw:?} is empty")));
    }
    names
        .iter()
        .map(|name| {
            let cam = RIG.iter().find(|c| c.name == name).ok_or_else(|| {
                let known: Vec<&str> = RIG.iter().map(|c| c.name).collect();
                Error::Invalid(format!("synth: camera `{name}` is not one of the nuScenes cameras {known:?}"))
            })?;
            let (sx, sy) = (w as f64 / 1600.0, h as f64 / 900.0);
            let [fx, cx, cy] = cam.intrinsics;
            let intrinsics = [[fx * sx, 0.0, cx * sx], [0.0, fx * sx, cy * sy], [0.0, 0.0, 1.0]];
            let (s, c) = cam.yaw_deg.to_radians().sin_cos();
            // Columns: the camera's x (right), y (down) and z (forward) axes in the ego frame.
            let (right, down, forward) = ([s, -c, 0.0], [0.0, 0.0, -1.0], [c, s, 0.0]);
            let t = cam.translation;
            let sensor2ego = [
                [right[0], down[0], forward[0], t[0]],
                [right[1], down[1], forward[1], t[1]],
                [right[2], down[2], forward[2], t[2]],
                [0.0, 0.0, 0.0, 1.0],
            ];
            Ok(SynthCamera { name: name.clone(), intrinsics, sensor2ego })
        })
        .collect()
}

const SKY_HORIZON: [f64; 3] = [200.0, 220.0, 240.0];
const SKY_ZENITH: [f64; 3] = [70.0, 120.0, 200.0];
const GROUND_DARK: f64 = 90.0;
const GROUND_LIGHT: f64 = 125.0;
/// Checker cell size on the ground (metres).
const CHECKER: f64 = 2.0;

fn sun() -> [f64; 3] {
    let v: [f64; 3] = [0.4, 0.3, 0.85];
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    v.map(|x| x / n)
}

/// Projects ego point `p` with the camera: `(u, v, depth)`.
fn project(k: &Mat3, s2e: &Mat4, p: [f64; 3]) -> (f64, f64, f64) {
    let d = [p[0] - s2e[0][3], p[1] - s2e[1][3], p[2] - s2e[2][3]];
    // Ego to camera: the transpose of the rotation.
    let c: [f64; 3] = std::array::from_fn(|j| (0..3).map(|i| s2e[i][j] * d[i]).sum());
    let u = k[0][0] * c[0] + k[0][1] * c[1] + k[0][2] * c[2];
    let v = k[1][0] * c[0] + k[1][1] * c[1] + k[1][2] * c[2];
    let w = k[2][0] * c[0] + k[2][1] * c[1] + k[2][2] * c[2];
    (u / w, v / w, c[2])
}

/// Renders `scene` as seen by `cam` into an image of `size_hw`.
pub fn render(scene: &Scene, cam: &SynthCamera, size_hw: [usize; 2]) -> Result<RgbImage> {
    let [h, w] = size_hw;
    let k_inv =
        inverse3(&cam.intrinsics).map_err(|e| Error::Invalid(format!("synth: {}: intrinsics {e}", cam.name)))?;
    let s2e = cam.sensor2ego;
    let origin = [s2e[0][3], s2e[1][3], s2e[2][3]];
    let rays: Vec<RayBox> = scene.boxes.iter().map(RayBox::new).collect();
    let colours: Vec<[f64; 3]> =
        scene.boxes.iter().map(|b| class_info(&b.label).map_or([128.0, 128.0, 128.0], |c| c.colour)).collect();
    // Pixel rectangle `[u0, u1, v0, v1]` each box can cover (from its projected corners).
    let rects: Vec<Option<[i64; 4]>> = scene
        .boxes
        .iter()
        .map(|b| {
            let proj: Vec<(f64, f64, f64)> = b.corners().iter().map(|&p| project(&cam.intrinsics, &s2e, p)).collect();
            if proj.iter().all(|p| p.2 <= 0.0) {
                None
            } else if proj.iter().any(|p| p.2 < 0.05) {
                Some([i64::MIN, i64::MAX, i64::MIN, i64::MAX])
            } else {
                let f = |sel: fn(&(f64, f64, f64)) -> f64, max: bool| {
                    let it = proj.iter().map(sel);
                    if max {
                        it.fold(f64::MIN, f64::max).ceil() as i64 + 1
                    } else {
                        it.fold(f64::MAX, f64::min).floor() as i64 - 1
                    }
                };
                Some([f(|p| p.0, false), f(|p| p.0, true), f(|p| p.1, false), f(|p| p.1, true)])
            }
        })
        .collect();
    let sun = sun();
    let bands = h.div_ceil(16);
    let rows = parallel_map(bands, |band| {
        let mut out = Vec::with_capacity(16 * w * 3);
        let mut live = Vec::with_capacity(rays.len());
        for v in band * 16..((band + 1) * 16).min(h) {
            live.clear();
            live.extend((0..rays.len()).filter(|&i| rects[i].is_some_and(|r| r[2] <= v as i64 && v as i64 <= r[3])));
            for u in 0..w {
                let pc: [f64; 3] =
                    std::array::from_fn(|r| k_inv[r][0] * u as f64 + k_inv[r][1] * v as f64 + k_inv[r][2]);
                let mut dir: [f64; 3] = std::array::from_fn(|r| (0..3).map(|c| s2e[r][c] * pc[c]).sum());
                let n = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
                dir = dir.map(|x| x / n);
                let mut best: Option<(f64, usize, [f64; 3])> = None;
                for &i in &live {
                    let r = rects[i].expect("live boxes have rectangles");
                    if (u as i64) < r[0] || (u as i64) > r[1] {
                        continue;
                    }
                    if let Some(hit) = rays[i].intersect(origin, dir) {
                        if best.is_none_or(|b| hit.t < b.0) {
                            best = Some((hit.t, i, hit.normal));
                        }
                    }
                }
                let ground_t = if dir[2] < 0.0 { (GROUND_Z - origin[2]) / dir[2] } else { f64::INFINITY };
                let rgb = match best {
                    Some((t, i, normal)) if t < ground_t => {
                        let lambert = (normal[0] * sun[0] + normal[1] * sun[1] + normal[2] * sun[2]).max(0.0);
                        colours[i].map(|c| c * (0.45 + 0.55 * lambert))
                    }
                    _ if ground_t.is_finite() => {
                        let p = [origin[0] + ground_t * dir[0], origin[1] + ground_t * dir[1]];
                        let parity = ((p[0] / CHECKER).floor() + (p[1] / CHECKER).floor()).rem_euclid(2.0);
                        let mid = (GROUND_DARK + GROUND_LIGHT) / 2.0;
                        let base = if parity < 0.5 { GROUND_DARK } else { GROUND_LIGHT };
                        let grey = mid + (base - mid) * (-ground_t / 40.0).exp();
                        let haze = 1.0 - (-ground_t / 150.0).exp();
                        SKY_HORIZON.map(|s| grey + (s - grey) * haze)
                    }
                    _ => {
                        let a = (dir[2] * 2.5).clamp(0.0, 1.0);
                        std::array::from_fn(|c| SKY_HORIZON[c] + (SKY_ZENITH[c] - SKY_HORIZON[c]) * a)
                    }
                };
                out.extend(rgb.map(|c| c.round().clamp(0.0, 255.0) as u8));
            }
        }
        out
    });
    Ok(RgbImage { width: w, height: h, data: rows.concat() })
}
