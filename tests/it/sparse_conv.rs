//! Sparse 3-D convolution (submanifold and strided) against the CPU reference: random sets, one site,
//! a dense block, grid borders, the model's strided layers, odd channel counts, an empty set, a map
//! shared by two layers (a SparseBasicBlock), capacity overflow, bad sites, determinism, tap skipping
//! (bit-identical to running every tap, and the map's tap-sorted plan checked against its neighbours),
//! and the golden tiny case's `conv_input`.

use crate::common;
use crate::golden;

use bevdilation::ops::batch_norm::BatchNorm;
use bevdilation::ops::elementwise::Act;
use bevdilation::ops::matmul::{Epilogue, MatmulCore, ResidualAt};
use bevdilation::ops::sparse_conv::{NeighbourMap, SparseConv3d, SparseConvDesc, EMPTY, PLAN_TILE_ROWS};
use bevdilation::ops::{Count, Passes};
use bevdilation::reference::sparse_conv as reference;
use bevdilation::reference::{Rng, Tol};
use bevdilation::{DType, Gpu, Tensor};
use common::{assert_close, gpu};

/// GEMM-style bound for `k`-term dot products of values in [-1, 1] (3e-7 k), times the largest folded
/// BatchNorm scale the tests draw (1.5 / sqrt(0.5) < 2.2), plus a little for the shift.
fn tol(k: usize) -> Tol {
    Tol { abs: 2e-6 + 7e-7 * k as f32, rel: 1e-5 }
}

fn random_bn(rng: &mut Rng, c: usize) -> BatchNorm {
    BatchNorm::new(rng.vec(c, 0.5, 1.5), rng.vec(c, -0.5, 0.5), rng.vec(c, -0.5, 0.5), rng.vec(c, 0.5, 2.0), 1e-3)
        .unwrap()
}

fn bn_ref(bn: &BatchNorm) -> (&[f32], &[f32], &[f32], &[f32], f32) {
    (&bn.weight, &bn.bias, &bn.running_mean, &bn.running_var, bn.eps)
}

/// Sites as a `[cap, 4]` tensor: the sites, then `spare` junk rows past the count (which must be ignored).
fn upload_sites(gpu: &Gpu, sites: &[[i32; 4]], spare: usize) -> Tensor {
    let mut flat: Vec<i32> = sites.iter().flatten().copied().collect();
    flat.extend((0..spare).flat_map(|i| [0, 0, i as i32 % 2, 1]));
    gpu.upload(&flat, &[sites.len() + spare, 4]).unwrap()
}

fn count(gpu: &Gpu, n: usize) -> Tensor {
    gpu.upload(&[n as u32], &[1]).unwrap()
}

fn run(gpu: &Gpu, lists: &[Vec<&bevdilation::Kernel>]) {
    let all: Vec<&bevdilation::Kernel> = lists.iter().flatten().copied().collect();
    gpu.run(&all).unwrap();
}

fn download_i32(gpu: &Gpu, t: &Tensor, n: usize) -> Vec<[i32; 4]> {
    let v: Vec<i32> = gpu.download(t).unwrap();
    v[..4 * n].chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect()
}

/// One conv + BN + ReLU layer on `sites` (in `shape`), checked against the reference: output count,
/// output sites (strided: ascending keys) and features. Returns the GPU output rows.
#[allow(clippy::too_many_arguments)]
fn check_layer(
    gpu: &Gpu,
    what: &str,
    shape: [usize; 3],
    sites: &[[i32; 4]],
    desc: SparseConvDesc,
    cin: usize,
    cout: usize,
    with_bias: bool,
    seed: u64,
) -> Vec<f32> {
    let mut rng = Rng::new(seed);
    let spare = 3;
    let cap = sites.len() + spare;
    let kvol = desc.kvol();
    let x = rng.vec(cap * cin, -1.0, 1.0);
    let w = rng.vec(cout * kvol * cin, -1.0, 1.0);
    let bias = rng.vec(cout, -1.0, 1.0);
    let bn = random_bn(&mut rng, cout);
    let (ct, xt, nt) = (upload_sites(gpu, sites, spare), gpu.upload(&x, &[cap, cin]).unwrap(), count(gpu, sites.len()));
    let map = NeighbourMap::new(gpu, desc, &ct, Count::Device(&nt), shape, None).unwrap();
    let conv = SparseConv3d::new(gpu, desc, cin, cout, &w, with_bias.then_some(&bias[..]), Some(&bn)).unwrap();
    let out = gpu.zeros(&[map.cap_out(), cout], DType::F32).unwrap();
    let passes = conv.kernels(gpu, &map, &xt, &out, &Epilogue::act(Act::Relu)).unwrap();
    run(gpu, &[map.kernels(), passes.kernels()]);

    let outs = if desc.subm {
        sites.to_vec()
    } else {
        reference::out_sites(sites, shape, desc.kernel, desc.stride, desc.padding)
    };
    let n_out: Vec<u32> = gpu.download(&map.out_count()).unwrap();
    assert_eq!(n_out[0] as usize, outs.len(), "{what}: output count");
    if !desc.subm {
        assert_eq!(download_i32(gpu, map.out_coords(), outs.len()), outs, "{what}: output sites");
    }
    let status: Vec<u32> = gpu.download(map.status()).unwrap();
    assert_eq!(status[0], 0, "{what}: no invalid sites");
    let b = with_bias.then_some(&bias[..]);
    let conv_ref = reference::conv(sites, &x, cin, &outs, cout, &w, b, &desc.kernel, &desc.stride, &desc.padding);
    let want = reference::bn_residual_relu(&conv_ref, cout, Some(bn_ref(&bn)), None, true);
    let got_t = out.view(0, &[outs.len(), cout]).unwrap();
    if !outs.is_empty() {
        assert_close(gpu, &got_t, &want, tol(kvol * cin), what);
    }
    gpu.download(&got_t).unwrap()
}

