//! The detections file `bevdilation detect` writes (docs/frame-format.md, "Detections file"), as serde types
//! other tools reuse, with its writer and reader:
//!
//! `{"boxes": [{"label": "car", "label_id": 0, "score": s, "center": [x, y, z_bottom],
//! "size": [dx, dy, dz], "yaw": r, "velocity": [vx, vy]}, ...], "timing_ms": {"stage": ms, ...}}`
//!
//! Boxes are in the ego frame (the frame's points' frame), scores descending; `center` is the bottom
//! centre (z of the box's lowest face), `size` the box extents along its own x, y, z, `yaw` the heading
//! around +z in radians, `velocity` in m/s in the ego frame. f32 values are written in their shortest
//! exact form, so reading a file back gives the same bits.

use std::collections::BTreeMap;
use std::fs;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::ops::box_decode::Detections;

/// One detected box.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectedBox {
    /// The class name from the config's `classes`.
    pub label: String,
    /// The index of `label` in the config's `classes`.
    pub label_id: u32,
    pub score: f32,
    /// `[x, y, z_bottom]`, metres, ego frame.
    pub center: [f32; 3],
    /// `[dx, dy, dz]`, metres.
    pub size: [f32; 3],
    /// Radians around +z.
    pub yaw: f32,
    /// `[vx, vy]`, m/s.
    pub velocity: [f32; 2],
}

/// A whole detections file.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DetectionsFile {
    pub boxes: Vec<DetectedBox>,
    /// Host-side milliseconds per stage of producing this frame (names are the writer's choice).
    #[serde(default)]
    pub timing_ms: BTreeMap<String, f64>,
}

impl DetectionsFile {
    /// From the detector's output (`(x, y, z_bottom, dx, dy, dz, yaw, vx, vy)` per box), sorted by score
    /// descending (ties keep the detector's order); an error for a label outside `classes` or a
    /// non-finite value (JSON has no NaN).
    pub fn from_detections(det: &Detections, classes: &[String]) -> Result<DetectionsFile> {
        if det.boxes.len() != det.scores.len() || det.boxes.len() != det.labels.len() {
            return Err(Error::Invalid(format!(
                "detections of {} boxes, {} scores and {} labels",
                det.boxes.len(),
                det.scores.len(),
                det.labels.len()
            )));
        }
        let mut boxes = Vec::with_capacity(det.boxes.len());
        for ((b, &score), &label_id) in det.boxes.iter().zip(&det.scores).zip(&det.labels) {
            let Some(label) = classes.get(label_id as usize) else {
                return Err(Error::Invalid(format!("label {label_id} outside the config's {} classes", classes.len())));
            };
            if !b.iter().all(|v| v.is_finite()) || !score.is_finite() {
                return Err(Error::Invalid(format!("a non-finite detection: box {b:?}, score {score}")));
            }
            boxes.push(DetectedBox {
                label: label.clone(),
                label_id,
                score,
                center: [b[0], b[1], b[2]],
                size: [b[3], b[4], b[5]],
                yaw: b[6],
                velocity: [b[7], b[8]],
            });
        }
        boxes.sort_by(|a, b| b.score.total_cmp(&a.score));
        Ok(DetectionsFile { boxes, timing_ms: BTreeMap::new() })
    }

    /// The JSON text: one box per line, then the timings.
    pub fn to_json(&self) -> String {
        let boxes: Vec<String> = self.boxes.iter().map(|b| format!("    {}", compact(b))).collect();
        let sep = if boxes.is_empty() { "" } else { "\n" };
        format!(
            "{{\n  \"boxes\": [{sep}{}{sep}  ],\n  \"timing_ms\": {}\n}}\n",
            boxes.join(",\n"),
            compact(&self.timing_ms)
        )
    }

    /// Writes the file whole or not at all ([`crate::files::write_atomic`]).
    pub fn write(&self, path: &Path) -> Result<()> {
        crate::files::write_bytes(path, self.to_json().as_bytes())
    }

    /// Reads a detections file; an error naming the file for malformed JSON, missing fields or a value that
    /// is not finite as f32 (see [`DetectionsFile::parse`]).
    pub fn read(path: &Path) -> Result<DetectionsFile> {
        let bytes = fs::read(path).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
        DetectionsFile::parse(&bytes).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))
    }

    /// Parses the bytes of a detections file: JSON as [`DetectionsFile::to_json`] writes it, every box value
    /// finite as f32 (JSON numbers beyond ±3.4e38 would become infinite) and every score in [0, 1].
    pub fn parse(bytes: &[u8]) -> Result<DetectionsFile> {
        let file: DetectionsFile = serde_json::from_slice(bytes).map_err(|e| Error::Invalid(e.to_string()))?;
        for (i, b) in file.boxes.iter().enumerate() {
            let values = b.center.iter().chain(&b.size).chain([&b.yaw]).chain(&b.velocity);
            if !values.chain([&b.score]).all(|v| v.is_finite()) {
                return Err(Error::Invalid(format!(
                    "box {i}: a value is not a finite float32 (|v| < 3.4e38): score {}, center {:?}, size {:?}, yaw {}, \
                     velocity {:?}",
                    b.score, b.center, b.size, b.yaw, b.velocity
                )));
            }
            if !(0.0..=1.0).contains(&b.score) {
                return Err(Error::Invalid(format!("box {i}: score {} outside [0, 1]", b.score)));
            }
        }
        Ok(file)
    }
}

/// Compact JSON of plain serde data (the values are finite: checked when the boxes are made).
fn compact<T: Serialize>(v: &T) -> String {
    serde_json::to_string(v).expect("finite plain data serialises")
}
