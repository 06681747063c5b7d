//! The whole BEVDilation graph (docs/model.md §1-§6) wired from the model blocks: camera branch
//! (`img.*`), voxelization and the sparse encoder (`lidar.*`), SVDB (`svdb.*`), SBDB (`sbdb.*`) and
//! the DAL head (`head.*`, `final.*`).
//!
//! A [`Detector`] holds its device (an `Arc<Gpu>`, which several detectors may share) and builds
//! everything once (pipelines, weights, buffers, bind groups) against fixed input buffers: points
//! `[max_points, F]` with a device point count, and the images. [`Detector::detect`] takes a
//! [`Frame`] (from disk: [`FrameData`]; from memory: borrowed points and 8-bit RGB images with each
//! camera's calibration), uploads the points and the packed images, warps the images on the GPU to the
//! network input (`ops::image_warp`, the test-time resize and crop of the config) and runs every
//! block's kernels in ONE submission, then reads back only the detections (one download). Every
//! data-dependent size (points, voxels, encoder sites, dilated voxels, kept boxes) stays on the GPU as
//! a device count: there is no other host sync in a frame. The frame's calibration is used: when it
//! differs from the prepared rig the calibration-dependent parts are rebuilt first
//! ([`Detector::set_rig`]).
//!
//! [`Detector::detect_warped`] takes images already warped to the network input ([`WarpedFrame`]),
//! for tests and profiling.
//!
//! The readback buffer is `[report words | detections]`: the last kernels of a frame copy the
//! voxelizer's, the encoder's and the dilation's counters in front of the kept boxes, so
//! [`Detections::report`] ([`FrameReport`]: NaN/Inf points, points out of range, voxels over
//! `max_voxels`, ...) arrives with the boxes in the same download. [`Detector::dump_intermediates`]
//! writes every named intermediate to one safetensors file (host syncs: for debugging, not a frame).

use std::path::Path;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use crate::box3d::Box3d;
use crate::calib::{test_time_aug, CameraCalib, Mat3, Mat4};
use crate::error::{shape_err, Error, Result};
use crate::frame::{FrameData, RgbView};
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
use crate::model::weights::Weights;
use crate::ops::box_decode::{Detections, ROW};
use crate::ops::copy::copy;
use crate::ops::image_warp::{affine_from_aug, ImageWarp};
use crate::ops::matmul::WeightStorage;
use crate::ops::voxelize::{VoxelStats, Voxelize, VoxelizeDesc, STATS};
use crate::ops::{Count, Passes};

const OP: &str = "detector";

/// Held while a detector is built or its kernels are rebuilt: a detector sharing activations opens its
/// device's activation pool, which takes in every tensor made on the device until the build ends, so
/// detectors sharing a device (on several threads) must not build at the same time.
static BUILD: Mutex<()> = Mutex::new(());

fn build_lock() -> MutexGuard<'static, ()> {
    BUILD.lock().unwrap_or_else(|e| e.into_inner())
}

/// One frame's inputs, borrowed: the LiDAR points and every camera's 8-bit image with its calibration.
/// Build it from a frame read from disk (`Frame::from(&frame_data)`) or from another sensor stack's
/// buffers as they are.
#[derive(Clone, Debug)]
pub struct Frame<'a> {
    /// `[N, point_features]` row-major, ego frame (x, y, z, intensity, ... as the config's model reads
    /// them).
    pub points: &'a [f32],
    /// Values per point row; must be the config's `lidar.point_features`.
    pub point_features: usize,
    /// One per camera, in the config's `camera.names` order.
    pub cameras: Vec<CameraImage<'a>>,
}

