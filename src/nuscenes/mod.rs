//! The nuScenes tables (`ROOT/v1.0-*/*.json`), typed and indexed by token, with the devkit's derived links
//! (a sample's key-frame `sample_data` per channel, its annotations, an annotation's category name) and the
//! annotation velocity estimate the detection metric uses.
//!
//! [`NuScenes::load`] reads the tables the metric and the frame builder need and checks every token
//! reference once, so the accessors afterwards cannot fail: a dangling token is an error naming the table,
//! the record and the field. Records keep the table's file order (the devkit's order matters for ties).

pub mod frames;
pub mod quaternion;
pub mod splits;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::Deserialize;

use crate::error::{Error, Result};

/// `sample.json`: one annotated key frame (2 Hz).
#[derive(Clone, Debug, Deserialize)]
pub struct Sample {
    pub token: String,
    /// Microseconds.
    pub timestamp: i64,
    pub scene_token: String,
    #[serde(default)]
    pub prev: String,
    #[serde(default)]
    pub next: String,
}

/// `sample_data.json`: one sensor reading (key frame or sweep).
#[derive(Clone, Debug, Deserialize)]
pub struct SampleData {
    pub token: String,
    pub sample_token: String,
    pub ego_pose_token: String,
    pub calibrated_sensor_token: String,
    /// Microseconds.
    pub timestamp: i64,
    #[serde(default)]
    pub fileformat: String,
    pub is_key_frame: bool,
    #[serde(default)]
    pub height: u32,
    #[serde(default)]
    pub width: u32,
    /// Relative to the dataset root, e.g. `samples/LIDAR_TOP/….pcd.bin`.
    pub filename: String,
    #[serde(default)]
    pub prev: String,
    #[serde(default)]
    pub next: String,
}

/// `sample_annotation.json`: one box of one object instance in one sample, in the global frame.
#[derive(Clone, Debug, Deserialize)]
pub struct SampleAnnotation {
    pub token: String,
    pub sample_token: String,
    pub instance_token: String,
    #[serde(default)]
    pub visibility_token: String,
    pub attribute_tokens: Vec<String>,
    pub translation: [f64; 3],
    /// Width, length, height (m).
    pub size: [f64; 3],
    /// Quaternion `w, x, y, z` (box to global).
    pub rotation: [f64; 4],
    pub prev: String,
    pub next: String,
    pub num_lidar_pts: i64,
    pub num_radar_pts: i64,
}

/// `ego_pose.json`: the vehicle pose (ego to global) at a timestamp.
#[derive(Clone, Debug, Deserialize)]
pub struct EgoPose {
    pub token: String,
    pub timestamp: i64,
    pub translation: [f64; 3],
    /// Quaternion `w, x, y, z`.
    pub rotation: [f64; 4],
}

/// `calibrated_sensor.json`: a sensor's mounting (sensor to ego) and, for cameras, its intrinsics.
#[derive(Clone, Debug, Deserialize)]
pub struct CalibratedSensor {
    pub token: String,
    pub sensor_token: String,
    pub translation: [f64; 3],
    /// Quaternion `w, x, y, z`.
    pub rotation: [f64; 4],
    /// `K` row by row for cameras; empty for LiDAR and radar.
    #[serde(default)]
    pub camera_intrinsic: Vec<[f64; 3]>,
}

/// `sensor.json`.
#[derive(Clone, Debug, Deserialize)]
pub struct Sensor {
    pub token: String,
    /// E.g. `LIDAR_TOP`, `CAM_FRONT`.
    pub channel: String,
    /// `lidar`, `camera` or `radar`.
    pub modality: String,
}

/// `scene.json`.
#[derive(Clone, Debug, Deserialize)]
pub struct Scene {
    pub token: String,
    /// E.g. `scene-0103`; the splits list these names.
    pub name: String,
    #[serde(default)]
    pub description: String,
    #[serde(default)]
    pub log_token: String,
    #[serde(default)]
    pub nbr_samples: u32,
    pub first_sample_token: String,
    #[serde(default)]
    pub last_sample_token: String,
}

