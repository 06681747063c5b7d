//! The self-check of [`crate::ops::svdb_seq`]: the operator on random input against its CPU twin.

use super::{run_check, run_check_u32, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::svdb_seq::*;
use crate::reference::svdb_seq::svdb_pos_input;
use crate::reference::{svdb_seq as reference, Rng, Tol};

/// 3000 random voxels of a 180 x 180 grid, period 12, exactly.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let (n, width, period) = (3000, 180, 12);
    let mut rng = Rng::new(23);
    let coords: Vec<i32> =
        (0..n).flat_map(|_| [0, 0, rng.below(width as u64) as i32, rng.below(width as u64) as i32]).collect();
    let ct = gpu.upload(&coords, &[n, 4])?;
    let pos = gpu.zeros(&[n, 8], DType::F32)?;
    let k = svdb_pos(gpu, &ct, n, period, &pos)?;
    let want = svdb_pos_input(&coords, period as i32);
    let pos_check = run_check(gpu, &format!("svdb pos input [{n}]"), &[&k], &pos, &want, Tol { abs: 0.0, rel: 0.0 })?;
    // Branch keys of 3000 rows, 2100 valid, 16 bits.
    let keys: Vec<u32> = (0..n).map(|_| rng.below(1 << 16) as u32).collect();
    let kt = gpu.upload(&keys, &[n])?;
    let count = gpu.upload(&[2100u32], &[1])?;
    let (fwd, bwd) = (gpu.zeros(&[n], DType::U32)?, gpu.zeros(&[n], DType::U32)?);
    let k = branch_keys(gpu, &kt, &count, 16, &fwd, &bwd)?;
    let (want_f, want_b) = reference::branch_keys(&keys, 2100, 16);
    let mut both = want_f;
    both.extend(want_b);
    let keys_check = run_check_u32(gpu, &format!("svdb branch keys [{n}]"), &[&k], &[&fwd, &bwd], &both)?;
    Ok(if keys_check.passed { pos_check } else { keys_check })
}
