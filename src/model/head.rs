//! The DAL head (`pts_bbox_head`, docs/model.md §6) on the GPU, composed of ops: `shared_conv`, the
//! dense fuse CustomResNet and `heatmap_head` (conv2d with folded BN), sigmoid, the 3x3 local-max
//! suppression, top-k proposals, the query features (gathers of the channels-last BEV maps, the class
//! encoding as a Conv1d of the one-hot class with the LiDAR query as residual), the regression branches
//! (all five as two GEMMs: their first Conv1d layers stacked, their second block-diagonal), the image
//! feature per proposal (`point_sample`; the cameras carry `sensor2keyego`, as the original code, not
//! §6.4's `sensor2ego`), `fuse_convs`, the class branch, and the box decoding with the
//! `post_center_range` filter (`ops::box_decode`, on the GPU). One readback per frame: the compacted
//! detections buffer ([`HeadRun::detections`]). Per-proposal tensors are channels-last `[P, C]`.
//! Every BN here has eps 1e-5.

use super::config::{Config, HEAD_BRANCHES};
use super::params::conv_bn;
use super::params::{batch_norm, shaped, Params};
use crate::calib::CameraCalib;
use crate::error::{shape_err, Result};
use crate::gpu::{DType, Gpu, Kernel, Tensor};
use crate::ops::box_decode::{self, det_words, BoxDecode, DecodeTensors, Detections, REG, ROW};
use crate::ops::conv2d::{Conv2d, Conv2dDesc};
use crate::ops::elementwise::{self, Act};
use crate::ops::gemm::Linear;
use crate::ops::matmul::{Epilogue, ResidualAt};
use crate::ops::point_sample::{PointSample, SampleLayout};
use crate::ops::top_k::TopK;
use crate::ops::{copy, local_max, Count, Passes};
use crate::types::box_decode::Geometry;

/// BN eps of every head layer (mmcv's default; the BEV blocks elsewhere use 1e-3).
pub const BN_EPS: f32 = 1e-5;
const OP: &str = "head";
const P: &str = "pts_bbox_head";

/// A CustomResNet BasicBlock: `relu(bn2(conv2(relu(bn1(conv1 x)))) + identity)`, identity = x or
/// the plain conv3x3 with bias `downsample(x)`.
struct DenseBlock {
    cout: usize,
    conv1: Conv2d,
    conv2: Conv2d,
    downsample: Option<Conv2d>,
}

impl DenseBlock {
    fn load(gpu: &Gpu, p: &dyn Params, prefix: &str) -> Result<DenseBlock> {
        let (shape, _) = p.tensor(&format!("{prefix}.conv1.weight"))?;
        let &[cout, cin, 3, 3] = shape else {
            return shape_err(OP, format!("`{prefix}.conv1.weight` is {shape:?}, expected [cout, cin, 3, 3]"));
        };
        let has_ds = p.contains(&format!("{prefix}.downsample.weight"));
        if !has_ds && cin != cout {
            return shape_err(OP, format!("`{prefix}`: {cin} -> {cout} needs a downsample"));
        }
        let conv = |name: &str, bn: Option<&str>, cin: usize| {
            let bn = bn.map(|b| format!("{prefix}.{b}"));
            conv_bn(
                gpu,
                p,
                &format!("{prefix}.{name}"),
                bn.as_deref().map(|b| (b, BN_EPS)),
                Conv2dDesc::square(cin, cout, 3, 1, 1),
            )
        };
        Ok(DenseBlock {
            cout,
            conv1: conv("conv1", Some("bn1"), cin)?,
            conv2: conv("conv2", Some("bn2"), cout)?,
            downsample: has_ds.then(|| conv("downsample", None, cin)).transpose()?,
        })
    }

