//! The whole BEVDilation graph (docs/model.md §1-§6) wired from the model blocks: camera branch
//! (`img.*`), voxelization and the sparse encoder (`lidar.*`), SVDB (`svdb.*`), SBDB (`sbdb.*`) and
//! the DAL head (`head.*`, `final.*`).
//!
//! [`Detector::new`] builds everything once (pipelines, weights, buffers, bind groups) against fixed
//! input buffers: points `[max_points, F]` with a device point count, and the warped images.
//! [`Detector::detect`] writes a frame into those buffers, runs every block's kernels in ONE
//! submission and reads back only the detections (one download). Every data-dependent size (points,
//! voxels, encoder sites, dilated voxels, kept boxes) stays on the GPU as a device count: there is no
//! other host sync in a frame.
//!
//! [`Detector::detect_frame`] takes a [`FrameData`] as read from disk: the raw 8-bit images are
//! uploaded packed and warped on the GPU (`ops::image_warp`, the first kernel of the same single
//! submission), and the frame's calibration is used: when it differs from the prepared rig the
//! calibration-dependent parts are rebuilt first ([`Detector::set_rig`]).
//!
//! The readback buffer is `[report words | detections]`: the last kernels of a frame copy the
//! voxelizer's, the encoder's and the dilation's counters in front of the kept boxes, so
//! [`Detections::report`] ([`FrameReport`]: NaN/Inf points, points out of range, voxels over
//! `max_voxels`, ...) arrives with the boxes in the same download. [`Detector::dump_intermediates`]
//! writes every named intermediate to one safetensors file (host syncs: for debugging, not a frame).

use std::time::Instant;

use crate::calib::{test_time_aug, CameraCalib, Mat4};
use crate::error::{shape_err, Error, Result};
use crate::frame::{FrameData, RgbImage};
use crate::gpu::{DType, Gpu, Kernel, PoolSummary, Readback, Tensor, TimedRun};
use crate::model::camera::{CameraBranch, CameraKernels, CameraRig};
use crate::model::config::Config;
use crate::model::corruption::Corruption;
use crate::model::dump::{coords_order, write_safetensors, HostTensor};
use crate::model::head::{Head, HeadRun};
use crate::model::params::{Params, StoredAs};
use crate::model::report::{FrameReport, FIXED_WORDS};
use crate::model::sbdb::{Sbdb, SbdbCascadeRun};
use crate::model::sparse_encoder::{SparseEncoder, DEFAULT_SITES_PER_100_VOXELS};
use crate::model::stage::Stage;
use crate::model::svdb::{Svdb, SvdbRun};
use crate::ops::box_decode::{Detections, ROW};
use crate::ops::copy::copy;
use crate::ops::image_warp::{affine_from_aug, ImageWarp};
use crate::ops::matmul::WeightStorage;
use crate::ops::voxelize::{VoxelStats, Voxelize, VoxelizeDesc, STATS};
use crate::ops::{Count, Passes};

const OP: &str = "detector";

/// One frame's inputs: `points [N, F]` row-major (ego frame, `F = lidar.point_features`) and the
/// images already warped to the network input, `[Ncam, 3, H_in, W_in]` f32 RGB in 0..255.
#[derive(Clone, Copy, Debug)]
pub struct Frame<'a> {
    pub points: &'a [f32],
    pub images: &'a [f32],
    pub image_shape: [usize; 4],
}

/// A named intermediate: the tensor and, for sparse tensors, the device count of its valid rows and
/// the name of their coordinates (the dump sorts the rows by them).
struct Named {
    name: String,
    tensor: Tensor,
    count: Option<(Tensor, String)>,
}

/// Where the host time of one [`Detector::detect_frame`] went (milliseconds).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameTiming {
    /// Rebuilding the calibration-dependent parts for a new rig; 0 when the rig was unchanged.
    pub rig_rebuild_ms: f64,
    /// Checking the frame and writing points and packed images into the input buffers.
    pub upload_ms: f64,
    /// The one submission (warp and whole graph) and the detections readback, waited for.
    pub gpu_ms: f64,
}

/// Appends `ks` to the last run when it is of `stage`, else starts a run.
fn push_run<'a>(runs: &mut Vec<(Stage, Vec<&'a Kernel>)>, stage: Stage, ks: Vec<&'a Kernel>) {
    match runs.last_mut() {
        Some((last, run)) if *last == stage => run.extend(ks),
        _ if ks.is_empty() => {}
        _ => runs.push((stage, ks)),
    }
}

