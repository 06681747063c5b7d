//! The SVDB's bidirectional Mamba (docs/model.md §4.5, the original's `Mamba_Auto_Regression`) on
//! the GPU, composed of operators.
//!
//! [`MambaBlock`] is one `mamba_encoder_list.i`: mamba-ssm 1.1.2's `Block` with an RMSNorm and the
//! fused-add-norm path, called with no residual, whose first output is `mixer(RMSNorm(x))` (the
//! residual it also returns is dropped by the original). [`BiMamba`] runs block 0 on the
//! Hilbert-ordered sequence and block 1 on its reversal, reverses block 1's output back and returns
//! `LayerNorm(fwd) + LayerNorm_back(bwd)`.
//!
//! Kernels are prepared once for a capacity `L_max`; [`MambaBlock::set_len`] / [`BiMamba::set_len`]
//! set the length of the following runs (the conv and scan read it from a GPU word, the row-wise
//! kernels are re-bound to the first `L` rows, which reuses the cached pipelines).

use crate::error::{shape_err, Result};
use crate::gpu::{DType, Gpu, Kernel, Tensor};
use crate::model::config::Config;
use crate::model::params::Params;
use crate::ops::causal_conv1d::CausalConv1d;
use crate::ops::elementwise::{self, Act, BinaryOp};
use crate::ops::gemm::Linear;
use crate::ops::layer_norm::layer_norm;
use crate::ops::matmul::Epilogue;
use crate::ops::permute;
use crate::ops::rms_norm::rms_norm;
use crate::ops::selective_scan::{ScanConfig, ScanInputs, SelectiveScan};
use crate::ops::seq::{MatView, SeqLen};
pub use crate::types::mamba::{BiMambaParams, LnHost, MambaParams, MambaSizes};

const OP: &str = "mamba";

/// The weight prefix of the SVDB's Mamba module.
pub const SVDB_MAMBA_PREFIX: &str = "pts_middle_encoder.SVDB.mamba_autoRegression";

/// The sizes of a Mamba with `d_model` channels (mamba-ssm 1.1.2: `d_inner = expand * d_model`,
/// `dt_rank = ceil(d_model / 16)`).
pub fn mamba_sizes(d_model: usize, expand: usize, d_state: usize, d_conv: usize) -> MambaSizes {
    let dt_rank = d_model.div_ceil(16);
    MambaSizes { d_model, d_inner: expand * d_model, d_state, d_conv, dt_rank, x_proj_out: dt_rank + 2 * d_state }
}

impl BiMambaParams {
    /// The SVDB's module with `cfg`'s sizes and epsilon.
    pub fn from_config(w: &dyn Params, cfg: &Config) -> Result<BiMambaParams> {
        BiMambaParams::load(w, SVDB_MAMBA_PREFIX, &cfg.derived.mamba, cfg.svdb.mamba.rms_norm_eps as f32)
    }
}

/// `[rows, C]` rows of a 2-D tensor (the first `l`).
fn rows(t: &Tensor, l: usize) -> Result<Tensor> {
    t.view(0, &[l, t.shape()[1]])
}

/// Checks a `[capacity, c]` f32 sequence tensor.
fn check_seq(what: &str, t: &Tensor, c: usize) -> Result<usize> {
    match *t.shape() {
        [l, tc] if tc == c && l > 0 && t.dtype() == DType::F32 => Ok(l),
        _ => shape_err(OP, format!("{what} must be f32 [L_max > 0, {c}], got {:?} {:?}", t.dtype(), t.shape())),
    }
}

/// One prepared block `output = mixer(RMSNorm(input))` over the first `len` rows of `[L_max, C]`.
pub struct MambaBlock {
    sizes: MambaSizes,
    eps: f32,
    capacity: usize,
    len: usize,
    input: Tensor,
    output: Tensor,
    /// The sequence length the conv and the scan read.
    len_t: Tensor,
    norm: Tensor,
    in_proj: Linear,
    x_proj: Linear,
    /// `dt_proj` with its weight padded by zero columns to read x_proj's whole `[dt, B, C]` rows
    /// (the GEMM needs contiguous rows; the zero products leave the sums exact). Its bias is fused
    /// into the scan's softplus.
    dt_proj: Linear,
    out_proj: Linear,
    normed: Tensor,
    /// in_proj's output `[L_max, 2 d_inner]`: x then z.
    xz: Tensor,
    /// SiLU(conv1d(x)).
    xc: Tensor,
    /// x_proj's output `[L_max, dt_rank + 2N]`.
    xdbl: Tensor,
    delta: Tensor,
    y: Tensor,
    conv: CausalConv1d,
    scan: SelectiveScan,
    /// RMSNorm, in_proj, x_proj, dt_proj, out_proj on the first `len` rows (none for 0).
    row_kernels: Vec<Kernel>,
}