    fn kernels(
        &self,
        gpu: &Gpu,
        x: &Tensor,
        out: &Tensor,
        list: &mut Vec<Kernel>,
        keep: &mut Vec<Tensor>,
    ) -> Result<()> {
        let [_, h, w] = *x.shape() else { return shape_err(OP, format!("dense block input {:?}", x.shape())) };
        let mid = gpu.zeros(&[self.cout, h, w], DType::F32)?;
        list.push(self.conv1.kernel(gpu, x, &mid, &Epilogue::act(Act::Relu))?);
        let identity = match &self.downsample {
            Some(ds) => {
                let id = gpu.zeros(&[self.cout, h, w], DType::F32)?;
                list.push(ds.kernel(gpu, x, &id, &Epilogue::default())?);
                keep.push(id.clone());
                id
            }
            None => x.clone(),
        };
        let epi = Epilogue::act(Act::Relu).with_residual(&identity, ResidualAt::BeforeAct);
        list.push(self.conv2.kernel(gpu, &mid, out, &epi)?);
        keep.push(mid);
        Ok(())
    }
}

/// `ConvModule(Conv1d k=1, no bias) + BN1d` folded into a Linear `[cout, cin]` (ReLU in the epilogue).
fn conv1d_bn(p: &dyn Params, prefix: &str, cin: usize) -> Result<(Vec<f32>, Vec<f32>, usize)> {
    let (shape, _) = p.tensor(&format!("{prefix}.conv.weight"))?;
    let &[cout, c, 1] = shape else {
        return shape_err(OP, format!("`{prefix}.conv.weight` is {shape:?}, expected [cout, {cin}, 1]"));
    };
    if c != cin {
        return shape_err(OP, format!("`{prefix}.conv.weight` has {c} inputs, expected {cin}"));
    }
    let mut w = shaped(p, &format!("{prefix}.conv.weight"), &[cout, cin, 1])?.to_vec();
    let b = batch_norm(p, &format!("{prefix}.bn"), cout, BN_EPS)?.fold_into(&mut w, None)?;
    Ok((w, b, cout))
}

/// A Conv1d (k=1) with bias, `[cout, cin, 1]`.
fn conv1d(p: &dyn Params, prefix: &str, cin: usize, cout: usize) -> Result<(Vec<f32>, Vec<f32>)> {
    let w = shaped(p, &format!("{prefix}.weight"), &[cout, cin, 1])?.to_vec();
    let b = shaped(p, &format!("{prefix}.bias"), &[cout])?.to_vec();
    Ok((w, b))
}

fn linear(gpu: &Gpu, p: &dyn Params, (w, b, cout): (Vec<f32>, Vec<f32>, usize), cin: usize) -> Result<Linear> {
    Linear::new_stored(gpu, &w, Some(&b), cout, cin, p.weight_storage())
}

/// The head's weights on the GPU and its fixed sizes.
pub struct Head {
    pub channels: usize,
    pub img_bev_channels: usize,
    pub fpn_channels: usize,
    pub num_classes: usize,
    pub num_proposals: usize,
    pub nx: usize,
    pub ny: usize,
    skip: Vec<usize>,
    shared: Conv2d,
    dense: Vec<DenseBlock>,
    hm0: Conv2d,
    hm1: Conv2d,
    class_encoding: Linear,
    reg1: Linear,
    reg2: Linear,
    fuse: Vec<Linear>,
    cls1: Linear,
    cls2: Linear,
    feature_downsample: f64,
    decode: BoxDecode,
    top_k: TopK,
}

