//! depth_map.wgsl against reference::depth_map: random rigs and points (kept clear of rounding edges),
//! an exactly representable rig for half-to-even ties, depth bounds, points behind the camera and many
//! points per pixel, zero points, a device-side point count, a camera seeing nothing, windows, bad input,
//! and the golden case.
use crate::common;
use crate::golden;

use bevdilation::calib::CameraCalib;
use bevdilation::ops::depth_map::{DepthMap, TOL};
use bevdilation::reference::{depth_map as reference, rig::random_rig, Rng, Tol};
use bevdilation::DType;
use common::{assert_close, gpu};

fn run(cams: &[CameraCalib], hw: [usize; 2], depth: [f64; 2], points: &[f32], stride: usize) -> Vec<f32> {
    let gpu = gpu();
    let dm = DepthMap::new(cams, hw, depth).unwrap();
    let pt = gpu.upload(points, &[points.len() / stride, stride]).unwrap();
    // Garbage in the output first: the clear pass must reset every pixel.
    let out = gpu.upload(&vec![7.0f32; dm.out_shape().iter().product()], &dm.out_shape()).unwrap();
    let k = dm.kernels(gpu, &pt, None, &out).unwrap();
    gpu.run(&k.all()).unwrap();
    gpu.download(&out).unwrap()
}

fn check(cams: &[CameraCalib], hw: [usize; 2], depth: [f64; 2], points: &[f32], stride: usize, tol: Tol, what: &str) {
    let got = run(cams, hw, depth, points, stride);
    let want = reference::depth_map(cams, hw, depth, points, stride);
    let gpu = gpu();
    let t = gpu.upload(&got, &[got.len()]).unwrap();
    assert_close(gpu, &t, &want, tol, what);
}

#[test]
fn random_rigs_match_reference() {
    let mut rng = Rng::new(1);
    for (ncam, hw, n, stride) in [(3, [40, 72], 6000, 5), (1, [17, 33], 700, 3), (6, [24, 40], 5000, 4)] {
        let cams = random_rig(&mut rng, ncam, hw);
        let depth = [1.0, 30.0];
        let points = reference::random_points(&mut rng, &cams, hw, depth, n, stride);
        let want = reference::depth_map(&cams, hw, depth, &points, stride);
        let filled = want.iter().filter(|&&v| v > 0.0).count();
        assert!(filled > want.len() / 20, "test points should fill the maps: {filled} of {}", want.len());
        check(&cams, hw, depth, &points, stride, TOL, &format!("{ncam} cams {hw:?} {n} points"));
    }
}

/// A camera on the ego origin looking along +x with K = [[64,0,32],[0,64,24],[0,0,1]], post_rot
/// diag(0.5, 0.5, 1), post_tran (-2, -1, 0): image point (14 - 32 y/x, 11 - 32 z/x) at depth x for an
/// ego point (x, y, z), exact in float32 for the binary fractions used here.
fn exact_camera() -> CameraCalib {
    CameraCalib {
        intrinsics: [[64.0, 0.0, 32.0], [0.0, 64.0, 24.0], [0.0, 0.0, 1.0]],
        sensor2ego: [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]],
        post_rot: [[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 1.0]],
        post_tran: [-2.0, -1.0, 0.0],
    }
}

