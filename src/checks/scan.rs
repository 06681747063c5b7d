//! The self-check of [`crate::ops::scan`]: the operator on random input against its CPU twin.

use super::{run_check_u32, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::scan::*;
use crate::ops::Count;
use crate::reference::{scan as reference, Rng};

/// A two-level scan of random values against the reference.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let n = 300_001;
    let mut rng = Rng::new(11);
    let x: Vec<u32> = (0..n).map(|_| rng.below(1000) as u32).collect();
    let scan = Scan::new(gpu, n)?;
    let (xt, out, total) = (gpu.upload(&x, &[n])?, gpu.zeros(&[n], DType::U32)?, gpu.zeros(&[1], DType::U32)?);
    let passes = scan.kernels(gpu, &xt, &out, &total, Count::Host(n))?;
    let (mut want, sum) = reference::exclusive_scan(&x);
    want.push(sum);
    run_check_u32(gpu, "scan [300001]", &passes.kernels(), &[&out, &total], &want)
}