/// One camera of a [`Frame`]: its image as the camera delivers it (8-bit RGB at the config's
/// `camera.src_size_hw`) and its calibration. The detector applies the config's test-time resize and
/// crop itself.
#[derive(Clone, Copy, Debug)]
pub struct CameraImage<'a> {
    /// The camera's name; when given it must be the config's name at this position.
    pub name: Option<&'a str>,
    /// `K`: camera coordinates to source-image pixels.
    pub intrinsics: Mat3,
    /// Camera to ego (rigid, row-major 4x4).
    pub sensor2ego: Mat4,
    /// The ego pose at this camera's timestamp (camera 0's is the key pose); `None` on every camera
    /// means identity poses.
    pub ego2global: Option<Mat4>,
    /// `[height, width, 3]` RGB bytes.
    pub image: RgbView<'a>,
}

impl<'a> From<&'a FrameData> for Frame<'a> {
    fn from(f: &'a FrameData) -> Frame<'a> {
        let cameras = f
            .cameras
            .iter()
            .map(|c| CameraImage {
                name: Some(&c.name),
                intrinsics: c.intrinsics,
                sensor2ego: c.sensor2ego,
                ego2global: c.ego2global,
                image: c.image.view(),
            })
            .collect();
        Frame { points: &f.points, point_features: f.point_features, cameras }
    }
}

/// One frame's inputs with the images already warped to the network input (tests, profiling):
/// `points [N, F]` row-major (ego frame, `F = lidar.point_features`) and
/// `images [Ncam, 3, H_in, W_in]` f32 RGB in 0..255.
#[derive(Clone, Copy, Debug)]
pub struct WarpedFrame<'a> {
    /// `[N, F]` row-major, ego frame.
    pub points: &'a [f32],
    /// `[Ncam, 3, H_in, W_in]` f32 RGB in 0..255.
    pub images: &'a [f32],
    /// The shape of `images`.
    pub image_shape: [usize; 4],
}

/// What [`Detector::detect`] returns for one frame: the detections as named boxes, scores descending,
/// what the frame lost on the way, and where the host time went.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameOutput {
    /// The kept boxes, ego frame, scores descending (the detector keeps every proposal inside the
    /// config's `post_center_range`: filter by score for a picture).
    pub boxes: Vec<Box3d>,
    /// Points dropped as non-finite or out of range, voxels over capacity, ... (zero in a sound frame).
    pub report: FrameReport,
    /// Host milliseconds of the frame.
    pub timing: FrameTiming,
}

impl FrameOutput {
    /// The boxes scoring at least `min_score`, scores descending.
    pub fn scoring_at_least(&self, min_score: f32) -> impl Iterator<Item = &Box3d> + '_ {
        self.boxes.iter().filter(move |b| b.score.is_some_and(|s| s >= min_score))
    }
}

/// A named intermediate: the tensor and, for sparse tensors, the device count of its valid rows and
/// the name of their coordinates (the dump sorts the rows by them).
struct Named {
    name: String,
    tensor: Tensor,
    count: Option<(Tensor, String)>,
}

/// Where the host time of one [`Detector::detect`] went (milliseconds).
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

/// How to build a [`Detector`]. [`DetectorOptions::default`] is what a deployment runs
/// ([`DetectorOptions::SHARED`]); [`DetectorOptions::DEBUG`] keeps every intermediate readable.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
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
    /// Room for this many points per frame (a frame with more is refused, never truncated). `None`:
    /// the config's `lidar.max_points` ([`crate::model::config::LidarConfig::max_points`]).
    pub max_points: Option<usize>,
}

impl DetectorOptions {
    /// Activations shared: what a deployment runs (the default).
    pub const SHARED: DetectorOptions = DetectorOptions {
        share_activations: true,
        fill_shared: None,
        weights_f16: false,
        encoder_sites_per_100_voxels: None,
        max_points: None,
    };
    /// Every tensor on its own buffer: the intermediates of the last frame stay readable
    /// ([`Detector::intermediate`], [`Detector::dump_intermediates`]), for debugging and parity tests.
    pub const DEBUG: DetectorOptions = DetectorOptions { share_activations: false, ..DetectorOptions::SHARED };

    /// These options with room for `max_points` points per frame.
    pub const fn with_max_points(self, max_points: usize) -> DetectorOptions {
        DetectorOptions { max_points: Some(max_points), ..self }
    }
}