impl Head {
    /// Loads `pts_bbox_head.*`.
    pub fn load(gpu: &Gpu, p: &dyn Params, cfg: &Config) -> Result<Head> {
        let hc = &cfg.head;
        let d = &cfg.derived;
        let (c, ci, cf, ncls) =
            (hc.hidden_channels, cfg.camera.bev_channels, cfg.camera.fpn_channels, cfg.classes.len());
        let (nx, ny, np) = (d.bev_x, d.bev_y, hc.num_proposals);
        if np > nx * ny || np > box_decode::MAX_PROPOSALS {
            return shape_err(OP, format!("{np} proposals for a {ny}x{nx} map (at most the cells and 1024)"));
        }
        let cin = d.head.in_channels;
        let shared = conv_bn(gpu, p, &format!("{P}.shared_conv"), None, Conv2dDesc::square(cin, c, 3, 1, 1))?;
        let q = format!("{P}.dense_heatmap_fuse_convs.layers.0");
        let mut dense = Vec::new();
        while p.contains(&format!("{q}.{}.conv1.weight", dense.len())) {
            dense.push(DenseBlock::load(gpu, p, &format!("{q}.{}", dense.len()))?);
        }
        if dense.len() != 1 + hc.dense_fuse_layers || dense[0].downsample.is_none() {
            return shape_err(
                OP,
                format!(
                    "{q}: {} blocks, expected 1 + {} (the first with a downsample)",
                    dense.len(),
                    hc.dense_fuse_layers
                ),
            );
        }
        let hb = format!("{P}.heatmap_head.0");
        let hm0 = conv_bn(
            gpu,
            p,
            &format!("{hb}.conv"),
            Some((&format!("{hb}.bn"), BN_EPS)),
            Conv2dDesc::square(c, c, 3, 1, 1),
        )?;
        let hm1 = conv_bn(gpu, p, &format!("{P}.heatmap_head.1"), None, Conv2dDesc::square(c, ncls, 3, 1, 1))?;
        let (w, b) = conv1d(p, &format!("{P}.class_encoding"), ncls, c)?;
        let class_encoding = linear(gpu, p, (w, b, c), ncls)?;
        // The five regression branches: first layers stacked, second layers block-diagonal.
        let hp = format!("{P}.prediction_heads.0");
        let (mut w1, mut b1, mut outs) = (Vec::new(), Vec::new(), Vec::new());
        for (name, k) in HEAD_BRANCHES {
            let (w, b, hcv) = conv1d_bn(p, &format!("{hp}.{name}.0"), c)?;
            w1.extend(w);
            b1.extend(b);
            outs.push((name, k, hcv));
        }
        let hidden: usize = outs.iter().map(|o| o.2).sum();
        let reg_out: usize = outs.iter().map(|o| o.1).sum();
        if reg_out != REG {
            return shape_err(OP, format!("regression outputs {reg_out}, expected {REG}"));
        }
        let (mut w2, mut b2) = (vec![0.0; REG * hidden], Vec::new());
        let (mut row, mut col) = (0, 0);
        for (name, k, hcv) in outs {
            let (w, b) = conv1d(p, &format!("{hp}.{name}.1"), hcv, k)?;
            for r in 0..k {
                w2[(row + r) * hidden + col..][..hcv].copy_from_slice(&w[r * hcv..][..hcv]);
            }
            b2.extend(b);
            row += k;
            col += hcv;
        }
        let reg1 = linear(gpu, p, (w1, b1, hidden), c)?;
        let reg2 = linear(gpu, p, (w2, b2, REG), hidden)?;
        let mut fuse = Vec::new();
        let mut width = d.head.fuse_in;
        for j in 0..hc.sparse_fuse_layers {
            let layer = conv1d_bn(p, &format!("{P}.fuse_convs.{j}"), width)?;
            let cout = layer.2;
            fuse.push(linear(gpu, p, layer, width)?);
            width = cout;
        }
        if width != c {
            return shape_err(OP, format!("fuse_convs end at {width} channels, expected {c}"));
        }
        let l = conv1d_bn(p, &format!("{hp}.heatmap.0"), c)?;
        let hcv = l.2;
        let cls1 = linear(gpu, p, l, c)?;
        let (w, b) = conv1d(p, &format!("{hp}.heatmap.1"), hcv, ncls)?;
        let cls2 = linear(gpu, p, (w, b, ncls), hcv)?;
        let (l, lc) = (&cfg.lidar.point_cloud_range, &cfg.lidar.voxel_size);
        let r = &hc.post_center_range;
        let geometry = Geometry {
            nx,
            ny,
            scale: hc.out_size_factor as f32,
            voxel: [lc[0] as f32, lc[1] as f32],
            min: [l[0] as f32, l[1] as f32],
            range: std::array::from_fn(|i| r[i] as f32),
        };
        Ok(Head {
            channels: c,
            img_bev_channels: ci,
            fpn_channels: cf,
            num_classes: ncls,
            num_proposals: np,
            nx,
            ny,
            skip: hc.nms_skip_classes.clone(),
            shared,
            dense,
            hm0,
            hm1,
            class_encoding,
            reg1,
            reg2,
            fuse,
            cls1,
            cls2,
            feature_downsample: cfg.camera.feature_downsample as f64,
            decode: BoxDecode::new(np, ncls, geometry)?,
            top_k: TopK::new(gpu, ncls * nx * ny, np)?,
        })
    }

