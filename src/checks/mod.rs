//! Every operator's self-check (`bevdilation devices`): the operator run once on random input on the GPU and
//! compared with its CPU twin. Above both [`crate::ops`] and [`crate::reference`], so that neither needs the
//! other.

pub mod bev_pool;
pub mod bev_scatter;
pub mod box_decode;
pub mod causal_conv1d;
pub mod compact;
pub mod conv2d;
pub mod conv_transpose2d;
pub mod copy;
pub mod dcnv3;
pub mod depth_map;
pub mod depth_noise;
pub mod elementwise;
pub mod gemm;
pub mod hash_table;
pub mod hilbert;
pub mod image_warp;
pub mod layer_norm;
pub mod local_max;
pub mod max_pool2d;
pub mod permute;
pub mod point_sample;
pub mod radix_sort;
pub mod rms_norm;
pub mod scan;
pub mod selective_scan;
pub mod softmax;
pub mod sparse_conv;
pub mod svdb_dilate;
pub mod svdb_seq;
pub mod top_k;
pub mod upsample_nearest;
pub mod voxelize;

use crate::error::Result;
use crate::gpu::{Gpu, Kernel, Tensor};
use crate::reference::{compare, Tol};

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
        conv2d::self_check_depthwise,
        conv_transpose2d::self_check,
        max_pool2d::self_check,
        upsample_nearest::self_check,
        copy::self_check,
        softmax::self_check,
        layer_norm::self_check,
        rms_norm::self_check,
        scan::self_check,
        compact::self_check,
        radix_sort::self_check,
        hash_table::self_check,
        causal_conv1d::self_check,
        selective_scan::self_check,
        dcnv3::self_check,
        hilbert::self_check,
        svdb_seq::self_check,
        permute::self_check,
        image_warp::self_check,
        depth_map::self_check,
        depth_noise::self_check,
        bev_pool::self_check,
        point_sample::self_check,
        box_decode::self_check,
        local_max::self_check,
        sparse_conv::self_check,
        sparse_conv::self_check_strided,
        voxelize::self_check,
        bev_scatter::self_check,
        svdb_dilate::self_check,
        top_k::self_check,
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

/// Like [`run_check`] for exact u32 results: the downloads of `outs`, concatenated, must equal `want`.
/// `max_abs_err` is the largest difference (as f32), the tolerance zero.
pub fn run_check_u32(gpu: &Gpu, op: &str, kernels: &[&Kernel], outs: &[&Tensor], want: &[u32]) -> Result<Check> {
    gpu.run(kernels)?;
    let times = gpu.run_profiled(kernels)?;
    let mut got: Vec<u32> = Vec::new();
    for t in outs {
        got.extend(gpu.download::<u32>(t)?);
    }
    if got.len() != want.len() {
        return Err(crate::Error::Invalid(format!("{op}: {} results, the reference has {}", got.len(), want.len())));
    }
    let worst = got.iter().zip(want).map(|(&g, &w)| g.abs_diff(w)).max().unwrap_or(0);
    Ok(Check {
        op: op.to_string(),
        passed: worst == 0,
        max_abs_err: worst as f32,
        tol: Tol { abs: 0.0, rel: 0.0 },
        gpu_ms: times.iter().map(|t| t.ms).sum(),
    })
}
