//! The camera branch (docs/model.md §1 normalisation and depth maps, §2): images and LiDAR points to
//! the image BEV `img.bev [bev_channels, Y, X]`, composed from the ops layer.
//!
//! Built once per model and calibration ([`CameraBranch::new`]: BNs folded, weights uploaded, every
//! intermediate allocated, BEV-pool intervals computed), run many times ([`CameraBranch::kernels`]).
//! The ResNet, FPN, LiDAR-depth net and depth net run camera by camera on scratch tensors shared by
//! all cameras (kernels in one submission run in order), so no buffer holds more than one camera's
//! activations: six nuScenes cameras' ResNet activations would exceed a 128 MiB storage binding.

use crate::calib::{named, sensor2keyego, CameraCalib, Mat4};
use crate::error::{shape_err, Result};
use crate::gpu::{DType, Gpu, Kernel, Tensor};
use crate::model::config::{Config, LIDAR_INPUT_NET_WIDTHS};
use crate::model::params::{conv_bn, folded_conv, Params};
use crate::ops::bev_pool::{BevGrid, BevPool, BevPoolDesc, BevPoolKernels};
use crate::ops::conv2d::{Conv2d, Conv2dDesc};
use crate::ops::copy::copy_into;
use crate::ops::depth_map::DepthMap;
use crate::ops::depth_noise::{depth_noise, DepthNoiseMode};
use crate::ops::elementwise::Act;
use crate::ops::matmul::{Epilogue, MatmulCore, ResidualAt};
use crate::ops::max_pool2d::{max_pool2d, Pool2d};
use crate::ops::softmax::softmax;
use crate::ops::upsample_nearest::upsample_nearest_accumulate;

const OP: &str = "camera branch";
/// eps of every BN of the camera branch (ResNet, depth net, lidar_input_net).
const BN_EPS: f32 = 1e-5;

/// The two calibrations of a rig (docs/model.md §1): each camera with its own `sensor2ego` (the
/// depth maps) and with `sensor2keyego` (the lift-splat).
#[derive(Clone, Debug, PartialEq)]
pub struct CameraRig {
    pub own: Vec<CameraCalib>,
    pub keyego: Vec<CameraCalib>,
}

impl CameraRig {
    /// `ego2global` per camera (key = camera 0); `None` means identity poses (both calibrations equal).
    pub fn new(cams: &[CameraCalib], ego2global: Option<&[Mat4]>) -> Result<CameraRig> {
        let keyego = match ego2global {
            None => cams.to_vec(),
            Some(poses) => {
                if poses.len() != cams.len() {
                    return shape_err(OP, format!("{} ego2global poses for {} cameras", poses.len(), cams.len()));
                }
                let mut out = Vec::with_capacity(cams.len());
                for (cam, pose) in cams.iter().zip(poses) {
                    // The key pose's is the only inverse taken.
                    let sensor2ego = sensor2keyego(&poses[0], pose, &cam.sensor2ego)
                        .map_err(|e| named(e, &format!("{OP}: ego2global of camera 0 (the key pose)")))?;
                    out.push(CameraCalib { sensor2ego, ..*cam });
                }
                out
            }
        };
        Ok(CameraRig { own: cams.to_vec(), keyego })
    }
}

/// A convolution loaded by key with its BN (eps 1e-5, if any) folded in.
fn load_conv(gpu: &Gpu, w: &dyn Params, conv: &str, bn: Option<&str>, desc: Conv2dDesc) -> Result<Conv2d> {
    conv_bn(gpu, w, conv, bn.map(|b| (b, BN_EPS)), desc)
}

/// One torchvision bottleneck (stride on the 3x3) with its per-camera scratch.
struct Bottleneck {
    conv1: Conv2d,
    conv2: Conv2d,
    conv3: Conv2d,
    downsample: Option<(Conv2d, Tensor)>,
    mid1: Tensor,
    mid2: Tensor,
    out: Tensor,
}

