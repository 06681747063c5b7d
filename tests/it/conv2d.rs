//! conv2d (implicit GEMM on every matmul core, and the direct kernel) against reference::conv2d:
//! the model's geometries (3x3, 1x1, 5x5/4, 7x7/2, strided), dilation, groups, depthwise, 1x1 maps,
//! channel counts that are not multiples of 4, windows, epilogues, bad shapes.
use crate::common;

use bevdilation::ops::conv2d::{tolerance, Conv2d, Conv2dDesc};
use bevdilation::ops::elementwise::Act;
use bevdilation::ops::matmul::{Epilogue, MatmulCore, ResidualAt};
use bevdilation::reference::{conv2d::conv2d, Rng};
use bevdilation::DType;
use bevdilation::Gpu;
use common::{assert_close, gpu, gpu_without_subgroups};

fn check(d: Conv2dDesc, h: usize, w: usize, core: Option<MatmulCore>, seed: u64) {
    let gpu = gpu();
    let mut rng = Rng::new(seed);
    let x = rng.vec(d.cin * h * w, -1.0, 1.0);
    let wt = rng.vec(d.cout * d.cin / d.groups * d.kernel[0] * d.kernel[1], -1.0, 1.0);
    let b = rng.vec(d.cout, -1.0, 1.0);
    let conv = match core {
        Some(c) => Conv2d::new_on(gpu, d, &wt, Some(&b), c).unwrap(),
        None => Conv2d::new(gpu, d, &wt, Some(&b)).unwrap(),
    };
    check_conv(gpu, &conv, &x, &wt, &b, h, w, 0, &format!("({core:?})"));
}

/// Runs `conv` on `x` placed `x_off` elements into its buffer and compares with the reference.
#[allow(clippy::too_many_arguments)]
fn check_conv(
    gpu: &Gpu,
    conv: &Conv2d,
    x: &[f32],
    wt: &[f32],
    b: &[f32],
    h: usize,
    w: usize,
    x_off: usize,
    what: &str,
) {
    let d = conv.desc;
    let (ho, wo) = d.out_size(h, w).unwrap();
    let mut padded = vec![7.0f32; x_off];
    padded.extend(x);
    padded.extend([f32::NAN; 5]);
    let buf = gpu.upload(&padded, &[padded.len()]).unwrap();
    let xt = buf.view(x_off, &[d.cin, h, w]).unwrap();
    let out = gpu.zeros(&[d.cout, ho, wo], DType::F32).unwrap();
    gpu.run(&[&conv.kernel(gpu, &xt, &out, &Epilogue::default()).unwrap()]).unwrap();
    let want = conv2d(&d, x, h, w, wt, Some(b));
    let k = d.cin / d.groups * d.kernel[0] * d.kernel[1];
    assert_close(gpu, &out, &want, tolerance(k), &format!("{d:?} on {h}x{w} at offset {x_off} {what}"));
}

#[test]
fn row3_and_pointwise_paths() {
    // Kernels 3 wide with stride 1 and padding 1 along x run conv2d_row3 on the subgroup core when w % 4 == 0
    // and the input offset is a multiple of 4, else the generic kernel on the same weight layout; 1x1s run
    // as a GEMM. The input buffer has NaNs after the tensor and junk before it: reads outside must not leak.
    let gpu = gpu();
    let sq = Conv2dDesc::square;
    let cases = [
        (sq(19, 21, 3, 1, 1), 13, 12, 0), // odd channels (not a multiple of 8), rows < 64, w % 4 == 0
        (sq(16, 80, 3, 1, 1), 9, 36, 4),  // 2 row tiles, several pixel tiles, offset view
        (sq(16, 80, 3, 1, 1), 9, 36, 3),  // unaligned offset: generic kernel on the row3 layout
        (sq(8, 24, 3, 1, 1), 5, 4, 0),    // w = 4: no neighbour inside the image on either side
        (sq(8, 24, 3, 1, 1), 6, 10, 0),   // w % 4 != 0: generic kernel on the row3 layout
        (sq(5, 70, 3, 1, 1), 1, 4, 0),    // one row
        (Conv2dDesc { stride: [2, 1], ..sq(12, 17, 3, 1, 1) }, 11, 20, 0), // vertical stride
        (Conv2dDesc { kernel: [5, 3], padding: [2, 1], dilation: [2, 1], ..sq(9, 20, 3, 1, 1) }, 12, 8, 0),
        (Conv2dDesc { kernel: [1, 3], padding: [0, 1], ..sq(9, 20, 3, 1, 1) }, 7, 8, 0), // one kernel row
        (Conv2dDesc { groups: 2, ..sq(10, 36, 3, 1, 1) }, 8, 12, 0),                     // groups
        (sq(12, 40, 1, 1, 0), 7, 9, 0), // 1x1 as a GEMM, h*w odd (B read as scalars)
        (sq(16, 40, 1, 1, 0), 6, 8, 4), // 1x1 as a GEMM, B as vec4s, offset view
        (sq(16, 40, 1, 1, 0), 6, 8, 1), // 1x1 as a GEMM, unaligned offset
        (sq(6, 40, 1, 1, 0), 6, 8, 0),  // 1x1 with cin % 4 != 0: implicit GEMM
    ];
    for core in MatmulCore::available(gpu) {
        for (i, &(d, h, w, off)) in cases.iter().enumerate() {
            let mut rng = Rng::new(400 + i as u64);
            let x = rng.vec(d.cin * h * w, -1.0, 1.0);
            let wt = rng.vec(d.cout * d.cin / d.groups * d.kernel[0] * d.kernel[1], -1.0, 1.0);
            let b = rng.vec(d.cout, -1.0, 1.0);
            let conv = Conv2d::new_on(gpu, d, &wt, Some(&b), core).unwrap();
            check_conv(gpu, &conv, &x, &wt, &b, h, w, off, &format!("({core:?})"));
            // A weight laid out for one core run on the other.
            let other = if core == MatmulCore::Subgroup { MatmulCore::Tiled } else { MatmulCore::Subgroup };
            if MatmulCore::available(gpu).contains(&other) {
                check_conv(
                    gpu,
                    &conv.with_core(other),
                    &x,
                    &wt,
                    &b,
                    h,
                    w,
                    off,
                    &format!("({core:?} layout on {other:?})"),
                );
            }
        }
    }
}