impl MambaBlock {
    /// Prepares the block reading `input` and writing `output` (both `[L_max, d_model]` f32; rows from
    /// `len` on are neither read nor written), for a first length `len <= L_max`.
    pub fn new(
        gpu: &Gpu,
        p: &MambaParams,
        input: &Tensor,
        output: &Tensor,
        len: usize,
        scan_config: ScanConfig,
    ) -> Result<MambaBlock> {
        p.validate()?;
        let s = p.sizes.clone();
        let (c, di, n, r, xo) = (s.d_model, s.d_inner, s.d_state, s.dt_rank, s.x_proj_out);
        let cap = check_seq("input", input, c)?;
        if check_seq("output", output, c)? != cap {
            return shape_err(OP, format!("output {:?} and input {:?} differ in rows", output.shape(), input.shape()));
        }
        if len > cap {
            return shape_err(OP, format!("sequence length {len} exceeds the capacity {cap}"));
        }
        let f32s = |shape: &[usize]| gpu.zeros(shape, DType::F32);
        let (normed, xz, xc) = (f32s(&[cap, c])?, f32s(&[cap, 2 * di])?, f32s(&[cap, di])?);
        let (xdbl, delta, y) = (f32s(&[cap, xo])?, f32s(&[cap, di])?, f32s(&[cap, di])?);
        let len_t = gpu.upload(&[len as u32], &[1])?;
        let mut dt_padded = vec![0.0f32; di * xo];
        for (o, row) in dt_padded.chunks_mut(xo).enumerate() {
            row[..r].copy_from_slice(&p.dt_proj_weight[o * r..][..r]);
        }
        let conv_w = gpu.upload(&p.conv_weight, &[di, 1, s.d_conv])?;
        let conv_b = gpu.upload(&p.conv_bias, &[di])?;
        let conv = CausalConv1d::new(
            gpu,
            MatView::columns(&xz, 0, di)?,
            &conv_w,
            &conv_b,
            MatView::of(&xc)?,
            SeqLen::Device(&len_t),
            Act::Silu,
        )?;
        let a = gpu.upload(&p.a(), &[di, n])?;
        let d_skip = gpu.upload(&p.d, &[di])?;
        let dt_bias = gpu.upload(&p.dt_proj_bias, &[di])?;
        let inputs = ScanInputs {
            x: MatView::of(&xc)?,
            delta: MatView::of(&delta)?,
            a: &a,
            b: MatView::columns(&xdbl, r, n)?,
            c: MatView::columns(&xdbl, r + n, n)?,
            d_skip: &d_skip,
            z: Some(MatView::columns(&xz, di, di)?),
            delta_bias: Some(&dt_bias),
            delta_softplus: true,
        };
        let scan = SelectiveScan::new(gpu, &inputs, MatView::of(&y)?, SeqLen::Device(&len_t), scan_config)?;
        let mut block = MambaBlock {
            eps: p.eps,
            capacity: cap,
            len,
            input: input.clone(),
            output: output.clone(),
            len_t,
            norm: gpu.upload(&p.norm, &[c])?,
            in_proj: Linear::new_stored(gpu, &p.in_proj, None, 2 * di, c, p.storage)?,
            x_proj: Linear::new_stored(gpu, &p.x_proj, None, xo, di, p.storage)?,
            dt_proj: Linear::new_stored(gpu, &dt_padded, None, di, xo, p.storage)?,
            out_proj: Linear::new_stored(gpu, &p.out_proj, None, c, di, p.storage)?,
            normed,
            xz,
            xc,
            xdbl,
            delta,
            y,
            conv,
            scan,
            row_kernels: Vec::new(),
            sizes: s,
        };
        block.row_kernels = block.prepare_rows(gpu, len)?;
        Ok(block)
    }

