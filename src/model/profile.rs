//! The frame profile behind `bevdilation bench`: per stage GPU milliseconds (GPU
//! timestamps around each stage inside the frame's one submission), share of the frame, FLOPs and
//! achieved GFLOP/s; plus wall time per frame, frames/s, peak GPU memory and host syncs per frame.
//! Also the synthetic inputs the bench runs on: a structured LiDAR sweep and random camera images on a
//! nuScenes-like ring of cameras, for any config.
//!
//! FLOPs are 2 x multiply-adds of what the kernels execute ([`crate::gpu::Flops`]): convolutions and
//! GEMMs over their full shapes (the SVDB's Linear layers over their capacity rows), sparse
//! convolutions over every tap of every active output site (the device count of the frame, read after
//! it), deformable sampling as 5 multiply-adds per output value and point. Element-wise passes,
//! normalisations, sorting, hashing, scans and the selective scan are not counted.

use std::fmt;
use std::time::Instant;

use crate::calib::{test_time_aug, CameraCalib};
use crate::error::Result;
use crate::gpu::{Flops, Gpu, Kernel};
use crate::model::camera::CameraRig;
use crate::model::config::Config;
use crate::model::detector::{Detector, WarpedFrame};
use crate::model::report::FrameReport;
use crate::types::Rng;

pub use super::stage::Stage;

/// The executed FLOPs of `k` in the last frame (reads a device row count for [`Flops::PerRow`]).
pub fn kernel_flops(gpu: &Gpu, k: &Kernel) -> Result<u64> {
    Ok(match k.flops() {
        Flops::Uncounted => 0,
        Flops::Fixed(f) => *f,
        Flops::PerRow { per_row, rows, max_rows } => {
            let n = gpu.download::<u32>(&rows.view(0, &[1])?)?[0] as u64;
            per_row * n.min(*max_rows)
        }
    })
}

/// One stage of a [`Profile`].
#[derive(Clone, Debug)]
pub struct StageProfile {
    pub stage: Stage,
    /// Kernels per frame.
    pub kernels: usize,
    /// GPU milliseconds per frame (mean over the frames).
    pub gpu_ms: f64,
    /// Share of the summed stage times.
    pub share: f64,
    /// FLOPs per frame (see the module notes).
    pub flops: u64,
}

impl StageProfile {
    /// Achieved GFLOP/s (0 for a stage without counted FLOPs or time).
    pub fn gflops(&self) -> f64 {
        if self.gpu_ms > 0.0 {
            self.flops as f64 / (self.gpu_ms * 1e6)
        } else {
            0.0
        }
    }
}

/// What `bevdilation bench` prints.
#[derive(Clone, Debug)]
pub struct Profile {
    pub adapter: String,
    pub config: String,
    /// Stage times from GPU timestamps inside the frame's submission; false: from the host clock
    /// around each stage submitted alone after the frame (the adapter lacks TIMESTAMP_QUERY).
    pub timestamps: bool,
    pub warmup: usize,
    pub frames: usize,
    pub points: usize,
    /// Every [`Stage::ALL`] in order.
    pub stages: Vec<StageProfile>,
    /// Wall milliseconds per frame: upload, the one submission, the detections' readback.
    pub wall_ms: f64,
    /// Submissions and host syncs per frame (the timestamp readback of a profiled frame excluded).
    pub submissions_per_frame: f64,
    pub syncs_per_frame: f64,
    /// The most bytes of storage tensors alive at once since the GPU was opened (building included).
    pub peak_bytes: u64,
    /// Storage bytes alive after the frames (weights, activations, maps).
    pub live_bytes: u64,
    /// Detections of the last frame.
    pub detections: usize,
    /// What the last frame lost (points out of range or non-finite, voxels or sites over capacity).
    pub report: FrameReport,
    /// The engine's own GEMM rate in the same process ([`gemm_gflops`], set by the caller): with it
    /// each stage's GFLOP/s is also shown as a share of it (model FLOP utilisation).
    pub gemm_gflops: Option<f64>,
}

