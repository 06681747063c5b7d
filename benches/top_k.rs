//! Top-k of f32 scores (`cargo bench --bench top_k`): the head's proposals at the nuScenes size,
//! 10 x 180 x 180 = 324000 scores, and 400000 scores, with k = 200 and 1024. Scores are random with
//! ties (multiples of 1e-5). Timed: submit + wait of all kernels (the scores stay on the GPU). Reports
//! scores/s; the summary adds the CPU twin (a stable sort on one core) and `select_nth_unstable`.

use std::time::{Duration, Instant};

use bevdilation::ops::top_k::TopK;
use bevdilation::ops::Count;
use bevdilation::reference::{top_k as reference, Rng};
use bevdilation::{DType, Gpu};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

fn gpu() -> &'static Gpu {
    static GPU: std::sync::OnceLock<Gpu> = std::sync::OnceLock::new();
    GPU.get_or_init(|| Gpu::new().expect("a GPU adapter (install mesa-vulkan-drivers for lavapipe)"))
}

fn bench(c: &mut Criterion) {
    let gpu = gpu();
    let mut group = c.benchmark_group("top_k");
    group.sample_size(10).warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_secs(3));
    let mut summary = Vec::new();
    for n in [324_000, 400_000] {
        let mut rng = Rng::new(n as u64);
        let scores: Vec<f32> = (0..n).map(|_| rng.below(100_000) as f32 * 1e-5).collect();
        let st = gpu.upload(&scores, &[n]).unwrap();
        for k in [200, 1024] {
            let top = TopK::new(gpu, n, k).unwrap();
            let (it, vt) = (gpu.zeros(&[k], DType::U32).unwrap(), gpu.zeros(&[k], DType::F32).unwrap());
            let passes = top.kernels(gpu, &st, Count::Host(n), &it, &vt).unwrap();
            let run = || {
                gpu.sync().unwrap();
                let t = Instant::now();
                gpu.run(&passes.kernels()).unwrap();
                gpu.sync().unwrap();
                t.elapsed()
            };
            run();
            assert_eq!(gpu.download::<u32>(&it).unwrap(), reference::top_k(&scores, k).0);
            group.throughput(Throughput::Elements(n as u64));
            group.bench_function(BenchmarkId::new(format!("gpu_k{k}"), n), |b| {
                b.iter_custom(|iters| (0..iters).map(|_| run()).sum())
            });
            let mut t: Vec<f64> = (0..5).map(|_| run().as_secs_f64()).collect();
            t.sort_by(f64::total_cmp);
            let t0 = Instant::now();
            std::hint::black_box(reference::top_k(&scores, k));
            let cpu = t0.elapsed().as_secs_f64();
            let t1 = Instant::now();
            let mut v = scores.clone();
            v.select_nth_unstable_by(k - 1, |a, b| b.total_cmp(a));
            v[..k].sort_unstable_by(|a, b| b.total_cmp(a));
            std::hint::black_box(&v);
            let sel = t1.elapsed().as_secs_f64();
            summary.push(format!(
                "  n {n:>6}, k {k:>4}: GPU median of 5 {:.2} ms = {:.0} Mscores/s; CPU stable sort {:.1} ms; CPU select_nth + sort {:.2} ms",
                t[2] * 1e3,
                n as f64 / t[2] / 1e6,
                cpu * 1e3,
                sel * 1e3
            ));
        }
    }
    group.finish();
    println!("\nSummary ({}):\n{}", gpu.info().name, summary.join("\n"));
}

criterion_group!(benches, bench);
criterion_main!(benches);