impl Default for DetectorOptions {
    fn default() -> DetectorOptions {
        DetectorOptions::SHARED
    }
}

/// A rig to build a detector before its first frame: the config's cameras on a ring around the ego
/// origin, looking outwards, with a pinhole of focal length `W_src`. [`Detector::detect`] replaces it
/// by the first frame's calibration.
fn placeholder_rig(cfg: &Config) -> Result<CameraRig> {
    let c = &cfg.camera;
    let [h, w] = c.src_size_hw.map(|v| v as f64);
    let (post_rot, post_tran) = test_time_aug(c.src_size_hw, c.input_size_hw, c.resize_test);
    let n = c.names.len().max(1) as f64;
    let cams: Vec<CameraCalib> = (0..c.names.len())
        .map(|i| {
            let (s, co) = (std::f64::consts::TAU * i as f64 / n).sin_cos();
            // Columns: the camera's right, down and forward axes in the ego frame.
            let sensor2ego = [[s, 0.0, co, 0.0], [-co, 0.0, s, 0.0], [0.0, -1.0, 0.0, 1.5], [0.0, 0.0, 0.0, 1.0]];
            let intrinsics = [[w, 0.0, w / 2.0], [0.0, w, h / 2.0], [0.0, 0.0, 1.0]];
            CameraCalib { intrinsics, sensor2ego, post_rot, post_tran }
        })
        .collect();
    CameraRig::new(&cams, None)
}

/// The prepared detector for one config and weights on one device, with the camera rig of its last
/// frame.
///
/// ```no_run
/// use bevdilation::{Detector, DetectorOptions, FrameData};
///
/// let mut detector = Detector::from_files("model.json", "model.safetensors", DetectorOptions::default())?;
/// let frame = FrameData::read("frame_dir".as_ref(), detector.config())?;
/// for b in detector.detect(&frame)?.boxes {
///     println!("{} {:.2} at {:?}", b.label, b.score.unwrap_or(0.0), b.center);
/// }
/// # Ok::<(), bevdilation::Error>(())
/// ```
pub struct Detector {
    gpu: Arc<Gpu>,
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
    /// frame [`Detector::detect_raw`] runs under it (the key of its random draws).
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
    /// Loads the config (`configs/*.json`) and the weights (safetensors, official keys) and builds the
    /// detector on the preferred GPU adapter (`BEVDILATION_ADAPTER=<name substring>` picks another).
    pub fn from_files(
        config: impl AsRef<Path>,
        weights: impl AsRef<Path>,
        options: DetectorOptions,
    ) -> Result<Detector> {
        Detector::from_files_on(Arc::new(Gpu::new()?), config, weights, options)
    }

    /// [`Detector::from_files`] on `gpu` (several detectors can share one device).
    pub fn from_files_on(
        gpu: Arc<Gpu>,
        config: impl AsRef<Path>,
        weights: impl AsRef<Path>,
        options: DetectorOptions,
    ) -> Result<Detector> {
        let cfg = Config::load(config)?;
        let weights = Weights::load(weights, &cfg)?;
        Detector::with_weights(gpu, cfg, &weights, options)
    }

    /// The tiny model built into the crate ([`crate::model::tiny`]: the tiny config with its weights trained
    /// on synthetic scenes) on the preferred GPU adapter: a detector to try without any file.
    pub fn tiny(options: DetectorOptions) -> Result<Detector> {
        let cfg = super::tiny::config()?;
        let weights = super::tiny::weights(&cfg)?;
        Detector::with_weights(Arc::new(Gpu::new()?), cfg, &weights, options)
    }

    /// Builds the whole graph for `cfg` with `weights` (official keys) on `gpu`. The camera calibration
    /// comes with each frame (the first frame's replaces a placeholder rig: see
    /// [`FrameTiming::rig_rebuild_ms`]; [`Detector::with_rig`] builds for a known rig at once).
    pub fn with_weights(
        gpu: Arc<Gpu>,
        cfg: Config,
        weights: &dyn Params,
        options: DetectorOptions,
    ) -> Result<Detector> {
        let rig = placeholder_rig(&cfg)?;
        Detector::with_rig(gpu, cfg, weights, rig, options)
    }

