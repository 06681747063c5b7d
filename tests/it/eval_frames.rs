//! `bevdilation eval --frames DIR --detections DIR`: synthetic ground truth (gt.json) against detections
//! files, through the nuScenes metric's code. Expected values are computed by hand from the devkit's
//! definitions (101-point interpolation, the 10 % recall/precision cut, TP errors at 2 m), not read
//! off the code; plus an independent construction of the same evaluation boxes scored with
//! `Metrics::compute` directly, the filters, and clear errors for mismatched folders.

use crate::common;

use std::path::{Path, PathBuf};

use bevdilation::detections::DetectionsFile;
use bevdilation::eval::frames::{evaluate, load};
use bevdilation::eval::results::default_attribute;
use bevdilation::eval::{class_index, DetectionConfig, EvalBox, EvalBoxes, Metrics, DETECTION_NAMES};
use bevdilation::reference::Rng;
use bevdilation::synth::{GroundTruth, GtBox};
use bevdilation::Box3d;
use common::Scratch;

/// Detections are stored as f32: a centre near 20 m carries ~1e-6 m of rounding, so errors and APs
/// built from distances agree to 1e-5; everything else in the metric is float64.
const TOL: f64 = 1e-5;

fn gt_box(label: &str, center: [f64; 3], size: [f64; 3], yaw: f64, velocity: [f64; 2], pts: usize) -> GtBox {
    GtBox {
        label: label.into(),
        label_id: class_index(label).unwrap_or(99),
        center,
        size,
        yaw,
        velocity,
        num_lidar_pts: pts,
    }
}

/// The detection of a GT box, its centre moved by `shift`.
fn detection(g: &GtBox, score: f32, shift: [f64; 2]) -> Box3d {
    Box3d {
        label: g.label.clone(),
        label_id: g.label_id as u32,
        score: Some(score),
        center: [g.center[0] + shift[0], g.center[1] + shift[1], g.center[2]].map(|v| v as f32),
        size: g.size.map(|v| v as f32),
        yaw: g.yaw as f32,
        velocity: g.velocity.map(|v| v as f32),
    }
}

/// Writes `frames/<name>/gt.json` and `detections/<name>.json` per frame; returns the scratch folder (removed
/// when dropped), the frames and the detections folders.
fn write_case(name: &str, frames: &[(&str, Vec<GtBox>, Vec<Box3d>)]) -> (Scratch, PathBuf, PathBuf) {
    let root = Scratch::new(&format!("eval-frames-{name}"));
    let (f, d) = (root.path("frames"), root.path("detections"));
    std::fs::create_dir_all(&d).unwrap();
    for (frame, gt, det) in frames {
        std::fs::create_dir_all(f.join(frame)).unwrap();
        GroundTruth { boxes: gt.clone() }.write(&f.join(frame).join("gt.json")).unwrap();
        DetectionsFile { boxes: det.clone(), ..Default::default() }.write(&d.join(format!("{frame}.json"))).unwrap();
    }
    (root, f, d)
}

/// One GT box per class, each in range (x = 10, y from -18 to 18), 50 LiDAR points, moving along x
/// (pedestrians at 1.5 m/s, others 0.25 m/s: a mix of both sides of the 0.2 m/s attribute threshold).
fn one_per_class() -> Vec<GtBox> {
    DETECTION_NAMES
        .iter()
        .enumerate()
        .map(|(c, name)| {
            let speed = if *name == "pedestrian" { 1.5 } else { 0.25 * (c % 2) as f64 };
            gt_box(name, [10.0, -18.0 + 4.0 * c as f64, 0.0], [4.5, 2.0, 1.5], 0.5, [speed, 0.0], 50)
        })
        .collect()
}

fn close(got: f64, want: f64, what: &str) {
    assert!((got - want).abs() <= TOL, "{what}: got {got}, want {want}");
}

