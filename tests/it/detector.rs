//! The whole detector (`model::detector::Detector`) end to end on the golden tiny cases: raw
//! `inputs/points` and the warped `inputs/images` in, `final.boxes/scores/labels` and a few
//! intermediates (`img.bev`, `lidar.encoder_bev`, `svdb.bev`, `sbdb.out`, `head.dense_heatmap`)
//! against the independent PyTorch dump. Plus determinism (the same frame twice, frames A, B, A on
//! the reused buffers), a frame without points, and bad input. Skips without the case files.
use crate::common;
use crate::golden;

use std::path::PathBuf;
use std::time::Instant;

use bevdilation::model::camera::CameraRig;
use bevdilation::model::detector::{Detector, DetectorOptions, WarpedFrame};
use bevdilation::model::{Config, Weights};
use bevdilation::ops::box_decode::Detections;
use bevdilation::reference::Tol;
use common::{check_into, scaled_tol};
use golden::Golden;

// Tolerances as the block tests': relative to the tensor's scale (`scaled_tol(w, 1e-4, 1e-4)`); an
// independent float32 implementation agrees to ~1e-6 per operator and ~1e-4 through deep stacks (golden
// README), and every tensor here is downstream of the whole graph before it, summed in another order.

struct Case {
    g: Golden,
    detector: Detector,
    points: Vec<f32>,
    images: Vec<f32>,
    image_shape: [usize; 4],
}

impl Case {
    fn frame(&self) -> WarpedFrame<'_> {
        WarpedFrame { points: &self.points, images: &self.images, image_shape: self.image_shape }
    }
}

fn setup(g: Golden, ego: bool) -> Case {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let cfg = Config::load(root.join("configs/bevdilation-tiny.json")).unwrap();
    let w = Weights::load_prefixed(&g.path, &cfg, "weights/").unwrap();
    let poses = ego.then(|| g.ego2global());
    let rig = CameraRig::new(&g.cameras(), poses.as_deref()).unwrap();
    let (points, ps) = g.f32("inputs/points");
    let (images, is) = g.f32("inputs/images");
    // Room for more points than this frame has: the spare rows must not matter.
    let options = DetectorOptions::DEBUG.with_max_points(ps[0] + 100);
    let detector = Detector::with_rig(common::shared_gpu().clone(), cfg, &w, rig, options).unwrap();
    Case { g, detector, points, images, image_shape: is.try_into().unwrap() }
}

fn golden_case(case: &Case) {
    let (g, d) = (&case.g, &case.detector);
    let det = d.detect_warped(&case.frame()).unwrap();
    let stats = d.voxel_stats().unwrap();
    assert_eq!((stats.voxels_over_capacity, stats.points_in_dropped_voxels), (0, 0));
    let want = |name: &str| g.f32(&format!("expected/{name}")).0;
    let mut f = Vec::new();
    for name in ["img.bev", "svdb.bev", "sbdb.out", "head.dense_heatmap"] {
        let (got, shape) = d.intermediate(name).unwrap();
        let (w, ws) = g.f32(&format!("expected/{name}"));
        assert_eq!(shape, ws, "{name} shape");
        check_into(&got, &w, scaled_tol(&w, 1e-4, 1e-4), name, &mut f);
    }
    // The encoder's BEV sites, both sides sorted by (b, z, y, x).
    let (coords, cs) = d.intermediate("lidar.encoder_bev_coords").unwrap();
    let (feats, fs) = d.intermediate("lidar.encoder_bev_features").unwrap();
    let (want_coords, wcs) = g.i32("expected/lidar.encoder_bev_coords");
    let want_feats = want("lidar.encoder_bev_features");
    assert_eq!(cs, wcs, "lidar.encoder_bev site count");
    let (n, c) = (fs[0], fs[1]);
    let coords: Vec<i32> = coords.iter().map(|&v| v as i32).collect();
    let sorted = |coords: &[i32], feats: &[f32]| {
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by_key(|&i| &coords[4 * i..4 * i + 4]);
        let sc: Vec<i32> = order.iter().flat_map(|&i| coords[4 * i..4 * i + 4].to_vec()).collect();
        let sf: Vec<f32> = order.iter().flat_map(|&i| feats[c * i..c * i + c].to_vec()).collect();
        (sc, sf)
    };
    let (gc, gf) = sorted(&coords, &feats);
    let (wc, wf) = sorted(&want_coords, &want_feats);
    assert_eq!(gc, wc, "lidar.encoder_bev_coords");
    check_into(&gf, &wf, scaled_tol(&wf, 1e-4, 1e-4), "lidar.encoder_bev_features", &mut f);

    // Every proposal before the range filter, then the kept ones (one readback in a frame).
    let (all, keep) = d.proposals().unwrap();
    let labels: Vec<i32> = all.labels.iter().map(|&l| l as i32).collect();
    assert_eq!(labels, g.i32("expected/head.labels").0, "head.labels");
    let want_keep: Vec<bool> = g.u8("expected/head.keep").0.iter().map(|&k| k != 0).collect();
    assert_eq!(keep, want_keep, "head.keep");
    let tol = Tol { abs: 1e-4, rel: 1e-4 };
    check_into(&all.boxes.concat(), &want("head.boxes"), tol, "head.boxes", &mut f);
    check_into(&all.scores, &want("head.scores"), tol, "head.scores", &mut f);

    // Detections: labels exact, boxes and scores as the head test (values O(1)-O(10) metres).
    let labels: Vec<i32> = det.labels.iter().map(|&l| l as i32).collect();
    assert_eq!(labels, g.i32("expected/final.labels").0, "final.labels");
    check_into(&det.boxes.concat(), &want("final.boxes"), tol, "final.boxes", &mut f);
    check_into(&det.scores, &want("final.scores"), tol, "final.scores", &mut f);
    assert!(f.is_empty(), "{} names off:\n{}", f.len(), f.join("\n"));
}

