//! One module per operator: a typed launcher that validates shapes and prepares a [`Kernel`] for
//! its WGSL shader. Each has a CPU twin under [`crate::reference`] with the same name.

pub mod bev_pool;
pub mod conv2d;
pub mod conv_transpose2d;
pub mod depth_map;
pub mod elementwise;
pub mod gemm;
pub mod local_max;
pub mod matmul;
pub mod point_sample;

use crate::error::{shape_err, Result};
use crate::gpu::{DType, Gpu, Kernel, Shader, Tensor};
use crate::reference::{compare, Tol};

/// Every shader the crate compiles (validated with naga in the tests).
pub fn shaders() -> Vec<Shader> {
    let mut v = vec![elementwise::SHADER];
    v.extend(gemm::SHADERS.both());
    v.extend(conv2d::SHADERS.both());
    v.push(conv2d::DIRECT_SHADER);
    v.extend(conv_transpose2d::SHADERS.both());
    v.extend([depth_map::SHADER, bev_pool::SHADER, bev_pool::CONTEXT_SHADER, point_sample::SHADER, local_max::SHADER]);
    v
}

/// One operator run once on random input against its CPU reference (`bevdilation devices`).
#[derive(Clone, Debug)]
pub struct Check {
    pub op: String,
    pub passed: bool,
    pub max_abs_err: f32,
    pub tol: Tol,
    /// GPU time of the operator's kernels (timestamp queries, or wall clock without them).
    pub gpu_ms: f64,
}

/// Every operator's self-check, in the order `bevdilation devices` prints them.
pub fn self_checks() -> Vec<fn(&Gpu) -> Result<Check>> {
    vec![
        elementwise::self_check,
        gemm::self_check,
        conv2d::self_check,
        conv_transpose2d::self_check,
        depth_map::self_check,
        bev_pool::self_check,
        point_sample::self_check,
        local_max::self_check,
    ]
}

/// Runs `kernels`, downloads `out` and compares it with `want`: the body of every self-check.
pub fn run_check(gpu: &Gpu, op: &str, kernels: &[&Kernel], out: &Tensor, want: &[f32], tol: Tol) -> Result<Check> {
    // The first run compiles the shaders (drivers JIT at first dispatch); time the second.
    gpu.run(kernels)?;
    let times = gpu.run_profiled(kernels)?;
    let got: Vec<f32> = gpu.download(out)?;
    let worst = compare(&got, want, tol).map_err(crate::Error::Invalid)?;
    Ok(Check {
        op: op.to_string(),
        passed: worst.ratio <= 1.0,
        max_abs_err: worst.max_abs_err,
        tol,
        gpu_ms: times.iter().map(|t| t.ms).sum(),
    })
}

pub(crate) fn check_f32(op: &'static str, ts: &[&Tensor]) -> Result<()> {
    for t in ts {
        if t.dtype() != DType::F32 {
            return shape_err(op, format!("expects f32 tensors, got {:?} of shape {:?}", t.dtype(), t.shape()));
        }
    }
    Ok(())
}

/// Dense operators reject empty tensors with a clear error rather than dispatching nothing.
pub(crate) fn check_nonempty(op: &'static str, ts: &[&Tensor]) -> Result<()> {
    for t in ts {
        if t.numel() == 0 {
            return shape_err(op, format!("empty tensor of shape {:?}", t.shape()));
        }
    }
    Ok(())
}
