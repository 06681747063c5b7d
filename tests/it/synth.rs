//! Synthetic scenes: determinism, what the cameras and the LiDAR see of a known scene (projection,
//! ground height, occlusion, moving boxes across sweeps), scene layout rules and the disk round trip.

use std::fs;
use std::path::{Path, PathBuf};

use bevdilation::frame::{write_png, FrameData, RgbImage};
use bevdilation::model::config::Config;
use bevdilation::synth::scene::{class_info, CLASSES};
use bevdilation::synth::{
    frame_from_scene, render, rig, scan, synth_frame, write_frame, GroundTruth, LidarParams, Scene, SceneBox,
    SceneParams, SynthParams, Target,
};

fn tiny() -> Config {
    Config::load("configs/bevdilation-tiny.json").unwrap()
}

fn nuscenes() -> Config {
    Config::load("configs/bevdilation-nuscenes.json").unwrap()
}

/// A quick LiDAR: full beams, a coarse azimuth grid.
fn quick_lidar() -> LidarParams {
    LidarParams { azimuth_steps: 360, sweeps: 3, ..LidarParams::default() }
}

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("synth-tests").join(name);
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

fn make_box(cfg: &Config, label: &str, center: [f64; 3], yaw: f64, velocity: [f64; 2]) -> SceneBox {
    let label_id = cfg.classes.iter().position(|c| c == label).unwrap();
    SceneBox { label_id, label: label.into(), center, size: class_info(label).unwrap().mean_size, yaw, velocity }
}

fn point(points: &[f32], i: usize) -> [f64; 3] {
    [points[5 * i] as f64, points[5 * i + 1] as f64, points[5 * i + 2] as f64]
}

/// Chromaticity `rgb / (r + g + b)`: what a scalar shading factor leaves unchanged.
fn chroma(c: [f64; 3]) -> [f64; 3] {
    let s = c[0] + c[1] + c[2];
    c.map(|v| v / s)
}

#[test]
fn same_seed_same_frame_bit_for_bit() {
    let cfg = tiny();
    let params = SynthParams { lidar: quick_lidar(), ..Default::default() };
    let (a, gt_a) = synth_frame(&cfg, &params, 7).unwrap();
    let (b, gt_b) = synth_frame(&cfg, &params, 7).unwrap();
    assert!(a.num_points() > 1000, "{} points", a.num_points());
    assert!(!gt_a.boxes.is_empty());
    let bits = |f: &FrameData| f.points.iter().map(|v| v.to_bits()).collect::<Vec<u32>>();
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a, b);
    assert_eq!(gt_a, gt_b);
    let gt_bits = |g: &GroundTruth| g.boxes.iter().flat_map(|b| b.center.map(f64::to_bits)).collect::<Vec<u64>>();
    assert_eq!(gt_bits(&gt_a), gt_bits(&gt_b));
    let (c, gt_c) = synth_frame(&cfg, &params, 8).unwrap();
    assert_ne!(gt_a, gt_c, "another seed, another scene");
    assert_ne!(a.points, c.points);
}

