//! bev_pool.wgsl with BevPool's host-side intervals against reference::bev_pool: random rigs at every
//! channel grouping (channel counts not a multiple of the group), truncation toward zero at the lower
//! bounds on an exact rig, a frustum entirely outside the grid, a camera seeing nothing of the grid,
//! windows, bad input, and the golden case.
use crate::common;
use crate::golden;

use bevdilation::calib::CameraCalib;
use bevdilation::ops::bev_pool::{linspace_f32, tolerance, BevGrid, BevPool, BevPoolDesc};
use bevdilation::reference::{bev_pool as reference, rig::random_rig, Rng};
use bevdilation::DType;
use common::{assert_close, gpu};

fn desc(channels: usize) -> BevPoolDesc {
    BevPoolDesc {
        input_hw: [48, 80],
        feature_hw: [6, 10],
        depth_bins: [1.0, 20.0, 1.5],
        grid: BevGrid { x: [-20.0, 20.0, 1.0], y: [-16.0, 16.0, 0.8], z: [-3.0, 5.0, 8.0] },
        channels,
    }
}

/// Runs the pool on random inputs (output pre-filled with garbage) and compares with the reference.
fn check(cams: &[CameraCalib], d: &BevPoolDesc, quads: Option<usize>, seed: u64) -> BevPool {
    let gpu = gpu();
    let mut rng = Rng::new(seed);
    let mut pool = BevPool::new(gpu, cams, d).unwrap();
    if let Some(v) = quads {
        pool = pool.with_quads_per_thread(v).unwrap();
    }
    let depth = rng.vec(pool.depth_shape().iter().product(), 0.0, 1.0);
    let ctx = rng.vec(pool.context_shape().iter().product(), -1.0, 1.0);
    let (dt, ct) = (gpu.upload(&depth, &pool.depth_shape()).unwrap(), gpu.upload(&ctx, &pool.context_shape()).unwrap());
    let out = gpu.upload(&vec![f32::NAN; pool.out_shape().iter().product()], &pool.out_shape()).unwrap();
    gpu.run(&pool.kernels(gpu, &dt, &ct, &out).unwrap().all()).unwrap();
    let want = reference::bev_pool(cams, d, &depth, &ctx);
    assert_close(
        gpu,
        &out,
        &want,
        tolerance(pool.max_interval()),
        &format!("{} cams, C {}, quads per thread {quads:?}", cams.len(), d.channels),
    );
    // The host-side intervals agree with the reference's cell map.
    let cells = reference::frustum_cells(cams, d);
    let mut distinct: Vec<usize> = cells.iter().flatten().copied().collect();
    assert_eq!(pool.kept_points(), distinct.len(), "kept frustum points");
    distinct.sort();
    distinct.dedup();
    assert_eq!(pool.intervals(), distinct.len(), "intervals");
    pool
}

#[test]
fn random_rigs_every_channel_grouping() {
    let mut rng = Rng::new(1);
    // Channel counts around the quads and the per-thread groups (padding channels and quads).
    for (ncam, c, v) in
        [(3, 5, None), (2, 13, Some(1)), (2, 13, Some(3)), (1, 32, Some(8)), (4, 3, Some(2)), (2, 40, None)]
    {
        let d = desc(c);
        let cams = random_rig(&mut rng, ncam, d.input_hw);
        let pool = check(&cams, &d, v, c as u64);
        let frustum: usize = pool.depth_shape().iter().product();
        let (kept, longest) = (pool.kept_points(), pool.max_interval());
        assert!(3 * kept > frustum && longest > 3, "the rig should fill the grid: {kept} of {frustum}, {longest}");
    }
}

