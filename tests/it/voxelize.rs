//! voxelize.wgsl with its sorts against reference::voxelize: random clouds (clustered voxels over
//! max_points_per_voxel, points outside the range, NaN/Inf), zero points, one voxel holding everything,
//! points exactly on the range bounds and on voxel edges, more voxels than max_voxels, duplicates, a
//! device point count, bit-identical reruns, bad input, and the golden case.
use crate::common;
use crate::golden;

use bevdilation::model::config::Config;
use bevdilation::ops::voxelize::{VoxelStats, Voxelize, VoxelizeDesc};
use bevdilation::ops::Count;
use bevdilation::reference::{voxelize as reference, Rng, Tol};
use common::{assert_close, gpu};

fn desc(max_points: usize, max_voxels: usize) -> VoxelizeDesc {
    VoxelizeDesc {
        range_min: [-4.0, -6.0, -1.0],
        range_max: [4.0, 6.0, 3.0],
        voxel_size: [0.25, 0.5, 0.5],
        grid_xyz: [32, 24, 8],
        features: 5,
        max_points_per_voxel: max_points,
        max_voxels,
    }
}

/// Voxelizes `pts` on the GPU (outputs pre-filled with garbage by an earlier run of other points) and
/// checks everything against the reference; returns the counters.
fn check(d: &VoxelizeDesc, pts: &[f32], what: &str) -> VoxelStats {
    let gpu = gpu();
    let n = pts.len() / d.features;
    let vox = Voxelize::new(gpu, d, n.max(1) + 7).unwrap();
    // Garbage first: a run over other points must leave no trace.
    let junk = reference::random_points(&mut Rng::new(99), n.max(1) + 7, d);
    let jt = gpu.upload(&junk, &[n.max(1) + 7, d.features]).unwrap();
    gpu.run(&vox.kernels(gpu, &jt, Count::Host(n.max(1) + 7)).unwrap().kernels()).unwrap();
    let pt = gpu.upload(&pts.iter().copied().chain([7.0; 35]).collect::<Vec<f32>>(), &[n + 7, d.features]).unwrap();
    gpu.run(&vox.kernels(gpu, &pt, Count::Host(n)).unwrap().kernels()).unwrap();
    let want = reference::voxelize(pts, d);
    let stats = vox.read_stats(gpu).unwrap();
    assert_eq!(stats, want.stats, "{what}: counters");
    assert_eq!(gpu.download::<i32>(vox.coords()).unwrap(), want.coords_padded(d), "{what}: coords");
    assert_eq!(gpu.download::<u32>(vox.num_points()).unwrap(), want.num_points_padded(d), "{what}: num_points");
    assert_close(gpu, vox.features(), &want.features_padded(d), reference::TOL, &format!("{what}: features"));
    assert_eq!(gpu.download::<u32>(&vox.count()).unwrap(), vec![want.stats.voxels], "{what}: device count");
    stats
}

#[test]
fn random_clouds() {
    for (n, maxp, maxv, seed) in [(1, 10, 100, 1), (300, 3, 1000, 2), (5000, 10, 6144, 3), (4099, 1, 6144, 4)] {
        let d = desc(maxp, maxv);
        let pts = reference::random_points(&mut Rng::new(seed), n, &d);
        let s = check(&d, &pts, &format!("{n} random points"));
        assert_eq!(s.points_in_range + s.outside_range + s.non_finite, n as u32);
        if n > 1000 {
            assert!(s.points_over_max_per_voxel > 0 && s.non_finite > 0 && s.outside_range > 0, "{s:?}");
        }
    }
}

#[test]
fn zero_points() {
    let s = check(&desc(10, 100), &[], "zero points");
    assert_eq!(s, VoxelStats::default());
}

