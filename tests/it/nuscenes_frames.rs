//! The nuScenes frame builder (`bevdilation::nuscenes::frames`) on the fabricated dataset
//! `tests/data/nuscenes-frames/` (tools/nuscenes_fixture/make_frames_fixture.py): every point against an
//! independent transform written here with plain 4x4 matrices built from the tables' quaternions (the original's
//! chain sweep sensor → sweep ego → global → key ego → key LiDAR, then `ToEgo` to CAM_FRONT's ego), the 1 m
//! square of `_remove_close` on sweeps only, the time lags, the prev walk through an earlier key frame, the
//! padding of a scene's first sample, cameras in config order, and a missing sweep file.
//! Tolerance 1e-5 m: the expected values are exact f64 of the f32 inputs; the builder rounds to f32 twice
//! (after the sweep transform and after ToEgo), a few ulps of coordinates below 20 m (~2e-6 each).

use std::path::{Path, PathBuf};

use bevdilation::model::Config;
use bevdilation::nuscenes::frames::{build_frame, count_points};
use bevdilation::nuscenes::NuScenes;

type M = [[f64; 4]; 4];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/nuscenes-frames")
}

fn config() -> Config {
    Config::load(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("configs/bevdilation-tiny.json")).unwrap()
}

/// `[R(q) t; 0 1]`, R from the unit quaternion (w, x, y, z) by the textbook formula.
fn rigid(t: [f64; 3], q: [f64; 4]) -> M {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let (w, x, y, z) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
    [
        [w * w + x * x - y * y - z * z, 2.0 * (x * y - w * z), 2.0 * (x * z + w * y), t[0]],
        [2.0 * (x * y + w * z), w * w - x * x + y * y - z * z, 2.0 * (y * z - w * x), t[1]],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), w * w - x * x - y * y + z * z, t[2]],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

/// The inverse of a rigid transform: `[Rᵀ, -Rᵀ t]`.
fn inv(m: &M) -> M {
    let mut o = [[0.0; 4]; 4];
    for i in 0..3 {
        for j in 0..3 {
            o[i][j] = m[j][i];
        }
        o[i][3] = -(0..3).map(|k| m[k][i] * m[k][3]).sum::<f64>();
    }
    o[3][3] = 1.0;
    o
}