/// Camera at the ego origin looking along +x, `K = I`, one feature pixel (u = v = 0): frustum point k
/// lies at ego `(d_k, 0, 0)`.
#[test]
fn truncation_toward_zero_at_the_lower_bound() {
    let gpu = gpu();
    let cam = CameraCalib {
        intrinsics: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        sensor2ego: [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]],
        post_rot: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        post_tran: [0.0; 3],
    };
    // d = 0.25, 0.75, ..., 2.75; x cells of width 1 from 0.5: (d - 0.5) = -0.25 truncates to cell 0
    // (a floor would drop it), 2.25 is past the 2 cells. y: (0 + 1)/1 = cell 1 of 2; z: 0.5 -> 0.
    let d = BevPoolDesc {
        input_hw: [1, 1],
        feature_hw: [1, 1],
        depth_bins: [0.25, 3.0, 0.5],
        grid: BevGrid { x: [0.5, 2.5, 1.0], y: [-1.0, 1.0, 1.0], z: [-1.0, 1.0, 2.0] },
        channels: 2,
    };
    let pool = BevPool::new(gpu, &[cam], &d).unwrap();
    assert_eq!((pool.kept_points(), pool.intervals(), pool.max_interval()), (5, 2, 3));
    let depth = [1.0f32, 2.0, 4.0, 8.0, 16.0, 32.0];
    let ctx = [1.0f32, -0.5];
    let (dt, ct) = (gpu.upload(&depth, &[1, 6, 1, 1]).unwrap(), gpu.upload(&ctx, &[1, 2, 1, 1]).unwrap());
    let out = gpu.zeros(&[2, 2, 2], DType::F32).unwrap();
    gpu.run(&pool.kernels(gpu, &dt, &ct, &out).unwrap().all()).unwrap();
    // [c][y][x]: cell (x 0, y 1) gets bins 0..3 (7), cell (x 1, y 1) bins 3, 4 (24).
    let want = [0.0, 0.0, 7.0, 24.0, 0.0, 0.0, -3.5, -12.0];
    assert_close(gpu, &out, &want, bevdilation::reference::Tol { abs: 0.0, rel: 0.0 }, "truncation");
    assert_eq!(reference::bev_pool(&[cam], &d, &depth, &ctx), want);
}

#[test]
fn frustum_outside_the_grid_gives_zeros() {
    let gpu = gpu();
    let mut rng = Rng::new(2);
    let mut d = desc(4);
    d.grid.x = [1000.0, 1010.0, 1.0];
    let cams = random_rig(&mut rng, 2, d.input_hw);
    let pool = check(&cams, &d, None, 3);
    assert_eq!((pool.kept_points(), pool.intervals()), (0, 0));
    // And a whole frame of garbage-filled output comes back all zero.
    let out = gpu.upload(&vec![5.0f32; pool.out_shape().iter().product()], &pool.out_shape()).unwrap();
    let dt = gpu.zeros(&pool.depth_shape(), DType::F32).unwrap();
    let ct = gpu.zeros(&pool.context_shape(), DType::F32).unwrap();
    gpu.run(&pool.kernels(gpu, &dt, &ct, &out).unwrap().all()).unwrap();
    assert!(gpu.download::<f32>(&out).unwrap().iter().all(|&v| v == 0.0));
}

#[test]
fn a_camera_that_sees_nothing_of_the_grid() {
    let mut rng = Rng::new(4);
    let d = desc(6);
    let mut cams = random_rig(&mut rng, 3, d.input_hw);
    cams[2].sensor2ego[0][3] = 500.0;
    let n_before = BevPool::new(gpu(), &cams[..2], &d).unwrap().kept_points();
    let pool = check(&cams, &d, Some(3), 5);
    assert_eq!(pool.kept_points(), n_before, "the far camera adds no point");
}

#[test]
fn windows_of_larger_buffers() {
    let gpu = gpu();
    let mut rng = Rng::new(6);
    let d = desc(3);
    let cams = random_rig(&mut rng, 2, d.input_hw);
    let pool = BevPool::new(gpu, &cams, &d).unwrap();
    let (nd, nc, no) = (
        pool.depth_shape().iter().product::<usize>(),
        pool.context_shape().iter().product::<usize>(),
        pool.out_shape().iter().product::<usize>(),
    );
    let depth = rng.vec(nd + 7, 0.0, 1.0);
    let ctx = rng.vec(nc + 3, -1.0, 1.0);
    let (dt, ct) = (gpu.upload(&depth, &[nd + 7]).unwrap(), gpu.upload(&ctx, &[nc + 3]).unwrap());
    let ot = gpu.upload(&vec![9.0f32; no + 11], &[no + 11]).unwrap();
    let k = pool
        .kernels(
            gpu,
            &dt.view(7, &pool.depth_shape()).unwrap(),
            &ct.view(3, &pool.context_shape()).unwrap(),
            &ot.view(5, &pool.out_shape()).unwrap(),
        )
        .unwrap();
    gpu.run(&k.all()).unwrap();
    let mut want = vec![9.0f32; no + 11];
    want[5..5 + no].copy_from_slice(&reference::bev_pool(&cams, &d, &depth[7..], &ctx[3..]));
    assert_close(gpu, &ot, &want, tolerance(pool.max_interval()), "windows");
}

