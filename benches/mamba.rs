//! The SVDB's bidirectional Mamba module at the nuScenes model's size (C = 192, d_inner = 384,
//! d_state = 16, dt_rank = 12) over a 30000-voxel sequence: both branches (RMSNorm, in_proj, conv1d,
//! x_proj, dt_proj, scan, out_proj), the reversals, the LayerNorms and the sum.
//!
//! `cargo bench --bench mamba`. Reports the useful GEMM FLOPs per second of the whole module
//! (criterion's "elements" are FLOPs: the four projections of both branches, dt_proj at its true
//! K = dt_rank) and prints the GPU time per stage summed over both branches (`run_profiled`: one pass
//! per kernel, so the sum exceeds a normal run by the per-pass overhead).
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use bevdilation::model::mamba::{mamba_sizes, BiMamba, BiMambaParams};
use bevdilation::ops::selective_scan::ScanConfig;
use bevdilation::reference::Rng;
use bevdilation::{DType, Gpu};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

const L: usize = 30000;
const C: usize = 192;

fn bench(c: &mut Criterion) {
    let gpu = Gpu::new().expect("a GPU adapter");
    let sizes = mamba_sizes(C, 2, 16, 4);
    let mut rng = Rng::new(9);
    let p = BiMambaParams::random(&mut rng, &sizes);
    let f = gpu.upload(&rng.vec(L * C, -2.0, 2.0), &[L, C]).unwrap();
    let out = gpu.zeros(&[L, C], DType::F32).unwrap();
    let m = BiMamba::new(&gpu, &p, &f, &out, L, ScanConfig::default()).unwrap();
    let (di, xo, r) = (sizes.d_inner, sizes.x_proj_out, sizes.dt_rank);
    let flops = (2 * 2 * L * (C * 2 * di + di * xo + r * di + di * C)) as u64;
    eprintln!("adapter: {:?}; {} kernels per run", gpu.info().name, m.kernels().len());
    // Warm up (JIT), then the per-stage split and a best-of-3 wall time.
    m.run(&gpu).unwrap();
    gpu.sync().unwrap();
    let stages = m.stages();
    let times = gpu.run_profiled(&m.kernels()).unwrap();
    let mut split: BTreeMap<&str, f64> = BTreeMap::new();
    for ((stage, _), t) in stages.iter().zip(&times) {
        *split.entry(stage).or_default() += t.ms;
    }
    let total: f64 = split.values().sum();
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        let t = Instant::now();
        m.run(&gpu).unwrap();
        gpu.sync().unwrap();
        best = best.min(t.elapsed().as_secs_f64());
    }
    eprintln!(
        "BiMamba L={L} C={C} d_inner={di} N={}: best {:.1} ms per call, {:.2} GFLOP/s (projections only)",
        sizes.d_state,
        best * 1e3,
        flops as f64 / best * 1e-9
    );
    let mut by_time: Vec<_> = split.into_iter().collect();
    by_time.sort_by(|a, b| b.1.total_cmp(&a.1));
    let parts: Vec<String> =
        by_time.iter().map(|(s, ms)| format!("{s} {ms:.1} ms ({:.0}%)", 100.0 * ms / total)).collect();
    eprintln!("  profiled split (both branches, {:.1} ms in all): {}", total, parts.join(", "));
    let cpu0 = cpu_seconds();
    m.run(&gpu).unwrap();
    gpu.sync().unwrap();
    if let (Some(a), Some(b)) = (cpu0, cpu_seconds()) {
        eprintln!("  process CPU time of one run: {:.2} s (less sensitive to other load on the machine)", b - a);
    }
    let mut group = c.benchmark_group("mamba");
    group.throughput(Throughput::Elements(flops));
    group.bench_function(format!("bidirectional/L{L}xC{C}xN{}", sizes.d_state), |b| {
        b.iter(|| {
            m.run(&gpu).unwrap();
            gpu.sync().unwrap();
        })
    });
    group.finish();
}

/// User + system CPU seconds of this process (Linux), to see past other processes' load.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let fields: Vec<&str> = stat.rsplit(')').next()?.split_whitespace().collect();
    let ticks = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(10));
    targets = bench
}
criterion_main!(benches);
