//! point_sample.wgsl against reference::point_sample: random rigs in both output layouts, exact ties
//! between cameras (the first wins), points behind every camera (the smallest |K[0][2]| wins and its
//! sample is still taken), samples off the feature map, windows, bad input, and the golden case.
use crate::common;
use crate::golden;

use bevdilation::calib::CameraCalib;
use bevdilation::ops::point_sample::{PointSample, SampleLayout, TOL};
use bevdilation::reference::{point_sample as reference, rig::random_rig, Rng};
use bevdilation::{DType, Tensor};
use common::{assert_close, gpu};

/// Runs the sampler; returns `(features [P, C], cams)`.
fn run(cams: &[CameraCalib], points: &[f32], feats: &[f32], shape: [usize; 4]) -> (Tensor, Vec<u32>) {
    let gpu = gpu();
    let n = points.len() / 3;
    let ps = PointSample::new(cams, 8.0).unwrap();
    let (pt, ft) = (gpu.upload(points, &[n, 3]).unwrap(), gpu.upload(feats, &shape).unwrap());
    let out = gpu.upload(&vec![f32::NAN; n * shape[1]], &[n, shape[1]]).unwrap();
    let cam_out = gpu.upload(&vec![99u32; n], &[n]).unwrap();
    gpu.run(&[&ps.kernel(gpu, &pt, &ft, SampleLayout::PointsChannels, &out, &cam_out).unwrap()]).unwrap();
    let c = gpu.download(&cam_out).unwrap();
    (out, c)
}

#[test]
fn random_rigs_both_layouts() {
    let gpu = gpu();
    let mut rng = Rng::new(1);
    for (ncam, c, h, w, n) in [(4, 7, 9, 15, 500), (6, 16, 12, 20, 300), (1, 3, 5, 6, 77)] {
        let cams = random_rig(&mut rng, ncam, [8 * h, 8 * w]);
        let points = reference::random_points(&mut rng, &cams, 8.0, n);
        let feats = rng.vec(ncam * c * h * w, -1.0, 1.0);
        let want = reference::point_sample(&cams, 8.0, &points, &feats, [ncam, c, h, w]);
        let inside = want.positions.iter().filter(|p| p[0] > 0.0 && p[1] > 0.0 && p[0] < w as f64 && p[1] < h as f64);
        assert!(inside.count() > n / 4, "the test points should mostly sample inside the maps");
        let (out, got_cams) = run(&cams, &points, &feats, [ncam, c, h, w]);
        assert_eq!(got_cams, want.cams, "{ncam} cameras");
        assert_close(gpu, &out, &want.features, TOL, &format!("{ncam}x{c}x{h}x{w}"));
        // Channels-first output.
        let ps = PointSample::new(&cams, 8.0).unwrap();
        let (pt, ft) = (gpu.upload(&points, &[n, 3]).unwrap(), gpu.upload(&feats, &[ncam, c, h, w]).unwrap());
        let out_t = gpu.zeros(&[c, n], DType::F32).unwrap();
        let cam_out = gpu.zeros(&[n], DType::U32).unwrap();
        gpu.run(&[&ps.kernel(gpu, &pt, &ft, SampleLayout::ChannelsPoints, &out_t, &cam_out).unwrap()]).unwrap();
        let mut want_t = vec![0.0; n * c];
        for p in 0..n {
            for ch in 0..c {
                want_t[ch * n + p] = want.features[p * c + ch];
            }
        }
        assert_close(gpu, &out_t, &want_t, TOL, "channels-first");
    }
}

