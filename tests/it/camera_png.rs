//! Boxes in the camera pictures: the corner projection against hand-computed pinhole results, the
//! near-plane clipping (a box behind the camera draws nothing, one crossing the plane is cut on it and
//! never wrapped), the drawn pixels at the projected corners, the mosaic's nuScenes layout, and
//! `detect --camera-png` end to end on the demo frame (no GPU for all but the last).
use crate::common;

use std::path::PathBuf;
use std::process::Command;

use bevdilation::bev_png::class_colour;
use bevdilation::box_projection::{box_corners, clip_near, CameraProjection, NEAR_PLANE};
use bevdilation::calib::{Mat3, Mat4};
use bevdilation::camera_png::{render_camera, render_mosaic};
use bevdilation::detections::DetectionsFile;
use bevdilation::frame::{read_image, FrameData, RgbImage};
use bevdilation::model::detector::Detector;
use bevdilation::model::Config;
use bevdilation::Box3d;

const K: Mat3 = [[1000.0, 0.0, 800.0], [0.0, 1000.0, 450.0], [0.0, 0.0, 1.0]];
const GREY: [u8; 3] = [90, 90, 90];

/// A camera at ego `(1.5, 0, 1.5)` looking along the ego direction `yaw` (0: +x, CAM_FRONT), level:
/// camera x = the ego direction `yaw - 90°`, camera y = ego -z, camera z = the viewing direction.
fn camera(yaw: f64) -> Mat4 {
    let (s, c) = yaw.sin_cos();
    let (x, y, z) = ([s, -c, 0.0], [0.0, 0.0, -1.0], [c, s, 0.0]);
    [[x[0], y[0], z[0], 1.5], [x[1], y[1], z[1], 0.0], [x[2], y[2], z[2], 1.5], [0.0, 0.0, 0.0, 1.0]]
}

fn front() -> CameraProjection {
    CameraProjection::new(K, &camera(0.0)).unwrap()
}

fn px(img: &RgbImage, x: usize, y: usize) -> [u8; 3] {
    img.data[3 * (y * img.width + x)..][..3].try_into().unwrap()
}

/// `c` within a pixel of `(x, y)`.
fn near(img: &RgbImage, x: f64, y: f64, c: [u8; 3]) -> bool {
    let (x, y) = (x.round() as i64, y.round() as i64);
    (y - 1..=y + 1).any(|y| {
        (x - 1..=x + 1).any(|x| {
            x >= 0
                && y >= 0
                && (x as usize) < img.width
                && (y as usize) < img.height
                && px(img, x as usize, y as usize) == c
        })
    })
}

fn grey(w: usize, h: usize) -> RgbImage {
    RgbImage { width: w, height: h, data: GREY.repeat(w * h) }
}

/// A car 4 x 2 x 2 m with its bottom centre 10 m ahead of CAM_FRONT (ego x 11.5), bottom at z 0.5.
/// A detection of class `label_id` from the detector's 9 numbers.
fn bx(bbox: [f32; 9], label_id: u32, score: f32) -> Box3d {
    Box3d::from_array(&bbox, format!("class {label_id}"), label_id, Some(score))
}

fn car_ahead() -> Box3d {
    bx([11.5, 0.0, 0.5, 4.0, 2.0, 2.0, 0.0, 0.0, 0.0], 0, 0.87)
}

#[test]
fn straight_ahead_lands_where_the_pinhole_model_says() {
    let p = front();
    let c = box_corners(&car_ahead().to_array());
    // Front-left bottom corner: ego (13.5, 1, 0.5) is 12 m ahead of the camera, 1 m left, 1 m below:
    // camera (-1, 1, 12), pixel (800 - 1000/12, 450 + 1000/12).
    assert_eq!(c[0], [13.5, 1.0, 0.5]);
    let cam = p.to_camera(c[0]);
    assert!((cam[0] + 1.0).abs() < 1e-12 && (cam[1] - 1.0).abs() < 1e-12 && (cam[2] - 12.0).abs() < 1e-12, "{cam:?}");
    let uv = p.pixel(cam).unwrap();
    assert!((uv[0] - (800.0 - 1000.0 / 12.0)).abs() < 1e-9 && (uv[1] - (450.0 + 1000.0 / 12.0)).abs() < 1e-9, "{uv:?}");
    // Back-right top corner: ego (9.5, -1, 2.5): camera (1, -1, 8), pixel (925, 325).
    assert_eq!(c[6], [9.5, -1.0, 2.5]);
    let uv = p.pixel(p.to_camera(c[6])).unwrap();
    assert!((uv[0] - 925.0).abs() < 1e-9 && (uv[1] - 325.0).abs() < 1e-9, "{uv:?}");
    // Every edge in front, unclipped: 12 edges and the 2 front diagonals, the front face (x 13.5 m,
    // 12 m away) smaller than the back (8 m away), both centred on the principal point.
    let b = p.project_box(&car_ahead().to_array());
    assert_eq!((b.edges.len(), b.front_cross.len()), (12, 2));
    let front_diag = b.front_cross[0];
    let want = ([800.0 - 1000.0 / 12.0, 450.0 + 1000.0 / 12.0], [800.0 + 1000.0 / 12.0, 450.0 - 1000.0 / 12.0]);
    for (g, w) in [(front_diag.0, want.0), (front_diag.1, want.1)] {
        assert!((g[0] - w[0]).abs() < 1e-9 && (g[1] - w[1]).abs() < 1e-9, "front diagonal {front_diag:?}");
    }
}

