//! The frame directory format: write/read round trip, pose forms, camera matching against the
//! config, image decoding (PNG, JPEG against Pillow's decode) and every malformed-input error.

use std::fs;
use std::path::{Path, PathBuf};

use bevdilation::frame::{quaternion_to_matrix, read_image, FrameData, RgbImage};
use bevdilation::model::config::Config;

fn tiny() -> Config {
    Config::load("configs/bevdilation-tiny.json").unwrap()
}

/// A fresh, empty scratch directory for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("frame-tests").join(name);
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

/// A frame for `cfg` with distinct images, calibrations and points (so a mix-up shows).
fn sample_frame(cfg: &Config) -> FrameData {
    let [h, w] = cfg.camera.src_size_hw;
    let f = cfg.lidar.point_features;
    let cameras = cfg
        .camera
        .names
        .iter()
        .enumerate()
        .map(|(c, name)| bevdilation::frame::CameraView {
            name: name.clone(),
            intrinsics: [[100.0 + c as f64, 0.0, 160.5], [0.0, 101.0, 60.25], [0.0, 0.0, 1.0]],
            sensor2ego: [
                [0.0, 0.0, 1.0, 1.5],
                [-1.0, 0.0, 0.0, 0.1 * c as f64],
                [0.0, -1.0, 0.0, 1.6],
                [0.0, 0.0, 0.0, 1.0],
            ],
            ego2global: None,
            image: RgbImage {
                width: w,
                height: h,
                data: (0..w * h * 3).map(|i| ((i * (7 + c)) % 251) as u8).collect(),
            },
        })
        .collect();
    let points = (0..37 * f).map(|i| (i as f32 * 0.37).sin() * 20.0).collect();
    FrameData { points, point_features: f, cameras, ego2global: None, sample_token: Some("tok".into()) }
}

fn read_err(dir: &Path) -> String {
    FrameData::read(dir, &tiny()).unwrap_err().to_string()
}

fn edit_json(dir: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join("frame.json");
    let mut v: serde_json::Value = serde_json::from_str(&fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut v);
    fs::write(path, serde_json::to_string(&v).unwrap()).unwrap();
}

#[test]
fn write_then_read_gives_the_same_frame() {
    let cfg = tiny();
    let frame = sample_frame(&cfg);
    let dir = scratch("roundtrip");
    frame.write(&dir).unwrap();
    let back = FrameData::read(&dir, &cfg).unwrap();
    assert_eq!(back, frame);
    assert_eq!(back.num_points(), 37);
}

#[test]
fn cameras_are_matched_by_name_and_returned_in_config_order() {
    let cfg = tiny();
    let frame = sample_frame(&cfg);
    let dir = scratch("order");
    frame.write(&dir).unwrap();
    edit_json(&dir, |v| v["cameras"].as_array_mut().unwrap().reverse());
    let back = FrameData::read(&dir, &cfg).unwrap();
    assert_eq!(back.cameras, frame.cameras);
}

#[test]
fn translation_and_quaternion_pose_is_a_rigid_matrix() {
    // 90 degrees about z: x -> y, y -> -x.
    let s = std::f64::consts::FRAC_1_SQRT_2;
    let r = quaternion_to_matrix([s, 0.0, 0.0, s]).unwrap();
    let want = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
    for i in 0..3 {
        for j in 0..3 {
            assert!((r[i][j] - want[i][j]).abs() < 1e-12, "R[{i}][{j}] = {}", r[i][j]);
        }
    }
    // Not normalised on input: scaled quaternions give the same rotation.
    assert_eq!(quaternion_to_matrix([2.0 * s, 0.0, 0.0, 2.0 * s]).map(|m| m.map(|r| r.map(|v| v.round()))), Some(want));
    assert!(quaternion_to_matrix([0.0; 4]).is_none());

    let cfg = tiny();
    let dir = scratch("quaternion");
    sample_frame(&cfg).write(&dir).unwrap();
    edit_json(&dir, |v| {
        v["cameras"][1]["sensor2ego"] =
            serde_json::json!({"translation": [1.0, 2.0, 3.0], "rotation": [s, 0.0, 0.0, s]})
    });
    let back = FrameData::read(&dir, &cfg).unwrap();
    let m = back.cameras[1].sensor2ego;
    for i in 0..3 {
        for j in 0..3 {
            assert!((m[i][j] - want[i][j]).abs() < 1e-12);
        }
    }
    assert_eq!([m[0][3], m[1][3], m[2][3]], [1.0, 2.0, 3.0]);
    assert_eq!(m[3], [0.0, 0.0, 0.0, 1.0]);
}

