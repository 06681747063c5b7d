//! gemm.wgsl on both matmul cores against reference::gemm: odd sizes around the 64x64 tile, transposes,
//! groups, every epilogue, windows, a grid past 65535 workgroups, the portable path without subgroups.
use crate::common;

use bevdilation::ops::elementwise::Act;
use bevdilation::ops::gemm::{gemm, tolerance, ChannelAxis, GemmDesc, Linear};
use bevdilation::ops::matmul::{Epilogue, MatmulCore, ResidualAt};
use bevdilation::reference::{elementwise::activate, gemm::matmul, Rng};
use bevdilation::{DType, Gpu};
use common::{assert_close, gpu, gpu_without_subgroups};

fn cores(gpu: &Gpu) -> Vec<MatmulCore> {
    MatmulCore::available(gpu)
}

#[allow(clippy::too_many_arguments)]
fn check_product(gpu: &Gpu, core: MatmulCore, g: usize, m: usize, n: usize, k: usize, ta: bool, tb: bool, seed: u64) {
    let mut rng = Rng::new(seed);
    let a = rng.vec(g * m * k, -1.0, 1.0);
    let b = rng.vec(g * k * n, -1.0, 1.0);
    let ashape = if ta { [g, k, m] } else { [g, m, k] };
    let bshape = if tb { [g, n, k] } else { [g, k, n] };
    let (at, bt) = (gpu.upload(&a, &ashape).unwrap(), gpu.upload(&b, &bshape).unwrap());
    let out = gpu.zeros(&[g, m, n], DType::F32).unwrap();
    let desc = GemmDesc { trans_a: ta, trans_b: tb, core: Some(core), ..Default::default() };
    gpu.run(&[&gemm(gpu, &at, &bt, &out, &desc, &Epilogue::default()).unwrap()]).unwrap();
    let mut want = Vec::new();
    for i in 0..g {
        want.extend(matmul(&a[i * m * k..][..m * k], &b[i * k * n..][..k * n], m, n, k, ta, tb));
    }
    assert_close(gpu, &out, &want, tolerance(k), &format!("{core:?} g{g} {m}x{n}x{k} ta={ta} tb={tb}"));
}

#[test]
fn products_of_odd_sizes_on_every_core() {
    let gpu = gpu();
    let mut seed = 0;
    for core in cores(gpu) {
        for &(m, n, k) in &[(1, 1, 1), (1, 5, 3), (3, 1, 7), (63, 65, 9), (64, 64, 64), (65, 63, 130), (130, 7, 257)] {
            for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
                seed += 1;
                check_product(gpu, core, 1, m, n, k, ta, tb, seed);
            }
        }
        check_product(gpu, core, 3, 17, 70, 33, false, false, 99);
    }
}

#[test]
fn tall_subgroup_tile() {
    // The subgroup core's 128-row tile runs for m a multiple of 128 or m >= 512, its 256-row tile for m a
    // multiple of 256 or m >= 1024 (see MatmulShaders::for_rows): exact tiles, a partial last tile, k not a
    // multiple of 4 or 32 (A read as vec4s where k is a multiple of 4), transposes (A then read as scalars), groups.
    let gpu = gpu();
    for core in cores(gpu) {
        let mut seed = 600;
        for &(m, n, k) in
            &[(128, 64, 64), (128, 65, 33), (600, 20, 37), (256, 9, 130), (256, 64, 72), (512, 65, 70), (1030, 7, 41)]
        {
            for (ta, tb) in [(false, false), (true, false), (false, true)] {
                seed += 1;
                check_product(gpu, core, 1, m, n, k, ta, tb, seed);
            }
        }
        check_product(gpu, core, 2, 256, 12, 14, false, false, 650);
        check_product(gpu, core, 2, 128, 12, 14, false, false, 651);
    }
}

#[test]
fn portable_core_without_subgroups() {
    let gpu = gpu_without_subgroups();
    assert_eq!(MatmulCore::available(gpu), vec![MatmulCore::Tiled]);
    assert_eq!(MatmulCore::for_gpu(gpu), MatmulCore::Tiled);
    check_product(gpu, MatmulCore::Tiled, 1, 100, 90, 70, false, true, 5);
}

#[test]
fn epilogues_bias_residual_activation_post() {
    let gpu = gpu();
    let (m, n, k) = (70, 45, 50);
    let mut rng = Rng::new(21);
    let a = rng.vec(m * k, -1.0, 1.0);
    let b = rng.vec(k * n, -1.0, 1.0);
    let res = rng.vec(m * n, -1.0, 1.0);
    let (at, bt, rt) =
        (gpu.upload(&a, &[m, k]).unwrap(), gpu.upload(&b, &[k, n]).unwrap(), gpu.upload(&res, &[m, n]).unwrap());
    let prod = matmul(&a, &b, m, n, k, false, false);
    for core in cores(gpu) {
        for axis in [ChannelAxis::Rows, ChannelAxis::Cols] {
            let c = if axis == ChannelAxis::Rows { m } else { n };
            let bias = rng.vec(c, -1.0, 1.0);
            let scale = rng.vec(c, 0.5, 2.0);
            let shift = rng.vec(c, -1.0, 1.0);
            let (biast, st, sht) = (
                gpu.upload(&bias, &[c]).unwrap(),
                gpu.upload(&scale, &[c]).unwrap(),
                gpu.upload(&shift, &[c]).unwrap(),
            );
            for (act, at_) in [
                (Act::Relu, ResidualAt::BeforeAct),
                (Act::Gelu, ResidualAt::AfterAct),
                (Act::Silu, ResidualAt::BeforeAct),
            ] {
                let epi = Epilogue::act(act).with_bias(&biast).with_residual(&rt, at_).with_post(&st, &sht);
                let out = gpu.zeros(&[m, n], DType::F32).unwrap();
                let desc = GemmDesc { channels: axis, core: Some(core), ..Default::default() };
                gpu.run(&[&gemm(gpu, &at, &bt, &out, &desc, &epi).unwrap()]).unwrap();
                let want: Vec<f32> = (0..m * n)
                    .map(|i| {
                        let ch = if axis == ChannelAxis::Rows { i / n } else { i % n };
                        let mut v = prod[i] + bias[ch];
                        if at_ == ResidualAt::BeforeAct {
                            v += res[i];
                        }
                        v = activate(v, act);
                        if at_ == ResidualAt::AfterAct {
                            v += res[i];
                        }
                        v * scale[ch] + shift[ch]
                    })
                    .collect();
                assert_close(gpu, &out, &want, tolerance(k), &format!("{core:?} {axis:?} {act:?} {at_:?}"));
            }
        }
    }
}