impl Bottleneck {
    fn kernels(&self, gpu: &Gpu, x: &Tensor, ks: &mut Vec<Kernel>) -> Result<()> {
        let relu = Epilogue::act(Act::Relu);
        ks.push(self.conv1.kernel(gpu, x, &self.mid1, &relu)?);
        ks.push(self.conv2.kernel(gpu, &self.mid1, &self.mid2, &relu)?);
        let identity = match &self.downsample {
            Some((conv, out)) => {
                ks.push(conv.kernel(gpu, x, out, &Epilogue::default())?);
                out
            }
            None => x,
        };
        let epi = Epilogue::act(Act::Relu).with_residual(identity, ResidualAt::BeforeAct);
        ks.push(self.conv3.kernel(gpu, &self.mid2, &self.out, &epi)?);
        Ok(())
    }
}

/// The kernels of one frame in execution order, grouped by stage (`camera` = which camera's pass).
pub struct CameraStage {
    pub name: String,
    pub camera: Option<usize>,
    pub kernels: Vec<Kernel>,
}

/// Everything one frame runs (one submission with [`CameraKernels::all`]).
pub struct CameraKernels {
    pub stages: Vec<CameraStage>,
    /// The lift-splat's channels-last context, kept alive with its kernels.
    pub bev: BevPoolKernels,
}

impl CameraKernels {
    pub fn all(&self) -> Vec<&Kernel> {
        let mut v: Vec<&Kernel> = self.stages.iter().flat_map(|s| s.kernels.iter()).collect();
        v.extend(self.bev.all());
        v
    }
}

/// The camera branch of one model for one calibration.
pub struct CameraBranch {
    ncam: usize,
    /// Input: warped RGB `[ncam, 3, H_in, W_in]`, values 0..255 (write it with `gpu.write`).
    pub images: Tensor,
    /// `[ncam, 3, H_in, W_in]`: BGR-reversed, `(rgb[2-c] - mean[c]) * (1/std[c])`.
    pub normalized: Tensor,
    /// `[ncam, H_in, W_in]`: the LiDAR depth maps.
    pub lidar_depth: Tensor,
    /// `[ncam, fpn_channels, h, w]`.
    pub fpn: Tensor,
    /// `[ncam, D, h, w]`.
    pub depth_prob: Tensor,
    /// `[ncam, bev_channels, h, w]`.
    pub context: Tensor,
    /// `[bev_channels, Y, X]`.
    pub bev: Tensor,
    normalize: Conv2d,
    norm_scale: Tensor,
    norm_shift: Tensor,
    depth_map: DepthMap,
    stem: Conv2d,
    stem_out: Tensor,
    pool_out: Tensor,
    stages: Vec<Vec<Bottleneck>>,
    out_stages: Vec<usize>,
    laterals: Vec<(Conv2d, Tensor)>,
    fpn_conv: Conv2d,
    lidar_net: Vec<(Conv2d, Tensor)>,
    concat: Tensor,
    depth_net: [(Conv2d, Tensor); 2],
    depth_head: Conv2d,
    context_head: Conv2d,
    depth_logits: Tensor,
    pool: BevPool,
    /// What [`CameraBranch::set_rig`] rebuilds the calibration-dependent parts from.
    depth_range: [f64; 2],
    pool_desc: BevPoolDesc,
    /// The robustness protocol's depth noise on `depth_prob` (mode, share of pixels), when on.
    depth_noise: Option<(DepthNoiseMode, f64)>,
    /// The frame seed the depth noise reads, 2 u32 words (written per frame).
    noise_seed: Tensor,
}