#[test]
fn a_box_behind_every_camera_draws_nothing() {
    // Six cameras around the ego as nuScenes' (front, front-right, back-right, back, back-left,
    // front-left); for each, a box 10 m behind it, whose naive projection (dividing by a negative depth)
    // would land inside the image.
    let image = grey(1600, 900);
    for deg in [0.0f64, -55.0, -110.0, 180.0, 110.0, 55.0] {
        let yaw = deg.to_radians();
        let p = CameraProjection::new(K, &camera(yaw)).unwrap();
        let (s, c) = yaw.sin_cos();
        let b = bx([1.5 - 10.0 * c as f32, -10.0 * s as f32, 0.5, 4.0, 2.0, 2.0, 0.3, 0.0, 0.0], 0, 0.9);
        let naive = p.to_camera(box_corners(&b.to_array())[0]);
        assert!(naive[2] < 0.0);
        let (u, v) = (800.0 + 1000.0 * naive[0] / naive[2], 450.0 + 1000.0 * naive[1] / naive[2]);
        assert!((0.0..1600.0).contains(&u) && (0.0..900.0).contains(&v), "the test box would wrap into view");
        assert!(p.project_box(&b.to_array()).is_empty(), "camera at {deg}°: box behind projected");
        let drawn = render_camera(&image, &p, &[b.clone()], &[b.clone()], 0.0);
        assert!(drawn.data == image.data, "camera at {deg}°: a box behind the camera changed the picture");
    }
}

#[test]
fn a_box_crossing_the_near_plane_is_cut_on_it() {
    // Segment from 2 m behind to 3 m in front: cut where z = near, on the original line.
    let (a, b) = ([1.0, -2.0, -2.0], [2.0, 3.0, 3.0]);
    let (ca, cb) = clip_near(a, b, NEAR_PLANE).unwrap();
    assert_eq!(cb, b);
    let t = (NEAR_PLANE + 2.0) / 5.0;
    assert!((ca[2] - NEAR_PLANE).abs() < 1e-15);
    assert!((ca[0] - (1.0 + t)).abs() < 1e-12 && (ca[1] - (-2.0 + 5.0 * t)).abs() < 1e-12, "{ca:?}");
    assert_eq!(clip_near(b, a, NEAR_PLANE).unwrap().1, ca, "either order");
    assert_eq!(clip_near([0.0, 0.0, -1.0], [1.0, 1.0, 0.05], NEAR_PLANE), None, "wholly behind the plane");

    // A car 6 m long centred 1 m ahead of CAM_FRONT and 2 m to its left: its back half is behind the
    // camera. Its 4 long edges are cut, its back face dropped, the front face kept whole.
    let p = front();
    let car = bx([2.5, 2.0, 0.5, 6.0, 2.0, 2.0, 0.0, 0.0, 0.0], 0, 0.9);
    let b = p.project_box(&car.to_array());
    assert_eq!(b.edges.len(), 8, "back face (4 edges) behind the camera");
    let corners = box_corners(&car.to_array());
    let mut cut = 0;
    for (i, j) in [(0, 3), (1, 2), (4, 7), (5, 6)] {
        let (ci, cj) = (p.to_camera(corners[i]), p.to_camera(corners[j]));
        assert!(ci[2] > NEAR_PLANE && cj[2] < 0.0);
        let (_, end) = clip_near(ci, cj, NEAR_PLANE).unwrap();
        assert!((end[2] - NEAR_PLANE).abs() < 1e-12);
        let want = p.pixel(end).unwrap();
        assert!(b.edges.iter().any(|&(u, v)| u == want || v == want), "edge {i}-{j}: cut at the plane");
        cut += 1;
    }
    assert_eq!(cut, 4);
    // Nothing drawn from behind: the back corners' naive (wrapped) projections stay grey.
    let image = grey(1600, 900);
    let drawn = render_camera(&image, &p, &[car], &[], 0.0);
    let colour = class_colour(0);
    for &k in &[2usize, 3, 6, 7] {
        let c = p.to_camera(corners[k]);
        let (u, v) = (800.0 + 1000.0 * c[0] / c[2], 450.0 + 1000.0 * c[1] / c[2]);
        if (0.0..1600.0).contains(&u) && (0.0..900.0).contains(&v) {
            assert!(!near(&drawn, u, v, colour), "corner {k} wrapped to ({u}, {v})");
        }
    }
    // The front corners (in view) are drawn.
    let fl = p.pixel(p.to_camera(corners[0])).unwrap();
    assert!(near(&drawn, fl[0], fl[1], colour), "front-left corner at {fl:?}");
}

