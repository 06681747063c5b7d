//! The Rust nuScenes detection metric against the official nuscenes-devkit on a fabricated dataset
//! (tests/data/nuscenes-fake, written by tools/nuscenes_fixture/make_fixture.py; the devkit's numbers in
//! expected/ by devkit_metrics.py). Every label AP at every distance, every TP error, mAP, the mean
//! errors, TP scores and NDS must agree to 1e-4, and undefined values must be null on both sides.
//! Plus bad input (clear errors, no panics), the results export and the CLI.

use std::path::{Path, PathBuf};

use bevdilation::eval::results::default_attribute;
use bevdilation::eval::{evaluate, DetectionConfig, Submission, SubmissionBox};
use bevdilation::nuscenes::{quaternion, NuScenes};
use serde_json::Value;

/// The devkit computes in float64 as we do; 1e-4 is the agreement the task asks for (the differences
/// seen are ~1e-16, summation order only).
const TOL: f64 = 1e-4;
const VERSION: &str = "v1.0-mini";
const SPLIT: &str = "mini_val";

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/nuscenes-fake")
}

fn predictions(name: &str) -> PathBuf {
    root().join("predictions").join(format!("{name}.json"))
}

fn expected(name: &str) -> Value {
    let path = root().join("expected").join(format!("{name}.json"));
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

fn cases() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(root().join("expected"))
        .unwrap()
        .filter_map(|e| {
            let p = e.unwrap().path();
            let stem = p.file_stem()?.to_str()?.to_string();
            (p.extension()? == "json" && stem != "devkit").then_some(stem)
        })
        .collect();
    names.sort();
    names
}

/// Compares two numbers-or-nulls at `what`, collecting failures.
fn check(got: &Value, want: &Value, what: &str, failures: &mut Vec<String>) {
    match (got.as_f64(), want.as_f64()) {
        (Some(g), Some(w)) if (g - w).abs() <= TOL => {}
        (None, None) if got.is_null() && want.is_null() => {}
        _ => failures.push(format!("{what}: got {got}, devkit {want}")),
    }
}

fn compare(got: &Value, want: &Value, case: &str) -> Vec<String> {
    let mut f = Vec::new();
    let classes = want["mean_dist_aps"].as_object().unwrap();
    assert_eq!(classes.len(), 10, "{case}: the devkit summary lists 10 classes");
    for class in classes.keys() {
        let aps = want["label_aps"][class].as_object().unwrap();
        assert_eq!(aps.len(), 4, "{case}: 4 match distances");
        for th in aps.keys() {
            check(&got["label_aps"][class][th], &aps[th], &format!("{case} label_aps[{class}][{th}]"), &mut f);
        }
        check(
            &got["mean_dist_aps"][class],
            &want["mean_dist_aps"][class],
            &format!("{case} mean_dist_aps[{class}]"),
            &mut f,
        );
        for (m, w) in want["label_tp_errors"][class].as_object().unwrap() {
            check(&got["label_tp_errors"][class][m], w, &format!("{case} label_tp_errors[{class}][{m}]"), &mut f);
        }
    }
    for key in ["tp_errors", "tp_scores"] {
        let metrics = want[key].as_object().unwrap();
        assert_eq!(metrics.len(), 5);
        for (m, w) in metrics {
            check(&got[key][m], w, &format!("{case} {key}[{m}]"), &mut f);
        }
    }
    for key in ["mean_ap", "nd_score"] {
        check(&got[key], &want[key], &format!("{case} {key}"), &mut f);
    }
    f
}

#[test]
fn agrees_with_the_devkit_on_every_case() {
    let nusc = NuScenes::load(root(), VERSION).unwrap();
    let cfg = DetectionConfig::cvpr_2019();
    let names = cases();
    for must in [
        "perfect",
        "noisy",
        "missed",
        "duplicates",
        "wrong_class",
        "beyond_range",
        "low_score_noise",
        "equal_scores",
        "empty",
    ] {
        assert!(names.iter().any(|n| n == must), "expected/{must}.json is missing: rerun devkit_metrics.py");
    }
    let mut failures = Vec::new();
    for name in &names {
        let sub = Submission::load(&predictions(name)).unwrap();
        let (metrics, _) = evaluate(&nusc, &sub, SPLIT, &cfg).unwrap();
        let want = expected(name);
        let got = metrics.summary_json();
        failures.extend(compare(&got, &want, name));
        // The layout: the devkit's keys (its eval_time is dropped from the stored file), the config and meta.
        let mut keys: Vec<&String> = got.as_object().unwrap().keys().filter(|k| *k != "eval_time").collect();
        let mut want_keys: Vec<&String> = want.as_object().unwrap().keys().collect();
        keys.sort();
        want_keys.sort();
        assert_eq!(keys, want_keys, "{name}: summary keys");
        assert_eq!(got["meta"], want["meta"], "{name}: meta");
        assert_eq!(got["cfg"]["dist_ths"], want["cfg"]["dist_ths"]);
        for (class, r) in want["cfg"]["class_range"].as_object().unwrap() {
            assert_eq!(got["cfg"]["class_range"][class].as_f64(), r.as_f64(), "class range of {class}");
        }
    }
    assert!(failures.is_empty(), "{} disagreements with the devkit:\n{}", failures.len(), failures.join("\n"));
}