#[test]
fn everything_in_one_voxel() {
    let d = desc(10, 100);
    let mut rng = Rng::new(5);
    // 37 points inside voxel (x 5, y 7, z 3): [-2.75, -2.5) x [-2.5, -2.0) x [0.5, 1.0).
    let pts: Vec<f32> = (0..37)
        .flat_map(|_| {
            [rng.uniform(-2.74, -2.51), rng.uniform(-2.49, -2.01), rng.uniform(0.51, 0.99), rng.uniform(0.0, 1.0), 0.5]
        })
        .collect();
    let s = check(&d, &pts, "one voxel");
    assert_eq!((s.voxels, s.points_over_max_per_voxel), (1, 27));
}

#[test]
fn exact_bounds_and_voxel_edges() {
    let d = desc(10, 1000);
    // Exactly representable: p = min (dropped), p = max (dropped), voxel edges (the upper voxel), and
    // the largest floats below max.
    let below = |v: f32| f32::from_bits(v.to_bits() - 1);
    let rows: Vec<[f32; 3]> = vec![
        [-4.0, 0.1, 0.1],
        [4.0, 0.1, 0.1],
        [0.1, -6.0, 0.1],
        [0.1, 6.0, 0.1],
        [0.1, 0.1, -1.0],
        [0.1, 0.1, 3.0],
        [0.0, 0.0, 0.0],
        [0.25, 0.5, 0.5],
        [-3.75, -5.5, -0.5],
        // (below(4) + 4) rounds to 8 in f32: x = 32 is off the grid, dropped as mmcv's voxelizer does.
        [below(4.0), 0.1, 0.1],
        [0.1, 0.1, below(3.0)],
        [-3.999, -5.999, -0.999],
    ];
    let pts: Vec<f32> = rows.iter().flat_map(|r| [r[0], r[1], r[2], 1.0, 2.0]).collect();
    let s = check(&d, &pts, "bounds");
    assert_eq!((s.outside_range, s.voxels), (7, 5));
    let want = reference::voxelize(&pts, &d);
    assert_eq!(want.coords[0], [0, 2, 12, 16]);
    assert_eq!(want.coords[1], [0, 3, 13, 17]);
    assert_eq!(want.coords[3], [0, 7, 12, 16]);
    assert_eq!(want.coords[4], [0, 0, 0, 0]);
}

#[test]
fn more_voxels_than_max_voxels() {
    let d = desc(2, 50);
    let pts = reference::random_points(&mut Rng::new(6), 3000, &d);
    let s = check(&d, &pts, "over capacity");
    assert_eq!(s.voxels, 50);
    assert!(s.voxels_over_capacity > 100 && s.points_in_dropped_voxels > s.voxels_over_capacity, "{s:?}");
    assert_eq!(s.distinct_voxels, s.voxels + s.voxels_over_capacity);
}

#[test]
fn non_finite_and_duplicate_points() {
    let d = desc(3, 100);
    let mut pts = Vec::new();
    for (i, v) in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -f32::NAN].into_iter().enumerate() {
        let mut r = [1.1, 1.2, 1.3, 0.0, 0.0];
        r[i % 3] = v;
        pts.extend(r);
        pts.extend([1.1, 1.2, 1.3, i as f32, 1.0]); // duplicates of one position
    }
    // A NaN or infinite intensity or time lag drops the point too: kept, it would poison its voxel's
    // mean (the original keeps it), and through the sparse convolutions its whole neighbourhood.
    pts.extend([-1.1, -1.2, 1.3, f32::NAN, 0.0]);
    pts.extend([-1.1, -1.2, 1.3, 0.0, f32::INFINITY]);
    let s = check(&d, &pts, "non-finite");
    assert_eq!((s.non_finite, s.voxels, s.points_over_max_per_voxel), (6, 1, 1));
}

