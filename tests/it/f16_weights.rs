//! f16 weight storage (`ops::matmul::WeightStorage::F16`): the host converter's edge cases against
//! hand-computed bit patterns, the GPU reading back exactly what the host packed (subnormals, inf, NaN),
//! and every matrix-product operator (gemm with either operand f16, Linear, conv2d on each of its paths,
//! conv_transpose2d, sparse conv) on every matmul core against its CPU reference fed the f16-rounded
//! weights, at the f32 mode's tolerances: the rounding is then in the reference too, and the arithmetic
//! is f32 in both modes.
use crate::common;
use crate::golden;

use bevdilation::ops::batch_norm::BatchNorm;
use bevdilation::ops::conv2d::{tolerance as conv_tolerance, Conv2d, Conv2dDesc};
use bevdilation::ops::conv_transpose2d::ConvTranspose2d;
use bevdilation::ops::elementwise::Act;
use bevdilation::ops::gemm::{gemm, tolerance, GemmDesc, Linear};
use bevdilation::ops::matmul::{to_f16, Epilogue, MatmulCore, WeightStorage};
use bevdilation::ops::sparse_conv::{NeighbourMap, SparseConv3d, SparseConvDesc};
use bevdilation::ops::Count;
use bevdilation::reference::{conv2d::conv2d, conv_transpose2d::conv_transpose2d, gemm::matmul, sparse_conv, Rng};
use bevdilation::{DType, Gpu};
use common::{assert_close, gpu, gpu_without_subgroups};

const F16: WeightStorage = WeightStorage::F16;

/// (input, the IEEE binary16 bits it rounds to, why), computed by hand.
const EDGES: &[(f32, u16, &str)] = &[
    (0.0, 0x0000, "+0"),
    (-0.0, 0x8000, "-0 keeps its sign"),
    (1.0, 0x3c00, "1"),
    (-2.0, 0xc000, "-2"),
    (0.1, 0x2e66, "0.1 (0x2e66.6 rounds down)"),
    (65504.0, 0x7bff, "the largest half"),
    (65519.0, 0x7bff, "below 65520 rounds down to the largest half"),
    (65520.0, 0x7c00, "65520 = 65504 + half an ulp: the tie goes to even, i.e. inf"),
    (1.0e6, 0x7c00, "overflow -> +inf"),
    (-1.0e6, 0xfc00, "overflow -> -inf"),
    (f32::INFINITY, 0x7c00, "+inf"),
    (f32::NEG_INFINITY, 0xfc00, "-inf"),
    (6.103_515_6e-5, 0x0400, "2^-14, the smallest normal"),
    (6.097_555e-5, 0x03ff, "1023 x 2^-24, the largest subnormal"),
    (5.960_464_5e-8, 0x0001, "2^-24, the smallest subnormal"),
    (2.980_232_2e-8, 0x0000, "2^-25: the tie between 0 and 2^-24 goes to even, 0"),
    (4.470_348_4e-8, 0x0001, "1.5 x 2^-25 rounds up to 2^-24"),
    (8.940_697e-8, 0x0002, "3 x 2^-25: the tie between 1 and 2 x 2^-24 goes to even, 2"),
    (-1.788_139_3e-7, 0x8003, "-3 x 2^-24, a negative subnormal"),
    (1.0e-9, 0x0000, "underflow -> +0"),
    (-1.0e-9, 0x8000, "underflow -> -0"),
    (1.000_488_3, 0x3c00, "1 + 2^-11: the tie goes to even, 1"),
    (1.001_464_8, 0x3c02, "1 + 3 x 2^-11: the tie goes to even, 1 + 2^-9"),
    (1.000_489_2, 0x3c01, "just above the 1 + 2^-11 tie rounds up"),
    (1.999_511_7, 0x4000, "2 - 2^-11: the tie goes to even, carrying into the exponent"),
];

