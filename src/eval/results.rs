//! The official detection submission format (`{"meta": {…}, "results": {sample_token: [box, …]}}`):
//! reading it for the metric (sample order kept as in the file: it decides the tie order of equal
//! scores) and producing it from the detector's ego-frame boxes as the original BEVDet/BEVDilation
//! export (`NuScenesDataset._format_bbox`) does.

use std::collections::{HashMap, HashSet};
use std::fmt;
use std::path::Path;

use serde::de::{MapAccess, Visitor};
use serde::ser::SerializeMap;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::{class_index, DetectionConfig, EvalBox, EvalBoxes, ATTRIBUTE_NAMES, DETECTION_NAMES};
use crate::error::{Error, Result};
use crate::nuscenes::quaternion::{self, Quat};
use crate::nuscenes::{splits, NuScenes};

/// One predicted box in the submission format (global frame).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SubmissionBox {
    pub sample_token: String,
    pub translation: [f64; 3],
    /// Width, length, height (m).
    pub size: [f64; 3],
    /// Quaternion `w, x, y, z` (box to global).
    pub rotation: [f64; 4],
    /// Global xy velocity (m/s); `null` in a file reads as NaN.
    #[serde(deserialize_with = "nullable_pair")]
    pub velocity: [f64; 2],
    pub detection_name: String,
    #[serde(default = "minus_one")]
    pub detection_score: f64,
    /// One of [`ATTRIBUTE_NAMES`] or `""`.
    pub attribute_name: String,
    /// Points in the box, when a submission gives it (the devkit then drops boxes with 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub num_pts: Option<i64>,
}

fn minus_one() -> f64 {
    -1.0
}

fn nullable_pair<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<[f64; 2], D::Error> {
    let v: [Option<f64>; 2] = Deserialize::deserialize(d)?;
    Ok(v.map(|x| x.unwrap_or(f64::NAN)))
}

/// `results`: sample token → boxes, in file order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Results(pub Vec<(String, Vec<SubmissionBox>)>);

impl<'de> Deserialize<'de> for Results {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Results, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Results;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a map from sample token to a list of boxes")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> std::result::Result<Results, A::Error> {
                let mut out = Vec::new();
                let mut seen = HashSet::new();
                while let Some((k, v)) = map.next_entry::<String, Vec<SubmissionBox>>()? {
                    if !seen.insert(k.clone()) {
                        return Err(serde::de::Error::custom(format!("sample token {k} appears twice")));
                    }
                    out.push((k, v));
                }
                Ok(Results(out))
            }
        }
        d.deserialize_map(V)
    }
}

impl Serialize for Results {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            m.serialize_entry(k, v)?;
        }
        m.end()
    }
}

/// A whole submission file.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Submission {
    /// Free-form (`use_lidar`, `use_camera`, …); copied into `metrics_summary.json`.
    #[serde(default)]
    pub meta: serde_json::Value,
    pub results: Results,
}

impl Submission {
    /// Reads a results file; a file that is not valid JSON in the submission format is an error naming
    /// the file, the line and what is wrong.
    pub fn load(path: &Path) -> Result<Submission> {
        let bytes = std::fs::read(path)
            .map_err(|e| Error::Data(format!("{}: cannot read the results file: {e}", path.display())))?;
        Submission::parse(&bytes).map_err(|e| Error::Data(format!("{}: {e}", path.display())))
    }

    /// Parses the bytes of a results file (see [`Submission::load`]).
    pub fn parse(bytes: &[u8]) -> Result<Submission> {
        serde_json::from_slice(bytes).map_err(|e| {
            Error::Data(format!(
                "not a nuScenes detection results file ({{\"meta\": …, \"results\": {{sample_token: [boxes]}}}}): {e}"
            ))
        })
    }

    /// Writes the submission as JSON.
    pub fn write(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string(self).map_err(|e| Error::Data(format!("serialising results: {e}")))?;
        crate::files::write_bytes(path, text.as_bytes())
    }

