//! Camera calibration shared by the camera-side operators (depth maps, lift-splat, image sampling):
//! the per-camera matrices of docs/model.md §1 in float64, and the small host-side linear algebra
//! that turns them into the float32 matrices the shaders read.
//!
//! Which `sensor2ego` a [`CameraCalib`] carries is the caller's choice: the LiDAR depth maps use each
//! camera's own `sensor2ego`, the lift-splat and the head's image sampling `sensor2keyego`
//! (see [`sensor2keyego`]); with identity ego poses they coincide.

use crate::error::{Error, Result};

/// A 3x3 matrix, row-major (`m[row][column]`).
pub type Mat3 = [[f64; 3]; 3];
/// A 4x4 matrix, row-major (`m[row][column]`); rigid transforms end in the row `0 0 0 1`.
pub type Mat4 = [[f64; 4]; 4];

/// One camera: intrinsics, camera-to-ego transform and the test-time image augmentation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraCalib {
    /// `K`, mapping camera coordinates to source-image pixels.
    pub intrinsics: Mat3,
    /// Camera to ego (a rigid transform; the last row must be `0 0 0 1`).
    pub sensor2ego: Mat4,
    /// Image augmentation: `pixel_in = post_rot * pixel_src + post_tran`.
    pub post_rot: Mat3,
    /// See `post_rot`.
    pub post_tran: [f64; 3],
}

impl CameraCalib {
    /// From the float32 arrays of a frame or a dump (row-major `K [3,3]`, `sensor2ego [4,4]`,
    /// `post_rot [3,3]`, `post_tran [3]`), widened exactly to float64.
    pub fn from_f32(k: &[f32], sensor2ego: &[f32], post_rot: &[f32], post_tran: &[f32]) -> Result<CameraCalib> {
        if k.len() != 9 || sensor2ego.len() != 16 || post_rot.len() != 9 || post_tran.len() != 3 {
            return Err(Error::Invalid(format!(
                "calibration arrays of {}, {}, {}, {} values (need 9, 16, 9, 3)",
                k.len(),
                sensor2ego.len(),
                post_rot.len(),
                post_tran.len()
            )));
        }
        let m3 = |v: &[f32]| std::array::from_fn(|r| std::array::from_fn(|c| v[3 * r + c] as f64));
        Ok(CameraCalib {
            intrinsics: m3(k),
            sensor2ego: std::array::from_fn(|r| std::array::from_fn(|c| sensor2ego[4 * r + c] as f64)),
            post_rot: m3(post_rot),
            post_tran: std::array::from_fn(|i| post_tran[i] as f64),
        })
    }

    /// Every value finite, `K`, `post_rot` and the rotation part of `sensor2ego` invertible and
    /// `sensor2ego` affine; `what` names the camera in the error.
    pub fn validate(&self, what: &str) -> Result<()> {
        let finite = self.intrinsics.iter().chain(&self.post_rot).flatten().all(|v| v.is_finite())
            && self.sensor2ego.iter().flatten().all(|v| v.is_finite())
            && self.post_tran.iter().all(|v| v.is_finite());
        if !finite {
            return Err(Error::Invalid(format!("{what}: calibration has a NaN or infinite value")));
        }
        // The shaders read float32: a double beyond its range would become infinite there.
        finite_f32(&format!("{what}: intrinsics"), self.intrinsics.iter().flatten())?;
        finite_f32(&format!("{what}: sensor2ego"), self.sensor2ego.iter().flatten())?;
        finite_f32(&format!("{what}: post_rot"), self.post_rot.iter().flatten())?;
        finite_f32(&format!("{what}: post_tran"), self.post_tran.iter())?;
        inverse3(&self.intrinsics).map_err(|e| named(e, &format!("{what}: intrinsics")))?;
        inverse3(&self.post_rot).map_err(|e| named(e, &format!("{what}: post_rot")))?;
        inverse_affine(&self.sensor2ego).map_err(|e| named(e, &format!("{what}: sensor2ego")))?;
        Ok(())
    }
}

/// An error naming `what` when a value is not finite as float32 (NaN, infinite, or beyond ±3.4e38).
pub fn finite_f32<'a>(what: &str, values: impl IntoIterator<Item = &'a f64>) -> Result<()> {
    match values.into_iter().find(|&&v| !(v as f32).is_finite()) {
        Some(v) => Err(Error::Invalid(format!(
            "{what}: the value {v:e} is not a finite float32 (the GPU's type; |v| must stay below {:e})",
            f32::MAX
        ))),
        None => Ok(()),
    }
}

/// How far `RᵀR` may be from the identity (entry-wise) for [`check_rigid`]: loose enough for matrices
/// written with 6 significant digits, tight enough to catch a scale, a shear or a swapped axis.
pub const RIGID_TOLERANCE: f64 = 1e-3;