fn bits(d: &Detections) -> (Vec<u32>, Vec<u32>, Vec<u32>) {
    (
        d.boxes.concat().iter().map(|v| v.to_bits()).collect(),
        d.scores.iter().map(|v| v.to_bits()).collect(),
        d.labels.clone(),
    )
}

#[test]
fn golden_tiny_seed100() {
    let g = Golden::open();
    golden_case(&setup(g, false));
}

#[test]
fn golden_tiny_seed7_ego() {
    let g = Golden::open_data("tiny-seed7-ego.safetensors");
    golden_case(&setup(g, true));
}

/// The same frame twice, then A, B, A on the reused buffers: bit-identical detections for A every
/// time. A frame without points runs (the camera path alone: no voxels) and is deterministic too.
/// Bad frames are rejected before anything is written.
#[test]
fn reruns_zero_points_and_bad_input() {
    let g = Golden::open_data("tiny-seed7-ego.safetensors");
    let case = setup(g, true);
    let d = &case.detector;
    eprintln!(
        "one frame: {} kernels in 1 submission, 1 readback (the detections); intermediates: {}",
        d.kernels().len(),
        d.intermediate_names().join(", ")
    );
    let a = case.frame();
    let t = Instant::now();
    let first = bits(&d.detect_warped(&a).unwrap());
    eprintln!("detect (tiny frame, {} points): {:.3} s", case.points.len() / 5, t.elapsed().as_secs_f64());
    assert!(!first.2.is_empty(), "the case keeps some boxes");
    let t = Instant::now();
    assert_eq!(bits(&d.detect_warped(&a).unwrap()), first, "the same frame twice");
    eprintln!("detect again: {:.3} s", t.elapsed().as_secs_f64());

    // Frame B: half the points (in reverse order) and darker images.
    let half: Vec<f32> = case.points.chunks(5).rev().step_by(2).flatten().copied().collect();
    let dark: Vec<f32> = case.images.iter().map(|v| v * 0.5).collect();
    let b = WarpedFrame { points: &half, images: &dark, image_shape: case.image_shape };
    let second = bits(&d.detect_warped(&b).unwrap());
    assert_ne!(second, first, "frame B is another frame");
    assert_eq!(bits(&d.detect_warped(&a).unwrap()), first, "frame A after frame B");

    // No points: zero voxels, encoder sites and points in range; a result all the same.
    let empty = WarpedFrame { points: &[], images: &case.images, image_shape: case.image_shape };
    let none = d.detect_warped(&empty).unwrap();
    let stats = d.voxel_stats().unwrap();
    assert_eq!((stats.voxels, stats.points_in_range), (0, 0));
    let (_, s) = d.intermediate("lidar.encoder_bev_features").unwrap();
    assert_eq!(s[0], 0, "no encoder sites without points");
    let (_, s) = d.intermediate("svdb.input_features").unwrap();
    eprintln!("zero points: {} voxels after the dilation, {} detections", s[0], none.labels.len());
    assert!(none.boxes.iter().flatten().chain(&none.scores).all(|v| v.is_finite()), "finite detections");
    assert_eq!(bits(&d.detect_warped(&empty).unwrap()), bits(&none), "zero points twice");

    // Bad frames: errors, and the next good frame is unaffected.
    let too_many = vec![0.0f32; 5 * (d.max_points() + 1)];
    let bad = [
        WarpedFrame { points: &too_many, ..a },
        WarpedFrame { points: &case.points[..case.points.len() - 1], ..a },
        WarpedFrame { images: &case.images[1..], ..a },
        WarpedFrame { image_shape: [case.image_shape[0], 3, case.image_shape[2] + 1, case.image_shape[3]], ..a },
    ];
    for (i, frame) in bad.iter().enumerate() {
        let e = d.detect_warped(frame).err().unwrap_or_else(|| panic!("bad frame {i} accepted"));
        eprintln!("bad frame {i}: {e}");
    }
    assert!(d.intermediate("no.such").is_err());
    assert_eq!(bits(&d.detect_warped(&a).unwrap()), first, "frame A after the rejected frames");
}

