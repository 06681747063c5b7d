//! The image-guided MM-DCN module and the whole BasicBlockDCN at the nuScenes SBDB sizes (C 256,
//! G 16, image width 32, MLP 4x): 90x90 (level /2) and 45x45 (level /4), random weights. Reports ms
//! per call (criterion, `iters` calls per submission), GFLOP/s of the convolutions, Linears and
//! sampling, and the per-kernel split (`gpu.run_profiled`, best of 3).
//! `cargo bench --bench mm_dcn`.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use bevdilation::model::mm_dcn::{BasicBlockDcn, MmDcn};
use bevdilation::model::params::ParamMap;
use bevdilation::reference::Rng;
use bevdilation::{DType, Gpu, Kernel, Tensor};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

const C: usize = 256;
const CI: usize = 32;
const G: usize = 16;
const HIDDEN: usize = 4 * C;

/// Useful FLOPs of MM-DCN on `n x n`: the two guide convs, the depthwise conv, the offset+mask,
/// input and output Linears (2 per MAC), and the sampling (4 corners x 2 + the mask weight per tap).
fn mm_dcn_flops(n: usize) -> u64 {
    let hw = (n * n) as u64;
    let (c, ci) = (C as u64, CI as u64);
    let macs = hw * c * (c + ci) * 9 + hw * c * c * 9 + hw * c * 9 + hw * c * (27 * G as u64) + 2 * hw * c * c;
    2 * macs + hw * c * 9 * 10
}

fn block_flops(n: usize) -> u64 {
    mm_dcn_flops(n) + 2 * 2 * (n * n * C * HIDDEN) as u64
}

/// Best per-kernel time over 3 profiled runs, summed by kernel label in launch order.
fn split(gpu: &Gpu, ks: &[&Kernel]) -> Vec<(String, f64)> {
    let mut best = vec![f64::INFINITY; ks.len()];
    let mut labels = vec![String::new(); ks.len()];
    for _ in 0..3 {
        for (i, t) in gpu.run_profiled(ks).unwrap().into_iter().enumerate() {
            best[i] = best[i].min(t.ms);
            labels[i] = t.label;
        }
    }
    labels.into_iter().zip(best).collect()
}

fn bench(c: &mut Criterion) {
    let gpu = Gpu::new().expect("a GPU adapter");
    eprintln!("adapter: {:?} (timestamps: {})", gpu.info().name, gpu.has_timestamps());
    let mut rng = Rng::new(7);
    let mut p = ParamMap::new();
    BasicBlockDcn::random_params(&mut p, &mut rng, "blk", [C, CI, G, HIDDEN]);
    let block = BasicBlockDcn::load(&gpu, &p, "blk", G).unwrap();
    let module = MmDcn::load(&gpu, &p, "blk.dcn", G).unwrap();
    let mut group = c.benchmark_group("mm_dcn");
    group.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(5));
    let mut summary = Vec::new();
    for n in [90, 45] {
        let x = rng.vec(C * n * n, -1.0, 1.0);
        let img = rng.vec(CI * n * n, -1.0, 1.0);
        let x_cat = gpu.upload(&[x.clone(), img].concat(), &[C + CI, n, n]).unwrap();
        let x_cl = gpu.upload(&bevdilation::reference::copy::transpose(&x, C, n * n), &[n * n, C]).unwrap();
        let out_cl = gpu.zeros(&[n * n, C], DType::F32).unwrap();
        let out = gpu.zeros(&[C, n, n], DType::F32).unwrap();
        let m = module.kernels(&gpu, &x_cat, &x_cl, &out_cl).unwrap();
        let b = block.kernels(&gpu, &x_cat, &out).unwrap();
        let runs: [(&str, Vec<&Kernel>, u64); 2] =
            [("MM-DCN", m.passes.kernels(), mm_dcn_flops(n)), ("BasicBlockDCN", b.kernels(), block_flops(n))];
        for (name, ks, flops) in runs {
            // First dispatch JIT-compiles the shaders on lavapipe: keep it out of the measurement.
            gpu.run(&ks).unwrap();
            gpu.sync().unwrap();
            group.throughput(Throughput::Elements(flops));
            group.bench_function(BenchmarkId::new(name, format!("{n}x{n}x{C}")), |bch| {
                bch.iter_custom(|iters| {
                    let all: Vec<&Kernel> = (0..iters).flat_map(|_| ks.iter().copied()).collect();
                    let t = Instant::now();
                    gpu.run(&all).unwrap();
                    gpu.sync().unwrap();
                    t.elapsed()
                })
            });
            let parts = split(&gpu, &ks);
            let total: f64 = parts.iter().map(|p| p.1).sum();
            summary.push(format!(
                "{name} {n}x{n}x{C} G{G}: {:.2} ms summed over {} kernels, {:.1} GFLOP/s ({:.2} GFLOP)",
                total,
                parts.len(),
                flops as f64 / (total * 1e-3) / 1e9,
                flops as f64 / 1e9
            ));
            let mut by_kind: BTreeMap<String, f64> = BTreeMap::new();
            for (label, ms) in &parts {
                summary.push(format!("    {ms:9.3} ms {:5.1}%  {label}", 100.0 * ms / total));
                *by_kind.entry(label.split(['[', ' ', '.']).next().unwrap_or("").to_string()).or_default() += ms;
            }
            let kinds: Vec<String> = by_kind.iter().map(|(k, ms)| format!("{k} {:.1}%", 100.0 * ms / total)).collect();
            summary.push(format!("    by operator: {}", kinds.join(", ")));
        }
        let _keep: Vec<Tensor> = vec![x_cat, x_cl, out_cl, out];
    }
    group.finish();
    for line in summary {
        eprintln!("{line}");
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
