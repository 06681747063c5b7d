//! One SBDB layer of the Cascade_SBDB (docs/model.md §5.2; official
//! `mmdet3d/models/backbones/bev_backbone_ded.py`), NCHW, and the cascade's image encoder
//! (`img_layers.0`, a Lighting_ConvNet: encoder levels of BasicBlocks, every level output returned).
//!
//! SBDB layer: level 0 `lidar_first_encoder.{j}` (a projection BasicBlock with downsample first
//! when the input width differs, then plain blocks); level `l = j+1` `lidar_second_encoder.{j}`:
//! a stride-`s` BasicBlock with downsample, then BasicBlockDCNs guided by `img_feats[l]`; decoder
//! from the coarsest level, `x = decoder_norm(ReLU(BN(ConvTranspose2d k=s stride s (x))) + skip)`
//! (BN eps 1e-3): one kernel each, the first BN folded into the deconvolution, the add a residual
//! after the activation and `decoder_norm` the post scale/shift.
//!
//! Each DCN block reads `cat(x, img)`: its producer (the stride-2 block, or the previous DCN block)
//! writes straight into the first channels of that concat buffer and one copy puts the image
//! features behind them.

use super::basic_block::{BasicBlock, BN_EPS};
use super::mm_dcn::{BasicBlockDcn, BasicBlockDcnRun};
use super::params::{batch_norm, Params};
use crate::error::{shape_err, Result};
use crate::gpu::{DType, Gpu, Kernel, Tensor};
use crate::ops::conv_transpose2d::ConvTranspose2d;
use crate::ops::copy::copy_into;
use crate::ops::elementwise::Act;
use crate::ops::matmul::{Epilogue, ResidualAt};
use crate::ops::Passes;

const OP: &str = "sbdb";

/// The BasicBlocks `prefix.0`, `prefix.1`, ... (as many as have a `conv1`): the first with a
/// downsample branch gets `stride`, the others stride 1.
fn load_blocks(gpu: &Gpu, p: &dyn Params, prefix: &str, stride: usize) -> Result<Vec<BasicBlock>> {
    let mut blocks = Vec::new();
    while p.contains(&format!("{prefix}.{}.conv1.weight", blocks.len())) {
        let key = format!("{prefix}.{}", blocks.len());
        let ds = blocks.is_empty() && p.contains(&format!("{key}.downsample_layer.0.weight"));
        blocks.push(BasicBlock::load(gpu, p, &key, if ds { stride } else { 1 })?);
    }
    Ok(blocks)
}

/// Appends the passes of `blocks` run in order from `x`; the last block writes `out`.
fn chain(gpu: &Gpu, blocks: &[BasicBlock], x: &Tensor, out: &Tensor, list: &mut Vec<Passes>) -> Result<()> {
    let mut cur = x.clone();
    for (i, b) in blocks.iter().enumerate() {
        let (h, w) = (cur.shape()[1], cur.shape()[2]);
        let (ho, wo) = b.out_size(h, w)?;
        let next = if i + 1 == blocks.len() { out.clone() } else { gpu.zeros(&[b.cout, ho, wo], DType::F32)? };
        list.push(b.kernels(gpu, &cur, &next)?);
        cur = next;
    }
    Ok(())
}

/// The spatial size after `blocks` from `[h, w]`.
fn chain_size(blocks: &[BasicBlock], [h, w]: [usize; 2]) -> Result<[usize; 2]> {
    blocks.iter().try_fold([h, w], |[h, w], b| b.out_size(h, w).map(|(h, w)| [h, w]))
}

/// One decoder level of a DED-style backbone: the deconvolution (its BN folded) and `decoder_norm` as
/// scale, shift.
pub(crate) type DecoderLevel = (ConvTranspose2d, Tensor, Tensor);