#[test]
fn subm_random_sets() {
    let gpu = gpu();
    let mut rng = Rng::new(1);
    let shape = [9, 17, 13];
    let sites = reference::random_sites(&mut rng, shape, 400);
    check_layer(gpu, "subm 3 8->12", shape, &sites, SparseConvDesc::subm(3), 8, 12, false, 2);
    // Channel counts that are not multiples of 4 (the scalar A path), with the layer's own bias.
    check_layer(gpu, "subm 3 5->7 bias", shape, &sites, SparseConvDesc::subm(3), 5, 7, true, 3);
    // General odd kernels.
    check_layer(gpu, "subm [3,1,5] 6->4", shape, &sites, SparseConvDesc::subm_kernel([3, 1, 5]), 6, 4, false, 4);
    check_layer(gpu, "subm 5 4->3", shape, &sites[..120], SparseConvDesc::subm(5), 4, 3, false, 5);
    // More than one 64-row tile and more than one channel tile: 70 and 96 channels take the narrow (32-column)
    // subgroup tile, 40 and 100 the 64-column one (MatmulShaders::for_cols).
    let many = reference::random_sites(&mut rng, [6, 30, 30], 1500);
    check_layer(gpu, "subm 3 12->70", [6, 30, 30], &many, SparseConvDesc::subm(3), 12, 70, false, 6);
    check_layer(gpu, "subm 3 16->96", [6, 30, 30], &many, SparseConvDesc::subm(3), 16, 96, false, 7);
    check_layer(gpu, "subm 3 8->40", [6, 30, 30], &many, SparseConvDesc::subm(3), 8, 40, false, 8);
    check_layer(gpu, "subm 3 12->100", [6, 30, 30], &many, SparseConvDesc::subm(3), 12, 100, false, 9);
}

#[test]
fn one_site_dense_block_and_borders() {
    let gpu = gpu();
    let one = [[0, 2, 3, 4]];
    let s2 = SparseConvDesc::strided([3; 3], [2; 3], [1; 3]);
    check_layer(gpu, "one site subm", [5, 6, 7], &one, SparseConvDesc::subm(3), 8, 8, false, 10);
    check_layer(gpu, "one site strided", [5, 6, 7], &one, s2, 8, 8, false, 11);

    let mut dense = Vec::new();
    for z in 0..4 {
        for y in 0..4 {
            for x in 0..4 {
                dense.push([0, z, y, x]);
            }
        }
    }
    // Reverse order: the submanifold output keeps it, the strided output is sorted anyway.
    dense.reverse();
    check_layer(gpu, "dense 4^3 subm", [4, 4, 4], &dense, SparseConvDesc::subm(3), 4, 8, false, 12);
    check_layer(gpu, "dense 4^3 strided", [4, 4, 4], &dense, s2, 4, 8, false, 13);

    // Every corner and a site on each face of a 5 x 6 x 7 grid.
    let mut border = Vec::new();
    for z in [0, 4] {
        for y in [0, 5] {
            for x in [0, 6] {
                border.push([0, z, y, x]);
            }
        }
    }
    border.extend([[0, 2, 0, 3], [0, 2, 5, 3], [0, 0, 3, 3], [0, 4, 3, 3], [0, 2, 3, 0], [0, 2, 3, 6], [0, 1, 1, 1]]);
    check_layer(gpu, "borders subm", [5, 6, 7], &border, SparseConvDesc::subm(3), 8, 4, false, 14);
    check_layer(gpu, "borders strided pad 1", [5, 6, 7], &border, s2, 8, 4, false, 15);
    let s2z = SparseConvDesc::strided([3; 3], [2; 3], [0, 1, 1]);
    check_layer(gpu, "borders strided pad (0,1,1)", [5, 6, 7], &border, s2z, 8, 4, false, 16);
}