#[test]
fn linear_layer_and_views() {
    let gpu = gpu();
    let (l, fin, fout) = (37, 24, 20);
    let mut rng = Rng::new(31);
    let w = rng.vec(fout * fin, -1.0, 1.0);
    let bias = rng.vec(fout, -1.0, 1.0);
    let x = rng.vec(l * fin, -1.0, 1.0);
    let lin = Linear::new(gpu, &w, Some(&bias), fout, fin).unwrap();
    // Input and output are windows of bigger buffers (as in a concatenation).
    let xbig = gpu.upload(&[vec![9.0; 3], x.clone()].concat(), &[3 + l * fin]).unwrap();
    let obig = gpu.zeros(&[5 + l * fout], DType::F32).unwrap();
    let xv = xbig.view(3, &[l, fin]).unwrap();
    let ov = obig.view(5, &[l, fout]).unwrap();
    gpu.run(&[&lin.kernel(gpu, &xv, &ov, &Epilogue::act(Act::Gelu)).unwrap()]).unwrap();
    let prod = matmul(&x, &w, l, fout, fin, false, true);
    let mut want = vec![0.0; 5];
    want.extend(prod.iter().enumerate().map(|(i, v)| activate(v + bias[i % fout], Act::Gelu)));
    assert_close(gpu, &obig, &want, tolerance(fin), "linear into a window");
}

#[test]
fn grid_beyond_65535_workgroups() {
    let gpu = gpu();
    // 70000 groups of 1x2 by 2x1: one tile each, so the grid must split.
    let g = 70000;
    let mut rng = Rng::new(41);
    let a = rng.vec(g * 2, -1.0, 1.0);
    let b = rng.vec(g * 2, -1.0, 1.0);
    let (at, bt) = (gpu.upload(&a, &[g, 1, 2]).unwrap(), gpu.upload(&b, &[g, 2, 1]).unwrap());
    for core in cores(gpu) {
        let out = gpu.zeros(&[g, 1, 1], DType::F32).unwrap();
        let desc = GemmDesc { core: Some(core), ..Default::default() };
        gpu.run(&[&gemm(gpu, &at, &bt, &out, &desc, &Epilogue::default()).unwrap()]).unwrap();
        let want: Vec<f32> = (0..g).map(|i| a[2 * i] * b[2 * i] + a[2 * i + 1] * b[2 * i + 1]).collect();
        assert_close(gpu, &out, &want, tolerance(2), &format!("{core:?} 70000 groups"));
    }
    // The same with 128-row products (the subgroup core's tall tile): 70000 tiles.
    let m = 128;
    let a = rng.vec(g * m * 2, -1.0, 1.0);
    let at = gpu.upload(&a, &[g, m, 2]).unwrap();
    for core in cores(gpu) {
        let out = gpu.zeros(&[g, m, 1], DType::F32).unwrap();
        let desc = GemmDesc { core: Some(core), ..Default::default() };
        gpu.run(&[&gemm(gpu, &at, &bt, &out, &desc, &Epilogue::default()).unwrap()]).unwrap();
        let want: Vec<f32> =
            (0..g * m).map(|r| a[2 * r] * b[2 * (r / m)] + a[2 * r + 1] * b[2 * (r / m) + 1]).collect();
        assert_close(gpu, &out, &want, tolerance(2), &format!("{core:?} 70000 groups of 128 rows"));
    }
}

#[test]
fn bad_shapes_are_errors() {
    let gpu = gpu();
    let a = gpu.zeros(&[4, 5], DType::F32).unwrap();
    let b = gpu.zeros(&[6, 3], DType::F32).unwrap();
    let out = gpu.zeros(&[4, 3], DType::F32).unwrap();
    let e = gemm(gpu, &a, &b, &out, &GemmDesc::default(), &Epilogue::default()).unwrap_err().to_string();
    assert!(e.contains("does not give"), "{e}");
    let empty = gpu.zeros(&[0, 5], DType::F32).unwrap();
    assert!(gemm(gpu, &empty, &b, &out, &GemmDesc::default(), &Epilogue::default()).is_err());
    let b = gpu.zeros(&[5, 3], DType::F32).unwrap();
    let wrong_bias = gpu.zeros(&[4], DType::F32).unwrap();
    let e = gemm(gpu, &a, &b, &out, &GemmDesc::default(), &Epilogue::default().with_bias(&wrong_bias)).unwrap_err();
    assert!(e.to_string().contains("bias"), "{e}");
    assert!(Linear::new(gpu, &[0.0; 5], None, 2, 3).is_err());
}