/// `category.json`, e.g. `vehicle.car`.
#[derive(Clone, Debug, Deserialize)]
pub struct Category {
    pub token: String,
    pub name: String,
    #[serde(default)]
    pub description: String,
}

/// `attribute.json`, e.g. `vehicle.parked`.
#[derive(Clone, Debug, Deserialize)]
pub struct Attribute {
    pub token: String,
    pub name: String,
    #[serde(default)]
    pub description: String,
}

/// `instance.json`: one object tracked through a scene.
#[derive(Clone, Debug, Deserialize)]
pub struct Instance {
    pub token: String,
    pub category_token: String,
    #[serde(default)]
    pub nbr_annotations: u32,
    #[serde(default)]
    pub first_annotation_token: String,
    #[serde(default)]
    pub last_annotation_token: String,
}

/// `log.json` (optional here).
#[derive(Clone, Debug, Deserialize)]
pub struct Log {
    pub token: String,
    #[serde(default)]
    pub logfile: String,
    #[serde(default)]
    pub vehicle: String,
    #[serde(default)]
    pub date_captured: String,
    #[serde(default)]
    pub location: String,
}

/// The tables of one dataset version, indexed by token.
#[derive(Clone, Debug)]
pub struct NuScenes {
    /// The dataset root (holding `samples/`, `sweeps/` and the version folder).
    pub root: PathBuf,
    /// E.g. `v1.0-mini`.
    pub version: String,
    pub sample: Vec<Sample>,
    pub sample_data: Vec<SampleData>,
    pub sample_annotation: Vec<SampleAnnotation>,
    pub ego_pose: Vec<EgoPose>,
    pub calibrated_sensor: Vec<CalibratedSensor>,
    pub sensor: Vec<Sensor>,
    pub scene: Vec<Scene>,
    pub category: Vec<Category>,
    pub attribute: Vec<Attribute>,
    pub instance: Vec<Instance>,
    /// Empty when `log.json` is absent.
    pub log: Vec<Log>,
    index: HashMap<&'static str, HashMap<String, usize>>,
    /// Per sample: channel → key-frame sample_data index (the devkit's `sample['data']`).
    sample_key_data: Vec<HashMap<String, usize>>,
    /// Per sample: its annotation indices in table order (the devkit's `sample['anns']`).
    sample_anns: Vec<Vec<usize>>,
    /// Per annotation: its category index.
    ann_category: Vec<usize>,
    /// Per sample_data: its sensor index.
    data_sensor: Vec<usize>,
}

fn load_table<T: DeserializeOwned>(dir: &Path, name: &str) -> Result<Vec<T>> {
    let path = dir.join(format!("{name}.json"));
    let text = std::fs::read_to_string(&path)
        .map_err(|e| Error::Data(format!("{}: cannot read the nuScenes table `{name}`: {e}", path.display())))?;
    serde_json::from_str(&text)
        .map_err(|e| Error::Data(format!("{}: not a valid nuScenes `{name}` table: {e}", path.display())))
}

fn index_of<T>(table: &'static str, rows: &[T], token: impl Fn(&T) -> &str) -> Result<HashMap<String, usize>> {
    let mut map = HashMap::with_capacity(rows.len());
    for (i, r) in rows.iter().enumerate() {
        if map.insert(token(r).to_string(), i).is_some() {
            return Err(Error::Data(format!("table `{table}`: token {} appears twice", token(r))));
        }
    }
    Ok(map)
}

/// The tables [`NuScenes::load`] requires (`<name>.json` in the version folder); `log` is optional.
pub const REQUIRED_TABLES: [&str; 10] = [
    "sample",
    "sample_data",
    "sample_annotation",
    "ego_pose",
    "calibrated_sensor",
    "sensor",
    "scene",
    "category",
    "attribute",
    "instance",
];

