//! The self-check of [`crate::ops::causal_conv1d`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::causal_conv1d::*;
use crate::ops::seq::{MatView, SeqLen};
use crate::reference::{causal_conv1d as reference, Rng, Tol};
use crate::types::Act;

/// Mamba's conv (d_inner = 384, k = 4, SiLU) over 1000 steps, against the reference.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(12);
    let (l, d, k) = (1000, 384, 4);
    let x = rng.vec(l * d, -2.0, 2.0);
    let w = rng.vec(d * k, -0.5, 0.5);
    let b = rng.vec(d, -0.5, 0.5);
    let (xt, wt, bt) = (gpu.upload(&x, &[l, d])?, gpu.upload(&w, &[d, 1, k])?, gpu.upload(&b, &[d])?);
    let out = gpu.zeros(&[l, d], DType::F32)?;
    let conv = CausalConv1d::new(gpu, MatView::of(&xt)?, &wt, &bt, MatView::of(&out)?, SeqLen::Fixed(l), Act::Silu)?;
    let want = reference::causal_conv1d(&x, &w, &b, l, d, k, Act::Silu);
    run_check(gpu, "causal_conv1d [1000,384] k4 silu", &[conv.kernel()], &out, &want, Tol { abs: 2e-6, rel: 2e-6 })
}
