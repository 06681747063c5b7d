//! The detections file `bevdilation detect` writes (README.md, "The detect command"), as serde types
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

    /// Writes the file whole: to a temporary name beside `path`, then renamed over it, so a failure
    /// leaves no half-written file.
    pub fn write(&self, path: &Path) -> Result<()> {
        let err = |e: std::io::Error| Error::Invalid(format!("{}: {e}", path.display()));
        let name = path.file_name().ok_or_else(|| Error::Invalid(format!("{}: not a file name", path.display())))?;
        let tmp = path.with_file_name(format!(".{}.partial", name.to_string_lossy()));
        fs::write(&tmp, self.to_json()).map_err(err)?;
        fs::rename(&tmp, path).map_err(|e| {
            let _ = fs::remove_file(&tmp);
            err(e)
        })
    }

    /// Reads a detections file; an error naming the file for malformed JSON, missing fields or a box
    /// without a score.
    pub fn read(path: &Path) -> Result<DetectionsFile> {
        let text = fs::read_to_string(path).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
        let file: DetectionsFile =
            serde_json::from_str(&text).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
        if let Some(i) = file.boxes.iter().position(|b| b.score.is_none()) {
            return Err(Error::Invalid(format!("{}: boxes[{i}] has no score", path.display())));
        }
        Ok(file)
    }
}

/// Compact JSON of plain serde data (the values are finite: checked when the boxes are made).
fn compact<T: Serialize>(v: &T) -> String {
    serde_json::to_string(v).expect("finite plain data serialises")
}
