//! The self-check of [`crate::ops::selective_scan`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::selective_scan::*;
use crate::ops::seq::{MatView, SeqLen};
use crate::reference::{selective_scan as reference, Rng, Tol};

/// A d_inner = 384, d_state = 16 scan of 1000 steps with bias, softplus and gate, against the reference.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let mut rng = Rng::new(11);
    let (l, d, n) = (1000, 384, 16);
    let pr = reference::ScanProblem::random(&mut rng, l, d, n);
    let up = |v: &[f32], shape: &[usize]| gpu.upload(v, shape);
    let (x, delta, z) = (up(&pr.x, &[l, d])?, up(&pr.delta, &[l, d])?, up(pr.z.as_ref().unwrap(), &[l, d])?);
    let (a, b, c) = (up(&pr.a, &[d, n])?, up(&pr.b, &[l, n])?, up(&pr.c, &[l, n])?);
    let (dsk, bias) = (up(&pr.d_skip, &[d])?, up(pr.delta_bias.as_ref().unwrap(), &[d])?);
    let y = gpu.zeros(&[l, d], DType::F32)?;
    let inputs = ScanInputs {
        x: MatView::of(&x)?,
        delta: MatView::of(&delta)?,
        a: &a,
        b: MatView::of(&b)?,
        c: MatView::of(&c)?,
        d_skip: &dsk,
        z: Some(MatView::of(&z)?),
        delta_bias: Some(&bias),
        delta_softplus: true,
    };
    let scan = SelectiveScan::new(gpu, &inputs, MatView::of(&y)?, SeqLen::Fixed(l), ScanConfig::default())?;
    let want = reference::selective_scan(&pr);
    // As in tests/it/selective_scan.rs: relative error of the f32 recurrence over (chunk + chunks) steps,
    // and cancellation in the 17-term output sum relative to the largest output.
    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    run_check(gpu, "selective_scan [1000,384]x16", &scan.kernels(), &y, &want, Tol { abs: 1e-6 * scale, rel: 5e-5 })
}
