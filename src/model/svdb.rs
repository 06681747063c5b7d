//! The Sparse Voxel Dilation Block (`pts_middle_encoder.SVDB`, docs/model.md §4) on the GPU:
//!
//! 1. `lidar_bev = dense(encoder_bev)` ([`BevScatter`]);
//! 2. `img_layer` (a DEDBackbone: the [`ImgEncoder`] levels and the SBDB decoder code) over `img.bev`;
//! 3. `fg_pred` on `cat(lidar_bev, img)`: conv3x3 + BN (eps 1e-5, folded) + ReLU, conv1x1 with bias;
//! 4. dilation ([`SvdbDilate`]): foreground cells without a voxel become voxels with `add_features`;
//! 5. `mamba_autoRegression`: `conv_encoder` SubM 3x3x3 (bias, BN 1e-3 folded) + `F_in`, ReLU; the
//!    position embedding (Linear + BN 1e-5 folded + ReLU + Linear) added; Hilbert order (keys, radix
//!    sort, gather) → the two Mamba branches (`mamba_encoder_list.0/1`, [`MambaBlock`]s) → scattered
//!    back to voxel order, `norm(fwd) + norm_back(bwd)`; `conv_decoder` SubM (BN folded) +
//!    ReLU + BN as the post scale/shift; `norm_output(F_in + that)` (eps 1e-3);
//! 6. `svdb.bev = dense(features)`.
//!
//! No host sync: [`Svdb::prepare`] builds every kernel once for fixed input tensors; the voxel count
//! after the dilation stays on the GPU. Everything after the dilation runs at capacity (the encoder's
//! rows plus `Y * X`): row-wise ops and the SubM maps read the device count or leave the spare rows
//! unread, and the two Mamba branches run as two [`MambaBlock`]s over their own orderings, each with
//! the valid voxels first (forward: Hilbert order; backward: reversed Hilbert order, which is the
//! original's reversed sequence), so the spare rows sit after every valid row of a causal scan and
//! change nothing (the bidirectional wrapper [`super::mamba::BiMamba`] reverses by a host length).

use super::config::Config;
use super::mamba::{BiMambaParams, MambaBlock, SVDB_MAMBA_PREFIX};
use super::params::{batch_norm, shaped, Params};
use super::sbdb::{decoder_kernels, load_decoder, DecoderLevel, ImgEncoder};
use crate::error::{shape_err, Result};
use crate::gpu::{DType, Gpu, Kernel, Tensor};
use crate::ops::bev_scatter::BevScatter;
use crate::ops::conv2d::{Conv2d, Conv2dDesc};
use crate::ops::copy::{concat, copy, copy_into};
use crate::ops::elementwise::{binary, Act, BinaryOp};
use crate::ops::gemm::Linear;
use crate::ops::hilbert::hilbert;
use crate::ops::layer_norm::layer_norm;
use crate::ops::matmul::{Epilogue, ResidualAt};
use crate::ops::permute::{gather, scatter};
use crate::ops::radix_sort::RadixSort;
use crate::ops::selective_scan::ScanConfig;
use crate::ops::sparse_conv::{NeighbourMap, SparseConv3d, SparseConvDesc};
use crate::ops::svdb_dilate::{DilateStats, SvdbDilate};
use crate::ops::svdb_seq::{branch_keys, svdb_pos};
use crate::ops::{Count, Passes};

const OP: &str = "svdb";

/// The official weight prefix of the block.
pub const SVDB_PREFIX: &str = "pts_middle_encoder.SVDB";

/// BN eps of `conv_encoder`, `conv_decoder` and `norm_output`.
const SPARSE_BN_EPS: f32 = 1e-3;
/// BN eps of `fg_pred` and `pos_embed`.
const DENSE_BN_EPS: f32 = 1e-5;