/// How to build a [`Detector`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DetectorOptions {
    /// Share activation buffers between tensors whose uses in the frame do not overlap
    /// ([`crate::gpu::ActivationPool`]): several times less memory, the same detections bit for bit,
    /// but the intermediates are overwritten within the frame, so [`Detector::intermediate`], the
    /// dump, [`Detector::proposals`] and [`Detector::voxel_stats`] are refused. Off: every tensor
    /// keeps its own buffer (debugging, parity tests).
    pub share_activations: bool,
    /// With sharing: fill the shared buffers with this word once built (tests fill NaN bits, so
    /// that a tensor read before the frame writes it shows in the detections).
    pub fill_shared: Option<u32>,
    /// Store the weights of every matrix-product operator (Linear, conv2d, conv_transpose2d, sparse conv)
    /// as f16 ([`WeightStorage::F16`]: half their memory, f32 arithmetic); biases, norms and small
    /// tensors stay f32. Off: the weights' own [`Params::weight_storage`] (f32 for loaded weights).
    pub weights_f16: bool,
    /// The sparse encoder's strided maps hold at most this many output sites per 100 input voxels
    /// (`max_voxels`); sites past it are dropped and counted in the frame report. `None`:
    /// [`crate::model::sparse_encoder::DEFAULT_SITES_PER_100_VOXELS`].
    pub encoder_sites_per_100_voxels: Option<usize>,
}

impl DetectorOptions {
    /// Activations shared: what a deployment runs.
    pub const SHARED: DetectorOptions = DetectorOptions {
        share_activations: true,
        fill_shared: None,
        weights_f16: false,
        encoder_sites_per_100_voxels: None,
    };
}

/// The prepared detector for one config, weights and camera rig.
pub struct Detector {
    cfg: Config,
    rig: CameraRig,
    warp: ImageWarp,
    warp_kernel: Kernel,
    max_points: usize,
    points: Tensor,
    point_count: Tensor,
    camera: CameraBranch,
    camera_run: CameraKernels,
    voxelize: Voxelize,
    voxelize_run: Passes,
    encoder: SparseEncoder,
    _svdb: Svdb,
    svdb_run: SvdbRun,
    _sbdb: Sbdb,
    sbdb_run: SbdbCascadeRun,
    sbdb_out: Tensor,
    head: Head,
    head_run: HeadRun,
    /// The frame's one readback, `[report words | 1 + 11 P detections]`, and the copies filling it.
    frame_out: Tensor,
    /// Its staging buffer, made once.
    frame_readback: Readback<u32>,
    report_words: usize,
    report_run: Vec<Kernel>,
    /// The robustness protocol's corruption (model::corruption), when on, and the index of the next
    /// frame [`Detector::detect_frame`] runs under it (the key of its random draws).
    corruption: Option<Corruption>,
    corruption_frame: u64,
    options: DetectorOptions,
    pool: Option<PoolSummary>,
}

/// The copies that fill `frame_out`: voxelizer, encoder and dilation counters (layout:
/// model::report::FIXED_WORDS), then the detections. Rebuilt with the head's kernels.
fn report_kernels(
    gpu: &Gpu,
    frame_out: &Tensor,
    voxelize: &Voxelize,
    encoder: &SparseEncoder,
    svdb_run: &SvdbRun,
    detections: &Tensor,
) -> Result<Vec<Kernel>> {
    let bev = match encoder.outputs().last() {
        Some((name, t)) if name == "encoder_bev" => t.clone(),
        _ => return shape_err(OP, "the sparse encoder has no encoder_bev output"),
    };
    let dropped = encoder.dropped();
    let report_words = FIXED_WORDS + dropped.len();
    let det_words = detections.numel();
    if frame_out.numel() != report_words + det_words {
        return shape_err(OP, format!("readback of {} words for {report_words} + {det_words}", frame_out.numel()));
    }
    let at = |offset: usize, len: usize| frame_out.view(offset, &[len]);
    let mut run = vec![
        copy(gpu, voxelize.stats(), &at(0, STATS)?)?,
        copy(gpu, &bev.count, &at(STATS, 1)?)?,
        copy(gpu, svdb_run.dilation_stats(), &at(STATS + 1, 5)?)?,
    ];
    for (i, d) in dropped.iter().enumerate() {
        run.push(copy(gpu, d, &at(FIXED_WORDS + i, 1)?)?);
    }
    run.push(copy(gpu, detections, &at(report_words, det_words)?)?);
    Ok(run)
}

impl Detector {
    /// Builds the whole graph for `cfg` with `weights` (official keys), the calibration `rig` and up to
    /// `max_points` points per frame; every tensor keeps its own buffer (see [`DetectorOptions`]).
    pub fn new(gpu: &Gpu, cfg: Config, weights: &dyn Params, rig: CameraRig, max_points: usize) -> Result<Detector> {
        Detector::with_options(gpu, cfg, weights, rig, max_points, DetectorOptions::default())
    }

