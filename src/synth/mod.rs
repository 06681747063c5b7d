//! Synthetic frames: a random scene of nuScenes-class boxes on a ground plane
//! ([`scene`]), seen by a spinning multi-beam LiDAR over several sweeps ([`lidar`]) and by a
//! nuScenes-like camera rig ([`camera`]), written as a frame directory ([`crate::frame`]) with its
//! ground truth (`gt.json`, [`GroundTruth`]).
//!
//! Everything is deterministic in the seed: the same config, parameters and seed give bit-identical
//! frames and ground truth (the random numbers come from [`crate::reference::Rng`], so changing that
//! generator changes the scenes).

pub mod camera;
pub mod lidar;
pub mod scene;

use std::fs;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::box3d::Box3d;
use crate::error::{Error, Result};
use crate::frame::{CameraView, FrameData};
use crate::model::config::Config;
pub use camera::{render, rig, SynthCamera};
pub use lidar::{scan, LidarParams, LidarScan, Target};
pub use scene::{Scene, SceneBox, SceneParams, GROUND_Z};

/// One ground-truth box in the detections JSON layout, ego frame, without a score.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GtBox {
    /// The class name from the config's `classes`.
    pub label: String,
    /// The index of `label` in the config's `classes`.
    pub label_id: usize,
    /// `[x, y, z_bottom]`.
    pub center: [f64; 3],
    /// `[dx, dy, dz]`.
    pub size: [f64; 3],
    /// Heading around +z, radians.
    pub yaw: f64,
    /// `[vx, vy]`, m/s.
    pub velocity: [f64; 2],
    /// Key-sweep LiDAR returns on the box inside the point-cloud range (nuScenes' `num_lidar_pts`:
    /// boxes with none are ignored by the metric).
    pub num_lidar_pts: usize,
}

impl GtBox {
    /// The box as the crate's [`Box3d`] (f32, no score).
    pub fn to_box3d(&self) -> Box3d {
        let (c, d, v) = (self.center, self.size, self.velocity);
        let b = [c[0], c[1], c[2], d[0], d[1], d[2], self.yaw, v[0], v[1]].map(|x| x as f32);
        Box3d::from_array(&b, self.label.clone(), self.label_id as u32, None)
    }
}

/// A frame's `gt.json`: `{"boxes": [GtBox, ...]}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroundTruth {
    /// Every box of the scene.
    pub boxes: Vec<GtBox>,
}

impl GroundTruth {
    /// Writes `path` (pretty JSON).
    pub fn write(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self).expect("plain data serialises");
        crate::files::write_bytes(path, text.as_bytes())
    }

    /// Reads a `gt.json`; an error naming the file when it is missing or malformed.
    pub fn read(path: &Path) -> Result<GroundTruth> {
        let text = fs::read_to_string(path).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
        serde_json::from_str(&text).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))
    }
}

/// Everything that shapes a synthetic frame besides the config and the seed.
#[derive(Clone, Debug, Default)]
pub struct SynthParams {
    /// The boxes.
    pub scene: SceneParams,
    /// The LiDAR and its sweeps.
    pub lidar: LidarParams,
}

/// The default synthetic frame for `cfg` and `seed` (what `bevdilation synth` writes and the demo shows).
pub fn scene_frame(cfg: &Config, seed: u64) -> Result<(FrameData, GroundTruth)> {
    synth_frame(cfg, &SynthParams::default(), seed)
}

/// A random scene for `cfg` from `seed`, seen with `params`.
pub fn synth_frame(cfg: &Config, params: &SynthParams, seed: u64) -> Result<(FrameData, GroundTruth)> {
    params.lidar.validate()?;
    let mut scene_params = params.scene.clone();
    scene_params.history = scene_params.history.max(params.lidar.sweep_interval * params.lidar.sweeps as f64);
    let scene = Scene::random(cfg, &scene_params, seed)?;
    frame_from_scene(cfg, &scene, &params.lidar, seed)
}

