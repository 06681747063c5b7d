//! The self-check of [`crate::ops::radix_sort`]: the operator on random input against its CPU twin.

use super::{run_check_u32, Check};
use crate::error::Result;
use crate::gpu::Gpu;
use crate::ops::radix_sort::*;
use crate::ops::Count;
use crate::reference::{radix_sort as reference, Rng};

/// 100k random pairs sorted on all 32 bits, against a stable CPU sort.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let n = 100_003;
    let mut rng = Rng::new(13);
    let keys: Vec<u32> = (0..n).map(|_| rng.next_u64() as u32).collect();
    let values: Vec<u32> = (0..n as u32).collect();
    let sort = RadixSort::new(gpu, n, 32)?;
    let (kt, vt) = (gpu.upload(&keys, &[n])?, gpu.upload(&values, &[n])?);
    let passes = sort.kernels(gpu, &kt, &vt, Count::Host(n))?;
    let (mut want, want_vals) = reference::sort_pairs(&keys, &values, 32);
    want.extend(want_vals);
    run_check_u32(gpu, "radix_sort [100003] 32 bits", &passes.kernels(), &[&kt, &vt], &want)
}