#[test]
fn model_strided_layers() {
    let gpu = gpu();
    let mut rng = Rng::new(20);
    let shape = [11, 24, 22];
    let sites = reference::random_sites(&mut rng, shape, 500);
    let down = SparseConvDesc::strided([3; 3], [2; 3], [1; 3]);
    let down_z0 = SparseConvDesc::strided([3; 3], [2; 3], [0, 1, 1]);
    let conv_out = SparseConvDesc::strided([3, 1, 1], [2, 1, 1], [0; 3]);
    let to_bev = SparseConvDesc::strided([2, 1, 1], [1; 3], [0; 3]);
    check_layer(gpu, "down pad 1 8->16", shape, &sites, down, 8, 16, false, 21);
    check_layer(gpu, "down pad (0,1,1) 6->10", shape, &sites, down_z0, 6, 10, false, 22);
    // conv_out on z = 5 (-> 2), then conv_out_to_bev on z = 2 (-> 1), as in the model.
    let s5 = reference::random_sites(&mut rng, [5, 12, 12], 300);
    check_layer(gpu, "conv_out (3,1,1)/(2,1,1) 24->24", [5, 12, 12], &s5, conv_out, 24, 24, false, 23);
    let s2 = reference::random_sites(&mut rng, [2, 12, 12], 150);
    check_layer(gpu, "conv_out_to_bev (2,1,1) 24->20", [2, 12, 12], &s2, to_bev, 24, 20, false, 24);
    assert_eq!(down.out_shape([41, 1440, 1440]).unwrap(), [21, 720, 720]);
    assert_eq!(down_z0.out_shape([11, 360, 360]).unwrap(), [5, 180, 180]);
    assert_eq!(conv_out.out_shape([5, 180, 180]).unwrap(), [2, 180, 180]);
    assert_eq!(to_bev.out_shape([2, 180, 180]).unwrap(), [1, 180, 180]);
}

#[test]
fn empty_set_writes_nothing() {
    let gpu = gpu();
    let ct = upload_sites(gpu, &[], 5);
    let nt = count(gpu, 0);
    for desc in [SparseConvDesc::subm(3), SparseConvDesc::strided([3; 3], [2; 3], [1; 3])] {
        let map = NeighbourMap::new(gpu, desc, &ct, Count::Device(&nt), [4, 5, 6], None).unwrap();
        let conv = SparseConv3d::new(gpu, desc, 4, 4, &vec![1.0; 4 * 27 * 4], None, None).unwrap();
        let x = gpu.upload(&[1.0f32; 5 * 4], &[5, 4]).unwrap();
        let sentinel = vec![7.0f32; map.cap_out() * 4];
        let out = gpu.upload(&sentinel, &[map.cap_out(), 4]).unwrap();
        let passes = conv.kernels(gpu, &map, &x, &out, &Epilogue::act(Act::Relu)).unwrap();
        run(gpu, &[map.kernels(), passes.kernels()]);
        let n: Vec<u32> = gpu.download(&map.out_count()).unwrap();
        assert_eq!(n[0], 0, "{desc:?}: no outputs");
        let got: Vec<f32> = gpu.download(&out).unwrap();
        assert_eq!(got, sentinel, "{desc:?}: nothing written");
    }
}

/// SparseBasicBlock: conv1-BN-ReLU, conv2-BN + identity, ReLU, both convs on one map (spconv's indice_key),
/// the map built once and the block run twice.
#[test]
fn shared_map_basic_block() {
    let gpu = gpu();
    let mut rng = Rng::new(30);
    let shape = [7, 15, 15];
    let c = 12;
    let sites = reference::random_sites(&mut rng, shape, 350);
    let n = sites.len();
    let desc = SparseConvDesc::subm(3);
    let x = rng.vec(n * c, -1.0, 1.0);
    let (w1, w2) = (rng.vec(c * 27 * c, -0.3, 0.3), rng.vec(c * 27 * c, -0.3, 0.3));
    let (bn1, bn2) = (random_bn(&mut rng, c), random_bn(&mut rng, c));
    let (ct, xt, nt) = (upload_sites(gpu, &sites, 0), gpu.upload(&x, &[n, c]).unwrap(), count(gpu, n));
    let map = NeighbourMap::new(gpu, desc, &ct, Count::Device(&nt), shape, None).unwrap();
    let conv1 = SparseConv3d::new(gpu, desc, c, c, &w1, None, Some(&bn1)).unwrap();
    let conv2 = SparseConv3d::new(gpu, desc, c, c, &w2, None, Some(&bn2)).unwrap().with_core(MatmulCore::Tiled);
    let (y, z) = (gpu.zeros(&[n, c], DType::F32).unwrap(), gpu.zeros(&[n, c], DType::F32).unwrap());
    let p1 = conv1.kernels(gpu, &map, &xt, &y, &Epilogue::act(Act::Relu)).unwrap();
    let p2 =
        conv2.kernels(gpu, &map, &y, &z, &Epilogue::act(Act::Relu).with_residual(&xt, ResidualAt::BeforeAct)).unwrap();
    run(gpu, &[map.kernels(), p1.kernels(), p2.kernels()]);
    let first: Vec<f32> = gpu.download(&z).unwrap();
    run(gpu, &[p1.kernels(), p2.kernels()]);
    let again: Vec<f32> = gpu.download(&z).unwrap();
    assert_eq!(
        first.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        again.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
    );

    let g = |w: &[f32], input: &[f32]| {
        reference::conv(&sites, input, c, &sites, c, w, None, &desc.kernel, &desc.stride, &desc.padding)
    };
    let y_ref = reference::bn_residual_relu(&g(&w1, &x), c, Some(bn_ref(&bn1)), None, true);
    assert_close(gpu, &y, &y_ref, tol(27 * c), "block conv1");
    // conv2 reads the GPU's y, so its own error is what is checked.
    let y_gpu: Vec<f32> = gpu.download(&y).unwrap();
    let z_ref = reference::bn_residual_relu(&g(&w2, &y_gpu), c, Some(bn_ref(&bn2)), Some(&x), true);
    assert_close(gpu, &z, &z_ref, tol(27 * c), "block conv2 + identity");
}