#[test]
fn device_count_and_bitwise_reruns() {
    let gpu = gpu();
    let d = desc(4, 2000);
    let n = 6000;
    let pts = reference::random_points(&mut Rng::new(7), n, &d);
    let vox = Voxelize::new(gpu, &d, n).unwrap();
    let pt = gpu.upload(&pts, &[n, d.features]).unwrap();
    let used = 4321;
    let count = gpu.upload(&[0u32, used as u32], &[2]).unwrap().view(1, &[1]).unwrap();
    let passes = vox.kernels(gpu, &pt, Count::Device(&count)).unwrap();
    let want = reference::voxelize(&pts[..used * d.features], &d);
    let mut first = None;
    for _ in 0..2 {
        gpu.run(&passes.kernels()).unwrap();
        let got = (
            gpu.download::<i32>(vox.coords()).unwrap(),
            gpu.download::<f32>(vox.features()).unwrap().iter().map(|v| v.to_bits()).collect::<Vec<u32>>(),
            gpu.download::<u32>(vox.num_points()).unwrap(),
            vox.read_stats(gpu).unwrap(),
        );
        assert_eq!(got.3, want.stats);
        assert_eq!(got.0, want.coords_padded(&d));
        if let Some(f) = &first {
            assert_eq!(f, &got, "reruns must be bit-identical");
        }
        first = Some(got);
    }
}

#[test]
fn bad_input() {
    let gpu = gpu();
    let d = desc(4, 10);
    let vox = Voxelize::new(gpu, &d, 100).unwrap();
    let wrong = gpu.zeros(&[100, 4], bevdilation::DType::F32).unwrap();
    assert!(vox.kernels(gpu, &wrong, Count::Host(10)).is_err());
    let pts = gpu.zeros(&[100, 5], bevdilation::DType::F32).unwrap();
    assert!(vox.kernels(gpu, &pts, Count::Host(101)).is_err());
    let mut bad = d.clone();
    bad.voxel_size[1] = 0.0;
    assert!(Voxelize::new(gpu, &bad, 10).is_err());
}

#[test]
fn golden_tiny() {
    let g = golden::Golden::open();
    let gpu = gpu();
    let config = Config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/bevdilation-tiny.json")).unwrap();
    let d = VoxelizeDesc::from_config(&config);
    let (pts, shape) = g.f32("inputs/points");
    let vox = Voxelize::new(gpu, &d, shape[0]).unwrap();
    let pt = gpu.upload(&pts, &shape).unwrap();
    gpu.run(&vox.kernels(gpu, &pt, Count::Host(shape[0])).unwrap().kernels()).unwrap();
    let stats = vox.read_stats(gpu).unwrap();
    let (want_coords, cs) = g.i32("expected/lidar.voxel_coords");
    let (want_feats, _) = g.f32("expected/lidar.voxel_features");
    let (want_num, _) = g.i32("expected/lidar.voxel_num_points");
    let (in_range, _) = g.i32("expected/lidar.points_in_range");
    assert_eq!(stats.points_in_range as i32, in_range[0]);
    let m = stats.voxels as usize;
    assert_eq!(m, cs[0], "voxel count");
    let coords = gpu.download::<i32>(vox.coords()).unwrap();
    let feats = gpu.download::<f32>(vox.features()).unwrap();
    let num = gpu.download::<u32>(vox.num_points()).unwrap();
    // The golden voxels are sorted by (b, z, y, x): sort ours the same way.
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by_key(|&v| [coords[4 * v], coords[4 * v + 1], coords[4 * v + 2], coords[4 * v + 3]]);
    let f = d.features;
    let got_coords: Vec<i32> = order.iter().flat_map(|&v| coords[4 * v..4 * v + 4].to_vec()).collect();
    assert_eq!(got_coords, want_coords);
    let got_num: Vec<i32> = order.iter().map(|&v| num[v] as i32).collect();
    assert_eq!(got_num, want_num);
    let got_feats: Vec<f32> = order.iter().flat_map(|&v| feats[f * v..f * v + f].to_vec()).collect();
    let worst = bevdilation::reference::compare(&got_feats, &want_feats, Tol { abs: 1e-6, rel: 1e-6 }).unwrap();
    assert!(worst.ratio <= 1.0, "golden features: {worst:?}");
}
