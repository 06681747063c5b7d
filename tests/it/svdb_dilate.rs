//! svdb_dilate.wgsl against reference::svdb_dilate: random BEVs at host and device counts, no voxels,
//! every cell already a voxel, capacity overflow, logits at the threshold, reruns, and the golden case.
use crate::common;
use crate::golden;

use bevdilation::ops::svdb_dilate::{DilateStats, SvdbDilate, TOL};
use bevdilation::ops::Count;
use bevdilation::reference::{svdb_dilate as reference, Rng};
use common::{assert_close, gpu};

fn run(
    hw: [usize; 2],
    c: usize,
    cap: usize,
    n: usize,
    device: bool,
    case: (Vec<i32>, Vec<f32>, Vec<f32>, Vec<f32>),
) -> DilateStats {
    let gpu = gpu();
    let (coords, feats, logits, add) = case;
    let d = SvdbDilate::new(gpu, c, hw, cap, 0.4).unwrap();
    let (ct, ft) = (gpu.upload(&coords, &[cap, 4]).unwrap(), gpu.upload(&feats, &[cap, c]).unwrap());
    let (lt, at) = (gpu.upload(&logits, &hw).unwrap(), gpu.upload(&add, &[1, c]).unwrap());
    let count_t = gpu.upload(&[n as u32], &[1]).unwrap();
    let count = if device { Count::Device(&count_t) } else { Count::Host(n) };
    let passes = d.kernels(gpu, &lt, &ct, &ft, count, &at).unwrap();
    gpu.run(&passes.kernels()).unwrap();
    let want = reference::svdb_dilate(&logits, hw, &coords, &feats, n, cap, &add, 0.4);
    let what = format!("{n} voxels on {hw:?}, cap {cap}, device count {device}");
    let stats = d.read_stats(gpu).unwrap();
    assert_eq!(stats, want.stats, "{what}: stats");
    assert_eq!(gpu.download::<i32>(&ct).unwrap(), want.coords, "{what}: coords");
    assert_close(gpu, &ft, &want.features, TOL, &format!("{what}: features"));
    assert_eq!(gpu.download::<u32>(d.fg_mask()).unwrap(), want.fg_mask, "{what}: fg_mask");
    assert_eq!(gpu.download::<u32>(&d.count()).unwrap(), vec![want.stats.voxels], "{what}: count");
    stats
}

#[test]
fn random_bevs() {
    for (hw, c, cap, n, device, seed) in
        [([30, 40], 5, 1200, 300, false, 1), ([17, 23], 24, 400, 0, true, 2), ([64, 64], 3, 5000, 2000, true, 3)]
    {
        let case = reference::random_case(&mut Rng::new(seed), hw, c, cap, n);
        let s = run(hw, c, cap, n, device, case);
        assert!(s.added > 0 && s.foreground > s.added || n == 0, "{s:?}");
    }
}

#[test]
fn capacity_overflow_and_full_grid() {
    // 200 voxels, room for 20 more: the rest are counted.
    let hw = [20, 20];
    let s = run(hw, 4, 220, 200, true, reference::random_case(&mut Rng::new(4), hw, 4, 220, 200));
    assert_eq!(s.voxels, 220);
    assert!(s.over_capacity > 0 && s.added == 20 + s.over_capacity, "{s:?}");
    // Every cell a voxel: nothing is added.
    let s = run(hw, 4, 400, 400, false, reference::random_case(&mut Rng::new(5), hw, 4, 400, 400));
    assert_eq!((s.voxels, s.added), (400, 0));
    assert!(s.foreground > 0);
}

#[test]
fn logits_at_the_threshold() {
    // logit(0.4) = ln(0.4 / 0.6) = -0.405465; floats around it, and large magnitudes (exp overflow).
    let hw = [4, 8];
    let mut case = reference::random_case(&mut Rng::new(6), hw, 2, 40, 3);
    let t = (0.4f64 / 0.6).ln() as f32;
    let mut logits = vec![-100.0, 100.0, f32::MAX, -f32::MAX, 0.0, -0.0, t, -0.4];
    for k in 1..=12u32 {
        logits.push(f32::from_bits(t.to_bits() + k));
        logits.push(f32::from_bits(t.to_bits() - k));
    }
    case.2 = logits;
    run(hw, 2, 40, 3, false, case);
}