    /// [`Detector::new`] with `options`.
    pub fn with_options(
        gpu: &Gpu,
        cfg: Config,
        weights: &dyn Params,
        rig: CameraRig,
        max_points: usize,
        options: DetectorOptions,
    ) -> Result<Detector> {
        if max_points > crate::frame::MAX_POINTS {
            return Err(Error::Invalid(format!(
                "max_points {max_points} exceeds the limit {} points per frame",
                crate::frame::MAX_POINTS
            )));
        }
        let storage = if options.weights_f16 { WeightStorage::F16 } else { weights.weight_storage() };
        if storage == WeightStorage::F16 {
            crate::model::params::check_f16_range(weights, &crate::model::weights::table(&cfg))?;
        }
        let stored = StoredAs { params: weights, storage };
        let weights: &dyn Params = &stored;
        let f = cfg.lidar.point_features;
        // The host writes and reads these between frames: never pooled.
        let scope = gpu.scope("input");
        let points = gpu.zeros(&[max_points.max(1), f], DType::F32)?;
        let point_count = gpu.zeros(&[1], DType::U32)?;
        let cam = &cfg.camera;
        let (post_rot, post_tran) = test_time_aug(cam.src_size_hw, cam.input_size_hw, cam.resize_test);
        let affine = affine_from_aug(&post_rot, &post_tran)?;
        let warp = ImageWarp::new(gpu, rig.own.len(), cam.src_size_hw, cam.input_size_hw, &affine)?;
        drop(scope);
        let pool = if options.share_activations { Some(gpu.activation_pool()?) } else { None };

        let scope = gpu.scope("camera");
        let camera = CameraBranch::new(gpu, &cfg, weights, &rig)?;
        let camera_run = {
            let _run = gpu.scope("kernels");
            camera.kernels(gpu, &points, Some(&point_count))?
        };
        drop(scope);

        let scope = gpu.scope("voxelize");
        let voxelize = Voxelize::new(gpu, &VoxelizeDesc::from_config(&cfg), max_points.max(1))?;
        let voxelize_run = voxelize.kernels(gpu, &points, Count::Device(&point_count))?;
        let voxel_count = voxelize.count();
        drop(scope);
        let scope = gpu.scope("encoder");
        let encoder = SparseEncoder::with_site_capacity(
            gpu,
            &cfg,
            weights,
            voxelize.coords(),
            voxelize.features(),
            Count::Device(&voxel_count),
            options.encoder_sites_per_100_voxels.unwrap_or(DEFAULT_SITES_PER_100_VOXELS),
        )?;
        let bev = match encoder.outputs().last() {
            Some((name, t)) if name == "encoder_bev" => t.clone(),
            _ => return shape_err(OP, "the sparse encoder has no encoder_bev output"),
        };
        drop(scope);

        let scope = gpu.scope("svdb");
        let svdb = Svdb::load(gpu, weights, &cfg)?;
        let run_scope = gpu.scope("kernels");
        // The encoder's BEV sites are distinct cells of its [1, Y, X] grid: with the cells the
        // dilation adds, at most Y * X voxels.
        let cells = bev.shape.iter().product::<usize>();
        let svdb_run = svdb.prepare_with_capacity(
            gpu,
            &bev.coords,
            &bev.features,
            Count::Device(&bev.count),
            &camera.bev,
            cells.max(bev.coords.shape()[0]),
        )?;
        drop((run_scope, scope));
        let scope = gpu.scope("sbdb");
        let sbdb = Sbdb::load(gpu, weights, &cfg)?;
        let run_scope = gpu.scope("kernels");
        let last = sbdb.layers.last().expect("Sbdb::load rejects zero layers");
        let bev_shape = svdb_run.bev.shape();
        let sbdb_out = gpu.zeros(&[last.channels, bev_shape[1], bev_shape[2]], DType::F32)?;
        let sbdb_run = sbdb.kernels(gpu, &svdb_run.bev, &camera.bev, &sbdb_out)?;
        drop((run_scope, scope));
        let scope = gpu.scope("head");
        let head = Head::load(gpu, weights, &cfg)?;
        let run_scope = gpu.scope("kernels");
        let head_run = head.kernels(gpu, &sbdb_out, &camera.bev, &camera.fpn, &rig.keyego)?;
        drop((run_scope, scope));
        let scope = gpu.scope("input");

        let warp_kernel = warp.kernel(gpu, &camera.images)?;

        let report_words = FIXED_WORDS + encoder.dropped().len();
        let frame_out = gpu.zeros_dedicated(&[report_words + head_run.detections.numel()], DType::U32)?;
        let report_run = report_kernels(gpu, &frame_out, &voxelize, &encoder, &svdb_run, &head_run.detections)?;
        drop(scope);
        let mut detector = Detector {
            cfg,
            rig,
            warp,
            warp_kernel,
            max_points,
            points,
            point_count,
            camera,
            camera_run,
            voxelize,
            voxelize_run,
            encoder,
            _svdb: svdb,
            svdb_run,
            _sbdb: sbdb,
            sbdb_run,
            sbdb_out,
            head,
            head_run,
            frame_readback: gpu.readback(&frame_out)?,
            frame_out,
            report_words,
            report_run,
            corruption: None,
            corruption_frame: 0,
            options,
            pool: None,
        };
        if let Some(pool) = pool {
            // The frame's kernels in recording order (the warp of detect_frame first). The images are
            // written by the host (detect) before the frame: their own buffer.
            let mut ks = vec![&detector.warp_kernel];
            ks.extend(detector.kernels());
            detector.pool = Some(pool.finish(&ks, &[&detector.camera.images], options.fill_shared)?);
        }
        Ok(detector)
    }