#[test]
fn a_box_ahead_shows_in_the_front_camera_and_its_points_lie_on_it() {
    let cfg = tiny();
    let car = make_box(&cfg, "car", [9.0, 0.5, 0.0], 0.4, [0.0, 0.0]);
    let scene = Scene { boxes: vec![car.clone()] };
    let cams = rig(&cfg.camera.names, cfg.camera.src_size_hw).unwrap();
    let front = cams.iter().find(|c| c.name == "CAM_FRONT").unwrap();
    let image = render(&scene, front, cfg.camera.src_size_hw).unwrap();

    // Pinhole projection of the box centre with the rig's own calibration.
    let c = [car.center[0], car.center[1], car.center[2] + car.size[2] / 2.0];
    let t = &front.sensor2ego;
    let d = [c[0] - t[0][3], c[1] - t[1][3], c[2] - t[2][3]];
    let cam: [f64; 3] = std::array::from_fn(|j| (0..3).map(|i| t[i][j] * d[i]).sum());
    let k = &front.intrinsics;
    assert!(cam[2] > 0.0);
    let (u, v) = ((k[0][0] * cam[0] / cam[2] + k[0][2]).round(), (k[1][1] * cam[1] / cam[2] + k[1][2]).round());
    assert!(u >= 0.0 && v >= 0.0 && (u as usize) < image.width && (v as usize) < image.height, "({u}, {v})");
    let px = |u: usize, v: usize| {
        let o = 3 * (v * image.width + u);
        [image.data[o] as f64, image.data[o + 1] as f64, image.data[o + 2] as f64]
    };
    let got = chroma(px(u as usize, v as usize));
    // Nearest class colour by chromaticity: the car's, and close to it.
    let nearest = CLASSES
        .iter()
        .min_by(|a, b| {
            let dist = |x: &[f64; 3]| chroma(*x).iter().zip(&got).map(|(p, q)| (p - q).powi(2)).sum::<f64>();
            dist(&a.colour).total_cmp(&dist(&b.colour))
        })
        .unwrap();
    assert_eq!(nearest.name, "car", "pixel ({u}, {v}) = {:?}", px(u as usize, v as usize));
    let want = chroma(class_info("car").unwrap().colour);
    assert!(got.iter().zip(&want).all(|(g, w)| (g - w).abs() < 0.02), "{got:?} vs {want:?}");
    // The back camera does not see it: no car-coloured pixel there.
    let back = cams.iter().find(|c| c.name == "CAM_BACK").unwrap();
    let back_image = render(&scene, back, cfg.camera.src_size_hw).unwrap();
    let empty = render(&Scene { boxes: vec![] }, back, cfg.camera.src_size_hw).unwrap();
    assert_eq!(back_image, empty);

    let lidar = LidarParams { sweeps: 1, ..quick_lidar() };
    let s = scan(&scene, &lidar, 1);
    let mut on_box = 0;
    for i in 0..s.len() {
        let p = point(&s.points, i);
        // Range noise 0.02 m: 5 sigma.
        if p[2] > 0.1 {
            assert!(car.contains(p, 0.1), "above-ground point {p:?} off the box");
            on_box += 1;
        }
        if s.targets[i] == Target::Box(0) {
            assert!(car.contains(p, 0.1), "box return {p:?} off the box");
        }
    }
    assert!(on_box > 50, "{on_box} points on a car 9 m ahead");
}

#[test]
fn ground_points_lie_at_ground_height() {
    let lidar = LidarParams { sweeps: 2, ..quick_lidar() };
    let s = scan(&Scene { boxes: vec![] }, &lidar, 3);
    // Beams below the horizon reach the ground within 70 m: elevations below -1.5 degrees.
    assert!(s.len() > 20 * 360 * 2, "{} ground points", s.len());
    for i in 0..s.len() {
        let p = point(&s.points, i);
        assert_eq!(s.targets[i], Target::Ground);
        // Noise along rays at most 30 degrees steep: |dz| <= 5 sigma * sin(30 deg) = 0.05.
        assert!(p[2].abs() <= 0.05, "ground point {p:?}");
        let r = ((p[0] - lidar.origin[0]).powi(2) + (p[1] - lidar.origin[1]).powi(2)).sqrt();
        assert!(r < lidar.max_range + 0.1, "{p:?} beyond range");
        let tl = s.points[5 * i + 4];
        assert_eq!(tl, (s.sweeps[i] as f64 * 0.05) as f32);
    }
}