#[test]
fn model_geometries_on_every_core() {
    let mut seed = 100;
    for core in MatmulCore::available(gpu()) {
        for (d, h, w) in [
            (Conv2dDesc::square(19, 21, 3, 1, 1), 13, 11), // 3x3, odd channels, odd map
            (Conv2dDesc::square(17, 33, 1, 1, 0), 9, 7),   // 1x1 lateral
            (Conv2dDesc::square(8, 32, 5, 4, 2), 23, 30),  // lidar_input_net 5x5/4
            (Conv2dDesc::square(3, 16, 7, 2, 3), 21, 18),  // ResNet stem 7x7/2
            (Conv2dDesc::square(24, 40, 3, 2, 1), 15, 16), // stride-2 3x3
            (Conv2dDesc::square(5, 70, 3, 1, 1), 1, 1),    // 1x1 map
            (Conv2dDesc::square(6, 18, 1, 2, 0), 9, 9),    // 1x1 stride-2 downsample
            (Conv2dDesc::square(6, 128, 3, 2, 1), 7, 9),   // 128 out channels: the subgroup core's 128-row tile
            (Conv2dDesc::square(6, 256, 3, 2, 1), 9, 8),   // 256 out channels: its 256-row tile
        ] {
            seed += 1;
            check(d, h, w, Some(core), seed);
        }
        let dil =
            Conv2dDesc { dilation: [2, 3], padding: [2, 3], kernel: [3, 3], ..Conv2dDesc::square(7, 20, 3, 1, 1) };
        check(dil, 12, 14, Some(core), 150);
        let rect = Conv2dDesc { kernel: [3, 1], padding: [1, 0], stride: [2, 1], ..Conv2dDesc::square(9, 17, 1, 1, 0) };
        check(rect, 10, 6, Some(core), 151);
        let grouped = Conv2dDesc { groups: 2, ..Conv2dDesc::square(10, 36, 3, 1, 1) };
        check(grouped, 8, 9, Some(core), 152);
    }
}

#[test]
fn portable_fallback_without_subgroups() {
    // Without subgroups every implicit-GEMM convolution (the row3 and 1x1 shapes included) runs the tiled core.
    let gpu = gpu_without_subgroups();
    for (i, (d, h, w)) in [
        (Conv2dDesc::square(19, 21, 3, 1, 1), 7, 12),
        (Conv2dDesc::square(16, 40, 1, 1, 0), 6, 8),
        (Conv2dDesc::square(5, 70, 3, 1, 1), 1, 1),
    ]
    .into_iter()
    .enumerate()
    {
        let mut rng = Rng::new(700 + i as u64);
        let x = rng.vec(d.cin * h * w, -1.0, 1.0);
        let wt = rng.vec(d.cout * d.cin * d.kernel[0] * d.kernel[1], -1.0, 1.0);
        let b = rng.vec(d.cout, -1.0, 1.0);
        let conv = Conv2d::new(gpu, d, &wt, Some(&b)).unwrap();
        check_conv(gpu, &conv, &x, &wt, &b, h, w, 0, "(no subgroups)");
    }
}