/// Two independent builds and runs give bit-identical sites and features; a shuffled input order gives
/// the same strided output sites (ascending keys) and, up to rounding, the same features.
#[test]
fn deterministic_across_runs_and_input_order() {
    let gpu = gpu();
    let mut rng = Rng::new(40);
    let shape = [9, 20, 20];
    let sites = reference::random_sites(&mut rng, shape, 600);
    let desc = SparseConvDesc::strided([3; 3], [2; 3], [1; 3]);
    let a = check_layer(gpu, "strided run 1", shape, &sites, desc, 8, 16, false, 41);
    let b = check_layer(gpu, "strided run 2", shape, &sites, desc, 8, 16, false, 41);
    assert_eq!(a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), b.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
    let s1 = check_layer(gpu, "subm run 1", shape, &sites, SparseConvDesc::subm(3), 8, 16, false, 42);
    let s2 = check_layer(gpu, "subm run 2", shape, &sites, SparseConvDesc::subm(3), 8, 16, false, 42);
    assert_eq!(s1.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), s2.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
    let mut shuffled = sites.clone();
    for i in (1..shuffled.len()).rev() {
        shuffled.swap(i, rng.below(i as u64 + 1) as usize);
    }
    check_layer(gpu, "strided shuffled", shape, &shuffled, desc, 8, 16, false, 43);
}

/// Without subgroups: the portable scan / sort / compaction preludes and the workgroup-memory matmul core.
#[test]
fn without_subgroups() {
    let gpu = common::gpu_without_subgroups();
    let mut rng = Rng::new(45);
    let shape = [7, 12, 12];
    let sites = reference::random_sites(&mut rng, shape, 300);
    let down = SparseConvDesc::strided([3; 3], [2; 3], [0, 1, 1]);
    check_layer(gpu, "portable strided 8->16", shape, &sites, down, 8, 16, false, 46);
    check_layer(gpu, "portable subm 5->6", shape, &sites, SparseConvDesc::subm(3), 5, 6, true, 47);
}

#[test]
fn overflow_and_bad_sites_are_reported() {
    let gpu = gpu();
    let mut rng = Rng::new(50);
    let shape = [6, 10, 10];
    let sites = reference::random_sites(&mut rng, shape, 200);
    let (ct, nt) = (upload_sites(gpu, &sites, 0), count(gpu, sites.len()));
    let desc = SparseConvDesc::strided([3; 3], [2; 3], [1; 3]);
    let all = reference::out_sites(&sites, shape, desc.kernel, desc.stride, desc.padding);
    let map = NeighbourMap::new(gpu, desc, &ct, Count::Device(&nt), shape, Some(10)).unwrap();
    gpu.run(&map.kernels()).unwrap();
    let (n, dropped): (Vec<u32>, Vec<u32>) =
        (gpu.download(&map.out_count()).unwrap(), gpu.download(&map.dropped()).unwrap());
    assert_eq!((n[0] as usize, dropped[0] as usize), (10, all.len() - 10), "kept / dropped");
    assert_eq!(download_i32(gpu, map.out_coords(), 10), all[..10].to_vec(), "the 10 smallest keys are kept");

    // A site outside the grid, one in batch 1, and a device count above the capacity (clamped).
    let bad = [[0, 1, 1, 1], [0, 6, 0, 0], [1, 2, 2, 2], [0, 0, -1, 3]];
    let ct = upload_sites(gpu, &bad, 0);
    let nt = count(gpu, 99);
    let map = NeighbourMap::new(gpu, SparseConvDesc::subm(3), &ct, Count::Device(&nt), shape, None).unwrap();
    gpu.run(&map.kernels()).unwrap();
    let (n, status): (Vec<u32>, Vec<u32>) =
        (gpu.download(&map.out_count()).unwrap(), gpu.download(map.status()).unwrap());
    assert_eq!((n[0], status[0]), (4, 3), "count clamped to the capacity; three invalid sites");
    let nbr: Vec<u32> = gpu.download(map.neighbours()).unwrap();
    assert!(nbr[27..].iter().all(|&v| v == u32::MAX), "invalid sites read nothing");
    assert_eq!(nbr[13], 0, "the valid site reads itself at the centre tap");

    // Bad shapes and descriptions are errors, not panics.
    assert!(NeighbourMap::new(gpu, SparseConvDesc::subm(2), &ct, Count::Host(1), shape, None).is_err(), "even subm");
    let unpadded = SparseConvDesc::strided([3; 3], [2; 3], [0; 3]);
    assert!(NeighbourMap::new(gpu, unpadded, &ct, Count::Host(1), [2, 5, 5], None).is_err(), "grid below the kernel");
    let f = gpu.zeros(&[4, 4], DType::F32).unwrap();
    assert!(NeighbourMap::new(gpu, desc, &f, Count::Host(1), shape, None).is_err(), "f32 coords");
    assert!(SparseConv3d::new(gpu, desc, 4, 4, &[0.0; 5], None, None).is_err(), "weight size");
    let conv = SparseConv3d::new(gpu, SparseConvDesc::subm(3), 4, 4, &[0.0; 4 * 27 * 4], None, None).unwrap();
    assert!(conv.kernels(gpu, &map, &f.view(0, &[2, 4]).unwrap(), &f, &Epilogue::default()).is_err(), "rows");
}