#[test]
fn cases_exercise_what_they_claim() {
    // Guards against a fixture that silently stops testing something.
    let want = |n: &str| expected(n);
    let perfect = want("perfect");
    assert!(perfect["mean_dist_aps"]["car"].as_f64().unwrap() > 0.99, "perfect predictions give AP 1");
    assert_eq!(perfect["label_aps"]["trailer"]["2.0"].as_f64(), Some(0.0), "no trailer GT: AP 0");
    assert_eq!(perfect["label_tp_errors"]["trailer"]["trans_err"].as_f64(), Some(1.0), "no trailer GT: error 1");
    assert!(perfect["label_tp_errors"]["traffic_cone"]["orient_err"].is_null());
    assert!(perfect["label_tp_errors"]["barrier"]["vel_err"].is_null());
    assert!(perfect["label_tp_errors"]["barrier"]["orient_err"].is_number());
    assert_eq!(want("empty")["nd_score"].as_f64(), Some(0.0));
    assert_eq!(want("missed")["mean_dist_aps"]["truck"].as_f64(), Some(0.0), "no truck predicted");
    let noisy = want("noisy");
    let aps = &noisy["label_aps"]["car"];
    assert!(aps["0.5"].as_f64() < aps["4.0"].as_f64(), "noisy centres: AP grows with the match distance");
}

#[test]
fn no_boxes_at_all_scores_like_the_devkit_empty_case() {
    // The devkit asserts on a file without any box; the stored `empty` case has one box beyond every range.
    let nusc = NuScenes::load(root(), VERSION).unwrap();
    let mut sub = Submission::load(&predictions("empty")).unwrap();
    for (_, boxes) in &mut sub.results.0 {
        boxes.clear();
    }
    let (m, counts) = evaluate(&nusc, &sub, SPLIT, &DetectionConfig::cvpr_2019()).unwrap();
    assert_eq!(counts.pred_loaded, 0);
    let f = compare(&m.summary_json(), &expected("empty"), "all-empty");
    assert!(f.is_empty(), "{}", f.join("\n"));
}

#[test]
fn summary_file_has_the_devkit_layout() {
    let nusc = NuScenes::load(root(), VERSION).unwrap();
    let sub = Submission::load(&predictions("noisy")).unwrap();
    let (m, _) = evaluate(&nusc, &sub, SPLIT, &DetectionConfig::cvpr_2019()).unwrap();
    let text = m.summary_text();
    let order: Vec<usize> = [
        "\"label_aps\"",
        "\"mean_dist_aps\"",
        "\"mean_ap\"",
        "\"label_tp_errors\"",
        "\"tp_errors\"",
        "\"tp_scores\"",
        "\"nd_score\"",
    ]
    .iter()
    .map(|k| text.find(k).unwrap_or_else(|| panic!("{k} missing")))
    .collect();
    assert!(order.windows(2).all(|w| w[0] < w[1]), "keys in the devkit's order");
    assert!(text.find("\"car\"").unwrap() < text.find("\"barrier\"").unwrap(), "classes in the devkit's order");
    assert!(text.contains("\"0.5\"") && text.contains("\"4.0\""), "thresholds keyed as the devkit writes them");
    let v: Value = serde_json::from_str(&text).unwrap();
    assert!(v["label_tp_errors"]["traffic_cone"]["attr_err"].is_null(), "undefined as null");
}