/// The block's weights on the GPU (BNs folded where a convolution or Linear precedes them).
pub struct Svdb {
    channels: usize,
    img_channels: usize,
    hw: [usize; 2],
    rank: u32,
    period: usize,
    threshold: f64,
    img_encoder: ImgEncoder,
    img_decoder: Vec<DecoderLevel>,
    fg_hidden: Conv2d,
    fg_out: Conv2d,
    add_features: Tensor,
    conv_encoder: SparseConv3d,
    pos_hidden: Linear,
    pos_out: Linear,
    mamba: BiMambaParams,
    conv_decoder: SparseConv3d,
    /// `conv_decoder.1` and `norm_output` as per-channel scale, shift.
    decoder_bn: (Tensor, Tensor),
    output_bn: (Tensor, Tensor),
}

/// The prepared block for one set of input tensors: every kernel (one submission, no host sync) and
/// the tensors it writes. Voxel tensors have `capacity` rows, the first [`SvdbRun::count`] valid.
pub struct SvdbRun {
    kernels: Vec<Kernel>,
    passes: Vec<Passes>,
    dilate: SvdbDilate,
    map: NeighbourMap,
    /// Where among `passes` the map's kernels run.
    map_at: usize,
    /// The two Mamba branches and where among `passes` they run.
    blocks: [MambaBlock; 2],
    blocks_at: usize,
    _sorts: [RadixSort; 2],
    _scatters: [BevScatter; 2],
    _keep: Vec<Tensor>,
    /// `svdb.img_bev_enc [Ci, Y, X]`.
    pub img_bev_enc: Tensor,
    /// `svdb.fg_logits [1, Y, X]`.
    pub fg_logits: Tensor,
    /// `svdb.input_coords [cap, 4]` i32 (also `svdb.coords`: the voxels do not change).
    pub coords: Tensor,
    /// `svdb.input_features [cap, C]`.
    pub input_features: Tensor,
    /// `svdb.conv_encoder_features [cap, C]`.
    pub conv_encoder_features: Tensor,
    /// `svdb.pos_embed [cap, C]`.
    pub pos_embed: Tensor,
    /// Hilbert keys `[cap]` u32 in voxel order (`svdb.hilbert_index`).
    pub hilbert_keys: Tensor,
    /// The mixer outputs before their LayerNorms, in voxel order (`svdb.mamba_fwd/bwd`).
    pub mamba_fwd: Tensor,
    pub mamba_bwd: Tensor,
    /// `svdb.features [cap, C]`.
    pub features: Tensor,
    /// `svdb.bev [C, Y, X]`.
    pub bev: Tensor,
}

impl SvdbRun {
    /// Every kernel in order (one submission).
    pub fn kernels(&self) -> Vec<&Kernel> {
        let mut v: Vec<&Kernel> = Vec::new();
        for (i, p) in self.passes.iter().enumerate() {
            if i == self.map_at {
                v.extend(self.map.kernels());
            }
            if i == self.blocks_at {
                v.extend(self.blocks.iter().flat_map(|b| b.kernels()));
            }
            v.extend(p.kernels());
        }
        v.extend(&self.kernels);
        v
    }
    pub fn run(&self, gpu: &Gpu) -> Result<()> {
        gpu.run(&self.kernels())
    }
    /// `[1]` u32 on the GPU: the voxel count after the dilation.
    pub fn count(&self) -> Tensor {
        self.dilate.count()
    }
    /// `svdb.fg_mask [Y, X]` u32.
    pub fn fg_mask(&self) -> &Tensor {
        self.dilate.fg_mask()
    }
    /// `[5]` u32 dilation counters on the GPU (the fields of [`DilateStats`] in order).
    pub fn dilation_stats(&self) -> &Tensor {
        self.dilate.stats()
    }
    /// The dilation's counters (`added` is `svdb.num_added`); reading them is a host sync.
    pub fn read_stats(&self, gpu: &Gpu) -> Result<DilateStats> {
        self.dilate.read_stats(gpu)
    }
    pub fn capacity(&self) -> usize {
        self.coords.shape()[0]
    }
}

/// `(scale, shift)` of an eval BatchNorm on the GPU.
fn bn_tensors(gpu: &Gpu, p: &dyn Params, prefix: &str, c: usize, eps: f32) -> Result<(Tensor, Tensor)> {
    let (s, t) = batch_norm(p, prefix, c, eps)?.fold_scale_shift();
    Ok((gpu.upload(&s, &[c])?, gpu.upload(&t, &[c])?))
}

