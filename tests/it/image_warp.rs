//! The GPU test-time image warp (`ops::image_warp`) against its CPU twin, against OpenCV's own
//! `warpAffine` output (tests/data/opencv_warp.json, made by tools/make_warp_fixture.py) and against the
//! golden cases' warped images. Every comparison is exact: the warp is integer arithmetic plus an exact
//! /1024, so any difference is a bug (a wrong rounding, shift or border), not float noise.
use crate::common;
use crate::golden;

use bevdilation::calib::test_time_aug;
use bevdilation::frame::RgbImage;
use bevdilation::gpu::DType;
use bevdilation::ops::image_warp::{affine_from_aug, fixed_point_tables, pack_rgb, random_image, Affine, ImageWarp};
use bevdilation::reference::image_warp::warp_affine;
use bevdilation::reference::Rng;
use common::gpu;

/// Runs the GPU warp of `images` by `m` into `out_hw` and returns `[ncam, 3, H, W]`.
fn gpu_warp(images: &[RgbImage], m: &Affine, out_hw: [usize; 2]) -> Vec<f32> {
    let gpu = gpu();
    let src_hw = [images[0].height, images[0].width];
    let warp = ImageWarp::new(gpu, images.len(), src_hw, out_hw, m).unwrap();
    let refs: Vec<_> = images.iter().map(|im| im.view()).collect();
    warp.upload(gpu, &refs).unwrap();
    // An offset view: the kernel must honour it and leave the rest alone.
    let shape = warp.out_shape();
    let numel: usize = shape.iter().product();
    let buf = gpu.upload(&vec![-7.0f32; numel + 5], &[numel + 5]).unwrap();
    let out = buf.view(3, &shape).unwrap();
    gpu.run(&[&warp.kernel(gpu, &out).unwrap()]).unwrap();
    let all: Vec<f32> = gpu.download(&buf).unwrap();
    assert_eq!(&all[..3], &[-7.0; 3], "the warp wrote before its view");
    assert_eq!(&all[3 + numel..], &[-7.0; 2], "the warp wrote past its view");
    all[3..3 + numel].to_vec()
}

fn assert_exact(got: &[f32], want: &[f32], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let bad: Vec<usize> = (0..got.len()).filter(|&i| got[i].to_bits() != want[i].to_bits()).collect();
    assert!(
        bad.is_empty(),
        "{what}: {} of {} values differ; first at {}: got {} want {}",
        bad.len(),
        got.len(),
        bad[0],
        got[bad[0]],
        want[bad[0]]
    );
}

fn cpu_warp(images: &[RgbImage], m: &Affine, out_hw: [usize; 2]) -> Vec<f32> {
    images.iter().flat_map(|im| warp_affine(&im.data, [im.height, im.width], m, out_hw)).collect()
}

#[test]
fn random_images_and_maps_match_the_cpu_twin() {
    let mut rng = Rng::new(7);
    // (source hw, output hw, forward map): odd sizes, down- and upscaling, crops past every border,
    // rotations (both cross terms), 1x1 images, a map that sends everything outside.
    let cases: Vec<([usize; 2], [usize; 2], Affine)> = vec![
        ([37, 61], [19, 29], [[0.54, 0.0, -3.0], [0.0, 0.54, -1.0]]),
        ([37, 61], [19, 29], [[0.54f32 as f64, 0.0, -3.0], [0.0, 0.54f32 as f64, -1.0]]),
        ([13, 17], [41, 23], [[1.9, 0.0, 3.25], [0.0, 2.7, -5.5]]),
        ([29, 31], [33, 35], [[0.83, 0.41, -6.0], [-0.37, 0.91, 9.0]]),
        ([29, 31], [21, 27], [[-0.7, 0.0, 20.0], [0.0, -0.6, 17.0]]),
        ([1, 1], [5, 7], [[3.0, 0.0, 0.5], [0.0, 2.0, -0.25]]),
        ([23, 19], [1, 1], [[0.1, 0.0, 0.0], [0.0, 0.1, 0.0]]),
        ([1, 1], [1, 1], [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
        ([11, 13], [9, 9], [[1.0, 0.0, 500.0], [0.0, 1.0, -500.0]]),
    ];
    for (src_hw, out_hw, m) in cases {
        let images: Vec<RgbImage> = (0..2).map(|_| random_image(&mut rng, src_hw)).collect();
        let want = cpu_warp(&images, &m, out_hw);
        assert_exact(&gpu_warp(&images, &m, out_hw), &want, &format!("{src_hw:?} -> {out_hw:?} by {m:?}"));
    }
    // Random maps: scales 0.3..2.5, small rotations, translations that crop into the borders.
    for t in 0..6 {
        let src_hw = [3 + rng.below(40) as usize, 3 + rng.below(60) as usize];
        let out_hw = [1 + rng.below(30) as usize, 1 + rng.below(50) as usize];
        let (s, r) = (rng.uniform(0.3, 2.5) as f64, rng.uniform(-0.2, 0.2) as f64);
        let m = [
            [s, r, rng.uniform(-10.0, 10.0) as f64],
            [-r * 0.5, s * rng.uniform(0.8, 1.2) as f64, rng.uniform(-10.0, 10.0) as f64],
        ];
        let images: Vec<RgbImage> = (0..3).map(|_| random_image(&mut rng, src_hw)).collect();
        let want = cpu_warp(&images, &m, out_hw);
        assert_exact(&gpu_warp(&images, &m, out_hw), &want, &format!("random map {t}: {src_hw:?} -> {out_hw:?} {m:?}"));
    }
}

/// The committed output of OpenCV 4.10's own `cv2.warpAffine` on float32 copies of 8-bit images.
#[test]
fn matches_opencv_fixture() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/opencv_warp.json");
    let fixture: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let cases = fixture["cases"].as_array().unwrap();
    assert!(cases.len() >= 5);
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let hw = |k: &str| -> [usize; 2] {
            let v = case[k].as_array().unwrap();
            [v[0].as_u64().unwrap() as usize, v[1].as_u64().unwrap() as usize]
        };
        let (src_hw, out_hw) = (hw("src_hw"), hw("out_hw"));
        let data: Vec<u8> = case["src_hwc"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as u8).collect();
        let m: Affine = std::array::from_fn(|r| std::array::from_fn(|c| case["m"][r][c].as_f64().unwrap()));
        let want: Vec<f32> =
            case["out_chw_x1024"].as_array().unwrap().iter().map(|v| v.as_i64().unwrap() as f32 / 1024.0).collect();
        let images = [RgbImage { width: src_hw[1], height: src_hw[0], data }];
        assert_exact(&cpu_warp(&images, &m, out_hw), &want, &format!("CPU twin vs OpenCV, {name}"));
        assert_exact(&gpu_warp(&images, &m, out_hw), &want, &format!("GPU vs OpenCV, {name}"));
    }
}

