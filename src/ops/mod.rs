//! One module per operator: a typed launcher that validates shapes and prepares a [`Kernel`] for
//! its WGSL shader. Each has a CPU twin under [`crate::reference`] with the same name.

pub use crate::types::batch_norm;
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
pub mod matmul;
pub mod max_pool2d;
pub mod permute;
pub mod point_sample;
pub mod radix_sort;
pub mod rms_norm;
pub mod scan;
pub mod selective_scan;
pub mod seq;
pub mod softmax;
pub mod sparse_conv;
pub mod svdb_dilate;
pub mod svdb_seq;
pub mod top_k;
pub mod upsample_nearest;
pub mod voxelize;

mod rows;

pub use scan::{Count, Passes};

use crate::error::{shape_err, Result};
use crate::gpu::{DType, ParamsLayout, Shader, ShaderParams, Tensor};

/// Every shader the crate compiles (validated with naga in the tests).
// One push per shader: additions from parallel branches merge line by line.
#[allow(clippy::vec_init_then_push)]
pub fn shaders() -> Vec<Shader> {
    let mut v = vec![];
    v.push(box_decode::SHADER);
    v.push(depth_noise::SHADER);
    v.push(compact::SHADER);
    v.push(compact::SHADER_PORTABLE);
    v.push(copy::SHADER);
    v.extend(conv2d::SHADERS.all());
    v.push(conv2d::DIRECT_SHADER);
    v.push(conv2d::ROW3_SHADER);
    v.extend(conv_transpose2d::SHADERS.all());
    v.push(causal_conv1d::SHADER);
    v.push(dcnv3::SHADER);
    v.push(dcnv3::SHADER_VEC4);
    v.push(elementwise::SHADER);
    v.extend(gemm::SHADERS.all());
    v.push(hash_table::SHADER);
    v.push(layer_norm::SHADER);
    v.push(layer_norm::SHADER_PORTABLE);
    v.push(max_pool2d::SHADER);
    v.push(radix_sort::SHADER);
    v.push(radix_sort::SHADER_PORTABLE);
    v.push(rms_norm::SHADER);
    v.push(rms_norm::SHADER_PORTABLE);
    v.push(scan::SHADER);
    v.push(scan::SHADER_PORTABLE);
    v.push(selective_scan::SHADER);
    v.push(selective_scan::SHADER_SUBGROUP);
    v.push(softmax::SHADER);
    v.push(softmax::SHADER_PORTABLE);
    v.push(upsample_nearest::SHADER);
    v.push(hilbert::SHADER);
    v.push(svdb_seq::POS_SHADER);
    v.push(svdb_seq::KEYS_SHADER);
    v.push(permute::SHADER);
    v.push(permute::VEC4_SHADER);
    v.push(bev_pool::SHADER);
    v.push(bev_pool::CONTEXT_SHADER);
    v.push(depth_map::SHADER);
    v.push(image_warp::SHADER);
    v.push(local_max::SHADER);
    v.push(point_sample::SHADER);
    v.push(sparse_conv::MAP_SHADER);
    v.extend(sparse_conv::SHADERS.all());
    v.push(voxelize::SHADER);
    v.push(bev_scatter::SHADER);
    v.push(svdb_dilate::SHADER);
    v.push(top_k::SHADER);
    v
}

/// Every registered shader with the Rust struct of each of its uniforms (`tests/it/shader_params.rs` compares
/// them field by field with the WGSL structs of the same name).
pub fn shader_params() -> Vec<(Shader, Vec<ParamsLayout>)> {
    let one = |s: Shader, p: ParamsLayout| (s, vec![p]);
    let mut v = vec![
        one(box_decode::SHADER, box_decode::Params::LAYOUT),
        one(depth_noise::SHADER, depth_noise::Params::LAYOUT),
        one(copy::SHADER, copy::Params::LAYOUT),
        one(conv2d::DIRECT_SHADER, conv2d::Params::LAYOUT),
        one(conv2d::ROW3_SHADER, conv2d::Params::LAYOUT),
        one(causal_conv1d::SHADER, causal_conv1d::Params::LAYOUT),
        one(dcnv3::SHADER, dcnv3::Params::LAYOUT),
        one(dcnv3::SHADER_VEC4, dcnv3::Params::LAYOUT),
        one(elementwise::SHADER, elementwise::Params::LAYOUT),
        one(hash_table::SHADER, hash_table::Params::LAYOUT),
        one(layer_norm::SHADER, layer_norm::Params::LAYOUT),
        one(layer_norm::SHADER_PORTABLE, layer_norm::Params::LAYOUT),
        one(max_pool2d::SHADER, max_pool2d::Params::LAYOUT),
        one(radix_sort::SHADER, radix_sort::Params::LAYOUT),
        one(radix_sort::SHADER_PORTABLE, radix_sort::Params::LAYOUT),
        one(rms_norm::SHADER, rms_norm::Params::LAYOUT),
        one(rms_norm::SHADER_PORTABLE, rms_norm::Params::LAYOUT),
        one(selective_scan::SHADER, selective_scan::Params::LAYOUT),
        one(selective_scan::SHADER_SUBGROUP, selective_scan::Params::LAYOUT),
        one(softmax::SHADER, softmax::Params::LAYOUT),
        one(softmax::SHADER_PORTABLE, softmax::Params::LAYOUT),
        one(upsample_nearest::SHADER, upsample_nearest::Params::LAYOUT),
        one(hilbert::SHADER, hilbert::Params::LAYOUT),
        one(svdb_seq::POS_SHADER, svdb_seq::PosParams::LAYOUT),
        one(svdb_seq::KEYS_SHADER, svdb_seq::KeysParams::LAYOUT),
        one(permute::SHADER, permute::Params::LAYOUT),
        one(permute::VEC4_SHADER, permute::Params::LAYOUT),
        one(bev_pool::SHADER, bev_pool::Params::LAYOUT),
        one(bev_pool::CONTEXT_SHADER, bev_pool::ContextParams::LAYOUT),
        one(depth_map::SHADER, depth_map::Params::LAYOUT),
        one(image_warp::SHADER, image_warp::Params::LAYOUT),
        one(local_max::SHADER, local_max::Params::LAYOUT),
        one(point_sample::SHADER, point_sample::Params::LAYOUT),
        one(sparse_conv::MAP_SHADER, sparse_conv::MapParams::LAYOUT),
        one(voxelize::SHADER, voxelize::Params::LAYOUT),
        one(bev_scatter::SHADER, bev_scatter::Params::LAYOUT),
        one(svdb_dilate::SHADER, svdb_dilate::Params::LAYOUT),
        one(top_k::SHADER, top_k::Params::LAYOUT),
    ];
    // scan.wgsl (and compact, which appends to it) has the scan's uniform and dispatch_args' own.
    for s in [scan::SHADER, scan::SHADER_PORTABLE, compact::SHADER, compact::SHADER_PORTABLE] {
        v.push((s, vec![scan::Params::LAYOUT, scan::ArgsParams::LAYOUT]));
    }
    for (shaders, p) in [
        (conv2d::SHADERS, conv2d::Params::LAYOUT),
        (conv_transpose2d::SHADERS, conv_transpose2d::Params::LAYOUT),
        (gemm::SHADERS, gemm::Params::LAYOUT),
        (sparse_conv::SHADERS, sparse_conv::Params::LAYOUT),
    ] {
        v.extend(shaders.all().map(|s| one(s, p)));
    }
    v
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