impl NuScenes {
    /// Loads `root/version/*.json`. Every table the metric and the frame builder read must be present
    /// (`log.json` may be absent); every token reference is checked.
    pub fn load(root: impl AsRef<Path>, version: &str) -> Result<NuScenes> {
        let root = root.as_ref().to_path_buf();
        let dir = root.join(version);
        if !dir.is_dir() {
            return Err(Error::Data(format!(
                "{}: no nuScenes table folder (is {} the dataset root and `{version}` its version, e.g. v1.0-mini?)",
                dir.display(),
                root.display()
            )));
        }
        let missing: Vec<&str> =
            REQUIRED_TABLES.iter().copied().filter(|t| !dir.join(format!("{t}.json")).is_file()).collect();
        if !missing.is_empty() {
            return Err(Error::Data(format!(
                "{}: missing nuScenes table(s) {}",
                dir.display(),
                missing.iter().map(|t| format!("{t}.json")).collect::<Vec<_>>().join(", ")
            )));
        }
        let log = if dir.join("log.json").is_file() { load_table(&dir, "log")? } else { Vec::new() };
        let mut nusc = NuScenes {
            root,
            version: version.to_string(),
            sample: load_table(&dir, "sample")?,
            sample_data: load_table(&dir, "sample_data")?,
            sample_annotation: load_table(&dir, "sample_annotation")?,
            ego_pose: load_table(&dir, "ego_pose")?,
            calibrated_sensor: load_table(&dir, "calibrated_sensor")?,
            sensor: load_table(&dir, "sensor")?,
            scene: load_table(&dir, "scene")?,
            category: load_table(&dir, "category")?,
            attribute: load_table(&dir, "attribute")?,
            instance: load_table(&dir, "instance")?,
            log,
            index: HashMap::new(),
            sample_key_data: Vec::new(),
            sample_anns: Vec::new(),
            ann_category: Vec::new(),
            data_sensor: Vec::new(),
        };
        nusc.build_index()?;
        nusc.check_poses()?;
        Ok(nusc)
    }

    /// Every ego pose and sensor calibration has finite values and a non-zero rotation quaternion. The
    /// devkit (pyquaternion) turns a zero quaternion into a zero "rotation" matrix, which collapses every
    /// point and image ray: an error here, as in `frame.json`. (Annotation quaternions are not checked:
    /// the devkit only takes their yaw, 0 for a zero quaternion, as [`quaternion::yaw`] does.)
    fn check_poses(&self) -> Result<()> {
        let records = self.ego_pose.iter().map(|p| ("ego_pose", &p.token, &p.translation, &p.rotation));
        let sensors =
            self.calibrated_sensor.iter().map(|c| ("calibrated_sensor", &c.token, &c.translation, &c.rotation));
        for (table, token, t, q) in records.chain(sensors) {
            let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !(norm.is_finite() && norm > 0.0) {
                return Err(Error::Data(format!(
                    "{table}.json: record {token}: rotation {q:?} is not a finite non-zero quaternion"
                )));
            }
            if !t.iter().all(|v| (*v as f32).is_finite()) {
                return Err(Error::Data(format!(
                    "{table}.json: record {token}: translation {t:?} is not finite as float32 (|v| < 3.4e38)"
                )));
            }
        }
        for c in &self.calibrated_sensor {
            if !c.camera_intrinsic.iter().flatten().all(|v| (*v as f32).is_finite()) {
                return Err(Error::Data(format!(
                    "calibrated_sensor.json: record {}: camera_intrinsic is not finite as float32",
                    c.token
                )));
            }
        }
        Ok(())
    }

