//! The Sparse Voxel Dilation Block (`pts_middle_encoder.SVDB`, ARCHITECTURE.md §4) on the GPU:
//!
//! 1. `lidar_bev = dense(encoder_bev)` ([`BevScatter`]);
//! 2. `img_layer` (a DEDBackbone: the [`ImgEncoder`] levels and the SBDB decoder code) over `img.bev`;
//! 3. `fg_pred` on `cat(lidar_bev, img)`: conv3x3 + BN (eps 1e-5, folded) + ReLU, conv1x1 with bias;
//! 4. dilation ([`SvdbDilate`]): foreground cells without a voxel become voxels with `add_features`;
//! 5. `mamba_autoRegression`: `conv_encoder` SubM 3x3x3 (bias, BN 1e-3 folded) + `F_in`, ReLU; the
//!    position embedding (Linear + BN 1e-5 folded + ReLU + Linear) added; Hilbert order (keys, radix
//!    sort, gather) → [`BiMamba`] → scattered back to voxel order; `conv_decoder` SubM (BN folded) +
//!    ReLU + BN as the post scale/shift; `norm_output(F_in + that)` (eps 1e-3);
//! 6. `svdb.bev = dense(features)`.
//!
//! Host sync: the voxel count after the dilation is read back once per frame ([`Svdb::run`] runs
//! steps 1–4, reads the dilation's counters, then prepares and runs step 5–6 for exactly that many
//! voxels), because the Hilbert keys, the permutation kernels and [`BiMamba`] take a host length.
//! To remove later: run those at capacity and mask with the device count.

use super::config::Config;
use super::mamba::{BiMamba, BiMambaParams, SVDB_MAMBA_PREFIX};
use super::params::{batch_norm, shaped, Params};
use super::sbdb::{decoder_kernels, load_decoder, DecoderLevel, ImgEncoder};
use crate::error::{shape_err, Result};
use crate::gpu::{DType, Gpu, Kernel, Tensor};
use crate::ops::bev_scatter::BevScatter;
use crate::ops::conv2d::{Conv2d, Conv2dDesc};
use crate::ops::copy::{concat, copy_into};
use crate::ops::elementwise::{binary, Act, BinaryOp};
use crate::ops::gemm::Linear;
use crate::ops::hilbert::hilbert;
use crate::ops::matmul::{Epilogue, ResidualAt};
use crate::ops::permute::{gather, scatter};
use crate::ops::radix_sort::RadixSort;
use crate::ops::selective_scan::ScanConfig;
use crate::ops::sparse_conv::{NeighbourMap, SparseConv3d, SparseConvDesc};
use crate::ops::svdb_dilate::{DilateStats, SvdbDilate};
use crate::ops::svdb_pos::svdb_pos;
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

/// Everything one run computed, on the GPU (voxel tensors have `capacity` rows, the first `voxels` valid).
pub struct SvdbRun {
    /// The dilation's counters (read back: the one host sync).
    pub stats: DilateStats,
    pub voxels: usize,
    /// `svdb.img_bev_enc [Ci, Y, X]`.
    pub img_bev_enc: Tensor,
    /// `svdb.fg_logits [1, Y, X]`.
    pub fg_logits: Tensor,
    /// `svdb.fg_mask [Y, X]` u32.
    pub fg_mask: Tensor,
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
    /// `perm [cap]` u32: Hilbert position `i` holds voxel `perm[i]`.
    pub perm: Tensor,
    /// The mixer outputs before their LayerNorms, in Hilbert order (`svdb.mamba_fwd/bwd` after `perm`).
    pub mamba_fwd: Tensor,
    pub mamba_bwd: Tensor,
    /// `svdb.features [cap, C]`.
    pub features: Tensor,
    /// `svdb.bev [C, Y, X]`.
    pub bev: Tensor,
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
    SparseConv3d::new(gpu, SparseConvDesc::subm(3), c, c, w, bias, Some(&bn))
}