/// The decoder `deconv.{i}` (`.0` ConvTranspose2d k=s stride s, `.1` BN) with `norm.{i}`, for `levels`
/// levels of `channels` each, coarsest first (DEDBackbone / SBDB: `decoder.0` reads the coarsest level).
pub(crate) fn load_decoder(
    gpu: &Gpu,
    p: &dyn Params,
    deconv: &str,
    norm: &str,
    levels: usize,
    channels: usize,
) -> Result<Vec<DecoderLevel>> {
    let mut decoder = Vec::new();
    for i in 0..levels {
        let (key, norm) = (format!("{deconv}.{i}"), format!("{norm}.{i}"));
        let (shape, w) = p.tensor(&format!("{key}.0.weight"))?;
        let &[cin, cout, s, s2] = shape else {
            return shape_err(OP, format!("`{key}.0.weight` is {shape:?}"));
        };
        if s != s2 || cin != channels || cout != channels {
            return shape_err(OP, format!("`{key}.0.weight` is {shape:?} for {channels} channels"));
        }
        // Fold the BN per output channel (the weight is [cin, cout, s, s]).
        let (scale, shift) = batch_norm(p, &format!("{key}.1"), cout, BN_EPS)?.fold_scale_shift();
        let mut w = w.to_vec();
        for (i, v) in w.iter_mut().enumerate() {
            *v *= scale[(i / (s * s)) % cout];
        }
        let (ns, nt) = batch_norm(p, &norm, cout, BN_EPS)?.fold_scale_shift();
        decoder.push((
            ConvTranspose2d::new_stored(gpu, cin, cout, s, &w, Some(&shift), p.weight_storage())?,
            gpu.upload(&ns, &[cout])?,
            gpu.upload(&nt, &[cout])?,
        ));
    }
    Ok(decoder)
}

/// The decoder's kernels from the level outputs `feats` (finest first, one more than the decoder's
/// levels): `x = norm(ReLU(deconv(x)) + skip)` from the coarsest; the last writes `out`. The
/// intermediates go to `keep`.
pub(crate) fn decoder_kernels(
    gpu: &Gpu,
    decoder: &[DecoderLevel],
    feats: &[Tensor],
    out: &Tensor,
    keep: &mut Vec<Tensor>,
) -> Result<Vec<Kernel>> {
    if feats.len() != decoder.len() + 1 {
        return shape_err(OP, format!("{} level outputs for {} decoder levels", feats.len(), decoder.len()));
    }
    let mut kernels = Vec::new();
    let mut y = feats.last().expect("a level").clone();
    for (i, (deconv, ns, nt)) in decoder.iter().enumerate() {
        let skip = &feats[feats.len() - 2 - i];
        let dst = if i + 1 == decoder.len() { out.clone() } else { gpu.zeros(skip.shape(), DType::F32)? };
        let epi = Epilogue::act(Act::Relu).with_residual(skip, ResidualAt::AfterAct).with_post(ns, nt);
        kernels.push(deconv.kernel(gpu, &y, &dst, &epi)?);
        keep.push(y);
        y = dst;
    }
    Ok(kernels)
}

/// The cascade's image encoder (`pts_backbone.img_layers.0`).
pub struct ImgEncoder {
    levels: Vec<Vec<BasicBlock>>,
}

/// Prepared image-encoder kernels and the level outputs `img_feats.{l}` they write.
pub struct ImgEncoderRun {
    pub passes: Vec<Passes>,
    pub feats: Vec<Tensor>,
}

impl ImgEncoderRun {
    pub fn kernels(&self) -> Vec<&Kernel> {
        self.passes.iter().flat_map(|p| &p.list).collect()
    }
}

impl ImgEncoder {
    /// Loads `prefix.encoder.{l}.{j}`; `strides` per level (the config's `sbdb.strides`).
    pub fn load(gpu: &Gpu, p: &dyn Params, prefix: &str, strides: &[usize]) -> Result<ImgEncoder> {
        let levels = strides
            .iter()
            .enumerate()
            .map(|(l, &s)| load_blocks(gpu, p, &format!("{prefix}.encoder.{l}"), s))
            .collect::<Result<Vec<_>>>()?;
        if levels.iter().any(Vec::is_empty) {
            return shape_err(OP, format!("`{prefix}`: a level without blocks"));
        }
        Ok(ImgEncoder { levels })
    }

    /// `img_feats` of `x [Ci, H, W]`.
    pub fn kernels(&self, gpu: &Gpu, x: &Tensor) -> Result<ImgEncoderRun> {
        let mut passes = Vec::new();
        let mut feats: Vec<Tensor> = Vec::new();
        let mut cur = x.clone();
        for level in &self.levels {
            let [h, w] = chain_size(level, [cur.shape()[1], cur.shape()[2]])?;
            let out = gpu.zeros(&[level.last().map_or(0, |b| b.cout), h, w], DType::F32)?;
            chain(gpu, level, &cur, &out, &mut passes)?;
            feats.push(out.clone());
            cur = out;
        }
        Ok(ImgEncoderRun { passes, feats })
    }
}