/// Checks that the 4x4 `m` is a rigid transform: last row `0 0 0 1`, rotation part orthonormal within
/// [`RIGID_TOLERANCE`] with determinant +1 (no reflection). `what` names the matrix in the error.
pub fn check_rigid(m: &Mat4, what: &str) -> Result<()> {
    if m[3] != [0.0, 0.0, 0.0, 1.0] {
        return Err(Error::Invalid(format!("{what}: last row must be 0 0 0 1, got {:?}", m[3])));
    }
    let r: Mat3 = std::array::from_fn(|i| std::array::from_fn(|j| m[i][j]));
    let mut worst = 0.0f64;
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| r[k][i] * r[k][j]).sum();
            worst = worst.max((dot - if i == j { 1.0 } else { 0.0 }).abs());
        }
    }
    let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1]) - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
        + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
    if !(worst.is_finite() && det.is_finite()) || worst > RIGID_TOLERANCE || det <= 0.0 {
        return Err(Error::Invalid(format!(
            "{what}: not a rigid transform (rotation part: |RᵀR - I| up to {worst:.2e}, tolerance {RIGID_TOLERANCE:e}; \
             determinant {det:.4})"
        )));
    }
    Ok(())
}

/// `e` (a matrix error) prefixed with what the matrix is: `"{what} is singular ..."`.
pub fn named(e: Error, what: &str) -> Error {
    match e {
        Error::Invalid(m) => Error::Invalid(format!("{what} {m}")),
        e => Error::Invalid(format!("{what}: {e}")),
    }
}

/// The test-time image preparation of docs/model.md §1 for a `src_hw` image and an `input_hw`
/// network input: `s = W_in/W_src + resize_test`, crop `x0 = int((int(W_src*s) - W_in)/2)`,
/// `y0 = int(H_src*s) - H_in`; returns `(post_rot, post_tran) = (diag(s, s, 1), (-x0, -y0, 0))`
/// with `s` rounded to float32 as the original stores it.
pub fn test_time_aug(src_hw: [usize; 2], input_hw: [usize; 2], resize_test: f64) -> (Mat3, [f64; 3]) {
    let s = input_hw[1] as f64 / src_hw[1] as f64 + resize_test;
    let (wr, hr) = ((src_hw[1] as f64 * s) as i64, (src_hw[0] as f64 * s) as i64);
    let x0 = ((wr - input_hw[1] as i64) as f64 / 2.0) as i64;
    let y0 = hr - input_hw[0] as i64;
    let s = s as f32 as f64;
    ([[s, 0.0, 0.0], [0.0, s, 0.0], [0.0, 0.0, 1.0]], [-x0 as f64, -y0 as f64, 0.0])
}

/// `sensor2keyego = inverse(key_ego2global) * ego2global * sensor2ego` in float64.
pub fn sensor2keyego(key_ego2global: &Mat4, ego2global: &Mat4, sensor2ego: &Mat4) -> Result<Mat4> {
    Ok(mul4(&mul4(&inverse_affine(key_ego2global)?, ego2global), sensor2ego))
}

/// The product `a * b`.
pub fn mul3(a: &Mat3, b: &Mat3) -> Mat3 {
    std::array::from_fn(|r| std::array::from_fn(|c| (0..3).map(|k| a[r][k] * b[k][c]).sum()))
}

/// The product `a * b`.
pub fn mul4(a: &Mat4, b: &Mat4) -> Mat4 {
    std::array::from_fn(|r| std::array::from_fn(|c| (0..4).map(|k| a[r][k] * b[k][c]).sum()))
}

/// The inverse by the adjugate; an error when the determinant is zero or tiny relative to the entries.
pub fn inverse3(m: &Mat3) -> Result<Mat3> {
    let cof = |r: usize, c: usize| {
        let (r1, r2, c1, c2) = ((r + 1) % 3, (r + 2) % 3, (c + 1) % 3, (c + 2) % 3);
        m[r1][c1] * m[r2][c2] - m[r1][c2] * m[r2][c1]
    };
    let det = m[0][0] * cof(0, 0) + m[0][1] * cof(0, 1) + m[0][2] * cof(0, 2);
    let scale = m.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
    if !det.is_finite() || det.abs() <= 1e-12 * scale.powi(3) || scale == 0.0 {
        return Err(Error::Invalid(format!("is singular (determinant {det:e}): {m:?}")));
    }
    // inverse[r][c] = cofactor(c, r) / det.
    Ok(std::array::from_fn(|r| std::array::from_fn(|c| cof(c, r) / det)))
}

/// The inverse of an affine 4x4 `[A t; 0 0 0 1]`: `[A⁻¹, -A⁻¹ t; 0 0 0 1]`.
pub fn inverse_affine(m: &Mat4) -> Result<Mat4> {
    if m[3] != [0.0, 0.0, 0.0, 1.0] {
        return Err(Error::Invalid(format!("last row must be 0 0 0 1, got {:?}", m[3])));
    }
    let a: Mat3 = std::array::from_fn(|r| std::array::from_fn(|c| m[r][c]));
    let ai = inverse3(&a)?;
    let mut out = [[0.0; 4]; 4];
    for r in 0..3 {
        for c in 0..3 {
            out[r][c] = ai[r][c];
        }
        out[r][3] = -(0..3).map(|k| ai[r][k] * m[k][3]).sum::<f64>();
    }
    out[3][3] = 1.0;
    Ok(out)
}