#[test]
fn perfect_predictions_score_one() {
    let gt = one_per_class();
    let det: Vec<Box3d> = gt.iter().map(|g| detection(g, 0.9, [0.0, 0.0])).collect();
    let (_dir, f, d) = write_case("perfect", &[("000000", gt, det)]);
    let (m, counts) = evaluate(&f, &d, &DetectionConfig::cvpr_2019()).unwrap();
    assert_eq!((counts.gt_kept, counts.pred_kept), (10, 10));
    close(m.mean_ap(), 1.0, "mAP");
    for (c, aps) in m.label_aps.iter().enumerate() {
        for (t, ap) in aps.iter().enumerate() {
            close(*ap, 1.0, &format!("AP {} at {} m", DETECTION_NAMES[c], m.cfg.dist_ths[t]));
        }
    }
    let names = ["mATE", "mASE", "mAOE", "mAVE", "mAAE"];
    for (k, e) in m.tp_errors().iter().enumerate() {
        close(e.unwrap(), 0.0, names[k]);
    }
    close(m.nd_score(), 1.0, "NDS");
}

#[test]
fn shifted_predictions_give_the_hand_computed_aps_and_mate() {
    // Class c's prediction is moved along x by shift[c]. A match needs distance < threshold:
    // 0.3 m matches at 0.5/1/2/4 m (mean AP 1), 0.8 at 1/2/4 (0.75), 1.5 at 2/4 (0.5), 3 at 4 only
    // (0.25, no match at the TP distance of 2 m: all its TP errors 1), 5 never (AP 0, TP errors 1).
    let shift = [0.3, 0.8, 1.5, 3.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let gt = one_per_class();
    let det: Vec<Box3d> = gt.iter().zip(shift).map(|(g, s)| detection(g, 0.7, [s, 0.0])).collect();
    let (_dir, f, d) = write_case("shifted", &[("a", gt, det)]);
    let (m, _) = evaluate(&f, &d, &DetectionConfig::cvpr_2019()).unwrap();
    let want_aps: [[f64; 4]; 5] =
        [[1.0, 1.0, 1.0, 1.0], [0.0, 1.0, 1.0, 1.0], [0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 1.0], [0.0; 4]];
    for c in 0..10 {
        let want = if c < 5 { want_aps[c] } else { [1.0; 4] };
        for (t, w) in want.iter().enumerate() {
            close(m.label_aps[c][t], *w, &format!("AP {} at {} m", DETECTION_NAMES[c], m.cfg.dist_ths[t]));
        }
    }
    close(m.mean_ap(), (1.0 + 0.75 + 0.5 + 0.25 + 0.0 + 5.0) / 10.0, "mAP");
    // ATE: the shift where matched at 2 m, else 1 (trailer, construction vehicle).
    close(m.label_tp_errors[0][0].unwrap(), 0.3, "car ATE");
    close(m.label_tp_errors[2][0].unwrap(), 1.5, "bus ATE");
    let e = m.tp_errors().map(Option::unwrap);
    close(e[0], (0.3 + 0.8 + 1.5 + 1.0 + 1.0) / 10.0, "mATE");
    close(e[1], 2.0 / 10.0, "mASE"); // defined for all 10 classes
    close(e[2], 2.0 / 9.0, "mAOE"); // not for traffic cones
    close(e[3], 2.0 / 8.0, "mAVE"); // not for cones and barriers
    close(e[4], 2.0 / 8.0, "mAAE");
    let tp_sum: f64 = e.iter().map(|v| 1.0 - v).sum();
    close(m.nd_score(), (5.0 * 0.75 + tp_sum) / 10.0, "NDS");
}

#[test]
fn missing_and_extra_boxes() {
    let car = |x: f64| gt_box("car", [x, 5.0, 0.0], [4.0, 1.8, 1.5], 0.0, [0.0, 0.0], 20);
    let cfg = DetectionConfig::cvpr_2019();
    // Two GT cars, one found: precision 1 up to recall 0.5 (recall point 50 included), 0 beyond, so
    // AP = (points 11..=50: 40) * 0.9 / 90 / 0.9 = 4/9 at every threshold.
    let (_dir, f, d) =
        write_case("missing", &[("f", vec![car(10.0), car(20.0)], vec![detection(&car(10.0), 0.9, [0.0; 2])])]);
    let (m, _) = evaluate(&f, &d, &cfg).unwrap();
    for t in 0..4 {
        close(m.label_aps[0][t], 4.0 / 9.0, "car AP, one of two found");
    }
    // One GT car, found (0.9) and a false positive scored lower (0.5, far away): precision 1 at every
    // recall point but the last (0.5 there): AP = (89 * 0.9 + 0.4) / 81.
    let extra = |score| detection(&car(-25.0), score, [0.0; 2]);
    let (_dir, f, d) =
        write_case("extra-low", &[("f", vec![car(10.0)], vec![detection(&car(10.0), 0.9, [0.0; 2]), extra(0.5)])]);
    let (m, _) = evaluate(&f, &d, &cfg).unwrap();
    close(m.label_aps[0][0], (89.0 * 0.9 + 0.4) / 81.0, "car AP, a lower-scored false positive");
    // The false positive scored higher (0.95): the points (recall 0, precision 0), (1, 0.5), linearly
    // interpolated: p(r_i) = 0.005 i, AP = sum over i of max(0.005 i - 0.1, 0) / 81 = 16.2 / 81 = 0.2.
    let (_dir, f, d) =
        write_case("extra-high", &[("f", vec![car(10.0)], vec![extra(0.95), detection(&car(10.0), 0.9, [0.0; 2])])]);
    let (m, _) = evaluate(&f, &d, &cfg).unwrap();
    close(m.label_aps[0][0], 0.2, "car AP, a higher-scored false positive");
    // The false positive never enters a TP error: car ATE stays 0.
    close(m.label_tp_errors[0][0].unwrap(), 0.0, "car ATE");
}

#[test]
fn range_and_empty_gt_filters() {
    let cfg = DetectionConfig::cvpr_2019();
    // A GT car at 50 m (the car range is < 50) and one without LiDAR points: both dropped, so the only
    // kept GT car (found) gives AP 1; the detection of the point-less car stays, a false positive
    // scored below the true one (AP (89 * 0.9 + 0.4) / 81); the far detection is dropped by range.
    let near = gt_box("car", [10.0, 0.0, 0.0], [4.0, 1.8, 1.5], 0.0, [0.0; 2], 5);
    let far = gt_box("car", [30.0, 40.0, 0.0], [4.0, 1.8, 1.5], 0.0, [0.0; 2], 5);
    let empty = gt_box("car", [0.0, -10.0, 0.0], [4.0, 1.8, 1.5], 0.0, [0.0; 2], 0);
    let det = vec![detection(&near, 0.9, [0.0; 2]), detection(&far, 0.8, [0.0; 2]), detection(&empty, 0.5, [0.0; 2])];
    let (_dir, f, d) = write_case("filters", &[("f", vec![near, far, empty], det)]);
    let (m, counts) = evaluate(&f, &d, &cfg).unwrap();
    assert_eq!((counts.gt_loaded, counts.gt_kept, counts.pred_loaded, counts.pred_kept), (3, 1, 3, 2));
    close(m.label_aps[0][0], (89.0 * 0.9 + 0.4) / 81.0, "car AP");
    // A traffic cone at 31 m (range 30) is dropped, a pedestrian at 39 m (range 40) kept.
    let cone = gt_box("traffic_cone", [31.0, 0.0, 0.0], [0.4, 0.4, 1.0], 0.0, [0.0; 2], 9);
    let ped = gt_box("pedestrian", [0.0, 39.0, 0.0], [0.7, 0.7, 1.8], 0.0, [0.0; 2], 9);
    let det = vec![detection(&ped, 0.6, [0.0; 2])];
    let (_dir, f, d) = write_case("ranges", &[("f", vec![cone, ped], det)]);
    let (m, counts) = evaluate(&f, &d, &cfg).unwrap();
    assert_eq!((counts.gt_kept, counts.pred_kept), (1, 1));
    close(m.mean_dist_aps()[5], 1.0, "pedestrian AP");
    close(m.mean_dist_aps()[8], 0.0, "traffic cone AP (no GT kept)");
}

/// The devkit's box from first principles: size (w, l, h) = (dy, dx, dz), rotation a yaw quaternion
/// about z, distance from the ego origin, the default attribute from the xy speed.
fn by_hand(label: &str, b: [f64; 9], score: f64, pts: i64) -> EvalBox {
    let speed = b[7].hypot(b[8]);
    EvalBox {
        translation: [b[0], b[1], b[2]],
        size: [b[4], b[3], b[5]],
        rotation: [(b[6] / 2.0).cos(), 0.0, 0.0, (b[6] / 2.0).sin()],
        velocity: [b[7], b[8]],
        ego_dist: b[0].hypot(b[1]),
        num_pts: pts,
        class: class_index(label).unwrap(),
        score,
        attribute: default_attribute(label, speed).unwrap().to_string(),
    }
}

#[test]
fn random_scenes_agree_with_boxes_built_by_hand() {
    let mut rng = Rng::new(9);
    let cfg = DetectionConfig::cvpr_2019();
    let mut frames = Vec::new();
    let (mut gt_hand, mut pred_hand) = (Vec::new(), Vec::new());
    for f in 0..4 {
        let (mut gt, mut det) = (Vec::new(), Vec::new());
        for _ in 0..(5 + rng.below(20)) {
            let label = DETECTION_NAMES[rng.below(10) as usize];
            let r = |rng: &mut Rng, lo: f32, hi: f32| rng.uniform(lo, hi) as f64;
            let center = [r(&mut rng, -55.0, 55.0), r(&mut rng, -55.0, 55.0), r(&mut rng, -1.0, 1.0)];
            let size = [r(&mut rng, 0.3, 10.0), r(&mut rng, 0.3, 3.0), r(&mut rng, 0.5, 3.0)];
            let v = [r(&mut rng, -2.0, 2.0), r(&mut rng, -0.3, 0.3)];
            let g = gt_box(label, center, size, r(&mut rng, -3.2, 3.2), v, rng.below(3) as usize * 7);
            let b = [center[0], center[1], center[2], size[0], size[1], size[2], g.yaw, v[0], v[1]];
            gt_hand.push((f, by_hand(label, b, -1.0, g.num_lidar_pts as i64)));
            // Most boxes are detected, with noise in every field; some are missed; some are false positives.
            if rng.below(5) != 0 {
                let mut d = detection(&g, rng.uniform(0.05, 1.0), [r(&mut rng, -2.5, 2.5), r(&mut rng, -2.5, 2.5)]);
                d.size = d.size.map(|s| s * rng.uniform(0.7, 1.3));
                d.yaw += rng.uniform(-0.5, 0.5);
                d.velocity = d.velocity.map(|s| s + rng.uniform(-1.0, 1.0));
                if rng.below(6) == 0 {
                    d.label = DETECTION_NAMES[rng.below(10) as usize].to_string();
                }
                det.push(d);
            }
            gt.push(g);
        }
        det.sort_by(|a, b| b.score.unwrap().total_cmp(&a.score.unwrap()));
        for d in &det {
            let b = [d.center[0], d.center[1], d.center[2], d.size[0], d.size[1], d.size[2], d.yaw]
                .into_iter()
                .chain(d.velocity)
                .map(f64::from)
                .collect::<Vec<f64>>();
            pred_hand.push((f, by_hand(&d.label, b.try_into().unwrap(), d.score.unwrap() as f64, -1)));
        }
        frames.push((format!("{f:03}"), gt, det));
    }
    let case: Vec<(&str, Vec<GtBox>, Vec<Box3d>)> =
        frames.iter().map(|(n, g, d)| (n.as_str(), g.clone(), d.clone())).collect();
    let (_dir, fdir, ddir) = write_case("random", &case);

    // The loader builds the same boxes as the hand construction (quaternions to rounding).
    let (gt, pred) = load(&fdir, &ddir, &cfg).unwrap();
    let group = |v: &[(usize, EvalBox)]| {
        EvalBoxes::new(
            (0..4)
                .map(|f| (format!("{f:03}"), v.iter().filter(|(g, _)| *g == f).map(|(_, b)| b.clone()).collect()))
                .collect(),
        )
    };
    let (gt_hand, pred_hand) = (group(&gt_hand), group(&pred_hand));
    for (got, want) in [(&gt, &gt_hand), (&pred, &pred_hand)] {
        assert_eq!(got.tokens, want.tokens);
        for (a, b) in got.boxes.iter().flatten().zip(want.boxes.iter().flatten()) {
            // The identity pose's rotation of centre and velocity, and serde_json's float parsing (gt.json),
            // may round in the last bit.
            let near = |x: &[f64], y: &[f64]| x.iter().zip(y).all(|(p, q)| (p - q).abs() < 1e-12);
            let all_near =
                near(&a.translation, &b.translation) && near(&a.velocity, &b.velocity) && near(&a.size, &b.size);
            assert!(all_near, "{a:?} vs {b:?}");
            assert_eq!((a.class, a.num_pts), (b.class, b.num_pts));
            assert_eq!((a.score, &a.attribute), (b.score, &b.attribute));
            assert!(a.rotation.iter().zip(b.rotation).all(|(x, y)| (x - y).abs() < 1e-12), "{a:?} vs {b:?}");
            close(a.ego_dist, b.ego_dist, "ego distance");
        }
    }

    // Scored: the CLI's path (load, filter, compute) against the hand-built boxes through the devkit's
    // filter rules written out here and `Metrics::compute`.
    let (m, _) = evaluate(&fdir, &ddir, &cfg).unwrap();
    let keep = |mut e: EvalBoxes| {
        for list in e.boxes.iter_mut() {
            list.retain(|b| b.ego_dist < cfg.class_range[b.class] && b.num_pts != 0);
        }
        e
    };
    let want = Metrics::compute(&keep(gt_hand), &keep(pred_hand), &cfg);
    assert!(want.mean_ap() > 0.05 && want.mean_ap() < 0.95, "a case with something to measure: {}", want.mean_ap());
    for c in 0..10 {
        for t in 0..4 {
            close(m.label_aps[c][t], want.label_aps[c][t], &format!("AP {c} {t}"));
        }
        for k in 0..5 {
            match (m.label_tp_errors[c][k], want.label_tp_errors[c][k]) {
                (Some(a), Some(b)) => close(a, b, &format!("TP error {c} {k}")),
                (a, b) => assert_eq!(a, b),
            }
        }
    }
    close(m.nd_score(), want.nd_score(), "NDS");
}

fn err(frames: &Path, det: &Path) -> String {
    match evaluate(frames, det, &DetectionConfig::cvpr_2019()) {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn mismatched_folders_and_bad_boxes_are_clear_errors() {
    let car = gt_box("car", [10.0, 0.0, 0.0], [4.0, 1.8, 1.5], 0.0, [0.0; 2], 5);
    let det = vec![detection(&car, 0.9, [0.0; 2])];
    let (_dir, f, d) = write_case(
        "mismatch",
        &[("000001", vec![car.clone()], det.clone()), ("000002", vec![car.clone()], det.clone())],
    );
    std::fs::remove_file(d.join("000002.json")).unwrap();
    DetectionsFile { boxes: det.clone(), ..Default::default() }.write(&d.join("000009.json")).unwrap();
    let e = err(&f, &d);
    assert!(e.contains("000002") && e.contains("no detections file"), "{e}");
    assert!(e.contains("000009.json") && e.contains("no frame directory"), "{e}");

    // The run's other outputs in the detections folder are not frames.
    let (_dir, f, d) = write_case("others", &[("x", vec![car.clone()], det.clone())]);
    std::fs::write(d.join("results_nusc.json"), "{}").unwrap();
    std::fs::write(d.join("metrics_summary.json"), "{}").unwrap();
    assert!(evaluate(&f, &d, &DetectionConfig::cvpr_2019()).is_ok());

    // A frame directory without gt.json (a frame.json only).
    std::fs::create_dir_all(f.join("real")).unwrap();
    std::fs::write(f.join("real/frame.json"), "{}").unwrap();
    let e = err(&f, &d);
    assert!(e.contains("real") && e.contains("gt.json"), "{e}");

    // Unknown class names, on either side, name the frame and the box.
    let mut bad = det.clone();
    bad[0].label = "unicycle".into();
    let (_dir, f, d) = write_case("unknown-det", &[("f7", vec![car.clone()], bad)]);
    let e = err(&f, &d);
    assert!(e.contains("frame f7") && e.contains("detections box 0") && e.contains("unicycle"), "{e}");
    let mut gt = car.clone();
    gt.label = "tram".into();
    let (_dir, f, d) = write_case("unknown-gt", &[("f8", vec![car.clone(), gt], det.clone())]);
    let e = err(&f, &d);
    assert!(e.contains("frame f8") && e.contains("gt.json box 1") && e.contains("tram"), "{e}");

    // More than 500 detections in a frame: the devkit's limit, naming the frame.
    let many: Vec<Box3d> = (0..501).map(|i| detection(&car, 0.5 + i as f32 * 1e-4, [0.0; 2])).collect();
    let (_dir, f, d) = write_case("many", &[("crowded", vec![car.clone()], many)]);
    let e = err(&f, &d);
    assert!(e.contains("frame crowded") && e.contains("501") && e.contains("500"), "{e}");
    let exactly: Vec<Box3d> = (0..500).map(|i| detection(&car, 0.5 + i as f32 * 1e-4, [0.0; 2])).collect();
    let (_dir, f, d) = write_case("500", &[("full", vec![car.clone()], exactly)]);
    assert!(evaluate(&f, &d, &DetectionConfig::cvpr_2019()).is_ok());
}

#[test]
fn cli_eval_frames_prints_the_table_and_writes_the_summary() {
    let gt = one_per_class();
    let det: Vec<Box3d> = gt.iter().map(|g| detection(g, 0.9, [0.0, 0.0])).collect();
    let (_dir, f, d) = write_case("cli", &[("000000", gt, det)]);
    let out = f.parent().unwrap().join("metrics");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_bevdilation"))
        .args(["eval", "--frames"])
        .arg(&f)
        .arg("--detections")
        .arg(&d)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}{}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("mAP: 1.0000") && stdout.contains("NDS: 1.0000") && stdout.contains("barrier"), "{stdout}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics_summary.json")).unwrap()).unwrap();
    close(summary["mean_ap"].as_f64().unwrap(), 1.0, "mean_ap in the summary");
    assert_eq!(summary["meta"]["frames"], 1);
    // Without --out the summary goes beside the detections, and a second run does not mistake it for a
    // frame's detections.
    for run in ["first", "second"] {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_bevdilation"))
            .args(["eval", "--frames"])
            .arg(&f)
            .arg("--detections")
            .arg(&d)
            .output()
            .unwrap();
        assert!(o.status.success(), "{run} run without --out: {}", String::from_utf8_lossy(&o.stderr));
        assert!(d.join("metrics_summary.json").is_file());
    }
    // A missing detections file: exit status 2 and the frame's name.
    std::fs::remove_file(d.join("000000.json")).unwrap();
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_bevdilation"))
        .args(["eval", "--frames"])
        .arg(&f)
        .arg("--detections")
        .arg(&d)
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("000000"));
}