/// `conv_input` of the golden tiny case: SubM 3x3x3 5 -> 8 + BN(1e-3) + ReLU on the golden voxels.
#[test]
fn golden_conv_input() {
    let g = golden::Golden::open();
    let gpu = gpu();
    let (coords, cs) = g.i32("expected/lidar.voxel_coords");
    let (feats, fs) = g.f32("expected/lidar.voxel_features");
    let (want_coords, _) = g.i32("expected/lidar.conv_input_coords");
    let (want, _) = g.f32("expected/lidar.conv_input_features");
    assert_eq!(coords, want_coords, "conv_input keeps the voxel order");
    let cfg = bevdilation::model::config::Config::load(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/bevdilation-tiny.json"),
    )
    .unwrap();
    let shape = cfg.derived.sparse_shape;
    let key = |k: &str| format!("weights/pts_middle_encoder.conv_input.{k}");
    let (w, ws) = g.f32(&key("0.weight"));
    let bn = BatchNorm::new(
        g.f32(&key("1.weight")).0,
        g.f32(&key("1.bias")).0,
        g.f32(&key("1.running_mean")).0,
        g.f32(&key("1.running_var")).0,
        1e-3,
    )
    .unwrap();
    let (n, cin, cout) = (cs[0], fs[1], ws[0]);
    let desc = SparseConvDesc::subm(3);
    let (ct, xt, nt) = (gpu.upload(&coords, &cs).unwrap(), gpu.upload(&feats, &fs).unwrap(), count(gpu, n));
    let map = NeighbourMap::new(gpu, desc, &ct, Count::Device(&nt), shape, None).unwrap();
    let conv = SparseConv3d::new(gpu, desc, cin, cout, &w, None, Some(&bn)).unwrap();
    let out = gpu.zeros(&[n, cout], DType::F32).unwrap();
    let passes = conv.kernels(gpu, &map, &xt, &out, &Epilogue::act(Act::Relu)).unwrap();
    run(gpu, &[map.kernels(), passes.kernels()]);
    // Another float32 summation order than the original's over 135-term sums (README: ~1e-6 relative).
    assert_close(gpu, &out, &want, Tol { abs: 1e-5, rel: 1e-4 }, "golden conv_input");
    let sites: Vec<[i32; 4]> = coords.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect();
    let r = reference::conv(&sites, &feats, cin, &sites, cout, &w, None, &desc.kernel, &desc.stride, &desc.padding);
    let r = reference::bn_residual_relu(&r, cout, Some(bn_ref(&bn)), None, true);
    assert_close(gpu, &out, &r, Tol { abs: 1e-5, rel: 1e-4 }, "reference conv_input");
}

/// Surface-like sites (as LiDAR voxels): `n` distinct sites on flat 8 x 8 patches (ground tiles and
/// walls), so rows differ in which taps they have and a tile's union is far below 27 only once sorted.
fn patch_sites(rng: &mut Rng, shape: [usize; 3], n: usize) -> Vec<[i32; 4]> {
    let mut seen = std::collections::HashSet::new();
    let mut out = Vec::new();
    let [d, h, w] = shape.map(|v| v as i32);
    while out.len() < n {
        let c = [rng.below(d as u64) as i32, rng.below(h as u64) as i32, rng.below(w as u64) as i32];
        let kind = rng.below(3);
        for a in 0..8 {
            for b in 0..8 {
                let v = match kind {
                    0 => [c[0], c[1] + a, c[2] + b],
                    1 => [c[0] + a / 2, c[1] + b, c[2]],
                    _ => [c[0] + a / 2, c[1], c[2] + b],
                };
                if v[0] < d && v[1] < h && v[2] < w && rng.below(4) > 0 && out.len() < n && seen.insert(v) {
                    out.push([0, v[0], v[1], v[2]]);
                }
            }
        }
    }
    out
}