    fn prepare_rows(&self, gpu: &Gpu, l: usize) -> Result<Vec<Kernel>> {
        if l == 0 {
            return Ok(Vec::new());
        }
        let none = Epilogue::default();
        Ok(vec![
            rms_norm(gpu, &rows(&self.input, l)?, &self.norm, self.eps, &rows(&self.normed, l)?)?,
            self.in_proj.kernel(gpu, &rows(&self.normed, l)?, &rows(&self.xz, l)?, &none)?,
            self.x_proj.kernel(gpu, &rows(&self.xc, l)?, &rows(&self.xdbl, l)?, &none)?,
            self.dt_proj.kernel(gpu, &rows(&self.xdbl, l)?, &rows(&self.delta, l)?, &none)?,
            self.out_proj.kernel(gpu, &rows(&self.y, l)?, &rows(&self.output, l)?, &none)?,
        ])
    }

    /// Sets the sequence length of the following runs (at most the capacity).
    pub fn set_len(&mut self, gpu: &Gpu, l: usize) -> Result<()> {
        if l > self.capacity {
            return shape_err(OP, format!("sequence length {l} exceeds the capacity {}", self.capacity));
        }
        self.row_kernels = self.prepare_rows(gpu, l)?;
        gpu.write(&self.len_t, &[l as u32])?;
        self.len = l;
        Ok(())
    }

    /// The kernels of one run, in order, each with the stage it belongs to (none for length 0).
    pub fn stages(&self) -> Vec<(&'static str, &Kernel)> {
        if self.len == 0 {
            return Vec::new();
        }
        let k = &self.row_kernels;
        let [s0, s1, s2] = self.scan.kernels();
        vec![
            ("rms_norm", &k[0]),
            ("in_proj", &k[1]),
            ("conv1d+silu", self.conv.kernel()),
            ("x_proj", &k[2]),
            ("dt_proj", &k[3]),
            ("scan", s0),
            ("scan", s1),
            ("scan", s2),
            ("out_proj", &k[4]),
        ]
    }

    /// The kernels of one run, in order (none for length 0).
    pub fn kernels(&self) -> Vec<&Kernel> {
        self.stages().into_iter().map(|(_, k)| k).collect()
    }

    pub fn run(&self, gpu: &Gpu) -> Result<()> {
        gpu.run(&self.kernels())
    }

    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    pub fn sizes(&self) -> &MambaSizes {
        &self.sizes
    }
    pub fn output(&self) -> &Tensor {
        &self.output
    }
}

/// The prepared bidirectional module: `output = LN(fwd) + LN_back(bwd)` with `fwd = block0(F)` and
/// `bwd = reverse(block1(reverse(F)))`, over the first `len` rows of the Hilbert-ordered `F [L_max, C]`.
pub struct BiMamba {
    capacity: usize,
    len: usize,
    eps: f32,
    input: Tensor,
    output: Tensor,
    reversed: Tensor,
    bwd_reversed: Tensor,
    fwd_out: Tensor,
    bwd_out: Tensor,
    ln_fwd: Tensor,
    ln_bwd: Tensor,
    norm: (Tensor, Tensor),
    norm_back: (Tensor, Tensor),
    fwd: MambaBlock,
    bwd: MambaBlock,
    /// The input reversal (before the blocks); the output reversal, both LayerNorms and the sum (after).
    pre: Vec<Kernel>,
    post: Vec<Kernel>,
}

