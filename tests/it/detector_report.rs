//! What the detector tells a person about a frame, on the golden tiny case
//! (`tests/data/golden/tiny-seed100.safetensors`, golden weights):
//! - the [`FrameReport`] that comes back with the detections (one readback): counters against the
//!   golden case and the host-read voxel stats; bad frames (all points out of range, NaN/Inf points,
//!   more voxels than `max_voxels`, more points than `max_points`, no points, singular calibration);
//! - `--dump`: every named intermediate in one safetensors file, read back with the `safetensors`
//!   crate and compared to `Detector::intermediate` and to the golden file;
//! - the BEV picture of the golden frame (written to the test's target tmpdir for a look).
//!
//! Skips without the golden file.
use crate::common;
use crate::golden;

use std::path::PathBuf;

use bevdilation::bev_png::{self, BevScene, DILATED, LEGEND_WIDTH, VOXEL};
use bevdilation::calib::CameraCalib;
use bevdilation::model::camera::CameraRig;
use bevdilation::model::detector::{Detector, DetectorOptions, WarpedFrame};
use bevdilation::model::{Config, Weights};
use bevdilation::ops::box_decode::Detections;
use common::{check_into, scaled_tol};
use golden::Golden;

fn config() -> Config {
    Config::load(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("configs/bevdilation-tiny.json")).unwrap()
}

struct Case {
    g: Golden,
    w: Weights,
    points: Vec<f32>,
    images: Vec<f32>,
    image_shape: [usize; 4],
}

impl Case {
    fn open() -> Case {
        let g = Golden::open();
        let w = Weights::load_prefixed(&g.path, &config(), "weights/").unwrap();
        let (points, _) = g.f32("inputs/points");
        let (images, is) = g.f32("inputs/images");
        Case { g, w, points, images, image_shape: is.try_into().unwrap() }
    }
    fn detector(&self, cfg: Config, cams: &[CameraCalib], max_points: usize) -> bevdilation::error::Result<Detector> {
        let options = DetectorOptions::DEBUG.with_max_points(max_points);
        Detector::with_rig(common::shared_gpu().clone(), cfg, &self.w, CameraRig::new(cams, None)?, options)
    }
    fn frame<'a>(&'a self, points: &'a [f32]) -> WarpedFrame<'a> {
        WarpedFrame { points, images: &self.images, image_shape: self.image_shape }
    }
}

fn bits(d: &Detections) -> (Vec<u32>, Vec<u32>, Vec<u32>) {
    (
        d.boxes.concat().iter().map(|v| v.to_bits()).collect(),
        d.scores.iter().map(|v| v.to_bits()).collect(),
        d.labels.clone(),
    )
}

fn all_finite(d: &Detections) -> bool {
    d.boxes.iter().flatten().chain(&d.scores).all(|v| v.is_finite())
}

fn rows(d: &Detector, name: &str) -> usize {
    d.intermediate(name).unwrap().1[0]
}