impl Profile {
    /// Runs `warmup` unprofiled frames, then `frames` (at least 1) profiled frames of `frame`.
    pub fn measure(detector: &Detector, frame: &WarpedFrame, warmup: usize, frames: usize) -> Result<Profile> {
        let gpu: &Gpu = detector.gpu();
        let frames = frames.max(1);
        for _ in 0..warmup {
            detector.detect_warped(frame)?;
        }
        let stages = detector.stages();
        let mut ms = vec![0.0f64; Stage::ALL.len()];
        let (mut wall, mut syncs, mut submissions, mut detections) = (0.0, 0, 0, 0);
        let mut report = FrameReport::default();
        let mut timestamps = gpu.has_timestamps();
        for _ in 0..frames {
            let before = gpu.counters();
            let t = Instant::now();
            let (det, timed) = detector.detect_timed(frame)?;
            wall += t.elapsed().as_secs_f64() * 1e3;
            let c = gpu.counters() - before;
            (syncs, submissions, detections) = (syncs + c.syncs, submissions + c.submissions, det.scores.len());
            report = det.report;
            match timed {
                Some(timed) => {
                    for ((stage, _), t) in stages.iter().zip(timed.read(gpu)?) {
                        ms[*stage as usize] += t;
                    }
                }
                None => {
                    timestamps = false;
                    gpu.sync()?;
                    for (stage, ks) in &stages {
                        let t = Instant::now();
                        gpu.run(ks)?;
                        gpu.sync()?;
                        ms[*stage as usize] += t.elapsed().as_secs_f64() * 1e3;
                    }
                }
            }
        }
        let n = frames as f64;
        let total: f64 = ms.iter().sum::<f64>() / n;
        let mut out = Vec::new();
        for stage in Stage::ALL {
            let (mut kernels, mut flops) = (0, 0);
            for (_, ks) in stages.iter().filter(|(s, _)| *s == stage) {
                kernels += ks.len();
                for k in ks {
                    flops += kernel_flops(gpu, k)?;
                }
            }
            let gpu_ms = ms[stage as usize] / n;
            let share = if total > 0.0 { gpu_ms / total } else { 0.0 };
            out.push(StageProfile { stage, kernels, gpu_ms, share, flops });
        }
        let c = gpu.counters();
        Ok(Profile {
            adapter: format!("{} ({:?})", gpu.info().name, gpu.info().backend),
            config: detector.config().name.clone(),
            timestamps,
            warmup,
            frames,
            points: frame.points.len() / detector.config().lidar.point_features.max(1),
            stages: out,
            wall_ms: wall / n,
            submissions_per_frame: submissions as f64 / n,
            syncs_per_frame: syncs as f64 / n,
            peak_bytes: c.peak_bytes,
            live_bytes: c.live_bytes,
            detections,
            report,
            gemm_gflops: None,
        })
    }

    /// Summed stage GPU milliseconds per frame.
    pub fn gpu_ms(&self) -> f64 {
        self.stages.iter().map(|s| s.gpu_ms).sum()
    }
    pub fn flops(&self) -> u64 {
        self.stages.iter().map(|s| s.flops).sum()
    }
    pub fn fps(&self) -> f64 {
        1e3 / self.wall_ms
    }
}