    /// The head on `sbdb_out [C_in, Y, X]`, `img_bev [C_img, Y, X]` and `img_fpn [ncam, C_fpn, h, w]`;
    /// `cams` carry `sensor2keyego` (see [`crate::calib::sensor2keyego`]), as the original code does
    /// (not `sensor2ego`: the two agree at identity ego poses only, docs/model.md §6).
    pub fn kernels(
        &self,
        gpu: &Gpu,
        sbdb_out: &Tensor,
        img_bev: &Tensor,
        img_fpn: &Tensor,
        cams: &[CameraCalib],
    ) -> Result<HeadRun> {
        let sample = PointSample::new(cams, self.feature_downsample)?;
        let (c, ci, cf, ncls, n, yx) = (
            self.channels,
            self.img_bev_channels,
            self.fpn_channels,
            self.num_classes,
            self.num_proposals,
            self.nx * self.ny,
        );
        if img_bev.shape() != [ci, self.ny, self.nx] {
            return shape_err(
                OP,
                format!("img.bev must be [{ci}, {}, {}], got {:?}", self.ny, self.nx, img_bev.shape()),
            );
        }
        let z = |shape: &[usize]| gpu.zeros(shape, DType::F32);
        let zu = |shape: &[usize]| gpu.zeros(shape, DType::U32);
        let (mut list, mut keep) = (Vec::new(), Vec::new());
        // Dense part, NCHW.
        let cat = z(&[c + ci, self.ny, self.nx])?;
        let shared_feat = cat.view(0, &[c, self.ny, self.nx])?;
        list.push(self.shared.kernel(gpu, sbdb_out, &shared_feat, &Epilogue::default())?);
        list.push(copy::copy_into(gpu, img_bev, &cat, 0, c)?);
        let mut x = cat.clone();
        for block in &self.dense {
            let out = z(&[block.cout, self.ny, self.nx])?;
            block.kernels(gpu, &x, &out, &mut list, &mut keep)?;
            keep.push(x);
            x = out;
        }
        let dense_fuse_feat = x;
        let hm_mid = z(&[c, self.ny, self.nx])?;
        list.push(self.hm0.kernel(gpu, &dense_fuse_feat, &hm_mid, &Epilogue::act(Act::Relu))?);
        let dense_heatmap = z(&[ncls, self.ny, self.nx])?;
        list.push(self.hm1.kernel(gpu, &hm_mid, &dense_heatmap, &Epilogue::default())?);
        keep.push(hm_mid);
        let heat = z(&[ncls, self.ny, self.nx])?;
        list.push(elementwise::map(gpu, Act::Sigmoid, &dense_heatmap, &heat)?);
        let nms = z(&[ncls, self.ny, self.nx])?;
        list.push(local_max::local_max(gpu, &heat, &self.skip, &nms)?);
        // Proposals.
        let (top_index, top_score) = (zu(&[n])?, z(&[n])?);
        let flat = nms.view(0, &[ncls * yx])?;
        let topk = self.top_k.kernels(gpu, &flat, Count::Host(ncls * yx), &top_index, &top_score)?;
        let prop = zu(&[2, n])?;
        let onehot = z(&[n, ncls])?;
        let mut after = vec![self.decode.split(gpu, &top_index, &prop, &onehot)?];
        let (class, cell) = (prop.view(0, &[n])?, prop.view(n, &[n])?);
        // Query features, channels-last.
        let lidar_cells = z(&[n, c])?;
        after.push(self.decode.gather(gpu, &prop, &shared_feat, &lidar_cells)?);
        let query_lidar = z(&[n, c])?;
        let epi = Epilogue::default().with_residual(&lidar_cells, ResidualAt::BeforeAct);
        after.push(self.class_encoding.kernel(gpu, &onehot, &query_lidar, &epi)?);
        let reg_mid = z(&[n, self.reg1.out_features])?;
        after.push(self.reg1.kernel(gpu, &query_lidar, &reg_mid, &Epilogue::act(Act::Relu))?);
        let reg = z(&[n, REG])?;
        after.push(self.reg2.kernel(gpu, &reg_mid, &reg, &Epilogue::default())?);
        let points = z(&[n, 3])?;
        after.push(self.decode.points(gpu, &prop, &reg, &points)?);
        let query_img = z(&[n, cf])?;
        let query_cam = zu(&[n])?;
        after.push(sample.kernel(gpu, &points, img_fpn, SampleLayout::PointsChannels, &query_img, &query_cam)?);
        let query_img_bev = z(&[n, ci])?;
        after.push(self.decode.gather(gpu, &prop, img_bev, &query_img_bev)?);
        let mut fused = z(&[n, c + cf + ci])?;
        after.extend(copy::concat(gpu, &[&query_lidar, &query_img, &query_img_bev], &fused, 1)?);
        for layer in &self.fuse {
            let out = z(&[n, layer.out_features])?;
            after.push(layer.kernel(gpu, &fused, &out, &Epilogue::act(Act::Relu))?);
            keep.push(fused);
            fused = out;
        }
        let cls_mid = z(&[n, self.cls1.out_features])?;
        after.push(self.cls1.kernel(gpu, &fused, &cls_mid, &Epilogue::act(Act::Relu))?);
        let logits = z(&[n, ncls])?;
        after.push(self.cls2.kernel(gpu, &cls_mid, &logits, &Epilogue::default())?);
        let rows = zu(&[n, ROW])?;
        let qhs = z(&[n, ncls])?;
        let t = DecodeTensors { prop: &prop, reg: &reg, logits: &logits, heat: &heat, rows: &rows, qhs: &qhs };
        after.push(self.decode.decode(gpu, t)?);
        let detections = zu(&[det_words(n)])?;
        after.push(self.decode.compact(gpu, &rows, &detections)?);
        keep.extend([cat, onehot, lidar_cells, reg_mid, points, cls_mid]);
        let passes = Passes::chain(vec![Passes::new(list, vec![]), topk, Passes::new(after, keep)]);
        Ok(HeadRun {
            passes,
            shared_feat,
            dense_fuse_feat,
            dense_heatmap,
            heat,
            nms,
            top_index,
            top_score,
            class,
            cell,
            query_lidar,
            query_img,
            query_cam,
            query_img_bev,
            query_fuse_feat: fused,
            reg,
            logits,
            rows,
            qhs,
            detections,
        })
    }
}