/// The frame and ground truth of a given scene; `seed` drives the LiDAR noise.
pub fn frame_from_scene(
    cfg: &Config,
    scene: &Scene,
    lidar: &LidarParams,
    seed: u64,
) -> Result<(FrameData, GroundTruth)> {
    let f = cfg.lidar.point_features;
    if f != 4 && f != 5 {
        return Err(Error::Invalid(format!(
            "synth: lidar.point_features = {f}; the generator writes x, y, z, intensity (4) and time_lag (5)"
        )));
    }
    if f == 4 && lidar.sweeps > 1 {
        return Err(Error::Invalid(format!(
            "synth: {} sweeps need a time_lag column, but lidar.point_features = 4",
            lidar.sweeps
        )));
    }
    if lidar.sweeps == 0 || lidar.beams == 0 || lidar.azimuth_steps == 0 {
        return Err(Error::Invalid("synth: the LiDAR needs at least one sweep, beam and azimuth step".into()));
    }
    for b in &scene.boxes {
        if cfg.classes.get(b.label_id) != Some(&b.label) {
            return Err(Error::Invalid(format!(
                "synth: box label `{}` (id {}) does not match the config's classes",
                b.label, b.label_id
            )));
        }
    }
    let size_hw = cfg.camera.src_size_hw;
    let cameras = rig(&cfg.camera.names, size_hw)?
        .into_iter()
        .map(|cam| {
            let image = render(scene, &cam, size_hw)?;
            Ok(CameraView {
                name: cam.name,
                intrinsics: cam.intrinsics,
                sensor2ego: cam.sensor2ego,
                ego2global: None,
                image,
            })
        })
        .collect::<Result<Vec<_>>>()?;

    let scan = scan(scene, lidar, seed);
    let r = cfg.lidar.point_cloud_range;
    let mut counts = vec![0usize; scene.boxes.len()];
    for (i, (&target, &sweep)) in scan.targets.iter().zip(&scan.sweeps).enumerate() {
        let p = &scan.points[5 * i..5 * i + 3];
        let in_range = (0..3).all(|k| p[k] as f64 >= r[k] && (p[k] as f64) < r[k + 3]);
        if let (Target::Box(b), 0, true) = (target, sweep, in_range) {
            counts[b] += 1;
        }
    }
    let points = if f == 5 { scan.points } else { scan.points.chunks_exact(5).flat_map(|p| p[..4].to_vec()).collect() };
    let frame = FrameData { points, point_features: f, cameras, ego2global: None, sample_token: None };
    let gt = GroundTruth {
        boxes: scene
            .boxes
            .iter()
            .zip(counts)
            .map(|(b, num_lidar_pts)| GtBox {
                label: b.label.clone(),
                label_id: b.label_id,
                center: b.center,
                size: b.size,
                yaw: b.yaw,
                velocity: b.velocity,
                num_lidar_pts,
            })
            .collect(),
    };
    Ok((frame, gt))
}

/// Writes a synthetic frame directory: the frame (`frame.json`, `points.bin`, images) and `gt.json`.
pub fn write_frame(dir: &Path, frame: &FrameData, gt: &GroundTruth) -> Result<()> {
    frame.write(dir)?;
    gt.write(&dir.join("gt.json"))
}

/// `f(0..n)` on up to the machine's core count of scoped threads, results in index order.
pub(crate) fn parallel_map<T: Send>(n: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let threads = std::thread::available_parallelism().map_or(1, |t| t.get()).min(n);
    if threads <= 1 {
        return (0..n).map(f).collect();
    }
    let f = &f;
    let mut chunks: Vec<Vec<T>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| s.spawn(move || (t * n / threads..(t + 1) * n / threads).map(f).collect::<Vec<T>>()))
            .collect();
        handles.into_iter().map(|h| h.join().expect("synth worker panicked")).collect()
    });
    chunks.drain(..).flatten().collect()
}
