//! The self-check of [`crate::ops::box_decode`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::box_decode::*;
use crate::reference::Rng;
use crate::types::box_decode::Geometry;

/// 200 proposals of 10 classes on a 32x24 map: split, then the sampling points (the decoded box
/// centres) against the CPU twin. The box decoding itself is checked in `tests/it/head.rs`.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let (n, ncls, nx, ny) = (200, 10, 32, 24);
    let plane = nx * ny;
    let geometry = Geometry {
        nx,
        ny,
        scale: 8.0,
        voxel: [0.2, 0.2],
        min: [-25.6, -19.2],
        range: [-20.0, -20.0, -5.0, 20.0, 20.0, 5.0],
    };
    let bd = BoxDecode::new(n, ncls, geometry)?;
    let mut rng = Rng::new(71);
    // Distinct flat indices: a stride coprime to the heatmap size.
    let top: Vec<u32> = (0..n).map(|i| ((i * 7919 + 13) % (ncls * plane)) as u32).collect();
    let reg = rng.vec(n * REG, -1.5, 1.5);
    let (top_t, reg_t) = (gpu.upload(&top, &[n])?, gpu.upload(&reg, &[n, REG])?);
    let prop = gpu.zeros(&[2, n], DType::U32)?;
    let onehot = gpu.zeros(&[n, ncls], DType::F32)?;
    let points = gpu.zeros(&[n, 3], DType::F32)?;
    let split = bd.split(gpu, &top_t, &prop, &onehot)?;
    let pts = bd.points(gpu, &prop, &reg_t, &points)?;
    let want: Vec<f32> = (0..n)
        .flat_map(|i| {
            let (x, y) = geometry.world(reg[i * REG], reg[i * REG + 1], top[i] as usize % plane);
            [x, y, reg[i * REG + 2]]
        })
        .collect();
    run_check(gpu, "box_decode 200 proposals 10x24x32", &[&split, &pts], &points, &want, TOL)
}
