//! Sparse 3-D convolution at the model's sizes on a surface-like sparse pattern: SubM 3x3x3 over 100k
//! voxels of the 41 x 1440 x 1440 grid at 24 -> 24, SubM 3x3x3 over 25k voxels of 5 x 180 x 180 at
//! 192 -> 192, and the stride-2 3x3x3 down convolution 24 -> 48 over the 100k voxels. GFLOP/s count useful
//! work only: 2 * cin * cout per (output, tap) pair whose input exists. The neighbour-map build is timed
//! separately (one submission of all its passes, wall clock).
//! `cargo bench --bench sparse_conv`.

use std::collections::HashSet;
use std::time::{Duration, Instant};

use bevdilation::ops::elementwise::Act;
use bevdilation::ops::matmul::Epilogue;
use bevdilation::ops::sparse_conv::{NeighbourMap, SparseConv3d, SparseConvDesc, EMPTY};
use bevdilation::ops::{Count, Passes};
use bevdilation::reference::Rng;
use bevdilation::{DType, Gpu, Kernel, Tensor};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

/// `n` distinct voxels on flat patches: ground tiles (one z, 24 x 24 in y, x) and walls (a z range by
/// 24 along y or x), as LiDAR returns lie on surfaces.
fn surface_sites(rng: &mut Rng, shape: [usize; 3], n: usize) -> Vec<i32> {
    let mut seen = HashSet::new();
    let mut out = Vec::with_capacity(4 * n);
    let [d, h, w] = shape.map(|v| v as i64);
    'fill: loop {
        let (cz, cy, cx) = (rng.below(d as u64) as i64, rng.below(h as u64) as i64, rng.below(w as u64) as i64);
        let kind = rng.below(3);
        for a in 0..24 {
            for b in 0..24 {
                let (z, y, x) = match kind {
                    0 => (cz, cy + a, cx + b),
                    1 => (cz + a / 3, cy + b, cx),
                    _ => (cz + a / 3, cy, cx + b),
                };
                if z >= d || y >= h || x >= w || rng.below(5) == 0 {
                    continue;
                }
                if seen.insert((z, y, x)) {
                    out.extend([0, z as i32, y as i32, x as i32]);
                    if out.len() == 4 * n {
                        break 'fill;
                    }
                }
            }
        }
    }
    out
}

struct Case {
    name: String,
    map: NeighbourMap,
    conv: Passes,
    pairs: usize,
    flops: f64,
    _tensors: Vec<Tensor>,
}

fn setup(gpu: &Gpu, name: &str, shape: [usize; 3], n: usize, desc: SparseConvDesc, cin: usize, cout: usize) -> Case {
    let mut rng = Rng::new(7);
    let sites = surface_sites(&mut rng, shape, n);
    let ct = gpu.upload(&sites, &[n, 4]).unwrap();
    let nt = gpu.upload(&[n as u32], &[1]).unwrap();
    let cap_out = if desc.subm { None } else { Some(n) };
    let map = NeighbourMap::new(gpu, desc, &ct, Count::Device(&nt), shape, cap_out).unwrap();
    gpu.run(&map.kernels()).unwrap();
    let n_out = gpu.download::<u32>(&map.out_count()).unwrap()[0] as usize;
    let dropped = gpu.download::<u32>(&map.dropped()).unwrap()[0];
    assert_eq!(dropped, 0, "{name}: outputs past the capacity");
    let nbr: Vec<u32> = gpu.download(map.neighbours()).unwrap();
    let pairs = nbr[..n_out * desc.kvol()].iter().filter(|&&v| v != EMPTY).count();
    let w = rng.vec(cout * desc.kvol() * cin, -0.1, 0.1);
    let x = gpu.upload(&rng.vec(n * cin, -1.0, 1.0), &[n, cin]).unwrap();
    let out = gpu.zeros(&[map.cap_out(), cout], DType::F32).unwrap();
    let layer = SparseConv3d::new(gpu, desc, cin, cout, &w, None, None).unwrap();
    let conv = layer.kernels(gpu, &map, &x, &out, &Epilogue::act(Act::Relu)).unwrap();
    // The first dispatch JIT-compiles on lavapipe: keep it out of the measurement.
    gpu.run(&conv.kernels()).unwrap();
    gpu.sync().unwrap();
    eprintln!(
        "{name}: {n} inputs, {n_out} outputs, {pairs} valid pairs ({:.1} per output)",
        pairs as f64 / n_out as f64
    );
    let flops = 2.0 * (cin * cout * pairs) as f64;
    Case { name: name.to_string(), map, conv, pairs, flops, _tensors: vec![ct, nt, x, out] }
}

/// Best wall time of one submission of `ks` (and its wait), in ms.
fn best_wall_ms(gpu: &Gpu, ks: &[&Kernel], runs: usize) -> f64 {
    (0..runs)
        .map(|_| {
            let t = Instant::now();
            gpu.run(ks).unwrap();
            gpu.sync().unwrap();
            t.elapsed().as_secs_f64() * 1e3
        })
        .fold(f64::INFINITY, f64::min)
}

fn bench(c: &mut Criterion) {
    let gpu = Gpu::new().expect("a GPU adapter");
    eprintln!("adapter: {:?}", gpu);
    let subm = SparseConvDesc::subm(3);
    let down = SparseConvDesc::strided([3; 3], [2; 3], [1; 3]);
    let cases = [
        setup(&gpu, "subm3 100k 24->24", [41, 1440, 1440], 100_000, subm, 24, 24),
        setup(&gpu, "subm3 25k 192->192", [5, 180, 180], 25_000, subm, 192, 192),
        setup(&gpu, "down3/2 100k 24->48", [41, 1440, 1440], 100_000, down, 24, 48),
    ];
    let mut group = c.benchmark_group("sparse_conv");
    group.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    let mut summary = Vec::new();
    for case in &cases {
        group.throughput(Throughput::Elements(case.pairs as u64));
        group.bench_function(BenchmarkId::from_parameter(&case.name), |b| {
            b.iter_custom(|iters| {
                let ks: Vec<&Kernel> = (0..iters).flat_map(|_| case.conv.kernels()).collect();
                let t = Instant::now();
                gpu.run(&ks).unwrap();
                gpu.sync().unwrap();
                t.elapsed()
            })
        });
        let times = gpu.run_profiled(&case.conv.kernels()).unwrap();
        let conv_ms = best_wall_ms(&gpu, &case.conv.kernels(), 5);
        let kernel_ms = times.iter().map(|t| t.ms).sum::<f64>();
        let map_ms = best_wall_ms(&gpu, &case.map.kernels(), 3);
        summary.push(format!(
            "{:>22}: conv {conv_ms:.1} ms wall ({kernel_ms:.1} ms {}), {:.2} GFLOP/s useful; map build {map_ms:.1} ms wall ({} passes)",
            case.name,
            if times[0].timestamp { "timestamps" } else { "per-kernel wall" },
            case.flops / (conv_ms * 1e-3) / 1e9,
            case.map.kernels().len(),
        ));
    }
    group.finish();
    for line in summary {
        eprintln!("{line}");
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