/// `detect_frame` (raw 8-bit images warped inside the submission, the frame's own calibration) agrees
/// bit for bit with `detect` on the golden warped images; a frame with another rig rebuilds the
/// calibration-dependent parts (and gives other detections), the original frame rebuilds them back;
/// a singular calibration is refused and leaves the detector as it was.
#[test]
fn detect_frame_matches_detect_and_follows_the_rig() {
    // The independent golden case: the one holding the 8-bit source images (identity ego poses).
    let g = Golden::open();
    let mut case = setup(g, false);
    let names = case.detector.config().camera.names.clone();
    let frame = case.g.frame_data(&names, None);
    let want = bits(&case.detector.detect_warped(&case.frame()).unwrap());
    let (want_norm, _) = case.detector.intermediate("img.normalized").unwrap();
    let d = &mut case.detector;
    assert_eq!(&d.frame_rig(&frame).unwrap(), d.rig(), "the golden rig is the frame's");
    let (det, timing) = d.detect_raw(&frame).unwrap();
    assert_eq!(timing.rig_rebuild_ms, 0.0, "same rig: nothing rebuilt");
    assert_eq!(bits(&det), want, "detect_frame vs detect");
    let (norm, _) = d.intermediate("img.normalized").unwrap();
    assert!(norm.iter().zip(&want_norm).all(|(a, b)| a.to_bits() == b.to_bits()), "img.normalized bits");
    eprintln!("detect_frame, same rig: {timing:?}");

    // Identity poses given explicitly are the same rig (float64 products with identities are exact).
    let (det, timing) = d.detect_raw(&case.g.frame_data(&names, Some(&case.g.ego2global()))).unwrap();
    assert_eq!((timing.rig_rebuild_ms, bits(&det)), (0.0, want.clone()), "explicit identity poses");

    // Camera 1's ego pose 0.4 m ahead and yawed 0.05 rad: another rig for the lift-splat and the head.
    let mut poses = case.g.ego2global();
    let (c, s) = (0.05f64.cos(), 0.05f64.sin());
    poses[1] = [[c, -s, 0.0, 0.4], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    let other = case.g.frame_data(&names, Some(&poses));
    let (det_other, timing) = d.detect_raw(&other).unwrap();
    assert!(timing.rig_rebuild_ms > 0.0);
    assert_ne!(d.rig(), &d.frame_rig(&frame).unwrap());
    eprintln!("detect_frame, new rig: {timing:?} (rig rebuild {:.1} ms)", timing.rig_rebuild_ms);
    assert_ne!(bits(&det_other), want, "another calibration, other detections");
    let (det, timing) = d.detect_raw(&frame).unwrap();
    assert!(timing.rig_rebuild_ms > 0.0);
    assert_eq!(bits(&det), want, "back to the golden rig");

    // Singular intrinsics and ego poses: clear errors, nothing changed.
    let mut bad = frame.clone();
    bad.cameras[1].intrinsics = [[0.0; 3]; 3];
    let e = d.detect_raw(&bad).unwrap_err().to_string();
    assert!(e.contains(&names[1]) && e.contains("singular"), "{e}");
    let mut bad = frame.clone();
    bad.cameras[0].ego2global = Some([[0.0; 4], [0.0; 4], [0.0; 4], [0.0, 0.0, 0.0, 1.0]]);
    let e = d.detect_raw(&bad).unwrap_err().to_string();
    assert!(e.contains("ego2global") && e.contains("singular"), "{e}");
    let mut bad = frame.clone();
    bad.cameras.swap(0, 1);
    let e = d.detect_raw(&bad).unwrap_err().to_string();
    assert!(e.contains("not the config's"), "{e}");
    let mut bad = frame.clone();
    bad.cameras[0].image.width -= 1;
    assert!(d.detect_raw(&bad).is_err(), "a wrong image size");
    assert_eq!(bits(&d.detect_raw(&frame).unwrap().0), want, "after the refused frames");
}