/// The report of a good frame and of every kind of bad frame, on one detector (and a second with
/// a small `max_voxels`).
#[test]
fn frame_report_and_bad_frames() {
    let case = Case::open();
    let n = case.points.len() / 5;
    let d = case.detector(config(), &case.g.cameras(), n + 16).unwrap();

    // The golden frame: the report arrives with the boxes and agrees with the host-read counters,
    // the intermediates' row counts and the golden case.
    let clean = d.detect_warped(&case.frame(&case.points)).unwrap();
    let r = clean.report;
    eprintln!("golden frame: {r:?}\nwarnings: {:?}", r.warnings());
    assert_eq!(r.voxels, d.voxel_stats().unwrap(), "report == voxel_stats()");
    assert_eq!(r.points as usize, n);
    assert_eq!(r.voxels.points_in_range as i32, case.g.i32("expected/lidar.points_in_range").0[0]);
    assert_eq!(r.voxels.non_finite, 0);
    assert_eq!(r.voxels.outside_range, r.points - r.voxels.points_in_range, "every point counted once");
    assert!(r.voxels.outside_range > 0, "the golden frame has points outside the range");
    assert_eq!(r.voxels.voxels as usize, rows(&d, "lidar.voxel_coords"));
    assert_eq!(r.encoder_bev_sites as usize, rows(&d, "lidar.encoder_bev_coords"));
    assert_eq!(r.dilation.voxels as usize, rows(&d, "svdb.input_coords"));
    assert_eq!(r.dilation.added as i32, case.g.i32("expected/svdb.num_added").0[0]);
    assert_eq!((r.voxels.voxels_over_capacity, r.encoder_sites_dropped, r.dilation.over_capacity), (0, 0, 0));
    assert_eq!(clean.labels.len(), case.g.i32("expected/final.labels").0.len());

    // NaN/Inf coordinates at the start, in the middle and at the end, and a NaN intensity and an
    // infinite time lag on points in range (above the ego, in front of no camera, so only their voxel
    // could change): counted, dropped, and the rest of the frame gives bit-identical detections (the
    // voxels keep their first-appearance order, the depth maps reject the points).
    let bad_rows: [[f32; 5]; 6] = [
        [f32::NAN, 1.0, 0.0, 0.5, 0.0],
        [2.0, f32::INFINITY, 0.0, 0.5, 0.0],
        [1.0, 1.0, f32::NEG_INFINITY, 0.5, 0.0],
        [f32::INFINITY, f32::NAN, f32::NAN, 0.5, 0.0],
        [0.05, 0.05, 4.5, f32::NAN, 0.0],
        [0.05, 0.05, 4.5, 0.5, f32::INFINITY],
    ];
    let mut dirty: Vec<f32> = bad_rows[0].to_vec();
    dirty.extend(&case.points[..5 * (n / 2)]);
    dirty.extend(bad_rows[1].iter().chain(&bad_rows[2]));
    dirty.extend(&case.points[5 * (n / 2)..]);
    dirty.extend(bad_rows[3..].iter().flatten());
    let got = d.detect_warped(&case.frame(&dirty)).unwrap();
    assert_eq!(bits(&got), bits(&clean), "NaN/Inf points change the detections");
    assert_eq!(got.report.voxels.non_finite, 6);
    assert_eq!(got.report.points as usize, n + 6);
    let strip = |mut r: bevdilation::model::report::FrameReport| {
        r.points = 0;
        r.voxels.non_finite = 0;
        r
    };
    assert_eq!(strip(got.report), strip(r), "the other counters");
    assert!(got.report.warnings().iter().any(|w| w.starts_with("6 points with a NaN")), "{:?}", got.report.warnings());

    // No points: all counters zero, a camera-only result.
    let empty = d.detect_warped(&case.frame(&[])).unwrap();
    let e = empty.report;
    assert_eq!((e.points, e.voxels, e.encoder_bev_sites), (0, Default::default(), 0));
    assert!(all_finite(&empty));
    eprintln!("no points: {} detections, {} voxels from the dilation", empty.labels.len(), e.dilation.voxels);

    // Every point out of range (x + 100 m): no voxels, and as the points are also beyond the depth
    // range of every camera the frame is exactly the empty one.
    let far: Vec<f32> = case.points.chunks(5).flat_map(|p| [p[0] + 100.0, p[1], p[2], p[3], p[4]]).collect();
    let got = d.detect_warped(&case.frame(&far)).unwrap();
    assert_eq!(got.report.voxels.outside_range as usize, n);
    assert_eq!((got.report.voxels.voxels, got.report.encoder_bev_sites), (0, 0));
    assert_eq!(bits(&got), bits(&empty), "all points out of range = no points");
    eprintln!("all out of range: {} detections (camera branch and dilation only)", got.labels.len());

    // More points than max_points: an error naming the limit, nothing truncated; the next frame is fine.
    let too_many = vec![0.0f32; 5 * (d.max_points() + 1)];
    let err = d.detect_warped(&case.frame(&too_many)).unwrap_err().to_string();
    assert!(err.contains("max_points"), "{err}");
    assert_eq!(bits(&d.detect_warped(&case.frame(&case.points)).unwrap()), bits(&clean));

    // More voxels than max_voxels: the first max_voxels in order of first appearance are kept, the rest
    // counted with their points; every in-range point is accounted for.
    let (first_voxels, _) = d.intermediate("lidar.voxel_coords").unwrap();
    let mut small = config();
    small.lidar.max_voxels = 500;
    let ds = case.detector(small, &case.g.cameras(), n).unwrap();
    let got = ds.detect_warped(&case.frame(&case.points)).unwrap();
    let v = got.report.voxels;
    eprintln!("max_voxels 500: {v:?}\nwarnings: {:?}", got.report.warnings());
    assert_eq!(v.voxels, 500);
    assert_eq!(v.distinct_voxels, r.voxels.distinct_voxels);
    assert_eq!(v.voxels_over_capacity, r.voxels.voxels - 500);
    let (kept_coords, _) = ds.intermediate("lidar.voxel_coords").unwrap();
    assert_eq!(kept_coords, first_voxels[..4 * 500], "the first 500 voxels");
    let (kept_points, _) = ds.intermediate("lidar.voxel_num_points").unwrap();
    let kept: u32 = kept_points.iter().map(|&p| p as u32).sum();
    assert_eq!(kept + v.points_over_max_per_voxel + v.points_in_dropped_voxels, v.points_in_range);
    assert!(v.points_in_dropped_voxels > 0);
    assert!(got.report.warnings().iter().any(|w| w.contains("max_voxels")));
    assert!(all_finite(&got));

    // Singular calibration: a clear error from Detector::with_rig or the rig, no panic.
    let mut cams = case.g.cameras();
    cams[1].intrinsics = [[0.0; 3]; 3];
    let err = case.detector(config(), &cams, 8).err().expect("singular intrinsics accepted").to_string();
    eprintln!("singular intrinsics: {err}");
    assert!(err.contains("camera 1: intrinsics is singular"), "{err}");
    let mut cams = case.g.cameras();
    cams[0].sensor2ego[1] = [0.0; 4];
    let err = case.detector(config(), &cams, 8).err().expect("singular sensor2ego accepted").to_string();
    eprintln!("singular sensor2ego: {err}");
    assert!(err.contains("camera 0: sensor2ego is singular"), "{err}");
    let mut pose = [[0.0f64; 4]; 4];
    pose[3][3] = 1.0;
    let poses = [pose, pose];
    let err = CameraRig::new(&case.g.cameras(), Some(&poses)).expect_err("singular ego2global accepted").to_string();
    eprintln!("singular ego2global: {err}");
    assert!(err.contains("ego2global of camera 0") && err.contains("singular"), "{err}");
}