    /// How the detector was built.
    pub fn options(&self) -> DetectorOptions {
        self.options
    }

    /// What sharing the activations did (`None` without [`DetectorOptions::share_activations`]).
    pub fn pool_summary(&self) -> Option<PoolSummary> {
        self.pool
    }

    /// Refuses reading tensors of the last frame back when activations are shared.
    fn check_readable(&self, what: &str) -> Result<()> {
        if self.options.share_activations {
            return Err(Error::Invalid(format!(
                "{what}: the detector shares activation buffers (DetectorOptions::share_activations), so the \
                 frame's intermediates are overwritten; build it without sharing to read them"
            )));
        }
        Ok(())
    }

    /// Sets the robustness protocol's corruption (`model::corruption`; `None` or a corruption with no
    /// part = clean, the exact clean kernels) and restarts its frame index at 0. The depth-noise kernel
    /// is prepared here, once (per frame only its seed is written); the misalignment is applied to the
    /// calibration by [`Detector::detect_frame`], frame by frame (a rebuilt rig, as any calibration
    /// change). [`Detector::detect`] and [`Detector::detect_timed`] run the depth noise with the seed of
    /// the frame index [`Detector::detect_frame`] is at, and no misalignment.
    pub fn set_corruption(&mut self, gpu: &Gpu, corruption: Option<Corruption>) -> Result<()> {
        let corruption = corruption.filter(|c| !c.is_off());
        if let Some(c) = &corruption {
            c.validate()?;
        }
        let noise = corruption.and_then(|c| c.depth_noise).map(|d| (d.mode, d.fraction));
        let old = self.camera_noise();
        self.camera.set_depth_noise(noise);
        match self.camera.kernels(gpu, &self.points, Some(&self.point_count)) {
            Ok(run) => self.camera_run = run,
            Err(e) => {
                self.camera.set_depth_noise(old);
                return Err(e);
            }
        }
        if let Some(c) = &corruption {
            self.camera.write_noise_seed(gpu, c.frame_seed(0))?;
        }
        self.corruption = corruption;
        self.corruption_frame = 0;
        Ok(())
    }

    /// The corruption in force (`None` when clean).
    pub fn corruption(&self) -> Option<&Corruption> {
        self.corruption.as_ref()
    }

    fn camera_noise(&self) -> Option<(crate::ops::depth_noise::DepthNoiseMode, f64)> {
        self.corruption.and_then(|c| c.depth_noise).map(|d| (d.mode, d.fraction))
    }

    /// The named intermediates (docs/model.md §7) of the current kernels.
    fn named(&self) -> Vec<Named> {
        let (camera, svdb_run, sbdb_run, head_run) = (&self.camera, &self.svdb_run, &self.sbdb_run, &self.head_run);
        let (voxelize, encoder, sbdb_out) = (&self.voxelize, &self.encoder, &self.sbdb_out);
        let voxel_count = voxelize.count();
        let mut named = Vec::new();
        let mut dense =
            |name: &str, t: &Tensor| named.push(Named { name: name.to_string(), tensor: t.clone(), count: None });
        dense("img.normalized", &camera.normalized);
        dense("img.lidar_depth", &camera.lidar_depth);
        dense("img.fpn", &camera.fpn);
        dense("img.depth_prob", &camera.depth_prob);
        dense("img.context", &camera.context);
        dense("img.bev", &camera.bev);
        dense("svdb.img_bev_enc", &svdb_run.img_bev_enc);
        dense("svdb.fg_logits", &svdb_run.fg_logits);
        dense("svdb.fg_mask", svdb_run.fg_mask());
        dense("svdb.bev", &svdb_run.bev);
        for (i, t) in sbdb_run.layer_outs.iter().enumerate() {
            dense(&format!("sbdb.layer{i}.out"), t);
        }
        dense("sbdb.out", sbdb_out);
        dense("head.shared_feat", &head_run.shared_feat);
        dense("head.dense_fuse_feat", &head_run.dense_fuse_feat);
        dense("head.dense_heatmap", &head_run.dense_heatmap);
        // The proposals' class, BEV cell and camera, `[P]` each (the `[P, C]` query features are not
        // named: the golden files hold them as `[C, P]`).
        dense("head.proposal_class", &head_run.class);
        dense("head.proposal_index", &head_run.cell);
        dense("head.query_cam", &head_run.query_cam);
        let mut sparse = |name: &str, t: &Tensor, count: &Tensor, coords: &str| {
            let count = Some((count.clone(), coords.to_string()));
            named.push(Named { name: name.to_string(), tensor: t.clone(), count })
        };
        sparse("lidar.voxel_coords", voxelize.coords(), &voxel_count, "lidar.voxel_coords");
        sparse("lidar.voxel_features", voxelize.features(), &voxel_count, "lidar.voxel_coords");
        sparse("lidar.voxel_num_points", voxelize.num_points(), &voxel_count, "lidar.voxel_coords");
        for (name, t) in encoder.outputs() {
            let coords = format!("lidar.{name}_coords");
            sparse(&coords, &t.coords, &t.count, &coords);
            sparse(&format!("lidar.{name}_features"), &t.features, &t.count, &coords);
        }
        let n = svdb_run.count();
        for (name, t) in [
            ("input_coords", &svdb_run.coords),
            ("input_features", &svdb_run.input_features),
            ("conv_encoder_features", &svdb_run.conv_encoder_features),
            ("pos_embed", &svdb_run.pos_embed),
            ("hilbert_index", &svdb_run.hilbert_keys),
            ("mamba_fwd", &svdb_run.mamba_fwd),
            ("mamba_bwd", &svdb_run.mamba_bwd),
            ("features", &svdb_run.features),
        ] {
            sparse(&format!("svdb.{name}"), t, &n, "svdb.input_coords");
        }
        named
    }

