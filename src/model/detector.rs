//! The whole BEVDilation graph (ARCHITECTURE.md §1-§6) wired from the model blocks: camera branch
//! (`img.*`), voxelization and the sparse encoder (`lidar.*`), SVDB (`svdb.*`), SBDB (`sbdb.*`) and
//! the DAL head (`head.*`, `final.*`).
//!
//! [`Detector::new`] builds everything once (pipelines, weights, buffers, bind groups) against fixed
//! input buffers: points `[max_points, F]` with a device point count, and the warped images.
//! [`Detector::detect`] writes a frame into those buffers, runs every block's kernels in ONE
//! submission and reads back only the detections (one download). Every data-dependent size (points,
//! voxels, encoder sites, dilated voxels, kept boxes) stays on the GPU as a device count: there is no
//! other host sync in a frame.

use crate::error::{shape_err, Result};
use crate::gpu::{DType, Gpu, Kernel, Tensor, TimedRun};
use crate::model::camera::{CameraBranch, CameraKernels, CameraRig};
use crate::model::config::Config;
use crate::model::head::{Head, HeadRun};
use crate::model::params::Params;
use crate::model::profile::Stage;
use crate::model::sbdb::{Sbdb, SbdbCascadeRun};
use crate::model::sparse_encoder::SparseEncoder;
use crate::model::svdb::{Svdb, SvdbRun};
use crate::ops::box_decode::{Detections, ROW};
use crate::ops::voxelize::{VoxelStats, Voxelize, VoxelizeDesc};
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

/// A named intermediate: the tensor and, for sparse tensors, the device count of its valid rows.
struct Named {
    name: String,
    tensor: Tensor,
    count: Option<Tensor>,
}

/// Appends `ks` to the last run when it is of `stage`, else starts a run.
fn push_run<'a>(runs: &mut Vec<(Stage, Vec<&'a Kernel>)>, stage: Stage, ks: Vec<&'a Kernel>) {
    match runs.last_mut() {
        Some((last, run)) if *last == stage => run.extend(ks),
        _ if ks.is_empty() => {}
        _ => runs.push((stage, ks)),
    }
}

/// The prepared detector for one config, weights and camera rig.
pub struct Detector {
    cfg: Config,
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
    _head: Head,
    head_run: HeadRun,
    named: Vec<Named>,
}

impl Detector {
    /// Builds the whole graph for `cfg` with `weights` (official keys), the calibration `rig` and up to
    /// `max_points` points per frame.
    pub fn new(gpu: &Gpu, cfg: Config, weights: &dyn Params, rig: CameraRig, max_points: usize) -> Result<Detector> {
        let f = cfg.lidar.point_features;
        let points = gpu.zeros(&[max_points.max(1), f], DType::F32)?;
        let point_count = gpu.zeros(&[1], DType::U32)?;

        let camera = CameraBranch::new(gpu, &cfg, weights, &rig)?;
        let camera_run = camera.kernels(gpu, &points, Some(&point_count))?;

        let voxelize = Voxelize::new(gpu, &VoxelizeDesc::from_config(&cfg), max_points.max(1))?;
        let voxelize_run = voxelize.kernels(gpu, &points, Count::Device(&point_count))?;
        let voxel_count = voxelize.count();
        let encoder = SparseEncoder::new(
            gpu,
            &cfg,
            weights,
            voxelize.coords(),
            voxelize.features(),
            Count::Device(&voxel_count),
        )?;
        let bev = match encoder.outputs().last() {
            Some((name, t)) if name == "encoder_bev" => t.clone(),
            _ => return shape_err(OP, "the sparse encoder has no encoder_bev output"),
        };

        let svdb = Svdb::load(gpu, weights, &cfg)?;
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
        let sbdb = Sbdb::load(gpu, weights, &cfg)?;
        let last = sbdb.layers.last().expect("Sbdb::load rejects zero layers");
        let bev_shape = svdb_run.bev.shape();
        let sbdb_out = gpu.zeros(&[last.channels, bev_shape[1], bev_shape[2]], DType::F32)?;
        let sbdb_run = sbdb.kernels(gpu, &svdb_run.bev, &camera.bev, &sbdb_out)?;
        let head = Head::load(gpu, weights, &cfg)?;
        let head_run = head.kernels(gpu, &sbdb_out, &camera.bev, &camera.fpn, &rig.keyego)?;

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
        dense("sbdb.out", &sbdb_out);
        dense("head.shared_feat", &head_run.shared_feat);
        dense("head.dense_fuse_feat", &head_run.dense_fuse_feat);
        dense("head.dense_heatmap", &head_run.dense_heatmap);
        let mut sparse = |name: &str, t: &Tensor, count: &Tensor| {
            named.push(Named { name: name.to_string(), tensor: t.clone(), count: Some(count.clone()) })
        };
        sparse("lidar.voxel_coords", voxelize.coords(), &voxel_count);
        sparse("lidar.voxel_features", voxelize.features(), &voxel_count);
        sparse("lidar.voxel_num_points", voxelize.num_points(), &voxel_count);
        for (name, t) in encoder.outputs() {
            sparse(&format!("lidar.{name}_coords"), &t.coords, &t.count);
            sparse(&format!("lidar.{name}_features"), &t.features, &t.count);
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
            sparse(&format!("svdb.{name}"), t, &n);
        }
        Ok(Detector {
            cfg,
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
            _head: head,
            head_run,
            named,
        })
    }