/// A Linear at `prefix` (`.weight [out, in]`, `.bias`) with the BN at `bn` (if any) folded.
fn linear_bn(gpu: &Gpu, p: &dyn Params, prefix: &str, bn: Option<&str>, out: usize, inp: usize) -> Result<Linear> {
    let mut w = shaped(p, &format!("{prefix}.weight"), &[out, inp])?.to_vec();
    let b = shaped(p, &format!("{prefix}.bias"), &[out])?;
    let b = match bn {
        Some(bn) => batch_norm(p, bn, out, DENSE_BN_EPS)?.fold_into(&mut w, Some(b))?,
        None => b.to_vec(),
    };
    Linear::new(gpu, &w, Some(&b), out, inp)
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
            img.strides.len() - 1,
            img.channels,
        )?;
        if d.fg_in != c + img.channels {
            return shape_err(OP, format!("fg_pred reads {} channels, not {c} + {}", d.fg_in, img.channels));
        }
        let fg_hidden = super::basic_block::conv_bn(
            gpu,
            p,
            &format!("{pre}.fg_pred.0"),
            Some((&format!("{pre}.fg_pred.1"), DENSE_BN_EPS)),
            Conv2dDesc::square(d.fg_in, d.fg_hidden, 3, 1, 1),
        )?;
        let fg_out = super::basic_block::conv_bn(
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

    /// Runs the block on the sparse encoder's output (`coords [cap_e, 4]` i32 `(0, 0, y, x)`, `features
    /// [cap_e, C]`, the first `count`) and the camera BEV `img_bev [Ci, Y, X]`. Prepares its kernels for
    /// this frame (the dilated voxel count is read back between the two submissions).
    pub fn run(
        &self,
        gpu: &Gpu,
        coords: &Tensor,
        features: &Tensor,
        count: Count,
        img_bev: &Tensor,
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
        let cap = cap_e + ny * nx;
        let zeros = |shape: &[usize]| gpu.zeros(shape, DType::F32);

        // Steps 1-4: dense LiDAR BEV, image encoder, foreground logits, dilation.
        let mut front: Vec<Passes> = Vec::new();
        let mut ks: Vec<Kernel> = Vec::new();
        let lidar_bev = zeros(&[c, ny, nx])?;
        let scatter_in = BevScatter::new(gpu, c, [ny, nx], cap_e.max(1))?;
        front.push(scatter_in.kernels(gpu, features, coords, count, &lidar_bev)?);
        let img_run = self.img_encoder.kernels(gpu, img_bev)?;
        let img_bev_enc = zeros(&[ci, ny, nx])?;
        let mut keep = Vec::new();
        let dec = decoder_kernels(gpu, &self.img_decoder, &img_run.feats, &img_bev_enc, &mut keep)?;
        let cat = zeros(&[c + ci, ny, nx])?;
        ks.extend(concat(gpu, &[&lidar_bev, &img_bev_enc], &cat, 0)?);
        let hidden = zeros(&[self.fg_hidden.desc.cout, ny, nx])?;
        ks.push(self.fg_hidden.kernel(gpu, &cat, &hidden, &Epilogue::act(Act::Relu))?);
        let fg_logits = zeros(&[1, ny, nx])?;
        ks.push(self.fg_out.kernel(gpu, &hidden, &fg_logits, &Epilogue::default())?);
        let vox_coords = gpu.zeros(&[cap, 4], DType::I32)?;
        let input_features = zeros(&[cap, c])?;
        if cap_e > 0 {
            ks.push(copy_into(gpu, coords, &vox_coords, 0, 0)?);
            ks.push(copy_into(gpu, features, &input_features, 0, 0)?);
        }
        let dilate = SvdbDilate::new(gpu, c, [ny, nx], cap, self.threshold)?;
        let dil = dilate.kernels(
            gpu,
            &fg_logits.view(0, &[ny, nx])?,
            &vox_coords,
            &input_features,
            count,
            &self.add_features,
        )?;
        let mut list: Vec<&Kernel> = front.iter().flat_map(|p| p.kernels()).collect();
        list.extend(img_run.kernels());
        list.extend(&dec);
        list.extend(&ks);
        list.extend(dil.kernels());
        gpu.run(&list)?;
        // The one host sync.
        let stats = dilate.read_stats(gpu)?;
        let n = stats.voxels as usize;

        // Steps 5-6 for exactly n voxels.
        let mut ks: Vec<Kernel> = Vec::new();
        let map = NeighbourMap::new(gpu, SparseConvDesc::subm(3), &vox_coords, Count::Host(n), [1, ny, nx], None)?;
        let conv_encoder_features = zeros(&[cap, c])?;
        let epi = Epilogue::act(Act::Relu).with_residual(&input_features, ResidualAt::BeforeAct);
        let enc = self.conv_encoder.kernels(gpu, &map, &input_features, &conv_encoder_features, &epi)?;
        let pos_in = zeros(&[cap, 8])?;
        ks.push(svdb_pos(gpu, &vox_coords, n, self.period, &pos_in)?);
        let pos_mid = zeros(&[cap, c])?;
        ks.push(self.pos_hidden.kernel(gpu, &pos_in, &pos_mid, &Epilogue::act(Act::Relu))?);
        let pos_embed = zeros(&[cap, c])?;
        ks.push(self.pos_out.kernel(gpu, &pos_mid, &pos_embed, &Epilogue::default())?);
        let summed = zeros(&[cap, c])?;
        ks.push(binary(gpu, BinaryOp::Add, Act::None, &conv_encoder_features, &pos_embed, 1, &summed)?);
        let hilbert_keys = gpu.zeros(&[cap], DType::U32)?;
        ks.push(hilbert(gpu, &vox_coords, self.rank, n, &hilbert_keys)?);
        // The sort permutes the keys in place: sort a copy, keep the voxel-order keys.
        let sort_keys = gpu.zeros(&[cap], DType::U32)?;
        ks.push(crate::ops::copy::copy(gpu, &hilbert_keys, &sort_keys)?);
        let iota: Vec<u32> = (0..cap as u32).collect();
        let perm = gpu.upload(&iota, &[cap])?;
        let sort = RadixSort::new(gpu, cap, 2 * self.rank.max(1))?;
        let sorted = sort.kernels(gpu, &sort_keys, &perm, Count::Host(n))?;
        let ordered = zeros(&[cap, c])?;
        let g_ordered = zeros(&[cap, c])?;
        let g = zeros(&[cap, c])?;
        let mut mid: Vec<Kernel> = Vec::new();
        if n > 0 {
            mid.push(gather(gpu, &summed, &perm, n, false, &ordered)?);
        }
        let mamba = BiMamba::new(gpu, &self.mamba, &ordered, &g_ordered, n, ScanConfig::default())?;
        let mut post: Vec<Kernel> = Vec::new();
        if n > 0 {
            post.push(scatter(gpu, &g_ordered, &perm, n, false, &g)?);
        }
        let decoded = zeros(&[cap, c])?;
        let epi = Epilogue::act(Act::Relu).with_post(&self.decoder_bn.0, &self.decoder_bn.1);
        let dec = self.conv_decoder.kernels(gpu, &map, &g, &decoded, &epi)?;
        // norm_output(F_in + decoded): an add, then the per-channel scale and shift.
        let (sum, scaled, features_out) = (zeros(&[cap, c])?, zeros(&[cap, c])?, zeros(&[cap, c])?);
        post.push(binary(gpu, BinaryOp::Add, Act::None, &input_features, &decoded, 1, &sum)?);
        post.push(binary(gpu, BinaryOp::Mul, Act::None, &sum, &self.output_bn.0, 1, &scaled)?);
        post.push(binary(gpu, BinaryOp::Add, Act::None, &scaled, &self.output_bn.1, 1, &features_out)?);
        let bev = zeros(&[c, ny, nx])?;
        let scatter_out = BevScatter::new(gpu, c, [ny, nx], cap)?;
        let dense = scatter_out.kernels(gpu, &features_out, &vox_coords, Count::Host(n), &bev)?;

        let mut list: Vec<&Kernel> = map.kernels();
        list.extend(enc.kernels());
        list.extend(&ks);
        list.extend(sorted.kernels());
        list.extend(&mid);
        list.extend(mamba.kernels());
        list.extend(&post[..post.len() - 3]);
        list.extend(dec.kernels());
        list.extend(&post[post.len() - 3..]);
        list.extend(dense.kernels());
        gpu.run(&list)?;
        Ok(SvdbRun {
            stats,
            voxels: n,
            img_bev_enc,
            fg_logits,
            fg_mask: dilate.fg_mask().clone(),
            coords: vox_coords,
            input_features,
            conv_encoder_features,
            pos_embed,
            hilbert_keys,
            perm,
            mamba_fwd: mamba.fwd_output().clone(),
            mamba_bwd: mamba.bwd_output().clone(),
            features: features_out,
            bev,
        })
    }
}