/// `--dump` after the golden frame, read back with the `safetensors` crate; then the BEV picture.
#[test]
fn dump_and_bev_picture() {
    let case = Case::open();
    let d = case.detector(config(), &case.g.cameras(), case.points.len() / 5).unwrap();
    let det = d.detect_warped(&case.frame(&case.points)).unwrap();

    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let path = dir.join("golden-tiny-dump.safetensors");
    let names = d.dump_intermediates(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.len(), names.len());
    let values = |name: &str| -> (Vec<f32>, Vec<usize>) {
        let t = st.tensor(name).unwrap_or_else(|e| panic!("{name}: {e}"));
        let data = t.data();
        let v = match t.dtype() {
            safetensors::Dtype::F32 => {
                data.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect()
            }
            safetensors::Dtype::I32 => {
                data.chunks_exact(4).map(|b| i32::from_le_bytes(b.try_into().unwrap()) as f32).collect()
            }
            other => panic!("{name} is {other:?}"),
        };
        (v, t.shape().to_vec())
    };
    // Every intermediate: dense ones bit for bit; sparse ones as the same multiset of rows (the file
    // is sorted by coordinates, the detector's order is its own).
    for name in d.intermediate_names() {
        let (got, gs) = values(&name);
        let (want, ws) = d.intermediate(&name).unwrap();
        assert_eq!(gs, ws, "{name} shape");
        let width = if ws.is_empty() || ws[0] == 0 { 1 } else { want.len() / ws[0] };
        let sorted = |v: &[f32]| {
            let mut r: Vec<Vec<u32>> = v.chunks(width).map(|c| c.iter().map(|x| x.to_bits()).collect()).collect();
            r.sort();
            r
        };
        assert_eq!(sorted(&got), sorted(&want), "{name}");
    }
    for name in ["svdb.coords", "head.boxes", "head.scores", "head.labels", "head.keep", "final.boxes"] {
        assert!(names.iter().any(|n| n == name), "{name} not dumped");
    }
    // Against the golden file (sorted by (b, z, y, x) as the dump): coordinates and labels exactly,
    // values within the detector test's tolerance.
    let mut f = Vec::new();
    let scalars = ["lidar.points_in_range", "svdb.num_added"];
    let exact =
        ["lidar.voxel_coords", "svdb.coords", "lidar.encoder_bev_coords", "final.labels", "head.proposal_class"];
    for name in exact.iter().chain(&["head.proposal_index", "head.query_cam"]).chain(&scalars) {
        let want: Vec<f32> = case.g.i32(&format!("expected/{name}")).0.iter().map(|&v| v as f32).collect();
        assert_eq!(values(name).0, want, "{name} against the golden file");
    }
    for name in ["lidar.voxel_features", "svdb.features", "svdb.bev", "final.boxes", "head.query_heatmap_score"] {
        let (want, ws) = case.g.f32(&format!("expected/{name}"));
        let (got, gs) = values(name);
        assert_eq!(gs, ws, "{name} shape");
        check_into(&got, &want, scaled_tol(&want, 1e-4, 1e-4), name, &mut f);
    }
    assert!(f.is_empty(), "{}", f.join("\n"));

    // The BEV picture of the golden frame.
    let scene = BevScene::from_detector(&d, &case.points, &det).unwrap();
    assert_eq!(scene.voxels.len(), det.report.encoder_bev_sites as usize);
    assert_eq!(scene.voxels.len() + scene.dilated.len(), det.report.dilation.voxels as usize);
    assert!(!scene.dilated.is_empty(), "the golden case dilates");
    let img = bev_png::render_bev(&scene, 800);
    assert_eq!((img.width, img.height), (800 + LEGEND_WIDTH, 800));
    let px = |x: usize, y: usize| -> [u8; 3] { img.data[3 * (y * img.width + x)..][..3].try_into().unwrap() };
    let count = |c: [u8; 3]| {
        (0..img.height).flat_map(|y| (0..800).map(move |x| (x, y))).filter(|&(x, y)| px(x, y) == c).count()
    };
    assert!(count(VOXEL) > 0 && count(DILATED) > 0, "both cell layers visible");
    // The highest-scoring box on the map: its heading tick ends on its front edge, in its class
    // colour (boxes are drawn last, so only another box could cover it).
    let scale = 800.0 / 25.6;
    let on_map = |b: &[f32; 9]| {
        let front = (b[0] + b[6].cos() * b[3] / 2.0, b[1] + b[6].sin() * b[3] / 2.0);
        let (col, row) = ((front.0 + 12.8) * scale, (12.8 - front.1) * scale);
        (col >= 2.0 && row >= 2.0 && col < 798.0 && row < 798.0).then_some((col as usize, row as usize))
    };
    let (i, (col, row)) =
        det.boxes.iter().enumerate().find_map(|(i, b)| Some((i, on_map(b)?))).expect("a box on the map");
    let near: Vec<[u8; 3]> =
        (row - 1..=row + 1).flat_map(|y| (col - 1..=col + 1).map(move |x| (x, y))).map(|(x, y)| px(x, y)).collect();
    assert!(near.contains(&bev_png::class_colour(det.labels[i])), "box {i}'s front at ({col}, {row}): {near:?}");
    // A stand-in ground truth (box 0 moved 1 m along x) to show the dashed style.
    let mut gt = scene.detections[i].clone();
    (gt.center[0], gt.score) = (gt.center[0] + 1.0, None);
    let png = dir.join("golden-tiny-bev.png");
    bev_png::write(&png, &scene.with_ground_truth(vec![gt])).unwrap();
    eprintln!(
        "BEV picture: {} ({} detections, {} voxels, {} dilated)",
        png.display(),
        det.labels.len(),
        det.report.encoder_bev_sites,
        det.report.dilation.voxels - det.report.encoder_bev_sites
    );
}