#[test]
fn camera_mismatches_are_errors_naming_the_camera() {
    let cfg = tiny();
    let dir = scratch("cameras");
    sample_frame(&cfg).write(&dir).unwrap();
    let original = fs::read_to_string(dir.join("frame.json")).unwrap();

    edit_json(&dir, |v| {
        v["cameras"].as_array_mut().unwrap().pop();
    });
    let e = read_err(&dir);
    assert!(e.contains("missing") && e.contains("CAM_BACK"), "{e}");

    fs::write(dir.join("frame.json"), &original).unwrap();
    edit_json(&dir, |v| v["cameras"][1]["name"] = "CAM_SIDEWAYS".into());
    let e = read_err(&dir);
    assert!(e.contains("CAM_SIDEWAYS"), "{e}");

    fs::write(dir.join("frame.json"), &original).unwrap();
    edit_json(&dir, |v| v["cameras"][1]["name"] = "CAM_FRONT".into());
    let e = read_err(&dir);
    assert!(e.contains("twice") && e.contains("CAM_FRONT"), "{e}");

    fs::write(dir.join("frame.json"), &original).unwrap();
    edit_json(&dir, |v| {
        v["cameras"][0]["ego2global"] = serde_json::json!({"translation": [0, 0, 0], "rotation": [1, 0, 0, 0]})
    });
    let e = read_err(&dir);
    assert!(e.contains("ego2global") && e.contains("all or none"), "{e}");

    fs::write(dir.join("frame.json"), &original).unwrap();
    edit_json(&dir, |v| {
        v["cameras"][0]["sensor2ego"] = serde_json::json!({"translation": [0, 0, 0], "rotation": [0, 0, 0, 0]})
    });
    let e = read_err(&dir);
    assert!(e.contains("CAM_FRONT") && e.contains("quaternion"), "{e}");

    fs::write(dir.join("frame.json"), &original).unwrap();
    edit_json(&dir, |v| v["cameras"][0]["lens"] = "fisheye".into());
    let e = read_err(&dir);
    assert!(e.contains("lens"), "unknown fields are refused, not ignored: {e}");
}

#[test]
fn file_problems_are_errors_naming_the_file() {
    let cfg = tiny();
    let dir = scratch("files");
    sample_frame(&cfg).write(&dir).unwrap();

    let points = dir.join("points.bin");
    let bytes = fs::read(&points).unwrap();
    fs::write(&points, &bytes[..bytes.len() - 3]).unwrap();
    let e = read_err(&dir);
    assert!(e.contains("points.bin") && e.contains("whole rows"), "{e}");
    fs::write(&points, &bytes).unwrap();

    let image = dir.join("CAM_BACK.png");
    let small = RgbImage { width: 4, height: 2, data: vec![9; 24] };
    bevdilation::frame::write_png(&image, &small).unwrap();
    let e = read_err(&dir);
    let [h, w] = cfg.camera.src_size_hw;
    assert!(
        e.contains("CAM_BACK.png") && e.contains("4x2 (WxH)") && e.contains(&format!("{w}x{h} is expected")),
        "{e}"
    );

    fs::write(&image, b"not an image").unwrap();
    let e = read_err(&dir);
    assert!(e.contains("neither a PNG nor a JPEG"), "{e}");

    fs::remove_file(&image).unwrap();
    let e = read_err(&dir);
    assert!(e.contains("CAM_BACK.png"), "{e}");

    fs::write(dir.join("frame.json"), "{\"points\": ").unwrap();
    let e = read_err(&dir);
    assert!(e.contains("frame.json"), "{e}");

    let e = FrameData::read(&dir.join("absent"), &cfg).unwrap_err().to_string();
    assert!(e.contains("frame.json"), "{e}");
}

#[test]
fn jpeg_decodes_as_pillow_does_and_rgba_drops_alpha() {
    let data = Path::new("tests/data/images");
    let jpeg = read_image(&data.join("gradient.jpg"), Some([12, 20])).unwrap();
    let pillow = read_image(&data.join("gradient-jpg-decoded-by-pillow.png"), Some([12, 20])).unwrap();
    assert_eq!((jpeg.width, jpeg.height), (20, 12));
    assert!(jpeg == pillow, "JPEG differs from Pillow's decode"); // tests/it/jpeg.rs covers every JPEG kind

    let rgba = read_image(&data.join("gradient-rgba.png"), None).unwrap();
    assert_eq!((rgba.width, rgba.height, rgba.data.len()), (20, 12, 20 * 12 * 3));
    // The RGBA PNG was written from the lossless gradient: x*12, y*20, (7x + 11y) mod 256.
    for (i, px) in rgba.data.chunks_exact(3).enumerate() {
        let (x, y) = (i % 20, i / 20);
        assert_eq!(px, [(x * 12) as u8, (y * 20) as u8, ((x * 7 + y * 11) % 256) as u8], "pixel {x},{y}");
    }

    // A grayscale JPEG becomes gray RGB, as Pillow's convert("RGB") makes it.
    let gray = read_image(&data.join("gray.jpg"), None).unwrap();
    assert_eq!((gray.width, gray.height), (20, 12));
    assert!(gray.data.chunks_exact(3).all(|p| p[0] == p[1] && p[1] == p[2]), "gray pixels have equal channels");
}
