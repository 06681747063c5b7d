//! Plain-Rust CPU implementations: the oracle every shader is tested against.
//!
//! They favour obviousness over speed (direct loops, f64 accumulation where sums are long) and
//! share no code with the shaders.

pub mod basic_block;
pub mod batch_norm;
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
pub mod mamba;
pub mod max_pool2d;
pub mod mm_dcn;
pub mod permute;
pub mod point_sample;
pub mod radix_sort;
pub mod rig;
pub mod rms_norm;
pub mod sbdb;
pub mod scan;
pub mod selective_scan;
pub mod softmax;
pub mod sparse_conv;
pub mod sparse_encoder;
pub mod svdb_dilate;
pub mod svdb_seq;
pub mod top_k;
pub mod upsample_nearest;
pub mod voxelize;

pub use crate::types::{Rng, Tol};

/// The worst element of a comparison.
#[derive(Clone, Debug)]
pub struct Mismatch {
    pub index: usize,
    pub got: f32,
    pub want: f32,
    /// `|g - r| / (abs + rel * |r|)`: at most 1 passes.
    pub ratio: f32,
    pub max_abs_err: f32,
}

/// Compares element by element; returns the worst element (by tolerance ratio), or an error
/// message for a length mismatch. NaN anywhere fails unless both sides are NaN.
pub fn compare(got: &[f32], want: &[f32], tol: Tol) -> Result<Mismatch, String> {
    if got.len() != want.len() {
        return Err(format!("length {} != reference length {}", got.len(), want.len()));
    }
    let mut worst = Mismatch { index: 0, got: 0.0, want: 0.0, ratio: 0.0, max_abs_err: 0.0 };
    for (i, (&g, &r)) in got.iter().zip(want).enumerate() {
        let err = (g - r).abs();
        let ratio = if g.is_nan() && r.is_nan() || g == r {
            0.0
        } else if err.is_nan() || err.is_infinite() {
            f32::INFINITY
        } else {
            err / (tol.abs + tol.rel * r.abs())
        };
        if err.is_finite() {
            worst.max_abs_err = worst.max_abs_err.max(err);
        }
        if ratio > worst.ratio || i == 0 {
            worst = Mismatch { index: i, got: g, want: r, ratio, max_abs_err: worst.max_abs_err };
        }
    }
    Ok(worst)
}
