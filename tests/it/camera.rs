//! The camera branch (src/model/camera.rs) against the two golden cases: the independent tiny-seed100
//! (identity ego poses, f32 weights) and tests/data/tiny-seed7-ego (per-camera ego2global, f16 weights).
use crate::common;
use crate::golden;

use bevdilation::model::camera::{CameraBranch, CameraRig};
use bevdilation::model::{Config, Weights};
use bevdilation::ops::depth_map;
use bevdilation::reference::Tol;
use common::scaled_tol;
use golden::Golden;

/// Float names compare relative to the tensor's scale (`scaled_tol`): an independent float32
/// implementation (BNs folded here, applied after the conv there) agrees to ~1e-5 of the tensor's scale
/// (golden README: up to ~1e-4 through deep stacks); elements near zero have no relative precision.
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
        let tol = tol.unwrap_or_else(|| scaled_tol(&want, frac, frac));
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
    let g = Golden::open();
    check_case(&g, false);
}

#[test]
fn golden_tiny_seed7_ego_motion() {
    let g = Golden::open_data("tiny-seed7-ego.safetensors");
    check_case(&g, true);
}

/// The branch with random tiny weights on a random rig against a CPU twin composed of the reference
/// ops (BNs applied after each conv, not folded): img.normalized, img.fpn, img.depth_prob, img.context.
/// The twin starts the depth net from the GPU's depth maps (checked by tests/it/depth_map.rs).
#[test]
fn random_weights_match_reference_ops() {
    use bevdilation::model::weights::{table, Layout};
    use bevdilation::ops::batch_norm::BatchNorm;
    use bevdilation::ops::conv2d::Conv2dDesc;
    use bevdilation::reference::{self as r, Rng};

    let gpu = common::gpu();
    let cfg = Config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/bevdilation-tiny.json")).unwrap();
    let mut rng = Rng::new(77);
    let tensors: Vec<(String, Vec<usize>, Vec<f32>)> = table(&cfg)
        .into_iter()
        .filter(|s| !s.training_only())
        .map(|s| {
            let n = s.numel();
            let fan_in = if s.shape.len() > 1 { s.shape[1..].iter().product::<usize>() } else { 1 };
            let a = (3.0 / fan_in as f32).sqrt();
            let data = match s.layout {
                Layout::BnRunningVar => rng.vec(n, 0.5, 1.5),
                Layout::BnWeight => rng.vec(n, 0.5, 1.5),
                Layout::Bias | Layout::BnBias | Layout::BnRunningMean => rng.vec(n, -0.5, 0.5),
                _ => rng.vec(n, -a, a),
            };
            (s.key, s.shape, data)
        })
        .collect();
    let weights = Weights::from_tensors(&cfg, tensors).unwrap();
    let hw = cfg.camera.input_size_hw;
    let cams = bevdilation::reference::rig::random_rig(&mut rng, 2, hw);
    let depth = [cfg.camera.depth_bins[0], cfg.camera.depth_bins[1]];
    let points = r::depth_map::random_points(&mut rng, &cams, hw, depth, 800, 5);
    let rig = CameraRig::new(&cams, None).unwrap();
    let branch = CameraBranch::new(gpu, &cfg, &weights, &rig).unwrap();
    let images = rng.vec(branch.images.numel(), 0.0, 255.0);
    gpu.write(&branch.images, &images).unwrap();
    let pts = gpu.upload(&points, &[points.len() / 5, 5]).unwrap();
    let k = branch.kernels(gpu, &pts, None).unwrap();
    gpu.run(&k.all()).unwrap();
    let lidar: Vec<f32> = gpu.download(&branch.lidar_depth).unwrap();

    let w = |key: &str| weights.get(key).unwrap().to_vec();
    let bn = |p: &str| {
        let b = weights.bn(p).unwrap();
        BatchNorm::new(b.weight.to_vec(), b.bias.to_vec(), b.running_mean.to_vec(), b.running_var.to_vec(), 1e-5)
            .unwrap()
    };
    let relu = |v: Vec<f32>| v.into_iter().map(|x| x.max(0.0)).collect::<Vec<f32>>();
    // conv (+ bias) then BN when given; returns (out, ho, wo).
    let conv = |x: &[f32], h: usize, wd: usize, key: &str, bnp: Option<&str>, k: usize, s: usize, p: usize| {
        let wt = w(&format!("{key}.weight"));
        let shape = weights.shape(&format!("{key}.weight")).unwrap().to_vec();
        let d = Conv2dDesc::square(shape[1], shape[0], k, s, p);
        let bias = weights.contains(&format!("{key}.bias")).then(|| w(&format!("{key}.bias")));
        let mut y = r::conv2d::conv2d(&d, x, h, wd, &wt, bias.as_deref());
        let (ho, wo) = d.out_size(h, wd).unwrap();
        if let Some(b) = bnp {
            y = r::batch_norm::batch_norm(&y, ho * wo, &bn(b));
        }
        (y, ho, wo)
    };
    let (mean, std) = (cfg.camera.mean_rgb, cfg.camera.std_rgb);
    let d = &cfg.derived;
    let (fh, fw, nd) = (d.feat_h, d.feat_w, d.depth_bins);
    let (mut want_norm, mut want_fpn, mut want_logits, mut want_ctx) = (vec![], vec![], vec![], vec![]);
    for cam in 0..2 {
        let plane = hw[0] * hw[1];
        let img = &images[cam * 3 * plane..][..3 * plane];
        let mut x = vec![0.0f32; 3 * plane];
        for c in 0..3 {
            let recip = 1.0f32 / std[c] as f32;
            for i in 0..plane {
                x[c * plane + i] = (img[(2 - c) * plane + i] - mean[c] as f32) * recip;
            }
        }
        want_norm.extend_from_slice(&x);
        let (y, h, wd) = conv(&x, hw[0], hw[1], "img_backbone.conv1", Some("img_backbone.bn1"), 7, 2, 3);
        let y = relu(y);
        let c0 = cfg.camera.backbone.stem_channels;
        let mut x = r::max_pool2d::max_pool2d(&y, [c0, h, wd], [3, 3], [2, 2], [1, 1]);
        let (mut h, mut wd) = ((h + 2 - 3) / 2 + 1, (wd + 2 - 3) / 2 + 1);
        let mut outs = vec![];
        for (i, st) in d.resnet.iter().enumerate() {
            for j in 0..st.blocks {
                let q = format!("img_backbone.layer{}.{j}", i + 1);
                let s = if j == 0 { st.stride } else { 1 };
                let (a, _, _) = conv(&x, h, wd, &format!("{q}.conv1"), Some(&format!("{q}.bn1")), 1, 1, 0);
                let (b, ho, wo) = conv(&relu(a), h, wd, &format!("{q}.conv2"), Some(&format!("{q}.bn2")), 3, s, 1);
                let (c, _, _) = conv(&relu(b), ho, wo, &format!("{q}.conv3"), Some(&format!("{q}.bn3")), 1, 1, 0);
                let id = if j == 0 && st.downsample {
                    conv(&x, h, wd, &format!("{q}.downsample.0"), Some(&format!("{q}.downsample.1")), 1, s, 0).0
                } else {
                    x.clone()
                };
                x = relu(c.iter().zip(&id).map(|(a, b)| a + b).collect());
                (h, wd) = (ho, wo);
            }
            outs.push((x.clone(), h, wd));
        }
        let fc = cfg.camera.fpn_channels;
        let mut lats: Vec<(Vec<f32>, usize, usize)> = cfg
            .camera
            .backbone
            .out_stages
            .iter()
            .enumerate()
            .map(|(k, &s)| {
                let (o, h, wd) = &outs[s];
                conv(o, *h, *wd, &format!("img_neck.lateral_convs.{k}.conv"), None, 1, 1, 0)
            })
            .collect();
        for k in (1..lats.len()).rev() {
            let (src, sh, sw) = lats[k].clone();
            let (dh, dw) = (lats[k - 1].1, lats[k - 1].2);
            let up = r::upsample_nearest::upsample_nearest(&src, [fc, sh, sw], [dh, dw]);
            lats[k - 1].0.iter_mut().zip(&up).for_each(|(a, b)| *a += b);
        }
        let (fpn, _, _) = conv(&lats[0].0, fh, fw, "img_neck.fpn_convs.0.conv", None, 3, 1, 1);
        want_fpn.extend_from_slice(&fpn);
        let v = "img_view_transformer";
        let mut l = lidar[cam * plane..][..plane].to_vec();
        let (mut lh, mut lw) = (hw[0], hw[1]);
        for (n, (k, s, p)) in [(1, 1, 0), (5, 4, 2), (5, 2, 2)].into_iter().enumerate() {
            let key = format!("{v}.lidar_input_net.{}", 3 * n);
            let (y, ho, wo) = conv(&l, lh, lw, &key, Some(&format!("{v}.lidar_input_net.{}", 3 * n + 1)), k, s, p);
            (l, lh, lw) = (relu(y), ho, wo);
        }
        let cat: Vec<f32> = fpn.iter().chain(&l).copied().collect();
        let (a, _, _) = conv(&cat, fh, fw, &format!("{v}.depth_net.0"), Some(&format!("{v}.depth_net.1")), 3, 1, 1);
        let (b, _, _) = conv(&relu(a), fh, fw, &format!("{v}.depth_net.3"), Some(&format!("{v}.depth_net.4")), 3, 1, 1);
        let (out, _, _) = conv(&relu(b), fh, fw, &format!("{v}.depth_net.6"), None, 1, 1, 0);
        want_logits.extend_from_slice(&out[..nd * fh * fw]);
        want_ctx.extend_from_slice(&out[nd * fh * fw..]);
    }
    let want_prob = r::softmax::softmax(&want_logits, [2, nd, fh * fw], 0..nd);
    let check =
        |t: &bevdilation::Tensor, want: &[f32], tol: Tol, what: &str| common::assert_close(gpu, t, want, tol, what);
    check(&branch.normalized, &want_norm, Tol { abs: 0.0, rel: 0.0 }, "img.normalized (same two roundings)");
    // float32 convolutions with folded BNs against float64 loops: 1e-4 of the scale, as the golden.
    check(&branch.fpn, &want_fpn, scaled_tol(&want_fpn, 1e-4, 1e-4), "img.fpn");
    check(&branch.depth_prob, &want_prob, Tol { abs: 1e-5, rel: 1e-4 }, "img.depth_prob");
    check(&branch.context, &want_ctx, scaled_tol(&want_ctx, 1e-4, 1e-4), "img.context");
}
