//! The camera branch (src/model/camera.rs) against the two golden cases: the shared tiny-seed100
//! (identity ego poses, f32 weights) and tests/data/tiny-seed7-ego (per-camera ego2global, f16 weights).
mod common;
#[path = "support/golden.rs"]
mod golden;

use bevdilation::model::camera::{CameraBranch, CameraRig};
use bevdilation::model::{Config, Weights};
use bevdilation::ops::depth_map;
use bevdilation::reference::Tol;
use golden::Golden;

/// Tolerance relative to the largest magnitude of the expected tensor: `frac * max|want|` absolute
/// plus `frac` relative. Deep float32 stacks against an independent float32 implementation (with the
/// BNs folded here, applied after the conv there) agree to ~1e-5 of the tensor's scale (golden README:
/// up to ~1e-4 through deep stacks); elements near zero have no relative precision of their own.
fn scaled(want: &[f32], frac: f32) -> Tol {
    let m = want.iter().fold(0.0f32, |a, v| a.max(v.abs()));
    Tol { abs: frac * m, rel: frac }
}

fn check_case(g: &Golden, ego: bool) {
    let gpu = common::gpu();
    let cfg = Config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/bevdilation-tiny.json")).unwrap();
    let weights = Weights::load_prefixed(&g.path, &cfg, "weights/").unwrap();
    let poses = ego.then(|| g.ego2global());
    let rig = CameraRig::new(&g.cameras(), poses.as_deref()).unwrap();
    let branch = CameraBranch::new(gpu, &cfg, &weights, &rig).unwrap();
    let (images, ishape) = g.f32("inputs/images");
    assert_eq!(ishape, branch.images.shape());
    gpu.write(&branch.images, &images).unwrap();
    let (points, pshape) = g.f32("inputs/points");
    let pts = gpu.upload(&points, &pshape).unwrap();
    let k = branch.kernels(gpu, &pts, None).unwrap();
    gpu.run(&k.all()).unwrap();

    let case = g.path.file_name().unwrap().to_string_lossy().to_string();
    let check = |name: &str, t: &bevdilation::Tensor, tol: Option<Tol>, frac: f32| {
        let (want, shape) = g.f32(&format!("expected/{name}"));
        assert_eq!(shape, t.shape(), "{case} {name} shape");
        let tol = tol.unwrap_or_else(|| scaled(&want, frac));
        let got: Vec<f32> = gpu.download(t).unwrap();
        let m = want.iter().fold(0.0f32, |a, v| a.max(v.abs()));
        let err = got.iter().zip(&want).fold(0.0f32, |a, (x, y)| a.max((x - y).abs()));
        eprintln!("{case} {name}: max |err| {err:e} (max |want| {m:e}, {:e} of it)", err / m.max(f32::MIN_POSITIVE));
        common::assert_close(gpu, t, &want, tol, &format!("{case} {name}"));
    };
    // Two f32 roundings, the same ones as the original: exact up to how the reciprocal was formed.
    check("img.normalized", &branch.normalized, Some(Tol { abs: 1e-6, rel: 0.0 }), 0.0);
    check("img.lidar_depth", &branch.lidar_depth, Some(depth_map::TOL), 0.0);
    // 13 convolutions deep (stem, 4 bottlenecks, FPN).
    check("img.fpn", &branch.fpn, None, 1e-4);
    // Three more convolutions and the softmax; probabilities are at most 1.
    check("img.depth_prob", &branch.depth_prob, Some(Tol { abs: 1e-5, rel: 1e-4 }), 0.0);
    check("img.context", &branch.context, None, 1e-4);
    // Sums of up to a few hundred products depth_prob * context per cell.
    check("img.bev", &branch.bev, None, 1e-4);
}

#[test]
fn golden_tiny_seed100() {
    let Some(g) = Golden::open() else { return };
    check_case(&g, false);
}

#[test]
fn golden_tiny_seed7_ego_motion() {
    let Some(g) = Golden::open_data("tiny-seed7-ego.safetensors") else { return };
    check_case(&g, true);
}
