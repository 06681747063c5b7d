//! The self-check of [`crate::ops::hilbert`]: the operator on random input against its CPU twin.

use super::{run_check_u32, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::hilbert::*;
use crate::reference::{hilbert as reference, Rng};

/// 5000 random voxels of the model's 180 x 180 BEV grid at rank 8, exactly.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let (n, width) = (5000, 180);
    let rank = rank_for(width);
    let mut rng = Rng::new(21);
    let coords: Vec<i32> =
        (0..n).flat_map(|_| [0, 0, rng.below(width as u64) as i32, rng.below(width as u64) as i32]).collect();
    let ct = gpu.upload(&coords, &[n, 4])?;
    let keys = gpu.zeros(&[n], DType::U32)?;
    let k = hilbert(gpu, &ct, rank, n, &keys)?;
    let want: Vec<u32> = coords.chunks(4).map(|c| reference::hilbert_index(c[2], c[3], rank)).collect();
    run_check_u32(gpu, &format!("hilbert keys rank {rank} [{n}]"), &[&k], &[&keys], &want)
}