#[test]
fn ties_between_cameras_pick_the_first() {
    let gpu = gpu();
    let mut rng = Rng::new(2);
    let (c, h, w) = (4, 10, 16);
    let rig = random_rig(&mut rng, 2, [8 * h, 8 * w]);
    // Camera 2 duplicates camera 0 (same scores, different features); camera 3 duplicates camera 1.
    let cams = [rig[0], rig[1], rig[0], rig[1]];
    let points = reference::random_points(&mut rng, &rig, 8.0, 200);
    let feats = rng.vec(4 * c * h * w, -1.0, 1.0);
    let (out, got) = run(&cams, &points, &feats, [4, c, h, w]);
    let want = reference::point_sample(&cams, 8.0, &points, &feats, [4, c, h, w]);
    assert!(got.iter().all(|&k| k < 2), "a duplicate never wins a tie: {got:?}");
    assert!(got.contains(&0) && got.contains(&1));
    assert_eq!(got, want.cams);
    assert_close(gpu, &out, &want.features, TOL, "ties");
}

#[test]
fn points_behind_every_camera() {
    let gpu = gpu();
    // Two cameras mounted 1 m out, looking away from the origin along +x and -x.
    let mk = |yaw: f64, t: [f64; 3], cx: f64| CameraCalib {
        intrinsics: [[100.0, 0.0, cx], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]],
        sensor2ego: bevdilation::reference::rig::camera_to_ego(yaw, 0.0, 0.0, t),
        post_rot: [[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 1.0]],
        post_tran: [0.0; 3],
    };
    let (c, h, w) = (3, 6, 10);
    let mut rng = Rng::new(3);
    let feats = rng.vec(2 * c * h * w, -1.0, 1.0);
    // At and near the origin: q_z = -1 in both; and 0.3 m in front of camera 0 (0 < q_z <= 0.5): still invalid.
    let points = [0.0f32, 0.0, 0.0, 0.2, 0.5, -0.3, 1.3, 0.1, 0.0];
    for (cx0, cx1, winner) in [(80.0, 60.0, 1), (60.0, 80.0, 0), (70.0, 70.0, 0)] {
        let cams = [mk(0.0, [1.0, 0.0, 1.5], cx0), mk(std::f64::consts::PI, [-1.0, 0.0, 1.5], cx1)];
        let (out, got) = run(&cams, &points, &feats, [2, c, h, w]);
        assert_eq!(got, vec![winner; 3], "cx {cx0} / {cx1}");
        let want = reference::point_sample(&cams, 8.0, &points, &feats, [2, c, h, w]);
        assert_eq!(want.cams, got);
        assert_close(gpu, &out, &want.features, TOL, "behind");
    }
}

#[test]
fn windows_of_larger_buffers() {
    let gpu = gpu();
    let mut rng = Rng::new(4);
    let (ncam, c, h, w, n) = (3, 5, 8, 12, 64);
    let cams = random_rig(&mut rng, ncam, [8 * h, 8 * w]);
    let points = reference::random_points(&mut rng, &cams, 8.0, n);
    let feats = rng.vec(ncam * c * h * w, -1.0, 1.0);
    let mut pbig = vec![0.0f32; 6];
    pbig.extend(&points);
    let mut fbig = vec![0.0f32; 10];
    fbig.extend(&feats);
    let pt = gpu.upload(&pbig, &[pbig.len()]).unwrap();
    let ft = gpu.upload(&fbig, &[fbig.len()]).unwrap();
    let ot = gpu.zeros(&[n * c + 9], DType::F32).unwrap();
    let ct = gpu.upload(&vec![7u32; n + 4], &[n + 4]).unwrap();
    let ps = PointSample::new(&cams, 8.0).unwrap();
    let k = ps
        .kernel(
            gpu,
            &pt.view(6, &[n, 3]).unwrap(),
            &ft.view(10, &[ncam, c, h, w]).unwrap(),
            SampleLayout::PointsChannels,
            &ot.view(9, &[n, c]).unwrap(),
            &ct.view(2, &[n]).unwrap(),
        )
        .unwrap();
    gpu.run(&[&k]).unwrap();
    let want = reference::point_sample(&cams, 8.0, &points, &feats, [ncam, c, h, w]);
    let mut wf = vec![0.0f32; 9];
    wf.extend(&want.features);
    assert_close(gpu, &ot, &wf, TOL, "windows");
    let got: Vec<u32> = gpu.download(&ct).unwrap();
    assert_eq!(&got[..2], &[7, 7]);
    assert_eq!(&got[2..2 + n], &want.cams[..]);
    assert_eq!(&got[2 + n..], &[7, 7]);
}

