//! A custom camera rig through a config: three cameras of our own (names, resolution, mounting,
//! focal lengths) on the tiny model's network. The config names the cameras and their image size;
//! each frame brings their calibration; the detector resizes and crops the images to the network
//! input itself (the config's `input_size_hw` and `resize_test`).
//!
//! `cargo run --example custom_rig`
//!
//! The frame is rendered from a synthetic scene as this rig would see it.

use bevdilation::synth::{render, scan, LidarParams, Scene, SceneParams, SynthCamera};
use bevdilation::{Config, Detector, DetectorOptions, FrameData, Mat4, Result};

/// Our cameras: name, heading of the optical axis (degrees, 0 = ahead, counter-clockwise), mount in
/// the ego frame (metres) and focal length (pixels).
pub const RIG: [(&str, f64, [f64; 3], f64); 3] = [
    ("front_wide", 0.0, [1.5, 0.0, 1.6], 240.0),
    ("rear_left", 135.0, [0.0, 0.8, 1.7], 280.0),
    ("rear_right", -135.0, [0.0, -0.8, 1.7], 280.0),
];
/// Their image size `[height, width]`.
pub const IMAGE_HW: [usize; 2] = [180, 480];

/// The tiny config with this rig: only the `camera.names` and `camera.src_size_hw` fields change, so
/// the tiny model's weights still fit. A config file edited the same way does the same.
pub fn config() -> Result<Config> {
    let mut json: serde_json::Value =
        serde_json::from_str(bevdilation::tiny::CONFIG_JSON).expect("the tiny config is JSON");
    json["camera"]["names"] = RIG.iter().map(|c| c.0).collect();
    json["camera"]["src_size_hw"] = serde_json::json!(IMAGE_HW);
    Config::from_json(&json.to_string())
}

/// The rig's cameras: intrinsics for [`IMAGE_HW`] and the camera-to-ego transform.
pub fn cameras() -> Vec<SynthCamera> {
    let [h, w] = IMAGE_HW.map(|v| v as f64);
    RIG.iter()
        .map(|&(name, yaw_deg, t, f)| {
            let (s, c) = yaw_deg.to_radians().sin_cos();
            // Columns: the camera's right, down and forward axes in the ego frame.
            let sensor2ego: Mat4 =
                [[s, 0.0, c, t[0]], [-c, 0.0, s, t[1]], [0.0, -1.0, 0.0, t[2]], [0.0, 0.0, 0.0, 1.0]];
            SynthCamera {
                name: name.to_string(),
                intrinsics: [[f, 0.0, w / 2.0], [0.0, f, h / 2.0], [0.0, 0.0, 1.0]],
                sensor2ego,
            }
        })
        .collect()
}

/// A synthetic scene seen by the rig and a 10-sweep LiDAR, and its number of objects.
pub fn frame(cfg: &Config, seed: u64) -> Result<(FrameData, usize)> {
    let lidar = LidarParams::default();
    let params = SceneParams { history: lidar.sweep_interval * lidar.sweeps as f64, ..SceneParams::default() };
    let scene = Scene::random(cfg, &params, seed)?;
    let mut views = Vec::new();
    for cam in cameras() {
        let image = render(&scene, &cam, IMAGE_HW)?;
        views.push(bevdilation::frame::CameraView {
            name: cam.name,
            intrinsics: cam.intrinsics,
            sensor2ego: cam.sensor2ego,
            ego2global: None,
            image,
        });
    }
    let points = scan(&scene, &lidar, seed).points;
    let frame = FrameData { points, point_features: 5, cameras: views, ego2global: None, sample_token: None };
    Ok((frame, scene.boxes.len()))
}

#[allow(dead_code)]
fn main() -> Result<()> {
    let cfg = config()?;
    let weights = bevdilation::tiny::weights(&cfg)?;
    let gpu = std::sync::Arc::new(bevdilation::Gpu::new()?);
    let mut detector = Detector::with_weights(gpu, cfg, &weights, DetectorOptions::default())?;
    let (frame, objects) = frame(detector.config(), 7)?;
    let out = detector.detect(&frame)?;
    println!(
        "cameras {:?} at {}x{}; {objects} objects in the scene",
        detector.config().camera.names,
        IMAGE_HW[1],
        IMAGE_HW[0]
    );
    for b in out.scoring_at_least(0.3) {
        println!("  {:<20} {:.2} at ({:6.2}, {:6.2})", b.label, b.score.unwrap_or(0.0), b.center[0], b.center[1]);
    }
    Ok(())
}