/// The path each shape takes (the labels name it): few output channels take the direct kernel only when
/// grouped or with short dot products; the rest the implicit GEMM / row3 kernel.
#[test]
fn few_output_channels_pick_the_direct_kernel_only_when_grouped_or_short() {
    let gpu = gpu();
    let sq = Conv2dDesc::square;
    for (d, hw, direct) in [
        (sq(32, 10, 3, 1, 1), 8, false), // the head's heatmap conv (256 -> 10 in nuScenes)
        (sq(3, 3, 1, 1, 0), 8, true),    // image normalisation: 3 terms
        (Conv2dDesc { groups: 8, ..sq(8, 8, 3, 1, 1) }, 8, true),
    ] {
        let mut rng = Rng::new(77);
        let wt = rng.vec(d.cout * d.cin / d.groups * d.kernel[0] * d.kernel[1], -1.0, 1.0);
        let conv = Conv2d::new(gpu, d, &wt, None).unwrap();
        let x = gpu.zeros(&[d.cin, hw, hw], DType::F32).unwrap();
        let out = gpu.zeros(&[d.cout, hw, hw], DType::F32).unwrap();
        let label = conv.kernel(gpu, &x, &out, &Epilogue::default()).unwrap().label;
        assert_eq!(label.starts_with("conv2d_direct"), direct, "{d:?}: {label}");
    }
    // The heatmap-like shape's values on every core.
    for core in MatmulCore::available(gpu) {
        check(sq(32, 10, 3, 1, 1), 9, 12, Some(core), 321);
    }
}

#[test]
fn depthwise_and_small_groups_use_the_direct_kernel() {
    for (d, h, w) in [
        (Conv2dDesc { groups: 12, ..Conv2dDesc::square(12, 12, 3, 1, 1) }, 11, 13), // depthwise 3x3
        (Conv2dDesc { groups: 3, ..Conv2dDesc::square(6, 9, 3, 2, 1) }, 7, 8),      // 3 outputs per group
        (Conv2dDesc::square(4, 1, 1, 1, 0), 5, 6),                                  // -> 1 channel (a logit head)
        (Conv2dDesc::square(1, 8, 1, 1, 0), 6, 5),                                  // 1 -> 8 (lidar_input_net)
        (Conv2dDesc { groups: 5, ..Conv2dDesc::square(5, 5, 3, 1, 1) }, 1, 1),      // depthwise on a 1x1 map
    ] {
        check(d, h, w, None, 200 + d.cout as u64);
    }
}

#[test]
fn epilogue_residual_into_a_channel_window() {
    // conv -> + residual -> ReLU written into channels 3.. of a concatenation buffer.
    let gpu = gpu();
    let d = Conv2dDesc::square(16, 20, 3, 1, 1);
    let (h, w) = (6, 7);
    let mut rng = Rng::new(300);
    let x = rng.vec(16 * h * w, -1.0, 1.0);
    let wt = rng.vec(20 * 16 * 9, -1.0, 1.0);
    let res = rng.vec(20 * h * w, -1.0, 1.0);
    let conv = Conv2d::new(gpu, d, &wt, None).unwrap();
    let (xt, rt) = (gpu.upload(&x, &[16, h, w]).unwrap(), gpu.upload(&res, &[20, h, w]).unwrap());
    let cat = gpu.zeros(&[23, h, w], DType::F32).unwrap();
    let view = cat.view(3 * h * w, &[20, h, w]).unwrap();
    let epi = Epilogue::act(Act::Relu).with_residual(&rt, ResidualAt::BeforeAct);
    gpu.run(&[&conv.kernel(gpu, &xt, &view, &epi).unwrap()]).unwrap();
    let mut want = vec![0.0; 3 * h * w];
    want.extend(conv2d(&d, &x, h, w, &wt, None).iter().zip(&res).map(|(c, r)| (c + r).max(0.0)));
    assert_close(gpu, &cat, &want, tolerance(16 * 9), "residual + relu into a window");
}

#[test]
fn bad_geometry_is_an_error() {
    let gpu = gpu();
    let d = Conv2dDesc::square(4, 8, 3, 1, 0);
    assert!(Conv2d::new(gpu, d, &[0.0; 10], None).is_err(), "weight size");
    assert!(Conv2d::new(gpu, Conv2dDesc { groups: 3, ..d }, &[0.0; 8 * 4 * 9], None).is_err(), "groups");
    let conv = Conv2d::new(gpu, d, &[0.0; 8 * 4 * 9], None).unwrap();
    let x = gpu.zeros(&[4, 2, 2], DType::F32).unwrap();
    let out = gpu.zeros(&[8, 1, 1], DType::F32).unwrap();
    let e = conv.kernel(gpu, &x, &out, &Epilogue::default()).unwrap_err().to_string();
    assert!(e.contains("smaller than the kernel"), "{e}");
    let x = gpu.zeros(&[5, 4, 4], DType::F32).unwrap();
    assert!(conv.kernel(gpu, &x, &out, &Epilogue::default()).is_err(), "channels");
}

