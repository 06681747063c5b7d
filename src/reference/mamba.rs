//! CPU twin of `model::mamba`: the block and the bidirectional module composed of the reference
//! operators (RMSNorm, matmul, causal conv1d, the sequential scan, LayerNorm, row reversal).

use super::causal_conv1d::causal_conv1d;
use super::elementwise::elementwise;
use super::gemm::matmul;
use super::layer_norm::layer_norm;
use super::permute::reverse;
use super::rms_norm::rms_norm;
use super::selective_scan::{selective_scan, ScanProblem};
use crate::types::act::{Act, BinaryOp};
use crate::types::mamba::{BiMambaParams, MambaParams};

/// `x [l, in] Wᵀ` for a PyTorch `[out, in]` weight.
fn linear(x: &[f32], w: &[f32], l: usize, out: usize, inp: usize) -> Vec<f32> {
    matmul(x, w, l, out, inp, false, true)
}

/// Columns `col..col + n` of a `[l, width]` matrix, contiguous.
fn columns(m: &[f32], l: usize, width: usize, col: usize, n: usize) -> Vec<f32> {
    (0..l).flat_map(|t| m[t * width + col..][..n].iter().copied()).collect()
}

/// `mixer(RMSNorm(x))` over `x [l, d_model]`.
pub fn mamba_block(p: &MambaParams, x: &[f32], l: usize) -> Vec<f32> {
    let s = &p.sizes;
    let (c, di, n, r) = (s.d_model, s.d_inner, s.d_state, s.dt_rank);
    assert_eq!(x.len(), l * c);
    if l == 0 {
        return Vec::new();
    }
    let normed = rms_norm(x, c, &p.norm, p.eps);
    let xz = linear(&normed, &p.in_proj, l, 2 * di, c);
    let xc = causal_conv1d(&columns(&xz, l, 2 * di, 0, di), &p.conv_weight, &p.conv_bias, l, di, s.d_conv, Act::Silu);
    let xdbl = linear(&xc, &p.x_proj, l, s.x_proj_out, di);
    let dt = columns(&xdbl, l, s.x_proj_out, 0, r);
    let problem = ScanProblem {
        l,
        d: di,
        n,
        delta: linear(&dt, &p.dt_proj_weight, l, di, r),
        x: xc,
        a: p.a_log.iter().map(|v| -v.exp()).collect(),
        b: columns(&xdbl, l, s.x_proj_out, r, n),
        c: columns(&xdbl, l, s.x_proj_out, r + n, n),
        d_skip: p.d.clone(),
        z: Some(columns(&xz, l, 2 * di, di, di)),
        delta_bias: Some(p.dt_proj_bias.clone()),
        delta_softplus: true,
    };
    let y = selective_scan(&problem);
    linear(&y, &p.out_proj, l, c, di)
}

/// The bidirectional module's outputs over `l` rows: both mixer outputs (in input order) and G.
#[derive(Clone, Debug)]
pub struct BiMambaOutput {
    pub fwd: Vec<f32>,
    pub bwd: Vec<f32>,
    pub g: Vec<f32>,
}

/// `G = LN(block0(f)) + LN_back(reverse(block1(reverse(f))))` over `f [l, d_model]` in Hilbert order.
pub fn bi_mamba(p: &BiMambaParams, f: &[f32], l: usize) -> BiMambaOutput {
    let c = p.fwd.sizes.d_model;
    let fwd = mamba_block(&p.fwd, f, l);
    let mut reversed = vec![0.0; l * c];
    reverse(f, l, c, &mut reversed);
    let bwd_reversed = mamba_block(&p.bwd, &reversed, l);
    let mut bwd = vec![0.0; l * c];
    reverse(&bwd_reversed, l, c, &mut bwd);
    let a = layer_norm(&fwd, c, &p.norm.weight, &p.norm.bias, p.eps, Act::None);
    let b = layer_norm(&bwd, c, &p.norm_back.weight, &p.norm_back.bias, p.eps, Act::None);
    let g = elementwise(BinaryOp::Add, Act::None, &a, &b, 1);
    BiMambaOutput { fwd, bwd, g }
}
