//! One function per reader of untrusted bytes: it feeds `data` to the library's reader the way the
//! CLI would and discards the result. A reader may return `Ok` or `Err`; any panic, abort or hang
//! is a bug. Shared by the fuzz targets (`fuzz/fuzz_targets/*.rs`) and by the regression test that
//! replays every committed crash input (`tests/fuzz_regressions.rs`), so both run the same code.
//!
//! Readers that only take a path get their bytes through a scratch folder of their own.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;

use bevdilation::detections::DetectionsFile;
use bevdilation::eval::results::Submission;
use bevdilation::frame::{self, FrameData, RgbImage};
use bevdilation::model::config::Config;
use bevdilation::model::weights::{self, Weights};
use bevdilation::nuscenes::{self, NuScenes};

/// The config every frame and weights input is read against (the tiny one: small images).
const TINY_CONFIG: &str = include_str!("../configs/bevdilation-tiny.json");

/// The nuScenes tables in the order a `nuscenes` input gives them, separated by NUL bytes (a table
/// the input does not reach is absent): the required ones, then the optional `log`.
fn nuscenes_tables() -> impl Iterator<Item = &'static str> {
    bevdilation::nuscenes::REQUIRED_TABLES.into_iter().chain(["log"])
}

fn tiny() -> &'static Config {
    static CFG: OnceLock<Config> = OnceLock::new();
    CFG.get_or_init(|| Config::from_json(TINY_CONFIG).expect("the tiny config parses"))
}

/// A folder of its own for one call, removed when dropped.
struct Scratch(PathBuf);

impl Scratch {
    fn new(target: &str) -> Scratch {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        // /dev/shm when there is one: the fuzzers write a file per execution.
        let base = if Path::new("/dev/shm").is_dir() { PathBuf::from("/dev/shm") } else { std::env::temp_dir() };
        let dir = base.join(format!("bevdilation-fuzz-{target}-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch folder");
        Scratch(dir)
    }

    fn write(&self, name: &str, bytes: &[u8]) -> PathBuf {
        let path = self.0.join(name);
        std::fs::write(&path, bytes).expect("scratch file");
        path
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// `frame.json`, a NUL byte, then the points file's bytes (`points.bin`; no NUL: no points file).
/// The folder also holds a valid image per tiny-config camera, `CAM_FRONT.png` and `CAM_BACK.png`,
/// so an input can get past the images to the calibration checks.
pub fn frame(data: &[u8]) {
    static IMAGE: OnceLock<Vec<u8>> = OnceLock::new();
    let image = IMAGE.get_or_init(|| {
        let [h, w] = tiny().camera.src_size_hw;
        let dir = Scratch::new("frame-image");
        let path = dir.0.join("image.png");
        let rgb = RgbImage { width: w, height: h, data: (0..w * h * 3).map(|i| (i % 251) as u8).collect() };
        frame::write_png(&path, &rgb).expect("tiny image");
        std::fs::read(&path).expect("tiny image")
    });
    let (json, points) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], Some(&data[i + 1..])),
        None => (data, None),
    };
    let dir = Scratch::new("frame");
    for name in &tiny().camera.names {
        dir.write(&format!("{name}.png"), image);
    }
    dir.write("frame.json", json);
    if let Some(points) = points {
        dir.write("points.bin", points);
    }
    let cfg = tiny();
    let _ = FrameData::count_points(&dir.0, cfg.lidar.point_features);
    let _ = FrameData::read(&dir.0, cfg);
}

/// A PNG or JPEG file.
pub fn image(data: &[u8]) {
    let dir = Scratch::new("image");
    let _ = frame::read_image(&dir.write("image", data), None);
}

/// A safetensors file checked against the tiny config's tensor table.
pub fn weights(data: &[u8]) {
    let dir = Scratch::new("weights");
    let path = dir.write("weights.safetensors", data);
    let (w, report) = Weights::inspect(&path, tiny(), "");
    let _ = report.to_string();
    if let Some(w) = w {
        for spec in weights::table(tiny()).iter().filter(|s| !s.training_only()) {
            let _ = w.tensor(&spec.key);
        }
    }
}

/// A config JSON file, then the tensor table its sizes give.
pub fn config(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(cfg) = Config::from_json(text) {
        let _ = weights::format_table(&weights::table(&cfg));
    }
}

/// A nuScenes detection results file (`results_nusc.json`), each box converted for evaluation.
pub fn results(data: &[u8]) {
    let Ok(sub) = Submission::parse(data) else { return };
    for (token, boxes) in &sub.results.0 {
        for b in boxes {
            let _ = b.to_eval_box(&[0.0; 3], || token.clone());
        }
    }
}

/// A detections file as `detect` writes it.
pub fn detections(data: &[u8]) {
    let dir = Scratch::new("detections");
    if let Ok(file) = DetectionsFile::read(&dir.write("detections.json", data)) {
        let _ = file.to_json();
    }
}

/// The nuScenes tables (see [`nuscenes_tables`]), then the lookups the evaluation and the frame
/// builder make on a loaded dataset.
pub fn nuscenes(data: &[u8]) {
    let dir = Scratch::new("nuscenes");
    let version = "v1.0-mini";
    std::fs::create_dir_all(dir.0.join(version)).expect("scratch folder");
    for (name, table) in nuscenes_tables().zip(data.split(|&b| b == 0)) {
        dir.write(&format!("{version}/{name}.json"), table);
    }
    let Ok(nusc) = NuScenes::load(&dir.0, version) else { return };
    for sample in &nusc.sample {
        let _ = nusc.scene_of_sample(sample);
        for ann in nusc.annotations(sample) {
            let _ = nusc.category_name(ann);
            let _ = nusc.box_velocity(ann, 1.5);
            for t in &ann.attribute_tokens {
                let _ = nusc.attribute_name(t);
            }
        }
        if let Some(lidar) = nusc.key_data(sample, "LIDAR_TOP") {
            let _ = nusc.ego_pose_of(lidar);
            let _ = nusc.calibrated_sensor_of(lidar);
            let _ = nusc.sensor_of(lidar);
            let _ = nuscenes::frames::sweep_readings(&nusc, lidar, 10);
        }
    }
}