/// The plan against the map's own neighbours: rows sorted stably by (chunk and) tap mask, their neighbours and
/// sites in that order, each tile's union of masks, and the non-empty pair count.
fn check_plan(gpu: &Gpu, map: &NeighbourMap, what: &str) {
    let n = gpu.download::<u32>(&map.out_count()).unwrap()[0] as usize;
    let kvol = map.desc().kvol();
    let nbr: Vec<u32> = gpu.download(map.neighbours()).unwrap();
    let (plan_t, perm_off, masks_off) = map.plan().expect("a 27-tap map has a plan");
    let plan: Vec<u32> = gpu.download(plan_t).unwrap();
    let masks: Vec<u32> =
        (0..n).map(|o| (0..kvol).filter(|&t| nbr[o * kvol + t] != EMPTY).fold(0, |m, t| m | 1 << t)).collect();
    let mut order: Vec<usize> = (0..n).collect();
    // A chunked map sorts by row chunk first, so each chunk's sorted rows stay within its own sites.
    order.sort_by_key(|&o| (o / map.chunk_rows(), masks[o]));
    let perm: Vec<usize> = plan[perm_off..perm_off + n].iter().map(|&v| v as usize).collect();
    assert_eq!(perm, order, "{what}: rows sorted stably by chunk and tap mask");
    for (r, &o) in order.iter().enumerate() {
        assert_eq!(plan[r * kvol..(r + 1) * kvol], nbr[o * kvol..(o + 1) * kvol], "{what}: sorted row {r}");
    }
    for (j, rows) in order.chunks(PLAN_TILE_ROWS).enumerate() {
        let union = rows.iter().fold(0, |u, &o| u | masks[o]);
        assert_eq!(plan[masks_off + j], union, "{what}: tile {j}'s taps");
    }
    let pairs: u32 = masks.iter().map(|m| m.count_ones()).sum();
    assert_eq!(gpu.download::<u32>(&map.pairs()).unwrap()[0], pairs, "{what}: non-empty pairs");
    assert!(n == 0 || pairs > 0, "{what}: some pairs");
}

/// Skipping the empty taps changes no bit of the result (the skipped products are zeros and the rest
/// keep their order), for K steps that start mid-tap (cin 24 in steps of 32 k), hold two taps (cin 16),
/// the scalar path (cin 5), two channel tiles, a residual, junk rows past the count, a smaller count on
/// the same prepared kernels (stale rows past it), and both matmul cores.
#[test]
fn tap_skipping_is_exact() {
    let mut rng = Rng::new(60);
    let shape = [12, 64, 64];
    let sites = patch_sites(&mut rng, shape, 1400);
    let spare = 5;
    let cap = sites.len() + spare;
    let subm = SparseConvDesc::subm(3);
    let down = SparseConvDesc::strided([3; 3], [2; 3], [1; 3]);
    // 70, 8, 6, 12 channels take the narrow tile, 128 and 64 the 64-column one (128: 256 rows by default).
    let cases = [
        (subm, 24, 70, true),
        (subm, 16, 8, false),
        (subm, 5, 6, true),
        (down, 24, 12, false),
        (subm, 12, 128, true),
        (down, 8, 64, false),
    ];
    for (g, core) in [(gpu(), "default core"), (common::gpu_without_subgroups(), "tiled core")] {
        let (ct, nt) = (upload_sites(g, &sites, spare), count(g, sites.len()));
        for (desc, cin, cout, with_res) in cases {
            let what = format!("{core} {:?} s{:?} {cin}->{cout}", desc.kernel, desc.stride);
            let map = NeighbourMap::new(g, desc, &ct, Count::Device(&nt), shape, None).unwrap();
            assert!(map.tap_sorted(), "{what}: plan");
            let x = g.upload(&rng.vec(cap * cin, -1.0, 1.0), &[cap, cin]).unwrap();
            let w = rng.vec(cout * desc.kvol() * cin, -1.0, 1.0);
            let bn = random_bn(&mut rng, cout);
            let res = g.upload(&rng.vec(map.cap_out() * cout, -1.0, 1.0), &[map.cap_out(), cout]).unwrap();
            let mut epi = Epilogue::act(Act::Relu);
            if with_res {
                epi = epi.with_residual(&res, ResidualAt::BeforeAct);
            }
            let layer =
                |skip| SparseConv3d::new(g, desc, cin, cout, &w, None, Some(&bn)).unwrap().with_tap_skipping(skip);
            let zeros = || g.zeros(&[map.cap_out(), cout], DType::F32).unwrap();
            let (dense_out, skip_out) = (zeros(), zeros());
            let dense = layer(false).kernels(g, &map, &x, &dense_out, &epi).unwrap();
            let skip = layer(true).kernels(g, &map, &x, &skip_out, &epi).unwrap();
            // Skipping with every tile height the layer has (a taller tile runs its taller union of taps).
            let tiles: Vec<(usize, Tensor, Passes)> = [64, 128, 256]
                .into_iter()
                .filter_map(|r| {
                    let out = zeros();
                    let k = layer(true).with_tile_rows(Some(r)).kernels(g, &map, &x, &out, &epi).ok()?;
                    Some((r, out, k))
                })
                .collect();
            let want_tiles = match (core, cout % 64) {
                ("default core", 0) => 3,
                _ => 1,
            };
            assert_eq!(tiles.len(), want_tiles, "{what}: tile heights");
            // The default: 256 rows for SubM 128+ channels on this map of 1405 rows, the narrow tile where it saves columns.
            let (_, rows, cols) = layer(true).tile(&map).unwrap();
            let want = match (core, cout) {
                ("default core", 128) if desc.subm => (256, 64),
                ("default core", 128 | 64) => (64, 64),
                ("default core", _) => (64, 32),
                _ => (64, 64),
            };
            assert_eq!((rows, cols), want, "{what}: default tile");
            for n in [sites.len(), sites.len() / 3] {
                g.write(&nt, &[n as u32]).unwrap();
                let mut lists = vec![map.kernels(), dense.kernels(), skip.kernels()];
                lists.extend(tiles.iter().map(|(_, _, k)| k.kernels()));
                run(g, &lists);
                check_plan(g, &map, &format!("{what} count {n}"));
                let a: Vec<f32> = g.download(&dense_out).unwrap();
                let rows = g.download::<u32>(&map.out_count()).unwrap()[0] as usize * cout;
                let outs = std::iter::once(("default tile".to_string(), &skip_out))
                    .chain(tiles.iter().map(|(r, o, _)| (format!("{r}-row tile"), o)));
                for (tile, out) in outs {
                    let b: Vec<f32> = g.download(out).unwrap();
                    let differ = (0..rows).filter(|&i| a[i].to_bits() != b[i].to_bits()).count();
                    assert_eq!(differ, 0, "{what} count {n}, {tile}: values differ from the every-tap kernel's");
                }
                assert!(a[..rows].iter().any(|&v| v != 0.0), "{what}: some output");
            }
            // Against the reference too (the dense path is checked by the other tests).
            let n = sites.len() / 3;
            let outs = match desc.subm {
                true => sites[..n].to_vec(),
                false => reference::out_sites(&sites[..n], shape, desc.kernel, desc.stride, desc.padding),
            };
            let xs: Vec<f32> = g.download(&x).unwrap();
            let r = reference::conv(
                &sites[..n],
                &xs,
                cin,
                &outs,
                cout,
                &w,
                None,
                &desc.kernel,
                &desc.stride,
                &desc.padding,
            );
            let resv: Vec<f32> = g.download(&res).unwrap();
            let want = reference::bn_residual_relu(
                &r,
                cout,
                Some(bn_ref(&bn)),
                with_res.then_some(&resv[..outs.len() * cout]),
                true,
            );
            let got = skip_out.view(0, &[outs.len(), cout]).unwrap();
            assert_close(g, &got, &want, tol(desc.kvol() * cin), &what);
        }
    }
}