    pub fn config(&self) -> &Config {
        &self.cfg
    }
    pub fn max_points(&self) -> usize {
        self.max_points
    }
    /// The calibration the kernels are prepared for.
    pub fn rig(&self) -> &CameraRig {
        &self.rig
    }

    /// The rig of `frame`: its cameras (in config order, as [`FrameData::read`] returns them) with the
    /// config's test-time augmentation, `sensor2keyego` through the per-camera `ego2global` (identity
    /// where a camera has none; no pose at all means identity poses). Singular or non-finite
    /// calibrations are an error naming the camera.
    pub fn frame_rig(&self, frame: &FrameData) -> Result<CameraRig> {
        Detector::rig_for(&self.cfg, frame)
    }

    /// [`Detector::frame_rig`] for `cfg` before a detector exists (to build one for a first frame).
    pub fn rig_for(cfg: &Config, frame: &FrameData) -> Result<CameraRig> {
        let names = &cfg.camera.names;
        if frame.cameras.len() != names.len() || frame.cameras.iter().zip(names).any(|(c, n)| &c.name != n) {
            let got: Vec<&str> = frame.cameras.iter().map(|c| c.name.as_str()).collect();
            return Err(Error::Invalid(format!("the frame's cameras {got:?} are not the config's {names:?}")));
        }
        let c = &cfg.camera;
        let (post_rot, post_tran) = test_time_aug(c.src_size_hw, c.input_size_hw, c.resize_test);
        let mut cams = Vec::with_capacity(frame.cameras.len());
        for c in &frame.cameras {
            let cam = CameraCalib { intrinsics: c.intrinsics, sensor2ego: c.sensor2ego, post_rot, post_tran };
            cam.validate(&format!("camera {}", c.name))?;
            cams.push(cam);
        }
        let poses: Option<Vec<Mat4>> = frame.cameras.iter().any(|c| c.ego2global.is_some()).then(|| {
            let identity = std::array::from_fn(|r| std::array::from_fn(|c| if r == c { 1.0 } else { 0.0 }));
            frame.cameras.iter().map(|c| c.ego2global.unwrap_or(identity)).collect()
        });
        CameraRig::new(&cams, poses.as_deref()).map_err(|e| match e {
            Error::Invalid(m) => Error::Invalid(format!("the frame's ego2global poses: {m}")),
            other => other,
        })
    }

    /// Prepares the kernels for another calibration: the depth-map projections, the lift-splat's
    /// intervals (a host-side sort of every frustum point: the bulk of the cost) and the head's
    /// image-sampling matrices are rebuilt, and the camera branch's and head's kernels prepared anew
    /// (bind groups; pipelines are cached). Weights, buffers and every other block stay. On error the
    /// detector keeps its previous rig.
    pub fn set_rig(&mut self, gpu: &Gpu, rig: CameraRig) -> Result<()> {
        if rig.own.len() != self.rig.own.len() {
            return shape_err(OP, format!("a rig of {} cameras for {}", rig.own.len(), self.rig.own.len()));
        }
        let head_run = self.head.kernels(gpu, &self.sbdb_out, &self.camera.bev, &self.camera.fpn, &rig.keyego)?;
        let report_run =
            report_kernels(gpu, &self.frame_out, &self.voxelize, &self.encoder, &self.svdb_run, &head_run.detections)?;
        let old = self.rig.clone();
        self.camera.set_rig(gpu, &rig)?;
        match self.camera.kernels(gpu, &self.points, Some(&self.point_count)) {
            Ok(run) => self.camera_run = run,
            Err(e) => {
                self.camera.set_rig(gpu, &old)?;
                return Err(e);
            }
        }
        self.head_run = head_run;
        self.report_run = report_run;
        self.rig = rig;
        Ok(())
    }
    /// The `[Ncam, 3, H_in, W_in]` shape [`Frame::images`] must have.
    pub fn image_shape(&self) -> &[usize] {
        self.camera.images.shape()
    }