impl CameraBranch {
    /// Loads the branch's weights from `weights` (official keys), folds the BNs, allocates every
    /// intermediate and prepares the lift-splat for `rig`.
    pub fn new(gpu: &Gpu, cfg: &Config, weights: &dyn Params, rig: &CameraRig) -> Result<CameraBranch> {
        let cam = &cfg.camera;
        let d = &cfg.derived;
        let ncam = rig.own.len();
        if ncam == 0 || rig.keyego.len() != ncam {
            return shape_err(OP, format!("{ncam} cameras ({} key-ego calibrations)", rig.keyego.len()));
        }
        let [hin, win] = cam.input_size_hw;
        let (h, w) = (d.feat_h, d.feat_w);
        let f32z = |shape: &[usize]| gpu.zeros(shape, DType::F32);

        // Normalisation as a 1x1 "conv": weight picks channel 2-c exactly (one 1.0 and two 0.0 terms),
        // the bias subtracts mean[c] (one f32 subtraction) and the post scale multiplies by the f32
        // reciprocal: the same two roundings as the original's `(x - mean) * (1/std)`.
        let mut nw = vec![0.0f32; 9];
        for c in 0..3 {
            nw[c * 3 + (2 - c)] = 1.0;
        }
        let mean: Vec<f32> = cam.mean_rgb.iter().map(|&m| -(m as f32)).collect();
        let normalize = Conv2d::new(gpu, Conv2dDesc::square(3, 3, 1, 1, 0), &nw, Some(&mean))?;
        let recip: Vec<f32> = cam.std_rgb.iter().map(|&s| 1.0f32 / s as f32).collect();
        let norm_scale = gpu.upload(&recip, &[3])?;
        let norm_shift = gpu.upload(&[0.0f32; 3], &[3])?;

        let depth_map = DepthMap::new(&rig.own, [hin, win], [cam.depth_bins[0], cam.depth_bins[1]])?;

        // ResNet.
        let bb = &cam.backbone;
        let stem_desc = Conv2dDesc::square(3, bb.stem_channels, 7, 2, 3);
        let stem = load_conv(gpu, weights, "img_backbone.conv1", Some("img_backbone.bn1"), stem_desc)?;
        let (sh, sw) = stem_desc.out_size(hin, win)?;
        let stem_out = f32z(&[bb.stem_channels, sh, sw])?;
        let [ph, pw] = Pool2d::RESNET_STEM.output_size([sh, sw])?;
        let pool_out = f32z(&[bb.stem_channels, ph, pw])?;
        let last_stage = *bb.out_stages.iter().max().unwrap_or(&0);
        let mut stages = Vec::new();
        let (mut cur_c, mut cur_h, mut cur_w) = (bb.stem_channels, ph, pw);
        for (i, st) in d.resnet.iter().enumerate().take(last_stage + 1) {
            let mut blocks = Vec::new();
            for j in 0..st.blocks {
                let q = format!("img_backbone.layer{}.{j}", i + 1);
                let s = if j == 0 { st.stride } else { 1 };
                let cin = cur_c;
                let d1 = Conv2dDesc::square(cin, st.planes, 1, 1, 0);
                let d2 = Conv2dDesc::square(st.planes, st.planes, 3, s, 1);
                let d3 = Conv2dDesc::square(st.planes, st.out_channels, 1, 1, 0);
                let (oh, ow) = d2.out_size(cur_h, cur_w)?;
                let downsample = if j == 0 && st.downsample {
                    let dd = Conv2dDesc::square(cin, st.out_channels, 1, s, 0);
                    let conv =
                        load_conv(gpu, weights, &format!("{q}.downsample.0"), Some(&format!("{q}.downsample.1")), dd)?;
                    Some((conv, f32z(&[st.out_channels, oh, ow])?))
                } else {
                    if cin != st.out_channels || s != 1 {
                        return shape_err(OP, format!("{q} changes shape but has no downsample"));
                    }
                    None
                };
                blocks.push(Bottleneck {
                    conv1: load_conv(gpu, weights, &format!("{q}.conv1"), Some(&format!("{q}.bn1")), d1)?,
                    conv2: load_conv(gpu, weights, &format!("{q}.conv2"), Some(&format!("{q}.bn2")), d2)?,
                    conv3: load_conv(gpu, weights, &format!("{q}.conv3"), Some(&format!("{q}.bn3")), d3)?,
                    downsample,
                    mid1: f32z(&[st.planes, cur_h, cur_w])?,
                    mid2: f32z(&[st.planes, oh, ow])?,
                    out: f32z(&[st.out_channels, oh, ow])?,
                });
                (cur_c, cur_h, cur_w) = (st.out_channels, oh, ow);
            }
            stages.push(blocks);
        }

        // CustomFPN.
        let fc = cam.fpn_channels;
        let mut laterals = Vec::new();
        for (k, &s) in bb.out_stages.iter().enumerate() {
            let src = &stages[s].last().expect("a stage has blocks (config validated)").out;
            let [c, lh, lw] = [src.shape()[0], src.shape()[1], src.shape()[2]];
            let desc = Conv2dDesc::square(c, fc, 1, 1, 0);
            let conv = load_conv(gpu, weights, &format!("img_neck.lateral_convs.{k}.conv"), None, desc)?;
            laterals.push((conv, f32z(&[fc, lh, lw])?));
        }
        if laterals[0].1.shape()[1..] != [h, w] {
            return shape_err(OP, format!("FPN level 0 is {:?}, features are {h}x{w}", laterals[0].1.shape()));
        }
        let fpn_conv = load_conv(gpu, weights, "img_neck.fpn_convs.0.conv", None, Conv2dDesc::square(fc, fc, 3, 1, 1))?;

        // lidar_input_net: 1x1, 5x5/4, 5x5/2, each with bias + BN + ReLU; the last writes into the concat.
        let v = "img_view_transformer";
        let [w0, w1, w2] = LIDAR_INPUT_NET_WIDTHS;
        let ld = [
            Conv2dDesc::square(1, w0, 1, 1, 0),
            Conv2dDesc::square(w0, w1, 5, 4, 2),
            Conv2dDesc::square(w1, w2, 5, 2, 2),
        ];
        let mut lhw = (hin, win);
        let mut lidar = Vec::new();
        for (n, desc) in ld.iter().enumerate() {
            let conv = load_conv(
                gpu,
                weights,
                &format!("{v}.lidar_input_net.{}", 3 * n),
                Some(&format!("{v}.lidar_input_net.{}", 3 * n + 1)),
                *desc,
            )?;
            lhw = desc.out_size(lhw.0, lhw.1)?;
            lidar.push((conv, f32z(&[desc.cout, lhw.0, lhw.1])?));
        }
        if lhw != (h, w) {
            return shape_err(OP, format!("lidar_input_net gives {lhw:?}, features are {h}x{w}"));
        }
        let concat = f32z(&[fc + w2, h, w])?;

        // depth_net.
        let dn_in = d.depth_net_in;
        let dn = [Conv2dDesc::square(dn_in, fc, 3, 1, 1), Conv2dDesc::square(fc, fc, 3, 1, 1)];
        let depth_net = [
            (
                load_conv(gpu, weights, &format!("{v}.depth_net.0"), Some(&format!("{v}.depth_net.1")), dn[0])?,
                f32z(&[fc, h, w])?,
            ),
            (
                load_conv(gpu, weights, &format!("{v}.depth_net.3"), Some(&format!("{v}.depth_net.4")), dn[1])?,
                f32z(&[fc, h, w])?,
            ),
        ];
        let nd = d.depth_bins;
        let bc = cam.bev_channels;
        if d.depth_net_out != nd + bc {
            return shape_err(OP, format!("depth_net.6 gives {} channels, not D {nd} + {bc}", d.depth_net_out));
        }
        // The 1x1 output conv split by output rows: depth logits and context go to their own tensors.
        let (hw, hb) =
            folded_conv(weights, &format!("{v}.depth_net.6"), None, Conv2dDesc::square(fc, nd + bc, 1, 1, 0))?;
        let hb = hb.unwrap_or_else(|| vec![0.0; nd + bc]);
        let head = |cout: usize, w: &[f32], b: &[f32]| {
            let (core, storage) = (MatmulCore::for_gpu(gpu), weights.weight_storage());
            Conv2d::new_stored(gpu, Conv2dDesc::square(fc, cout, 1, 1, 0), w, Some(b), core, storage)
        };
        let depth_head = head(nd, &hw[..nd * fc], &hb[..nd])?;
        let context_head = head(bc, &hw[nd * fc..], &hb[nd..])?;

        let g = &cam.bev_grid;
        let desc = BevPoolDesc {
            input_hw: [hin, win],
            feature_hw: [h, w],
            depth_bins: cam.depth_bins,
            grid: BevGrid { x: g.x, y: g.y, z: g.z },
            channels: bc,
        };
        if desc.depth_count() != nd {
            return shape_err(OP, format!("the lift-splat has {} depth bins, the config {nd}", desc.depth_count()));
        }
        let pool = BevPool::new(gpu, &rig.keyego, &desc)?;

        Ok(CameraBranch {
            ncam,
            images: f32z(&[ncam, 3, hin, win])?,
            normalized: f32z(&[ncam, 3, hin, win])?,
            lidar_depth: f32z(&depth_map.out_shape())?,
            fpn: f32z(&[ncam, fc, h, w])?,
            depth_prob: f32z(&[ncam, nd, h, w])?,
            context: f32z(&[ncam, bc, h, w])?,
            bev: f32z(&pool.out_shape())?,
            normalize,
            norm_scale,
            norm_shift,
            depth_map,
            stem,
            stem_out,
            pool_out,
            stages,
            out_stages: bb.out_stages.clone(),
            laterals,
            fpn_conv,
            lidar_net: lidar,
            concat,
            depth_net,
            depth_head,
            context_head,
            depth_logits: f32z(&[ncam, nd, h, w])?,
            pool,
            depth_range: [cam.depth_bins[0], cam.depth_bins[1]],
            pool_desc: desc,
            depth_noise: None,
            noise_seed: gpu.zeros(&[2], DType::U32)?,
        })
    }

