//! GEMM and Linear (`shaders/gemm.wgsl` on either matmul core) with the fused epilogue.

use super::check_nonempty;
use super::matmul::{idx, transpose_padded, Epilogue, MatmulCore, MatmulLaunch, MatmulShaders, WeightStorage};
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, Flops, Gpu, Kernel, Tensor};
use crate::types::Tol;

pub const SHADERS: MatmulShaders = crate::matmul_shaders!("gemm", "../../shaders/gemm.wgsl");

shader_params! {
    /// `gemm.wgsl`'s uniform: `groups` products of `m x k` by `k x n`, each operand's offset and strides
    /// (per group, row, column), and the offsets of out and the residual.
    pub struct Params {
        pub m: u32,
        pub n: u32,
        pub k: u32,
        pub groups: u32,
        pub a_off: u32,
        pub a_sg: u32,
        pub a_sm: u32,
        pub a_sk: u32,
        pub b_off: u32,
        pub b_sg: u32,
        pub b_sk: u32,
        pub b_sn: u32,
        pub out_off: u32,
        pub res_off: u32,
    }
}

/// Which axis of the output the epilogue's per-channel vectors follow.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ChannelAxis {
    /// Rows (`m`): a convolution's output channels.
    Rows = 0,
    /// Columns (`n`): a Linear layer's output features.
    Cols = 1,
}

/// `out[g] = epilogue(op(a[g]) * op(b[g]))`, row-major; `a` is `[(G,) M, K]` (`[(G,) K, M]` when
/// `trans_a`), `b` is `[(G,) K, N]` (`[(G,) N, K]` when `trans_b`), `out` is `[(G,) M, N]`.
/// `a` and `b` may each be f16 (a weight stored by [`WeightStorage::F16`]); `out` and the arithmetic are f32.
#[derive(Clone, Copy, Debug)]
pub struct GemmDesc {
    pub trans_a: bool,
    pub trans_b: bool,
    pub channels: ChannelAxis,
    pub core: Option<MatmulCore>,
}

impl Default for GemmDesc {
    fn default() -> Self {
        GemmDesc { trans_a: false, trans_b: false, channels: ChannelAxis::Cols, core: None }
    }
}

fn dims(op: &'static str, t: &Tensor, what: &str) -> Result<(usize, usize, usize)> {
    match *t.shape() {
        [r, c] => Ok((1, r, c)),
        [g, r, c] => Ok((g, r, c)),
        ref s => shape_err(op, format!("{what} must be 2-D or 3-D, got {s:?}")),
    }
}

pub fn gemm(gpu: &Gpu, a: &Tensor, b: &Tensor, out: &Tensor, desc: &GemmDesc, epi: &Epilogue) -> Result<Kernel> {
    const OP: &str = "gemm";
    check_nonempty(OP, &[a, b, out])?;
    let (ga, ar, ac) = dims(OP, a, "a")?;
    let (gb, br, bc) = dims(OP, b, "b")?;
    let (gc, m, n) = dims(OP, out, "out")?;
    let (am, k) = if desc.trans_a { (ac, ar) } else { (ar, ac) };
    let (bk, bn) = if desc.trans_b { (bc, br) } else { (br, bc) };
    if am != m || bn != n || bk != k || ga != gc || (gb != gc && gb != 1) {
        return shape_err(
            OP,
            format!(
                "a {:?}{} x b {:?}{} does not give out {:?}",
                a.shape(),
                if desc.trans_a { "ᵀ" } else { "" },
                b.shape(),
                if desc.trans_b { "ᵀ" } else { "" },
                out.shape()
            ),
        );
    }
    let (a_sm, a_sk) = if desc.trans_a { (1, m) } else { (k, 1) };
    let (b_sk, b_sn) = if desc.trans_b { (1, k) } else { (n, 1) };
    // A b without a group dimension is shared by every group (e.g. one weight for a batch).
    let b_sg = if gb == 1 { 0 } else { k * n };
    let params = Params {
        m: idx(OP, m)?,
        n: idx(OP, n)?,
        k: idx(OP, k)?,
        groups: idx(OP, gc)?,
        a_off: idx(OP, a.offset())?,
        a_sg: idx(OP, m * k)?,
        a_sm: idx(OP, a_sm)?,
        a_sk: idx(OP, a_sk)?,
        b_off: idx(OP, b.offset())?,
        b_sg: idx(OP, b_sg)?,
        b_sk: idx(OP, b_sk)?,
        b_sn: idx(OP, b_sn)?,
        out_off: idx(OP, out.offset())?,
        res_off: idx(OP, epi.res_offset())?,
    };
    let a_vec4 = a_sk == 1 && [a.offset(), a_sm, m * k].iter().all(|v| v % 4 == 0);
    let b_vec4 = b_sn == 1 && [b.offset(), b_sk, b_sg, n].iter().all(|v| v % 4 == 0);
    let channels = if desc.channels == ChannelAxis::Rows { m } else { n };
    MatmulLaunch {
        op: OP,
        shaders: &SHADERS,
        core: desc.core.unwrap_or_else(|| MatmulCore::for_gpu(gpu)),
        m,
        n,
        groups: gc,
        channels,
        constants: vec![
            ("CH_AXIS", desc.channels as u32 as f64),
            ("B_VEC4", b_vec4 as u32 as f64),
            ("A_VEC4", a_vec4 as u32 as f64),
            ("A_F16", WeightStorage::of(OP, a)?.constant()),
            ("B_F16", WeightStorage::of(OP, b)?.constant()),
        ],
        params,
    }
    .kernel(gpu, a, b, out, epi)
    .map(|kernel| kernel.with_flops(Flops::Fixed(2 * (gc * m * n * k) as u64)))
}