/// A SubM 3x3x3 convolution at `conv` (`.weight [C, 3, 3, 3, C]`, `.bias` if present) with the BN at `bn` folded.
fn subm_bn(gpu: &Gpu, p: &dyn Params, conv: &str, bn: &str, c: usize) -> Result<SparseConv3d> {
    let w = shaped(p, &format!("{conv}.weight"), &[c, 3, 3, 3, c])?;
    let bias_key = format!("{conv}.bias");
    let bias = if p.contains(&bias_key) { Some(shaped(p, &bias_key, &[c])?) } else { None };
    let bn = batch_norm(p, bn, c, SPARSE_BN_EPS)?;
    SparseConv3d::new_stored(gpu, SparseConvDesc::subm(3), c, c, w, bias, Some(&bn), p.weight_storage())
}

/// A Linear at `prefix` (`.weight [out, in]`, `.bias`) with the BN at `bn` (if any) folded.
fn linear_bn(gpu: &Gpu, p: &dyn Params, prefix: &str, bn: Option<&str>, out: usize, inp: usize) -> Result<Linear> {
    let mut w = shaped(p, &format!("{prefix}.weight"), &[out, inp])?.to_vec();
    let b = shaped(p, &format!("{prefix}.bias"), &[out])?;
    let b = match bn {
        Some(bn) => batch_norm(p, bn, out, DENSE_BN_EPS)?.fold_into(&mut w, Some(b))?,
        None => b.to_vec(),
    };
    Linear::new_stored(gpu, &w, Some(&b), out, inp, p.weight_storage())
}

impl Svdb {
    /// Loads `pts_middle_encoder.SVDB` for `cfg`.
    pub fn load(gpu: &Gpu, p: &dyn Params, cfg: &Config) -> Result<Svdb> {
        let d = &cfg.derived;
        let (c, hw) = (d.lidar_channels, [d.bev_y, d.bev_x]);
        let img = &d.svdb_img;
        let pre = SVDB_PREFIX;
        let img_encoder = ImgEncoder::load(gpu, p, &format!("{pre}.img_layer"), &img.strides)?;
        let img_decoder = load_decoder(
            gpu,
            p,
            &format!("{pre}.img_layer.decoder"),
            &format!("{pre}.img_layer.decoder_norm"),
            img.strides.len().saturating_sub(1),
            img.channels,
        )?;
        if d.fg_in != c + img.channels {
            return shape_err(OP, format!("fg_pred reads {} channels, not {c} + {}", d.fg_in, img.channels));
        }
        let fg_hidden = super::params::conv_bn(
            gpu,
            p,
            &format!("{pre}.fg_pred.0"),
            Some((&format!("{pre}.fg_pred.1"), DENSE_BN_EPS)),
            Conv2dDesc::square(d.fg_in, d.fg_hidden, 3, 1, 1),
        )?;
        let fg_out = super::params::conv_bn(
            gpu,
            p,
            &format!("{pre}.fg_pred.3"),
            None,
            Conv2dDesc::square(d.fg_hidden, 1, 1, 1, 0),
        )?;
        let add_features = gpu.upload(shaped(p, &format!("{pre}.add_features"), &[1, c])?, &[c])?;
        let m = SVDB_MAMBA_PREFIX;
        let conv_encoder =
            subm_bn(gpu, p, &format!("{m}.conv_encoder.blocks.1.conv1"), &format!("{m}.conv_encoder.blocks.1.bn1"), c)?;
        let pos_hidden = linear_bn(gpu, p, &format!("{m}.pos_embed.0"), Some(&format!("{m}.pos_embed.1")), c, 8)?;
        let pos_out = linear_bn(gpu, p, &format!("{m}.pos_embed.3"), None, c, c)?;
        let conv_decoder = subm_bn(gpu, p, &format!("{m}.conv_decoder.0.0"), &format!("{m}.conv_decoder.0.1"), c)?;
        Ok(Svdb {
            channels: c,
            img_channels: img.channels,
            hw,
            rank: d.hilbert_rank,
            period: cfg.svdb.pos_embed_period,
            threshold: cfg.svdb.fg_threshold,
            img_encoder,
            img_decoder,
            fg_hidden,
            fg_out,
            add_features,
            conv_encoder,
            pos_hidden,
            pos_out,
            mamba: BiMambaParams::from_config(p, cfg)?,
            conv_decoder,
            decoder_bn: bn_tensors(gpu, p, &format!("{m}.conv_decoder.1"), c, SPARSE_BN_EPS)?,
            output_bn: bn_tensors(gpu, p, &format!("{m}.norm_output"), c, SPARSE_BN_EPS)?,
        })
    }