    /// Every kernel of a prepared-image frame in execution order (one submission): camera branch, voxelization,
    /// sparse encoder, SVDB, SBDB, head, then the copies into the readback buffer.
    pub fn kernels(&self) -> Vec<&Kernel> {
        self.stages().into_iter().flat_map(|(_, ks)| ks).collect()
    }

    /// [`Detector::kernels`] cut into consecutive runs of one [`Stage`] each, in execution order (a
    /// stage may recur: the camera stages alternate per camera, the head and its decoding interleave).
    pub fn stages(&self) -> Vec<(Stage, Vec<&Kernel>)> {
        let mut runs: Vec<(Stage, Vec<&Kernel>)> = Vec::new();
        for st in &self.camera_run.stages {
            let stage = match st.name.as_str() {
                n if n == "normalize" || n.starts_with("backbone") => Stage::ImageBackbone,
                "fpn" => Stage::Fpn,
                _ => Stage::DepthNet,
            };
            push_run(&mut runs, stage, st.kernels.iter().collect());
        }
        push_run(&mut runs, Stage::BevPool, self.camera_run.bev.all().to_vec());
        push_run(&mut runs, Stage::Voxelization, self.voxelize_run.kernels());
        push_run(&mut runs, Stage::SparseEncoder, self.encoder.kernels());
        push_run(&mut runs, Stage::Svdb, self.svdb_run.kernels());
        push_run(&mut runs, Stage::Sbdb, self.sbdb_run.kernels());
        for k in self.head_run.kernels() {
            let stage = if Stage::is_decode_kernel(&k.label) { Stage::Decode } else { Stage::Head };
            push_run(&mut runs, stage, vec![k]);
        }
        // The copies into the readback buffer close the frame.
        push_run(&mut runs, Stage::Decode, self.report_run.iter().collect());
        runs
    }

    /// Checks `points [N, F]` (values) and the capacity.
    fn check_points(&self, points: &[f32]) -> Result<usize> {
        let f = self.cfg.lidar.point_features;
        if !points.len().is_multiple_of(f) {
            return shape_err(OP, format!("{} point values are not rows of {f} features", points.len()));
        }
        let n = points.len() / f;
        if n > self.max_points {
            return shape_err(OP, format!("{n} points exceed the prepared max_points {}", self.max_points));
        }
        Ok(n)
    }

    /// Writes checked points and their count into the input buffers.
    fn upload_points(&self, gpu: &Gpu, points: &[f32]) -> Result<()> {
        let n = self.check_points(points)?;
        if n > 0 {
            gpu.write(&self.points.view(0, &[n, self.cfg.lidar.point_features])?, points)?;
        }
        gpu.write(&self.point_count, &[n as u32])
    }

    /// Checks `frame` and writes it into the input buffers; returns its number of points.
    fn upload(&self, gpu: &Gpu, frame: &Frame) -> Result<usize> {
        let n = self.check_points(frame.points)?;
        let want = self.image_shape();
        if frame.image_shape[..] != want[..] || frame.images.len() != self.camera.images.numel() {
            return shape_err(
                OP,
                format!(
                    "images of shape {:?} ({} values), the detector takes {want:?} (warped to the network input)",
                    frame.image_shape,
                    frame.images.len()
                ),
            );
        }
        self.upload_points(gpu, frame.points)?;
        gpu.write(&self.camera.images, frame.images)?;
        Ok(n)
    }

    /// Runs the frame: the inputs written into the prepared buffers, every kernel in one submission,
    /// then the one readback of the kept boxes (`final.*`) with the frame's [`FrameReport`] in
    /// [`Detections::report`]. Zero points run the camera path alone (no voxels; the SVDB may still
    /// add voxels from the image foreground). Points with a NaN/Inf value or outside the range are
    /// dropped and counted; more points than [`Detector::max_points`] are an error (never truncated).
    pub fn detect(&self, gpu: &Gpu, frame: &Frame) -> Result<Detections> {
        let n = self.upload(gpu, frame)?;
        gpu.run(&self.kernels())?;
        self.read_frame(gpu, n as u32)
    }

    /// Parses the readback buffer: the report words, then the detections.
    fn read_frame(&self, gpu: &Gpu, points: u32) -> Result<Detections> {
        let words = self.frame_readback.read(gpu)?;
        let (report, detections) = words.split_at(self.report_words);
        let mut d = Detections::from_words(detections)?;
        d.report =
            FrameReport { non_finite_outputs: d.report.non_finite_outputs, ..FrameReport::from_words(points, report) };
        Ok(d)
    }