#[test]
fn golden_svdb_inputs() {
    let g = golden::Golden::open();
    let gpu = gpu();
    let (logits, hw) = g.f32("expected/svdb.fg_logits");
    let (coords, cs) = g.i32("expected/lidar.encoder_bev_coords");
    let (feats, fs) = g.f32("expected/lidar.encoder_bev_features");
    let (add, _) = g.f32("weights/pts_middle_encoder.SVDB.add_features");
    let (want_coords, ws) = g.i32("expected/svdb.input_coords");
    let (want_feats, _) = g.f32("expected/svdb.input_features");
    let (num_added, _) = g.i32("expected/svdb.num_added");
    let (fg_mask, _) = g.u8("expected/svdb.fg_mask");
    let (n, c, cap) = (cs[0], fs[1], ws[0] + 5);
    let mut coords_buf = coords.clone();
    coords_buf.resize(cap * 4, 0);
    let mut feats_buf = feats.clone();
    feats_buf.resize(cap * c, 0.0);
    let config =
        bevdilation::model::config::Config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/bevdilation-tiny.json"))
            .unwrap();
    let d = SvdbDilate::new(gpu, c, [hw[0], hw[1]], cap, config.svdb.fg_threshold).unwrap();
    let (ct, ft) = (gpu.upload(&coords_buf, &[cap, 4]).unwrap(), gpu.upload(&feats_buf, &[cap, c]).unwrap());
    let (lt, at) = (gpu.upload(&logits, &hw).unwrap(), gpu.upload(&add, &[c]).unwrap());
    let count_t = gpu.upload(&[n as u32], &[1]).unwrap();
    gpu.run(&d.kernels(gpu, &lt, &ct, &ft, Count::Device(&count_t), &at).unwrap().kernels()).unwrap();
    let stats = d.read_stats(gpu).unwrap();
    assert_eq!(stats.added as i32, num_added[0], "num_added");
    assert_eq!(stats.voxels as usize, ws[0], "voxels after dilation");
    let mask: Vec<u8> = gpu.download::<u32>(d.fg_mask()).unwrap().iter().map(|&v| v as u8).collect();
    assert_eq!(mask, fg_mask, "fg_mask");
    // The golden voxels are sorted by (b, z, y, x): sort ours the same way.
    let (m, got_c, got_f) = (ws[0], gpu.download::<i32>(&ct).unwrap(), gpu.download::<f32>(&ft).unwrap());
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by_key(|&v| got_c[4 * v..4 * v + 4].to_vec());
    let sorted_c: Vec<i32> = order.iter().flat_map(|&v| got_c[4 * v..4 * v + 4].to_vec()).collect();
    assert_eq!(sorted_c, want_coords);
    let sorted_f: Vec<f32> = order.iter().flat_map(|&v| got_f[c * v..c * v + c].to_vec()).collect();
    assert_eq!(sorted_f, want_feats, "features move bit for bit");
    // The existing voxels keep their rows and the new ones follow in raster order.
    assert_eq!(&got_c[..4 * n], &coords[..]);
    let new_cells: Vec<i32> = (n..m).map(|v| got_c[4 * v + 2] * hw[1] as i32 + got_c[4 * v + 3]).collect();
    assert!(new_cells.windows(2).all(|w| w[0] < w[1]), "raster order: {new_cells:?}");
}

#[test]
fn logit_bound_is_the_sigmoid_decision() {
    use bevdilation::ops::svdb_dilate::logit_bound;
    for t in [0.4f32, 0.5, 0.0, 0.999, 1e-6] {
        let b = logit_bound(t);
        let below = f32::from_bits(if b > 0.0 { b.to_bits() - 1 } else { b.to_bits() + 1 });
        assert!(reference::foreground(b, t as f64) && !reference::foreground(below, t as f64), "{t}: {b}");
    }
    assert!(logit_bound(1.0).is_nan() && logit_bound(f32::NAN).is_nan());
    assert_eq!(logit_bound(-0.5), f32::NEG_INFINITY);
}