fn mul(a: &M, b: &M) -> M {
    let mut o = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            o[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    o
}

fn apply(m: &M, p: &[f32]) -> [f64; 3] {
    std::array::from_fn(|i| (0..3).map(|k| m[i][k] * p[k] as f64).sum::<f64>() + m[i][3])
}

fn rows(path: &Path) -> Vec<[f32; 5]> {
    let b = std::fs::read(path).unwrap();
    b.chunks_exact(20)
        .map(|r| std::array::from_fn(|k| f32::from_le_bytes(r[4 * k..4 * k + 4].try_into().unwrap())))
        .collect()
}

/// The ego pose and the sensor pose of a sample_data record, from the tables.
fn poses(nusc: &NuScenes, token: &str) -> (M, M, i64, PathBuf) {
    let d = &nusc.sample_data[nusc.find("sample_data", token).unwrap()];
    let e = nusc.ego_pose_of(d);
    let c = nusc.calibrated_sensor_of(d);
    (rigid(e.translation, e.rotation), rigid(c.translation, c.rotation), d.timestamp, root().join(&d.filename))
}

/// The expected points of sample `sample` with the sweeps `sweep_tokens` (newest first) or, when `pad`,
/// the key sweep repeated: `(x, y, z, intensity, lag)`.
fn expected(nusc: &NuScenes, sample: &str, sweep_tokens: &[&str], pad: usize) -> Vec<[f64; 5]> {
    let s = nusc.sample_by_token(sample).unwrap();
    let (key_ego, key_lidar, _, key_path) = poses(nusc, &format!("lidar-{sample}"));
    let (cam_ego, _, _, _) = poses(nusc, &format!("cam_front-{sample}"));
    let to_ego = mul(&inv(&cam_ego), &mul(&key_ego, &key_lidar));
    let close = |p: &[f32; 5]| p[0].abs() < 1.0 && p[1].abs() < 1.0;
    let mut out = Vec::new();
    let key = rows(&key_path);
    for p in &key {
        let q = apply(&to_ego, p);
        out.push([q[0], q[1], q[2], p[3] as f64, 0.0]);
    }
    for _ in 0..pad {
        for p in key.iter().filter(|p| !close(p)) {
            let q = apply(&to_ego, p);
            out.push([q[0], q[1], q[2], p[3] as f64, 0.0]);
        }
    }
    for t in sweep_tokens {
        let (ego, lidar, ts, path) = poses(nusc, t);
        let sweep2key = mul(&inv(&mul(&key_ego, &key_lidar)), &mul(&ego, &lidar));
        for p in rows(&path).iter().filter(|p| !close(p)) {
            let k = apply(&sweep2key, p);
            let q = apply(&to_ego, &[k[0] as f32, k[1] as f32, k[2] as f32]);
            out.push([q[0], q[1], q[2], p[3] as f64, (s.timestamp - ts) as f64 / 1e6]);
        }
    }
    out
}

fn check_points(got: &[f32], want: &[[f64; 5]], what: &str) {
    assert_eq!(got.len(), want.len() * 5, "{what}: point count");
    for (i, (g, w)) in got.chunks_exact(5).zip(want).enumerate() {
        for k in 0..5 {
            assert!((g[k] as f64 - w[k]).abs() < 1e-5, "{what}: point {i} value {k}: {} vs {}", g[k], w[k]);
        }
    }
}

#[test]
fn sweeps_transformed_filtered_and_lagged() {
    let nusc = NuScenes::load(root(), "v1.0-mini").unwrap();
    let cfg = config();
    let s1 = nusc.sample_by_token("s1").unwrap();

    let f = build_frame(&nusc, &root(), s1, &cfg, 2).unwrap();
    let want = expected(&nusc, "s1", &["lidar-sw2", "lidar-sw1"], 0);
    // 5 key points (none dropped: the key sweep is not filtered) + 2 sweeps of 5 points less 1 close one.
    assert_eq!(want.len(), 5 + 4 + 4);
    check_points(&f.points, &want, "s1, 2 sweeps");
    // The lags: 0.199 s and 0.352 s after the sample's timestamp.
    assert!((f.points[5 * 5 + 4] - 0.199).abs() < 1e-6 && (f.points[9 * 5 + 4] - 0.352).abs() < 1e-6);
    assert!(count_points(&nusc, &root(), s1, 2).unwrap() >= f.num_points());

    // A third sweep walks on into sample s0's key reading.
    let f = build_frame(&nusc, &root(), s1, &cfg, 3).unwrap();
    check_points(&f.points, &expected(&nusc, "s1", &["lidar-sw2", "lidar-sw1", "lidar-s0"], 0), "s1, 3 sweeps");
    // More sweeps than readings: the three there are.
    let f10 = build_frame(&nusc, &root(), s1, &cfg, 10).unwrap();
    assert_eq!(f10.points, f.points);
    let f0 = build_frame(&nusc, &root(), s1, &cfg, 0).unwrap();
    check_points(&f0.points, &expected(&nusc, "s1", &[], 0), "s1, key only");

    // The scene's first sample has no earlier reading: the key points, close ones removed, repeated.
    let s0 = nusc.sample_by_token("s0").unwrap();
    let f = build_frame(&nusc, &root(), s0, &cfg, 3).unwrap();
    check_points(&f.points, &expected(&nusc, "s0", &[], 3), "s0 padded");
    assert_eq!(count_points(&nusc, &root(), s0, 3).unwrap(), 20);
}

#[test]
fn cameras_in_config_order_with_their_poses() {
    let nusc = NuScenes::load(root(), "v1.0-mini").unwrap();
    let cfg = config();
    let f = build_frame(&nusc, &root(), nusc.sample_by_token("s1").unwrap(), &cfg, 1).unwrap();
    assert_eq!(f.sample_token.as_deref(), Some("s1"));
    let names: Vec<&str> = f.cameras.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, cfg.camera.names.iter().map(String::as_str).collect::<Vec<_>>());
    let close = |a: &M, b: &M| a.iter().flatten().zip(b.iter().flatten()).all(|(x, y)| (x - y).abs() < 1e-12);
    for cam in &f.cameras {
        let token = format!("{}-s1", cam.name.to_lowercase());
        let (ego, sensor, _, path) = poses(&nusc, &token);
        assert!(close(&cam.sensor2ego, &sensor), "{}: sensor2ego", cam.name);
        assert!(close(cam.ego2global.as_ref().unwrap(), &ego), "{}: ego2global", cam.name);
        let d = &nusc.sample_data[nusc.find("sample_data", &token).unwrap()];
        let k = &nusc.calibrated_sensor_of(d).camera_intrinsic;
        assert_eq!(cam.intrinsics.to_vec(), *k, "{}: intrinsics", cam.name);
        assert_eq!(
            cam.image,
            bevdilation::frame::read_image(&path, Some(cfg.camera.src_size_hw)).unwrap(),
            "{}: image",
            cam.name
        );
        assert_eq!([cam.image.height, cam.image.width], cfg.camera.src_size_hw);
    }
    // The frame's pose is CAM_FRONT's (the points' frame), not LIDAR_TOP's.
    let (cam_front_ego, _, _, _) = poses(&nusc, "cam_front-s1");
    assert!(close(f.ego2global.as_ref().unwrap(), &cam_front_ego));
}

#[test]
fn missing_files_are_named() {
    let tmp = std::env::temp_dir().join(format!("bevdilation-nusc-frames-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    copy_tree(&root(), &tmp);
    let nusc = NuScenes::load(&tmp, "v1.0-mini").unwrap();
    let cfg = config();
    let s1 = nusc.sample_by_token("s1").unwrap();
    let sweep = &nusc.sample_data[nusc.find("sample_data", "lidar-sw1").unwrap()].filename;
    std::fs::remove_file(tmp.join(sweep)).unwrap();
    // One sweep does not need the missing file; two do.
    build_frame(&nusc, &tmp, s1, &cfg, 1).unwrap();
    let e = build_frame(&nusc, &tmp, s1, &cfg, 2).unwrap_err().to_string();
    assert!(e.contains(sweep.as_str()), "{e}");
    let e = count_points(&nusc, &tmp, s1, 2).unwrap_err().to_string();
    assert!(e.contains(sweep.as_str()), "{e}");
    let image = &nusc.sample_data[nusc.find("sample_data", "cam_back-s1").unwrap()].filename;
    std::fs::remove_file(tmp.join(image)).unwrap();
    let e = build_frame(&nusc, &tmp, s1, &cfg, 1).unwrap_err().to_string();
    assert!(e.contains(image.as_str()), "{e}");
    let _ = std::fs::remove_dir_all(&tmp);
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_dir() {
            copy_tree(&e.path(), &to.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}
