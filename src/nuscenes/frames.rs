//! One nuScenes sample as a detector frame ([`FrameData`]), built as the original BEVDet/BEVDilation test
//! pipeline does (`tools/data_converter/nuscenes_converter.py` `_fill_trainval_infos` /
//! `obtain_sensor2top` for the info records, then the `test_pipeline` of `configs/bevdilation/bevdilation.py`:
//! `PrepareImageInputs`, `LoadPointsFromFile(load_dim=5, use_dim=5)`,
//! `LoadPointsFromMultiSweeps(sweeps_num=10, use_dim=[0..5], pad_empty_sweeps=True, remove_close=True)`,
//! `ToEgo`).
//!
//! Points (`[N, 5]`: x y z intensity time-lag):
//! - the key LIDAR_TOP `.pcd.bin` (5 float32 per point: x y z intensity ring) with the 5th value set to 0
//!   (`LoadPointsFromMultiSweeps` overwrites `time_dim = 4` of the key points; the ring index is never used);
//! - the sweeps: `_fill_trainval_infos` walks the key LIDAR_TOP reading's `prev` links up to `max_sweeps`
//!   records — every earlier reading, key frames of earlier samples included, not only non-key sweeps — and
//!   the test pipeline (test_mode False, but at most 10 sweeps are stored) loads them all in that order
//!   (newest first). Each sweep's points: `_remove_close` drops points with `|x| < 1 and |y| < 1` (a square, in
//!   the sweep's own sensor frame, before the transform; the key sweep is not filtered), then the sweep is moved
//!   into the key LiDAR frame by `obtain_sensor2top`'s chain sweep sensor → sweep ego → global → key ego → key
//!   LiDAR, and its 5th value becomes `sample.timestamp / 1e6 - sweep.timestamp / 1e6` (seconds; the sample's
//!   timestamp, as `get_data_info`'s `timestamp`, not the key reading's);
//! - a sample without any earlier reading (a scene's first) gets `pad_empty_sweeps`: the key points, close
//!   points removed, repeated `sweeps` times (time lag 0);
//! - concatenated key first, then the sweeps; then `ToEgo`: every point is moved by
//!   `inverse(camego2global) * lidarego2global * lidar2lidarego`, i.e. key LiDAR → key LiDAR's ego → global →
//!   the ego at the CAM_FRONT reading's timestamp (its `ego_cam`).
//!
//! The transforms are composed in float64 (the original: `obtain_sensor2top` in float64, `ToEgo` in float32
//! matrices), so coordinates may differ from the original's by float32 rounding (about 1e-4 m).
//!
//! Cameras, in the config's `camera.names` order (`PrepareImageInputs.get_inputs` / `get_sensor_transforms`):
//! the key reading's image, `K` = its calibrated_sensor `camera_intrinsic`, `sensor2ego` from its
//! calibrated_sensor, `ego2global` from the ego pose of that camera's reading (the detector then builds
//! `sensor2keyego` relative to camera 0's pose, as `prepare_inputs`). The frame-level `ego2global` is the
//! CAM_FRONT reading's ego pose — the frame the points are in, which the results export
//! ([`crate::eval::results::SubmissionBox::from_ego_box`]) needs — and `sample_token` the sample's token.
//!
//! A missing file (points or image) is an error naming the file.

use std::path::Path;

use crate::calib::{inverse_affine, mul4, Mat3, Mat4};
use crate::error::{Error, Result};
use crate::files::path_inside;
use crate::frame::{read_image, read_points, CameraView, FrameData, MAX_POINTS};
use crate::model::config::Config;

use super::quaternion::{rotation_matrix, Quat};
use super::{NuScenes, Sample, SampleData};

/// Values per point in a nuScenes `.pcd.bin` and in the frames built here.
pub const PCD_FEATURES: usize = 5;
/// `_remove_close`'s half side (metres).
pub const REMOVE_CLOSE: f32 = 1.0;
/// The channel whose ego pose the points end in (`ToEgo`'s `ego_cam`).
pub const EGO_CAM: &str = "CAM_FRONT";

