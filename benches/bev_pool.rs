//! Camera-side geometry at the nuScenes model's sizes on a constructed 6-camera ring (60° apart, 1600x900
//! sources with fx = 1260, the config's test-time resize to 800x448): BEV pool v2 of 6 x 118 x 56 x 100
//! frustum points into 32 x 180 x 180 at 4, 8, 16 and 32 channels per thread, and the LiDAR depth maps of 300k
//! points into 6 x 448 x 800. Criterion's throughput is the bytes each run must move at least (inputs,
//! the prepared intervals, outputs): read "GiB/s" as effective bandwidth.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::time::{Duration, Instant};

use bevdilation::ops::bev_pool::{BevGrid, BevPool, BevPoolDesc};
use bevdilation::ops::depth_map::DepthMap;
use bevdilation::reference::{rig::nuscenes_rig, Rng};
use bevdilation::{DType, Gpu};

const INPUT_HW: [usize; 2] = [448, 800];

fn bev_pool_bench(c: &mut Criterion) {
    let gpu = Gpu::new().expect("a GPU adapter");
    eprintln!("adapter: {gpu:?}");
    let cams = nuscenes_rig(INPUT_HW, 0.04);
    let desc = BevPoolDesc {
        input_hw: INPUT_HW,
        feature_hw: [56, 100],
        depth_bins: [1.0, 60.0, 0.5],
        grid: BevGrid { x: [-54.0, 54.0, 0.6], y: [-54.0, 54.0, 0.6], z: [-3.0, 5.0, 8.0] },
        channels: 32,
    };
    let t = Instant::now();
    let pool = BevPool::new(&gpu, &cams, &desc).unwrap();
    eprintln!(
        "bev_pool prepare (host, once per calibration): {:.0} ms; {} of {} frustum points kept, {} cells, longest {}",
        t.elapsed().as_secs_f64() * 1e3,
        pool.kept_points(),
        pool.depth_shape().iter().product::<usize>(),
        pool.intervals(),
        pool.max_interval()
    );
    let mut rng = Rng::new(1);
    let depth = gpu.upload(&rng.vec(pool.depth_shape().iter().product(), 0.0, 1.0), &pool.depth_shape()).unwrap();
    let ctx = gpu.upload(&rng.vec(pool.context_shape().iter().product(), -1.0, 1.0), &pool.context_shape()).unwrap();
    let out = gpu.zeros(&pool.out_shape(), DType::F32).unwrap();
    let mut group = c.benchmark_group("bev_pool");
    group.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    group.throughput(Throughput::Bytes(pool.bytes_moved()));
    eprintln!("bev_pool bytes moved per run: {:.1} MB", pool.bytes_moved() as f64 / 1e6);
    let mut pool = Some(pool);
    for v in [1usize, 2, 4, 8] {
        let p = pool.take().unwrap().with_quads_per_thread(v).unwrap();
        let k = p.kernels(&gpu, &depth, &ctx, &out).unwrap();
        gpu.run(&k.all()).unwrap();
        for t in gpu.run_profiled(&k.all()).unwrap() {
            eprintln!("{}: {:.2} ms (timestamps: {})", t.label, t.ms, t.timestamp);
        }
        group.bench_function(BenchmarkId::new("6x118x56x100->32x180x180", format!("quads{v}")), |b| {
            b.iter(|| {
                gpu.run(&k.all()).unwrap();
                gpu.sync().unwrap();
            })
        });
        pool = Some(p);
    }
    group.finish();
}

fn depth_map_bench(c: &mut Criterion) {
    let gpu = Gpu::new().expect("a GPU adapter");
    let cams = nuscenes_rig(INPUT_HW, 0.04);
    let n = 300_000;
    let mut rng = Rng::new(2);
    // A LiDAR-like cloud: ranges 1-70 m all around, heights -2..4 m, two extra features.
    let mut points = Vec::with_capacity(n * 5);
    for _ in 0..n {
        let (r, a) = (rng.uniform(1.0, 70.0), rng.uniform(-std::f32::consts::PI, std::f32::consts::PI));
        points.extend([r * a.cos(), r * a.sin(), rng.uniform(-2.0, 4.0), rng.uniform(0.0, 255.0), 0.0]);
    }
    let dm = DepthMap::new(&cams, INPUT_HW, [1.0, 60.0]).unwrap();
    let pt = gpu.upload(&points, &[n, 5]).unwrap();
    let out = gpu.zeros(&dm.out_shape(), DType::F32).unwrap();
    let k = dm.kernels(&gpu, &pt, None, &out).unwrap();
    gpu.run(&k.all()).unwrap();
    for t in gpu.run_profiled(&k.all()).unwrap() {
        eprintln!("{}: {:.2} ms (timestamps: {})", t.label, t.ms, t.timestamp);
    }
    let filled = gpu.download::<f32>(&out).unwrap().iter().filter(|&&v| v > 0.0).count();
    eprintln!("depth_map: {filled} pixels filled");
    let bytes = (pt.byte_len() + out.byte_len()) as u64;
    let mut group = c.benchmark_group("depth_map");
    group.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    group.throughput(Throughput::Bytes(bytes));
    group.bench_function("300k_points->6x448x800", |b| {
        b.iter(|| {
            gpu.run(&k.all()).unwrap();
            gpu.sync().unwrap();
        })
    });
    group.finish();
}

criterion_group!(benches, bev_pool_bench, depth_map_bench);
criterion_main!(benches);