#[test]
fn a_box_behind_another_gets_no_points() {
    let cfg = tiny();
    // A bus broadside 8 m ahead hides a pedestrian 16 m ahead (shorter than the bus, well inside its shadow).
    let bus = make_box(&cfg, "bus", [8.0, 0.0, 0.0], std::f64::consts::FRAC_PI_2, [0.0, 0.0]);
    let pedestrian = make_box(&cfg, "pedestrian", [16.0, 0.5, 0.0], 0.0, [0.0, 0.0]);
    let visible = make_box(&cfg, "pedestrian", [-8.0, 0.5, 0.0], 0.0, [0.0, 0.0]);
    let scene = Scene { boxes: vec![bus.clone(), pedestrian.clone(), visible.clone()] };
    let lidar = LidarParams { sweeps: 1, ..LidarParams::default() };
    let (frame, gt) = frame_from_scene(&cfg, &scene, &lidar, 5).unwrap();
    let pts = &frame.points;
    let n = frame.num_points();
    let inside = |b: &SceneBox| (0..n).filter(|&i| b.contains(point(pts, i), 0.1)).count();
    assert_eq!(inside(&pedestrian), 0);
    assert_eq!(gt.boxes[1].num_lidar_pts, 0);
    assert!(inside(&bus) > 200 && gt.boxes[0].num_lidar_pts > 200, "{}", gt.boxes[0].num_lidar_pts);
    // The same pedestrian unoccluded (behind the ego) is seen.
    assert!(gt.boxes[2].num_lidar_pts > 10, "{}", gt.boxes[2].num_lidar_pts);
    assert!(inside(&visible) >= gt.boxes[2].num_lidar_pts);
}

#[test]
fn earlier_sweeps_see_a_moving_box_where_it_was() {
    let cfg = tiny();
    // Straight ahead and driving away: the LiDAR sees its rear face, a plane at x = x_c - dx/2.
    let v = [8.0, 0.0];
    let car = make_box(&cfg, "car", [10.0, 0.0, 0.0], 0.0, v);
    let scene = Scene { boxes: vec![car.clone()] };
    let lidar = LidarParams { sweeps: 6, ..quick_lidar() };
    let s = scan(&scene, &lidar, 9);
    let rear_x = |k: usize| {
        let xs: Vec<f64> = (0..s.len())
            .filter(|&i| s.sweeps[i] as usize == k && s.targets[i] == Target::Box(0))
            .map(|i| point(&s.points, i))
            .filter(|p| p[2] < car.size[2] - 0.1)
            .map(|p| p[0])
            .collect();
        assert!(xs.len() > 20, "sweep {k}: {} rear-face hits", xs.len());
        xs.iter().sum::<f64>() / xs.len() as f64
    };
    let x0 = rear_x(0);
    assert!((x0 - (car.center[0] - car.size[0] / 2.0)).abs() < 0.02, "rear face at {x0}");
    for k in 0..lidar.sweeps {
        let lag = 0.05 * k as f64;
        let then = car.at_time(-lag);
        assert_eq!(then.center[0], car.center[0] - v[0] * lag);
        // Mean of many returns with 0.02 m noise: within 0.02 m of the displaced face.
        let shift = rear_x(k) - x0;
        assert!((shift + v[0] * lag).abs() < 0.02, "sweep {k}: rear face moved {shift}, want {}", -v[0] * lag);
        for i in (0..s.len()).filter(|&i| s.sweeps[i] as usize == k) {
            assert_eq!(s.points[5 * i + 4], lag as f32);
            if s.targets[i] == Target::Box(0) {
                assert!(then.contains(point(&s.points, i), 0.1), "sweep {k}: return off the box at lag {lag}");
                if k >= 1 {
                    assert!(!car.contains(point(&s.points, i), 0.1) || point(&s.points, i)[2] > car.size[2] - 0.2);
                }
            }
        }
    }
}