    /// Builds the whole graph for `cfg` with `weights` (official keys) on `gpu`, prepared for the
    /// calibration `rig` (a frame with another calibration rebuilds the calibration-dependent parts).
    pub fn with_rig(
        gpu: Arc<Gpu>,
        cfg: Config,
        weights: &dyn Params,
        rig: CameraRig,
        options: DetectorOptions,
    ) -> Result<Detector> {
        let _building = build_lock();
        let gpu_arc = gpu;
        let gpu: &Gpu = &gpu_arc;
        let max_points = options.max_points.unwrap_or_else(|| cfg.lidar.max_points());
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
            gpu: gpu_arc.clone(),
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
            // The frame's kernels in recording order (the warp of detect_raw first). The images are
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
    /// calibration by [`Detector::detect`] and [`Detector::detect_raw`], frame by frame (a rebuilt rig,
    /// as any calibration change). [`Detector::detect_warped`] and [`Detector::detect_timed`] run the
    /// depth noise with the seed of the frame index [`Detector::detect_raw`] is at, and no misalignment.
    pub fn set_corruption(&mut self, corruption: Option<Corruption>) -> Result<()> {
        let _building = build_lock();
        let gpu_arc = self.gpu.clone();
        let gpu: &Gpu = &gpu_arc;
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

    /// The model configuration.
    pub fn config(&self) -> &Config {
        &self.cfg
    }
    /// The most points a frame may have.
    pub fn max_points(&self) -> usize {
        self.max_points
    }
    /// The device the detector runs on.
    pub fn gpu(&self) -> &Arc<Gpu> {
        &self.gpu
    }
    /// The calibration the kernels are prepared for.
    pub fn rig(&self) -> &CameraRig {
        &self.rig
    }

    /// The rig of `frame`: its cameras (in config order, as [`FrameData::read`] returns them) with the
    /// config's test-time augmentation, `sensor2keyego` through the per-camera `ego2global` (identity
    /// where a camera has none; no pose at all means identity poses). Singular or non-finite
    /// calibrations are an error naming the camera.
    pub fn frame_rig<'a>(&self, frame: impl Into<Frame<'a>>) -> Result<CameraRig> {
        Detector::rig_for(&self.cfg, frame)
    }

    /// [`Detector::frame_rig`] for `cfg` before a detector exists (to build one for a first frame).
    pub fn rig_for<'a>(cfg: &Config, frame: impl Into<Frame<'a>>) -> Result<CameraRig> {
        let frame = frame.into();
        let names = &cfg.camera.names;
        let named_wrong = frame.cameras.iter().zip(names).any(|(c, n)| c.name.is_some_and(|c| c != n));
        if frame.cameras.len() != names.len() || named_wrong {
            let got: Vec<&str> = frame.cameras.iter().map(|c| c.name.unwrap_or("(unnamed)")).collect();
            return Err(Error::Invalid(format!("the frame's cameras {got:?} are not the config's {names:?}")));
        }
        let c = &cfg.camera;
        let (post_rot, post_tran) = test_time_aug(c.src_size_hw, c.input_size_hw, c.resize_test);
        let mut cams = Vec::with_capacity(frame.cameras.len());
        for (c, name) in frame.cameras.iter().zip(names) {
            let cam = CameraCalib { intrinsics: c.intrinsics, sensor2ego: c.sensor2ego, post_rot, post_tran };
            cam.validate(&format!("camera {name}"))?;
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
    pub fn set_rig(&mut self, rig: CameraRig) -> Result<()> {
        let _building = build_lock();
        let gpu_arc = self.gpu.clone();
        let gpu: &Gpu = &gpu_arc;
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
    /// The `[Ncam, 3, H_in, W_in]` shape [`WarpedFrame::images`] must have.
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
    fn upload_points(&self, points: &[f32]) -> Result<()> {
        let gpu: &Gpu = &self.gpu;
        let n = self.check_points(points)?;
        if n > 0 {
            gpu.write(&self.points.view(0, &[n, self.cfg.lidar.point_features])?, points)?;
        }
        gpu.write(&self.point_count, &[n as u32])
    }

    /// Checks `frame` and writes it into the input buffers; returns its number of points.
    fn upload(&self, frame: &WarpedFrame) -> Result<usize> {
        let gpu: &Gpu = &self.gpu;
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
        self.upload_points(frame.points)?;
        gpu.write(&self.camera.images, frame.images)?;
        Ok(n)
    }

    /// Runs a frame with pre-warped images: the inputs written into the prepared buffers, every kernel
    /// in one submission, then the one readback of the kept boxes (`final.*`) with the frame's
    /// [`FrameReport`] in [`Detections::report`]. Zero points run the camera path alone (no voxels;
    /// the SVDB may still add voxels from the image foreground). Points with a NaN/Inf value or
    /// outside the range are dropped and counted; more points than [`Detector::max_points`] are an
    /// error (never truncated). The calibration is the prepared rig's.
    pub fn detect_warped(&self, frame: &WarpedFrame) -> Result<Detections> {
        let n = self.upload(frame)?;
        self.gpu.run(&self.kernels())?;
        self.read_frame(n as u32)
    }

    /// Parses the readback buffer: the report words, then the detections.
    fn read_frame(&self, points: u32) -> Result<Detections> {
        let words = self.frame_readback.read(&self.gpu)?;
        let (report, detections) = words.split_at(self.report_words);
        let mut d = Detections::from_words(detections)?;
        d.report =
            FrameReport { non_finite_outputs: d.report.non_finite_outputs, ..FrameReport::from_words(points, report) };
        Ok(d)
    }

    /// Runs a frame ([`FrameData`] from disk, or a [`Frame`] from memory) and returns its detections
    /// as named boxes, scores descending, with the frame's report and timing: [`Detector::detect_raw`]
    /// with the boxes named by the config's classes.
    pub fn detect<'a>(&mut self, frame: impl Into<Frame<'a>>) -> Result<FrameOutput> {
        let (det, timing) = self.detect_raw(frame)?;
        Ok(FrameOutput { boxes: Box3d::from_detections(&det, &self.cfg.classes)?, report: det.report, timing })
    }

    /// Runs a frame and returns the raw readback (boxes as 9 numbers, scores and label ids in the
    /// detector's order, the [`FrameReport`]): the frame's rig (see [`Detector::frame_rig`]) replaces
    /// the prepared one when it differs ([`Detector::set_rig`]); points and the packed 8-bit images
    /// are uploaded; the image warp and every kernel of [`Detector::kernels`] run in one submission;
    /// one readback of the detections. Agrees bit for bit with [`Detector::detect_warped`] on the same
    /// images warped by `reference::image_warp`. A refused frame changes nothing.
    pub fn detect_raw<'a>(&mut self, frame: impl Into<Frame<'a>>) -> Result<(Detections, FrameTiming)> {
        let frame = frame.into();
        let mut timing = FrameTiming::default();
        let t = Instant::now();
        let index = self.corruption_frame;
        let rig = match &self.corruption {
            Some(c) => c.misalign_rig(&self.frame_rig(frame.clone())?, index)?,
            None => self.frame_rig(frame.clone())?,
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
        let n = self.check_points(frame.points)?;
        let images: Vec<RgbView> = frame.cameras.iter().map(|c| c.image).collect();
        self.warp.check(&images)?;
        if rig != self.rig {
            self.set_rig(rig)?;
            timing.rig_rebuild_ms = t.elapsed().as_secs_f64() * 1e3;
        }
        let t = Instant::now();
        if let Some(c) = &self.corruption {
            if c.depth_noise.is_some() {
                self.camera.write_noise_seed(&self.gpu, c.frame_seed(index))?;
            }
            self.corruption_frame += 1;
        }
        self.upload_points(frame.points)?;
        self.warp.upload(&self.gpu, &images)?;
        timing.upload_ms = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let mut ks = vec![&self.warp_kernel];
        ks.extend(self.kernels());
        self.gpu.run(&ks)?;
        let det = self.read_frame(n as u32)?;
        timing.gpu_ms = t.elapsed().as_secs_f64() * 1e3;
        Ok((det, timing))
    }

    /// [`Detector::detect_warped`] with GPU timestamps around every run of [`Detector::stages`] inside
    /// the one submission (when the adapter has them): the same kernels, one readback for the
    /// detections; read the stage times afterwards with [`TimedRun::read`].
    pub fn detect_timed(&self, frame: &WarpedFrame) -> Result<(Detections, Option<TimedRun>)> {
        let n = self.upload(frame)?;
        let stages = self.stages();
        let segments: Vec<&[&Kernel]> = stages.iter().map(|(_, ks)| ks.as_slice()).collect();
        let timed = self.gpu.run_timed(&segments)?;
        Ok((self.read_frame(n as u32)?, timed))
    }

    /// The last frame's voxelization counters (points outside the range, non-finite, voxels over
    /// `max_voxels`, ...): a host sync, for reports and tests, not the frame path.
    pub fn voxel_stats(&self) -> Result<VoxelStats> {
        let gpu: &Gpu = &self.gpu;
        self.check_readable("voxel_stats")?;
        self.voxelize.read_stats(gpu)
    }

    /// Every proposal of the last frame before the `post_center_range` filter (`head.boxes`,
    /// `head.scores`, `head.labels`) and whether the filter keeps it (`head.keep`): a second
    /// readback, for tests and debugging.
    pub fn proposals(&self) -> Result<(Detections, Vec<bool>)> {
        let gpu: &Gpu = &self.gpu;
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

    /// The named intermediate of the last frame as f32 values and its shape (integer
    /// tensors converted: coordinates, masks and keys below 2^24 are exact). Sparse tensors hold their
    /// valid rows only (reading the device count is a host sync: for tests and debugging).
    pub fn intermediate(&self, name: &str) -> Result<(Vec<f32>, Vec<usize>)> {
        let t = self.host_intermediate(name)?;
        Ok((t.to_f32(), t.shape))
    }

    /// [`Detector::intermediate`] in the tensor's own type: f32, or i32 for the integer tensors (u32
    /// masks, counts and keys are below 2^31). Rows in the detector's order.
    pub fn host_intermediate(&self, name: &str) -> Result<HostTensor> {
        let gpu: &Gpu = &self.gpu;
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

    /// Every named intermediate of the last frame (docs/model.md §7) as host tensors,
    /// as `--dump` writes them: sparse tensors with their valid rows only, sorted by their `(b, z, y, x)`
    /// coordinates; `svdb.coords` (= `svdb.input_coords`: the refinement keeps the voxels); every
    /// proposal before the range filter (`head.boxes [P, 9]`, `head.scores`, `head.labels`,
    /// `head.keep`), the kept ones (`final.boxes/scores/labels`) and the scalars
    /// `lidar.points_in_range` and `svdb.num_added`. Host syncs: for debugging.
    pub fn host_intermediates(&self) -> Result<Vec<HostTensor>> {
        let gpu: &Gpu = &self.gpu;
        let mut out = Vec::new();
        let mut orders: Vec<(String, Vec<usize>)> = Vec::new();
        for n in &self.named() {
            let mut t = self.host_intermediate(&n.name)?;
            if let Some((_, coords)) = &n.count {
                if !orders.iter().any(|(c, _)| c == coords) {
                    let order = coords_order(&self.host_intermediate(coords)?)?;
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
        let (all, keep) = self.proposals()?;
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
        let det = self.read_frame(0)?;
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
    pub fn dump_intermediates(&self, path: &std::path::Path) -> Result<Vec<String>> {
        let tensors = self.host_intermediates()?;
        write_safetensors(path, &tensors)?;
        Ok(tensors.into_iter().map(|t| t.name).collect())
    }
}