#[test]
fn linspace_matches_torch_float32() {
    // torch.linspace(0, 799, 100, dtype=float32): step 8.070707..., the second half counted from the end.
    assert_eq!(linspace_f32(0.0, 799.0, 100, 0), 0.0);
    assert_eq!(linspace_f32(0.0, 799.0, 100, 99), 799.0);
    let step = 799.0f32 / 99.0;
    assert_eq!(linspace_f32(0.0, 799.0, 100, 49), step * 49.0);
    assert_eq!(linspace_f32(0.0, 799.0, 100, 50), 799.0 - step * 49.0);
    assert_eq!(linspace_f32(3.0, 3.0, 1, 0), 3.0);
}

#[test]
fn bad_input_is_an_error() {
    let gpu = gpu();
    let mut rng = Rng::new(7);
    let d = desc(4);
    let cams = random_rig(&mut rng, 2, d.input_hw);
    assert!(BevPool::new(gpu, &[], &d).is_err(), "no cameras");
    let mut bad = d;
    bad.grid.z = [-3.0, 5.0, 4.0];
    assert!(BevPool::new(gpu, &cams, &bad).is_err(), "two z cells");
    let mut bad = d;
    bad.depth_bins = [5.0, 1.0, 0.5];
    assert!(BevPool::new(gpu, &cams, &bad).is_err(), "empty depth range");
    let mut bad = d;
    bad.channels = 0;
    assert!(BevPool::new(gpu, &cams, &bad).is_err(), "no channels");
    let mut sing = cams.clone();
    sing[1].post_rot[0] = [0.0; 3];
    assert!(BevPool::new(gpu, &sing, &d).is_err(), "singular post_rot");
    let pool = BevPool::new(gpu, &cams, &d).unwrap();
    assert!(BevPool::new(gpu, &cams, &d).unwrap().with_quads_per_thread(9).is_err());
    assert!(BevPool::new(gpu, &cams, &d).unwrap().with_quads_per_thread(0).is_err());
    let dt = gpu.zeros(&pool.depth_shape(), DType::F32).unwrap();
    let ct = gpu.zeros(&pool.context_shape(), DType::F32).unwrap();
    let out = gpu.zeros(&pool.out_shape(), DType::F32).unwrap();
    assert!(pool.kernels(gpu, &dt, &ct, &out).is_ok());
    assert!(pool.kernels(gpu, &ct, &dt, &out).is_err(), "swapped inputs");
    assert!(pool.kernels(gpu, &dt, &ct, &gpu.zeros(&[4, 40, 41], DType::F32).unwrap()).is_err(), "output shape");
    assert!(pool.kernels(gpu, &dt, &gpu.zeros(&pool.context_shape(), DType::U32).unwrap(), &out).is_err(), "u32");
}

#[test]
fn golden_tiny_case() {
    let g = golden::Golden::open();
    let gpu = gpu();
    let cams = g.cameras(); // identity ego poses: sensor2keyego = sensor2ego
    let (depth, ds) = g.f32("expected/img.depth_prob");
    let (ctx, cs) = g.f32("expected/img.context");
    let (want, _) = g.f32("expected/img.bev");
    // tiny config: input 64x160, depth bins [1, 13, 1], grid x/y [-12.8, 12.8, 1.6], z [-3, 5, 8], 8 channels.
    let d = BevPoolDesc {
        input_hw: [64, 160],
        feature_hw: [ds[2], ds[3]],
        depth_bins: [1.0, 13.0, 1.0],
        grid: BevGrid { x: [-12.8, 12.8, 1.6], y: [-12.8, 12.8, 1.6], z: [-3.0, 5.0, 8.0] },
        channels: cs[1],
    };
    let pool = BevPool::new(gpu, &cams, &d).unwrap();
    let (dt, ct) = (gpu.upload(&depth, &ds).unwrap(), gpu.upload(&ctx, &cs).unwrap());
    let out = gpu.zeros(&pool.out_shape(), DType::F32).unwrap();
    gpu.run(&pool.kernels(gpu, &dt, &ct, &out).unwrap().all()).unwrap();
    // Sums of up to max_interval float32 products in another order than the original's.
    let tol = bevdilation::reference::Tol { abs: 1e-6, rel: 1e-5 };
    assert_close(gpu, &out, &want, tol, "golden img.bev");
    assert_close(gpu, &out, &reference::bev_pool(&cams, &d, &depth, &ctx), tolerance(pool.max_interval()), "reference");
}
