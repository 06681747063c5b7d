//! The self-check of [`crate::ops::gemm`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::gemm::*;
use crate::ops::matmul::{Epilogue, MatmulCore};
use crate::reference::{gemm as reference, Rng};

/// A 256 x 192 x 320 product with bias and ReLU on the chosen core.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let (m, n, k) = (256, 192, 320);
    let mut rng = Rng::new(11);
    let a = rng.vec(m * k, -1.0, 1.0);
    let b = rng.vec(k * n, -1.0, 1.0);
    let bias = rng.vec(n, -1.0, 1.0);
    let (at, bt, biast) = (gpu.upload(&a, &[m, k])?, gpu.upload(&b, &[k, n])?, gpu.upload(&bias, &[n])?);
    let out = gpu.zeros(&[m, n], DType::F32)?;
    let epi = Epilogue::act(crate::ops::elementwise::Act::Relu).with_bias(&biast);
    let kern = gemm(gpu, &at, &bt, &out, &GemmDesc::default(), &epi)?;
    let mut want = reference::matmul(&a, &b, m, n, k, false, false);
    for (i, v) in want.iter_mut().enumerate() {
        *v = (*v + bias[i % n]).max(0.0);
    }
    let core = MatmulCore::for_gpu(gpu);
    run_check(gpu, &format!("gemm {m}x{n}x{k} bias+relu ({core:?})"), &[&kern], &out, &want, tolerance(k))
}
