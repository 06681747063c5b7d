//! The self-check of [`crate::ops::hash_table`]: the operator on random input against its CPU twin.

use super::{run_check_u32, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::hash_table::*;
use crate::ops::Count;
use crate::reference::{hash_table as reference, Rng};

/// 50k voxel keys of a 400 x 400 x 10 grid inserted and looked up with as many absent keys, against a HashMap.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let n = 50_000;
    let mut rng = Rng::new(14);
    let keys: Vec<u32> = (0..n).map(|_| rng.below(400 * 400 * 10) as u32).collect();
    let values: Vec<u32> = (0..n as u32).collect();
    let queries: Vec<u32> =
        (0..2 * n).map(|i| if i % 2 == 0 { keys[i / 2] } else { rng.below(400 * 400 * 10) as u32 }).collect();
    let table = HashTable::new(gpu, n)?;
    let (kt, vt, qt) = (gpu.upload(&keys, &[n])?, gpu.upload(&values, &[n])?, gpu.upload(&queries, &[2 * n])?);
    let out = gpu.zeros(&[2 * n], DType::U32)?;
    let clear = table.clear(gpu)?;
    let insert = table.insert(gpu, &kt, &vt, Count::Host(n))?;
    let lookup = table.lookup(gpu, &qt, &out, Count::Host(2 * n))?;
    let map = reference::build(&keys, &values);
    let want = reference::lookup(&map, &queries);
    let mut kernels = vec![&clear];
    kernels.extend(insert.kernels());
    kernels.extend(lookup.kernels());
    run_check_u32(gpu, "hash_table [50000] insert + lookup", &kernels, &[&out], &want)
}
