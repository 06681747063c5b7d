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

use crate::box3d::Box3d;
use crate::error::{Error, Result};
use crate::ops::box_decode::Detections;

/// A whole detections file.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DetectionsFile {
    /// The boxes, scores descending; every one carries its score.
    pub boxes: Vec<Box3d>,
    /// Host-side milliseconds per stage of producing this frame (names are the writer's choice).
    #[serde(default)]
    pub timing_ms: BTreeMap<String, f64>,
}

impl DetectionsFile {
    /// From the detector's output (`(x, y, z_bottom, dx, dy, dz, yaw, vx, vy)` per box), sorted by score
    /// descending (ties keep the detector's order); an error for a label outside `classes` or a
    /// non-finite value (JSON has no NaN).
    pub fn from_detections(det: &Detections, classes: &[String]) -> Result<DetectionsFile> {
        Ok(DetectionsFile { boxes: Box3d::from_detections(det, classes)?, timing_ms: BTreeMap::new() })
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

    /// Reads a detections file; an error naming the file for malformed JSON, missing fields, a box
    /// without a score or a value that is not finite as f32 (see [`DetectionsFile::parse`]).
    pub fn read(path: &Path) -> Result<DetectionsFile> {
        let bytes = fs::read(path).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
        DetectionsFile::parse(&bytes).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))
    }

    /// Parses the bytes of a detections file: JSON as [`DetectionsFile::to_json`] writes it, every box with
    /// a score in [0, 1] and every value finite as f32 (JSON numbers beyond ±3.4e38 would become infinite).
    pub fn parse(bytes: &[u8]) -> Result<DetectionsFile> {
        let file: DetectionsFile = serde_json::from_slice(bytes).map_err(|e| Error::Invalid(e.to_string()))?;
        for (i, b) in file.boxes.iter().enumerate() {
            let Some(score) = b.score else {
                return Err(Error::Invalid(format!("boxes[{i}] has no score")));
            };
            let values = b.center.iter().chain(&b.size).chain([&b.yaw]).chain(&b.velocity);
            if !values.chain([&score]).all(|v| v.is_finite()) {
                return Err(Error::Invalid(format!(
                    "box {i}: a value is not a finite float32 (|v| < 3.4e38): score {score}, center {:?}, size {:?}, \
                     yaw {}, velocity {:?}",
                    b.center, b.size, b.yaw, b.velocity
                )));
            }
            if !(0.0..=1.0).contains(&score) {
                return Err(Error::Invalid(format!("box {i}: score {score} outside [0, 1]")));
            }
        }
        Ok(file)
    }
}

/// Compact JSON of plain serde data (the values are finite: checked when the boxes are made).
fn compact<T: Serialize>(v: &T) -> String {
    serde_json::to_string(v).expect("finite plain data serialises")
}
