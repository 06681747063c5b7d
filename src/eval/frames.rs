//! Scoring synthetic frames (`bevdilation eval --frames DIR --detections DIR`): the ground truth of each
//! frame directory's `gt.json` ([`crate::synth::GroundTruth`]) against the detections file
//! `DETECTIONS/<frame directory name>.json` that `bevdilation detect --frames DIR --out-dir DETECTIONS`
//! wrote ([`crate::detections::DetectionsFile`]), with the nuScenes metric's own code.
//!
//! Both sides go through the nuScenes export ([`SubmissionBox::from_ego_box_f64`] with an identity ego
//! pose: synthetic frames have identity poses, so ego frame = global frame) and its checked conversion
//! ([`SubmissionBox::to_eval_box`], class ranges measured from the ego origin), then the devkit rules that
//! apply without tables ([`super::filter_range_and_points`]: class range, GT boxes without LiDAR points;
//! there are no bike racks) and [`Metrics::compute`]. At most `max_boxes_per_sample` predictions per frame.
//!
//! Attributes: synthetic GT has none. Both sides get the export's default attribute rule
//! ([`super::results::default_attribute`], from the class and the xy speed), so mAAE measures whether a
//! matched prediction's speed falls on the same side of 0.2 m/s as the GT's (moving/parked vehicles and
//! cycles with/without rider, moving/standing pedestrians, moving/stopped buses); it is undefined for
//! cones and barriers as in the devkit.

use std::path::{Path, PathBuf};

use super::results::SubmissionBox;
use super::DETECTION_NAMES;
use super::{class_index, filter_range_and_points, DetectionConfig, EvalBox, EvalBoxes, FilterCounts, Metrics};
use crate::detections::DetectionsFile;
use crate::error::{Error, Result};
use crate::synth::GroundTruth;

const IDENTITY: [f64; 4] = [1.0, 0.0, 0.0, 0.0];
/// Files of a detections folder that are not per-frame detections.
const NOT_DETECTIONS: [&str; 2] = ["results_nusc.json", "metrics_summary.json"];

/// One box `(x, y, z_bottom, dx, dy, dz, yaw, vx, vy)` of frame `frame` as an evaluation box.
fn eval_box(frame: &str, what: &str, i: usize, b: &[f64; 9], score: f64, label: &str, pts: i64) -> Result<EvalBox> {
    let at = || format!("frame {frame}: {what} box {i}");
    if class_index(label).is_none() {
        return Err(Error::Data(format!(
            "{}: unknown class `{label}` (the metric's classes: {})",
            at(),
            DETECTION_NAMES.join(", ")
        )));
    }
    if !b.iter().all(|v| v.is_finite()) {
        return Err(Error::Data(format!("{}: a non-finite value in {b:?}", at())));
    }
    let mut s = SubmissionBox::from_ego_box_f64(frame, b, score, label, [0.0; 3], IDENTITY)?;
    s.num_pts = (pts >= 0).then_some(pts);
    s.to_eval_box(&[0.0; 3], at)
}

/// The ground truth of one frame (score -1, `num_pts` = its `num_lidar_pts`).
pub fn gt_eval_boxes(frame: &str, gt: &GroundTruth) -> Result<Vec<EvalBox>> {
    gt.boxes
        .iter()
        .enumerate()
        .map(|(i, g)| {
            let (c, d, v) = (g.center, g.size, g.velocity);
            let b = [c[0], c[1], c[2], d[0], d[1], d[2], g.yaw, v[0], v[1]];
            eval_box(frame, "gt.json", i, &b, -1.0, &g.label, g.num_lidar_pts as i64)
        })
        .collect()
}

/// The predictions of one frame (`num_pts` unknown); more than `cfg.max_boxes_per_sample` is an error.
pub fn detection_eval_boxes(frame: &str, det: &DetectionsFile, cfg: &DetectionConfig) -> Result<Vec<EvalBox>> {
    if det.boxes.len() > cfg.max_boxes_per_sample {
        return Err(Error::Data(format!(
            "frame {frame}: {} detections, at most {} per sample are allowed",
            det.boxes.len(),
            cfg.max_boxes_per_sample
        )));
    }
    det.boxes
        .iter()
        .enumerate()
        .map(|(i, d)| {
            let score = d.score.ok_or_else(|| Error::Data(format!("frame {frame}: detection {i} has no score")))?;
            eval_box(frame, "detections", i, &d.to_array().map(f64::from), score as f64, &d.label, -1)
        })
        .collect()
}