impl fmt::Display for Profile {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{} on {}, {} points, {} profiled frame(s) after {} warm-up frame(s)",
            self.config, self.adapter, self.points, self.frames, self.warmup
        )?;
        let clock = if self.timestamps { "GPU timestamps" } else { "host clock per stage (no TIMESTAMP_QUERY)" };
        writeln!(f, "stage times: {clock}")?;
        if let Some(g) = self.gemm_gflops {
            writeln!(f, "of GEMM: GFLOP/s over the engine's own GEMM 1024^3 in this process, {g:.2} GFLOP/s")?;
        }
        let of_gemm = |gflops: f64, flops: u64| match self.gemm_gflops {
            Some(g) if flops > 0 => format!("{:>7.0}%", 100.0 * gflops / g),
            _ => String::new(),
        };
        writeln!(
            f,
            "{:<16} {:>8} {:>11} {:>7} {:>12} {:>9}{}",
            "stage",
            "kernels",
            "GPU ms",
            "share",
            "GFLOP",
            "GFLOP/s",
            if self.gemm_gflops.is_some() { "  of GEMM" } else { "" }
        )?;
        for s in &self.stages {
            writeln!(
                f,
                "{:<16} {:>8} {:>11.2} {:>6.1}% {:>12.3} {:>9.2}{}",
                s.stage.name(),
                s.kernels,
                s.gpu_ms,
                100.0 * s.share,
                s.flops as f64 * 1e-9,
                s.gflops(),
                of_gemm(s.gflops(), s.flops)
            )?;
        }
        let total = self.gpu_ms();
        let gflops = if total > 0.0 { self.flops() as f64 / (total * 1e6) } else { 0.0 };
        let kernels: usize = self.stages.iter().map(|s| s.kernels).sum();
        writeln!(
            f,
            "{:<16} {:>8} {:>11.2} {:>6.1}% {:>12.3} {:>9.2}{}",
            "total",
            kernels,
            total,
            100.0,
            self.flops() as f64 * 1e-9,
            gflops,
            of_gemm(gflops, self.flops())
        )?;
        writeln!(f, "wall time per frame: {:.1} ms ({:.3} frames/s)", self.wall_ms, self.fps())?;
        writeln!(
            f,
            "host<->device per frame: {} submission(s), {} sync(s)",
            self.submissions_per_frame, self.syncs_per_frame
        )?;
        writeln!(
            f,
            "GPU memory (storage tensors): peak {:.1} MiB, live after the frames {:.1} MiB",
            self.peak_bytes as f64 / (1 << 20) as f64,
            self.live_bytes as f64 / (1 << 20) as f64
        )?;
        writeln!(f, "detections kept: {}", self.detections)?;
        let lost = self.report.warnings();
        if lost.is_empty() {
            write!(f, "frame report: nothing dropped")
        } else {
            write!(f, "frame report: {}", lost.join("; "))
        }
    }
}

/// One kind of kernel of a frame (its stage and label, which names the op and its shape) in a
/// [`KernelTable`]: the calls per frame and their summed GPU time and FLOPs.
#[derive(Clone, Debug)]
pub struct KernelRow {
    pub stage: Stage,
    pub label: String,
    pub calls: usize,
    pub gpu_ms: f64,
    pub flops: u64,
}

/// Where a frame's GPU time goes, kernel by kernel (`bevdilation bench --kernels N`): every kernel
/// of the frame run once more in order (the frame's inputs are still on the GPU, so it recomputes the
/// same frame), each in its own pass between timestamps, grouped by stage and label.
#[derive(Clone, Debug)]
pub struct KernelTable {
    /// By GPU time, largest first.
    pub rows: Vec<KernelRow>,
    /// Summed GPU ms of every kernel (more than the stage total of [`Profile`]: a pass per kernel).
    pub total_ms: f64,
    /// The engine's own GEMM rate measured in the same process ([`gemm_gflops`]), for the ratio column.
    pub gemm_gflops: Option<f64>,
}

impl KernelTable {
    /// Profiles the kernels of `detector`'s last frame (run a frame first).
    pub fn measure(detector: &Detector) -> Result<KernelTable> {
        let gpu: &Gpu = detector.gpu();
        let stages = detector.stages();
        let kernels: Vec<&Kernel> = stages.iter().flat_map(|(_, ks)| ks.iter().copied()).collect();
        let times = gpu.run_profiled(&kernels)?;
        let mut rows: Vec<KernelRow> = Vec::new();
        let mut at = std::collections::HashMap::new();
        let mut i = 0;
        for (stage, ks) in &stages {
            for k in ks {
                let t = &times[i];
                i += 1;
                let flops = kernel_flops(gpu, k)?;
                let j = *at.entry((*stage, k.label.clone())).or_insert_with(|| {
                    rows.push(KernelRow { stage: *stage, label: k.label.clone(), calls: 0, gpu_ms: 0.0, flops: 0 });
                    rows.len() - 1
                });
                rows[j].calls += 1;
                rows[j].gpu_ms += t.ms;
                rows[j].flops += flops;
            }
        }
        rows.sort_by(|a, b| b.gpu_ms.total_cmp(&a.gpu_ms));
        let total_ms = rows.iter().map(|r| r.gpu_ms).sum();
        Ok(KernelTable { rows, total_ms, gemm_gflops: None })
    }