    /// Runs a frame as read from disk: the frame's rig (see [`Detector::frame_rig`]) replaces the
    /// prepared one when it differs ([`Detector::set_rig`]); points and the packed 8-bit images are
    /// uploaded; the image warp and every kernel of [`Detector::kernels`] run in one submission; one
    /// readback of the detections. Agrees bit for bit with [`Detector::detect`] on the same images
    /// warped by `reference::image_warp`.
    pub fn detect_frame(&mut self, gpu: &Gpu, frame: &FrameData) -> Result<(Detections, FrameTiming)> {
        let mut timing = FrameTiming::default();
        let t = Instant::now();
        let index = self.corruption_frame;
        let rig = match &self.corruption {
            Some(c) => c.misalign_rig(&self.frame_rig(frame)?, index)?,
            None => self.frame_rig(frame)?,
        };
        if frame.point_features != self.cfg.lidar.point_features {
            return shape_err(
                OP,
                format!(
                    "points of {} features, the config has {}",
                    frame.point_features, self.cfg.lidar.point_features
                ),
            );
        }
        let n = self.check_points(&frame.points)?;
        let images: Vec<&RgbImage> = frame.cameras.iter().map(|c| &c.image).collect();
        self.warp.check(&images)?;
        if rig != self.rig {
            self.set_rig(gpu, rig)?;
            timing.rig_rebuild_ms = t.elapsed().as_secs_f64() * 1e3;
        }
        let t = Instant::now();
        if let Some(c) = &self.corruption {
            if c.depth_noise.is_some() {
                self.camera.write_noise_seed(gpu, c.frame_seed(index))?;
            }
            self.corruption_frame += 1;
        }
        self.upload_points(gpu, &frame.points)?;
        self.warp.upload(gpu, &images)?;
        timing.upload_ms = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let mut ks = vec![&self.warp_kernel];
        ks.extend(self.kernels());
        gpu.run(&ks)?;
        let det = self.read_frame(gpu, n as u32)?;
        timing.gpu_ms = t.elapsed().as_secs_f64() * 1e3;
        Ok((det, timing))
    }

    /// [`Detector::detect`] with GPU timestamps around every run of [`Detector::stages`] inside the
    /// one submission (when the adapter has them): the same kernels, one readback for the detections;
    /// read the stage times afterwards with [`TimedRun::read`].
    pub fn detect_timed(&self, gpu: &Gpu, frame: &Frame) -> Result<(Detections, Option<TimedRun>)> {
        let n = self.upload(gpu, frame)?;
        let stages = self.stages();
        let segments: Vec<&[&Kernel]> = stages.iter().map(|(_, ks)| ks.as_slice()).collect();
        let timed = gpu.run_timed(&segments)?;
        Ok((self.read_frame(gpu, n as u32)?, timed))
    }

    /// The last frame's voxelization counters (points outside the range, non-finite, voxels over
    /// `max_voxels`, ...): a host sync, for reports and tests, not the frame path.
    pub fn voxel_stats(&self, gpu: &Gpu) -> Result<VoxelStats> {
        self.check_readable("voxel_stats")?;
        self.voxelize.read_stats(gpu)
    }

    /// Every proposal of the last frame before the `post_center_range` filter (`head.boxes`,
    /// `head.scores`, `head.labels`) and whether the filter keeps it (`head.keep`): a second
    /// readback, for tests and debugging.
    pub fn proposals(&self, gpu: &Gpu) -> Result<(Detections, Vec<bool>)> {
        self.check_readable("proposals")?;
        let rows = gpu.download::<u32>(&self.head_run.rows)?;
        let mut all = Detections::default();
        let mut keep = Vec::new();
        for r in rows.chunks_exact(ROW) {
            all.boxes.push(std::array::from_fn(|i| f32::from_bits(r[i])));
            all.scores.push(f32::from_bits(r[9]));
            all.labels.push(r[10]);
            keep.push(r[11] != 0);
        }
        Ok((all, keep))
    }

    /// The names [`Detector::intermediate`] reads (docs/model.md §7).
    pub fn intermediate_names(&self) -> Vec<String> {
        self.named().into_iter().map(|n| n.name).collect()
    }

    /// The named intermediate of the last [`Detector::detect`] as f32 values and its shape (integer
    /// tensors converted: coordinates, masks and keys below 2^24 are exact). Sparse tensors hold their
    /// valid rows only (reading the device count is a host sync: for tests and debugging).
    pub fn intermediate(&self, gpu: &Gpu, name: &str) -> Result<(Vec<f32>, Vec<usize>)> {
        let t = self.host_intermediate(gpu, name)?;
        Ok((t.to_f32(), t.shape))
    }

