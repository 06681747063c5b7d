//! The nuScenes camera branch (6 cameras, 448x800 inputs, ResNet-50 + CustomFPN + depth net + BEV pool
//! into 32x180x180) with random weights (`Weights::random`: fan-in scaled so activations stay O(1)) on the
//! constructed 6-camera ring of benches/bev_pool.rs and 300k random points: milliseconds per stage
//! (summed over the cameras) from `gpu.run_profiled`, and the whole branch as one submission.

use criterion::{criterion_group, criterion_main, Criterion};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use bevdilation::model::camera::{CameraBranch, CameraRig};
use bevdilation::model::{Config, Weights};
use bevdilation::reference::{rig::nuscenes_rig, Rng};
use bevdilation::Gpu;

fn camera_bench(c: &mut Criterion) {
    let gpu = Gpu::new().expect("a GPU adapter");
    eprintln!("adapter: {gpu:?}");
    let cfg = Config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/bevdilation-nuscenes.json")).unwrap();
    let mut rng = Rng::new(5);
    let weights = Weights::random(&cfg, 5);
    let input_hw = cfg.camera.input_size_hw;
    let rig = CameraRig::new(&nuscenes_rig(input_hw, cfg.camera.resize_test), None).unwrap();
    let t = Instant::now();
    let branch = CameraBranch::new(&gpu, &cfg, &weights, &rig).unwrap();
    eprintln!(
        "camera branch build (fold, upload, allocate, BEV-pool intervals): {:.0} ms",
        t.elapsed().as_secs_f64() * 1e3
    );
    let images = rng.vec(branch.images.numel(), 0.0, 255.0);
    gpu.write(&branch.images, &images).unwrap();
    let n = 300_000;
    let mut points = Vec::with_capacity(n * 5);
    for _ in 0..n {
        let (r, a) = (rng.uniform(1.0, 70.0), rng.uniform(-std::f32::consts::PI, std::f32::consts::PI));
        points.extend([r * a.cos(), r * a.sin(), rng.uniform(-2.0, 4.0), rng.uniform(0.0, 255.0), 0.0]);
    }
    let pts = gpu.upload(&points, &[n, 5]).unwrap();
    let k = branch.kernels(&gpu, &pts, None).unwrap();
    let all = k.all();
    gpu.run(&all).unwrap();
    gpu.sync().unwrap();
    // Stage of every kernel, in the order of `all()`.
    let mut names: Vec<String> = Vec::new();
    for s in &k.stages {
        names.extend(std::iter::repeat_n(s.name.clone(), s.kernels.len()));
    }
    names.extend(std::iter::repeat_n("bev_pool".to_string(), 2));
    let times = gpu.run_profiled(&all).unwrap();
    let mut per_stage: BTreeMap<String, f64> = BTreeMap::new();
    for (name, t) in names.iter().zip(&times) {
        *per_stage.entry(name.clone()).or_default() += t.ms;
    }
    let ts = times.first().is_some_and(|t| t.timestamp);
    for (name, ms) in &per_stage {
        eprintln!("stage {name}: {ms:.1} ms");
    }
    eprintln!(
        "{} kernels, {:.1} ms in total (GPU timestamps: {ts}; without them each kernel is timed alone)",
        all.len(),
        times.iter().map(|t| t.ms).sum::<f64>()
    );
    if gpu.is_cpu() {
        // One frame takes over a minute on lavapipe: criterion's ten samples would take a quarter hour.
        eprintln!("CPU adapter: skipping the whole-branch criterion loop (the profile above is one frame)");
        return;
    }
    let mut group = c.benchmark_group("camera");
    group.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(10));
    group.bench_function("nuscenes 6x448x800 -> 32x180x180", |b| {
        b.iter(|| {
            gpu.run(&all).unwrap();
            gpu.sync().unwrap();
        })
    });
    group.finish();
}

criterion_group!(benches, camera_bench);
criterion_main!(benches);
