//! The SVDB's dense-BEV pair at the nuScenes size (`cargo bench --bench bev_scatter`): scatter of 25k
//! sparse rows of 192 channels into `[192, 180, 180]` (`ops::bev_scatter`), and the dilation
//! (`ops::svdb_dilate`) of those 25k voxels by a 180 x 180 logit map with ~35 % foreground (~2.6k
//! cells added). Timed: submit + wait of the prepared kernels (inputs stay on the GPU). Reports
//! effective GB/s: the scatter reads rows and coords and writes the dense map once; the dilation reads
//! coords and logits and writes the appended rows once.

use std::time::{Duration, Instant};

use bevdilation::ops::bev_scatter::BevScatter;
use bevdilation::ops::svdb_dilate::SvdbDilate;
use bevdilation::ops::Count;
use bevdilation::reference::Rng;
use bevdilation::{DType, Gpu};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

const C: usize = 192;
const HW: [usize; 2] = [180, 180];
const N: usize = 25_000;

fn gpu() -> &'static Gpu {
    static GPU: std::sync::OnceLock<Gpu> = std::sync::OnceLock::new();
    GPU.get_or_init(|| Gpu::new().expect("a GPU adapter (install mesa-vulkan-drivers for lavapipe)"))
}

/// `n` distinct BEV cells `(0, 0, y, x)` in random order.
fn random_cells(rng: &mut Rng, n: usize) -> Vec<i32> {
    let mut cells: Vec<usize> = (0..HW[0] * HW[1]).collect();
    for i in (1..cells.len()).rev() {
        cells.swap(i, rng.below(i as u64 + 1) as usize);
    }
    cells[..n].iter().flat_map(|&c| [0, 0, (c / HW[1]) as i32, (c % HW[1]) as i32]).collect()
}

fn bench(c: &mut Criterion) {
    let gpu = gpu();
    let mut rng = Rng::new(5);
    let cells = HW[0] * HW[1];
    let cap = N + cells;
    let mut coords = random_cells(&mut rng, N);
    coords.resize(cap * 4, 0);
    let mut rows = rng.vec(N * C, -1.0, 1.0);
    rows.resize(cap * C, 0.0);
    let logits: Vec<f32> = (0..cells).map(|_| rng.uniform(-3.0, 1.0)).collect();
    let (ct, ft) = (gpu.upload(&coords, &[cap, 4]).unwrap(), gpu.upload(&rows, &[cap, C]).unwrap());
    let lt = gpu.upload(&logits, &HW).unwrap();
    let add = gpu.upload(&rng.vec(C, -1.0, 1.0), &[C]).unwrap();
    let dense = gpu.zeros(&[C, HW[0], HW[1]], DType::F32).unwrap();

    let scatter = BevScatter::new(gpu, C, HW, cap).unwrap();
    let scatter_run = scatter.kernels(gpu, &ft, &ct, Count::Host(N), &dense).unwrap();
    let dilate = SvdbDilate::new(gpu, C, HW, cap, 0.4).unwrap();
    let dilate_run = dilate.kernels(gpu, &lt, &ct, &ft, Count::Host(N), &add).unwrap();

    gpu.run(&dilate_run.kernels()).unwrap();
    let added = dilate.read_stats(gpu).unwrap().added as usize;
    let time = |kernels: &[&bevdilation::Kernel]| {
        gpu.sync().unwrap();
        let t = Instant::now();
        gpu.run(kernels).unwrap();
        gpu.sync().unwrap();
        t.elapsed()
    };
    let mut group = c.benchmark_group("bev_scatter");
    group.sample_size(10).warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_secs(3));
    let mut summary = Vec::new();
    for (name, kernels, bytes) in [
        ("scatter 25k x 192 -> 192x180x180", scatter_run.kernels(), (N * (C + 4) + C * cells) * 4),
        ("svdb_dilate 25k voxels, 180x180 logits", dilate_run.kernels(), (N * 4 + cells + added * (C + 4)) * 4),
    ] {
        time(&kernels);
        group.throughput(Throughput::Bytes(bytes as u64));
        group.bench_function(name, |b| b.iter_custom(|iters| (0..iters).map(|_| time(&kernels)).sum()));
        let mut t: Vec<f64> = (0..5).map(|_| time(&kernels).as_secs_f64()).collect();
        t.sort_by(f64::total_cmp);
        summary.push(format!(
            "  {name}: median of 5 {:.2} ms, {:.2} GB/s effective",
            t[2] * 1e3,
            bytes as f64 / t[2] * 1e-9
        ));
    }
    group.finish();
    println!("\nSummary ({}), dilation added {added} voxels:\n{}", gpu.info().name, summary.join("\n"));
}

criterion_group!(benches, bench);
criterion_main!(benches);