    /// [`Detector::intermediate`] in the tensor's own type: f32, or i32 for the integer tensors (u32
    /// masks, counts and keys are below 2^31). Rows in the detector's order.
    pub fn host_intermediate(&self, gpu: &Gpu, name: &str) -> Result<HostTensor> {
        self.check_readable("intermediates")?;
        let named = self.named();
        let Some(n) = named.iter().find(|n| n.name == name) else {
            return shape_err(OP, format!("no intermediate `{name}`; known: {}", self.intermediate_names().join(", ")));
        };
        let mut t = n.tensor.clone();
        if let Some((count, _)) = &n.count {
            let rows = (gpu.download::<u32>(count)?[0] as usize).min(t.shape()[0]);
            let mut shape = t.shape().to_vec();
            shape[0] = rows;
            t = t.view(0, &shape)?;
        }
        let shape = t.shape().to_vec();
        Ok(match t.dtype() {
            DType::F32 => HostTensor::f32(name, shape, gpu.download::<f32>(&t)?),
            DType::I32 => HostTensor::i32(name, shape, gpu.download::<i32>(&t)?),
            DType::U32 => {
                HostTensor::i32(name, shape, gpu.download::<u32>(&t)?.into_iter().map(|v| v as i32).collect())
            }
            other => return shape_err(OP, format!("`{name}` is {other:?}")),
        })
    }

    /// Every named intermediate of the last [`Detector::detect`] (docs/model.md §7) as host tensors,
    /// as `--dump` writes them: sparse tensors with their valid rows only, sorted by their `(b, z, y, x)`
    /// coordinates; `svdb.coords` (= `svdb.input_coords`: the refinement keeps the voxels); every
    /// proposal before the range filter (`head.boxes [P, 9]`, `head.scores`, `head.labels`,
    /// `head.keep`), the kept ones (`final.boxes/scores/labels`) and the scalars
    /// `lidar.points_in_range` and `svdb.num_added`. Host syncs: for debugging.
    pub fn host_intermediates(&self, gpu: &Gpu) -> Result<Vec<HostTensor>> {
        let mut out = Vec::new();
        let mut orders: Vec<(String, Vec<usize>)> = Vec::new();
        for n in &self.named() {
            let mut t = self.host_intermediate(gpu, &n.name)?;
            if let Some((_, coords)) = &n.count {
                if !orders.iter().any(|(c, _)| c == coords) {
                    let order = coords_order(&self.host_intermediate(gpu, coords)?)?;
                    orders.push((coords.clone(), order));
                }
                let order = &orders.iter().find(|(c, _)| c == coords).expect("pushed above").1;
                t = t.permute_rows(order)?;
            }
            if t.name == "svdb.input_coords" {
                out.push(HostTensor { name: "svdb.coords".to_string(), ..t.clone() });
            }
            out.push(t);
        }
        let (all, keep) = self.proposals(gpu)?;
        let p = all.labels.len();
        let labels = |d: &Detections| d.labels.iter().map(|&l| l as i32).collect::<Vec<_>>();
        out.push(HostTensor::f32("head.boxes", vec![p, 9], all.boxes.concat()));
        out.push(HostTensor::f32("head.scores", vec![p], all.scores.clone()));
        out.push(HostTensor::i32("head.labels", vec![p], labels(&all)));
        out.push(HostTensor::i32("head.keep", vec![p], keep.iter().map(|&k| k as i32).collect()));
        // `head.query_heatmap_score [P]`: each proposal's heatmap score of its own class.
        let ncls = self.cfg.num_classes();
        let scores = gpu.download::<f32>(&self.head_run.qhs)?;
        let class = gpu.download::<u32>(&self.head_run.class)?;
        let own: Vec<f32> = class.iter().enumerate().map(|(i, &c)| scores[i * ncls + c as usize]).collect();
        out.push(HostTensor::f32("head.query_heatmap_score", vec![class.len()], own));
        let det = self.read_frame(gpu, 0)?;
        let k = det.labels.len();
        out.push(HostTensor::f32("final.boxes", vec![k, 9], det.boxes.concat()));
        out.push(HostTensor::f32("final.scores", vec![k], det.scores.clone()));
        out.push(HostTensor::i32("final.labels", vec![k], labels(&det)));
        // The two scalar counters the golden files carry, from the frame report.
        let r = det.report;
        out.push(HostTensor::i32("lidar.points_in_range", vec![], vec![r.voxels.points_in_range as i32]));
        out.push(HostTensor::i32("svdb.num_added", vec![], vec![r.dilation.added as i32]));
        Ok(out)
    }

    /// Writes [`Detector::host_intermediates`] of the last frame to one safetensors file at `path`
    /// (`--dump`); returns the names written.
    pub fn dump_intermediates(&self, gpu: &Gpu, path: &std::path::Path) -> Result<Vec<String>> {
        let tensors = self.host_intermediates(gpu)?;
        write_safetensors(path, &tensors)?;
        Ok(tensors.into_iter().map(|t| t.name).collect())
    }
}