/// Tensors larger than one binding, at small sizes: maps in row chunks of 128 or 192 (a dispatch per
/// chunk, output and residual bound as the chunk's window) and the input read through two bindings
/// split at a row that leaves the second window's start unaligned (the remainder goes to its offset).
/// Every case must equal the unsplit map and kernel bit for bit (same taps, same sums; tap skipping on
/// and off), for a full and a smaller count (chunks left empty), and the reference within `tol`.
#[test]
fn row_split_is_exact() {
    let gpu = gpu();
    let mut rng = Rng::new(70);
    let shape = [10, 48, 48];
    let sites = patch_sites(&mut rng, shape, 1100);
    let spare = 3;
    let cap = sites.len() + spare;
    let subm = SparseConvDesc::subm(3);
    let down = SparseConvDesc::strided([3; 3], [2; 3], [1; 3]);
    // (desc, cin, cout, residual, chunk rows, input split rows)
    let cases = [
        (subm, 8, 12, true, 192, 601),
        (subm, 5, 7, false, 128, 1000),
        (subm, 16, 70, true, 128, cap / 2 + 1),
        (down, 12, 9, false, 128, 777),
    ];
    let (ct, nt) = (upload_sites(gpu, &sites, spare), count(gpu, sites.len()));
    for (desc, cin, cout, with_res, chunk_rows, split) in cases {
        let what = format!(
            "{:?} s{:?} {cin}->{cout} chunks of {chunk_rows}, input split at {split}",
            desc.kernel, desc.stride
        );
        let whole = NeighbourMap::new(gpu, desc, &ct, Count::Device(&nt), shape, None).unwrap();
        let chunked =
            NeighbourMap::new_chunked(gpu, desc, &ct, Count::Device(&nt), shape, None, Some(chunk_rows)).unwrap();
        assert_eq!(chunked.cap_out(), whole.cap_out(), "{what}: capacity");
        assert!(chunked.chunks() > 3, "{what}: {} chunks", chunked.chunks());
        let x = gpu.upload(&rng.vec(cap * cin, -1.0, 1.0), &[cap, cin]).unwrap();
        let w = rng.vec(cout * desc.kvol() * cin, -1.0, 1.0);
        let bn = random_bn(&mut rng, cout);
        let res = gpu.upload(&rng.vec(whole.cap_out() * cout, -1.0, 1.0), &[whole.cap_out(), cout]).unwrap();
        let mut epi = Epilogue::act(Act::Relu);
        if with_res {
            epi = epi.with_residual(&res, ResidualAt::BeforeAct);
        }
        let layer = |skip: bool, split: Option<usize>| {
            SparseConv3d::new(gpu, desc, cin, cout, &w, None, Some(&bn))
                .unwrap()
                .with_tap_skipping(skip)
                .with_input_split(split)
        };
        let outs: Vec<Tensor> = (0..3).map(|_| gpu.zeros(&[whole.cap_out(), cout], DType::F32).unwrap()).collect();
        let base = layer(true, None).kernels(gpu, &whole, &x, &outs[0], &epi).unwrap();
        let split_skip = layer(true, Some(split)).kernels(gpu, &chunked, &x, &outs[1], &epi).unwrap();
        let split_dense = layer(false, Some(split)).kernels(gpu, &chunked, &x, &outs[2], &epi).unwrap();
        assert_eq!(
            split_skip.kernels().iter().filter(|k| k.label.starts_with("sparse_conv")).count(),
            chunked.chunks()
        );
        for n in [sites.len(), sites.len() / 3] {
            gpu.write(&nt, &[n as u32]).unwrap();
            for o in &outs {
                gpu.write(o, &vec![f32::NAN; whole.cap_out() * cout]).unwrap();
            }
            run(
                gpu,
                &[whole.kernels(), chunked.kernels(), base.kernels(), split_skip.kernels(), split_dense.kernels()],
            );
            check_plan(gpu, &chunked, &format!("{what} count {n}"));
            let n_out = gpu.download::<u32>(&whole.out_count()).unwrap()[0] as usize;
            assert_eq!(gpu.download::<u32>(&chunked.out_count()).unwrap()[0] as usize, n_out, "{what}: count");
            for c in 0..chunked.chunks() {
                let want = n_out - n_out.min(c * chunk_rows);
                assert_eq!(gpu.download::<u32>(&chunked.chunk_count(c).unwrap()).unwrap()[0] as usize, want, "{what}");
            }
            let rows = n_out * cout;
            let a: Vec<f32> = gpu.download(&outs[0]).unwrap();
            for (o, kind) in outs[1..].iter().zip(["split, tap skipping", "split, every tap"]) {
                let b: Vec<f32> = gpu.download(o).unwrap();
                let differ = (0..rows).filter(|&i| a[i].to_bits() != b[i].to_bits()).count();
                assert_eq!(differ, 0, "{what} count {n} ({kind}): values differ from the unsplit kernel's");
            }
            assert!(a[..rows].iter().all(|v| v.is_finite()), "{what} count {n}: every row written");
            let sub = &sites[..n];
            let out_sites = match desc.subm {
                true => sub.to_vec(),
                false => reference::out_sites(sub, shape, desc.kernel, desc.stride, desc.padding),
            };
            assert_eq!(out_sites.len(), n_out, "{what} count {n}: output sites");
            let xs: Vec<f32> = gpu.download(&x).unwrap();
            let r =
                reference::conv(sub, &xs, cin, &out_sites, cout, &w, None, &desc.kernel, &desc.stride, &desc.padding);
            let resv: Vec<f32> = gpu.download(&res).unwrap();
            let want =
                reference::bn_residual_relu(&r, cout, Some(bn_ref(&bn)), with_res.then_some(&resv[..rows]), true);
            assert_close(gpu, &outs[1].view(0, &[n_out, cout]).unwrap(), &want, tol(desc.kvol() * cin), &what);
        }
    }
    // Chunk rows must be whole plan tiles; an input past two bindings is refused.
    let map = NeighbourMap::new_chunked(gpu, subm, &ct, Count::Device(&nt), shape, None, Some(100));
    assert!(map.is_err(), "chunk rows not a multiple of {PLAN_TILE_ROWS}");
    let map = NeighbourMap::new(gpu, subm, &ct, Count::Device(&nt), shape, None).unwrap();
    let x = gpu.zeros(&[cap, 8], DType::F32).unwrap();
    let out = gpu.zeros(&[cap, 8], DType::F32).unwrap();
    let layer = SparseConv3d::new(gpu, subm, 8, 8, &vec![0.0; 8 * 27 * 8], None, None).unwrap();
    let three = layer.with_input_split(Some(cap / 3)).kernels(gpu, &map, &x, &out, &Epilogue::default());
    assert!(three.is_err(), "an input needing three bindings");
}

#[test]
fn narrow_tile_choice() {
    // The 32-column subgroup tile runs where it computes fewer columns than 64-column tiles (cout mod 64 in
    // 1..=32); the workgroup-memory core has one width. The layers above run both widths against the reference.
    use bevdilation::ops::sparse_conv::SHADERS;
    for (cout, cols) in
        [(1, 32), (24, 32), (32, 32), (33, 64), (48, 64), (64, 64), (70, 32), (96, 32), (100, 64), (192, 64)]
    {
        let (shader, got) = SHADERS.for_cols(MatmulCore::Subgroup, cout);
        assert_eq!(got, cols, "cout {cout}");
        assert_eq!(shader.name.ends_with("+subgroup_narrow"), cols == 32, "cout {cout}: {}", shader.name);
        assert_eq!(SHADERS.for_cols(MatmulCore::Tiled, cout).1, 64, "tiled core, cout {cout}");
    }
}