#[test]
fn pixels_at_the_projected_corners() {
    let p = front();
    let image = grey(1600, 900);
    // The car of `car_ahead` moved 3 m left, so its front and back faces do not overlap in the image:
    // front face centre ego (13.5, 3, 1.5) -> camera (-3, 0, 12) -> pixel (550, 450); back face centre
    // (9.5, 3, 1.5) -> (-3, 0, 8) -> (425, 450).
    let car = bx([11.5, 3.0, 0.5, 4.0, 2.0, 2.0, 0.0, 0.0, 0.0], 0, 0.87);
    // A truck ground truth further right (dashed), and a detection under the score threshold.
    let truck = bx([21.5, -4.0, 0.0, 6.0, 2.5, 3.0, 0.4, 0.0, 0.0], 1, 1.0);
    let low = bx([11.5, -5.0, 0.5, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0], car.label_id, 0.1);
    let drawn = render_camera(&image, &p, &[car.clone(), low.clone()], &[truck.clone()], 0.3);
    assert_eq!((drawn.width, drawn.height), (1600, 900));
    for (b, what) in [(car, "car"), (truck, "truck")] {
        for (k, c) in box_corners(&b.to_array()).into_iter().enumerate() {
            let uv = p.pixel(p.to_camera(c)).unwrap();
            assert!(near(&drawn, uv[0], uv[1], class_colour(b.label_id)), "{what} corner {k} at {uv:?}");
        }
    }
    assert!(near(&drawn, 550.0, 450.0, class_colour(0)), "the cross on the front face");
    assert_eq!(px(&drawn, 425, 450), GREY, "no cross on the back face");
    let corner = p.pixel(p.to_camera(box_corners(&low.to_array())[0])).unwrap();
    assert!(!near(&drawn, corner[0], corner[1], class_colour(0)), "a detection under min_score is drawn");
    // The score is written just above the box's highest point, the back-top-right corner: ego
    // (9.5, 2, 2.5) -> camera (-2, -1, 8) -> pixel (550, 325).
    let text = (309..323)
        .flat_map(|y| (540..600).map(move |x| (x, y)))
        .filter(|&(x, y)| px(&drawn, x, y) == class_colour(0))
        .count();
    assert!(text > 10, "score text above the box: {text} pixels");
}