#[test]
fn half_to_even_ties_depth_bounds_nearest_wins() {
    let cam = exact_camera();
    let (hw, depth) = ([16, 24], [1.0, 8.0]);
    let mut pts: Vec<[f32; 3]> = Vec::new();
    // At depth 2, ego y = -k/32 puts the pixel at column 14 + k/2: odd k lands on .5 exactly.
    for k in [-29, -27, -25, -1, 1, 3, 5, 17, 19] {
        pts.push([2.0, -(k as f32) / 32.0, 0.0]);
    }
    // At depth 4, ego z = -k/16 puts it at row 11 + k/2 (column 14).
    for k in [-23, -1, 1, 3, 9, 11] {
        pts.push([4.0, 0.0, -(k as f32) / 16.0]);
    }
    // Depth bounds: exactly d1, the float below d0, behind the camera, on the camera's plane: dropped.
    let below = |v: f32| f32::from_bits(v.to_bits() - 1);
    for d in [8.0, below(1.0), -2.0, 0.0] {
        pts.push([d, 0.0, 0.0]);
    }
    pts.push([below(8.0), -1.0, 0.0]); // pixel (18, 11) at the largest depth below d1: kept
    pts.push([1.0, 1.0 / 32.0, 0.0]); // pixel (13, 11) at exactly d0: kept
                                      // Many points on one pixel (18, 5): the nearest depth wins whatever the order.
    let mut rng = Rng::new(5);
    let mut nearest = f32::INFINITY;
    for _ in 0..300 {
        let d = rng.uniform(1.5, 7.5);
        nearest = nearest.min(d);
        // pixel x = 14 - 32 y/d = 18 -> y = -d/8; row 11 - 32 z/d = 5 -> z = 3d/16 (exact enough: well inside the pixel).
        pts.push([d, -d / 8.0, 3.0 * d / 16.0]);
    }
    let flat: Vec<f32> = pts.iter().flatten().copied().collect();
    let got = run(&[cam], hw, depth, &flat, 3);
    let want = reference::depth_map(&[cam], hw, depth, &flat, 3);
    let at = |y: usize, x: usize| got[y * hw[1] + x];
    // Hand-checked expectations (independent of the reference).
    let row11 = [(0, 2.0), (1, 0.0), (2, 2.0), (13, 1.0), (14, 2.0), (15, 0.0), (16, 2.0), (18, below(8.0))];
    for (x, v) in row11.into_iter().chain([(22, 2.0), (23, 0.0)]) {
        // -0.5 -> -0 (column 0 kept), 0.5 -> 0, 1.5 -> 2, 13.5 and 14.5 -> 14, 15.5 and 16.5 -> 16,
        // 22.5 -> 22, 23.5 -> 24 (outside).
        assert_eq!(at(11, x), v, "row 11 column {x}");
    }
    for (y, v) in [(0, 4.0), (10, 4.0), (11, 2.0), (12, 4.0), (15, 0.0)] {
        // rows -0.5 -> 0, 10.5 -> 10, 11.5 and 12.5 -> 12, 15.5 -> 16 (outside).
        assert_eq!(at(y, 14), v, "column 14 row {y}");
    }
    assert_eq!(at(5, 18), nearest, "nearest of 300 points");
    assert_eq!(got.iter().filter(|&&v| v != 0.0).count(), 11, "no other pixel filled");
    assert_eq!(got, want, "exact rig against the reference");
}

#[test]
fn no_points_and_device_side_count() {
    let gpu = gpu();
    let mut rng = Rng::new(2);
    let hw = [20, 30];
    let cams = random_rig(&mut rng, 2, hw);
    let depth = [1.0, 20.0];
    assert!(run(&cams, hw, depth, &[], 5).iter().all(|&v| v == 0.0), "zero points give empty maps");
    // A capacity buffer of 400 points with the live count on the device.
    let points = reference::random_points(&mut rng, &cams, hw, depth, 400, 5);
    let dm = DepthMap::new(&cams, hw, depth).unwrap();
    let pt = gpu.upload(&points, &[400, 5]).unwrap();
    let count = gpu.upload(&[0u32], &[1]).unwrap();
    let out = gpu.zeros(&dm.out_shape(), DType::F32).unwrap();
    let k = dm.kernels(gpu, &pt, Some(&count), &out).unwrap();
    for n in [0u32, 1, 137, 400, 5000] {
        gpu.write(&count, &[n]).unwrap();
        gpu.run(&k.all()).unwrap();
        let live = (n as usize).min(400);
        let want = reference::depth_map(&cams, hw, depth, &points[..live * 5], 5);
        assert_close(gpu, &out, &want, TOL, &format!("count {n}"));
    }
}

#[test]
fn a_camera_that_sees_nothing() {
    let mut rng = Rng::new(3);
    let hw = [24, 40];
    let mut cams = random_rig(&mut rng, 3, hw);
    let depth = [1.0, 25.0];
    let points = reference::random_points(&mut rng, &cams, hw, depth, 3000, 5);
    // Camera 1's image moved far off its view.
    cams[1].post_tran = [-1e5, -1e5, 0.0];
    let got = run(&cams, hw, depth, &points, 5);
    let plane = hw[0] * hw[1];
    assert!(got[plane..2 * plane].iter().all(|&v| v == 0.0));
    assert!(got[..plane].iter().any(|&v| v > 0.0));
    check(&cams, hw, depth, &points, 5, TOL, "blind camera");
}

