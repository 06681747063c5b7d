//! [`Box3d`]: the one 3-D box type of the crate, in the ego frame (the frame's points' frame): what
//! [`crate::Detector::detect`] returns and what the detections file holds, one box per object.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::ops::box_decode::Detections;

/// A 3-D box in the ego frame: its class, score (detections; `None` for ground truth), bottom centre,
/// size, heading and velocity.
///
/// `center` is the bottom centre (z of the box's lowest face), `size` the extents along the box's own
/// x (length), y (width) and z (height), `yaw` the heading around +z in radians (0: along +x),
/// `velocity` in m/s in the ego frame (zero where unknown).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Box3d {
    /// The class name from the config's `classes`.
    pub label: String,
    /// The index of `label` in the config's `classes`.
    pub label_id: u32,
    /// The detector's confidence in 0..1; `None` for a box that is not a detection (ground truth).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<f32>,
    /// `[x, y, z_bottom]`, metres.
    pub center: [f32; 3],
    /// `[dx, dy, dz]`, metres.
    pub size: [f32; 3],
    /// Radians around +z.
    pub yaw: f32,
    /// `[vx, vy]`, m/s.
    pub velocity: [f32; 2],
}

impl Box3d {
    /// A box of class `label` (`label_id` in the config's `classes`) from the detector's 9 numbers
    /// `(x, y, z_bottom, dx, dy, dz, yaw, vx, vy)`.
    pub fn from_array(b: &[f32; 9], label: String, label_id: u32, score: Option<f32>) -> Box3d {
        Box3d {
            label,
            label_id,
            score,
            center: [b[0], b[1], b[2]],
            size: [b[3], b[4], b[5]],
            yaw: b[6],
            velocity: [b[7], b[8]],
        }
    }

    /// The 9 numbers `(x, y, z_bottom, dx, dy, dz, yaw, vx, vy)`.
    pub fn to_array(&self) -> [f32; 9] {
        let (c, s, v) = (self.center, self.size, self.velocity);
        [c[0], c[1], c[2], s[0], s[1], s[2], self.yaw, v[0], v[1]]
    }

    /// The detector's kept boxes as named boxes, sorted by score descending (ties keep the detector's
    /// order); an error for a label outside `classes` or a non-finite value (JSON has no NaN).
    pub fn from_detections(det: &Detections, classes: &[String]) -> Result<Vec<Box3d>> {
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
            boxes.push(Box3d::from_array(b, label.clone(), label_id, Some(score)));
        }
        boxes.sort_by(|a, b| b.score.unwrap_or(0.0).total_cmp(&a.score.unwrap_or(0.0)));
        Ok(boxes)
    }
}