    fn build_index(&mut self) -> Result<()> {
        let ix = &mut self.index;
        ix.insert("sample", index_of("sample", &self.sample, |r| &r.token)?);
        ix.insert("sample_data", index_of("sample_data", &self.sample_data, |r| &r.token)?);
        ix.insert("sample_annotation", index_of("sample_annotation", &self.sample_annotation, |r| &r.token)?);
        ix.insert("ego_pose", index_of("ego_pose", &self.ego_pose, |r| &r.token)?);
        ix.insert("calibrated_sensor", index_of("calibrated_sensor", &self.calibrated_sensor, |r| &r.token)?);
        ix.insert("sensor", index_of("sensor", &self.sensor, |r| &r.token)?);
        ix.insert("scene", index_of("scene", &self.scene, |r| &r.token)?);
        ix.insert("category", index_of("category", &self.category, |r| &r.token)?);
        ix.insert("attribute", index_of("attribute", &self.attribute, |r| &r.token)?);
        ix.insert("instance", index_of("instance", &self.instance, |r| &r.token)?);
        ix.insert("log", index_of("log", &self.log, |r| &r.token)?);

        let link = |ix: &HashMap<&'static str, HashMap<String, usize>>,
                    table: &'static str,
                    token: &str,
                    from: &str,
                    field: &str|
         -> Result<usize> {
            ix[table].get(token).copied().ok_or_else(|| {
                Error::Data(format!("{from}: field `{field}` names {table} token `{token}`, which does not exist"))
            })
        };
        let optional = |ix: &HashMap<&'static str, HashMap<String, usize>>,
                        table: &'static str,
                        token: &str,
                        from: &str,
                        field: &str|
         -> Result<()> {
            if token.is_empty() {
                Ok(())
            } else {
                link(ix, table, token, from, field).map(|_| ())
            }
        };

        for s in &self.sample {
            let from = format!("sample {}", s.token);
            link(&self.index, "scene", &s.scene_token, &from, "scene_token")?;
            optional(&self.index, "sample", &s.prev, &from, "prev")?;
            optional(&self.index, "sample", &s.next, &from, "next")?;
        }
        for s in &self.scene {
            link(&self.index, "sample", &s.first_sample_token, &format!("scene {}", s.name), "first_sample_token")?;
        }
        self.sample_key_data = vec![HashMap::new(); self.sample.len()];
        self.data_sensor = Vec::with_capacity(self.sample_data.len());
        for d in &self.sample_data {
            let from = format!("sample_data {}", d.token);
            let sample = link(&self.index, "sample", &d.sample_token, &from, "sample_token")?;
            link(&self.index, "ego_pose", &d.ego_pose_token, &from, "ego_pose_token")?;
            let cs =
                link(&self.index, "calibrated_sensor", &d.calibrated_sensor_token, &from, "calibrated_sensor_token")?;
            let cs_from = format!("calibrated_sensor {}", self.calibrated_sensor[cs].token);
            let sensor =
                link(&self.index, "sensor", &self.calibrated_sensor[cs].sensor_token, &cs_from, "sensor_token")?;
            optional(&self.index, "sample_data", &d.prev, &from, "prev")?;
            optional(&self.index, "sample_data", &d.next, &from, "next")?;
            self.data_sensor.push(sensor);
            if d.is_key_frame {
                let i = self.data_sensor.len() - 1;
                self.sample_key_data[sample].insert(self.sensor[sensor].channel.clone(), i);
            }
        }
        let mut instance_category = Vec::with_capacity(self.instance.len());
        for inst in &self.instance {
            let from = format!("instance {}", inst.token);
            instance_category.push(link(&self.index, "category", &inst.category_token, &from, "category_token")?);
        }
        self.sample_anns = vec![Vec::new(); self.sample.len()];
        self.ann_category = Vec::with_capacity(self.sample_annotation.len());
        for (i, a) in self.sample_annotation.iter().enumerate() {
            let from = format!("sample_annotation {}", a.token);
            let sample = link(&self.index, "sample", &a.sample_token, &from, "sample_token")?;
            let inst = link(&self.index, "instance", &a.instance_token, &from, "instance_token")?;
            for t in &a.attribute_tokens {
                link(&self.index, "attribute", t, &from, "attribute_tokens")?;
            }
            optional(&self.index, "sample_annotation", &a.prev, &from, "prev")?;
            optional(&self.index, "sample_annotation", &a.next, &from, "next")?;
            self.sample_anns[sample].push(i);
            self.ann_category.push(instance_category[inst]);
        }
        Ok(())
    }