impl BiMamba {
    /// Prepares the module reading `input` and writing `output` (`[L_max, d_model]` f32, distinct
    /// buffers) for a first length `len <= L_max`.
    pub fn new(
        gpu: &Gpu,
        p: &BiMambaParams,
        input: &Tensor,
        output: &Tensor,
        len: usize,
        scan_config: ScanConfig,
    ) -> Result<BiMamba> {
        p.validate()?;
        let c = p.fwd.sizes.d_model;
        let cap = check_seq("input", input, c)?;
        if check_seq("output", output, c)? != cap {
            return shape_err(OP, format!("output {:?} and input {:?} differ in rows", output.shape(), input.shape()));
        }
        if input.buffer() == output.buffer() {
            return shape_err(OP, "input and output must be different buffers");
        }
        let seq = || gpu.zeros(&[cap, c], DType::F32);
        let (reversed, bwd_reversed, fwd_out, bwd_out) = (seq()?, seq()?, seq()?, seq()?);
        let (ln_fwd, ln_bwd) = (seq()?, seq()?);
        let fwd = MambaBlock::new(gpu, &p.fwd, input, &fwd_out, len, scan_config)?;
        let bwd = MambaBlock::new(gpu, &p.bwd, &reversed, &bwd_reversed, len, scan_config)?;
        let ln =
            |h: &LnHost| -> Result<(Tensor, Tensor)> { Ok((gpu.upload(&h.weight, &[c])?, gpu.upload(&h.bias, &[c])?)) };
        let mut m = BiMamba {
            capacity: cap,
            len,
            eps: p.eps,
            input: input.clone(),
            output: output.clone(),
            reversed,
            bwd_reversed,
            fwd_out,
            bwd_out,
            ln_fwd,
            ln_bwd,
            norm: ln(&p.norm)?,
            norm_back: ln(&p.norm_back)?,
            fwd,
            bwd,
            pre: Vec::new(),
            post: Vec::new(),
        };
        (m.pre, m.post) = m.prepare_rows(gpu, len)?;
        Ok(m)
    }

    fn prepare_rows(&self, gpu: &Gpu, l: usize) -> Result<(Vec<Kernel>, Vec<Kernel>)> {
        if l == 0 {
            return Ok((Vec::new(), Vec::new()));
        }
        let pre = vec![permute::reverse(gpu, &self.input, l, &self.reversed)?];
        let (ln_f, ln_b) = (rows(&self.ln_fwd, l)?, rows(&self.ln_bwd, l)?);
        let post = vec![
            permute::reverse(gpu, &self.bwd_reversed, l, &self.bwd_out)?,
            layer_norm(gpu, &rows(&self.fwd_out, l)?, &self.norm.0, &self.norm.1, self.eps, Act::None, &ln_f)?,
            layer_norm(
                gpu,
                &rows(&self.bwd_out, l)?,
                &self.norm_back.0,
                &self.norm_back.1,
                self.eps,
                Act::None,
                &ln_b,
            )?,
            elementwise::binary(gpu, BinaryOp::Add, Act::None, &ln_f, &ln_b, 1, &rows(&self.output, l)?)?,
        ];
        Ok((pre, post))
    }

    /// Sets the sequence length of the following runs (at most the capacity).
    pub fn set_len(&mut self, gpu: &Gpu, l: usize) -> Result<()> {
        if l > self.capacity {
            return shape_err(OP, format!("sequence length {l} exceeds the capacity {}", self.capacity));
        }
        let (pre, post) = self.prepare_rows(gpu, l)?;
        self.fwd.set_len(gpu, l)?;
        self.bwd.set_len(gpu, l)?;
        (self.pre, self.post, self.len) = (pre, post, l);
        Ok(())
    }

    /// The kernels of one run, in order, each with its stage (none for length 0).
    pub fn stages(&self) -> Vec<(&'static str, &Kernel)> {
        let mut k: Vec<(&'static str, &Kernel)> = self.pre.iter().map(|k| ("reverse", k)).collect();
        k.extend(self.fwd.stages());
        k.extend(self.bwd.stages());
        k.extend(["reverse", "layer_norm", "layer_norm", "add"].into_iter().zip(&self.post));
        k
    }

    /// The kernels of one run, in order (none for length 0).
    pub fn kernels(&self) -> Vec<&Kernel> {
        self.stages().into_iter().map(|(_, k)| k).collect()
    }

    pub fn run(&self, gpu: &Gpu) -> Result<()> {
        gpu.run(&self.kernels())
    }

    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    /// `G [L_max, C]`.
    pub fn output(&self) -> &Tensor {
        &self.output
    }
    /// The forward branch's mixer output, before its LayerNorm (`svdb.mamba_fwd` in Hilbert order).
    pub fn fwd_output(&self) -> &Tensor {
        &self.fwd_out
    }
    /// The backward branch's mixer output reversed back to the input order, before its LayerNorm.
    pub fn bwd_output(&self) -> &Tensor {
        &self.bwd_out
    }
}