    /// Prepares the block on the sparse encoder's output (`coords [cap_e, 4]` i32 `(0, 0, y, x)`,
    /// `features [cap_e, C]`, the first `count`) and the camera BEV `img_bev [Ci, Y, X]`. Every count
    /// after the dilation stays on the GPU: the rows past it run along (at most `Y * X` of them) and
    /// are ignored, which leaves the valid rows exact (see [`branch_keys`] for the Mamba branches).
    /// Room for `cap_e + Y * X` voxels: every input voxel and every cell added.
    pub fn prepare(
        &self,
        gpu: &Gpu,
        coords: &Tensor,
        features: &Tensor,
        count: Count,
        img_bev: &Tensor,
    ) -> Result<SvdbRun> {
        let [ny, nx] = self.hw;
        let cap = coords.shape().first().copied().unwrap_or(0) + ny * nx;
        self.prepare_with_capacity(gpu, coords, features, count, img_bev, cap)
    }

    /// [`Svdb::prepare`] with room for `cap` voxels after the dilation (at least `cap_e`). When every
    /// input voxel lies on the BEV plane (the encoder's `[1, Y, X]` output), the dilation only adds
    /// cells without a voxel, so `Y * X` rows always suffice; voxels past `cap` are counted in
    /// [`DilateStats::over_capacity`].
    pub fn prepare_with_capacity(
        &self,
        gpu: &Gpu,
        coords: &Tensor,
        features: &Tensor,
        count: Count,
        img_bev: &Tensor,
        cap: usize,
    ) -> Result<SvdbRun> {
        let (c, ci, [ny, nx]) = (self.channels, self.img_channels, self.hw);
        let cap_e = coords.shape().first().copied().unwrap_or(0);
        if coords.dtype() != DType::I32 || coords.shape() != [cap_e, 4] || features.shape() != [cap_e, c] {
            return shape_err(
                OP,
                format!("voxels {:?} / {:?}, expected [N, 4] i32 and [N, {c}]", coords.shape(), features.shape()),
            );
        }
        if img_bev.shape() != [ci, ny, nx] {
            return shape_err(OP, format!("img_bev {:?}, expected [{ci}, {ny}, {nx}]", img_bev.shape()));
        }
        if cap < cap_e.max(1) {
            return shape_err(OP, format!("capacity {cap} below the {cap_e} input voxels"));
        }
        let zeros = |shape: &[usize]| gpu.zeros(shape, DType::F32);
        let mut passes: Vec<Passes> = Vec::new();
        let mut keep = Vec::new();

        // Steps 1-4: dense LiDAR BEV, image encoder, foreground logits, dilation.
        let lidar_bev = zeros(&[c, ny, nx])?;
        let scatter_in = BevScatter::new(gpu, c, [ny, nx], cap_e.max(1))?;
        passes.push(scatter_in.kernels(gpu, features, coords, count, &lidar_bev)?);
        let img_run = self.img_encoder.kernels(gpu, img_bev)?;
        let img_bev_enc = zeros(&[ci, ny, nx])?;
        let mut ks = decoder_kernels(gpu, &self.img_decoder, &img_run.feats, &img_bev_enc, &mut keep)?;
        passes.push(Passes::chain(img_run.passes));
        passes.push(Passes::new(std::mem::take(&mut ks), vec![]));
        let cat = zeros(&[c + ci, ny, nx])?;
        ks.extend(concat(gpu, &[&lidar_bev, &img_bev_enc], &cat, 0)?);
        let hidden = zeros(&[self.fg_hidden.desc.cout, ny, nx])?;
        ks.push(self.fg_hidden.kernel(gpu, &cat, &hidden, &Epilogue::act(Act::Relu))?);
        let fg_logits = zeros(&[1, ny, nx])?;
        ks.push(self.fg_out.kernel(gpu, &hidden, &fg_logits, &Epilogue::default())?);
        // The dilation appends in place: start every run from the encoder's voxels.
        let vox_coords = gpu.zeros(&[cap, 4], DType::I32)?;
        let input_features = zeros(&[cap, c])?;
        if cap_e > 0 {
            ks.push(copy_into(gpu, coords, &vox_coords, 0, 0)?);
            ks.push(copy_into(gpu, features, &input_features, 0, 0)?);
        }
        keep.extend([lidar_bev, cat, hidden]);
        passes.push(Passes::new(std::mem::take(&mut ks), vec![]));
        let dilate = SvdbDilate::new(gpu, c, [ny, nx], cap, self.threshold)?;
        let logits = fg_logits.view(0, &[ny, nx])?;
        passes.push(dilate.kernels(gpu, &logits, &vox_coords, &input_features, count, &self.add_features)?);
        let n = dilate.count();

        // Step 5: conv_encoder, position embedding.
        let map = NeighbourMap::new(gpu, SparseConvDesc::subm(3), &vox_coords, Count::Device(&n), [1, ny, nx], None)?;
        // The map's kernels run here, right after the dilation.
        let map_at = passes.len();
        let conv_encoder_features = zeros(&[cap, c])?;
        let epi = Epilogue::act(Act::Relu).with_residual(&input_features, ResidualAt::BeforeAct);
        passes.push(self.conv_encoder.kernels(gpu, &map, &input_features, &conv_encoder_features, &epi)?);
        let pos_in = zeros(&[cap, 8])?;
        ks.push(svdb_pos(gpu, &vox_coords, cap, self.period, &pos_in)?);
        let pos_mid = zeros(&[cap, c])?;
        ks.push(self.pos_hidden.kernel(gpu, &pos_in, &pos_mid, &Epilogue::act(Act::Relu))?);
        let pos_embed = zeros(&[cap, c])?;
        ks.push(self.pos_out.kernel(gpu, &pos_mid, &pos_embed, &Epilogue::default())?);
        let summed = zeros(&[cap, c])?;
        ks.push(binary(gpu, BinaryOp::Add, Act::None, &conv_encoder_features, &pos_embed, 1, &summed)?);

        // Hilbert order of each branch (valid voxels first), from fresh value sequences 0..cap.
        let hilbert_keys = gpu.zeros(&[cap], DType::U32)?;
        ks.push(hilbert(gpu, &vox_coords, self.rank, cap, &hilbert_keys)?);
        let bits = 2 * self.rank.max(1);
        let (keys_f, keys_b) = (gpu.zeros(&[cap], DType::U32)?, gpu.zeros(&[cap], DType::U32)?);
        ks.push(branch_keys(gpu, &hilbert_keys, &n, bits, &keys_f, &keys_b)?);
        let iota: Vec<u32> = (0..cap as u32).collect();
        let iota = gpu.upload(&iota, &[cap])?;
        let (perm_f, perm_b) = (gpu.zeros(&[cap], DType::U32)?, gpu.zeros(&[cap], DType::U32)?);
        ks.push(copy(gpu, &iota, &perm_f)?);
        ks.push(copy(gpu, &iota, &perm_b)?);
        passes.push(Passes::new(std::mem::take(&mut ks), vec![]));
        let sorts = [RadixSort::new(gpu, cap, bits + 1)?, RadixSort::new(gpu, cap, bits + 1)?];
        passes.push(sorts[0].kernels(gpu, &keys_f, &perm_f, Count::Host(cap))?);
        passes.push(sorts[1].kernels(gpu, &keys_b, &perm_b, Count::Host(cap))?);

        // The two Mamba branches at capacity, back to voxel order, LayerNorms and the sum.
        let p = &self.mamba;
        let (seq_f, seq_b, out_f, out_b) = (zeros(&[cap, c])?, zeros(&[cap, c])?, zeros(&[cap, c])?, zeros(&[cap, c])?);
        ks.push(gather(gpu, &summed, &perm_f, cap, false, &seq_f)?);
        ks.push(gather(gpu, &summed, &perm_b, cap, false, &seq_b)?);
        passes.push(Passes::new(std::mem::take(&mut ks), vec![]));
        let block_f = MambaBlock::new(gpu, &p.fwd, &seq_f, &out_f, cap, ScanConfig::default())?;
        let block_b = MambaBlock::new(gpu, &p.bwd, &seq_b, &out_b, cap, ScanConfig::default())?;
        let (mamba_fwd, mamba_bwd) = (zeros(&[cap, c])?, zeros(&[cap, c])?);
        let blocks_at = passes.len();
        ks.push(scatter(gpu, &out_f, &perm_f, cap, false, &mamba_fwd)?);
        ks.push(scatter(gpu, &out_b, &perm_b, cap, false, &mamba_bwd)?);
        let up = |v: &[f32]| gpu.upload(v, &[c]);
        let (nw, nb, bw, bb) =
            (up(&p.norm.weight)?, up(&p.norm.bias)?, up(&p.norm_back.weight)?, up(&p.norm_back.bias)?);
        let (ln_f, ln_b, g) = (zeros(&[cap, c])?, zeros(&[cap, c])?, zeros(&[cap, c])?);
        ks.push(layer_norm(gpu, &mamba_fwd, &nw, &nb, p.eps, Act::None, &ln_f)?);
        ks.push(layer_norm(gpu, &mamba_bwd, &bw, &bb, p.eps, Act::None, &ln_b)?);
        ks.push(binary(gpu, BinaryOp::Add, Act::None, &ln_f, &ln_b, 1, &g)?);
        passes.push(Passes::new(std::mem::take(&mut ks), vec![]));

        // conv_decoder, norm_output(F_in + that), dense BEV.
        let decoded = zeros(&[cap, c])?;
        let epi = Epilogue::act(Act::Relu).with_post(&self.decoder_bn.0, &self.decoder_bn.1);
        passes.push(self.conv_decoder.kernels(gpu, &map, &g, &decoded, &epi)?);
        let (sum, scaled, features_out) = (zeros(&[cap, c])?, zeros(&[cap, c])?, zeros(&[cap, c])?);
        ks.push(binary(gpu, BinaryOp::Add, Act::None, &input_features, &decoded, 1, &sum)?);
        ks.push(binary(gpu, BinaryOp::Mul, Act::None, &sum, &self.output_bn.0, 1, &scaled)?);
        ks.push(binary(gpu, BinaryOp::Add, Act::None, &scaled, &self.output_bn.1, 1, &features_out)?);
        let bev = zeros(&[c, ny, nx])?;
        let scatter_out = BevScatter::new(gpu, c, [ny, nx], cap)?;
        let dense = scatter_out.kernels(gpu, &features_out, &vox_coords, Count::Device(&n), &bev)?;
        keep.extend([pos_in, pos_mid, summed, keys_f, keys_b, iota, perm_f, perm_b, seq_f, seq_b, out_f, out_b]);
        keep.extend([nw, nb, bw, bb, ln_f, ln_b, g, decoded, sum, scaled, n]);
        ks.extend(dense.list);
        Ok(SvdbRun {
            kernels: ks,
            passes,
            dilate,
            map,
            map_at,
            blocks: [block_f, block_b],
            blocks_at,
            _sorts: sorts,
            _scatters: [scatter_in, scatter_out],
            _keep: keep,
            img_bev_enc,
            fg_logits,
            coords: vox_coords,
            input_features,
            conv_encoder_features,
            pos_embed,
            hilbert_keys,
            mamba_fwd,
            mamba_bwd,
            features: features_out,
            bev,
        })
    }
}