#[test]
fn mosaic_layout() {
    let names = ["CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT"];
    let images: Vec<RgbImage> =
        (0..6).map(|i| RgbImage { width: 160, height: 90, data: [40 * i as u8 + 10, 0, 0].repeat(160 * 90) }).collect();
    let bev = RgbImage { width: 100, height: 180, data: [0, 0, 200].repeat(100 * 180) };
    let tiles: Vec<(&str, &RgbImage)> = names.iter().copied().zip(&images).collect();
    let m = render_mosaic(&tiles, &bev);
    // Two rows of 90 px tiles (160 wide) and the BEV picture on the right.
    assert_eq!((m.width, m.height), (3 * 160 + 100, 180));
    let colour = |name: &str| px(&images[names.iter().position(|n| *n == name).unwrap()], 0, 0);
    for (i, name) in ["CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT"]
        .iter()
        .enumerate()
    {
        let (x, y) = ((i % 3) * 160 + 80, (i / 3) * 90 + 60);
        assert_eq!(px(&m, x, y), colour(name), "{name} at tile {i}");
    }
    assert_eq!(px(&m, 480 + 50, 90), [0, 0, 200], "the BEV picture to the right");
    // Two cameras: one row of two tiles as tall as the BEV picture.
    let m = render_mosaic(&[("CAM_BACK", &images[3]), ("CAM_FRONT", &images[0])], &bev);
    assert_eq!((m.width, m.height), (2 * 320 + 100, 180));
    assert_eq!(px(&m, 160, 120), colour("CAM_FRONT"), "front first");
    assert_eq!(px(&m, 480, 120), colour("CAM_BACK"));
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `demo` writes the mosaic; `detect --camera-png` on the demo frame writes one picture per camera and
/// the mosaic, and the best detection's corners carry its class colour in the camera that sees them.
#[test]
fn detect_camera_png_on_the_demo_frame() {
    let tmp = common::Scratch::new("camera-png-cli");
    let bin = env!("CARGO_BIN_EXE_bevdilation");
    let o = Command::new(bin).args(["demo", "--seed", "3", "--out"]).arg(tmp.path("demo")).output().unwrap();
    assert!(o.status.success(), "demo: {}", String::from_utf8_lossy(&o.stderr));
    let mosaic = read_image(&tmp.path("demo/mosaic.png"), None).unwrap();
    let bev = read_image(&tmp.path("demo/bev.png"), None).unwrap();
    // Two 320x120 cameras in one row, each scaled to the BEV picture's height, then the BEV picture.
    assert_eq!(mosaic.height, bev.height);
    assert_eq!(mosaic.width, 2 * (320 * bev.height / 120) + bev.width);

    let config = root().join("configs/bevdilation-tiny.json");
    let weights = root().join("configs/bevdilation-tiny-synth.safetensors");
    let frame_dir = tmp.path("demo/frame");
    let o = Command::new(bin)
        .arg("detect")
        .arg("--config")
        .arg(&config)
        .arg("--weights")
        .arg(&weights)
        .arg("--frame")
        .arg(&frame_dir)
        .arg("--out")
        .arg(tmp.path("det.json"))
        .arg("--camera-png")
        .arg(tmp.path("pictures"))
        .output()
        .unwrap();
    assert!(o.status.success(), "detect: {}", String::from_utf8_lossy(&o.stderr));
    let cfg = Config::load(&config).unwrap();
    let frame = FrameData::read(&frame_dir, &cfg).unwrap();
    let file = DetectionsFile::read(&tmp.path("det.json")).unwrap();
    assert!(file.timing_ms.contains_key("camera_png"), "the pictures' time is reported");
    let mut names: Vec<String> = std::fs::read_dir(tmp.path("pictures"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["CAM_BACK.png", "CAM_FRONT.png", "mosaic.png"]);

    // The confident detections' corners in view carry their class colour (a corner may be painted over
    // by a better box of another class: at most a fifth of them).
    let rig = Detector::rig_for(&cfg, &frame).unwrap();
    let (mut in_view, mut coloured) = (0, 0);
    for (cam, calib) in frame.cameras.iter().zip(&rig.keyego) {
        let picture = read_image(&tmp.path(&format!("pictures/{}.png", cam.name)), None).unwrap();
        assert_eq!((picture.width, picture.height), (cam.image.width, cam.image.height));
        let p = CameraProjection::new(calib.intrinsics, &calib.sensor2ego).unwrap();
        for b in file.boxes.iter().filter(|b| b.score.is_some_and(|s| s >= 0.3)) {
            let bbox = [b.center[0], b.center[1], b.center[2], b.size[0], b.size[1], b.size[2], b.yaw];
            for c in box_corners(&bbox) {
                let Some(uv) = p.pixel(p.to_camera(c)).filter(|_| p.to_camera(c)[2] >= NEAR_PLANE) else {
                    continue;
                };
                let (w, h) = (picture.width as f64 - 2.0, picture.height as f64 - 2.0);
                if uv[0] >= 2.0 && uv[1] >= 2.0 && uv[0] < w && uv[1] < h {
                    in_view += 1;
                    coloured += near(&picture, uv[0], uv[1], class_colour(b.label_id)) as usize;
                }
            }
        }
    }
    assert!(in_view >= 4, "confident detections have corners in view ({in_view})");
    assert!(coloured * 5 >= in_view * 4, "{coloured} of {in_view} corners in view carry their class colour");
}