    /// Replaces the calibration: the depth-map projections and the lift-splat's intervals (a host-side
    /// frustum sort, the expensive part) are rebuilt for `rig`; weights and tensors stay. On error the
    /// branch keeps its previous rig. The kernels from [`CameraBranch::kernels`] must be prepared anew.
    pub fn set_rig(&mut self, gpu: &Gpu, rig: &CameraRig) -> Result<()> {
        if rig.own.len() != self.ncam || rig.keyego.len() != self.ncam {
            return shape_err(OP, format!("a rig of {} cameras for a branch of {}", rig.own.len(), self.ncam));
        }
        let depth_map = DepthMap::new(&rig.own, self.pool_desc.input_hw, self.depth_range)?;
        let pool = BevPool::new(gpu, &rig.keyego, &self.pool_desc)?;
        if pool.out_shape()[..] != self.bev.shape()[..] {
            return shape_err(OP, format!("the new lift-splat gives {:?}", pool.out_shape()));
        }
        (self.depth_map, self.pool) = (depth_map, pool);
        Ok(())
    }

    pub fn cameras(&self) -> usize {
        self.ncam
    }

    /// Turns the depth noise on (`Some((mode, share of pixels))`) or off; the kernels from
    /// [`CameraBranch::kernels`] must be prepared anew.
    pub fn set_depth_noise(&mut self, noise: Option<(DepthNoiseMode, f64)>) {
        self.depth_noise = noise;
    }