    /// The table index of `token` in `table` (`"sample"`, `"sample_data"`, …), if present.
    pub fn find(&self, table: &str, token: &str) -> Option<usize> {
        self.index.get(table)?.get(token).copied()
    }

    pub fn sample_by_token(&self, token: &str) -> Option<&Sample> {
        self.find("sample", token).map(|i| &self.sample[i])
    }

    pub fn scene_of_sample(&self, sample: &Sample) -> &Scene {
        &self.scene[self.index["scene"][&sample.scene_token]]
    }

    /// The key-frame sample_data of `channel` (e.g. `LIDAR_TOP`) of a sample, if it has one.
    pub fn key_data(&self, sample: &Sample, channel: &str) -> Option<&SampleData> {
        let s = self.index["sample"][&sample.token];
        self.sample_key_data[s].get(channel).map(|&i| &self.sample_data[i])
    }

    pub fn ego_pose_of(&self, data: &SampleData) -> &EgoPose {
        &self.ego_pose[self.index["ego_pose"][&data.ego_pose_token]]
    }

    pub fn calibrated_sensor_of(&self, data: &SampleData) -> &CalibratedSensor {
        &self.calibrated_sensor[self.index["calibrated_sensor"][&data.calibrated_sensor_token]]
    }

    pub fn sensor_of(&self, data: &SampleData) -> &Sensor {
        let i = self.index["sample_data"][&data.token];
        &self.sensor[self.data_sensor[i]]
    }

    /// A sample's annotations in table order.
    pub fn annotations(&self, sample: &Sample) -> impl Iterator<Item = &SampleAnnotation> {
        let s = self.index["sample"][&sample.token];
        self.sample_anns[s].iter().map(|&i| &self.sample_annotation[i])
    }

    pub fn annotation(&self, token: &str) -> Option<&SampleAnnotation> {
        self.find("sample_annotation", token).map(|i| &self.sample_annotation[i])
    }

    /// The category name of an annotation (through its instance), e.g. `vehicle.car`.
    pub fn category_name(&self, ann: &SampleAnnotation) -> &str {
        &self.category[self.ann_category[self.index["sample_annotation"][&ann.token]]].name
    }

    pub fn attribute_name(&self, token: &str) -> Option<&str> {
        self.find("attribute", token).map(|i| self.attribute[i].name.as_str())
    }

    /// The samples of the scenes named in `scene_names`, in sample-table order (as the devkit's `load_gt`).
    pub fn samples_of_scenes(&self, scene_names: &[String]) -> Vec<&Sample> {
        self.sample.iter().filter(|s| scene_names.iter().any(|n| *n == self.scene_of_sample(s).name)).collect()
    }

    /// The devkit's `box_velocity`: the global velocity `[vx, vy, vz]` (m/s) of an annotation from its
    /// neighbours' positions — centred difference when it has both, one-sided otherwise; NaN when it has
    /// neither or the time span exceeds `max_time_diff` s (doubled for a centred difference; the devkit's
    /// default is 1.5).
    pub fn box_velocity(&self, ann: &SampleAnnotation, max_time_diff: f64) -> [f64; 3] {
        let nan = [f64::NAN; 3];
        let (has_prev, has_next) = (!ann.prev.is_empty(), !ann.next.is_empty());
        if !has_prev && !has_next {
            return nan;
        }
        let first = if has_prev { self.annotation(&ann.prev).unwrap_or(ann) } else { ann };
        let last = if has_next { self.annotation(&ann.next).unwrap_or(ann) } else { ann };
        let time =
            |a: &SampleAnnotation| 1e-6 * self.sample_by_token(&a.sample_token).map_or(0, |s| s.timestamp) as f64;
        let dt = time(last) - time(first);
        let max = if has_prev && has_next { 2.0 * max_time_diff } else { max_time_diff };
        if dt > max {
            return nan;
        }
        std::array::from_fn(|k| (last.translation[k] - first.translation[k]) / dt)
    }
}
