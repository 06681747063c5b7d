//! Camera rigs for the tests, self-checks and benches of the camera operators, and the small linear
//! algebra the camera references use (Gauss–Jordan, written apart from `crate::calib`'s adjugate).

use super::Rng;
use crate::calib::{test_time_aug, CameraCalib, Mat3, Mat4};

/// The inverse of a square matrix by Gauss–Jordan elimination with partial pivoting; `None` when singular.
// Gauss-Jordan reads clearest with row and column indices.
#[allow(clippy::needless_range_loop)]
pub fn invert(m: &[Vec<f64>]) -> Option<Vec<Vec<f64>>> {
    let n = m.len();
    let mut a: Vec<Vec<f64>> = m
        .iter()
        .enumerate()
        .map(|(i, row)| {
            let mut r = row.clone();
            r.extend((0..n).map(|j| if i == j { 1.0 } else { 0.0 }));
            r
        })
        .collect();
    for col in 0..n {
        let pivot = (col..n).max_by(|&x, &y| a[x][col].abs().total_cmp(&a[y][col].abs()))?;
        if a[pivot][col].abs() < 1e-300 {
            return None;
        }
        a.swap(col, pivot);
        let d = a[col][col];
        for v in a[col].iter_mut() {
            *v /= d;
        }
        for r in 0..n {
            if r != col {
                let f = a[r][col];
                for c in 0..2 * n {
                    a[r][c] -= f * a[col][c];
                }
            }
        }
    }
    Some(a.into_iter().map(|r| r[n..].to_vec()).collect())
}

pub fn mat3(m: &Mat3) -> Vec<Vec<f64>> {
    m.iter().map(|r| r.to_vec()).collect()
}

pub fn mat4(m: &Mat4) -> Vec<Vec<f64>> {
    m.iter().map(|r| r.to_vec()).collect()
}

/// `m * v` for a matrix of any size and a vector of its column count.
pub fn apply(m: &[Vec<f64>], v: &[f64]) -> Vec<f64> {
    m.iter().map(|row| row.iter().zip(v).map(|(a, b)| a * b).sum()).collect()
}

pub fn matmul(a: &[Vec<f64>], b: &[Vec<f64>]) -> Vec<Vec<f64>> {
    a.iter().map(|row| (0..b[0].len()).map(|c| row.iter().zip(b).map(|(x, br)| x * br[c]).sum()).collect()).collect()
}

/// A camera at `t` looking along yaw/pitch (radians, ego x forward, y left, z up) with roll about its
/// optical axis; camera axes x right, y down, z forward.
pub fn camera_to_ego(yaw: f64, pitch: f64, roll: f64, t: [f64; 3]) -> Mat4 {
    let f = [yaw.cos() * pitch.cos(), yaw.sin() * pitch.cos(), pitch.sin()];
    let cross =
        |a: [f64; 3], b: [f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let r0 = cross(f, [0.0, 0.0, 1.0]);
    let len = (r0[0] * r0[0] + r0[1] * r0[1] + r0[2] * r0[2]).sqrt();
    let r0 = r0.map(|v| v / len);
    let d0 = cross(f, r0);
    let (c, s) = (roll.cos(), roll.sin());
    let right: [f64; 3] = std::array::from_fn(|i| c * r0[i] + s * d0[i]);
    let down: [f64; 3] = std::array::from_fn(|i| -s * r0[i] + c * d0[i]);
    let mut m = [[0.0; 4]; 4];
    for i in 0..3 {
        m[i] = [right[i], down[i], f[i], t[i]];
    }
    m[3][3] = 1.0;
    m
}

/// `ncam` cameras in a ring (random yaw jitter, pitch, roll, mounting offset, intrinsics and image
/// augmentation, including a small in-plane rotation) for a network input of `input_hw`.
pub fn random_rig(rng: &mut Rng, ncam: usize, input_hw: [usize; 2]) -> Vec<CameraCalib> {
    let (hin, win) = (input_hw[0] as f64, input_hw[1] as f64);
    (0..ncam)
        .map(|i| {
            let yaw = std::f64::consts::TAU * i as f64 / ncam as f64 + rng.uniform(-0.3, 0.3) as f64;
            let pitch = rng.uniform(-0.1, 0.1) as f64;
            let roll = rng.uniform(-0.05, 0.05) as f64;
            let t = [rng.uniform(-1.5, 1.5) as f64, rng.uniform(-1.0, 1.0) as f64, rng.uniform(1.0, 2.0) as f64];
            let s = rng.uniform(0.45, 0.65) as f64;
            let (ws, hs) = (win / s * rng.uniform(1.0, 1.1) as f64, hin / s * rng.uniform(1.0, 1.2) as f64);
            let fx = rng.uniform(0.6, 1.0) as f64 * ws;
            let k = [
                [fx, 0.0, ws / 2.0 + rng.uniform(-10.0, 10.0) as f64],
                [0.0, fx * rng.uniform(0.98, 1.02) as f64, hs / 2.0 + rng.uniform(-10.0, 10.0) as f64],
                [0.0, 0.0, 1.0],
            ];
            let a = rng.uniform(-0.1, 0.1) as f64;
            let post_rot = [[s * a.cos(), -s * a.sin(), 0.0], [s * a.sin(), s * a.cos(), 0.0], [0.0, 0.0, 1.0]];
            let post_tran = [
                -(ws * s - win) / 2.0 + rng.uniform(-3.0, 3.0) as f64,
                -(hs * s - hin) + rng.uniform(-3.0, 0.0) as f64,
                0.0,
            ];
            CameraCalib { intrinsics: k, sensor2ego: camera_to_ego(yaw, pitch, roll, t), post_rot, post_tran }
        })
        .collect()
}

/// A nuScenes-like rig for the model's input sizes: six cameras in a ring at 60° (order of
/// `camera.names`: front-left, front, front-right, back-left, back, back-right), 1600x900 sources with
/// `fx = fy = 1260`, the test-time augmentation of `src_hw -> input_hw` with `resize_test`.
pub fn nuscenes_rig(input_hw: [usize; 2], resize_test: f64) -> Vec<CameraCalib> {
    let (post_rot, post_tran) = test_time_aug([900, 1600], input_hw, resize_test);
    [60.0f64, 0.0, -60.0, 120.0, 180.0, -120.0]
        .iter()
        .map(|deg| {
            let yaw = deg.to_radians();
            let t = [1.0 * yaw.cos() + 0.5, 0.8 * yaw.sin(), 1.6];
            CameraCalib {
                intrinsics: [[1260.0, 0.0, 800.0], [0.0, 1260.0, 450.0], [0.0, 0.0, 1.0]],
                sensor2ego: camera_to_ego(yaw, 0.0, 0.0, t),
                post_rot,
                post_tran,
            }
        })
        .collect()
}