    /// Prints the `n` rows with the most GPU time.
    pub fn display(&self, n: usize) -> String {
        let mut out = format!(
            "kernels by GPU time (each in its own pass; {:.1} ms in all){}\n",
            self.total_ms,
            match self.gemm_gflops {
                Some(g) => format!("; \"of GEMM\" = GFLOP/s / the engine's GEMM 1024^3 ({g:.2} GFLOP/s)"),
                None => String::new(),
            }
        );
        out += &format!(
            "{:<15} {:<58} {:>5} {:>10} {:>6} {:>9} {:>8} {:>7}\n",
            "stage", "kernel", "calls", "GPU ms", "share", "GFLOP", "GFLOP/s", "of GEMM"
        );
        for r in self.rows.iter().take(n) {
            let gflops = if r.gpu_ms > 0.0 { r.flops as f64 / (r.gpu_ms * 1e6) } else { 0.0 };
            let of_gemm = match self.gemm_gflops {
                Some(g) if r.flops > 0 => format!("{:.0}%", 100.0 * gflops / g),
                _ => String::new(),
            };
            let label = match r.label.chars().count() {
                n if n > 58 => format!("{}...", r.label.chars().take(55).collect::<String>()),
                _ => r.label.clone(),
            };
            out += &format!(
                "{:<15} {:<58} {:>5} {:>10.2} {:>5.1}% {:>9.3} {:>8.2} {:>7}\n",
                r.stage.name(),
                label,
                r.calls,
                r.gpu_ms,
                100.0 * r.gpu_ms / self.total_ms.max(1e-9),
                r.flops as f64 * 1e-9,
                gflops,
                of_gemm
            );
        }
        out
    }
}

/// The engine's GEMM rate on this adapter, `n x n x n` on the default core, the median of `reps`
/// runs (GPU timestamps where the adapter has them, else host time around a lone submission): the
/// denominator of the model FLOP utilisation that `bench` prints beside the stages.
pub fn gemm_gflops(gpu: &Gpu, n: usize, reps: usize) -> Result<f64> {
    use crate::gpu::DType;
    use crate::ops::gemm::{gemm, GemmDesc};
    use crate::ops::matmul::Epilogue;
    let mut rng = Rng::new(n as u64);
    let a = gpu.upload(&rng.vec(n * n, -1.0, 1.0), &[n, n])?;
    let b = gpu.upload(&rng.vec(n * n, -1.0, 1.0), &[n, n])?;
    let c = gpu.zeros(&[n, n], DType::F32)?;
    let k = gemm(gpu, &a, &b, &c, &GemmDesc::default(), &Epilogue::default())?;
    gpu.run(&[&k])?; // compiles and warms the pipeline
    let mut ms: Vec<f64> = (0..reps.max(1)).map(|_| Ok(gpu.run_profiled(&[&k])?[0].ms)).collect::<Result<_>>()?;
    ms.sort_by(f64::total_cmp);
    Ok(2.0 * (n * n * n) as f64 / (ms[ms.len() / 2] * 1e6))
}

/// The nuScenes-like rig of the synthetic scenes ([`crate::synth::rig`]: nuScenes' mounting positions,
/// headings and intrinsics scaled to the source size) with the config's test-time resize and crop.
pub fn synthetic_cameras(cfg: &Config) -> Result<Vec<CameraCalib>> {
    let cam = &cfg.camera;
    let (post_rot, post_tran) = test_time_aug(cam.src_size_hw, cam.input_size_hw, cam.resize_test);
    Ok(crate::synth::rig(&cam.names, cam.src_size_hw)?
        .into_iter()
        .map(|c| CameraCalib { intrinsics: c.intrinsics, sensor2ego: c.sensor2ego, post_rot, post_tran })
        .collect())
}

/// A synthetic frame for a config: points and warped images (see [`SyntheticFrame::new`]).
#[derive(Clone, Debug)]
pub struct SyntheticFrame {
    pub points: Vec<f32>,
    pub images: Vec<f32>,
    pub image_shape: [usize; 4],
    pub cameras: Vec<CameraCalib>,
}

