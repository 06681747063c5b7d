//! CPU twin of the lift-splat (`ops::bev_pool`): every frustum point's BEV cell computed directly
//! (float64 after the float32 frustum), products summed straight into the cells in float64.

use super::rig::{apply, invert, mat3, matmul};
use crate::calib::CameraCalib;
use crate::types::bev_pool::BevPoolDesc;

/// PyTorch's float32 `linspace(start, end, n)`: element `i` is `start + i*step` below `n/2`,
/// `end - (n-1-i)*step` from there, with `step = (end - start)/(n - 1)` in float32.
fn linspace(start: f32, end: f32, n: usize) -> Vec<f32> {
    if n == 1 {
        return vec![start];
    }
    let step = (end - start) / (n as f32 - 1.0);
    (0..n).map(|i| if i < n / 2 { start + step * i as f32 } else { end - step * (n - 1 - i) as f32 }).collect()
}

/// The cell `y * X + x` of every frustum point, in order `(cam, k, i, j)`; `None` outside the grid.
pub fn frustum_cells(cams: &[CameraCalib], desc: &BevPoolDesc) -> Vec<Option<usize>> {
    let ([hin, win], [h, w]) = (desc.input_hw, desc.feature_hw);
    let [d0, d1, dstep] = desc.depth_bins;
    let mut depths = Vec::new();
    while d0 + depths.len() as f64 * dstep < d1 {
        depths.push((d0 + depths.len() as f64 * dstep) as f32);
    }
    let us = linspace(0.0, (win - 1) as f32, w);
    let vs = linspace(0.0, (hin - 1) as f32, h);
    let axes = [desc.grid.x, desc.grid.y, desc.grid.z];
    let counts: Vec<i64> = axes.iter().map(|a| ((a[1] - a[0]) / a[2]).round() as i64).collect();
    let mut out = Vec::new();
    for cam in cams {
        let unaug = invert(&mat3(&cam.post_rot)).unwrap();
        let rot: Vec<Vec<f64>> = cam.sensor2ego[..3].iter().map(|r| r[..3].to_vec()).collect();
        let cam2ego = matmul(&rot, &invert(&mat3(&cam.intrinsics)).unwrap());
        for &d in &depths {
            for &v in &vs {
                for &u in &us {
                    let q = apply(
                        &unaug,
                        &[u as f64 - cam.post_tran[0], v as f64 - cam.post_tran[1], d as f64 - cam.post_tran[2]],
                    );
                    let e = apply(&cam2ego, &[q[0] * q[2], q[1] * q[2], q[2]]);
                    // Truncation toward zero, as PyTorch's `.long()`.
                    let g: Vec<i64> =
                        (0..3).map(|a| ((e[a] + cam.sensor2ego[a][3] - axes[a][0]) / axes[a][2]) as i64).collect();
                    let inside = (0..3).all(|a| g[a] >= 0 && g[a] < counts[a]);
                    out.push(inside.then(|| (g[1] * counts[0] + g[0]) as usize));
                }
            }
        }
    }
    out
}

/// `bev [C, Y, X]` from `depth_prob [ncam, D, h, w]` and `context [ncam, C, h, w]`.
pub fn bev_pool(cams: &[CameraCalib], desc: &BevPoolDesc, depth_prob: &[f32], context: &[f32]) -> Vec<f32> {
    let [h, w] = desc.feature_hw;
    let c = desc.channels;
    let cells_per_map =
        [desc.grid.x, desc.grid.y].iter().map(|a| ((a[1] - a[0]) / a[2]).round() as usize).product::<usize>();
    let mut acc = vec![0.0f64; c * cells_per_map];
    let cells = frustum_cells(cams, desc);
    let d = cells.len() / (cams.len() * h * w);
    for (n, cell) in cells.iter().enumerate() {
        let Some(cell) = *cell else { continue };
        let (pix, cam) = (n % (h * w), n / (d * h * w));
        let prob = depth_prob[n] as f64;
        for ch in 0..c {
            acc[ch * cells_per_map + cell] += prob * context[(cam * c + ch) * h * w + pix] as f64;
        }
    }
    acc.into_iter().map(|v| v as f32).collect()
}