    /// Writes the frame seed the depth-noise kernel reads (a queue write before the frame's submission).
    pub fn write_noise_seed(&self, gpu: &Gpu, seed: [u32; 2]) -> Result<()> {
        gpu.write(&self.noise_seed, &seed)
    }

    /// The prepared lift-splat (interval statistics).
    pub fn bev_pool(&self) -> &BevPool {
        &self.pool
    }

    /// Camera `i`'s `[C, H, W]` window of an `[ncam, C, H, W]` (or `[ncam, H, W]` as `[1, H, W]`) tensor.
    fn cam_view(t: &Tensor, i: usize) -> Result<Tensor> {
        let s = t.shape();
        let per: usize = s[1..].iter().product();
        let shape: Vec<usize> = if s.len() == 3 { vec![1, s[1], s[2]] } else { s[1..].to_vec() };
        t.view(i * per, &shape)
    }

    /// The kernels of one frame reading [`CameraBranch::images`] and `points [N, F]` (ego frame; with
    /// `count`, a u32 tensor, the number of valid points is read on the GPU), in execution order.
    /// Prepare once, run every frame: `gpu.run(&k.all())`.
    pub fn kernels(&self, gpu: &Gpu, points: &Tensor, count: Option<&Tensor>) -> Result<CameraKernels> {
        let mut stages = Vec::new();
        let mut stage = |name: &str, camera: Option<usize>, kernels: Vec<Kernel>| {
            stages.push(CameraStage { name: name.to_string(), camera, kernels });
        };
        let post = Epilogue::default().with_post(&self.norm_scale, &self.norm_shift);
        let mut ks = Vec::new();
        for i in 0..self.ncam {
            let (x, y) = (Self::cam_view(&self.images, i)?, Self::cam_view(&self.normalized, i)?);
            ks.push(self.normalize.kernel(gpu, &x, &y, &post)?);
        }
        stage("normalize", None, ks);
        let dm = self.depth_map.kernels(gpu, points, count, &self.lidar_depth)?;
        stage("depth_map", None, vec![dm.clear, dm.scatter]);
        let relu = Epilogue::act(Act::Relu);
        let fc = self.fpn.shape()[1];
        for i in 0..self.ncam {
            let x = Self::cam_view(&self.normalized, i)?;
            let stem = vec![
                self.stem.kernel(gpu, &x, &self.stem_out, &relu)?,
                max_pool2d(gpu, &self.stem_out, Pool2d::RESNET_STEM, &self.pool_out)?,
            ];
            stage("backbone.stem", Some(i), stem);
            let mut input = &self.pool_out;
            for (s, blocks) in self.stages.iter().enumerate() {
                let mut ks = Vec::new();
                for b in blocks {
                    b.kernels(gpu, input, &mut ks)?;
                    input = &b.out;
                }
                stage(&format!("backbone.layer{}", s + 1), Some(i), ks);
            }
            let mut ks = Vec::new();
            for ((conv, lat), &s) in self.laterals.iter().zip(&self.out_stages) {
                let src = &self.stages[s].last().expect("a stage has blocks").out;
                ks.push(conv.kernel(gpu, src, lat, &Epilogue::default())?);
            }
            for k in (1..self.laterals.len()).rev() {
                ks.push(upsample_nearest_accumulate(gpu, &self.laterals[k].1, &self.laterals[k - 1].1)?);
            }
            let fpn_i = Self::cam_view(&self.fpn, i)?;
            ks.push(self.fpn_conv.kernel(gpu, &self.laterals[0].1, &fpn_i, &Epilogue::default())?);
            ks.push(copy_into(gpu, &fpn_i, &self.concat, 0, 0)?);
            stage("fpn", Some(i), ks);

            let mut ks = Vec::new();
            let mut x = Self::cam_view(&self.lidar_depth, i)?;
            let (h, w) = (self.fpn.shape()[2], self.fpn.shape()[3]);
            let c2 = self.lidar_net[self.lidar_net.len() - 1].0.desc.cout;
            let into_concat = self.concat.view(fc * h * w, &[c2, h, w])?;
            for (n, (conv, out)) in self.lidar_net.iter().enumerate() {
                let out = if n + 1 == self.lidar_net.len() { &into_concat } else { out };
                ks.push(conv.kernel(gpu, &x, out, &relu)?);
                x = out.clone();
            }
            stage("lidar_input_net", Some(i), ks);

            let mut ks = Vec::new();
            ks.push(self.depth_net[0].0.kernel(gpu, &self.concat, &self.depth_net[0].1, &relu)?);
            ks.push(self.depth_net[1].0.kernel(gpu, &self.depth_net[0].1, &self.depth_net[1].1, &relu)?);
            let (logits, ctx) = (Self::cam_view(&self.depth_logits, i)?, Self::cam_view(&self.context, i)?);
            ks.push(self.depth_head.kernel(gpu, &self.depth_net[1].1, &logits, &Epilogue::default())?);
            ks.push(self.context_head.kernel(gpu, &self.depth_net[1].1, &ctx, &Epilogue::default())?);
            stage("depth_net", Some(i), ks);
        }
        stage("depth_softmax", None, vec![softmax(gpu, &self.depth_logits, 1, &self.depth_prob)?]);
        if let Some((mode, fraction)) = self.depth_noise {
            stage("depth_noise", None, vec![depth_noise(gpu, &self.depth_prob, &self.noise_seed, mode, fraction)?]);
        }
        let bev = self.pool.kernels(gpu, &self.depth_prob, &self.context, &self.bev)?;
        Ok(CameraKernels { stages, bev })
    }
}