#[test]
fn converter_edge_cases() {
    for &(v, bits, why) in EDGES {
        let got = to_f16(&[v])[0].to_bits();
        assert_eq!(got, bits, "{v:e} ({why}): got {got:#06x}, want {bits:#06x}");
        let back = F16.rounded(&[v])[0];
        assert_eq!(back.to_bits(), half::f16::from_bits(bits).to_f32().to_bits(), "{why}: rounded()");
    }
    for nan in [f32::NAN, -f32::NAN, f32::from_bits(0x7f80_0001), f32::from_bits(0xffc0_1234)] {
        let h = to_f16(&[nan])[0];
        assert!(h.is_nan(), "{:#010x} must stay NaN, got {:#06x}", nan.to_bits(), h.to_bits());
        assert!(F16.rounded(&[nan])[0].is_nan());
    }
    assert_eq!(WeightStorage::F32.rounded(&[0.1, -3.7]), vec![0.1, -3.7], "f32 storage keeps the values");
    // Relative error at most 2^-11 (half an ulp) over the normal range, and round to nearest: no half
    // lies closer (its neighbours are a whole ulp away, so |v - r| <= ulp / 2).
    let mut rng = Rng::new(5);
    for _ in 0..20_000 {
        let v = rng.uniform(-14.0, 15.9).exp2() * if rng.uniform(0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
        let r = F16.rounded(&[v])[0];
        assert!(((r - v) / v).abs() <= 2f32.powi(-11), "{v:e} -> {r:e}");
        let h = half::f16::from_f32(r);
        for nb in [half::f16::from_bits(h.to_bits() + 1), half::f16::from_bits(h.to_bits() - 1)] {
            assert!((nb.to_f32() - v).abs() >= (r - v).abs(), "{v:e}: {} is closer than {r:e}", nb.to_f32());
        }
    }
}

/// The GPU's value of every packed half (read by gemm against a 1x1 identity): bit for bit the host's,
/// save NaN payloads and the sign of zero (0 + -0 = +0 in the accumulator).
#[test]
fn gpu_reads_the_packed_halves() {
    let gpu = gpu();
    let mut values: Vec<f32> = EDGES.iter().map(|e| e.0).collect();
    values.push(f32::NAN);
    let want = F16.rounded(&values);
    let same = |got: &[f32], what: &str| {
        for (i, (&g, &w)) in got.iter().zip(&want).enumerate() {
            let ok = (g.is_nan() && w.is_nan()) || g == w;
            assert!(ok, "{what}: element {i} ({:e}) read as {g:e}, packed as {w:e}", values[i]);
        }
    };
    let one = gpu.upload(&[1.0f32], &[1, 1]).unwrap();
    for core in MatmulCore::available(gpu) {
        for n in [values.len(), 24] {
            // B f16 [1, n] (n = 24: read as vec4s; odd n: one value at a time).
            // The packed halves as is: WeightStorage::upload refuses values that overflow to inf.
            let b = gpu.upload(&to_f16(&values[..n]), &[1, n]).unwrap();
            let out = gpu.zeros(&[1, n], DType::F32).unwrap();
            let desc = GemmDesc { core: Some(core), ..Default::default() };
            gpu.run(&[&gemm(gpu, &one, &b, &out, &desc, &Epilogue::default()).unwrap()]).unwrap();
            let got: Vec<f32> = gpu.download(&out).unwrap();
            same(&got, &format!("B [1, {n}] on {core:?}"));
            // A f16 [n, 1].
            let a = gpu.upload(&to_f16(&values[..n]), &[n, 1]).unwrap();
            let out = gpu.zeros(&[n, 1], DType::F32).unwrap();
            gpu.run(&[&gemm(gpu, &a, &one, &out, &desc, &Epilogue::default()).unwrap()]).unwrap();
            let got: Vec<f32> = gpu.download(&out).unwrap();
            same(&got, &format!("A [{n}, 1] on {core:?}"));
        }
    }
}

/// gemm with `a` and/or `b` f16, against the reference on the rounded values.
#[allow(clippy::too_many_arguments)]
fn check_gemm(
    gpu: &Gpu,
    core: MatmulCore,
    m: usize,
    n: usize,
    k: usize,
    ta: bool,
    tb: bool,
    sa: WeightStorage,
    seed: u64,
) {
    let mut rng = Rng::new(seed);
    let a = rng.vec(m * k, -1.0, 1.0);
    let b = rng.vec(k * n, -1.0, 1.0);
    let ashape = if ta { [k, m] } else { [m, k] };
    let bshape = if tb { [n, k] } else { [k, n] };
    let (at, bt) = (sa.upload(gpu, &a, &ashape).unwrap(), F16.upload(gpu, &b, &bshape).unwrap());
    let out = gpu.zeros(&[m, n], DType::F32).unwrap();
    let desc = GemmDesc { trans_a: ta, trans_b: tb, core: Some(core), ..Default::default() };
    gpu.run(&[&gemm(gpu, &at, &bt, &out, &desc, &Epilogue::default()).unwrap()]).unwrap();
    let want = matmul(&sa.rounded(&a), &F16.rounded(&b), m, n, k, ta, tb);
    assert_close(gpu, &out, &want, tolerance(k), &format!("{core:?} {m}x{n}x{k} ta={ta} tb={tb} a {sa:?}, b f16"));
}

#[test]
fn gemm_with_f16_operands_on_every_core() {
    for gpu in [gpu(), gpu_without_subgroups()] {
        let mut seed = 0;
        for core in MatmulCore::available(gpu) {
            // n % 4 == 0 reads B as vec4s, odd n one value at a time; k % 4 == 0 reads A as vec4s; transposes
            // read strided; m = 300 takes the tall subgroup tiles.
            for &(m, n, k) in &[(1, 5, 3), (63, 65, 9), (64, 64, 64), (65, 20, 130), (300, 12, 40)] {
                for (ta, tb) in [(false, false), (true, false), (false, true)] {
                    for sa in [WeightStorage::F32, F16] {
                        seed += 1;
                        check_gemm(gpu, core, m, n, k, ta, tb, sa, seed);
                    }
                }
            }
        }
    }
}

#[test]
fn linear_f16_with_bias_and_act() {
    let gpu = gpu();
    let (l, inp, out_f) = (70, 36, 27);
    let mut rng = Rng::new(40);
    let x = rng.vec(l * inp, -1.0, 1.0);
    let w = rng.vec(out_f * inp, -1.0, 1.0);
    let b = rng.vec(out_f, -1.0, 1.0);
    let lin = Linear::new_stored(gpu, &w, Some(&b), out_f, inp, F16).unwrap();
    let xt = gpu.upload(&x, &[l, inp]).unwrap();
    let out = gpu.zeros(&[l, out_f], DType::F32).unwrap();
    gpu.run(&[&lin.kernel(gpu, &xt, &out, &Epilogue::act(Act::Relu)).unwrap()]).unwrap();
    // The bias stays f32: the reference takes it unrounded.
    let want: Vec<f32> = matmul(&x, &F16.rounded(&w), l, out_f, inp, false, true)
        .iter()
        .enumerate()
        .map(|(i, v)| (v + b[i % out_f]).max(0.0))
        .collect();
    assert_close(gpu, &out, &want, tolerance(inp), "linear f16 70x36->27 bias+relu");
}

#[test]
fn conv2d_f16_on_every_path() {
    let gpu = gpu();
    let sq = Conv2dDesc::square;
    // (desc, h, w): row3 (w % 4 == 0 on the subgroup core), the generic implicit GEMM on the row3 layout
    // (w % 4 != 0), the im2col layout (kernel 5, stride 2), a 1x1 as a GEMM (f16 A), a 1x1 with cin % 4 != 0,
    // groups, and depthwise (the direct kernel).
    let cases = [
        (sq(19, 21, 3, 1, 1), 13, 12),
        (sq(8, 70, 3, 1, 1), 6, 10),
        (sq(9, 20, 5, 2, 2), 11, 13),
        (sq(16, 40, 1, 1, 0), 6, 8),
        (sq(6, 40, 1, 1, 0), 5, 7),
        (Conv2dDesc { groups: 2, ..sq(10, 36, 3, 1, 1) }, 8, 12),
        (Conv2dDesc { groups: 12, ..sq(12, 12, 3, 1, 1) }, 9, 11),
    ];
    for core in MatmulCore::available(gpu) {
        for (i, &(d, h, w)) in cases.iter().enumerate() {
            let mut rng = Rng::new(500 + i as u64);
            let x = rng.vec(d.cin * h * w, -1.0, 1.0);
            let wt = rng.vec(d.cout * d.cin / d.groups * d.kernel[0] * d.kernel[1], -1.0, 1.0);
            let b = rng.vec(d.cout, -1.0, 1.0);
            let conv = Conv2d::new_stored(gpu, d, &wt, Some(&b), core, F16).unwrap();
            let xt = gpu.upload(&x, &[d.cin, h, w]).unwrap();
            let (ho, wo) = d.out_size(h, w).unwrap();
            let out = gpu.zeros(&[d.cout, ho, wo], DType::F32).unwrap();
            gpu.run(&[&conv.kernel(gpu, &xt, &out, &Epilogue::default()).unwrap()]).unwrap();
            let want = conv2d(&d, &x, h, w, &F16.rounded(&wt), Some(&b));
            let k = d.cin / d.groups * d.kernel[0] * d.kernel[1];
            assert_close(gpu, &out, &want, conv_tolerance(k), &format!("f16 {d:?} on {h}x{w} ({core:?})"));
        }
    }
    // Only weights may be f16: an f16 input is refused, not misread.
    let d = sq(8, 16, 3, 1, 1);
    let conv = Conv2d::new_stored(gpu, d, &vec![0.5; 16 * 8 * 9], None, MatmulCore::for_gpu(gpu), F16).unwrap();
    let x16 = F16.upload(gpu, &[1.0; 8 * 4 * 4], &[8, 4, 4]).unwrap();
    let out = gpu.zeros(&[16, 4, 4], DType::F32).unwrap();
    let Err(e) = conv.kernel(gpu, &x16, &out, &Epilogue::default()) else { panic!("an f16 input is refused") };
    assert!(e.to_string().contains("f32"), "{e}");
    let deconv = ConvTranspose2d::new_stored(gpu, 8, 4, 2, &[0.5; 8 * 4 * 4], None, F16).unwrap();
    let out = gpu.zeros(&[4, 8, 8], DType::F32).unwrap();
    assert!(deconv.kernel(gpu, &x16, &out, &Epilogue::default()).is_err(), "deconv: an f16 input is refused");
}

#[test]
fn conv_transpose2d_f16_on_every_core() {
    let gpu = gpu();
    for core in MatmulCore::available(gpu) {
        for &(cin, cout, s, h, w) in &[(64, 32, 2, 11, 10), (13, 5, 3, 4, 7)] {
            let mut rng = Rng::new(60 + cin as u64);
            let x = rng.vec(cin * h * w, -1.0, 1.0);
            let wt = rng.vec(cin * cout * s * s, -1.0, 1.0);
            let b = rng.vec(cout, -1.0, 1.0);
            let deconv = ConvTranspose2d::new_stored(gpu, cin, cout, s, &wt, Some(&b), F16).unwrap().with_core(core);
            let xt = gpu.upload(&x, &[cin, h, w]).unwrap();
            let out = gpu.zeros(&[cout, h * s, w * s], DType::F32).unwrap();
            gpu.run(&[&deconv.kernel(gpu, &xt, &out, &Epilogue::default()).unwrap()]).unwrap();
            let want = conv_transpose2d(&x, cin, h, w, &F16.rounded(&wt), cout, s, Some(&b));
            assert_close(gpu, &out, &want, tolerance(cin), &format!("f16 deconv {cin}->{cout} s{s} ({core:?})"));
        }
    }
}

#[test]
fn sparse_conv_f16_subm_and_strided() {
    let gpu = gpu();
    let mut rng = Rng::new(70);
    let shape = [9, 17, 13];
    let sites = sparse_conv::random_sites(&mut rng, shape, 400);
    let flat: Vec<i32> = sites.iter().flatten().copied().collect();
    let ct = gpu.upload(&flat, &[sites.len(), 4]).unwrap();
    let n = gpu.upload(&[sites.len() as u32], &[1]).unwrap();
    let cases = [
        (SparseConvDesc::subm(3), 8, 12, false),
        (SparseConvDesc::subm(3), 5, 7, true), // the scalar A path, with a BatchNorm folded in
        (SparseConvDesc::strided([3; 3], [2; 3], [1; 3]), 12, 70, true),
    ];
    for core in MatmulCore::available(gpu) {
        for (i, &(desc, cin, cout, with_bn)) in cases.iter().enumerate() {
            let map = NeighbourMap::new(gpu, desc, &ct, Count::Device(&n), shape, None).unwrap();
            let mut rng = Rng::new(80 + i as u64);
            let x = rng.vec(sites.len() * cin, -1.0, 1.0);
            let w = rng.vec(cout * desc.kvol() * cin, -1.0, 1.0);
            let bias = rng.vec(cout, -1.0, 1.0);
            let bn = with_bn.then(|| {
                let c = cout;
                BatchNorm::new(
                    rng.vec(c, 0.5, 1.5),
                    rng.vec(c, -0.5, 0.5),
                    rng.vec(c, -0.5, 0.5),
                    rng.vec(c, 0.5, 2.0),
                    1e-3,
                )
                .unwrap()
            });
            // The layer stores f16(w * bn scale): the reference takes that weight and the folded f32 bias.
            let (mut w_folded, mut b_folded) = (w.clone(), bias.clone());
            if let Some(bn) = &bn {
                b_folded = bn.fold_into(&mut w_folded, Some(&bias)).unwrap();
            }
            let outs = match desc.subm {
                true => sites.clone(),
                false => sparse_conv::out_sites(&sites, shape, desc.kernel, desc.stride, desc.padding),
            };
            let want = sparse_conv::conv(
                &sites,
                &x,
                cin,
                &outs,
                cout,
                &F16.rounded(&w_folded),
                Some(&b_folded),
                &desc.kernel,
                &desc.stride,
                &desc.padding,
            );
            for skip in [true, false] {
                let conv = SparseConv3d::new_stored(gpu, desc, cin, cout, &w, Some(&bias), bn.as_ref(), F16)
                    .unwrap()
                    .with_core(core)
                    .with_tap_skipping(skip);
                let xt = gpu.upload(&x, &[sites.len(), cin]).unwrap();
                let out = gpu.zeros(&[map.cap_out(), cout], DType::F32).unwrap();
                let passes = conv.kernels(gpu, &map, &xt, &out, &Epilogue::default()).unwrap();
                let mut ks = map.kernels();
                ks.extend(passes.kernels());
                gpu.run(&ks).unwrap();
                // The sparse conv tests' bound (GEMM-style 3e-7 k, times the largest folded BN scale 2.2).
                let k = desc.kvol() * cin;
                let tol = bevdilation::reference::Tol { abs: 2e-6 + 7e-7 * k as f32, rel: 1e-5 };
                let got = out.view(0, &[outs.len(), cout]).unwrap();
                assert_close(
                    gpu,
                    &got,
                    &want,
                    tol,
                    &format!("f16 sparse {desc:?} {cin}->{cout} skip={skip} ({core:?})"),
                );
            }
        }
    }
}

mod golden_case {
    //! The golden tiny case with f16 weights: per output, the error against the f32 run and against the
    //! golden PyTorch dump (relative to the tensor's scale, max |want|).
    use std::path::PathBuf;

    use super::common::shared_gpu;
    use super::golden::Golden;
    use bevdilation::model::camera::CameraRig;
    use bevdilation::model::detector::{Detector, DetectorOptions, WarpedFrame};
    use bevdilation::model::{Config, Weights};

    /// The outputs compared: dense maps, the encoder's BEV features (sorted by site), every proposal and
    /// the final detections, by name.
    fn outputs(d: &Detector, g: &Golden) -> Vec<(String, Vec<f32>)> {
        let (points, ps) = g.f32("inputs/points");
        let (images, is) = g.f32("inputs/images");
        let frame = WarpedFrame { points: &points, images: &images, image_shape: is.try_into().unwrap() };
        assert!(ps[0] + 100 <= d.max_points());
        let det = d.detect_warped(&frame).unwrap();
        let mut v = Vec::new();
        for name in ["img.bev", "svdb.bev", "sbdb.out", "head.dense_heatmap"] {
            v.push((name.to_string(), d.intermediate(name).unwrap().0));
        }
        let (coords, _) = d.intermediate("lidar.encoder_bev_coords").unwrap();
        let (feats, fs) = d.intermediate("lidar.encoder_bev_features").unwrap();
        v.push(("lidar.encoder_bev_features".into(), sorted_rows(&coords, &feats, fs[1])));
        let (all, _) = d.proposals().unwrap();
        v.push(("head.boxes".into(), all.boxes.concat()));
        v.push(("head.scores".into(), all.scores));
        v.push(("head.labels".into(), all.labels.iter().map(|&l| l as f32).collect()));
        v.push(("final.boxes".into(), det.boxes.concat()));
        v.push(("final.scores".into(), det.scores));
        v.push(("final.labels".into(), det.labels.iter().map(|&l| l as f32).collect()));
        v
    }

    /// Feature rows ordered by their site `(b, z, y, x)` (the golden file's order).
    fn sorted_rows(coords: &[f32], feats: &[f32], c: usize) -> Vec<f32> {
        let key = |i: usize| -> Vec<i64> { coords[4 * i..4 * i + 4].iter().map(|&v| v as i64).collect() };
        let mut order: Vec<usize> = (0..feats.len() / c).collect();
        order.sort_by_key(|&i| key(i));
        order.iter().flat_map(|&i| feats[c * i..c * i + c].to_vec()).collect()
    }

    /// `(max |got - want|, that over max |want|)`; `None` when the lengths differ.
    fn error(got: &[f32], want: &[f32]) -> Option<(f32, f32)> {
        if got.len() != want.len() {
            return None;
        }
        let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let e = got.iter().zip(want).fold(0.0f32, |m, (g, w)| m.max((g - w).abs()));
        Some((e, e / scale.max(f32::MIN_POSITIVE)))
    }

    /// Each golden final detection matched to `got`'s nearest detection of the same label: `(the largest
    /// centre distance, the largest score difference)`; `None` when a label has no detection.
    fn matched(got: &[f32], got_labels: &[f32], got_scores: &[f32], g: &Golden) -> Option<(f32, f32)> {
        let (boxes, bs) = g.f32("expected/final.boxes");
        let (labels, scores) = (g.i32("expected/final.labels").0, g.f32("expected/final.scores").0);
        let (bw, gw) = (bs[1], got.len() / got_labels.len().max(1));
        let (mut dist, mut dscore) = (0.0f32, 0.0f32);
        for (i, &l) in labels.iter().enumerate() {
            let (d, j) = (0..got_labels.len())
                .filter(|&j| got_labels[j] == l as f32)
                .map(|j| ((got[j * gw] - boxes[i * bw]).hypot(got[j * gw + 1] - boxes[i * bw + 1]), j))
                .min_by(|a, b| a.0.total_cmp(&b.0))?;
            dist = dist.max(d);
            dscore = dscore.max((got_scores[j] - scores[i]).abs());
        }
        Some((dist, dscore))
    }

    // Tolerance: the f32 run's deviation from the golden dump, e32 (relative to the tensor's scale), is the
    // graph's amplification of per-operation relative rounding (f32: unit roundoff 2^-24, every product and
    // sum, in both implementations). Storing the weights as f16 adds one relative rounding of at most 2^-11
    // per weight, so the same amplification gives e16 <= 2^13 e32 (plus 2^-11, one f16 rounding, for a
    // tensor the f32 run matches exactly). Proposals and detections are compared as sets, and reported, not
    // asserted: the case's margins (1e-5 between proposal scores at the top-P cut, 1% relative between
    // ranks) are for f32, and f16 weights move scores by ~1e-3, so ranks and the cut may change.
    #[test]
    fn golden_tiny_with_f16_weights() {
        let g = Golden::open();
        let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
        let cfg = Config::load(root.join("configs/bevdilation-tiny.json")).unwrap();
        let w = Weights::load_prefixed(&g.path, &cfg, "weights/").unwrap();
        let rig = CameraRig::new(&g.cameras(), None).unwrap();
        let n = g.f32("inputs/points").1[0] + 100;
        let build = |weights_f16: bool| {
            let options = DetectorOptions { weights_f16, ..DetectorOptions::DEBUG.with_max_points(n) };
            Detector::with_rig(shared_gpu().clone(), cfg.clone(), &w, rig.clone(), options).unwrap()
        };
        let f32_run = outputs(&build(false), &g);
        let f16_run = outputs(&build(true), &g);
        let fmt = |e: Option<(f32, f32)>| e.map_or("lengths differ".to_string(), |(a, r)| format!("{a:.2e} / {r:.2e}"));
        eprintln!("{:<28} {:>22} {:>22} {:>22}", "max |err| / scaled", "f16 vs f32", "f16 vs golden", "f32 vs golden");
        let mut failures = Vec::new();
        for ((name, h), (_, f)) in f16_run.iter().zip(&f32_run) {
            let golden: Vec<f32> = match name.ends_with("labels") {
                true => g.i32(&format!("expected/{name}")).0.iter().map(|&l| l as f32).collect(),
                false => g.f32(&format!("expected/{name}")).0,
            };
            let (e16, e32) = (error(h, &golden), error(f, &golden));
            eprintln!("{name:<28} {:>22} {:>22} {:>22}", fmt(error(h, f)), fmt(e16), fmt(e32));
            if name.starts_with("head.") || name.starts_with("final.") {
                continue;
            }
            match (e16, e32) {
                (Some((_, r16)), Some((_, r32))) if r16 <= 2f32.powi(13) * r32 + 2f32.powi(-11) => {}
                _ => failures.push(format!("{name}: f16 {} vs f32 {} (bound 2^13 f32 + 2^-11)", fmt(e16), fmt(e32))),
            }
        }
        // Detections as sets: the same count, each golden one matched by label to its nearest, centre and
        // score within the same 2^13 x f32 bound (plus one f16 rounding of the value: 2^-11 x the 12.8 m
        // range, 2^-11).
        let get = |run: &[(String, Vec<f32>)], name: &str| run.iter().find(|(n, _)| n == name).unwrap().1.clone();
        let sets = [&f16_run, &f32_run].map(|run| {
            let (boxes, labels, scores) = (get(run, "final.boxes"), get(run, "final.labels"), get(run, "final.scores"));
            (labels.len(), matched(&boxes, &labels, &scores, &g))
        });
        let want_n = g.i32("expected/final.labels").0.len();
        eprintln!(
            "final detections (count, matched golden: max centre distance m, max score difference): \
             f16 {:?}, f32 {:?}, golden {want_n}",
            sets[0], sets[1]
        );
        match sets {
            [(n16, Some((d16, s16))), (n32, Some((d32, s32)))]
                if n16 == want_n
                    && n32 == want_n
                    && d16 <= 2f32.powi(13) * d32 + 12.8 * 2f32.powi(-11)
                    && s16 <= 2f32.powi(13) * s32 + 2f32.powi(-11) => {}
            _ => failures.push(format!("final detections as sets: f16 {:?}, f32 {:?}", sets[0], sets[1])),
        }
        assert!(failures.is_empty(), "{}", failures.join("\n"));
    }
}