/// The rigid transform of a nuScenes `translation` + `rotation` record (pyquaternion's normalised matrix).
pub fn pose_matrix(translation: &[f64; 3], rotation: &Quat) -> Mat4 {
    let r = rotation_matrix(rotation);
    let mut m = [[0.0; 4]; 4];
    for i in 0..3 {
        m[i][..3].copy_from_slice(&r[i]);
        m[i][3] = translation[i];
    }
    m[3][3] = 1.0;
    m
}

fn sensor2ego(nusc: &NuScenes, data: &SampleData) -> Mat4 {
    let cs = nusc.calibrated_sensor_of(data);
    pose_matrix(&cs.translation, &cs.rotation)
}

fn ego2global(nusc: &NuScenes, data: &SampleData) -> Mat4 {
    let pose = nusc.ego_pose_of(data);
    pose_matrix(&pose.translation, &pose.rotation)
}

fn key_reading<'a>(nusc: &'a NuScenes, sample: &Sample, channel: &str) -> Result<&'a SampleData> {
    nusc.key_data(sample, channel)
        .ok_or_else(|| Error::Data(format!("sample {}: no key-frame {channel} reading in sample_data", sample.token)))
}

fn transform_rows(points: &mut [f32], m: &Mat4) {
    for p in points.chunks_exact_mut(PCD_FEATURES) {
        let v = [p[0] as f64, p[1] as f64, p[2] as f64];
        for i in 0..3 {
            p[i] = (m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2] + m[i][3]) as f32;
        }
    }
}

/// `_remove_close`: drops rows with `|x| < 1 and |y| < 1`.
fn remove_close(points: &[f32]) -> Vec<f32> {
    points
        .chunks_exact(PCD_FEATURES)
        .filter(|p| !(p[0].abs() < REMOVE_CLOSE && p[1].abs() < REMOVE_CLOSE))
        .flatten()
        .copied()
        .collect()
}

/// The most earlier LiDAR readings a frame may join (the original uses 10; nuScenes LiDAR runs at 20 Hz,
/// so 100 readings span 5 s).
pub const MAX_SWEEPS: usize = 100;

/// An error naming the limit when `sweeps` exceeds [`MAX_SWEEPS`].
pub fn check_sweeps(sweeps: usize) -> Result<()> {
    if sweeps > MAX_SWEEPS {
        return Err(Error::Invalid(format!("sweeps {sweeps} exceeds the limit {MAX_SWEEPS} earlier LiDAR readings")));
    }
    Ok(())
}

/// The file of a sample_data record, confined to the dataset root.
fn data_path(root: &Path, d: &SampleData) -> Result<std::path::PathBuf> {
    path_inside(root, &d.filename, &format!("sample_data {}: filename", d.token))
}

/// The LIDAR_TOP readings before `key`, newest first, at most `sweeps` (the converter's `max_sweeps` walk).
pub fn sweep_readings<'a>(nusc: &'a NuScenes, key: &SampleData, sweeps: usize) -> Vec<&'a SampleData> {
    let mut out = Vec::with_capacity(sweeps.min(MAX_SWEEPS));
    let mut prev = key.prev.as_str();
    while out.len() < sweeps && !prev.is_empty() {
        let Some(i) = nusc.find("sample_data", prev) else { break };
        let d = &nusc.sample_data[i];
        out.push(d);
        prev = d.prev.as_str();
    }
    out
}

/// An upper bound of the points of a sample's frame from the files' sizes alone (to size a detector before
/// building frames); a missing file is an error naming it.
pub fn count_points(nusc: &NuScenes, root: &Path, sample: &Sample, sweeps: usize) -> Result<usize> {
    check_sweeps(sweeps)?;
    let key = key_reading(nusc, sample, "LIDAR_TOP")?;
    let rows = |d: &SampleData| -> Result<usize> {
        let path = data_path(root, d)?;
        let len = std::fs::metadata(&path).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?.len();
        Ok(len as usize / (4 * PCD_FEATURES))
    };
    let key_rows = rows(key)?;
    let readings = sweep_readings(nusc, key, sweeps);
    if readings.is_empty() {
        return Ok(key_rows.saturating_mul(1 + sweeps));
    }
    readings.iter().try_fold(key_rows, |n, d| Ok(n.saturating_add(rows(d)?)))
}