#[test]
fn conv_transpose_kernel_equals_stride() {
    use bevdilation::ops::conv_transpose2d::ConvTranspose2d;
    use bevdilation::reference::conv_transpose2d::conv_transpose2d;
    let gpu = gpu();
    let mut seed = 400;
    for core in MatmulCore::available(gpu) {
        // The decoders' x2 and x4 upsampling, odd sizes, a 1x1 map, a channel count not a multiple of 4,
        // 128 and 256 product rows (cout * s * s: the subgroup core's tall tiles), maps whose h * w is a
        // multiple of 4 (x read as vec4s) and ones whose is not.
        for (cin, cout, s, h, w) in [
            (16, 8, 2, 5, 7),
            (10, 6, 4, 3, 3),
            (7, 5, 2, 1, 1),
            (33, 70, 1, 4, 5),
            (8, 32, 2, 3, 3),
            (8, 64, 2, 3, 3),
            (12, 32, 2, 4, 6),
        ] {
            seed += 1;
            let mut rng = Rng::new(seed);
            let x = rng.vec(cin * h * w, -1.0, 1.0);
            let wt = rng.vec(cin * cout * s * s, -1.0, 1.0);
            let b = rng.vec(cout, -1.0, 1.0);
            let res = rng.vec(cout * h * s * w * s, -1.0, 1.0);
            let de = ConvTranspose2d::new(gpu, cin, cout, s, &wt, Some(&b)).unwrap().with_core(core);
            let (xt, rt) = (gpu.upload(&x, &[cin, h, w]).unwrap(), gpu.upload(&res, &[res.len()]).unwrap());
            let out = gpu.zeros(&[cout, h * s, w * s], DType::F32).unwrap();
            // The DED decoder: ReLU(BN(deconv(x))) + skip.
            let epi = Epilogue::act(Act::Relu).with_residual(&rt, ResidualAt::AfterAct);
            gpu.run(&[&de.kernel(gpu, &xt, &out, &epi).unwrap()]).unwrap();
            let want: Vec<f32> = conv_transpose2d(&x, cin, h, w, &wt, cout, s, Some(&b))
                .iter()
                .zip(&res)
                .map(|(v, r)| v.max(0.0) + r)
                .collect();
            assert_close(gpu, &out, &want, tolerance(cin), &format!("{core:?} deconv {cin}->{cout} s{s} {h}x{w}"));
        }
    }
    assert!(ConvTranspose2d::new(gpu, 2, 2, 2, &[0.0; 7], None).is_err());
}

/// A map of 2^22 pixels and more: the operand's index division switches from the float form (exact
/// below 2^22) to integer division (`EXACT_DIV`); and an input at an element offset that is not a
/// multiple of 4 (x read element by element).
#[test]
fn conv_transpose_large_maps_and_unaligned_inputs() {
    use bevdilation::ops::conv_transpose2d::ConvTranspose2d;
    use bevdilation::reference::conv_transpose2d::conv_transpose2d;
    let gpu = gpu();
    for core in MatmulCore::available(gpu) {
        for (cin, cout, s, h, w, off) in [(2, 1, 1, 2048, 2049, 0), (6, 8, 2, 4, 8, 3)] {
            let mut rng = Rng::new(h as u64 + off as u64);
            let x = rng.vec(cin * h * w, -1.0, 1.0);
            let wt = rng.vec(cin * cout * s * s, -1.0, 1.0);
            let mut padded = vec![9.0; off];
            padded.extend(&x);
            let buf = gpu.upload(&padded, &[padded.len()]).unwrap();
            let xt = buf.view(off, &[cin, h, w]).unwrap();
            let de = ConvTranspose2d::new(gpu, cin, cout, s, &wt, None).unwrap().with_core(core);
            let out = gpu.zeros(&[cout, h * s, w * s], DType::F32).unwrap();
            gpu.run(&[&de.kernel(gpu, &xt, &out, &Epilogue::default()).unwrap()]).unwrap();
            let want = conv_transpose2d(&x, cin, h, w, &wt, cout, s, None);
            assert_close(gpu, &out, &want, tolerance(cin), &format!("{core:?} deconv {h}x{w} at offset {off}"));
        }
    }
}
