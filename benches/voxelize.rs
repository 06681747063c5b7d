//! Hard voxelization + mean VFE at the nuScenes size (`cargo bench --bench voxelize`): 300k points
//! (10 merged sweeps) into the 1440 x 1440 x 40 grid of `configs/bevdilation-nuscenes.json`, with up to
//! 160000 voxels of at most 10 points. Points: a ground disc denser near the sensor plus object
//! clusters, about 2 % outside the range. Timed: submit + wait of all the kernels (the points are
//! uploaded once). Reports points/s; the summary prints the voxel count and the CPU twin's rate.

use std::time::{Duration, Instant};

use bevdilation::model::config::Config;
use bevdilation::ops::voxelize::{Voxelize, VoxelizeDesc};
use bevdilation::ops::Count;
use bevdilation::reference::{voxelize as reference, Rng};
use bevdilation::Gpu;
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

const N: usize = 300_000;

fn gpu() -> &'static Gpu {
    static GPU: std::sync::OnceLock<Gpu> = std::sync::OnceLock::new();
    GPU.get_or_init(|| Gpu::new().expect("a GPU adapter (install mesa-vulkan-drivers for lavapipe)"))
}

fn desc() -> VoxelizeDesc {
    let config = Config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/bevdilation-nuscenes.json")).unwrap();
    VoxelizeDesc::from_config(&config)
}

/// A LiDAR-like cloud: 80 % ground (radius concentrated near the sensor, as ring spacing grows with range), 20 % in 60 object clusters.
fn cloud(n: usize) -> Vec<f32> {
    let mut rng = Rng::new(1);
    let centres: Vec<[f32; 2]> = (0..60).map(|_| [rng.uniform(-50.0, 50.0), rng.uniform(-50.0, 50.0)]).collect();
    let mut out = Vec::with_capacity(5 * n);
    for i in 0..n {
        let (x, y, z) = if rng.below(5) > 0 {
            let r = 1.0 + 53.0 * rng.uniform(0.0, 1.0).powi(3);
            let a = rng.uniform(0.0, std::f32::consts::TAU);
            (r * a.cos(), r * a.sin(), -1.8 + rng.uniform(-0.05, 0.05))
        } else {
            let c = centres[rng.below(60) as usize];
            (c[0] + rng.uniform(-2.0, 2.0), c[1] + rng.uniform(-1.0, 1.0), rng.uniform(-1.8, 0.2))
        };
        out.extend([x, y, z, rng.uniform(0.0, 255.0), (i % 10) as f32 * 0.05]);
    }
    out
}

fn bench(c: &mut Criterion) {
    let gpu = gpu();
    let d = desc();
    let pts = cloud(N);
    let vox = Voxelize::new(gpu, &d, N).unwrap();
    let pt = gpu.upload(&pts, &[N, 5]).unwrap();
    let passes = vox.kernels(gpu, &pt, Count::Host(N)).unwrap();
    let run = || {
        gpu.sync().unwrap();
        let t = Instant::now();
        gpu.run(&passes.kernels()).unwrap();
        gpu.sync().unwrap();
        t.elapsed()
    };
    run(); // compiles the pipelines
    let mut group = c.benchmark_group("voxelize");
    group.sample_size(10).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(5));
    group.throughput(Throughput::Elements(N as u64));
    group.bench_function(BenchmarkId::new("gpu_nuscenes_grid", N), |b| {
        b.iter_custom(|iters| (0..iters).map(|_| run()).sum())
    });
    group.finish();

    let mut t: Vec<f64> = (0..5).map(|_| run().as_secs_f64()).collect();
    t.sort_by(f64::total_cmp);
    let s = vox.read_stats(gpu).unwrap();
    let t0 = Instant::now();
    let want = reference::voxelize(&pts, &d);
    let cpu = t0.elapsed().as_secs_f64();
    assert_eq!(want.stats, s);
    println!(
        "\nSummary ({}): {N} points -> {} voxels ({} in range, {} over 10 per voxel, {} voxels over capacity): \
         GPU median of 5 {:.1} ms = {:.1} Mpoints/s; CPU twin (one core, HashMap) {:.1} ms = {:.1} Mpoints/s",
        gpu.info().name,
        s.voxels,
        s.points_in_range,
        s.points_over_max_per_voxel,
        s.voxels_over_capacity,
        t[2] * 1e3,
        N as f64 / t[2] / 1e6,
        cpu * 1e3,
        N as f64 / cpu / 1e6
    );
    let times = gpu.run_profiled(&passes.kernels()).unwrap();
    let mut by_stage: Vec<(String, f64)> = Vec::new();
    for k in times {
        let stage = k.label.split('.').take(2).collect::<Vec<_>>().join(".");
        match by_stage.iter_mut().find(|(s, _)| *s == stage) {
            Some(e) => e.1 += k.ms,
            None => by_stage.push((stage, k.ms)),
        }
    }
    let line: Vec<String> = by_stage.iter().map(|(s, ms)| format!("{s} {ms:.2}")).collect();
    println!("  per kernel group, ms (one kernel per submission, so with submit overheads): {}", line.join(", "));
}

criterion_group!(benches, bench);
criterion_main!(benches);