/// The frame of `sample` for `cfg` with up to `sweeps` earlier LiDAR readings (the original: 10), files read
/// from `root` (the dataset root holding `samples/` and `sweeps/`). See the module documentation.
pub fn build_frame(nusc: &NuScenes, root: &Path, sample: &Sample, cfg: &Config, sweeps: usize) -> Result<FrameData> {
    if cfg.lidar.point_features != PCD_FEATURES {
        return Err(Error::Invalid(format!(
            "config `{}` reads {} point features; nuScenes frames have {PCD_FEATURES} (x y z intensity time-lag)",
            cfg.name, cfg.lidar.point_features
        )));
    }
    check_sweeps(sweeps)?;
    let key = key_reading(nusc, sample, "LIDAR_TOP")?;
    let lidar2ego = sensor2ego(nusc, key);
    let lidarego2global = ego2global(nusc, key);
    let global2lidar = inverse_affine(&mul4(&lidarego2global, &lidar2ego))
        .map_err(|e| Error::Data(format!("LIDAR_TOP reading {}: pose {e}", key.token)))?;

    let mut points = read_points(&data_path(root, key)?, PCD_FEATURES)?;
    for p in points.chunks_exact_mut(PCD_FEATURES) {
        p[4] = 0.0;
    }
    let key_time = sample.timestamp as f64 / 1e6;
    let readings = sweep_readings(nusc, key, sweeps);
    if readings.is_empty() {
        let padded = remove_close(&points);
        for _ in 0..sweeps {
            points.extend_from_slice(&padded);
        }
    }
    for sweep in readings {
        let mut rows = remove_close(&read_points(&data_path(root, sweep)?, PCD_FEATURES)?);
        let sweep2lidar = mul4(&global2lidar, &mul4(&ego2global(nusc, sweep), &sensor2ego(nusc, sweep)));
        transform_rows(&mut rows, &sweep2lidar);
        let lag = (key_time - sweep.timestamp as f64 / 1e6) as f32;
        for p in rows.chunks_exact_mut(PCD_FEATURES) {
            p[4] = lag;
        }
        points.extend_from_slice(&rows);
    }

    let ego_cam = key_reading(nusc, sample, EGO_CAM)?;
    let camego2global = ego2global(nusc, ego_cam);
    let global2camego = inverse_affine(&camego2global)
        .map_err(|e| Error::Data(format!("{EGO_CAM} reading {}: ego pose {e}", ego_cam.token)))?;
    transform_rows(&mut points, &mul4(&global2camego, &mul4(&lidarego2global, &lidar2ego)));

    let mut cameras = Vec::with_capacity(cfg.camera.names.len());
    for name in &cfg.camera.names {
        let data = key_reading(nusc, sample, name)?;
        let cs = nusc.calibrated_sensor_of(data);
        let intrinsics: Mat3 = match cs.camera_intrinsic.as_slice() {
            [a, b, c] => [*a, *b, *c],
            _ => {
                return Err(Error::Data(format!(
                    "calibrated_sensor {} of {name}: camera_intrinsic has {} rows, a 3x3 matrix is needed",
                    cs.token,
                    cs.camera_intrinsic.len()
                )))
            }
        };
        let path = data_path(root, data)?;
        let image = read_image(&path, Some(cfg.camera.src_size_hw))?;
        cameras.push(CameraView {
            name: name.clone(),
            intrinsics,
            sensor2ego: pose_matrix(&cs.translation, &cs.rotation),
            ego2global: Some(ego2global(nusc, data)),
            image,
        });
    }
    if points.len() / PCD_FEATURES > MAX_POINTS {
        return Err(Error::Invalid(format!(
            "sample {}: {} points with its sweeps, more than the limit {MAX_POINTS}",
            sample.token,
            points.len() / PCD_FEATURES
        )));
    }
    Ok(FrameData {
        points,
        point_features: PCD_FEATURES,
        cameras,
        ego2global: Some(camego2global),
        sample_token: Some(sample.token.clone()),
    })
}