/// The golden case's `inputs/src_images` warped with its `post_rot/post_tran` give `inputs/images`.
#[test]
fn golden_warped_images() {
    let g = golden::Golden::open();
    let (src, ss) = g.f32("inputs/src_images");
    let (want, ws) = g.f32("inputs/images");
    let (rot, _) = g.f32("inputs/post_rot");
    let (tran, _) = g.f32("inputs/post_tran");
    let (ncam, hs, wsrc) = (ss[0], ss[2], ss[3]);
    let images: Vec<RgbImage> = (0..ncam)
        .map(|c| {
            let mut data = Vec::with_capacity(hs * wsrc * 3);
            for i in 0..hs * wsrc {
                for k in 0..3 {
                    let v = src[(c * 3 + k) * hs * wsrc + i];
                    assert!(v == v.round() && (0.0..=255.0).contains(&v), "golden source value {v}");
                    data.push(v as u8);
                }
            }
            RgbImage { width: wsrc, height: hs, data }
        })
        .collect();
    // Every camera of the golden shares one augmentation: the config's test_time_aug.
    let r: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| rot[i * 3 + j] as f64));
    let t: [f64; 3] = std::array::from_fn(|i| tran[i] as f64);
    for c in 1..ncam {
        assert_eq!(&rot[..9], &rot[c * 9..c * 9 + 9]);
        assert_eq!(&tran[..3], &tran[c * 3..c * 3 + 3]);
    }
    let (cfg_rot, cfg_tran) = test_time_aug([hs, wsrc], [ws[2], ws[3]], 0.04);
    assert_eq!((r, t), (cfg_rot, cfg_tran), "the golden augmentation is the tiny config's");
    let m = affine_from_aug(&r, &t).unwrap();
    let out_hw = [ws[2], ws[3]];
    assert_exact(&cpu_warp(&images, &m, out_hw), &want, &format!("CPU twin vs {}", g.path.display()));
    assert_exact(&gpu_warp(&images, &m, out_hw), &want, &format!("GPU vs {}", g.path.display()));
}

#[test]
fn packing_and_bad_input() {
    let gpu = gpu();
    let a = RgbImage { width: 1, height: 1, data: vec![1, 2, 3] };
    let b = RgbImage { width: 1, height: 2, data: vec![4, 5, 6, 7, 8, 9] };
    assert_eq!(pack_rgb(&[a.view(), b.view()]), vec![0x0403_0201, 0x0807_0605, 0x09]);
    let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let err = |r: bevdilation::Result<ImageWarp>| r.err().expect("must fail").to_string();
    assert!(err(ImageWarp::new(gpu, 1, [4, 4], [4, 4], &[[1.0, 2.0, 0.0], [2.0, 4.0, 0.0]])).contains("singular"));
    assert!(err(ImageWarp::new(gpu, 1, [4, 4], [4, 4], &[[f64::NAN, 0.0, 0.0], [0.0, 1.0, 0.0]])).contains("singular"));
    assert!(err(ImageWarp::new(gpu, 0, [4, 4], [4, 4], &id)).contains("0 images"));
    assert!(err(ImageWarp::new(gpu, 1, [0, 4], [4, 4], &id)).contains("[0, 4]"));
    assert!(fixed_point_tables(&[[1e-9, 0.0, 0.0], [0.0, 1e-9, 0.0]], [4, 4]).is_err(), "beyond 2^20 px");
    let warp = ImageWarp::new(gpu, 2, [1, 1], [2, 2], &id).unwrap();
    let msg = warp.upload(gpu, &[a.view()]).unwrap_err().to_string();
    assert!(msg.contains("1 images") && msg.contains("prepared for 2"), "{msg}");
    let msg = warp.upload(gpu, &[a.view(), b.view()]).unwrap_err().to_string();
    assert!(msg.contains("image 1 is 1x2"), "{msg}");
    let wrong = gpu.zeros(&[2, 3, 2, 3], DType::F32).unwrap();
    assert!(warp.kernel(gpu, &wrong).is_err());
    assert!(affine_from_aug(&[[1.0, 0.0, 0.5], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], &[0.0; 3]).is_err());
}