    /// The predictions of the split's samples as evaluation boxes, checked as the devkit's
    /// `load_prediction` does (at most `max_boxes_per_sample` per sample, known classes and attributes,
    /// positive sizes) plus: a box's `sample_token` must be the key it is listed under. For a predefined
    /// split the results must cover exactly the split's samples (`tokens`), in any order (the file's
    /// order is kept); for a custom split every split sample must be present and others are ignored.
    pub fn eval_boxes(
        &self,
        nusc: &NuScenes,
        tokens: &[String],
        predefined: bool,
        cfg: &DetectionConfig,
    ) -> Result<EvalBoxes> {
        let by_token: HashMap<&str, usize> =
            self.results.0.iter().enumerate().map(|(i, (t, _))| (t.as_str(), i)).collect();
        let missing: Vec<&String> = tokens.iter().filter(|t| !by_token.contains_key(t.as_str())).collect();
        let wanted: HashSet<&str> = tokens.iter().map(String::as_str).collect();
        let extra: Vec<&str> = if predefined {
            self.results.0.iter().map(|(t, _)| t.as_str()).filter(|t| !wanted.contains(t)).collect()
        } else {
            vec![]
        };
        if !missing.is_empty() || !extra.is_empty() {
            let mut msg = format!("the results do not cover the split's {} samples:", tokens.len());
            if !missing.is_empty() {
                msg += &format!(" {} split samples have no entry (e.g. {})", missing.len(), missing[0]);
            }
            if !extra.is_empty() {
                let t = extra[0];
                let whose = match nusc.sample_by_token(t) {
                    Some(s) => {
                        let scene = &nusc.scene_of_sample(s).name;
                        format!("scene {scene}, split {}", splits::splits_of_scene(scene).join("/"))
                    }
                    None => format!("not a sample of {}", nusc.version),
                };
                msg += &format!(
                    "{} {} results samples are not in the split (e.g. {t}: {whose})",
                    if missing.is_empty() { "" } else { ";" },
                    extra.len()
                );
            }
            msg += ". Are the results for another split?";
            return Err(Error::Data(msg));
        }
        let order: Vec<&(String, Vec<SubmissionBox>)> = if predefined {
            self.results.0.iter().collect()
        } else {
            tokens.iter().map(|t| &self.results.0[by_token[t.as_str()]]).collect()
        };
        let mut entries = Vec::with_capacity(order.len());
        for (token, list) in order {
            if list.len() > cfg.max_boxes_per_sample {
                return Err(Error::Data(format!(
                    "sample {token}: {} boxes, at most {} per sample are allowed",
                    list.len(),
                    cfg.max_boxes_per_sample
                )));
            }
            let ego = super::ego_pose_translation(nusc, token)?;
            let mut boxes = Vec::with_capacity(list.len());
            for (i, b) in list.iter().enumerate() {
                let at = || format!("sample {token} box {i}");
                if b.sample_token != *token {
                    return Err(Error::Data(format!("{}: its sample_token is {}", at(), b.sample_token)));
                }
                boxes.push(b.to_eval_box(&ego, at)?);
            }
            entries.push((token.clone(), boxes));
        }
        Ok(EvalBoxes::new(entries))
    }
}

/// Keeps the `max` highest-scoring boxes of one sample (the devkit rejects a sample with more than
/// `max_boxes_per_sample`), in descending score (equal scores keep their order); returns how many were dropped.
pub fn keep_top_scores(boxes: &mut Vec<SubmissionBox>, max: usize) -> usize {
    boxes.sort_by(|a, b| b.detection_score.total_cmp(&a.detection_score));
    let dropped = boxes.len().saturating_sub(max);
    boxes.truncate(max);
    dropped
}

/// The attribute the original export writes for a class: `vehicle.moving` / `cycle.with_rider` for
/// vehicles / cycles faster than 0.2 m/s (global xy speed), `pedestrian.standing` / `vehicle.stopped`
/// for slower pedestrians / buses, otherwise its `DefaultAttribute` (cars, trucks, trailers and
/// construction vehicles `vehicle.parked`, buses `vehicle.moving`, pedestrians `pedestrian.moving`,
/// cycles `cycle.without_rider`, barriers and traffic cones none).
pub fn default_attribute(class_name: &str, speed: f64) -> Result<&'static str> {
    let default = match class_name {
        "car" | "trailer" | "truck" | "construction_vehicle" => "vehicle.parked",
        "pedestrian" => "pedestrian.moving",
        "bus" => "vehicle.moving",
        "motorcycle" | "bicycle" => "cycle.without_rider",
        "barrier" | "traffic_cone" => "",
        _ => return Err(Error::Invalid(format!("unknown detection class `{class_name}`"))),
    };
    Ok(if speed > 0.2 {
        match class_name {
            "car" | "construction_vehicle" | "bus" | "truck" | "trailer" => "vehicle.moving",
            "bicycle" | "motorcycle" => "cycle.with_rider",
            _ => default,
        }
    } else {
        match class_name {
            "pedestrian" => "pedestrian.standing",
            "bus" => "vehicle.stopped",
            _ => default,
        }
    })
}

