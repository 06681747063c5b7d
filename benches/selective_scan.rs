//! Selective-scan throughput at the nuScenes model's size (d_inner = 384, d_state = 16) over a
//! 30000-step sequence, for the default chunk length and a few others.
//!
//! `cargo bench --bench selective_scan`. Reports state updates per second (L*D*N / time, criterion's
//! "elements") and prints, per chunk length, the effective bandwidth (the scan's compulsory traffic:
//! x, delta, z, y as [L, D] and B, C as [L, N], f32, over the time), each pass's GPU time and the
//! process CPU time of one run.
use std::time::{Duration, Instant};

use bevdilation::ops::selective_scan::{ScanConfig, ScanInputs, SelectiveScan, DEFAULT_CHUNK};
use bevdilation::ops::seq::{MatView, SeqLen};
use bevdilation::reference::selective_scan::ScanProblem;
use bevdilation::reference::Rng;
use bevdilation::{DType, Gpu};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

const L: usize = 30000;
const D: usize = 384;
const N: usize = 16;

/// (chunk length, subgroup variant) pairs: the default chunk and two others with the variant chosen on
/// this device, and the default chunk with the portable workgroup-staging variant.
/// `BEVDILATION_SCAN_CHUNKS=32,64` replaces the chunk list.
fn configs() -> Vec<(usize, bool)> {
    match std::env::var("BEVDILATION_SCAN_CHUNKS") {
        Ok(s) => s.split(',').filter_map(|v| v.trim().parse().ok()).map(|c| (c, true)).collect(),
        Err(_) => vec![(64, true), (DEFAULT_CHUNK, true), (512, true), (DEFAULT_CHUNK, false)],
    }
}

fn bench(c: &mut Criterion) {
    let gpu = Gpu::new().expect("a GPU adapter");
    let mut rng = Rng::new(5);
    let pr = ScanProblem::random(&mut rng, L, D, N);
    let up = |v: &[f32], s: &[usize]| gpu.upload(v, s).unwrap();
    let (x, delta, z) = (up(&pr.x, &[L, D]), up(&pr.delta, &[L, D]), up(pr.z.as_ref().unwrap(), &[L, D]));
    let (a, b, cm) = (up(&pr.a, &[D, N]), up(&pr.b, &[L, N]), up(&pr.c, &[L, N]));
    let (dsk, bias) = (up(&pr.d_skip, &[D]), up(pr.delta_bias.as_ref().unwrap(), &[D]));
    let y = gpu.zeros(&[L, D], DType::F32).unwrap();
    let inputs = ScanInputs {
        x: MatView::of(&x).unwrap(),
        delta: MatView::of(&delta).unwrap(),
        a: &a,
        b: MatView::of(&b).unwrap(),
        c: MatView::of(&cm).unwrap(),
        d_skip: &dsk,
        z: Some(MatView::of(&z).unwrap()),
        delta_bias: Some(&bias),
        delta_softplus: true,
    };
    let updates = (L * D * N) as u64;
    let bytes = ((4 * L * D + 2 * L * N) * 4) as f64;
    eprintln!("adapter: {:?}", gpu.info().name);
    let mut group = c.benchmark_group("selective_scan");
    group.throughput(Throughput::Elements(updates));
    for (chunk, subgroups) in configs() {
        let cfg = ScanConfig { chunk, subgroups, ..ScanConfig::default() };
        let scan = SelectiveScan::new(&gpu, &inputs, MatView::of(&y).unwrap(), SeqLen::Fixed(L), cfg).unwrap();
        // Warm up (JIT), then a per-pass breakdown and a best-of-5 wall time.
        gpu.run(&scan.kernels()).unwrap();
        gpu.sync().unwrap();
        let passes = gpu.run_profiled(&scan.kernels()).unwrap();
        let mut best = f64::INFINITY;
        for _ in 0..5 {
            let t = Instant::now();
            gpu.run(&scan.kernels()).unwrap();
            gpu.sync().unwrap();
            best = best.min(t.elapsed().as_secs_f64());
        }
        let split: Vec<String> = passes.iter().map(|p| format!("{} {:.1} ms", p.label, p.ms)).collect();
        let variant = if scan.uses_subgroups() { "subgroup" } else { "workgroup" };
        eprintln!(
            "L={L} D={D} N={N} T={chunk} {variant}: best {:.1} ms, {:.3} G updates/s, {:.2} GB/s effective; passes: {}",
            best * 1e3,
            updates as f64 / best * 1e-9,
            bytes / best * 1e-9,
            split.join(", ")
        );
        let cpu0 = cpu_seconds();
        gpu.run(&scan.kernels()).unwrap();
        gpu.sync().unwrap();
        if let (Some(a), Some(b)) = (cpu0, cpu_seconds()) {
            eprintln!("  process CPU time of one run: {:.2} s (less sensitive to other load on the machine)", b - a);
        }
        group.bench_function(format!("L{L}xD{D}xN{N}/T{chunk}/{variant}"), |bch| {
            bch.iter(|| {
                gpu.run(&scan.kernels()).unwrap();
                gpu.sync().unwrap();
            })
        });
    }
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
    config = Criterion::default().sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    targets = bench
}
criterion_main!(benches);