/// One level past the first: its stride-s BasicBlock and its DCN blocks.
struct Level {
    down: BasicBlock,
    dcn: Vec<BasicBlockDcn>,
}

/// One SBDB layer's weights on the GPU.
pub struct SbdbLayer {
    pub channels: usize,
    first: Vec<BasicBlock>,
    levels: Vec<Level>,
    decoder: Vec<DecoderLevel>,
}

/// Prepared kernels of one SBDB layer and the DCN internals worth checking.
pub struct SbdbRun {
    steps: Vec<Step>,
    /// `[level - 1][block]`: each DCN block's run (its packed offsets and mask logits).
    pub dcn: Vec<Vec<BasicBlockDcnRun>>,
}

enum Step {
    Passes(Passes),
    Kernel(Kernel),
    Dcn(usize, usize),
}

impl SbdbRun {
    pub fn kernels(&self) -> Vec<&Kernel> {
        let mut v = Vec::new();
        for s in &self.steps {
            match s {
                Step::Passes(p) => v.extend(&p.list),
                Step::Kernel(k) => v.push(k),
                Step::Dcn(l, b) => v.extend(self.dcn[*l][*b].kernels()),
            }
        }
        v
    }
}

impl SbdbLayer {
    /// Loads `prefix` (`pts_backbone.layers.{i}`): `strides` per level (config `sbdb.strides`),
    /// `groups` the DCN groups.
    pub fn load(gpu: &Gpu, p: &dyn Params, prefix: &str, strides: &[usize], groups: usize) -> Result<SbdbLayer> {
        let first = load_blocks(gpu, p, &format!("{prefix}.lidar_first_encoder"), strides[0])?;
        let channels = first.last().map_or(0, |b| b.cout);
        let mut levels = Vec::new();
        for (j, &s) in strides.iter().enumerate().skip(1) {
            let key = format!("{prefix}.lidar_second_encoder.{}", j - 1);
            let down = BasicBlock::load(gpu, p, &format!("{key}.0"), s)?;
            let mut dcn = Vec::new();
            while p.contains(&format!("{key}.{}.gamma1", dcn.len() + 1)) {
                dcn.push(BasicBlockDcn::load(gpu, p, &format!("{key}.{}", dcn.len() + 1), groups)?);
            }
            levels.push(Level { down, dcn });
        }
        let decoder = load_decoder(
            gpu,
            p,
            &format!("{prefix}.lidar_decoder"),
            &format!("{prefix}.lidar_decoder_norm"),
            levels.len(),
            channels,
        )?;
        Ok(SbdbLayer { channels, first, levels, decoder })
    }

