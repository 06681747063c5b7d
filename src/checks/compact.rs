//! The self-check of [`crate::ops::compact`]: the operator on random input against its CPU twin.

use super::{run_check_u32, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::compact::*;
use crate::ops::Count;
use crate::reference::{compact as reference, Rng};

/// Compaction of random values with about a third of the flags set, against the reference.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let n = 200_003;
    let mut rng = Rng::new(12);
    let flags: Vec<u32> = (0..n).map(|_| (rng.below(3) == 0) as u32 * rng.below(5) as u32).collect();
    let values: Vec<u32> = (0..n).map(|_| rng.next_u64() as u32).collect();
    let compact = Compact::new(gpu, n)?;
    let (ft, vt) = (gpu.upload(&flags, &[n])?, gpu.upload(&values, &[n])?);
    let want = reference::compact(&flags, Some(&values));
    let (out, kept) = (gpu.zeros(&[n], DType::U32)?, gpu.zeros(&[1], DType::U32)?);
    let passes = compact.kernels(gpu, &ft, Some(&vt), &out, &kept, Count::Host(n))?;
    let out = out.view(0, &[want.len()])?;
    let mut expect = want.clone();
    expect.push(want.len() as u32);
    run_check_u32(gpu, "compact [200003]", &passes.kernels(), &[&out, &kept], &expect)
}