#[test]
fn random_scenes_keep_boxes_apart_in_range_and_realistic() {
    for cfg in [tiny(), nuscenes()] {
        let r = cfg.lidar.point_cloud_range;
        for seed in 0..5 {
            let scene = Scene::random(&cfg, &SceneParams::default(), seed).unwrap();
            assert!(scene.boxes.len() >= 2, "{}: {} boxes", cfg.name, scene.boxes.len());
            for (i, b) in scene.boxes.iter().enumerate() {
                assert_eq!(cfg.classes[b.label_id], b.label);
                assert!(b.center[0] > r[0] && b.center[0] < r[3] && b.center[1] > r[1] && b.center[1] < r[4]);
                assert_eq!(b.center[2], 0.0);
                let info = class_info(&b.label).unwrap();
                for d in 0..3 {
                    assert!((b.size[d] / info.mean_size[d] - 1.0).abs() <= 0.1 + 1e-12, "{b:?}");
                }
                let speed = b.velocity[0].hypot(b.velocity[1]);
                if info.moving_prob == 0.0 {
                    assert_eq!(speed, 0.0, "{b:?}");
                } else {
                    assert!(speed == 0.0 || (speed >= info.speed[0] - 1e-9 && speed <= info.speed[1] + 1e-9));
                }
                // Not on the ego and not overlapping another box: no corner of one inside the other.
                assert!(!b.contains([0.0, 0.0, 0.5], 0.0) && !b.contains([2.0, 0.0, 0.5], 0.0));
                for other in &scene.boxes[i + 1..] {
                    assert!(other.corners().iter().all(|c| !b.contains(*c, 0.0)), "{b:?} overlaps {other:?}");
                    assert!(b.corners().iter().all(|c| !other.contains(*c, 0.0)), "{b:?} overlaps {other:?}");
                }
            }
        }
    }
}

#[test]
fn frames_written_to_disk_read_back_for_both_configs() {
    for mut cfg in [tiny(), nuscenes()] {
        // Small images keep the test quick; the reader checks them against the same config.
        cfg.camera.src_size_hw = [90, 160];
        let params = SynthParams { lidar: LidarParams { azimuth_steps: 180, ..quick_lidar() }, ..Default::default() };
        let (frame, gt) = synth_frame(&cfg, &params, 11).unwrap();
        let dir = scratch(&cfg.name);
        write_frame(&dir, &frame, &gt).unwrap();
        let back = FrameData::read(&dir, &cfg).unwrap();
        // Points and images are exact; serde_json (without its float_roundtrip feature) may parse
        // a float64 one ulp off, so calibrations and boxes compare to 1e-12.
        assert_eq!(back.points, frame.points);
        assert_eq!(back.point_features, 5);
        assert_eq!(back.cameras.len(), cfg.camera.names.len());
        let close = |a: &[f64], b: &[f64]| {
            a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-12 * (1.0 + y.abs()))
        };
        for (b, f) in back.cameras.iter().zip(&frame.cameras) {
            assert_eq!((&b.name, &b.image), (&f.name, &f.image));
            assert!(close(b.intrinsics.as_flattened(), f.intrinsics.as_flattened()), "{}", f.name);
            assert!(close(b.sensor2ego.as_flattened(), f.sensor2ego.as_flattened()), "{}", f.name);
        }
        let gt_back = GroundTruth::read(&dir.join("gt.json")).unwrap();
        assert_eq!(gt_back.boxes.len(), gt.boxes.len());
        for (b, g) in gt_back.boxes.iter().zip(&gt.boxes) {
            assert_eq!((&b.label, b.label_id, b.num_lidar_pts), (&g.label, g.label_id, g.num_lidar_pts));
            let flat = |x: &bevdilation::synth::GtBox| [&x.center[..], &x.size[..], &[x.yaw], &x.velocity[..]].concat();
            assert!(close(&flat(b), &flat(g)), "{b:?} vs {g:?}");
        }
        // Every box has a count; the raw JSON carries the issue-6 layout.
        let json: serde_json::Value = serde_json::from_str(&fs::read_to_string(dir.join("gt.json")).unwrap()).unwrap();
        let first = &json["boxes"][0];
        for key in ["label", "label_id", "center", "size", "yaw", "velocity", "num_lidar_pts"] {
            assert!(!first[key].is_null(), "gt.json box lacks `{key}`");
        }
    }
}

#[test]
fn unknown_classes_and_cameras_are_errors() {
    let mut cfg = tiny();
    cfg.camera.names = vec!["CAM_ROOF".into()];
    let err = synth_frame(&cfg, &SynthParams::default(), 0).unwrap_err().to_string();
    assert!(err.contains("CAM_ROOF"), "{err}");
    let mut cfg = tiny();
    cfg.classes[0] = "tram".into();
    let err = Scene::random(&cfg, &SceneParams::default(), 0).unwrap_err().to_string();
    assert!(err.contains("tram"), "{err}");
}

