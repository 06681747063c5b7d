//! CPU twin of `shaders/depth_map.wgsl` (float64 projection, half-to-even rounding), and a generator
//! of points whose pixel and depth tests are unambiguous in float32.

use super::rig::{apply, invert, mat3, mat4};
use super::Rng;
use crate::calib::CameraCalib;

/// The image point of ego point `p` in `cam`: `(x, y, depth)` after the image augmentation (float64).
pub fn project(cam: &CameraCalib, p: [f64; 3]) -> [f64; 3] {
    let ego2cam = invert(&mat4(&cam.sensor2ego)).expect("invertible sensor2ego");
    let q = apply(&ego2cam, &[p[0], p[1], p[2], 1.0]);
    let u = apply(&mat3(&cam.intrinsics), &q[..3]);
    let a = [u[0] / u[2], u[1] / u[2], u[2]];
    let img = apply(&mat3(&cam.post_rot), &a);
    [img[0] + cam.post_tran[0], img[1] + cam.post_tran[1], img[2] + cam.post_tran[2]]
}

/// Depth maps `[ncam, H, W]`: per pixel the nearest depth in `[d0, d1)` of the points rounding to it, else 0.
pub fn depth_map(cams: &[CameraCalib], hw: [usize; 2], depth: [f64; 2], points: &[f32], stride: usize) -> Vec<f32> {
    let [h, w] = hw;
    let mut out = vec![f64::INFINITY; cams.len() * h * w];
    for p in points.chunks_exact(stride) {
        for (c, cam) in cams.iter().enumerate() {
            let [x, y, d] = project(cam, [p[0] as f64, p[1] as f64, p[2] as f64]);
            let (px, py) = (x.round_ties_even(), y.round_ties_even());
            if d >= depth[0] && d < depth[1] && px >= 0.0 && px < w as f64 && py >= 0.0 && py < h as f64 {
                let at = (c * h + py as usize) * w + px as usize;
                out[at] = out[at].min(d);
            }
        }
    }
    out.into_iter().map(|d| if d.is_finite() { d as f32 } else { 0.0 }).collect()
}

/// True when float32 arithmetic could decide `p`'s pixel or depth test differently from float64:
/// within `margin` px of a rounding boundary or `1e-3` of a depth bound, in any camera.
pub fn ambiguous(cams: &[CameraCalib], depth: [f64; 2], p: [f64; 3], margin: f64) -> bool {
    cams.iter().any(|cam| {
        let [x, y, d] = project(cam, p);
        let near_half = |v: f64| ((v - v.floor()) - 0.5).abs() < margin;
        let in_depth = d >= depth[0] - 1e-3 && d < depth[1] + 1e-3;
        (d - depth[0]).abs() < 1e-3
            || (d - depth[1]).abs() < 1e-3
            || !d.is_finite()
            || in_depth && (near_half(x) || near_half(y))
    })
}

/// `n` points `[n, stride]` (extra features random): 3/4 back-projected from random pixels and depths
/// of random cameras (slightly beyond the image and the depth range too), 1/4 uniform in a box around
/// the rig (many behind some camera); every point unambiguous in the sense of [`ambiguous`].
pub fn random_points(
    rng: &mut Rng,
    cams: &[CameraCalib],
    hw: [usize; 2],
    depth: [f64; 2],
    n: usize,
    stride: usize,
) -> Vec<f32> {
    let mut out = Vec::with_capacity(n * stride);
    while out.len() < n * stride {
        let p = if rng.below(4) != 0 {
            let cam = &cams[rng.below(cams.len() as u64) as usize];
            let x = rng.uniform(-2.0, hw[1] as f32 + 2.0) as f64;
            let y = rng.uniform(-2.0, hw[0] as f32 + 2.0) as f64;
            let d = rng.uniform(depth[0] as f32 * 0.9, depth[1] as f32 * 1.05) as f64;
            // Undo the augmentation, then K, then sensor2ego.
            let a = apply(
                &invert(&mat3(&cam.post_rot)).unwrap(),
                &[x - cam.post_tran[0], y - cam.post_tran[1], d - cam.post_tran[2]],
            );
            let q = apply(&invert(&mat3(&cam.intrinsics)).unwrap(), &[a[0] * a[2], a[1] * a[2], a[2]]);
            let e = apply(&mat4(&cam.sensor2ego), &[q[0], q[1], q[2], 1.0]);
            [e[0], e[1], e[2]]
        } else {
            let r = depth[1] as f32 * 1.1;
            [rng.uniform(-r, r) as f64, rng.uniform(-r, r) as f64, rng.uniform(-3.0, 5.0) as f64]
        };
        let p = p.map(|v| v as f32 as f64);
        if ambiguous(cams, depth, p, 0.02) {
            continue;
        }
        out.extend(p.map(|v| v as f32));
        out.extend((3..stride).map(|_| rng.uniform(0.0, 1.0)));
    }
    out
}