impl SyntheticFrame {
    /// `n` points in `cfg`'s point range, as a spinning LiDAR 1.8 m up would see a street: 60 % on
    /// 32 beams hitting the ground (z = 0) or, for the upper beams, walls 60-95 % of the range away,
    /// 25 % on the faces of 60 car- to truck-sized boxes, 15 % uniform in the range (vegetation,
    /// noise); features x, y, z, intensity 0..255, time lag 0..0.5 s (extra features uniform 0..1).
    /// Images uniform in 0..255 at the network input size, one per camera of [`synthetic_cameras`].
    pub fn new(cfg: &Config, n: usize, seed: u64) -> Result<SyntheticFrame> {
        if n > crate::frame::MAX_POINTS {
            return Err(crate::Error::Invalid(format!(
                "{n} synthetic points exceed the limit {} points per frame",
                crate::frame::MAX_POINTS
            )));
        }
        let mut rng = Rng::new(seed);
        let r = cfg.lidar.point_cloud_range.map(|v| v as f32);
        let f = cfg.lidar.point_features;
        let (lo, hi) = ([r[0], r[1], r[2]], [r[3], r[4], r[5]]);
        let reach = hi[0].abs().min(hi[1].abs()).min(lo[0].abs()).min(lo[1].abs());
        let clamp = |v: f32, a: usize| v.clamp(lo[a], hi[a] - 1e-3);
        let boxes: Vec<[f32; 6]> = (0..60)
            .map(|_| {
                let (d, a) = (rng.uniform(3.0, 0.9 * reach), rng.uniform(-std::f32::consts::PI, std::f32::consts::PI));
                [d * a.cos(), d * a.sin(), rng.uniform(1.6, 3.0), rng.uniform(4.0, 10.0), rng.uniform(1.5, 3.5), a]
            })
            .collect();
        let mut points = Vec::with_capacity(n * f);
        for i in 0..n {
            let u = i as f32 / n.max(1) as f32;
            let xyz = if u < 0.6 {
                let beam = rng.below(32) as f32;
                let elev = (-30.0 + 40.0 * beam / 31.0f32).to_radians();
                let az = rng.uniform(-std::f32::consts::PI, std::f32::consts::PI);
                let ground = if elev < -0.01 { 1.8 / (-elev).tan() } else { f32::INFINITY };
                let wall = rng.uniform(0.6, 0.95) * reach;
                let d = ground.min(wall);
                let z = if d == ground { rng.uniform(-0.05, 0.05) } else { 1.8 + d * elev.tan() };
                [d * az.cos(), d * az.sin(), z]
            } else if u < 0.85 {
                let [cx, cy, h, l, w, yaw] = boxes[rng.below(boxes.len() as u64) as usize];
                let (s, t) = (rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5));
                let (bx, by) = match rng.below(4) {
                    0 => (0.5 * l, t * w),
                    1 => (-0.5 * l, t * w),
                    2 => (s * l, 0.5 * w),
                    _ => (s * l, -0.5 * w),
                };
                let (c, sn) = (yaw.cos(), yaw.sin());
                [cx + c * bx - sn * by, cy + sn * bx + c * by, rng.uniform(0.0, h)]
            } else {
                [rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1]), rng.uniform(lo[2], hi[2])]
            };
            points.extend([clamp(xyz[0], 0), clamp(xyz[1], 1), clamp(xyz[2], 2)]);
            for k in 3..f {
                points.push(match k {
                    3 => rng.uniform(0.0, 255.0).floor(),
                    4 => rng.uniform(0.0, 0.5),
                    _ => rng.uniform(0.0, 1.0),
                });
            }
        }
        let [h, w] = cfg.camera.input_size_hw;
        let cameras = synthetic_cameras(cfg)?;
        let image_shape = [cameras.len(), 3, h, w];
        let images = rng.vec(image_shape.iter().product(), 0.0, 255.0);
        Ok(SyntheticFrame { points, images, image_shape, cameras })
    }

    pub fn frame(&self) -> WarpedFrame<'_> {
        WarpedFrame { points: &self.points, images: &self.images, image_shape: self.image_shape }
    }

    /// The frame's [`CameraRig`] (no ego motion).
    pub fn rig(&self) -> Result<CameraRig> {
        CameraRig::new(&self.cameras, None)
    }
}
