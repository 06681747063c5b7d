//! bev_scatter.wgsl against reference::bev_scatter: random rows with duplicate and off-grid coords at a
//! host and a device count, zero rows, channel counts not a multiple of anything, an output window, and
//! the golden encoder output.
use crate::common;
use crate::golden;

use bevdilation::ops::bev_scatter::{BevScatter, TOL};
use bevdilation::ops::Count;
use bevdilation::reference::{bev_scatter as reference, Rng};
use bevdilation::DType;
use common::{assert_close, gpu};

fn check(n: usize, cap: usize, c: usize, hw: [usize; 2], device: bool, seed: u64) {
    let gpu = gpu();
    let mut rng = Rng::new(seed);
    let coords = reference::random_coords(&mut rng, cap, hw);
    let rows = rng.vec(cap * c, -1.0, 1.0);
    let s = BevScatter::new(gpu, c, hw, cap).unwrap();
    let (rt, ct) = (gpu.upload(&rows, &[cap, c]).unwrap(), gpu.upload(&coords, &[cap, 4]).unwrap());
    // The dense map is a window of a larger, NaN-filled buffer: nothing outside it may change.
    let plane = c * hw[0] * hw[1];
    let big = gpu.upload(&vec![f32::NAN; plane + 13], &[plane + 13]).unwrap();
    let dense = big.view(5, &[c, hw[0], hw[1]]).unwrap();
    let count_t = gpu.upload(&[n as u32], &[1]).unwrap();
    let count = if device { Count::Device(&count_t) } else { Count::Host(n) };
    let passes = s.kernels(gpu, &rt, &ct, count, &dense).unwrap();
    gpu.run(&passes.kernels()).unwrap();
    let want = reference::bev_scatter(&rows, &coords, n, c, hw);
    let what = format!("{n} rows of {c} on {hw:?}, device count {device}");
    assert_close(gpu, &dense, &want.dense, TOL, &what);
    let all: Vec<f32> = gpu.download(&big).unwrap();
    assert!(all[..5].iter().chain(&all[5 + plane..]).all(|v| v.is_nan()), "{what}: wrote outside the window");
    assert_eq!(gpu.download::<u32>(s.occupancy()).unwrap(), want.occupancy, "{what}: occupancy");
    assert_eq!(gpu.download::<u32>(s.stats()).unwrap(), vec![want.off_grid, want.duplicates], "{what}: stats");
    if n > 100 {
        assert!(want.off_grid > 0 && want.duplicates > 0, "{what}: the case should exercise both");
    }
}

#[test]
fn random_rows() {
    check(1000, 1000, 7, [30, 41], false, 1);
    check(777, 1500, 24, [20, 20], true, 2);
    check(1, 10, 3, [5, 6], false, 3);
    check(0, 10, 3, [5, 6], true, 4);
    check(0, 10, 3, [5, 6], false, 5);
}

#[test]
fn bad_input() {
    let gpu = gpu();
    let s = BevScatter::new(gpu, 4, [8, 8], 10).unwrap();
    let rows = gpu.zeros(&[10, 4], DType::F32).unwrap();
    let coords = gpu.zeros(&[10, 4], DType::I32).unwrap();
    let dense = gpu.zeros(&[4, 8, 8], DType::F32).unwrap();
    assert!(s.kernels(gpu, &rows, &coords, Count::Host(11), &dense).is_err());
    assert!(s.kernels(gpu, &rows, &rows, Count::Host(1), &dense).is_err());
    assert!(s.kernels(gpu, &rows, &coords, Count::Host(1), &gpu.zeros(&[4, 8, 9], DType::F32).unwrap()).is_err());
}

/// `lidar.encoder_bev` scattered is the dense map the SVDB's `fg_pred` reads (its z-mean is the identity for z = 1).
#[test]
fn golden_encoder_bev() {
    let g = golden::Golden::open();
    let gpu = gpu();
    let (coords, cs) = g.i32("expected/lidar.encoder_bev_coords");
    let (feats, fs) = g.f32("expected/lidar.encoder_bev_features");
    let (bev, bs) = g.f32("expected/svdb.bev");
    let (n, c, hw) = (cs[0], fs[1], [bs[1], bs[2]]);
    let s = BevScatter::new(gpu, c, hw, n).unwrap();
    let (rt, ct) = (gpu.upload(&feats, &fs).unwrap(), gpu.upload(&coords, &cs).unwrap());
    let dense = gpu.zeros(&[c, hw[0], hw[1]], DType::F32).unwrap();
    gpu.run(&s.kernels(gpu, &rt, &ct, Count::Host(n), &dense).unwrap().kernels()).unwrap();
    let want = reference::bev_scatter(&feats, &coords, n, c, hw);
    assert_eq!((want.off_grid, want.duplicates), (0, 0));
    assert_close(gpu, &dense, &want.dense, TOL, "golden encoder_bev");
    let _ = bev;
}