/// The head's kernels for one frame and the tensors they write.
pub struct HeadRun {
    passes: Passes,
    pub shared_feat: Tensor,
    pub dense_fuse_feat: Tensor,
    /// Logits `[ncls, Y, X]` and their sigmoid.
    pub dense_heatmap: Tensor,
    pub heat: Tensor,
    /// The suppressed heatmap `[ncls, Y, X]` (the top-k input).
    pub nms: Tensor,
    /// Top-k flat indices `class * YX + cell` and their suppressed scores.
    pub top_index: Tensor,
    pub top_score: Tensor,
    pub class: Tensor,
    pub cell: Tensor,
    /// `[P, C]`, `[P, C_fpn]`, `[P]` u32, `[P, C_img]`, `[P, C]`.
    pub query_lidar: Tensor,
    pub query_img: Tensor,
    pub query_cam: Tensor,
    pub query_img_bev: Tensor,
    pub query_fuse_feat: Tensor,
    /// `[P, 10]`: center offset (before the cell position), height, log dims, rot, vel.
    pub reg: Tensor,
    /// `[P, ncls]` class logits.
    pub logits: Tensor,
    /// `[P, 12]` words: box 9, score, label, keep (every proposal, before the filter).
    pub rows: Tensor,
    /// `[P, ncls]` = `H[:, cell]`.
    pub qhs: Tensor,
    /// `[1 + 11 P]` words: the kept count, then box 9, score, label per kept proposal.
    pub detections: Tensor,
}

impl HeadRun {
    pub fn kernels(&self) -> Vec<&Kernel> {
        self.passes.kernels()
    }

    /// The frame's one readback: the kept boxes, scores and labels.
    pub fn read_detections(&self, gpu: &Gpu) -> Result<Detections> {
        Detections::from_words(&gpu.download::<u32>(&self.detections)?)
    }
}