    /// `out [C, H, W] = layer(x [Cin, H, W], img_feats)`, `img_feats[l]` at level `l`'s size.
    pub fn kernels(&self, gpu: &Gpu, x: &Tensor, img_feats: &[Tensor], out: &Tensor) -> Result<SbdbRun> {
        let c = self.channels;
        if x.shape().len() != 3 || img_feats.len() <= self.levels.len() {
            return shape_err(OP, format!("input {:?} with {} image levels", x.shape(), img_feats.len()));
        }
        let mut steps = Vec::new();
        let mut dcn_runs = Vec::new();
        let mut keep = Vec::new();
        let [h0, w0] = chain_size(&self.first, [x.shape()[1], x.shape()[2]])?;
        let f0 = if self.levels.is_empty() { out.clone() } else { gpu.zeros(&[c, h0, w0], DType::F32)? };
        let mut passes = Vec::new();
        chain(gpu, &self.first, x, &f0, &mut passes)?;
        steps.extend(passes.into_iter().map(Step::Passes));
        let mut feats = vec![f0];
        for (li, level) in self.levels.iter().enumerate() {
            let prev = feats.last().expect("level 0").clone();
            let (h, w) = level.down.out_size(prev.shape()[1], prev.shape()[2])?;
            let img = &img_feats[li + 1];
            let feat = gpu.zeros(&[c, h, w], DType::F32)?;
            // Each DCN block's input: cat(x, img) with x written in place by its producer.
            let mut cats = Vec::new();
            for b in &level.dcn {
                let ci = b.dcn.img_channels;
                if img.shape() != [ci, h, w] {
                    return shape_err(
                        OP,
                        format!("img_feats[{}] is {:?}, expected [{ci}, {h}, {w}]", li + 1, img.shape()),
                    );
                }
                let cat = gpu.zeros(&[c + ci, h, w], DType::F32)?;
                let copy = copy_into(gpu, img, &cat, 0, c)?;
                steps.push(Step::Kernel(copy));
                cats.push(cat);
            }
            let dst = |i: usize| -> Result<Tensor> {
                match cats.get(i) {
                    Some(cat) => cat.view(0, &[c, h, w]),
                    None => Ok(feat.clone()),
                }
            };
            steps.push(Step::Passes(level.down.kernels(gpu, &prev, &dst(0)?)?));
            let mut runs = Vec::new();
            for (bi, b) in level.dcn.iter().enumerate() {
                runs.push(b.kernels(gpu, &cats[bi], &dst(bi + 1)?)?);
                steps.push(Step::Dcn(li, bi));
            }
            keep.extend(cats);
            dcn_runs.push(runs);
            feats.push(feat);
        }
        steps.extend(decoder_kernels(gpu, &self.decoder, &feats, out, &mut keep)?.into_iter().map(Step::Kernel));
        // Every intermediate lives as long as the run.
        keep.extend(feats);
        steps.push(Step::Passes(Passes::new(vec![], keep)));
        Ok(SbdbRun { steps, dcn: dcn_runs })
    }
}

/// The whole Cascade_SBDB (`pts_backbone`): the image encoder over the camera BEV, then every layer
/// on the running LiDAR BEV with the encoder's level outputs as guides.
pub struct Sbdb {
    pub img: ImgEncoder,
    pub layers: Vec<SbdbLayer>,
}

/// Prepared cascade kernels.
pub struct SbdbCascadeRun {
    pub img: ImgEncoderRun,
    pub layers: Vec<SbdbRun>,
    /// Every layer's output but the last (the last writes the caller's `out`).
    pub layer_outs: Vec<Tensor>,
}

impl SbdbCascadeRun {
    pub fn kernels(&self) -> Vec<&Kernel> {
        let mut v = self.img.kernels();
        for l in &self.layers {
            v.extend(l.kernels());
        }
        v
    }
}

impl Sbdb {
    /// Loads `pts_backbone` for `cfg` (strides, layer count and DCN groups from `cfg.sbdb`).
    pub fn load(gpu: &Gpu, p: &dyn Params, cfg: &crate::model::Config) -> Result<Sbdb> {
        let sb = &cfg.sbdb;
        let img = ImgEncoder::load(gpu, p, "pts_backbone.img_layers.0", &sb.strides)?;
        let layers = (0..sb.num_layers)
            .map(|i| SbdbLayer::load(gpu, p, &format!("pts_backbone.layers.{i}"), &sb.strides, sb.dcn_groups))
            .collect::<Result<Vec<_>>>()?;
        if layers.is_empty() {
            return shape_err(OP, "no SBDB layers".to_string());
        }
        Ok(Sbdb { img, layers })
    }

    /// `out [C, Y, X]` (`sbdb.out`) from `lidar_bev [Cl, Y, X]` (`svdb.bev`) and `img_bev [Ci, Y, X]` (`img.bev`).
    pub fn kernels(&self, gpu: &Gpu, lidar_bev: &Tensor, img_bev: &Tensor, out: &Tensor) -> Result<SbdbCascadeRun> {
        let img = self.img.kernels(gpu, img_bev)?;
        let mut layers = Vec::new();
        let mut layer_outs = Vec::new();
        let mut x = lidar_bev.clone();
        for (i, layer) in self.layers.iter().enumerate() {
            let dst = if i + 1 == self.layers.len() {
                out.clone()
            } else {
                gpu.zeros(&[layer.channels, x.shape()[1], x.shape()[2]], DType::F32)?
            };
            layers.push(layer.kernels(gpu, &x, &img.feats, &dst)?);
            if i + 1 < self.layers.len() {
                layer_outs.push(dst.clone());
            }
            x = dst;
        }
        Ok(SbdbCascadeRun { img, layers, layer_outs })
    }
}