fn err_text(r: bevdilation::Result<impl std::fmt::Debug>) -> String {
    match r {
        Ok(v) => panic!("expected an error, got {v:?}"),
        Err(e) => e.to_string(),
    }
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bevdilation-nuscenes-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn bad_dataset_roots_name_what_is_missing() {
    let e = err_text(NuScenes::load(root(), "v1.0-trainval"));
    assert!(e.contains("v1.0-trainval") && e.contains("no nuScenes table folder"), "{e}");

    let dir = scratch("partial");
    std::fs::create_dir_all(dir.join(VERSION)).unwrap();
    for t in ["sample", "scene", "category"] {
        std::fs::copy(root().join(VERSION).join(format!("{t}.json")), dir.join(VERSION).join(format!("{t}.json")))
            .unwrap();
    }
    let e = err_text(NuScenes::load(&dir, VERSION));
    assert!(
        e.contains("missing nuScenes table(s)") && e.contains("sample_annotation.json") && e.contains("ego_pose.json"),
        "{e}"
    );
    assert!(!e.contains("scene.json"), "only the missing tables are named: {e}");

    // A malformed table names the file and the line.
    for t in std::fs::read_dir(root().join(VERSION)).unwrap() {
        let p = t.unwrap().path();
        std::fs::copy(&p, dir.join(VERSION).join(p.file_name().unwrap())).unwrap();
    }
    std::fs::write(dir.join(VERSION).join("ego_pose.json"), "[{\"token\": \"a\", ").unwrap();
    let e = err_text(NuScenes::load(&dir, VERSION));
    assert!(e.contains("ego_pose.json") && e.contains("line"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_results_are_clear_errors() {
    let nusc = NuScenes::load(root(), VERSION).unwrap();
    let cfg = DetectionConfig::cvpr_2019();
    let bad = |n: &str| root().join("predictions/bad").join(format!("{n}.json"));

    let other = Submission::load(&bad("other_split")).unwrap();
    let e = err_text(evaluate(&nusc, &other, SPLIT, &cfg));
    assert!(e.contains("another split") && e.contains("scene-0061") && e.contains("mini_train"), "{e}");

    let e = err_text(evaluate(&nusc, &Submission::load(&bad("unknown_class")).unwrap(), SPLIT, &cfg));
    assert!(e.contains("unknown detection_name `spaceship`"), "{e}");

    let e = err_text(Submission::load(&bad("malformed")));
    assert!(e.contains("malformed.json") && e.contains("line"), "{e}");

    let e = err_text(Submission::load(&root().join("predictions/none.json")));
    assert!(e.contains("none.json") && e.contains("cannot read"), "{e}");

    let e = err_text(Submission::parse(br#"{"meta": {}, "boxes": {}}"#));
    assert!(e.contains("missing field `results`"), "{e}");

    // A split of another dataset version, an unknown split.
    let sub = Submission::load(&predictions("perfect")).unwrap();
    let e = err_text(evaluate(&nusc, &sub, "val", &cfg));
    assert!(e.contains("`val`") && e.contains("trainval"), "{e}");
    let e = err_text(evaluate(&nusc, &sub, "mini_vall", &cfg));
    assert!(e.contains("mini_vall") && e.contains("splits.json"), "{e}");

    // A missing sample, too many boxes, an unknown attribute, a box listed under another sample.
    let mut missing = sub.clone();
    missing.results.0.pop();
    let e = err_text(evaluate(&nusc, &missing, SPLIT, &cfg));
    assert!(e.contains("1 split samples have no entry"), "{e}");
    let mut many = sub.clone();
    let b = many.results.0[0].1[0].clone();
    many.results.0[0].1 = vec![b; 501];
    let e = err_text(evaluate(&nusc, &many, SPLIT, &cfg));
    assert!(e.contains("501 boxes") && e.contains("500"), "{e}");
    let mut attr = sub.clone();
    attr.results.0[1].1[0].attribute_name = "vehicle.flying".into();
    let e = err_text(evaluate(&nusc, &attr, SPLIT, &cfg));
    assert!(e.contains("unknown attribute_name `vehicle.flying`"), "{e}");
    let mut moved = sub.clone();
    moved.results.0[1].1[0].sample_token = "elsewhere".into();
    let e = err_text(evaluate(&nusc, &moved, SPLIT, &cfg));
    assert!(e.contains("its sample_token is elsewhere"), "{e}");
    let mut flat = sub;
    flat.results.0[0].1[0].size[2] = 0.0;
    let e = err_text(evaluate(&nusc, &flat, SPLIT, &cfg));
    assert!(e.contains("must be positive"), "{e}");
}

#[test]
fn export_matches_the_original_format_bbox() {
    // Ego pose: 100 m east, 20 m north, heading 90 degrees.
    let rot = quaternion::from_yaw(std::f64::consts::FRAC_PI_2);
    let t = [100.0, 20.0, 0.5];
    // (x, y, z, dx, dy, dz, yaw, vx, vy): 10 m ahead, heading 0, moving forward at 1 m/s.
    let b = SubmissionBox::from_ego_box("tok", &[10.0, 0.0, -1.0, 4.5, 1.9, 1.6, 0.0, 1.0, 0.0], 0.75, "car", t, rot)
        .unwrap();
    let close = |a: &[f64], w: &[f64]| a.iter().zip(w).all(|(a, w)| (a - w).abs() < 1e-6);
    assert!(close(&b.translation, &[100.0, 30.0, -0.5]), "{:?}", b.translation);
    assert!(close(&b.size, &[1.9, 4.5, 1.6]), "wlh = (dy, dx, dz): {:?}", b.size);
    assert!((quaternion::yaw(&b.rotation) - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
    assert!(close(&b.velocity, &[0.0, 1.0]), "{:?}", b.velocity);
    assert_eq!(b.attribute_name, "vehicle.moving");
    assert!((b.detection_score - 0.75).abs() < 1e-7);
    let still = SubmissionBox::from_ego_box("tok", &[0.0; 9], 0.5, "car", t, rot).unwrap();
    assert_eq!(still.attribute_name, "vehicle.parked");

    // A tilted ego pose, against nuscenes-devkit's Box.rotate/translate as the original `_format_bbox` calls them
    // (numbers printed by devkit 1.2.0 / pyquaternion 0.9.9 for this input).
    let rot = [0.9020771689863955, 0.02004615931080879, -0.010023079655404395, 0.43099242518238895];
    let ego = [12.5, -3.25, -1.5, 4.5, 1.9, 1.6, 0.7, 0.15, -0.1];
    let b2 = SubmissionBox::from_ego_box("tok", &ego, 0.5, "bicycle", [411.3, 1180.7, 0.0], rot).unwrap();
    let close9 = |a: &[f64], w: &[f64]| a.iter().zip(w).all(|(a, w)| (a - w).abs() < 1e-9);
    assert!(
        close9(&b2.translation, &[421.6832630098453, 1188.441912798875, -1.1459212376933894]),
        "{:?}",
        b2.translation
    );
    assert!(close9(
        &b2.rotation,
        &[0.6996003240603461, 0.015393923113266837, -0.016289191510806683, 0.7141828028913645]
    ));
    assert!(close9(&b2.velocity, &[0.17204139530000037, 0.05380751826400519]), "{:?}", b2.velocity);
    assert_eq!(b2.attribute_name, "cycle.without_rider", "global speed 0.18 m/s");

    let attr = |c: &str, s: f64| default_attribute(c, s).unwrap();
    assert_eq!([attr("pedestrian", 0.1), attr("pedestrian", 1.0)], ["pedestrian.standing", "pedestrian.moving"]);
    assert_eq!([attr("bus", 0.1), attr("bus", 1.0)], ["vehicle.stopped", "vehicle.moving"]);
    assert_eq!([attr("bicycle", 0.1), attr("motorcycle", 1.0)], ["cycle.without_rider", "cycle.with_rider"]);
    assert_eq!([attr("barrier", 1.0), attr("traffic_cone", 0.0)], ["", ""]);
    assert_eq!([attr("trailer", 0.2), attr("construction_vehicle", 0.3)], ["vehicle.parked", "vehicle.moving"]);
    assert!(default_attribute("spaceship", 0.0).is_err());

    // Written and read back, it is a valid submission.
    let sub = Submission {
        meta: serde_json::json!({"use_lidar": true}),
        results: bevdilation::eval::results::Results(vec![("tok".into(), vec![b.clone(), still])]),
    };
    let dir = scratch("export");
    sub.write(&dir.join("r.json")).unwrap();
    assert_eq!(Submission::load(&dir.join("r.json")).unwrap(), sub);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn cli_eval_writes_the_summary() {
    let out = scratch("cli");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_bevdilation"))
        .args(["eval", "--results"])
        .arg(predictions("duplicates"))
        .arg("--nuscenes")
        .arg(root())
        .args(["--version", VERSION, "--split", SPLIT, "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}{}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("NDS:") && stdout.contains("traffic_cone"), "{stdout}");
    let got: Value = serde_json::from_str(&std::fs::read_to_string(out.join("metrics_summary.json")).unwrap()).unwrap();
    let f = compare(&got, &expected("duplicates"), "cli");
    assert!(f.is_empty(), "{}", f.join("\n"));

    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_bevdilation"))
        .args(["eval", "--results"])
        .arg(root().join("predictions/bad/other_split.json"))
        .arg("--nuscenes")
        .arg(root())
        .args(["--version", VERSION, "--split", SPLIT, "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("another split"));
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn reader_links_the_tables_like_the_devkit() {
    let nusc = NuScenes::load(root(), VERSION).unwrap();
    assert_eq!(nusc.scene.len(), 3);
    assert_eq!(nusc.samples_of_scenes(&["scene-0103".into(), "scene-0916".into()]).len(), 10);
    let s = &nusc.sample[0];
    let lidar = nusc.key_data(s, "LIDAR_TOP").unwrap();
    assert!(lidar.is_key_frame && lidar.filename.starts_with("samples/LIDAR_TOP/"), "the key frame, not the sweep");
    assert_eq!(nusc.sensor_of(lidar).modality, "lidar");
    let cam = nusc.key_data(s, "CAM_FRONT").unwrap();
    assert_eq!(nusc.calibrated_sensor_of(cam).camera_intrinsic.len(), 3);
    assert_ne!(nusc.ego_pose_of(lidar).translation, nusc.ego_pose_of(cam).translation);
    assert!(nusc.annotations(s).all(|a| a.sample_token == s.token));
    let lone = nusc.sample_annotation.iter().find(|a| a.prev.is_empty() && a.next.is_empty()).unwrap();
    assert!(nusc.box_velocity(lone, 1.5)[0].is_nan(), "no neighbours, no velocity");
    let mid = nusc.sample_annotation.iter().find(|a| !a.prev.is_empty() && !a.next.is_empty()).unwrap();
    assert!(nusc.box_velocity(mid, 1.5).iter().all(|v| v.is_finite()));
    assert!(nusc.category_name(mid).contains('.') || nusc.category_name(mid) == "animal");

    // A dangling token is an error naming the record and the field.
    let dir = scratch("dangling");
    std::fs::create_dir_all(dir.join(VERSION)).unwrap();
    for t in std::fs::read_dir(root().join(VERSION)).unwrap() {
        let p = t.unwrap().path();
        std::fs::copy(&p, dir.join(VERSION).join(p.file_name().unwrap())).unwrap();
    }
    let path = dir.join(VERSION).join("sample_data.json");
    let mut rows: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    rows[0]["ego_pose_token"] = Value::from("nowhere");
    std::fs::write(&path, serde_json::to_string(&rows).unwrap()).unwrap();
    let e = err_text(NuScenes::load(&dir, VERSION));
    assert!(e.contains("ego_pose_token") && e.contains("nowhere") && e.contains("does not exist"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn export_caps_a_sample_at_the_500_highest_scores() {
    use bevdilation::eval::results::keep_top_scores;
    let nusc = NuScenes::load(root(), VERSION).unwrap();
    let cfg = DetectionConfig::cvpr_2019();
    let mut sub = Submission::load(&predictions("perfect")).unwrap();
    // 600 boxes with scores in a scrambled order (i * 7919 mod 600 visits every value once), two of them tied.
    let b = sub.results.0[0].1[0].clone();
    let mut many: Vec<SubmissionBox> =
        (0..600).map(|i| SubmissionBox { detection_score: ((i * 7919) % 600) as f64 / 600.0, ..b.clone() }).collect();
    many[3].detection_score = 0.5;
    let mut uncapped = sub.clone();
    uncapped.results.0[0].1 = many.clone();
    assert!(err_text(evaluate(&nusc, &uncapped, SPLIT, &cfg)).contains("600 boxes"));

    assert_eq!(keep_top_scores(&mut many, cfg.max_boxes_per_sample), 100);
    assert_eq!(many.len(), 500);
    assert!(many.windows(2).all(|w| w[0].detection_score >= w[1].detection_score), "descending");
    // The kept ones are the 500 highest: every score above the 100 lowest (0/600 .. 99/600, 0.5 twice).
    assert!(many.iter().all(|b| b.detection_score >= 100.0 / 600.0 - 1e-12), "{}", many[499].detection_score);
    assert_eq!(many.iter().filter(|b| b.detection_score == 0.5).count(), 2);
    sub.results.0[0].1 = many;
    evaluate(&nusc, &sub, SPLIT, &cfg).unwrap();

    // At or under the limit nothing changes.
    let mut few = vec![b.clone(); 3];
    assert_eq!(keep_top_scores(&mut few, 500), 0);
    assert_eq!(few.len(), 3);
}
