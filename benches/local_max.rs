//! The head's proposal path at the nuScenes size (`cargo bench --bench local_max`): 3x3 local-max
//! suppression of a 10 x 180 x 180 heatmap (classes 8, 9 skipped; `ops::local_max`), and bilinear
//! sampling of 6 cameras' 256 x 56 x 100 feature maps at 200 proposal points with the camera selection
//! rule (`ops::point_sample`). Timed: submit + wait of one prepared kernel; reports effective GB/s
//! (the heatmap read and written once; for sampling, 4 corners x 256 channels per point read).

use std::time::{Duration, Instant};

use bevdilation::ops::local_max::local_max;
use bevdilation::ops::point_sample::{PointSample, SampleLayout};
use bevdilation::reference::{point_sample as ref_sample, rig::random_rig, Rng};
use bevdilation::{DType, Gpu, Kernel};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

fn gpu() -> &'static Gpu {
    static GPU: std::sync::OnceLock<Gpu> = std::sync::OnceLock::new();
    GPU.get_or_init(|| Gpu::new().expect("a GPU adapter (install mesa-vulkan-drivers for lavapipe)"))
}

fn bench(c: &mut Criterion) {
    let gpu = gpu();
    let mut rng = Rng::new(3);
    let (k, y, x) = (10, 180, 180);
    let heat = gpu.upload(&rng.vec(k * y * x, 0.0, 1.0), &[k, y, x]).unwrap();
    let suppressed = gpu.zeros(&[k, y, x], DType::F32).unwrap();
    let nms = local_max(gpu, &heat, &[8, 9], &suppressed).unwrap();

    let (ncam, ch, fh, fw, p) = (6, 256, 56, 100, 200);
    let cams = random_rig(&mut rng, ncam, [448, 800]);
    let points = ref_sample::random_points(&mut rng, &cams, 8.0, p);
    let feats = gpu.upload(&rng.vec(ncam * ch * fh * fw, -1.0, 1.0), &[ncam, ch, fh, fw]).unwrap();
    let pt = gpu.upload(&points, &[p, 3]).unwrap();
    let (out, cam_out) = (gpu.zeros(&[p, ch], DType::F32).unwrap(), gpu.zeros(&[p], DType::U32).unwrap());
    let sample = PointSample::new(&cams, 8.0)
        .unwrap()
        .kernel(gpu, &pt, &feats, SampleLayout::PointsChannels, &out, &cam_out)
        .unwrap();

    let time = |kernel: &Kernel| {
        gpu.sync().unwrap();
        let t = Instant::now();
        gpu.run(&[kernel]).unwrap();
        gpu.sync().unwrap();
        t.elapsed()
    };
    let mut group = c.benchmark_group("local_max");
    group.sample_size(10).warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_secs(3));
    let mut summary = Vec::new();
    for (name, kernel, bytes) in [
        ("local_max 10x180x180", &nms, 2 * k * y * x * 4),
        ("point_sample 200 points, 6x256x56x100", &sample, p * (4 * ch + 3) * 4),
    ] {
        time(kernel);
        group.throughput(Throughput::Bytes(bytes as u64));
        group.bench_function(name, |b| b.iter_custom(|iters| (0..iters).map(|_| time(kernel)).sum()));
        let mut t: Vec<f64> = (0..5).map(|_| time(kernel).as_secs_f64()).collect();
        t.sort_by(f64::total_cmp);
        summary.push(format!(
            "  {name}: median of 5 {:.3} ms, {:.2} GB/s effective",
            t[2] * 1e3,
            bytes as f64 / t[2] * 1e-9
        ));
    }
    group.finish();
    println!("\nSummary ({}):\n{}", gpu.info().name, summary.join("\n"));
}

criterion_group!(benches, bench);
criterion_main!(benches);