/// A Linear layer `y = x Wᵀ + bias` over rows of a channels-last `[L, in]` input. The weight is
/// given in PyTorch's `[out, in]` layout and stored transposed (`[in, out]`) so the GEMM reads it as vec4s.
pub struct Linear {
    pub in_features: usize,
    pub out_features: usize,
    weight_t: Tensor,
    bias: Option<Tensor>,
}

impl Linear {
    pub fn new(
        gpu: &Gpu,
        weight: &[f32],
        bias: Option<&[f32]>,
        out_features: usize,
        in_features: usize,
    ) -> Result<Linear> {
        Linear::new_stored(gpu, weight, bias, out_features, in_features, WeightStorage::F32)
    }

    /// [`Linear::new`] with the weight in `storage` (the bias stays f32).
    pub fn new_stored(
        gpu: &Gpu,
        weight: &[f32],
        bias: Option<&[f32]>,
        out_features: usize,
        in_features: usize,
        storage: WeightStorage,
    ) -> Result<Linear> {
        if weight.len() != out_features * in_features || bias.is_some_and(|b| b.len() != out_features) {
            return shape_err(
                "linear",
                format!("weight of {} values for [{out_features}, {in_features}]", weight.len()),
            );
        }
        let (t, _) = transpose_padded(weight, out_features, in_features, 1);
        Ok(Linear {
            in_features,
            out_features,
            weight_t: storage.upload(gpu, &t, &[in_features, out_features])?,
            bias: bias.map(|b| gpu.upload(b, &[out_features])).transpose()?,
        })
    }

    /// `out [L, out] = epilogue(x [L, in] Wᵀ + bias)`; `epi.bias` must be unset (the layer's own bias is used).
    pub fn kernel(&self, gpu: &Gpu, x: &Tensor, out: &Tensor, epi: &Epilogue) -> Result<Kernel> {
        let mut epi = epi.clone();
        if epi.bias.is_some() {
            return shape_err("linear", "the epilogue bias is the layer's own".to_string());
        }
        epi.bias = self.bias.clone();
        gemm(gpu, x, &self.weight_t, out, &GemmDesc::default(), &epi)
    }
}

/// Tolerance of a K-term f32 dot product of inputs in [-1, 1] against an f64 reference: partial sums
/// grow like sqrt(K) and f32 rounding errors random-walk over K additions, so the error is about
/// sqrt(K) * eps * sqrt(K) = K * 6e-8; we allow five times that (plus 1e-6 for tiny K).
pub fn tolerance(k: usize) -> Tol {
    Tol { abs: 1e-6 + 3e-7 * k as f32, rel: 1e-5 }
}