/// Writes the camera images and a top-down view of the points of a default tiny and nuScenes frame
/// to /tmp/synth-look-*.png for a person to look at: `cargo test --release --test synth -- --ignored`.
#[test]
#[ignore]
fn look() {
    for cfg in [tiny(), nuscenes()] {
        let start = std::time::Instant::now();
        let (frame, gt) = bevdilation::synth::scene_frame(&cfg, 1).unwrap();
        println!(
            "{}: {} points, {} boxes, {:.3} s",
            cfg.name,
            frame.num_points(),
            gt.boxes.len(),
            start.elapsed().as_secs_f64()
        );
        for b in &gt.boxes {
            println!(
                "  {:<20} {:>7.2} {:>7.2}  v {:>5.1} {:>5.1}  pts {}",
                b.label, b.center[0], b.center[1], b.velocity[0], b.velocity[1], b.num_lidar_pts
            );
        }
        // Stage timings of the same frame (release: `cargo test --release --test synth -- --ignored`).
        let scene = Scene::random(&cfg, &SceneParams::default(), 1).unwrap();
        let t = std::time::Instant::now();
        let s = scan(&scene, &LidarParams::default(), 1);
        let scan_s = t.elapsed().as_secs_f64();
        let t = std::time::Instant::now();
        for cam in rig(&cfg.camera.names, cfg.camera.src_size_hw).unwrap() {
            render(&scene, &cam, cfg.camera.src_size_hw).unwrap();
        }
        println!("  lidar {scan_s:.3} s ({} points), cameras {:.3} s", s.len(), t.elapsed().as_secs_f64());
        for cam in &frame.cameras {
            write_png(Path::new(&format!("/tmp/synth-look-{}-{}.png", cfg.name, cam.name)), &cam.image).unwrap();
        }
        // Top-down: ground points grey, points above the ground by time lag (white: key sweep,
        // darker: earlier), box outlines in class colour.
        let r = cfg.lidar.point_cloud_range;
        let size = 800;
        let scale = size as f64 / (r[3] - r[0]);
        let mut img = RgbImage { width: size, height: size, data: vec![0; size * size * 3] };
        let put = |x: f64, y: f64, c: [u8; 3], img: &mut RgbImage| {
            let (u, v) = (((x - r[0]) * scale) as i64, ((r[4] - y) * scale) as i64);
            if u >= 0 && v >= 0 && (u as usize) < size && (v as usize) < size {
                let o = 3 * (v as usize * size + u as usize);
                img.data[o..o + 3].copy_from_slice(&c);
            }
        };
        for i in 0..frame.num_points() {
            let p = point(&frame.points, i);
            let lag = frame.points[5 * i + 4] as f64;
            let c = if p[2].abs() < 0.1 {
                [70, 70, 70]
            } else {
                let g = (255.0 * (1.0 - lag * 1.5)) as u8;
                [g, g, g]
            };
            put(p[0], p[1], c, &mut img);
        }
        for b in &gt.boxes {
            let sb = SceneBox {
                label_id: b.label_id,
                label: b.label.clone(),
                center: b.center,
                size: b.size,
                yaw: b.yaw,
                velocity: b.velocity,
            };
            let c = class_info(&b.label).unwrap().colour.map(|v| v as u8);
            let k = sb.corners();
            for (a, z) in [(0, 1), (1, 3), (3, 2), (2, 0)] {
                for s in 0..=100 {
                    let t = s as f64 / 100.0;
                    put(k[a][0] + (k[z][0] - k[a][0]) * t, k[a][1] + (k[z][1] - k[a][1]) * t, c, &mut img);
                }
            }
            // Heading tick.
            for s in 0..=50 {
                let t = s as f64 / 50.0 * b.size[0] / 2.0;
                put(b.center[0] + t * b.yaw.cos(), b.center[1] + t * b.yaw.sin(), c, &mut img);
            }
        }
        write_png(Path::new(&format!("/tmp/synth-look-{}-bev.png", cfg.name)), &img).unwrap();
    }
}