    pub fn config(&self) -> &Config {
        &self.cfg
    }
    pub fn max_points(&self) -> usize {
        self.max_points
    }
    /// The `[Ncam, 3, H_in, W_in]` shape [`Frame::images`] must have.
    pub fn image_shape(&self) -> &[usize] {
        self.camera.images.shape()
    }

    /// Every kernel of a frame in execution order (one submission): camera branch, voxelization,
    /// sparse encoder, SVDB, SBDB, head.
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
        runs
    }

    /// Checks `frame` and writes it into the input buffers.
    fn upload(&self, gpu: &Gpu, frame: &Frame) -> Result<()> {
        let f = self.cfg.lidar.point_features;
        if !frame.points.len().is_multiple_of(f) {
            return shape_err(OP, format!("{} point values are not rows of {f} features", frame.points.len()));
        }
        let n = frame.points.len() / f;
        if n > self.max_points {
            return shape_err(OP, format!("{n} points exceed the prepared max_points {}", self.max_points));
        }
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
        if n > 0 {
            gpu.write(&self.points.view(0, &[n, f])?, frame.points)?;
        }
        gpu.write(&self.point_count, &[n as u32])?;
        gpu.write(&self.camera.images, frame.images)
    }

    /// Runs the frame: the inputs written into the prepared buffers, every kernel in one submission,
    /// then the one readback of the kept boxes (`final.*`). Zero points run the camera path alone
    /// (no voxels; the SVDB may still add voxels from the image foreground).
    pub fn detect(&self, gpu: &Gpu, frame: &Frame) -> Result<Detections> {
        self.upload(gpu, frame)?;
        gpu.run(&self.kernels())?;
        self.head_run.read_detections(gpu)
    }

    /// [`Detector::detect`] with GPU timestamps around every run of [`Detector::stages`] inside the
    /// one submission (when the adapter has them): the same kernels, one readback for the detections;
    /// read the stage times afterwards with [`TimedRun::read`].
    pub fn detect_timed(&self, gpu: &Gpu, frame: &Frame) -> Result<(Detections, Option<TimedRun>)> {
        self.upload(gpu, frame)?;
        let stages = self.stages();
        let segments: Vec<&[&Kernel]> = stages.iter().map(|(_, ks)| ks.as_slice()).collect();
        let timed = gpu.run_timed(&segments)?;
        Ok((self.head_run.read_detections(gpu)?, timed))
    }

    /// Everything the last frame dropped for want of room, by what dropped it (all 0 in a sound
    /// frame): voxels over `max_voxels` and their points, output sites past each strided encoder
    /// map's capacity, SVDB voxels past its capacity. Host syncs: for reports and tests.
    pub fn overflow(&self, gpu: &Gpu) -> Result<Vec<(String, u64)>> {
        let v = self.voxel_stats(gpu)?;
        let mut out = vec![
            ("voxels over max_voxels".to_string(), v.voxels_over_capacity as u64),
            ("points in dropped voxels".to_string(), v.points_in_dropped_voxels as u64),
        ];
        for (i, t) in self.encoder.dropped().iter().enumerate() {
            out.push((format!("sites past strided map {i}'s capacity"), gpu.download::<u32>(t)?[0] as u64));
        }
        out.push(("SVDB voxels past capacity".to_string(), self.svdb_run.read_stats(gpu)?.over_capacity as u64));
        Ok(out)
    }

    /// The last frame's voxelization counters (points outside the range, non-finite, voxels over
    /// `max_voxels`, ...): a host sync, for reports and tests, not the frame path.
    pub fn voxel_stats(&self, gpu: &Gpu) -> Result<VoxelStats> {
        self.voxelize.read_stats(gpu)
    }

    /// Every proposal of the last frame before the `post_center_range` filter (`head.boxes`,
    /// `head.scores`, `head.labels`) and whether the filter keeps it (`head.keep`): a second
    /// readback, for tests and debugging.
    pub fn proposals(&self, gpu: &Gpu) -> Result<(Detections, Vec<bool>)> {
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

    /// The names [`Detector::intermediate`] reads (ARCHITECTURE.md §7).
    pub fn intermediate_names(&self) -> Vec<&str> {
        self.named.iter().map(|n| n.name.as_str()).collect()
    }

    /// The named intermediate of the last [`Detector::detect`] as f32 values and its shape (integer
    /// tensors converted: coordinates, masks and keys below 2^24 are exact). Sparse tensors hold their
    /// valid rows only (reading the device count is a host sync: for tests and debugging).
    pub fn intermediate(&self, gpu: &Gpu, name: &str) -> Result<(Vec<f32>, Vec<usize>)> {
        let Some(n) = self.named.iter().find(|n| n.name == name) else {
            return shape_err(OP, format!("no intermediate `{name}`; known: {}", self.intermediate_names().join(", ")));
        };
        let mut t = n.tensor.clone();
        if let Some(count) = &n.count {
            let rows = (gpu.download::<u32>(count)?[0] as usize).min(t.shape()[0]);
            let mut shape = t.shape().to_vec();
            shape[0] = rows;
            t = t.view(0, &shape)?;
        }
        let values = match t.dtype() {
            DType::F32 => gpu.download::<f32>(&t)?,
            DType::I32 => gpu.download::<i32>(&t)?.into_iter().map(|v| v as f32).collect(),
            DType::U32 => gpu.download::<u32>(&t)?.into_iter().map(|v| v as f32).collect(),
            other => return shape_err(OP, format!("`{name}` is {other:?}")),
        };
        Ok((values, t.shape().to_vec()))
    }
}