#[test]
fn windows_of_larger_buffers() {
    let gpu = gpu();
    let mut rng = Rng::new(4);
    let hw = [16, 24];
    let cams = random_rig(&mut rng, 2, hw);
    let depth = [1.0, 20.0];
    let points = reference::random_points(&mut rng, &cams, hw, depth, 500, 5);
    let mut big = vec![1e3f32; 35];
    big.extend(&points);
    let bt = gpu.upload(&big, &[big.len()]).unwrap();
    let pts = bt.view(35, &[500, 5]).unwrap();
    let plane = 2 * hw[0] * hw[1];
    let ot = gpu.upload(&vec![-1.0f32; plane + 13], &[plane + 13]).unwrap();
    let out = ot.view(9, &[2, hw[0], hw[1]]).unwrap();
    let dm = DepthMap::new(&cams, hw, depth).unwrap();
    gpu.run(&dm.kernels(gpu, &pts, None, &out).unwrap().all()).unwrap();
    let mut want = vec![-1.0f32; plane + 13];
    want[9..9 + plane].copy_from_slice(&reference::depth_map(&cams, hw, depth, &points, 5));
    assert_close(gpu, &ot, &want, TOL, "windows");
}

#[test]
fn nuscenes_test_time_augmentation() {
    // 1600x900 -> 800x448 with resize_test 0.04: s = 0.54, resized 864x486, crop x0 = 32, y0 = 38.
    let (post_rot, post_tran) = bevdilation::calib::test_time_aug([900, 1600], [448, 800], 0.04);
    let s = 0.54f32 as f64;
    assert_eq!(post_rot, [[s, 0.0, 0.0], [0.0, s, 0.0], [0.0, 0.0, 1.0]]);
    assert_eq!(post_tran, [-32.0, -38.0, 0.0]);
}

#[test]
fn bad_input_is_an_error() {
    let gpu = gpu();
    let cam = exact_camera();
    let hw = [8, 8];
    assert!(DepthMap::new(&[], hw, [1.0, 2.0]).is_err(), "no cameras");
    assert!(DepthMap::new(&[cam; 17], hw, [1.0, 2.0]).is_err(), "too many cameras");
    assert!(DepthMap::new(&[cam], hw, [0.0, 2.0]).is_err(), "d0 must be positive");
    assert!(DepthMap::new(&[cam], hw, [3.0, 2.0]).is_err(), "d1 > d0");
    assert!(DepthMap::new(&[cam], [0, 8], [1.0, 2.0]).is_err(), "empty image");
    let mut singular = cam;
    singular.intrinsics[1] = [0.0; 3];
    let err = DepthMap::new(&[singular], hw, [1.0, 2.0]).unwrap_err().to_string();
    assert!(err.contains("singular"), "{err}");
    let mut nan = cam;
    nan.post_tran[0] = f64::NAN;
    assert!(DepthMap::new(&[nan], hw, [1.0, 2.0]).is_err(), "NaN calibration");
    let dm = DepthMap::new(&[cam], hw, [1.0, 2.0]).unwrap();
    let out = gpu.zeros(&[1, 8, 8], DType::F32).unwrap();
    let p2 = gpu.zeros(&[10, 2], DType::F32).unwrap();
    assert!(dm.kernels(gpu, &p2, None, &out).is_err(), "points need x, y, z");
    let p = gpu.zeros(&[10, 5], DType::F32).unwrap();
    assert!(dm.kernels(gpu, &p, None, &gpu.zeros(&[1, 8, 9], DType::F32).unwrap()).is_err(), "output shape");
    let fcount = gpu.zeros(&[1], DType::F32).unwrap();
    assert!(dm.kernels(gpu, &p, Some(&fcount), &out).is_err(), "count must be u32");
}

#[test]
fn golden_tiny_case() {
    let g = golden::Golden::open();
    let (e2g, _) = g.f32("inputs/ego2global");
    assert!(e2g.chunks(16).all(|m| m.iter().enumerate().all(|(i, &v)| v == if i % 5 == 0 { 1.0 } else { 0.0 })));
    let cams = g.cameras();
    // The test-time augmentation of the tiny config (source 120x320 -> input 64x160) as the golden has it.
    let (post_rot, post_tran) = bevdilation::calib::test_time_aug([120, 320], [64, 160], 0.04);
    assert!(cams.iter().all(|c| c.post_rot == post_rot && c.post_tran == post_tran), "{post_rot:?} {post_tran:?}");
    let (points, _) = g.f32("inputs/points");
    let (want, shape) = g.f32("expected/img.lidar_depth");
    // tiny config: input 64x160, depth bins [1, 13).
    let got = run(&cams, [shape[1], shape[2]], [1.0, 13.0], &points, 5);
    let gpu = gpu();
    let t = gpu.upload(&got, &shape).unwrap();
    // The original projects with float32 matrices (another rounding of K * inverse(sensor2ego)).
    assert_close(gpu, &t, &want, Tol { abs: 1e-5, rel: 2e-6 }, "golden img.lidar_depth");
}
