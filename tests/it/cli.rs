//! `bevdilation detect` end to end: the built binary on the golden tiny frame written to a temporary
//! frame directory, with the golden weights file (`--prefix weights/`): the detections JSON against the
//! golden `final.*`, `--frames` over a folder of frames, and bad input (a missing frame directory, a
//! wrong camera set, weights of the wrong layout) giving a non-zero exit and a one-line message, no
//! panic. Skips without the golden file.
use crate::golden;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use bevdilation::detections::DetectionsFile;
use bevdilation::eval::Submission;
use bevdilation::model::Config;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn detect(args: &[&str]) -> Output {
    let config = root().join("configs/bevdilation-tiny.json");
    Command::new(env!("CARGO_BIN_EXE_bevdilation"))
        .arg("detect")
        .arg("--config")
        .arg(&config)
        .args(args)
        .output()
        .expect("the binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A fresh temporary directory for this test.
fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bevdilation-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn assert_fails(o: &Output, needle: &str, what: &str) {
    let e = stderr(o);
    assert!(!o.status.success(), "{what}: exit 0; stderr {e}");
    assert!(!e.contains("panicked"), "{what}: a panic: {e}");
    assert!(e.contains(needle), "{what}: `{needle}` not in: {e}");
    assert_eq!(e.trim().lines().count(), 1, "{what}: one line: {e}");
}

#[test]
fn detect_command() {
    let g = golden::Golden::open();
    let cfg = Config::load(root().join("configs/bevdilation-tiny.json")).unwrap();
    let tmp = temp_dir("detect");
    let frame_dir = tmp.join("frames/000-first");
    g.frame_data(&cfg.camera.names, None).write(&frame_dir).unwrap();
    let weights = g.path.to_str().unwrap();
    let frame = frame_dir.to_str().unwrap();

    // Without --out the JSON goes to stdout (the progress lines to stderr).
    let o = detect(&["--weights", weights, "--prefix", "weights/", "--frame", frame]);
    assert!(o.status.success(), "detect failed: {}", stderr(&o));
    let file: DetectionsFile = serde_json::from_slice(&o.stdout).unwrap();
    // The golden final.* are in the detector's order; the file is sorted by score: match by sorting.
    let (boxes, _) = g.f32("expected/final.boxes");
    let (scores, _) = g.f32("expected/final.scores");
    let (labels, _) = g.i32("expected/final.labels");
    assert_eq!(file.boxes.len(), scores.len());
    assert!(!file.boxes.is_empty(), "the case keeps boxes");
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    let close = |a: f32, b: f32| (a - b).abs() <= 1e-4 + 1e-4 * b.abs();
    for (b, &i) in file.boxes.iter().zip(&order) {
        assert_eq!(b.label_id as i32, labels[i]);
        assert_eq!(b.label, cfg.classes[labels[i] as usize]);
        assert!(close(b.score.unwrap(), scores[i]), "score {:?} vs {}", b.score, scores[i]);
        let got = [b.center.as_slice(), &b.size, &[b.yaw], &b.velocity].concat();
        for (k, (&x, &y)) in got.iter().zip(&boxes[9 * i..9 * i + 9]).enumerate() {
            assert!(close(x, y), "box {i} value {k}: {x} vs {y}");
        }
    }
    assert!(file.boxes.windows(2).all(|w| w[0].score >= w[1].score), "scores descending");
    for k in ["read_frame", "setup", "upload", "gpu_and_readback", "detect_total", "first_detections_since_start"] {
        assert!(file.timing_ms.contains_key(k), "timing_ms.{k}");
    }

    // --frames: two frames (a copy under another name), a frame naming a camera the config lacks
    // (reported, skipped, exit status 1) and a folder without frame.json (ignored).
    g.frame_data(&cfg.camera.names, None).write(&tmp.join("frames/001-second")).unwrap();
    std::fs::create_dir_all(tmp.join("frames/not-a-frame")).unwrap();
    let wrong = tmp.join("frames/002-wrong-cameras");
    copy_dir(&frame_dir, &wrong);
    let json = std::fs::read_to_string(wrong.join("frame.json")).unwrap();
    std::fs::write(wrong.join("frame.json"), json.replace("\"CAM_BACK\"", "\"CAM_BACK_LEFT\"")).unwrap();
    let out_dir = tmp.join("out");
    let frames = tmp.join("frames");
    let o = detect(&[
        "--weights",
        weights,
        "--prefix",
        "weights/",
        "--frames",
        frames.to_str().unwrap(),
        "--out-dir",
        out_dir.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1), "one frame failed: {}", stderr(&o));
    assert!(stderr(&o).contains("CAM_BACK_LEFT") && stderr(&o).contains("failed: 002-wrong-cameras"), "{}", stderr(&o));
    assert!(!stderr(&o).contains("panicked"));
    let mut written: Vec<String> =
        std::fs::read_dir(&out_dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    written.sort();
    assert_eq!(written, ["000-first.json", "001-second.json"]);
    for name in &written {
        assert_eq!(DetectionsFile::read(&out_dir.join(name)).unwrap().boxes, file.boxes, "{name}");
    }

    // Bad input.
    let missing = tmp.join("no-such-frame");
    let o = detect(&["--weights", weights, "--prefix", "weights/", "--frame", missing.to_str().unwrap()]);
    assert_fails(&o, "no such frame directory", "missing frame dir");

    let wrong_out = tmp.join("wrong.json");
    let o = detect(&[
        "--weights",
        weights,
        "--prefix",
        "weights/",
        "--frame",
        wrong.to_str().unwrap(),
        "--out",
        wrong_out.to_str().unwrap(),
    ]);
    assert_fails(&o, "CAM_BACK_LEFT", "wrong camera set");
    assert!(!wrong_out.exists(), "nothing written for a refused frame");

    let o = detect(&["--weights", weights, "--frame", frame]);
    assert_fails(&o, "not weights for config", "weights without their prefix");

    let o = detect(&["--weights", weights, "--prefix", "weights/"]);
    assert!(!o.status.success() && stderr(&o).contains("--frame"), "no frame given: {}", stderr(&o));
    let _ = std::fs::remove_dir_all(&tmp);
}

/// `--frames` over frames carrying nuScenes sample tokens and ego poses writes `results_nusc.json`: it reads
/// back with the eval reader, lists each token once, and a box's global centre is the frame's ego2global
/// applied to its ego centre (computed here with the plain 4x4 matrix).
#[test]
fn frames_submission_file() {
    let g = golden::Golden::open();
    let cfg = Config::load(root().join("configs/bevdilation-tiny.json")).unwrap();
    let tmp = temp_dir("submission");
    // A yaw of 0.7 rad about z, a small tilt and a translation: a pose with every rotation entry non-zero.
    let (c, s) = (0.7f64.cos(), 0.7f64.sin());
    let (ct, st) = (0.05f64.cos(), 0.05f64.sin());
    let rz = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
    let rx = [[1.0, 0.0, 0.0], [0.0, ct, -st], [0.0, st, ct]];
    let r: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| rz[i][k] * rx[k][j]).sum()));
    let t = [400.0, 1100.0, 0.5];
    let mut pose = [[0.0; 4]; 4];
    for i in 0..3 {
        pose[i][..3].copy_from_slice(&r[i]);
        pose[i][3] = t[i];
    }
    pose[3][3] = 1.0;
    for (name, token) in [("a", "token-a"), ("b", "token-b")] {
        let mut frame = g.frame_data(&cfg.camera.names, None);
        frame.sample_token = Some(token.into());
        frame.ego2global = Some(pose);
        frame.write(&tmp.join("frames").join(name)).unwrap();
    }
    let out_dir = tmp.join("out");
    let o = detect(&[
        "--weights",
        g.path.to_str().unwrap(),
        "--prefix",
        "weights/",
        "--frames",
        tmp.join("frames").to_str().unwrap(),
        "--out-dir",
        out_dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "detect failed: {}", stderr(&o));
    let sub = Submission::load(&out_dir.join("results_nusc.json")).unwrap();
    assert_eq!(sub.meta["use_camera"], true);
    assert_eq!(sub.meta["use_lidar"], true);
    let tokens: Vec<&str> = sub.results.0.iter().map(|(t, _)| t.as_str()).collect();
    assert_eq!(tokens, ["token-a", "token-b"]);
    let ego = DetectionsFile::read(&out_dir.join("a.json")).unwrap();
    for (_, boxes) in &sub.results.0 {
        assert_eq!(boxes.len(), ego.boxes.len());
        assert!(!boxes.is_empty(), "the golden case keeps boxes");
        for (b, e) in boxes.iter().zip(&ego.boxes) {
            let p = e.center.map(f64::from);
            for (i, row) in pose.iter().take(3).enumerate() {
                let want = (0..3).map(|k| row[k] * p[k]).sum::<f64>() + row[3];
                assert!((b.translation[i] - want).abs() < 1e-6, "centre {i}: {} vs {want}", b.translation[i]);
            }
            // Width, length, height and the class, as the original's export (serde_json's default float
            // parsing may be 1 ulp off: compare to 1e-12).
            let wlh = [e.size[1], e.size[0], e.size[2]];
            assert!(b.size.iter().zip(wlh).all(|(&x, y)| (x - y as f64).abs() < 1e-12), "{:?} vs {wlh:?}", b.size);
            assert_eq!(b.detection_name, e.label);
            assert!((b.detection_score - e.score.unwrap() as f64).abs() < 1e-12);
        }
    }
    let _ = std::fs::remove_dir_all(&tmp);
}

/// `--nuscenes` on the frame fixture (tests/data/nuscenes-frames, two samples of scene-0103 of mini_val):
/// one detections file per sample and a results_nusc.json covering exactly the split (the eval reader's check).
#[test]
fn detect_nuscenes_split() {
    let g = golden::Golden::open();
    let tmp = temp_dir("nuscenes");
    let data = root().join("tests/data/nuscenes-frames");
    let out_dir = tmp.join("out");
    let o = detect(&[
        "--weights",
        g.path.to_str().unwrap(),
        "--prefix",
        "weights/",
        "--nuscenes",
        data.to_str().unwrap(),
        "--version",
        "v1.0-mini",
        "--split",
        "mini_val",
        "--sweeps",
        "3",
        "--out-dir",
        out_dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "detect --nuscenes failed: {}", stderr(&o));
    for t in ["s0", "s1"] {
        DetectionsFile::read(&out_dir.join(format!("{t}.json"))).unwrap();
    }
    let sub = Submission::load(&out_dir.join("results_nusc.json")).unwrap();
    let tokens: Vec<&str> = sub.results.0.iter().map(|(t, _)| t.as_str()).collect();
    assert_eq!(tokens, ["s0", "s1"], "scene then time order");
    let nusc = bevdilation::nuscenes::NuScenes::load(&data, "v1.0-mini").unwrap();
    let split = bevdilation::eval::split_sample_tokens(&nusc, "mini_val").unwrap();
    sub.eval_boxes(&nusc, &split, true, &bevdilation::eval::DetectionConfig::cvpr_2019()).unwrap();

    // A split of another version is refused, naming it.
    let o = detect(&[
        "--weights",
        g.path.to_str().unwrap(),
        "--nuscenes",
        data.to_str().unwrap(),
        "--version",
        "v1.0-mini",
        "--split",
        "val",
        "--out-dir",
        out_dir.to_str().unwrap(),
    ]);
    assert_fails(&o, "trainval", "split of another version");
    let _ = std::fs::remove_dir_all(&tmp);
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

/// `bevdilation demo`: runs the built-in trained weights and says so, writes detections, the picture and
/// a frame directory that reads back for the tiny config; its confident detections (the ones it prints,
/// score >= 0.3) are real: each within 1 m of a ground-truth box of its class (random weights fail this).
#[test]
fn demo_command() {
    let out = temp_dir("demo");
    let o = Command::new(env!("CARGO_BIN_EXE_bevdilation"))
        .args(["demo", "--seed", "3", "--out"])
        .arg(&out)
        .output()
        .expect("the binary runs");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "demo failed: {}{}", stdout, stderr(&o));
    assert!(stdout.contains("trained on synthetic scenes"), "the demo must say which weights it runs: {stdout}");
    let cfg = Config::load(root().join("configs/bevdilation-tiny.json")).unwrap();
    let file = DetectionsFile::read(&out.join("detections.json")).unwrap();
    assert!(file.boxes.windows(2).all(|w| w[0].score >= w[1].score), "scores descending");
    assert!(file.boxes.iter().all(|b| cfg.classes.contains(&b.label)));
    let png = bevdilation::frame::read_image(&out.join("bev.png"), None).unwrap();
    assert!(png.width > png.height && png.height >= 400, "a map with a legend panel: {}x{}", png.width, png.height);
    let frame = bevdilation::frame::FrameData::read(&out.join("frame"), &cfg).unwrap();
    assert!(frame.num_points() > 1000);
    let gt = bevdilation::synth::GroundTruth::read(&out.join("frame").join("gt.json")).unwrap();
    assert!(!gt.boxes.is_empty());
    let confident: Vec<_> = file.boxes.iter().filter(|b| b.score.unwrap() >= 0.3).collect();
    assert!(confident.len() >= 3, "the trained model finds objects: {stdout}");
    for d in confident {
        let hit = gt.boxes.iter().any(|g| {
            let (dx, dy) = (g.center[0] - d.center[0] as f64, g.center[1] - d.center[1] as f64);
            g.label == d.label && (dx * dx + dy * dy).sqrt() < 1.0
        });
        assert!(hit, "{} at {:?} (score {}) matches no ground truth: {stdout}", d.label, d.center, d.score.unwrap());
    }
    let _ = std::fs::remove_dir_all(&out);
}