/// Every subdirectory of `frames` holding a `gt.json` or a `frame.json`, by name, sorted; each must hold a `gt.json`.
pub fn frame_dirs(frames: &Path) -> Result<Vec<(String, PathBuf)>> {
    let err = |e: std::io::Error| Error::Data(format!("{}: {e}", frames.display()));
    let mut dirs = Vec::new();
    let mut no_gt = Vec::new();
    for entry in std::fs::read_dir(frames).map_err(err)? {
        let path = entry.map_err(err)?.path();
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if path.join("gt.json").is_file() {
            dirs.push((name, path));
        } else if path.join("frame.json").is_file() {
            no_gt.push(name);
        }
    }
    if !no_gt.is_empty() {
        no_gt.sort();
        return Err(Error::Data(format!(
            "{}: {} frame directories have no gt.json (only synthetic frames carry ground truth): {}",
            frames.display(),
            no_gt.len(),
            list(&no_gt)
        )));
    }
    if dirs.is_empty() {
        return Err(Error::Data(format!("{}: no subdirectory holds a gt.json", frames.display())));
    }
    dirs.sort();
    Ok(dirs)
}

/// The names (file stems) of the detections files in `dir`: every `*.json` but the run's other outputs.
fn detection_names(dir: &Path) -> Result<Vec<String>> {
    let err = |e: std::io::Error| Error::Data(format!("{}: {e}", dir.display()));
    let mut names = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(err)? {
        let path = entry.map_err(err)?.path();
        let file = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if path.is_file() && file.ends_with(".json") && !file.starts_with('.') && !NOT_DETECTIONS.contains(&&*file) {
            names.push(file.trim_end_matches(".json").to_string());
        }
    }
    names.sort();
    Ok(names)
}

/// Up to five names, then how many more.
fn list(names: &[String]) -> String {
    let shown = names.iter().take(5).cloned().collect::<Vec<_>>().join(", ");
    if names.len() > 5 {
        format!("{shown}, … ({} more)", names.len() - 5)
    } else {
        shown
    }
}

/// GT and predictions of every frame, frames in name order (the sample tokens are the directory names).
/// A frame without a detections file or a detections file without a frame is an error listing them.
pub fn load(frames: &Path, detections: &Path, cfg: &DetectionConfig) -> Result<(EvalBoxes, EvalBoxes)> {
    let dirs = frame_dirs(frames)?;
    let det_names = detection_names(detections)?;
    let without_det: Vec<String> =
        dirs.iter().filter(|(n, _)| det_names.binary_search(n).is_err()).map(|(n, _)| n.clone()).collect();
    let without_frame: Vec<String> = det_names.iter().filter(|n| !dirs.iter().any(|(d, _)| d == *n)).cloned().collect();
    if !without_det.is_empty() || !without_frame.is_empty() {
        let mut msg = String::from("the detections do not match the frames:");
        if !without_det.is_empty() {
            msg += &format!(
                " {} frames of {} have no detections file <name>.json in {} ({})",
                without_det.len(),
                frames.display(),
                detections.display(),
                list(&without_det)
            );
        }
        if !without_frame.is_empty() {
            msg += &format!(
                "{} {} detections files of {} have no frame directory with a gt.json in {} ({})",
                if without_det.is_empty() { "" } else { ";" },
                without_frame.len(),
                detections.display(),
                frames.display(),
                list(&without_frame.iter().map(|n| format!("{n}.json")).collect::<Vec<_>>())
            );
        }
        return Err(Error::Data(msg));
    }
    let (mut gt, mut pred) = (Vec::new(), Vec::new());
    for (name, dir) in &dirs {
        let g = GroundTruth::read(&dir.join("gt.json")).map_err(|e| Error::Data(e.to_string()))?;
        let d =
            DetectionsFile::read(&detections.join(format!("{name}.json"))).map_err(|e| Error::Data(e.to_string()))?;
        gt.push((name.clone(), gt_eval_boxes(name, &g)?));
        pred.push((name.clone(), detection_eval_boxes(name, &d, cfg)?));
    }
    Ok((EvalBoxes::new(gt), EvalBoxes::new(pred)))
}

/// Filters both sides ([`filter_range_and_points`]) and computes the metrics.
pub fn evaluate_boxes(mut gt: EvalBoxes, mut pred: EvalBoxes, cfg: &DetectionConfig) -> (Metrics, FilterCounts) {
    let mut counts = FilterCounts { gt_loaded: gt.len(), pred_loaded: pred.len(), ..Default::default() };
    filter_range_and_points(&mut gt, cfg);
    filter_range_and_points(&mut pred, cfg);
    counts.gt_kept = gt.len();
    counts.pred_kept = pred.len();
    (Metrics::compute(&gt, &pred, cfg), counts)
}

/// Scores the detections of a folder of synthetic frames (what `bevdilation eval --frames` runs); the
/// summary's `meta` names the two folders and the frame count.
pub fn evaluate(frames: &Path, detections: &Path, cfg: &DetectionConfig) -> Result<(Metrics, FilterCounts)> {
    let (gt, pred) = load(frames, detections, cfg)?;
    let n = gt.tokens.len();
    let (mut metrics, counts) = evaluate_boxes(gt, pred, cfg);
    metrics.meta = serde_json::json!({
        "synthetic_frames": frames.display().to_string(),
        "detections": detections.display().to_string(),
        "frames": n,
        "attributes": "both sides: the export's default attribute rule from class and speed",
    });
    Ok((metrics, counts))
}
