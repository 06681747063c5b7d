//! CPU twin of `shaders/point_sample.wgsl` in float64: camera choice by the principal-column rule,
//! then `grid_sample` (bilinear, align_corners=True, zeros outside) of the chosen camera.

use super::rig::{apply, invert, mat3, mat4};
use super::Rng;
use crate::calib::CameraCalib;

/// Result of [`point_sample`].
#[derive(Clone, Debug)]
pub struct Sampled {
    /// `[P, C]`.
    pub features: Vec<f32>,
    /// The chosen camera of each point.
    pub cams: Vec<u32>,
    /// Score gap between the chosen camera and the best other camera, in pixels (0 on exact ties):
    /// a small gap means float32 may choose differently.
    pub margins: Vec<f64>,
    /// The sampling position `(x, y)` in feature cells.
    pub positions: Vec<[f64; 2]>,
}

/// Per camera: `(score, u)` of ego point `p`, `u = K (q/q_z)` the source pixel.
fn scores(cams: &[CameraCalib], p: [f64; 3]) -> Vec<(f64, Vec<f64>)> {
    cams.iter()
        .map(|cam| {
            let ego2cam = invert(&mat4(&cam.sensor2ego)).expect("invertible sensor2ego");
            let q = apply(&ego2cam, &[p[0], p[1], p[2], 1.0]);
            let u = apply(&mat3(&cam.intrinsics), &[q[0] / q[2], q[1] / q[2], 1.0]);
            let ux = if q[2] > 0.5 { u[0] } else { 0.0 };
            ((ux - cam.intrinsics[0][2]).abs(), u)
        })
        .collect()
}

/// Features `[ncam, C, h, w]` sampled at `points [P, 3]`.
pub fn point_sample(
    cams: &[CameraCalib],
    downsample: f64,
    points: &[f32],
    features: &[f32],
    shape: [usize; 4],
) -> Sampled {
    let [_, c, h, w] = shape;
    let n = points.len() / 3;
    let mut s = Sampled { features: vec![0.0; n * c], cams: vec![], margins: vec![], positions: vec![] };
    for (i, pt) in points.chunks_exact(3).enumerate() {
        let sc = scores(cams, [pt[0] as f64, pt[1] as f64, pt[2] as f64]);
        let mut best = 0;
        for (k, (score, _)) in sc.iter().enumerate() {
            if *score < sc[best].0 {
                best = k;
            }
        }
        let margin = sc
            .iter()
            .enumerate()
            .filter(|&(k, _)| k != best)
            .map(|(_, (v, _))| v - sc[best].0)
            .fold(f64::INFINITY, f64::min);
        let cam = &cams[best];
        let u = &sc[best].1;
        let pos: [f64; 2] =
            std::array::from_fn(|r| (apply(&[cam.post_rot[r].to_vec()], u)[0] + cam.post_tran[r]) / downsample);
        s.cams.push(best as u32);
        s.margins.push(margin);
        s.positions.push(pos);
        if !(pos[0].abs() < 1e7 && pos[1].abs() < 1e7) {
            continue;
        }
        let (x0, y0) = (pos[0].floor(), pos[1].floor());
        for ch in 0..c {
            let map = &features[(best * c + ch) * h * w..][..h * w];
            let mut v = 0.0f64;
            for (dy, wy) in [(0, y0 + 1.0 - pos[1]), (1, pos[1] - y0)] {
                for (dx, wx) in [(0, x0 + 1.0 - pos[0]), (1, pos[0] - x0)] {
                    let (x, y) = (x0 as i64 + dx, y0 as i64 + dy);
                    if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                        v += wx * wy * map[y as usize * w + x as usize] as f64;
                    }
                }
            }
            s.features[i * c + ch] = v as f32;
        }
    }
    s
}

/// `n` points `[n, 3]` uniform around the rig, each with a camera choice that float32 cannot flip
/// (margin over 0.05 px).
pub fn random_points(rng: &mut Rng, cams: &[CameraCalib], downsample: f64, n: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(3 * n);
    while out.len() < 3 * n {
        let p = [rng.uniform(-40.0, 40.0), rng.uniform(-40.0, 40.0), rng.uniform(-2.0, 4.0)];
        let s = point_sample(cams, downsample, &p, &[0.0; 0], [cams.len(), 0, 1, 1]);
        if s.margins[0] > 0.05 {
            out.extend(p);
        }
    }
    out
}