impl SubmissionBox {
    /// The evaluation box, checked as the devkit's `load_prediction` checks a box (a known class, a known
    /// attribute or none, positive sizes); `ego` is the translation the class range is measured from and
    /// `at` names the box in errors.
    pub fn to_eval_box(&self, ego: &[f64; 3], at: impl Fn() -> String) -> Result<EvalBox> {
        let class = class_index(&self.detection_name).ok_or_else(|| {
            Error::Data(format!(
                "{}: unknown detection_name `{}` (one of {})",
                at(),
                self.detection_name,
                DETECTION_NAMES.join(", ")
            ))
        })?;
        if !self.attribute_name.is_empty() && !ATTRIBUTE_NAMES.contains(&self.attribute_name.as_str()) {
            return Err(Error::Data(format!(
                "{}: unknown attribute_name `{}` (one of {} or \"\")",
                at(),
                self.attribute_name,
                ATTRIBUTE_NAMES.join(", ")
            )));
        }
        if !self.size.iter().all(|&s| s > 0.0) {
            return Err(Error::Data(format!("{}: size {:?} must be positive", at(), self.size)));
        }
        if !self.detection_score.is_finite() {
            return Err(Error::Data(format!("{}: detection_score {} is not finite", at(), self.detection_score)));
        }
        Ok(EvalBox {
            translation: self.translation,
            size: self.size,
            rotation: self.rotation,
            velocity: self.velocity,
            ego_dist: super::xy_dist(&self.translation, ego),
            num_pts: self.num_pts.unwrap_or(-1),
            class,
            score: self.detection_score,
            attribute: self.attribute_name.clone(),
        })
    }

    /// One detector box `(x, y, z, dx, dy, dz, yaw, vx, vy)` in the ego frame (the detector's
    /// [`crate::ops::box_decode::Detections`] layout) to the submission record, as the original export:
    /// size `(w, l, h) = (dy, dx, dz)`, orientation `ego2global_rotation * yaw about z`, centre and
    /// velocity `(vx, vy, 0)` rotated by the ego pose and the centre translated. The centre's z is
    /// written as given (the original writes the box tensor's first three values, the bottom centre).
    /// `ego2global` is the ego pose the points were expressed in (the original: CAM_FRONT's, its `ego_cam`).
    pub fn from_ego_box(
        sample_token: &str,
        ego_box: &[f32; 9],
        score: f32,
        class_name: &str,
        ego2global_translation: [f64; 3],
        ego2global_rotation: Quat,
    ) -> Result<SubmissionBox> {
        Self::from_ego_box_f64(
            sample_token,
            &ego_box.map(f64::from),
            score as f64,
            class_name,
            ego2global_translation,
            ego2global_rotation,
        )
    }

    /// [`SubmissionBox::from_ego_box`] of a box given in float64 (synthetic ground truth).
    pub fn from_ego_box_f64(
        sample_token: &str,
        b: &[f64; 9],
        score: f64,
        class_name: &str,
        ego2global_translation: [f64; 3],
        ego2global_rotation: Quat,
    ) -> Result<SubmissionBox> {
        let c = quaternion::rotate(&ego2global_rotation, [b[0], b[1], b[2]]);
        let v = quaternion::rotate(&ego2global_rotation, [b[7], b[8], 0.0]);
        let speed = (v[0] * v[0] + v[1] * v[1]).sqrt();
        Ok(SubmissionBox {
            sample_token: sample_token.to_string(),
            translation: std::array::from_fn(|k| c[k] + ego2global_translation[k]),
            size: [b[4], b[3], b[5]],
            rotation: quaternion::mul(&ego2global_rotation, &quaternion::from_yaw(b[6])),
            velocity: [v[0], v[1]],
            detection_name: class_name.to_string(),
            detection_score: score,
            attribute_name: default_attribute(class_name, speed)?.to_string(),
            num_pts: None,
        })
    }
}