#[test]
fn bad_input_is_an_error() {
    let gpu = gpu();
    let mut rng = Rng::new(5);
    let cams = random_rig(&mut rng, 2, [64, 96]);
    assert!(PointSample::new(&[], 8.0).is_err());
    assert!(PointSample::new(&[cams[0]; 17], 8.0).is_err());
    assert!(PointSample::new(&cams, 0.0).is_err());
    let ps = PointSample::new(&cams, 8.0).unwrap();
    let pts = gpu.zeros(&[10, 3], DType::F32).unwrap();
    let f = gpu.zeros(&[2, 4, 8, 12], DType::F32).unwrap();
    let out = gpu.zeros(&[10, 4], DType::F32).unwrap();
    let cam = gpu.zeros(&[10], DType::U32).unwrap();
    let k = |p: &Tensor, f: &Tensor, l: SampleLayout, o: &Tensor, c: &Tensor| ps.kernel(gpu, p, f, l, o, c).is_ok();
    assert!(k(&pts, &f, SampleLayout::PointsChannels, &out, &cam));
    assert!(
        !k(&gpu.zeros(&[10, 2], DType::F32).unwrap(), &f, SampleLayout::PointsChannels, &out, &cam),
        "points [P, 2]"
    );
    assert!(
        !k(&pts, &gpu.zeros(&[3, 4, 8, 12], DType::F32).unwrap(), SampleLayout::PointsChannels, &out, &cam),
        "3 maps"
    );
    assert!(!k(&pts, &f, SampleLayout::ChannelsPoints, &out, &cam), "layout");
    assert!(!k(&pts, &f, SampleLayout::PointsChannels, &out, &gpu.zeros(&[10], DType::F32).unwrap()), "f32 cams");
    assert!(!k(&pts, &f, SampleLayout::PointsChannels, &out, &gpu.zeros(&[9], DType::U32).unwrap()), "9 cams");
}

#[test]
fn golden_tiny_case() {
    let g = golden::Golden::open();
    let gpu = gpu();
    let cams = g.cameras(); // identity ego poses: sensor2keyego = sensor2ego
    let (fpn, fs) = g.f32("expected/img.fpn");
    let (center, cs) = g.f32("expected/head.res.center");
    let (height, _) = g.f32("expected/head.res.height");
    let (want, _) = g.f32("expected/head.query_feat_img");
    let (want_cams, _) = g.i32("expected/head.query_cam");
    let n = cs[1];
    // The head's reference points in float32 as the original: c * out_size_factor * voxel + range_min
    // (tiny config: factor 8, voxel 0.2, range min -12.8).
    let mut points = Vec::new();
    for p in 0..n {
        points.extend([center[p] * 8.0 * 0.2f32 + -12.8f32, center[n + p] * 8.0 * 0.2f32 + -12.8f32, height[p]]);
    }
    let ps = PointSample::new(&cams, 8.0).unwrap();
    let (pt, ft) = (gpu.upload(&points, &[n, 3]).unwrap(), gpu.upload(&fpn, &fs).unwrap());
    let out = gpu.zeros(&[fs[1], n], DType::F32).unwrap();
    let cam_out = gpu.zeros(&[n], DType::U32).unwrap();
    gpu.run(&[&ps.kernel(gpu, &pt, &ft, SampleLayout::ChannelsPoints, &out, &cam_out).unwrap()]).unwrap();
    let got: Vec<u32> = gpu.download(&cam_out).unwrap();
    assert_eq!(got, want_cams.iter().map(|&v| v as u32).collect::<Vec<_>>(), "golden head.query_cam");
    assert_close(gpu, &out, &want, TOL, "golden head.query_feat_img");
}
